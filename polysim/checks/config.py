"""What the physics checks accept: one frozen config of thresholds (fractions of the diagonal, seconds)."""

from __future__ import annotations

from dataclasses import dataclass



ORIENTATIONS = ("flat", "edge", "corner", "random")
#: Unit roundoff of the coordinates a file stores: MuJoCo models, glTF, STL and 9-digit OBJ text
#: keep float32; ``.polytopes.json`` and in-memory parts float64.
FLOAT32 = 2.0**-24
FLOAT64 = 2.0**-53
GRAVITY = 9.81


@dataclass(frozen=True)
class CheckConfig:
    """Thresholds of ``polysim check``. Lengths are fractions of the object's bbox diagonal.

    convex_tol: a vertex may lie outside a face plane of its part by this much (fraction of the
        part's diagonal) and the part still counts as convex; the tolerance of a face grows to what
        rounding its three vertices to the stored precision can tilt it by (``convexity_tolerance``).
    duplicate_tol: two vertices closer than this (fraction of the part's diagonal) are duplicates.
    min_face_area: smallest allowed triangle area as a fraction of diagonal²; the absolute floor is
        MuJoCo's ``mjMINVAL`` (1e-15), below which MuJoCo treats a face as degenerate.
    max_vertices, max_faces: per-part budget (None: none, the exporter's default; 64 is the PhysX
        GPU convex limit); faces are polygons (coplanar triangles merged).
    warn_thinness: in-sphere radius / largest extent (diameter) below which a part is flagged
        thin (1/100, PhysX's thin-part warning); a warning, not a failure: hand-made assets such as
        a tray's walls sit just under it and simulate fine.
    min_thinness: the same ratio below which a part is a sliver and fails (1/500: contacts on
        such a part jitter and GJK loses precision).
    orientations: drop-test starts: "flat" (as authored), "edge" (45° about x), "corner" (a body
        diagonal pointing down), "random" (``n_random`` uniform rotations from ``random_state``).
    drop_height: gap between the lowest point and the floor at release.
    Times are multiples of the object's time scale T = max(√(diag/g), min_time_scale): a body of
    any size falls, tumbles and comes to rest in a fixed number of T.
    max_scales: longest simulated time per drop (in T); a drop stops as soon as it has rested.
    rest_scales: the window judged "at rest" (in T).
    settle_motion: at rest, the frame origin and two points half a diagonal from it along the
        body's axes each stay within this range over the window (fraction of the diagonal; MuJoCo's
        soft contacts chatter at speeds a velocity test would call moving, without going anywhere).
    settle_energy: at rest, kinetic + potential energy falls by less than this over the window
        (fraction of m·g·diag): the energy has stopped decreasing.
    min_time_scale: floor of T in seconds (MuJoCo's contacts have a 0.02 s time constant).
    max_rest_penetration, max_peak_penetration: floor penetration at rest / at any time.
    max_drift, max_jitter: frame travel and its standard deviation over the rest window.
    max_energy_gain: rise of kinetic + potential energy above its starting value, as a fraction of
        m·g·diag (a passive drop must never gain energy beyond numerical noise).
    max_height_diff, max_angle_diff: comparison mode, resting frame height (fraction of diagonal)
        and orientation (degrees) against the reference, judged on ``compare_orientations``.
    density: kg/length³ for assets without mass (meshes, parts, massless URDF links).
    """

    convex_tol: float = 1e-6
    duplicate_tol: float = 1e-9
    min_face_area: float = 1e-12
    max_vertices: int | None = None
    max_faces: int | None = None
    warn_thinness: float = 0.01
    min_thinness: float = 0.002
    orientations: tuple[str, ...] = ORIENTATIONS
    n_random: int = 1
    random_state: int = 0
    drop_height: float = 0.05
    max_scales: float = 100.0
    rest_scales: float = 3.0
    timestep: float = 0.002
    settle_motion: float = 2e-4
    settle_energy: float = 1e-4
    min_time_scale: float = 0.1
    max_rest_penetration: float = 0.01
    max_peak_penetration: float = 0.1
    max_drift: float = 1e-3
    max_jitter: float = 5e-4
    max_energy_gain: float = 1e-3
    max_height_diff: float = 0.02
    max_angle_diff: float = 5.0
    compare_orientations: tuple[str, ...] = ("flat",)
    density: float = 1000.0


QUICK = CheckConfig(orientations=("flat", "corner"))
