"""glTF export judged by the Khronos validator, the extensions' own JSON schemas, and trimesh."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import jsonschema
import numpy as np
import pybullet_data
import pytest
import trimesh
from referencing import Registry
from referencing.jsonschema import DRAFT202012

from exporters import ExportOptions, read_parts, union_mass_properties, write_gltf
from exporters.gltf import read_glb_json
from exporters.visual import load_visual
from polysim.evaluation.shapes import get_solid

REPO = Path(__file__).resolve().parents[1]
SCHEMAS = Path(__file__).resolve().parent / "schemas"
VALIDATOR = REPO / ".ci" / "node" / "node_modules" / "gltf-validator"
VALIDATE_JS = """
const v = require(process.argv[1]);
const fs = require('fs');
(async () => {
  const out = [];
  for (const f of process.argv.slice(2)) {
    const r = await v.validateBytes(new Uint8Array(fs.readFileSync(f)));
    out.push(r.issues);
  }
  console.log(JSON.stringify(out));
})().catch(e => { console.error(String(e)); process.exit(1); });
"""


def _parts(name="chair") -> list[trimesh.Trimesh]:
    return [p.mesh() for p in get_solid(name).parts]


def _validator(name: str):
    """A draft 2020-12 validator for one vendored schema, its ``$ref``s resolved by file name."""
    registry = Registry().with_resources(
        (path.name, DRAFT202012.create_resource(json.loads(path.read_text())))
        for path in SCHEMAS.rglob("*.schema.json"))
    schema = json.loads(next(SCHEMAS.rglob(name)).read_text())
    return jsonschema.Draft202012Validator(schema, registry=registry)


@pytest.fixture(scope="module")
def glbs(tmp_path_factory):
    out = tmp_path_factory.mktemp("gltf")
    parts = _parts()
    plain = write_gltf(parts, out / "plain", "chair", ExportOptions(density=700.0))["gltf"]
    ucx = write_gltf(parts, out / "ucx", "chair", ExportOptions(ucx=True))["gltf"]
    return parts, plain, ucx


def test_khronos_validator_reports_no_errors_or_warnings(glbs):
    node = shutil.which("node")
    if node is None or not VALIDATOR.is_dir():
        pytest.skip(f"node or gltf-validator missing (npm install --prefix .ci/node gltf-validator); "
                    f"node={node}, validator dir exists={VALIDATOR.is_dir()}")
    _, plain, ucx = glbs
    run = subprocess.run([node, "-e", VALIDATE_JS, str(VALIDATOR), str(plain), str(ucx)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    for path, issues in zip((plain, ucx), json.loads(run.stdout)):
        assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]
        # infos only: the physics extensions the validator does not know, and the hull nodes
        # outside the scene that only those extensions refer to
        assert {m["code"] for m in issues["messages"]} <= {"UNSUPPORTED_EXTENSION", "UNUSED_OBJECT"}
        doc = read_glb_json(path.read_bytes())
        hulls = {f"/nodes/{n['extensions']['KHR_physics_rigid_bodies']['collider']['geometry']['node']}"
                 for n in doc["nodes"] if "collider" in n.get("extensions", {}).get("KHR_physics_rigid_bodies", {})}
        unused = {m["pointer"] for m in issues["messages"] if m["code"] == "UNUSED_OBJECT"}
        assert unused == (hulls if path == plain else set()), issues["messages"]


def test_extension_json_matches_the_published_schemas(glbs):
    _, plain, ucx = glbs
    khr_node = _validator("node.KHR_physics_rigid_bodies.schema.json")
    khr_doc = _validator("glTF.KHR_physics_rigid_bodies.schema.json")
    omi_shapes = _validator("glTF.OMI_physics_shape.schema.json")
    omi_motion = _validator("node.OMI_physics_body.motion.schema.json")
    omi_collider = _validator("node.OMI_physics_body.collider.schema.json")
    for path in (plain, ucx):
        doc = read_glb_json(path.read_bytes())
        khr_doc.validate(doc["extensions"]["KHR_physics_rigid_bodies"])
        omi_shapes.validate(doc["extensions"]["OMI_physics_shape"])
        for node in doc["nodes"]:
            ext = node.get("extensions", {})
            if "KHR_physics_rigid_bodies" in ext:
                khr_node.validate(ext["KHR_physics_rigid_bodies"])
            omi = ext.get("OMI_physics_body", {})
            if "motion" in omi:
                omi_motion.validate(omi["motion"])
            if "collider" in omi:
                omi_collider.validate(omi["collider"])
    # the schemas bite: a collider without geometry, or a shape of an unknown type, is rejected
    assert not khr_node.is_valid({"collider": {"physicsMaterial": 0}})
    assert not khr_node.is_valid({"collider": {"geometry": {"convexHull": True}}})
    assert not omi_shapes.is_valid({"shapes": [{"type": "hull", "hull": {"mesh": 0}}]})


def test_body_and_collider_structure(glbs):
    parts, plain, _ = glbs
    doc = read_glb_json(plain.read_bytes())
    assert set(doc["extensionsUsed"]) == {"KHR_physics_rigid_bodies", "OMI_physics_body", "OMI_physics_shape"}
    root = doc["nodes"][doc["scenes"][0]["nodes"][0]]
    motion = root["extensions"]["KHR_physics_rigid_bodies"]["motion"]
    props = union_mass_properties(parts, density=700.0)
    assert motion["mass"] == pytest.approx(props.mass, rel=1e-9)
    np.testing.assert_allclose(sorted(motion["inertiaDiagonal"]), props.principal()[0], rtol=1e-9)
    assert root["extensions"]["OMI_physics_body"]["motion"]["type"] == "dynamic"
    shapes = doc["extensions"]["OMI_physics_shape"]["shapes"]
    children = [doc["nodes"][i] for i in root["children"]]
    colliders = [n for n in children if "KHR_physics_rigid_bodies" in n.get("extensions", {})]
    assert len(colliders) == len(parts) == len(shapes)
    for node in colliders:
        assert "mesh" not in node and node["name"].startswith("chair_part")
        geometry = node["extensions"]["KHR_physics_rigid_bodies"]["collider"]["geometry"]
        hull = doc["nodes"][geometry["node"]]
        assert geometry["convexHull"] is True and hull["name"] == node["name"] + "_hull"
        assert geometry["node"] not in root["children"]  # outside the scene: not rendered
        shape = shapes[node["extensions"]["OMI_physics_body"]["collider"]["shape"]]
        assert shape == {"type": "convex", "convex": {"mesh": hull["mesh"]}}
    # what a viewer draws is the visual alone: the union of the parts, one mesh with a material
    drawn = [n for n in children if "mesh" in n]
    assert [n["name"] for n in drawn] == ["chair_visual"]
    assert doc["meshes"][drawn[0]["mesh"]]["primitives"][0]["material"] == 0
    union = trimesh.util.concatenate(parts)
    scene = trimesh.load(str(plain), force="scene")
    assert [scene.graph[n][1] for n in scene.graph.nodes_geometry] == ["chair_visual"]
    assert scene.geometry["chair_visual"].area < union.area  # shared faces are gone


def test_ucx_names_and_render_node(glbs):
    parts, _, ucx = glbs
    doc = read_glb_json(ucx.read_bytes())
    names = [n["name"] for n in doc["nodes"]]
    assert [f"UCX_chair_{i:02d}" for i in range(len(parts))] == [n for n in names if n.startswith("UCX_")]
    assert "chair" in names[1:]  # the render mesh Unreal pairs the UCX colliders with
    assert len(read_parts(ucx)) == len(parts)  # the render node is not a collider


def test_trimesh_reloads_the_same_parts(glbs):
    parts, plain, _ = glbs
    scene = trimesh.load(str(plain), force="scene")
    hulls = [g for name, g in scene.geometry.items() if name.startswith("chair_part")]
    assert len(hulls) == len(parts) and len(scene.geometry) == len(parts) + 1  # + the visual
    np.testing.assert_allclose(sorted(g.volume for g in hulls), sorted(p.volume for p in parts), rtol=1e-5)
    back = read_parts(plain)  # glTF is Y-up; read_parts restores Z-up
    assert len(back) == len(parts)
    for got, want in zip(back, parts):
        hull = trimesh.convex.convex_hull(want.vertices)
        np.testing.assert_allclose(got.bounds, hull.bounds, atol=1e-6)
        assert got.volume == pytest.approx(hull.volume, rel=1e-5)


TRAY = Path(pybullet_data.getDataPath()) / "tray" / "tray_textured.obj"  # 5 objects, one JPEG texture


@pytest.mark.skipif(not TRAY.is_file(), reason="pybullet_data has no textured tray")
def test_a_textured_visual_keeps_its_texture_and_passes_the_validator(tmp_path):
    parts = _parts("l_bracket")
    glb = write_gltf(parts, tmp_path, "tray", ExportOptions(visual=TRAY))["gltf"]
    doc = read_glb_json(glb.read_bytes())
    assert len(doc["images"]) == 1 and doc["images"][0]["mimeType"] == "image/png"  # shared by 5 pieces
    assert [m["pbrMetallicRoughness"]["baseColorTexture"]["index"] for m in doc["materials"]] == [0] * 5
    scene = trimesh.load(str(glb), force="scene")
    drawn = [scene.geometry[scene.graph[n][1]] for n in sorted(scene.graph.nodes_geometry)]  # tray_visual00..04
    source = trimesh.load(str(TRAY), force="mesh")
    assert len(drawn) == 5 and all(g.visual.material.baseColorTexture is not None for g in drawn)
    assert drawn[0].visual.material.baseColorTexture.size == source.visual.material.image.size
    # the texture coordinates come back as they went in (glTF's origin is top left, OBJ's bottom left)
    pieces = load_visual(TRAY)
    np.testing.assert_allclose(drawn[0].visual.uv, pieces[0].uv, atol=1e-6)
    assert len(read_parts(glb)) == len(parts)
    node = shutil.which("node")
    if node is None or not VALIDATOR.is_dir():
        pytest.skip("node or gltf-validator missing")
    run = subprocess.run([node, "-e", VALIDATE_JS, str(VALIDATOR), str(glb)], capture_output=True, text=True, timeout=120)
    (issues,) = json.loads(run.stdout)
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]
