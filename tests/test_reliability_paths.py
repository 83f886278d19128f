"""Safe names and paths: hostile model names and file names give valid, escaped assets with
sanitised file names, nothing is written outside the output folder, and existing outputs are
replaced only with ``--overwrite`` (``polysim export`` and ``polysim reconstruct``).

The assets are judged by their consumers: MuJoCo compiles ``<name>.scene.xml``, lxml and yourdfpy load
the URDF with its collision meshes, the Khronos glTF validator reads the ``.glb`` (skipped with a
reason when node or the validator is not installed) and trimesh reloads it.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: the preview renders offscreen
import mujoco  # noqa: E402
import numpy as np
import pytest
import yourdfpy
from lxml import etree

from exporters import ExportOptions, export, read_parts
from polysim.cli import main
from polysim.errors import PolysimError
from polysim.io import save_ply
from polysim.evaluation.shapes import get_solid, sample_surface

REPO = Path(__file__).resolve().parents[1]
VALIDATOR = REPO / ".ci" / "node" / "node_modules" / "gltf-validator"
VALIDATE_JS = """
const v = require(process.argv[1]);
const fs = require('fs');
(async () => {
  const out = [];
  for (const f of process.argv.slice(2)) out.push((await v.validateBytes(new Uint8Array(fs.readFileSync(f)))).issues);
  console.log(JSON.stringify(out));
})().catch(e => { console.error(String(e)); process.exit(1); });
"""
SAFE_FILE = re.compile(r"^[A-Za-z0-9_.-]+$")

# name -> what its title must read as after export (controls become spaces, runs of space collapse)
HOSTILE_NAMES = {
    "my part": "my part",
    "Würfel 立方体": "Würfel 立方体",
    "<tray & \"box\"> 'q'": "<tray & \"box\"> 'q'",
    "]]><!-- -->": "]]><!-- -->",
    "../../escape": "../../escape",
    "/etc/passwd": "/etc/passwd",
    "C:\\Windows\\x": "C:\\Windows\\x",
    "a\x00b": "a b",
    "line\nbreak\ttab": "line break tab",
    "\ud800lone surrogate": "lone surrogate",
    "..": "..",
    "x" * 300: "x" * 300,
}


def _parts():
    return [p.mesh() for p in get_solid("two_boxes").parts]


def _snapshot(root: Path) -> dict[Path, bytes]:
    return {p: p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Every hostile name exported into its own folder, itself under a folder with a space and ü."""
    root = tmp_path_factory.mktemp("names")
    results = {}
    for i, name in enumerate(HOSTILE_NAMES):
        out = root / "out dir ü" / f"case{i}"
        results[name] = (out, export(_parts(), out, name))
    return root, results


def test_nothing_is_written_outside_the_output_folder(exported):
    root, results = exported
    assert [p.name for p in root.iterdir()] == ["out dir ü"]
    for name, (out, written) in results.items():
        files = [p for p in out.rglob("*") if p.is_file()]
        assert all(out in p.parents for p in files)
        assert all(SAFE_FILE.match(p.name) for p in files), [p.name for p in files]
        assert all(p == out / "assets" or out in p.parents for p in written.values())
        assert not [p for p in files if p.name.endswith(".tmp")]
        assert {p.relative_to(out).parts[0] for p in files} == {"assets", written["mjcf_scene"].name, written["mjcf"].name,
                                                               written["urdf"].name, written["gltf"].name}


def test_mjcf_compiles_with_the_title_escaped(exported):
    _, results = exported
    for name, (out, written) in results.items():
        model = mujoco.MjModel.from_xml_path(str(written["mjcf_scene"]))
        assert model.nmesh == 3 and model.ngeom == 1 + 1 + 2  # floor + the union visual + a collision per part
        assert etree.parse(str(written["mjcf"])).getroot().get("model") == HOSTILE_NAMES[name]
        obj = mujoco.MjModel.from_xml_path(str(written["mjcf"]))
        names = [obj.mesh(i).name for i in range(obj.nmesh)]
        assert all(SAFE_FILE.match(n) for n in names), names


def test_urdf_parses_and_loads_its_collision_meshes(exported):
    _, results = exported
    for name, (out, written) in results.items():
        root = etree.parse(str(written["urdf"])).getroot()
        assert root.get("name") == HOSTILE_NAMES[name]
        robot = yourdfpy.URDF.load(str(written["urdf"]), force_collision_mesh=False, build_collision_scene_graph=True,
                                   load_collision_meshes=True)
        volumes = sorted(g.volume for g in robot.collision_scene.geometry.values())
        np.testing.assert_allclose(volumes, sorted(p.volume for p in _parts()), rtol=1e-6)


def test_glb_reloads_with_the_title(exported):
    _, results = exported
    for name, (out, written) in results.items():
        assert len(read_parts(written["gltf"])) == 2
        data = written["gltf"].read_bytes()
        length = int.from_bytes(data[12:16], "little")
        doc = json.loads(data[20 : 20 + length])
        assert doc["scenes"][0]["name"] == HOSTILE_NAMES[name]


def test_glb_passes_the_khronos_validator(exported):
    node = shutil.which("node")
    if node is None or not VALIDATOR.is_dir():
        pytest.skip(f"node or gltf-validator missing (npm install --prefix .ci/node gltf-validator); "
                    f"node={node}, validator dir exists={VALIDATOR.is_dir()}")
    _, results = exported
    files = [str(written["gltf"]) for _, written in results.values()]
    run = subprocess.run([node, "-e", VALIDATE_JS, str(VALIDATOR), *files], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 0, run.stderr
    for path, issues in zip(files, json.loads(run.stdout)):
        assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, (path, issues["messages"])


# ------------------------------------------------------------------------------------ overwrite
def _cli(args: list[str], capsys) -> tuple[int, str]:
    code = main([str(a) for a in args])
    return code, capsys.readouterr().err


def test_export_command_replaces_outputs_only_with_overwrite(tmp_path, capsys):
    parts = tmp_path / "in" / "parts.glb"
    export(_parts(), parts.parent, "parts", formats=("gltf",))
    out = tmp_path / "out"
    assert _cli(["export", parts, "-o", out, "--density", "100"], capsys)[0] == 0
    before = _snapshot(out)
    code, err = _cli(["export", parts, "-o", out, "--density", "200"], capsys)
    assert code == 2 and err.count("\n") == 1 and "--overwrite" in err
    assert _snapshot(out) == before
    assert _cli(["export", parts, "-o", out, "--density", "200", "--overwrite"], capsys)[0] == 0
    after = _snapshot(out)
    assert set(after) == set(before) and after != before


@pytest.fixture(scope="module")
def small_scan(tmp_path_factory) -> Path:
    """A 4000-point scan of two boxes in a file whose name has spaces, unicode and XML specials."""
    cloud = sample_surface(get_solid("two_boxes"), 4000, noise=0.002, random_state=0)
    return save_ply(tmp_path_factory.mktemp("scan") / "<b&\"x\"> ü.ply", cloud.points, cloud.normals)


@pytest.mark.slow
def test_reconstruct_command_replaces_outputs_only_with_overwrite(small_scan, tmp_path, capsys):
    out = tmp_path / "out"
    code, err = _cli(["reconstruct", small_scan, "-o", out, "--quiet"], capsys)
    assert code == 0, err
    files = _snapshot(out)
    assert {p.suffix for p in files} >= {".json", ".png", ".xml", ".urdf", ".glb", ".obj"}
    assert all(out in p.parents for p in files)
    assert all(SAFE_FILE.match(p.name) for p in files), list(files)  # JSON and preview too
    mujoco.MjModel.from_xml_path(str(next(out.glob("*.scene.xml"))))

    code, err = _cli(["reconstruct", small_scan, "-o", out, "--quiet", "--seed", "1"], capsys)
    assert code == 2 and err.count("\n") == 1 and "--overwrite" in err
    assert _snapshot(out) == files

    # Only an asset of the set exists (another run's): still refused, and no JSON is written.
    other = tmp_path / "other"
    other.mkdir()
    stem = next(p.stem for p in files if p.suffix == ".urdf")
    (other / f"{stem}.urdf").write_text("<robot name='theirs'/>")
    code, err = _cli(["reconstruct", small_scan, "-o", other, "--quiet", "--no-preview"], capsys)
    assert code == 2 and "--overwrite" in err
    assert [p.name for p in other.iterdir()] == [f"{stem}.urdf"]

    code, err = _cli(["reconstruct", small_scan, "-o", out, "--quiet", "--seed", "1", "--overwrite"], capsys)
    assert code == 0, err
    assert set(_snapshot(out)) == set(files)


def test_export_api_refuses_before_writing_anything(tmp_path):
    export(_parts(), tmp_path, "parts", formats=("mjcf",))
    before = _snapshot(tmp_path)
    with pytest.raises(PolysimError, match="exists"):
        export(_parts(), tmp_path, "parts")  # the MJCF files exist; the URDF and glTF do not
    assert _snapshot(tmp_path) == before
