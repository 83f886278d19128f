"""What plane extraction is given and returns: ``PlaneConfig`` and ``Planes``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from polysim.errors import PolysimError


@dataclass(frozen=True)
class Planes:
    """Planes fitted to a cloud.

    Attributes:
        equations: (k, 4) rows ``nx ny nz d``; ``n`` is a unit normal pointing out of the solid and
            the plane is ``n·x = d`` (the solid side is ``n·x <= d``).
        labels: (n,) int64, the plane index of each input point, -1 for outliers.
    """

    equations: np.ndarray
    labels: np.ndarray

    def __len__(self) -> int:
        return len(self.equations)


@dataclass(frozen=True)
class PlaneConfig:
    """Parameters of :func:`extract_planes`. Lengths are fractions of the bounding-box diagonal D
    unless said otherwise, so results do not depend on the input's units or position.

    Attributes:
        k_neighbors: size of the k-NN graph used for normals, curvature and region growing (count).
        max_detect_points: detection runs on a random subsample of at most this many points; all
            points are then assigned to the planes found (count).
        epsilon: floor of the inlier tolerance ε (fraction of D). The tolerance used is
            ``clip(noise_multiple · σ, epsilon, max_epsilon)`` with σ the robust (MAD) residual of the
            points around their planes, so it follows the noise of the scan.
        noise_multiple: ε as a multiple of the estimated noise σ (dimensionless; 3 keeps ~99 % of
            Gaussian noise).
        max_epsilon: cap of ε (fraction of D); the authors' 0.02 on a unit cube is 0.0115 D.
        normal_angle: cap of the normal tolerance θ (degrees): the maximal angle between
            neighbouring normals in region growing and between a flat point's normal and its plane.
            θ is ``clip(noise_multiple · median angle between neighbouring flat normals,
            min_normal_angle, normal_angle)``, so clean scans separate faces meeting at small
            dihedral angles while noisy ones still grow.
        min_normal_angle: floor of θ (degrees).
        curvature_multiple: a point seeds region growing when its surface variation
            λ0/(λ0+λ1+λ2) is at most ``max(curvature_floor, curvature_multiple · median)``
            (dimensionless; the median is the flat-surface noise level on piecewise-planar objects).
        curvature_floor: see ``curvature_multiple`` (dimensionless surface variation).
        region_fraction: a grown region is one plane when at least this fraction of it lies within
            ε of its least-squares plane; otherwise RANSAC looks for planes inside it (fraction).
        ransac_hypotheses: plane hypotheses (point + its normal) per RANSAC round (count).
        ransac_probe: hypotheses are scored on a random subset of at most this many points of the
            region (count); the winner is then refined on all of them.
        curved_fraction: a segment is curved (rejected) when a quadratic height field explains a
            residual RMS above ``curved_fraction · ε`` that the plane does not (dimensionless).
        merge_angle: two segments merge when their outward normals differ by less than this
            (degrees) and one plane fitted to both raises neither one's RMS residual by more than
            ``merge_distance · ε`` (in quadrature).
        merge_distance: see ``merge_angle`` (multiple of ε; ε is 3σ of the noise, so 0.35 lets the
            joint plane add about one noise σ).
        min_points: minimum support of a plane, as an absolute count; the bound used is
            ``max(min_points, min_fraction · n_detect)`` (count).
        min_fraction: see ``min_points`` (fraction of the detection sample's size).
        min_piece_points: minimum size of each connected piece of a plane's support, as an
            absolute count; the bound used is ``max(min_piece_points, min_piece_fraction ·
            n_detect)``. Lower than the plane's minimum support, so a face made of several small
            pieces (the feet of four table legs) survives while stray specks do not (count).
        min_piece_fraction: see ``min_piece_points`` (fraction of the detection sample's size).
        min_area: minimum area covered by a plane's support (fraction of D²), measured on an
            occupancy grid with cell size the point spacing (estimated from the distance to the
            k-th neighbour, so duplicated points do not shrink it to zero).
        redundant_fraction: a plane is dropped when more than this fraction of its points also lie
            within ε of another plane found among their neighbours (fraction): such a plane was fitted
            across a corner of real faces. A face narrower than 2ε / redundant_fraction cannot be
            told from that and is dropped too.
        assign_neighbors: number of nearest detection-sample points whose planes a point may join
            in the final assignment (count).
        side_angle: two points face the same way when their outward normals (the cloud's, or
            estimated and oriented ones) are within this angle (degrees). Only same-facing
            neighbours enter a point's PCA and region growing, and a point only joins a plane whose
            outward normal is within this angle of its own (degrees; below 90 so that perpendicular
            faces at a crease and the two sides of a thin plate stay apart).
        min_side_neighbors: a point with fewer same-facing neighbours among its k has no
            trustworthy PCA and does not seed region growing (count).
        trust_orientation: whether the side tests use the signs of the normals (True) or only
            their lines (False). None (default) trusts the normals a cloud carries, and estimated
            ones (``meta["normals"]`` says ``"estimated"``) only when their signs agree between
            coplanar neighbours (``extract.sign_disagreement``): estimated normals can flip on
            thin plates and acute wedges, where a signed test would split one face into two
            opposite planes.
        use_file_groups: when True and the cloud carries ``plane_labels`` (vg/bvg files), use the
            file's plane groups instead of detecting planes: each group is refitted by least squares,
            near-coplanar groups are merged as above and the file's labels are kept.
    """

    k_neighbors: int = 12
    max_detect_points: int = 40_000
    epsilon: float = 0.004
    noise_multiple: float = 3.0
    max_epsilon: float = 0.02
    normal_angle: float = 20.0
    min_normal_angle: float = 3.0
    curvature_multiple: float = 3.0
    curvature_floor: float = 0.002
    region_fraction: float = 0.9
    ransac_hypotheses: int = 64
    ransac_probe: int = 4096
    curved_fraction: float = 0.2
    merge_angle: float = 5.0
    merge_distance: float = 0.35
    min_points: int = 30
    min_fraction: float = 0.001
    min_piece_points: int = 8
    min_piece_fraction: float = 0.0002
    min_area: float = 1e-4
    redundant_fraction: float = 0.7
    assign_neighbors: int = 8
    side_angle: float = 45.0
    min_side_neighbors: int = 4
    trust_orientation: bool | None = None
    use_file_groups: bool = True

    def __post_init__(self) -> None:
        if self.k_neighbors < 3 or self.max_detect_points < 100 or self.assign_neighbors < 1:
            raise PolysimError("PlaneConfig: k_neighbors >= 3, assign_neighbors >= 1 and max_detect_points >= 100 needed")
        if not 0 < self.epsilon <= self.max_epsilon:
            raise PolysimError("PlaneConfig: need 0 < epsilon <= max_epsilon")
        if not 0 < self.min_normal_angle <= self.normal_angle < 90 or not 0 <= self.merge_angle < 90:
            raise PolysimError("PlaneConfig: angles must be in degrees within (0, 90)")
