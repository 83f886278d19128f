"""What the physics checks accept: one frozen config of thresholds (fractions of the diagonal, seconds)."""

from __future__ import annotations

from dataclasses import dataclass



ORIENTATIONS = ("flat", "edge", "corner", "random")


@dataclass(frozen=True)
class CheckConfig:
    """Thresholds of ``polysim check``. Lengths are fractions of the object's bbox diagonal.

    convex_tol: a vertex may lie outside a face plane of its part by this much (fraction of the
        part's diagonal) and the part still counts as convex.
    duplicate_tol: two vertices closer than this (fraction of the part's diagonal) are duplicates.
    min_face_area: smallest allowed triangle area as a fraction of diagonal²; the absolute floor is
        MuJoCo's ``mjMINVAL`` (1e-15), below which MuJoCo treats a face as degenerate.
    max_vertices, max_faces: per-part budget (64: the PhysX GPU convex limit); faces are polygons
        (coplanar triangles merged).
    warn_thinness: in-sphere radius / largest extent (diameter) below which a part is flagged
        thin (1/100, PhysX's thin-part warning); a warning, not a failure: hand-made assets such as
        a tray's walls sit just under it and simulate fine.
    min_thinness: the same ratio below which a part is a sliver and fails (1/500: contacts on
        such a part jitter and GJK loses precision).
    orientations: drop-test starts: "flat" (as authored), "edge" (45° about x), "corner" (a body
        diagonal pointing down), "random" (``n_random`` uniform rotations from ``random_state``).
    drop_height: gap between the lowest point and the floor at release.
    duration: simulated seconds per drop; rest_window: the final seconds judged "at rest".
    settle_speed: the object is settled once |v_com| + |ω|·diag/2 stays below this (diag per s).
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
    max_vertices: int = 64
    max_faces: int = 64
    warn_thinness: float = 0.01
    min_thinness: float = 0.002
    orientations: tuple[str, ...] = ORIENTATIONS
    n_random: int = 1
    random_state: int = 0
    drop_height: float = 0.05
    duration: float = 3.0
    rest_window: float = 1.0
    timestep: float = 0.002
    settle_speed: float = 0.01
    max_rest_penetration: float = 0.01
    max_peak_penetration: float = 0.1
    max_drift: float = 1e-3
    max_jitter: float = 5e-4
    max_energy_gain: float = 1e-3
    max_height_diff: float = 0.02
    max_angle_diff: float = 5.0
    compare_orientations: tuple[str, ...] = ("flat",)
    density: float = 1000.0


# 4 s: a part released on a tilted face tumbles before it rests (the demo bracket needs ~2.5 s)
QUICK = CheckConfig(orientations=("flat", "corner"), duration=4.0, rest_window=0.5)
