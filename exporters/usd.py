"""USD (``.usda``) for Isaac Sim and other UsdPhysics readers.

Layout (Z up, metres): the default prim ``/<name>`` is an Xform with ``PhysicsRigidBodyAPI`` and
``PhysicsMassAPI`` (the union's mass, centre of mass, principal inertia and axes);
``/<name>/collision/<part>`` holds one Mesh per convex part with ``PhysicsCollisionAPI`` and
``PhysicsMeshCollisionAPI`` (approximation ``convexHull``), purpose ``guide`` so it is not
rendered, bound to a physics material carrying the friction; ``/<name>/visual/<piece>`` holds
the visual meshes (display colour, texture coordinates) with no collision, each bound to a
``UsdPreviewSurface`` material whose base colour is its colour or its texture
(``assets/<name>_texNN.png``, shared with the other formats). A fixed object
(``freejoint=False``) gets ``kinematicEnabled``. The stage embeds its meshes: no part files.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .common import ASSETS, Prepared
from .files import atomic_write
from .options import ExportOptions

#: The stage embeds its meshes: no part files.
PART_FILES = False
#: ... but refers to the shared texture files.
TEXTURE_FILES = True


def planned(base: str, outdir: Path, options: ExportOptions) -> list[Path]:
    """The file :func:`write` makes for the safe name ``base``."""
    return [Path(outdir) / f"{base}.usda"]


def prim_name(name: str) -> str:
    """A USD prim identifier from a safe file name: ``-`` becomes ``_``, a leading digit gets ``_``."""
    ident = name.replace("-", "_")
    return f"_{ident}" if ident[:1].isdigit() else ident


def _quat(rot: np.ndarray):
    from pxr import Gf

    quat = Gf.Matrix3d(*[float(v) for v in rot.T.ravel()]).ExtractRotation().GetQuat()  # row vectors: R^T
    return Gf.Quatf(quat)


def _mesh(stage, path: str, vertices: np.ndarray, faces: np.ndarray):
    from pxr import UsdGeom, Vt

    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(vertices, dtype=np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.ascontiguousarray(faces, dtype=np.int32).ravel()))
    mesh.CreateSubdivisionSchemeAttr("none")
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    mesh.CreateExtentAttr([tuple(float(v) for v in lo), tuple(float(v) for v in hi)])
    return mesh


def usda_text(prep: Prepared, options: ExportOptions) -> str:
    """The stage as USDA text (deterministic: same parts and options, same text)."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics, UsdShade

    stage = Usd.Stage.CreateInMemory(f"{prep.base}.usda")
    top = f"/{prim_name(prep.base)}"
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, top)
    stage.SetDefaultPrim(root.GetPrim())
    root.GetPrim().SetMetadata("kind", "component")
    body = UsdPhysics.RigidBodyAPI.Apply(root.GetPrim())
    if not options.freejoint:
        body.CreateKinematicEnabledAttr(True)
    m = prep.mass
    moments, axes = m.principal()
    mass = UsdPhysics.MassAPI.Apply(root.GetPrim())
    mass.CreateMassAttr(float(m.mass))
    mass.CreateCenterOfMassAttr(Gf.Vec3f(*[float(v) for v in m.com]))
    mass.CreateDiagonalInertiaAttr(Gf.Vec3f(*[float(v) for v in moments]))
    mass.CreatePrincipalAxesAttr(_quat(axes))

    root.GetPrim().SetDisplayName(prep.title)
    looks = UsdGeom.Scope.Define(stage, f"{top}/materials")
    physics = UsdShade.Material.Define(stage, f"{looks.GetPath()}/physics")
    friction = UsdPhysics.MaterialAPI.Apply(physics.GetPrim())
    friction.CreateStaticFrictionAttr(float(options.friction[0]))
    friction.CreateDynamicFrictionAttr(float(options.friction[0]))
    friction.CreateRestitutionAttr(0.0)

    UsdGeom.Scope.Define(stage, f"{top}/collision")
    for name, part in zip(prep.names, prep.parts):
        mesh = _mesh(stage, f"{top}/collision/{prim_name(name)}", np.asarray(part.vertices), np.asarray(part.faces))
        mesh.CreatePurposeAttr(UsdGeom.Tokens.guide)
        UsdPhysics.CollisionAPI.Apply(mesh.GetPrim())
        UsdPhysics.MeshCollisionAPI.Apply(mesh.GetPrim()).CreateApproximationAttr(UsdPhysics.Tokens.convexHull)
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(
            physics, UsdShade.Tokens.weakerThanDescendants, "physics")

    UsdGeom.Scope.Define(stage, f"{top}/visual")
    for name, piece, texture in zip(prep.visual_names, prep.visual, prep.textures):
        mesh = _mesh(stage, f"{top}/visual/{prim_name(name)}", piece.vertices, piece.faces)
        mesh.CreateDisplayColorAttr([Gf.Vec3f(*piece.rgba[:3])])
        if piece.uv is not None:
            st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                         UsdGeom.Tokens.vertex)
            st.Set(piece.uv.astype(np.float32))
        look = _look(stage, f"{looks.GetPath()}/{prim_name(name)}", piece.rgba,
                     texture if piece.uv is not None else None)
        UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(look)
    return stage.GetRootLayer().ExportToString()


def _look(stage, path: str, rgba, texture: str | None):
    """A ``UsdPreviewSurface`` material: the colour, or the texture ``assets/<texture>.png`` read
    through the mesh's ``st`` coordinates."""
    from pxr import Gf, Sdf, UsdShade

    material = UsdShade.Material.Define(stage, path)
    surface = UsdShade.Shader.Define(stage, f"{path}/surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    surface.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    surface.CreateInput("opacity", Sdf.ValueTypeNames.Float).Set(float(rgba[3]))
    colour = surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    if texture is None:
        colour.Set(Gf.Vec3f(*[float(c) for c in rgba[:3]]))
    else:
        reader = UsdShade.Shader.Define(stage, f"{path}/st")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
        image = UsdShade.Shader.Define(stage, f"{path}/texture")
        image.CreateIdAttr("UsdUVTexture")
        image.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(f"./{ASSETS}/{texture}.png"))
        image.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set("sRGB")
        image.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
        colour.ConnectToSource(image.ConnectableAPI(), "rgb")
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    return material


def write(prep: Prepared, outdir: Path, options: ExportOptions) -> dict[str, Path]:
    """Write ``<name>.usda`` (its textures are shared files, written by ``exporters.export``);
    returns ``{"usd": path}``."""
    path = Path(outdir) / f"{prep.base}.usda"
    atomic_write(path, usda_text(prep, options))
    return {"usd": path}
