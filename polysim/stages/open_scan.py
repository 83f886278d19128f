"""Open scans: a ground sheet under the object and sides the scanner never saw, closed by assumption.

A LiDAR building has a roof and a few wall points but no floor; a house scanned on a ground sheet
(``toy_data.bvg``) stands on one sheet with nothing under the house. Seen along the vertical
(+z is up, as in LiDAR and in MuJoCo), a closed solid has at least two sheets in every column
through it; a column that holds a single sheet is open on one side. This module finds

* the **ground**: single-sheet, near-horizontal points in the lowest band of the cloud (the sheet
  the object stands on, seen from above only). They are not the object; its floor is their height;
* an **open bottom**: most near-horizontal points above that band are single-sheet (a roof with
  nothing below it);

and closes such a cloud with assumed samples: a floor over the object's footprint (its points
projected to the ground, holes filled) at the floor height, walls from the footprint's rim
down to the floor (LiDAR walls are sparse, with gaps wider than a target volume closes) and step
walls between roofs of different heights (LiDAR sees a row of points of those). The solid this
closes, each footprint column from the floor to its highest point (:class:`Columns`), orients the
scanned points and is inside the target volume. A single-viewpoint scan from above is open at the
bottom in the same way, and the wall faces it never saw are named in the summary.
Every later stage then sees a closed solid, and :class:`OpenScan` says which sides were assumed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from polysim.errors import PolysimError
from polysim.geometry.cloud import PointCloud
from polysim.io.normals import NormalConfig, estimate_normals, mean_spacing, orientation_signs, unit_vectors


@dataclass(frozen=True)
class OpenScanConfig:
    """How open scans are found and closed. Lengths are fractions of the cloud's diagonal unless named
    in point spacings.

    Attributes:
        enabled: look for a ground sheet and an open bottom at all.
        horizontal: a point is on a near-horizontal sheet when its normal line is within this many
            degrees of the vertical.
        sheet_spacings, min_sheet_gap: two points of one column are on different sheets when one
            lies farther than ``max(sheet_spacings * spacing, min_sheet_gap * diagonal)`` from the
            other's tangent plane.
        column_spacings: radius of a column around a point (point spacings).
        ground_band: the ground is searched in the lowest ``ground_band`` of the cloud's height.
        min_ground: a ground sheet holds at least this share of the points.
        min_open: the bottom is open when at least this share of the near-horizontal points above
            the ground band are single-sheet.
        footprint_spacings: cell of the footprint raster (point spacings).
    """

    enabled: bool = True
    horizontal: float = 70.0
    sheet_spacings: float = 2.0
    min_sheet_gap: float = 0.01
    column_spacings: float = 2.0
    ground_band: float = 0.08
    min_ground: float = 0.03
    min_open: float = 0.3
    footprint_spacings: float = 1.5

    def __post_init__(self) -> None:
        if not (0.0 < self.horizontal < 90.0 and self.sheet_spacings > 0 and self.column_spacings > 0
                and 0.0 < self.ground_band < 1.0 and 0.0 <= self.min_ground < 1.0 and 0.0 < self.min_open <= 1.0
                and self.footprint_spacings > 0 and self.min_sheet_gap >= 0):
            raise PolysimError("open_scan: horizontal in (0, 90) degrees, positive spacings, ground_band in (0, 1), "
                               "min_ground in [0, 1), min_open in (0, 1]")


@dataclass(frozen=True)
class Columns:
    """The solid an assumed floor closes, as columns seen from above: over each cell of a raster
    of the footprint (inside the assumed walls), from the floor up to the highest scanned point of
    the column (a building's roof; a cell the scan left empty takes its nearest scanned cell's).

    Attributes:
        origin: (2,) x, y of cell (0, 0)'s centre; step: the cells' edge (input units).
        top: (nx, ny) the columns' tops (z), -inf outside the footprint.
        floor: the columns' bottom (z).
    """

    origin: np.ndarray
    step: float
    top: np.ndarray
    floor: float

    def top_at(self, points: np.ndarray) -> np.ndarray:
        """(n,) the top of the column over each point's x, y (-inf off the raster or the footprint)."""
        ij = np.rint((np.asarray(points)[:, :2] - self.origin) / self.step).astype(np.int64)
        valid = np.all((ij >= 0) & (ij < np.array(self.top.shape)), axis=1)
        top = np.full(len(ij), -np.inf)
        top[valid] = self.top[ij[valid, 0], ij[valid, 1]]
        return top

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(n,) bool: inside a column (strictly between the floor and its top), and farther than
        ``margin`` (input units) from the floor and from any column's top or side along the axes."""
        points = np.asarray(points, dtype=np.float64)
        out = (points[:, 2] > self.floor + margin)
        shifts = [(0.0, 0.0)] if margin <= 0 else [(0.0, 0.0), (margin, 0.0), (-margin, 0.0), (0.0, margin), (0.0, -margin)]
        for dx, dy in shifts:  # the column itself, then its neighbours a margin away
            out &= points[:, 2] < self.top_at(points + (dx, dy, 0.0)) - margin
        return out


@dataclass(frozen=True)
class OpenScan:
    """What :func:`find_open_sides` found.

    Attributes:
        ground: (n,) bool, the input points of a ground sheet (not part of the object).
        floor: height (z, input units) of the ground, or of the assumed floor; None for a closed scan.
        fill_points, fill_normals: (m, 3) the assumed samples (floor and missing walls) and their
            outward normals.
        walls: how many of the assumed samples are wall samples (the rest are the floor).
        fill_groups: (m,) int64 the assumed face each assumed sample lies on (0: the floor, then one
            per wall face), so plane groups of a vg/bvg file can take them in.
        face_planes: (g, 4) those faces' planes ``nx ny nz d`` (outward, ``n·x = d``).
        columns: the solid the assumed floor closes, seen from above (:class:`Columns`); None
            when no floor was assumed.
        unseen_walls: (wall faces scanned on under ``SEEN_SHARE`` of their length, wall faces, the
            former's share of the rim, the directions they face, assumed step wall faces): the
            sides a single-viewpoint scan never saw, or LiDAR barely did.
    """

    ground: np.ndarray
    floor: float | None
    fill_points: np.ndarray
    fill_normals: np.ndarray
    walls: int = 0
    fill_groups: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    face_planes: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 4)))
    columns: "Columns | None" = None
    unseen_walls: tuple = (0, 0, 0.0, (), 0)

    @property
    def is_open(self) -> bool:
        return bool(self.ground.any() or len(self.fill_points))

    @property
    def sides(self) -> tuple[str, ...]:
        """One sentence per side closed by assumption (and the ground left out), for the summary."""
        out = []
        if self.ground.any():
            out.append(f"ground: {int(self.ground.sum())} points of a ground sheet at z = {self.floor:.4g} "
                       "are not the object, which stands on it")
        if len(self.fill_points) > self.walls:
            out.append(f"bottom: no floor was scanned; closed by a floor at z = {self.floor:.4g} under the footprint")
        unseen, faces, share, directions, steps = self.unseen_walls
        if self.walls and unseen:
            out.append(f"walls: {unseen} of {faces} wall faces ({share:.0%} of the footprint's rim, facing "
                       f"{', '.join(directions)}) were scanned on under a third of their length; those and the "
                       "gaps of the others were assumed from the footprint's rim straight down to the floor")
        elif self.walls:
            out.append("walls: assumed from the footprint's rim straight down to the floor, under the scanned "
                       "walls and across their gaps")
        if steps:
            out.append(f"steps: {steps} wall face(s) assumed between roofs of different heights, from the "
                       "lower roof up to the higher one's edge")
        return tuple(out)

    def in_frame(self, centre: np.ndarray, scale: float) -> "OpenScan":
        """The same answer for the cloud moved to ``points * scale + centre``."""
        planes = self.face_planes.copy()
        planes[:, 3] = planes[:, 3] * scale + planes[:, :3] @ centre
        columns = None if self.columns is None else Columns(
            self.columns.origin * scale + centre[:2], self.columns.step * scale,
            self.columns.top * scale + float(centre[2]), self.columns.floor * scale + float(centre[2]))
        return dataclasses.replace(self, floor=None if self.floor is None else self.floor * scale + float(centre[2]),
                                   fill_points=self.fill_points * scale + centre, face_planes=planes, columns=columns)

    def to_dict(self) -> dict:
        return {"ground_points": int(self.ground.sum()),
                "floor": None if self.floor is None else float(f"{self.floor:.6g}"),
                "assumed_points": int(len(self.fill_points)), "closed_sides": list(self.sides)}


def closed_scan(count: int) -> OpenScan:
    """The answer for a closed cloud of ``count`` points: nothing removed, nothing assumed."""
    return OpenScan(np.zeros(count, dtype=bool), None, np.zeros((0, 3)), np.zeros((0, 3)))


def _single_sheet(points: np.ndarray, lines: np.ndarray, rows: np.ndarray, spacings: float, gap: float,
                  normals: np.ndarray | None = None) -> np.ndarray:
    """(len(rows),) bool: no other point in the vertical column around each point of ``rows`` lies
    farther than ``gap`` from its tangent plane (the column crosses one sheet only). The column's
    radius is ``spacings`` times the point's own spacing (its 4th neighbour's distance / 2), but no
    less than the 90th percentile of those: a face scanned ten times denser than the rest must still
    see the sparse sheet across from it. With oriented ``normals``, a point behind the tangent plane
    that faces the other way is a second sheet at any distance (a plate thinner than ``gap``)."""
    local = 0.5 * cKDTree(points).query(points[rows], k=min(5, len(points)))[0][:, -1]
    local = np.maximum(local, np.percentile(local, 90))  # the other sheet may be scanned sparser
    tree = cKDTree(points[:, :2])
    single = np.ones(len(rows), dtype=bool)
    k = min(48, len(points))
    for start in range(0, len(rows), 8192):  # blocks bound memory
        r = rows[start:start + 8192]
        dist, idx = tree.query(points[r, :2], k=k)
        found = dist.reshape(len(r), -1) <= spacings * local[start:start + 8192, None]
        idx = idx.reshape(len(r), -1)
        if normals is None:
            off = np.abs(np.einsum("ij,ikj->ik", lines[r], points[idx] - points[r][:, None, :]))
            single[start:start + 8192] = ~np.any(found & (off > gap), axis=1)
            continue
        signed = np.einsum("ij,ikj->ik", normals[r], points[idx] - points[r][:, None, :])
        facing = np.einsum("ij,ikj->ik", normals[r], normals[idx])
        other = (np.abs(signed) > gap) | ((signed < 0.0) & (facing < -0.5))
        single[start:start + 8192] = ~np.any(found & other, axis=1)
    return single


def _apron(pts: np.ndarray, ground: np.ndarray, spacing: float, config: OpenScanConfig) -> bool:
    """Whether most ``ground`` candidates lie outside the footprint of the other points: a ground
    sheet reaches out around the object, a closed object's own bottom face lies under it."""
    import shapely

    region = footprint(pts[~ground, :2], config.footprint_spacings * spacing)
    return bool(np.mean(~shapely.contains_xy(region, pts[ground, 0], pts[ground, 1])) >= 0.5)


def find_open_sides(cloud: PointCloud, config: OpenScanConfig = OpenScanConfig()) -> OpenScan:
    """The ground sheet and the assumed floor and walls of ``cloud`` (see the module docstring);
    a closed scan comes back with nothing removed or assumed. Normal signs are not used, only
    their lines (PCA lines when the cloud has none), so unoriented file normals do not matter."""
    pts = np.asarray(cloud.points, dtype=np.float64)
    n = len(pts)
    if not config.enabled or n < 50:
        return closed_scan(n)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    height = float(hi[2] - lo[2])
    if not (diag > 0 and height > 0.05 * diag):
        return closed_scan(n)
    lines = unit_vectors(cloud.normals if cloud.normals is not None else estimate_normals(pts))
    spacing = mean_spacing(pts)
    gap = max(config.sheet_spacings * spacing, config.min_sheet_gap * diag)
    flat = np.abs(lines[:, 2]) >= np.cos(np.radians(config.horizontal))
    rows = np.flatnonzero(flat)
    if not len(rows):
        return closed_scan(n)
    single = np.zeros(n, dtype=bool)
    oriented = None if cloud.normals is None else lines  # signs are trusted only to find a second sheet
    single[rows] = _single_sheet(pts, lines, rows, config.column_spacings, gap, oriented)
    low = pts[:, 2] <= lo[2] + config.ground_band * height
    ground = single & low
    if ground.sum() < config.min_ground * n or (~ground).sum() < 50 or not _apron(pts, ground, spacing, config):
        ground = np.zeros(n, dtype=bool)
    else:  # the sheet also runs on under the walls' feet, where their points stand in its columns
        ground |= flat & (np.abs(pts[:, 2] - np.median(pts[ground, 2])) <= gap)
    body = ~ground
    above = flat & body & ~low
    if above.sum() < 20 or single[above].mean() < config.min_open:
        if not ground.any():
            return closed_scan(n)
        return OpenScan(ground, float(np.median(pts[ground, 2])), np.zeros((0, 3)), np.zeros((0, 3)))
    floor = float(np.median(pts[ground, 2])) if ground.any() else float(pts[body, 2].min())
    return OpenScan(ground, floor, *_closing_samples(pts[body], lines[body], floor, spacing, config))


def footprint(xy: np.ndarray, cell: float):
    """The region the points ``xy`` cover seen from above, as a shapely (multi)polygon with straight
    edges: their raster cells of edge ``cell``, closed over one-cell gaps, holes filled, simplified
    to within a cell (the staircase of a rotated building's raster becomes its walls)."""
    import shapely

    lo = xy.min(axis=0) - 2 * cell
    shape = tuple(np.ceil((xy.max(axis=0) + 2 * cell - lo) / cell).astype(np.int64) + 1)
    ij = np.floor((xy - lo) / cell).astype(np.int64)
    occupied = np.zeros(shape, dtype=bool)
    occupied[ij[:, 0], ij[:, 1]] = True
    closed = ndimage.binary_closing(np.pad(occupied, 2), np.ones((3, 3), bool), iterations=2)[2:-2, 2:-2]
    filled = ndimage.binary_fill_holes(closed | occupied)
    i, j = np.nonzero(filled)
    cells = shapely.box(lo[0] + i * cell, lo[1] + j * cell, lo[0] + (i + 1) * cell, lo[1] + (j + 1) * cell)
    # a rim point lies half a cell inside its cell's edge on average
    region = shapely.union_all(cells).buffer(-0.5 * cell, join_style="mitre").simplify(cell)
    return shapely.make_valid(region)


#: Assumed samples are this many scan spacings apart: dense enough to close the target volume,
#: sparse enough not to outweigh the scanned sheets in plane detection.
FILL_SPACINGS = 2.0


def _ring_samples(region, step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(samples (m, 2), outward normals (m, 2), edge (m,) from 1) ``step`` apart along every edge of
    the rings of ``region`` (a shapely (multi)polygon), one edge per straight segment."""
    from shapely.geometry.polygon import orient

    rims, outs, faces = [], [], []
    for poly in getattr(region, "geoms", [region]):  # a loop over the region's few polygons and their rings
        if poly.geom_type != "Polygon" or poly.is_empty:
            continue
        poly = orient(poly, sign=1.0)  # exterior counter-clockwise, holes clockwise: outward is to the right
        for ring in [poly.exterior, *poly.interiors]:
            corners = np.asarray(ring.coords)[:, :2]
            for a, b in zip(corners[:-1], corners[1:]):
                length = float(np.linalg.norm(b - a))
                if not length > 0:
                    continue
                t = np.arange(0.5 * step, length, step) / length
                rims.append(a + t[:, None] * (b - a))
                outs.append(np.tile([(b - a)[1] / length, -(b - a)[0] / length], (len(t), 1)))
                faces.append(np.full(len(t), len(faces) + 1))
    if not rims:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=np.int64)
    return np.vstack(rims), np.vstack(outs), np.concatenate(faces)


def _wall(rim: np.ndarray, out: np.ndarray, face: np.ndarray, low: np.ndarray, high: np.ndarray,
          step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(points, outward normals, face per point, face planes) of vertical wall samples ``step``
    apart over each rim sample from its ``low`` to its ``high`` z; one plane per face (its first
    sample's line, ``out``), the faces numbered from 1 in their order."""
    _, starts, face = np.unique(face, return_index=True, return_inverse=True)
    face = face.reshape(-1) + 1
    planes = np.column_stack([out[starts], np.zeros(len(starts)), np.einsum("ij,ij->i", out[starts], rim[starts])])
    counts = np.maximum(np.floor((high - low) / step).astype(np.int64), 0)
    which = np.repeat(np.arange(len(rim)), counts)
    level = np.arange(len(which)) - np.repeat(np.cumsum(counts) - counts, counts)
    points = np.column_stack([rim[which], low[which] + (level + 0.5) * step])
    return points, np.column_stack([out[which], np.zeros(len(which))]), face[which], planes


def _closing_samples(pts: np.ndarray, lines: np.ndarray, floor: float, spacing: float,
                     config: OpenScanConfig) -> tuple[np.ndarray, np.ndarray, int, np.ndarray, np.ndarray, Columns, tuple]:
    """(points, outward normals, wall sample count, face per sample, face planes, columns, unseen
    walls: ``OpenScan.unseen_walls``) of the assumed floor under the footprint of ``pts`` (normal
    ``lines``), of the walls from its rim up to the scan's top there and of the steps between its
    roofs (``_step_walls``). Each edge of the
    footprint is one wall face, moved in under the eaves to the scanned wall points below it when
    there are some (``_wall_insets``); the floor ends at the walls."""
    import shapely

    cell = config.footprint_spacings * spacing
    region = footprint(pts[:, :2], cell)
    lo, hi = pts[:, :2].min(axis=0) - cell, pts[:, :2].max(axis=0) + cell
    step = FILL_SPACINGS * spacing
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0], step), np.arange(lo[1], hi[1], step), indexing="ij")
    grid = np.column_stack([gx.ravel(), gy.ravel()])
    under = shapely.contains_xy(region, grid[:, 0], grid[:, 1])
    tops = _columns(pts, lo, step, np.ones(gx.shape, dtype=bool), floor)
    rim, out, face = _ring_samples(region, step)
    floor_plane = np.array([[0.0, 0.0, -1.0, -floor]])
    walls = [(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros((0, 4)))]
    unseen_walls: tuple = (0, 0, 0.0, ())
    if len(rim):
        insets, shares = _wall_insets(pts, lines, rim, out, face, cell)
        rim = rim - insets[face - 1, None] * out
        edges, first, count = np.unique(face, return_index=True, return_counts=True)
        unseen = (shares[edges - 1] < SEEN_SHARE) & (count >= MIN_EDGE_SAMPLES)
        unseen_walls = (int(unseen.sum()), int((count >= MIN_EDGE_SAMPLES).sum()),
                        float(count[unseen].sum() / count.sum()), _directions(out[first[unseen]]))
        # the floor ends at the walls: a node outside its nearest wall sample's face is under the eaves
        nearest = cKDTree(rim).query(grid[under], k=1)[1]
        under[np.flatnonzero(under)[np.einsum("ij,ij->i", grid[under] - rim[nearest], out[nearest]) > 0.0]] = False
        # the wall reaches the top of the column just inside it (the eaves above it)
        high = np.maximum(tops.top_at(rim - 0.5 * step * out), floor)
        walls.append(_wall(rim, out, face, np.full(len(rim), floor), high, step))
    columns = dataclasses.replace(tops, top=np.where(under.reshape(gx.shape), tops.top, -np.inf))
    walls.append(_step_walls(pts, columns, cell))
    unseen_walls = (*unseen_walls, len(walls[-1][3]))
    floor_pts = np.column_stack([grid[under], np.full(int(under.sum()), floor)])
    floor_nrm = np.tile([0.0, 0.0, -1.0], (len(floor_pts), 1))
    wall_p, wall_n, faces, planes = [], [], [np.zeros(len(floor_pts), dtype=np.int64)], [floor_plane]
    for p, n, f, e in walls:  # a loop over the (two) kinds of walls: faces numbered on from the last
        wall_p.append(p), wall_n.append(n), faces.append(f + sum(len(q) for q in planes) - 1), planes.append(e)
    wall_p = np.vstack(wall_p)
    return (np.vstack([floor_pts, wall_p]), np.vstack([floor_nrm, *wall_n]), len(wall_p), np.concatenate(faces),
            np.vstack(planes), columns, unseen_walls)


#: Footprint edges with fewer samples than this are corners, not walls the summary names.
MIN_EDGE_SAMPLES = 4
#: A wall face is scanned when this share of its rim samples see scanned wall points (and then
#: it stands where they are, ``_wall_insets``); the summary names the others as assumed.
SEEN_SHARE = 1.0 / 3.0


#: The eight directions walls are named by, counter-clockwise from +x.
COMPASS = ("+x", "+x+y", "+y", "-x+y", "-x", "-x-y", "-y", "+x-y")


def _directions(normals: np.ndarray) -> tuple[str, ...]:
    """The ``COMPASS`` directions the outward horizontal ``normals`` face, each once, in its order."""
    sector = np.rint(np.degrees(np.arctan2(normals[:, 1], normals[:, 0])) % 360.0 / 45.0).astype(np.int64) % 8
    return tuple(COMPASS[i] for i in np.unique(sector))


#: ``_step_walls``: two neighbouring columns whose tops differ by more than this many point
#: spacings stand on two sides of a step wall (a roof pitched under ~60° rises less per column).
STEP_SPACINGS = 4.0
#: ... and a roof with fewer columns than this is too small to step from.
MIN_ROOF_CELLS = 8


def _step_walls(pts: np.ndarray, columns: Columns, cell: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(points, outward normals, face per point from 1, face planes) of the assumed walls between
    roofs of different heights: LiDAR sees the roofs of a building's wings and few points of the
    vertical faces between them. The columns split into roofs where neighbouring tops jump by
    more than ``STEP_SPACINGS`` point spacings; each edge of a roof's outline (its scanned points'
    footprint) that stands over lower columns is a wall from their top up to the roof's."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    empty = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=np.int64), np.zeros((0, 4)))
    top, step = columns.top, columns.step
    jump = STEP_SPACINGS * step / FILL_SPACINGS
    ids = np.arange(top.size).reshape(top.shape)
    on = np.isfinite(top)
    edges = []
    for a, b in ((ids[:-1], ids[1:]), (ids[:, :-1], ids[:, 1:])):  # x and y neighbours
        joined = on.ravel()[a] & on.ravel()[b]
        joined[joined] = np.abs(top.ravel()[a[joined]] - top.ravel()[b[joined]]) <= jump
        edges.append((a[joined], b[joined]))
    rows = np.concatenate([e[0] for e in edges])
    cols = np.concatenate([e[1] for e in edges])
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(top.size, top.size))
    _, roof = connected_components(graph, directed=False)
    roof = np.where(on.ravel(), roof, -1)
    ij = np.rint((pts[:, :2] - columns.origin) / step).astype(np.int64)
    valid = np.all((ij >= 0) & (ij < np.array(top.shape)), axis=1)
    of_point = np.full(len(pts), -1)
    of_point[valid] = roof[ids[ij[valid, 0], ij[valid, 1]]]
    sizes = np.bincount(roof[roof >= 0])
    parts = []
    for r in np.flatnonzero(sizes >= MIN_ROOF_CELLS):  # a loop over the building's (few) roofs
        mine = of_point == r
        if mine.sum() < MIN_ROOF_CELLS:
            continue
        rim, out, face = _ring_samples(footprint(pts[mine, :2], cell), step)
        if not len(rim):
            continue
        high = columns.top_at(rim - step * out)
        # the lower roof's top, past the few columns whose tallest points are the step wall's own
        low = np.min([columns.top_at(rim + k * step * out) for k in (1, 2, 3)], axis=0)
        steps = np.isfinite(low) & np.isfinite(high)
        steps[steps] = high[steps] - low[steps] > jump
        keep = np.zeros(len(rim), dtype=bool)
        for f in np.unique(face[steps]):  # a loop over the outline's edges over a step (few)
            rows = face == f
            if steps[rows].mean() >= 0.5:
                keep |= rows & steps
        if keep.any():
            parts.append(_wall(rim[keep], out[keep], face[keep], low[keep], high[keep], step))
    if not parts:
        return empty
    offset, out_parts = 0, []
    for p, n, f, e in parts:  # number the faces of the roofs one after another
        out_parts.append((p, n, f + offset, e))
        offset += len(e)
    return (np.vstack([p[0] for p in out_parts]), np.vstack([p[1] for p in out_parts]),
            np.concatenate([p[2] for p in out_parts]), np.vstack([p[3] for p in out_parts]))


def _columns(pts: np.ndarray, origin: np.ndarray, step: float, under: np.ndarray, floor: float) -> Columns:
    """The :class:`Columns` over the cells ``under`` (a raster of edge ``step`` whose cell (0, 0) is
    centred at ``origin``): each cell's highest point of ``pts``, or its nearest such cell's."""
    ij = np.rint((pts[:, :2] - origin) / step).astype(np.int64)
    valid = np.all((ij >= 0) & (ij < np.array(under.shape)), axis=1)
    top = np.full(under.shape, -np.inf)
    np.maximum.at(top, (ij[valid, 0], ij[valid, 1]), pts[valid, 2])
    seen = np.isfinite(top)
    if seen.any():
        nearest = ndimage.distance_transform_edt(~seen, return_distances=False, return_indices=True)
        top = top[nearest[0], nearest[1]]
    return Columns(np.asarray(origin, dtype=np.float64), float(step), np.where(under, top, -np.inf), float(floor))


def _wall_insets(pts: np.ndarray, lines: np.ndarray, rim: np.ndarray, out: np.ndarray, face: np.ndarray,
                 cell: float, reach: float = 8.0) -> tuple[np.ndarray, np.ndarray]:
    """(faces,) how far (input units) each footprint edge's wall stands inside the rim: the median
    depth of the scanned wall points (near-vertical sheets) within ``reach`` cells inward of its
    rim samples, for edges where at least a third of the samples see such points; else 0. A roof's
    eaves overhang its walls, and LiDAR sees a few points of those walls. Also (faces,) the share of
    each edge's samples that see such points (0: a wall the scan never saw)."""
    wall = np.abs(lines[:, 2]) < np.sin(np.radians(20.0))
    insets = np.zeros(int(face.max()))
    shares = np.zeros(int(face.max()))
    if wall.sum() < 3:
        return insets, shares
    at = pts[wall, :2]
    dist, idx = cKDTree(at).query(rim, k=min(16, len(at)), distance_upper_bound=reach * cell)
    found = np.isfinite(dist)
    offset = at[np.where(found, idx, 0)] - rim[:, None, :]
    depth = -np.einsum("ikj,ij->ik", offset, out)
    along = np.abs(np.einsum("ikj,ij->ik", offset, np.column_stack([-out[:, 1], out[:, 0]])))
    valid = found & (depth >= -cell) & (along <= 1.5 * cell)
    seen = valid.any(axis=1)
    per_rim = np.zeros(len(rim))
    per_rim[seen] = np.nanmedian(np.where(valid[seen], depth[seen], np.nan), axis=1)
    for f in np.unique(face):  # a loop over the footprint's edges (tens)
        rows = face == f
        shares[f - 1] = seen[rows].mean()
        if shares[f - 1] >= SEEN_SHARE:
            insets[f - 1] = max(0.0, float(np.median(per_rim[rows & seen])))
    return insets, shares


def exterior_adjacent(points: np.ndarray, cell: float) -> np.ndarray:
    """(n,) bool: the points whose voxel (edge ``cell``) touches the empty space connected to the
    grid's border (the outside) once the points' voxels are dilated by one; the rest lie inside."""
    lo = points.min(axis=0) - 3 * cell
    ijk = np.floor((points - lo) / cell).astype(np.int64)
    shape = tuple(ijk.max(axis=0) + 4)
    occupied = np.zeros(shape, dtype=bool)
    occupied[tuple(ijk.T)] = True
    cube = np.ones((3, 3, 3), dtype=bool)
    empty, _ = ndimage.label(~ndimage.binary_dilation(occupied, cube))
    outside = empty == empty[0, 0, 0]
    near = ndimage.binary_dilation(outside, cube, iterations=2)
    return near[tuple(ijk.T)]


#: ``column_signs`` probes this many point spacings along each normal line.
PROBE_SPACINGS = 2.0


def column_signs(points: np.ndarray, lines: np.ndarray, scan: OpenScan) -> np.ndarray:
    """(n,) +1 / -1 to orient the normal ``lines`` of scanned ``points`` outward of the solid that
    ``scan``'s assumed floor closes (:class:`Columns`), 0 where that solid does not decide: a probe
    a few spacings along a normal line leaves it on one side only (a roof's up side, a wall's
    outer side). This resolves a low wing a few point spacings tall, where the outside votes'
    coarse voxels see no interior."""
    if scan.columns is None or not len(points):
        return np.zeros(len(points))
    reach = PROBE_SPACINGS * scan.columns.step / FILL_SPACINGS
    lines = unit_vectors(lines)
    ahead, behind = scan.columns.contains(points + reach * lines), scan.columns.contains(points - reach * lines)
    return np.where(behind & ~ahead, 1.0, np.where(ahead & ~behind, -1.0, 0.0))


def closed_cloud(cloud: PointCloud, scan: OpenScan, config: NormalConfig = NormalConfig()) -> PointCloud:
    """``cloud`` closed as ``scan`` assumes: without its ground, with the assumed samples, and without
    the scanned points that end up inside the closed solid (returns through windows, walls under the
    eaves), which would be read as surfaces inside it. Scanned normals are re-oriented outward of the
    closed solid; the assumed ones keep their own. File plane groups (vg/bvg) are kept, and each
    assumed face becomes one more group."""
    if not scan.is_open:
        return cloud
    body = ~scan.ground
    pts = np.vstack([cloud.points[body], scan.fill_points])
    given = cloud.normals[body] if cloud.normals is not None else estimate_normals(cloud.points[body])
    lines = np.vstack([unit_vectors(given), scan.fill_normals])
    labels, equations = None, None
    if cloud.plane_labels is not None and cloud.plane_equations is not None:
        first = len(cloud.plane_equations)
        labels = np.concatenate([cloud.plane_labels[body], scan.fill_groups + first])
        equations = np.vstack([cloud.plane_equations, scan.face_planes])
    if len(scan.fill_points):
        keep = exterior_adjacent(pts, 2.0 * mean_spacing(pts))
        keep[body.sum():] = True
        pts, lines = pts[keep], lines[keep]
        labels = None if labels is None else labels[keep]
    fill = slice(len(pts) - len(scan.fill_points), None)
    signs, _ = orientation_signs(pts, lines, config)
    column = column_signs(pts[:fill.start], lines[:fill.start], scan)
    signs[:fill.start] = np.where(column != 0, column, signs[:fill.start])
    normals = lines * signs[:, None]
    normals[fill] = scan.fill_normals
    return dataclasses.replace(cloud, points=pts, normals=normals, plane_labels=labels, plane_equations=equations)


def with_assumed(samples: tuple[np.ndarray, np.ndarray] | None, scan: OpenScan) -> tuple[np.ndarray, np.ndarray] | None:
    """Oriented ``samples`` (points, normals) for a target volume, with ``scan``'s assumed ones
    added: the closing sides need not lie on fitted planes to close the volume."""
    if not len(scan.fill_points):
        return samples
    if samples is None:
        return scan.fill_points, scan.fill_normals
    return np.vstack([samples[0], scan.fill_points]), np.vstack([samples[1], scan.fill_normals])


#: ``enclosed`` seals gaps between the closed cloud's samples up to twice this many point spacings wide.
GAP_SPACINGS = 2.5
#: ... and at least this many grid nodes wide.
MIN_GAP_NODES = 4


def enclosed(volume, points: np.ndarray, scan: OpenScan):
    """``volume`` (a ``polysim.stages.volume.TargetVolume``) with every node that the closed cloud's
    ``points`` enclose made inside: the nodes of empty space not connected to the grid's border once
    the points' nodes are dilated by ``GAP_SPACINGS`` point spacings (at least ``MIN_GAP_NODES``). The band vote of a closed scan leaves such space to the
    majority of the surface around it, which a few sheets inside an open scan (returns through
    windows, walls under the eaves) can turn outside. An open ``scan`` only; others unchanged."""
    if not scan.is_open:
        return volume
    from polysim.stages.volume import TargetVolume

    shape = volume.values.shape
    ijk = np.clip(np.rint((points - volume.origin) / volume.spacing).astype(np.int64), 0, np.array(shape) - 1)
    occupied = np.zeros(shape, dtype=bool)
    occupied[tuple(ijk.T)] = True
    cube = np.ones((3, 3, 3), dtype=bool)
    reach = max(MIN_GAP_NODES, int(np.ceil(GAP_SPACINGS * mean_spacing(points) / volume.spacing)))
    wall = ndimage.binary_dilation(occupied, cube, iterations=reach)
    empty, _ = ndimage.label(~wall)
    border = np.unique(np.concatenate([empty[[0, -1]].ravel(), empty[:, [0, -1]].ravel(), empty[:, :, [0, -1]].ravel()]))
    inner = ~wall & ~np.isin(empty, border)
    # back out to the nodes next to the samples, whose sign the surface's own vote decides
    inner = ndimage.binary_dilation(inner, cube, iterations=reach) & ~ndimage.binary_dilation(occupied, cube)
    if scan.columns is not None:  # and the columns under the roof, a step in from their surface (a low wing)
        inner |= scan.columns.contains(volume.nodes, scan.columns.step).reshape(shape)
    return TargetVolume(volume.origin, volume.spacing, np.where(inner, -np.abs(volume.values), volume.values))


def extract_closed_planes(closed: PointCloud, scan: OpenScan, extract, *args, **kwargs):
    """The planes of a cloud closed by ``scan`` (:func:`closed_cloud`): ``extract`` (the plane stage,
    called with ``*args, **kwargs``) on its scanned points only, and each assumed face as one more
    plane of its assumed samples. The assumed samples are exact, so among noisy scanned points
    they would make the plane detection's noise band too narrow for the scan; and their faces are
    known. A cloud with plane groups (vg/bvg) or a closed scan goes to ``extract`` whole."""
    fill = len(scan.fill_points)
    if not fill or closed.plane_labels is not None:
        return extract(closed, *args, **kwargs)
    from polysim.stages.planes import Planes

    scanned = closed.subset(np.arange(len(closed) - fill))
    planes = extract(scanned, *args, **kwargs)
    labels = np.concatenate([planes.labels, scan.fill_groups + len(planes.equations)])
    return Planes(np.vstack([planes.equations, scan.face_planes]), labels.astype(np.int64))
