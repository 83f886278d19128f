"""USD export judged by usd-core: the stage opens, every prim carries the UsdPhysics schemas Isaac
Sim reads, and usd-core's validators (what ``usdchecker`` runs) report no errors."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pybullet_data
import pytest

from exporters import ExportOptions, export, union_mass_properties
from polysim.evaluation.shapes import get_solid

pxr = pytest.importorskip("pxr")  # usd-core is a dependency; this only names it
from pxr import Usd, UsdGeom, UsdPhysics, UsdShade, UsdValidation  # noqa: E402


def _parts(name: str = "table"):
    return [p.mesh() for p in get_solid(name).parts]


def validation_errors(stage) -> list[str]:
    """Every validator usd-core registers (the compliance checks ``usdchecker`` runs), on ``stage``."""
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    assert len(validators) >= 20  # the physics, geometry, shading and package checks are there
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    return [f"{e.GetName()}: {e.GetMessage()}" for e in errors]


def test_stage_has_a_rigid_body_one_convex_collider_per_part_and_a_visual(tmp_path):
    parts = _parts()
    written = export(parts, tmp_path, "table", formats="usd", options=ExportOptions(density=800.0, friction=(0.7, 0, 0)))
    assert set(written) == {"usd"} and written["usd"].suffix == ".usda"
    stage = Usd.Stage.Open(str(written["usd"]))
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0 and UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    root = stage.GetDefaultPrim()
    assert root.GetPath() == "/table"
    assert root.HasAPI(UsdPhysics.RigidBodyAPI) and root.HasAPI(UsdPhysics.MassAPI)
    props = union_mass_properties(parts, density=800.0)
    mass = UsdPhysics.MassAPI(root)
    assert mass.GetMassAttr().Get() == pytest.approx(props.mass, rel=1e-6)
    np.testing.assert_allclose(mass.GetCenterOfMassAttr().Get(), props.com, atol=1e-6)
    np.testing.assert_allclose(sorted(mass.GetDiagonalInertiaAttr().Get()), props.principal()[0], rtol=1e-5)

    colliders = [p for p in stage.Traverse() if p.HasAPI(UsdPhysics.CollisionAPI)]
    assert [p.GetName() for p in colliders] == [f"table_part{i:02d}" for i in range(len(parts))]
    for prim, part in zip(colliders, parts):
        assert prim.IsA(UsdGeom.Mesh) and prim.GetParent().GetPath() == "/table/collision"
        assert prim.HasAPI(UsdPhysics.MeshCollisionAPI)
        assert UsdPhysics.MeshCollisionAPI(prim).GetApproximationAttr().Get() == UsdPhysics.Tokens.convexHull
        assert UsdGeom.Imageable(prim).GetPurposeAttr().Get() == UsdGeom.Tokens.guide  # not rendered
        points = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get())
        assert len(points) == len(part.vertices)
        material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial("physics")
        assert UsdPhysics.MaterialAPI(material.GetPrim()).GetStaticFrictionAttr().Get() == pytest.approx(0.7)
    visuals = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh) and p.GetParent().GetName() == "visual"]
    assert len(visuals) == 1 and not visuals[0].HasAPI(UsdPhysics.CollisionAPI)
    assert validation_errors(stage) == []


def test_validators_do_catch_a_broken_stage():
    stage = Usd.Stage.CreateInMemory()  # no up axis, no metersPerUnit, no default prim
    UsdGeom.Mesh.Define(stage, "/loose")
    assert validation_errors(stage)


def test_fixed_object_is_kinematic_and_bytes_repeat(tmp_path):
    a = export(_parts("l_bracket"), tmp_path / "a", "b", formats="usd", options=ExportOptions(freejoint=False))
    b = export(_parts("l_bracket"), tmp_path / "b", "b", formats="usd", options=ExportOptions(freejoint=False))
    assert a["usd"].read_bytes() == b["usd"].read_bytes()
    stage = Usd.Stage.Open(str(a["usd"]))
    assert UsdPhysics.RigidBodyAPI(stage.GetDefaultPrim()).GetKinematicEnabledAttr().Get() is True


def test_hostile_names_become_valid_prim_paths(tmp_path):
    written = export(_parts("l_bracket"), tmp_path, '3d-scan <ü> "x"', formats="usd")
    stage = Usd.Stage.Open(str(written["usd"]))
    root = stage.GetDefaultPrim()
    assert root.GetName() == "_3d-scan_u_x".replace("-", "_") and root.GetDisplayName() == '3d-scan <ü> "x"'
    assert len([p for p in stage.Traverse() if p.HasAPI(UsdPhysics.CollisionAPI)]) == 2
    assert validation_errors(stage) == []


TRAY = Path(pybullet_data.getDataPath()) / "tray" / "tray_textured.obj"


@pytest.mark.skipif(not TRAY.is_file(), reason="pybullet_data has no textured tray")
def test_a_textured_visual_gets_a_preview_surface_reading_its_texture(tmp_path):
    parts = _parts("l_bracket")
    written = export(parts, tmp_path, "tray", formats="usd", options=ExportOptions(visual=TRAY))
    assert sorted(p.name for p in (tmp_path / "assets").iterdir()) == ["tray_tex00.png"]  # nothing else
    stage = Usd.Stage.Open(str(written["usd"]))
    visuals = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh) and "/visual/" in str(p.GetPath())]
    assert len(visuals) == 5
    for prim in visuals:
        material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
        surface = material.ComputeSurfaceSource()[0]
        assert surface.GetIdAttr().Get() == "UsdPreviewSurface"
        source = surface.GetInput("diffuseColor").GetConnectedSources()[0][0].source
        texture = UsdShade.Shader(source.GetPrim())
        assert texture.GetIdAttr().Get() == "UsdUVTexture"
        resolved = texture.GetInput("file").Get().resolvedPath
        assert resolved and os.path.samefile(resolved, tmp_path / "assets" / "tray_tex00.png")
        assert UsdGeom.PrimvarsAPI(prim).GetPrimvar("st").Get() is not None
    assert validation_errors(stage) == []
    # untextured pieces get their colour as a plain preview surface
    plain = export(parts, tmp_path / "plain", "part", formats="usd")
    stage = Usd.Stage.Open(str(plain["usd"]))
    (prim,) = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh) and "/visual/" in str(p.GetPath())]
    surface = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0].ComputeSurfaceSource()[0]
    assert surface.GetInput("diffuseColor").Get() is not None and not (tmp_path / "plain" / "assets").exists()
