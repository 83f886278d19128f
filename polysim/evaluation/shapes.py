"""CAD-like test solids with known convex parts, and a surface sampler with ground truth.

Every solid is a small union of convex polytopes (parts may overlap) whose part count is the minimum
the shape needs, so a reconstruction can be scored on parts found, volume IoU and surface distance.
Sizes are in metres and deliberately not unit cubes: aspect ratios differ between solids.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import manifold3d
import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from polysim.geometry.cloud import PointCloud
from polysim.errors import PolysimError
from polysim.geometry.polytope import Polytope, manifold_to_trimesh, merge_planes, union_manifold

#: Relative tolerance (fraction of the diagonal, and of a unit normal) for "lies on this plane".
PLANE_TOLERANCE = 1e-6


@dataclass(frozen=True, eq=False)
class TestSolid:
    """A named solid made of convex parts; its ground truth is the union of the parts.

    Attributes:
        name: identifier (a key of ``SOLIDS`` for the library's solids).
        parts: the convex parts, each a bounded non-empty ``Polytope``; they may overlap.
    """

    __test__ = False  # not a pytest test class despite the name

    name: str
    parts: tuple[Polytope, ...]

    def __post_init__(self) -> None:
        parts = tuple(self.parts)
        if not parts or not all(isinstance(p, Polytope) for p in parts):
            raise PolysimError(f"{self.name}: a test solid needs at least one Polytope part")
        for i, part in enumerate(parts):
            if not part.is_bounded or part.is_empty:
                raise PolysimError(f"{self.name}: part {i} is unbounded or empty")
        object.__setattr__(self, "parts", parts)

    @cached_property
    def _union(self) -> manifold3d.Manifold:
        return union_manifold(self.parts)

    @cached_property
    def _union_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        mesh = manifold_to_trimesh(self._union)
        return np.asarray(mesh.vertices), np.asarray(mesh.faces)

    def union_mesh(self) -> trimesh.Trimesh:
        """A new outward-wound trimesh of the union's boundary (faces buried in overlaps removed)."""
        verts, faces = self._union_arrays
        return trimesh.Trimesh(verts.copy(), faces.copy(), process=False)

    @property
    def volume(self) -> float:
        """Volume of the union (overlaps counted once), cubic input units."""
        return float(self._union.volume())

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) axis-aligned bounding box of the solid."""
        verts = np.vstack([p.vertices for p in self.parts])
        return np.stack([verts.min(0), verts.max(0)])

    @property
    def diagonal(self) -> float:
        """Bounding-box diagonal: the size noise and tolerances are relative to."""
        lo, hi = self.bounds
        return float(np.linalg.norm(hi - lo))

    @property
    def part_count(self) -> int:
        """Number of convex parts (the minimum this shape needs)."""
        return len(self.parts)

    @cached_property
    def _surface(self) -> tuple[np.ndarray, np.ndarray]:
        """(distinct boundary planes (k, 4), plane index of each union-mesh triangle)."""
        diag = self.diagonal
        candidates = merge_planes(np.vstack([p.without_redundant().planes for p in self.parts]), diag, PLANE_TOLERANCE)
        verts, faces = self._union_arrays
        tri = verts[faces]
        normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area2 = np.linalg.norm(normals, axis=1)
        normals /= np.maximum(area2, 1e-300)[:, None]
        centres = tri.mean(axis=1)
        off = np.abs(candidates[None, :, 3] - centres @ candidates[:, :3].T) / diag
        along = normals @ candidates[:, :3].T
        match = (off <= 10 * PLANE_TOLERANCE) & (along >= 1.0 - 1e-4)
        score = np.where(match, off, np.inf)
        label = np.where(np.isfinite(score.min(axis=1)), score.argmin(axis=1), -1)
        if np.any((label < 0) & (area2 > 1e-12 * diag**2)):
            raise PolysimError(f"{self.name}: union boundary triangles lie on no part plane")
        # planes carried only by numerical slivers are not surface planes; their slivers get -1
        carried = np.bincount(label[label >= 0], weights=0.5 * area2[label >= 0], minlength=len(candidates))
        used = np.flatnonzero(carried > 1e-9 * diag**2)
        remap = np.full(len(candidates) + 1, -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        return candidates[used], remap[label]

    @property
    def surface_planes(self) -> np.ndarray:
        """(k, 4) the distinct planes that carry the union's boundary (unit outward normals)."""
        return self._surface[0].copy()

    def transformed(self, transform: np.ndarray) -> "TestSolid":
        """The solid moved by a 4x4 rigid (or similarity) transform; same name and part order."""
        return TestSolid(self.name, tuple(p.transformed(transform) for p in self.parts))


# ---------------------------------------------------------------------- the library
def _box(lo, hi) -> Polytope:
    return Polytope.box(np.asarray(lo, float), np.asarray(hi, float))


def _prism(profile_xz: np.ndarray, y0: float, y1: float) -> Polytope:
    """A prism along y over a convex polygon given in the x-z plane."""
    prof = np.asarray(profile_xz, dtype=float)
    pts = np.vstack([np.c_[prof[:, 0], np.full(len(prof), y), prof[:, 1]] for y in (y0, y1)])
    return Polytope.from_points(pts)


def box() -> TestSolid:
    """A single 0.6 x 0.4 x 0.25 box (1 part)."""
    return TestSolid("box", (_box([0, 0, 0], [0.6, 0.4, 0.25]),))


def l_bracket() -> TestSolid:
    """An L-shaped bracket: a long base plate and an upright plate overlapping at the corner (2 parts)."""
    return TestSolid("l_bracket", (_box([0, 0, 0], [0.8, 0.3, 0.15]), _box([0, 0, 0], [0.15, 0.3, 0.6])))


def t_shape() -> TestSolid:
    """A T: a horizontal bar on a centred stem that reaches into it (2 parts)."""
    return TestSolid("t_shape", (_box([0, 0, 0.5], [0.9, 0.2, 0.7]), _box([0.35, 0, 0], [0.55, 0.2, 0.6])))


def u_channel() -> TestSolid:
    """A U-channel: a base plate with two side walls standing on it (3 parts)."""
    return TestSolid(
        "u_channel",
        (
            _box([0, 0, 0], [0.5, 1.2, 0.08]),
            _box([0, 0, 0], [0.08, 1.2, 0.35]),
            _box([0.42, 0, 0], [0.5, 1.2, 0.35]),
        ),
    )


def stairs() -> TestSolid:
    """Three steps: towers of rising height, each from its step to the back wall (3 parts)."""
    return TestSolid(
        "stairs", tuple(_box([0.3 * k, 0, 0], [0.9, 0.5, 0.18 * (k + 1)]) for k in range(3))
    )


def house() -> TestSolid:
    """A box house with a prism roof whose eaves overhang the walls on both sides (2 parts).

    The walls reach into the roof (parts overlap rather than touch, so the union stays clean
    under any transform)."""
    walls = _box([0, 0, 0], [1.0, 0.7, 0.55])
    roof = _prism(np.array([[-0.1, 0.5], [1.1, 0.5], [0.5, 0.85]]), 0.0, 0.7)
    return TestSolid("house", (walls, roof))


def table() -> TestSolid:
    """A table: a thin top on four square legs that reach into it (5 parts)."""
    top = _box([0, 0, 0.7], [1.2, 0.7, 0.75])
    legs = tuple(
        _box([x, y, 0], [x + 0.06, y + 0.06, 0.72]) for x in (0.04, 1.1) for y in (0.04, 0.6)
    )
    return TestSolid("table", (top,) + legs)


def chair() -> TestSolid:
    """A sled-style chair: seat, backrest and two side panels as legs (4 parts)."""
    return TestSolid(
        "chair",
        (
            _box([0, 0, 0.42], [0.45, 0.45, 0.47]),
            _box([0, 0.40, 0.42], [0.45, 0.45, 0.95]),
            _box([0, 0.02, 0], [0.04, 0.43, 0.44]),
            _box([0.41, 0.02, 0], [0.45, 0.43, 0.44]),
        ),
    )


def two_boxes() -> TestSolid:
    """Two disjoint boxes of different sizes, 0.2 apart (2 parts)."""
    return TestSolid("two_boxes", (_box([0, 0, 0], [0.4, 0.3, 0.3]), _box([0.6, 0.05, 0], [0.75, 0.25, 0.5])))


def hex_prism() -> TestSolid:
    """A regular hexagonal prism (circumradius 0.3, height 0.5); side planes are non-axis (1 part)."""
    ang = np.arange(6) * np.pi / 3
    ring = np.c_[0.3 * np.cos(ang), 0.3 * np.sin(ang)]
    pts = np.vstack([np.c_[ring, np.full(6, z)] for z in (0.0, 0.5)])
    return TestSolid("hex_prism", (Polytope.from_points(pts),))


def ramp() -> TestSolid:
    """A plinth with a wedge rising along it to a vertical drop: a sloped, non-axis plane (2 parts).

    The wedge reaches down into the plinth (overlap, not contact)."""
    plinth = _box([0, 0, 0], [1.0, 0.4, 0.2])
    wedge = _prism(np.array([[0.2, 0.1], [0.8, 0.1], [0.8, 0.5], [0.2, 0.2]]), 0.0, 0.4)
    return TestSolid("ramp", (plinth, wedge))


def tilted_l_bracket() -> TestSolid:
    """The L-bracket rotated 35 degrees about the axis (1, 2, 0.5) and moved: no axis-aligned plane."""
    mat = np.eye(4)
    mat[:3, :3] = Rotation.from_rotvec(np.radians(35.0) * np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5])).as_matrix()
    mat[:3, 3] = [0.3, -0.2, 0.5]
    return TestSolid("tilted_l_bracket", l_bracket().transformed(mat).parts)


SOLIDS: dict[str, Callable[[], TestSolid]] = {
    "box": box,
    "l_bracket": l_bracket,
    "t_shape": t_shape,
    "u_channel": u_channel,
    "stairs": stairs,
    "house": house,
    "table": table,
    "chair": chair,
    "two_boxes": two_boxes,
    "hex_prism": hex_prism,
    "ramp": ramp,
    "tilted_l_bracket": tilted_l_bracket,
}


# ---------------------------------------------------------------------- the frontier (issue 17)
# Larger scenes than the judged twelve: tens of parts, up to ~100 planes, thin walls. They live in
# ``FRONTIER``, not ``SOLIDS``, so the judged benchmark and the tests iterating ``SOLIDS`` stay put.
def staircase() -> TestSolid:
    """Twelve steps: towers of rising height, each from its step to the back wall (12 parts)."""
    run, rise = 0.1, 0.06
    return TestSolid(
        "staircase", tuple(_box([run * k, 0, 0], [12 * run, 0.5, rise * (k + 1)]) for k in range(12))
    )


def shelf_grid() -> TestSolid:
    """A 4 x 4 open shelf: five full-height and five full-width boards, 2.5% of the width thick
    (10 parts: a convex part holding points of two different boards would cross a compartment)."""
    size, depth, t = 1.2, 0.3, 0.03
    at = np.linspace(0.0, size - t, 5)
    uprights = tuple(_box([x, 0, 0], [x + t, depth, size]) for x in at)
    shelves = tuple(_box([0, 0, z], [size, depth, z + t]) for z in at)
    return TestSolid("shelf_grid", uprights + shelves)


def city_block() -> TestSolid:
    """A podium with a 5 x 4 grid of towers of different heights and footprints, four of them with
    a narrower setback tier on top (25 parts, about 100 planes)."""
    lot, plinth = 0.4, 0.06
    rng = np.random.default_rng(17)  # fixed: the solid is the same on every call
    heights = np.round(rng.uniform(0.2, 0.9, size=20), 3)
    widths = np.round(rng.uniform(0.2, 0.32, size=(20, 2)), 3)
    parts = [_box([0, 0, 0], [5 * lot, 4 * lot, plinth])]
    setbacks = []
    for k in range(20):
        i, j = divmod(k, 4)
        lo = np.array([i * lot + (lot - widths[k, 0]) / 2, j * lot + (lot - widths[k, 1]) / 2, plinth / 2])
        hi = np.array([lo[0] + widths[k, 0], lo[1] + widths[k, 1], heights[k]])
        parts.append(_box(lo, hi))
        if k % 5 == 2:  # towers 2, 7, 12, 17: a tier inset by a quarter of the footprint
            inset = (hi[:2] - lo[:2]) / 4
            setbacks.append(_box([*(lo[:2] + inset), hi[2] - 0.01], [*(hi[:2] - inset), hi[2] + 0.15]))
    return TestSolid("city_block", tuple(parts + setbacks))


def thin_box() -> TestSolid:
    """An open-top box whose floor and walls are 1% of the diagonal thick (5 parts)."""
    lx, ly, lz = 1.0, 0.8, 0.5
    t = 0.01 * float(np.sqrt(lx**2 + ly**2 + lz**2))
    return TestSolid(
        "thin_box",
        (
            _box([0, 0, 0], [lx, ly, t]),
            _box([0, 0, 0], [t, ly, lz]),
            _box([lx - t, 0, 0], [lx, ly, lz]),
            _box([0, 0, 0], [lx, t, lz]),
            _box([0, ly - t, 0], [lx, ly, lz]),
        ),
    )


def slotted_plate() -> TestSolid:
    """A plate with three through-slots: a bar along each long edge and four strips between and
    beside the slots (6 parts)."""
    lx, ly, t = 1.0, 0.6, 0.04
    y0, y1, width = 0.12, 0.48, 0.08
    starts = np.array([0.22, 0.46, 0.70])  # slot x ranges [s, s + width]
    edges = np.r_[0.0, np.c_[starts, starts + width].ravel(), lx].reshape(-1, 2)
    bars = (_box([0, 0, 0], [lx, y0, t]), _box([0, y1, 0], [lx, ly, t]))  # the strips overlap them
    strips = tuple(_box([a, 0, 0], [b, ly, t]) for a, b in edges)
    return TestSolid("slotted_plate", bars + strips)


def arch_bridge() -> TestSolid:
    """A deck over four piers with three arched spans, each arch a polyline of four chords (13
    parts: the deck, whose ends overhang the outer piers, four piers and eight arch pieces).

    Within one span the region above a polygonal arch is convex only above one chord, but a
    descending chord of one span and an ascending chord of the next bound one convex piece: above
    the pier between them the lower edge of the piece's hull dips into solid stone. So the second
    half of each span pairs with the first half of the next (outer chord with outer chord, inner
    with inner), and only the first half of the first span and the second half of the last stand
    alone: 2 + 2 + 2 + 2 pieces. Fewer cannot do: a convex part touches at most one chord of a
    span and at most two neighbouring spans (a descending chord, then an ascending one); a pier's
    foot shares a convex part with no arch piece, no other pier's foot and no underside corner of
    the deck's overhangs, and those corners share one with no arch piece.

    Neighbouring pieces reach a little past each other along their chords, and the first and last
    chord of a span into the piers, so parts overlap rather than touch."""
    width, deck_lo, deck_hi, pier, span = 0.3, 0.5, 0.58, 0.08, 0.4
    spring, crown, over = 0.2, 0.44, 0.1
    x = over
    piers = []
    for _ in range(4):
        piers.append(_box([x, 0, 0], [x + pier, width, deck_hi]))
        x += pier + span
    parts = [_box([0, 0, deck_lo], [x - span + over, width, deck_hi])] + piers
    u = np.linspace(0.0, 1.0, 5)
    chords = []  # per span, the x-z profile above each of its four chords
    for k in range(3):
        a = over + pier + k * (pier + span)
        xs = a + span * u
        zs = spring + (crown - spring) * np.sin(np.pi * u)  # concave: the opening is convex
        profiles = []
        for m in range(4):
            slope = (zs[m + 1] - zs[m]) / (xs[m + 1] - xs[m])
            reach = pier / 2 if m in (0, 3) else 0.01
            xa = xs[m] - (reach if m == 0 else 0.01)
            xb = xs[m + 1] + (reach if m == 3 else 0.01)
            za, zb = zs[m] + slope * (xa - xs[m]), zs[m] + slope * (xb - xs[m])
            profiles.append(np.array([[xa, za], [xb, zb], [xb, deck_hi], [xa, deck_hi]]))
        chords.append(profiles)
    pieces = [chords[0][0], chords[0][1]]
    for k in range(2):  # chord 3 of span k with chord 0 of span k + 1, chord 2 with chord 1
        pieces += [np.vstack([chords[k][3], chords[k + 1][0]]), np.vstack([chords[k][2], chords[k + 1][1]])]
    pieces += [chords[2][2], chords[2][3]]
    parts += [_prism(profile, 0.0, width) for profile in pieces]
    return TestSolid("arch_bridge", tuple(parts))


FRONTIER: dict[str, Callable[[], TestSolid]] = {
    "staircase": staircase,
    "shelf_grid": shelf_grid,
    "city_block": city_block,
    "thin_box": thin_box,
    "slotted_plate": slotted_plate,
    "arch_bridge": arch_bridge,
}


def get_solid(name: str) -> TestSolid:
    """The library solid called ``name`` (judged ``SOLIDS`` or ``FRONTIER``); PolysimError naming
    the valid ones otherwise."""
    factory = SOLIDS.get(name) or FRONTIER.get(name)
    if factory is None:
        raise PolysimError(f"unknown test solid {name!r}; valid: {', '.join([*SOLIDS, *FRONTIER])}")
    return factory()


# ---------------------------------------------------------------------- sampling
def sample_surface(
    solid: TestSolid,
    n_points: int,
    noise: float = 0.0,
    outliers: float = 0.0,
    random_state: int | np.random.Generator | None = 0,
) -> PointCloud:
    """A point cloud of the union's boundary with outward normals and the true labels.

    Surface points are uniform by area on the union's boundary (never on faces buried inside other
    parts), exactly on their plane before noise. Args:
        n_points: total number of points (surface points plus outliers).
        noise: standard deviation of isotropic Gaussian noise added to surface points, as a fraction
            of ``solid.diagonal`` (normals stay the exact plane normals).
        outliers: fraction of the ``n_points`` that are outliers, uniform in the bounding box grown
            by 5% of the diagonal on every side, with random unit normals.
        random_state: seed or Generator; the same seed gives the same cloud byte for byte.
    Returns a PointCloud with ``plane_labels`` (index into ``plane_equations = surface_planes``,
    -1 for outliers), ``meta["part_labels"]`` (the part whose boundary the point lies on; the first
    such part where several coincide; -1 for outliers) and ``meta["noise"]``, ``meta["outliers"]``.
    Point order is shuffled.
    """
    n_points = int(n_points)
    if n_points < 1 or not (0.0 <= outliers <= 1.0) or not noise >= 0.0:
        raise PolysimError(
            f"{solid.name}: sample_surface needs n_points >= 1, noise >= 0, 0 <= outliers <= 1 "
            f"(got {n_points}, {noise}, {outliers})"
        )
    rng = np.random.default_rng(random_state)
    n_out = int(round(outliers * n_points))
    n_surf = n_points - n_out
    planes, face_plane = solid._surface
    verts, faces = solid._union_arrays
    pts, face = sample_triangles(verts, faces, n_surf, rng, exclude=face_plane < 0)  # slivers excluded
    labels = face_plane[face]
    normals = planes[labels, :3].copy()
    pts -= (np.einsum("ij,ij->i", pts, normals) - planes[labels, 3])[:, None] * normals  # onto the plane
    part_sd = np.stack([p.signed_distance(pts) for p in solid.parts], axis=1)  # loop over parts (few)
    parts = np.argmax(part_sd, axis=1)  # on the union boundary every part has sd <= 0; its own has 0
    pts += rng.normal(scale=noise * solid.diagonal, size=pts.shape)

    lo, hi = solid.bounds
    margin = 0.05 * solid.diagonal
    out_pts = rng.uniform(lo - margin, hi + margin, size=(n_out, 3))
    out_nrm = rng.normal(size=(n_out, 3))
    out_nrm /= np.linalg.norm(out_nrm, axis=1)[:, None]

    order = rng.permutation(n_points)
    all_pts = np.vstack([pts, out_pts])[order]
    all_nrm = np.vstack([normals, out_nrm])[order]
    all_lab = np.r_[labels, np.full(n_out, -1)][order]
    all_parts = np.r_[parts, np.full(n_out, -1)][order]
    return PointCloud(
        all_pts,
        all_nrm,
        all_lab,
        planes.copy(),
        solid.name,
        {"part_labels": all_parts.astype(np.int64), "noise": float(noise), "outliers": float(outliers)},
    )


def sample_from_viewpoint(
    solid: TestSolid,
    n_points: int,
    viewpoint: np.ndarray,
    noise: float = 0.0,
    random_state: int | np.random.Generator | None = 0,
) -> PointCloud:
    """A single-viewpoint scan of ``solid``: the points of :func:`sample_surface` (``n_points`` drawn
    on the whole surface, no outliers) that a scanner at ``viewpoint`` (input units) sees, i.e.
    whose face turns towards it and whose line of sight to it passes through no part. The faces
    turned away and the ones hidden behind others are missing, as in one depth camera frame.
    ``meta["viewpoint"]`` keeps the viewpoint; ``noise`` is added after the visibility test."""
    rng = np.random.default_rng(random_state)
    clean = sample_surface(solid, n_points, 0.0, 0.0, rng)
    eye = np.asarray(viewpoint, dtype=np.float64).reshape(3)
    start = clean.points + 1e-6 * solid.diagonal * clean.normals  # just off the surface
    ray = eye - start
    seen = np.einsum("ij,ij->i", clean.normals, ray) > 0.0
    for part in solid.parts:  # a loop over the (few) parts: the segment start -> eye against each
        a, b = part.planes[:, :3], part.planes[:, 3]
        num = b[None, :] - start @ a.T  # the segment start + t * ray is inside plane i while t * den <= num
        den = ray @ a.T
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = num / den
        low = np.max(np.where(den < 0.0, ratio, -np.inf), axis=1, initial=0.0)
        high = np.min(np.where(den > 0.0, ratio, np.inf), axis=1, initial=1.0)
        parallel_out = np.any((den == 0.0) & (num < 0.0), axis=1)
        seen &= ~((high - low > 1e-9) & ~parallel_out)
    points = clean.points[seen] + rng.normal(scale=noise * solid.diagonal, size=(int(seen.sum()), 3))
    return PointCloud(points, clean.normals[seen], clean.plane_labels[seen], clean.plane_equations, solid.name,
                      {"part_labels": clean.meta["part_labels"][seen], "noise": float(noise), "outliers": 0.0,
                       "viewpoint": eye.tolist()})


def sample_triangles(
    vertices: np.ndarray,
    faces: np.ndarray,
    n_points: int,
    rng: np.random.Generator,
    exclude: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(points (n, 3), face index (n,)): uniform by area on a triangle mesh's surface.

    ``exclude`` is an optional (f,) bool mask of faces never sampled.
    """
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if exclude is not None:
        area[exclude] = 0.0
    if len(tri) == 0 or not area.sum() > 0:
        raise PolysimError("sampling: the mesh has no surface area")
    face = rng.choice(len(tri), size=int(n_points), p=area / area.sum())
    r1, r2 = rng.random(len(face)), rng.random(len(face))
    s = np.sqrt(r1)  # (1 - s, s(1 - r2), s r2) is uniform on the triangle
    t = tri[face]
    pts = t[:, 0] * (1 - s)[:, None] + t[:, 1] * (s * (1 - r2))[:, None] + t[:, 2] * (s * r2)[:, None]
    return pts, face


def random_rigid_transform(random_state: int | np.random.Generator | None = 0, size: float = 1.0) -> np.ndarray:
    """(4, 4) a uniformly random rotation and a translation uniform in the cube ``[-size, size]^3``.

    ``size`` is in input units, typically the solid's diagonal.
    """
    rng = np.random.default_rng(random_state)
    mat = np.eye(4)
    mat[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    mat[:3, 3] = rng.uniform(-size, size, size=3)
    return mat
