"""Export settings shared by every format."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from polysim.errors import PolysimError, require_number


@dataclass(frozen=True)
class ExportOptions:
    """How convex parts become simulator assets. Every format is written in metres.

    scale: metres per input length unit (``units.metres_per_unit``: 1 for m, 0.001 for mm); the
        parts (and the visual) are scaled by it before anything is computed or written.
    density: kg/m³ of the union, used when ``mass`` is None (1000 = water).
    mass: total mass in kg; overrides ``density``.
    friction: MuJoCo (sliding, torsional, rolling) coefficients; URDF (pybullet ``<contact>``,
        Gazebo ``mu1``/``mu2``), glTF and USD use the sliding one, pybullet also the other two.
    condim: MuJoCo contact dimensionality (1, 3, 4 or 6).
    margin: MuJoCo collision margin in metres (0 = contacts only on penetration).
    max_hull_vertices: vertices per part at most, written as MuJoCo's ``maxhullvert`` (None = no limit).
    freejoint: give the MJCF body a free joint (a loose object) rather than welding it to the world.
    drop_height: gap between the object's lowest point and the floor in ``<name>.scene.xml``, as a
        fraction of the bounding-box diagonal (the object file keeps its body at its own origin).
    mesh_format: "obj" or "stl" for the part files under ``assets/``.
    package: if set, the output folder is the ROS package of that name: ``package.xml`` is written
        and URDF mesh paths are ``package://<package>/assets/...``; else relative.
    visual: a mesh file (OBJ+MTL, glTF, ...) to show instead of the union of the parts, in the
        parts' frame and input units.
    ucx: name glTF collider nodes ``UCX_<name>_NN`` (Unreal's convention) and add a render node.
    hull: write each part's convex hull (default); False writes the meshes as given.
    overwrite: replace existing outputs; otherwise an existing output is an error.
    """

    scale: float = 1.0
    density: float = 1000.0
    mass: float | None = None
    friction: tuple[float, float, float] = (1.0, 0.005, 0.0001)
    condim: int = 3
    margin: float = 0.0
    max_hull_vertices: int | None = None
    freejoint: bool = True
    drop_height: float = 0.1
    mesh_format: str = "obj"
    package: str | None = None
    visual: Path | None = None
    ucx: bool = False
    hull: bool = True
    overwrite: bool = False

    def __post_init__(self) -> None:
        require_number(self.density, "density", 0, low_ok=False)
        if self.mass is not None:
            require_number(self.mass, "mass", 0, low_ok=False)
        if not isinstance(self.friction, (tuple, list)) or len(self.friction) != 3:
            raise PolysimError(f"friction must be 3 numbers (sliding, torsional, rolling), got {self.friction!r}")
        for value in self.friction:
            require_number(value, "friction", 0)
        if self.condim not in (1, 3, 4, 6) or isinstance(self.condim, bool):
            raise PolysimError(f"condim must be 1, 3, 4 or 6, got {self.condim!r}")
        require_number(self.margin, "margin", 0)
        if self.max_hull_vertices is not None:  # MuJoCo refuses fewer than 4
            require_number(self.max_hull_vertices, "max_hull_vertices", 4, integer=True)
        require_number(self.drop_height, "drop_height", 0)
        require_number(self.scale, "scale", 0, low_ok=False)
        if self.mesh_format not in ("obj", "stl"):
            raise PolysimError(f"mesh format must be 'obj' or 'stl', got {self.mesh_format!r}")
