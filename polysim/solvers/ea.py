"""Polytope generation by an evolutionary algorithm (paper §3.4.2), one cluster at a time.

An individual ``I`` is a short sequence of polytopes; a polytope is a set of oriented cluster planes
(plane id, sign), its solid being the intersection of their inner half-spaces clipped to the problem
bounds. Orientation: the paper flips planes so that "the cluster" lies inside (the authors use the
cluster's centre). A cluster that is not convex, or the whole object, has no single such side, so a
new polytope picks one cluster point on its start plane, moves it 2ε inside the solid, and orients
every plane it draws so that this seed stays inside; an added plane is oriented to keep the
polytope's centroid inside. The all-planes polytope uses the side holding most of the cluster.
Fitness (paper eq. 2–4)::

    F(I) = α·F_g(I) + β·F_p(I) − γ·|I| / n_max

* ``F_g``: fraction of the cluster's points within ε of the surface of some polytope of ``I``
  (``|min_i d_i(o)| < ε``, with ``d_i`` the polytope signed distance ``min_j(d_j − n_j·x)``).
* ``F_p``: the per-polytope term, the fraction of a polytope's voxels inside the target volume
  (``V(h) < τ``). The paper SUMS it over the polytopes of ``I``; a sum grows by up to 1 with every
  polytope while the size penalty only costs γ/n_max, so more polytopes would be rewarded blindly.
  We use the MEAN over ``I`` instead: it stays in [0, 1], a polytope that is fully inside costs
  nothing, one that leaks out of the target lowers it, and the number of parts is decided by
  ``F_g`` against the size penalty alone.

Speed: every per-plane quantity is computed once per cluster: for each oriented plane, its signed
distance at the sampled points (F_g) and a bit mask of the voxel nodes on its inner side (F_p). A
polytope's terms are then a ``min`` over a few rows and an AND of a few bit masks, cached by its
(plane ids, signs) key, so an evaluation costs microseconds and no vertex enumeration is needed
during the search; pycddlib (through ``Polytope``) runs only for the returned polytopes. The cost
per generation is linear in the number of planes, so a cluster with many planes cannot stall it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from polysim.solvers.problem import ClusterProblem, PolytopeCandidate, Solver
from polysim.util.deadline import Deadline
from polysim.errors import PolysimError
from polysim.geometry.vertices import polytope_of
from polysim.stages.volume import grid_for, grid_nodes

#: A polytope: sorted tuple of (plane id, sign) pairs.
Key = tuple[tuple[int, int], ...]
#: An individual: a tuple of polytope keys (order matters for crossover).
Individual = tuple[Key, ...]


@dataclass(frozen=True)
class EvolveConfig:
    """Parameters of the EA; defaults are the authors' (``main_csg.cpp``) unless noted.

    Attributes:
        population: individuals per generation.
        tournament: tournament size of the selection.
        crossover_rate: probability that a selected pair is recombined.
        mutation_rate: probability that an offspring is mutated.
        min_planes, max_planes: planes drawn for a new random polytope (the walk on G_N stops
            early when it runs out of planes). Authors: 4–6; we allow 8 so prisms fit.
        max_polytopes: n_max, the most polytopes an individual may hold (normalises the size term;
            8 so a whole-object solve can hold a table's five parts).
        max_iterations: generation cap (authors: 30; 100 lets small parts be found, at ~20 ms a
            generation).
        stall_iterations: stop when the best fitness has not improved for this many generations
            (authors: 30 = never before the cap).
        alpha, beta, gamma: weights of F_g, F_p and the size penalty (paper: 1, 1, 0.1).
        voxel: voxel step for F_p as a fraction of the problem bounds' diagonal (authors: 0.05 of
            a unit cube, i.e. ~0.03 of its diagonal).
        inside_tolerance: τ, a voxel counts as inside when ``V < τ``; in multiples of the voxel
            step (the target surface is blurred by about half a grid step).
        max_points: cluster points sampled (with the rng) for F_g; more adds time, not accuracy.
        accept_score: accept the all-planes polytope of the cluster without search when both its
            F_p and its F_g reach this value (authors: F_p == 1); also the F_p up to which a new
            random polytope is closed with seed-side planes (``Operators._close``).
        min_voxels: a polytope with fewer voxel nodes than this is empty and never created.
        restarts: independent runs (each its own random population, generations and polish) whose
            fittest result is kept: one run can settle in a local optimum whose fitness is close to
            another's with a different part count.
        face_angle: a face of the result may move to another pool plane whose outward normal is
            within this angle of its own (degrees; :func:`refine_faces`).
        face_tolerance: ... while the fitness drops by at most this much per polytope of the result
            (dimensionless, the fitness's scale). 0 moves a face only where the fitness does not drop:
            paying fitness for support mends thin legs at high noise but misplaces faces on some
            multi-part objects and real scans (CHANGELOG), so it is not the default.
    """

    population: int = 50
    tournament: int = 2
    crossover_rate: float = 0.4
    mutation_rate: float = 0.4
    min_planes: int = 4
    max_planes: int = 8
    max_polytopes: int = 8
    max_iterations: int = 100
    stall_iterations: int = 25
    alpha: float = 1.0
    beta: float = 1.0
    gamma: float = 0.1
    voxel: float = 0.015
    inside_tolerance: float = 0.5
    max_points: int = 2000
    accept_score: float = 0.99
    min_voxels: int = 4
    restarts: int = 3
    face_angle: float = 10.0
    face_tolerance: float = 0.0

    def __post_init__(self) -> None:
        if self.population < 2 or self.tournament < 1 or self.max_polytopes < 1 or self.restarts < 1:
            raise PolysimError("evolve: population >= 2, tournament >= 1, max_polytopes >= 1 and restarts >= 1 "
                               "required")
        if not (1 <= self.min_planes <= self.max_planes):
            raise PolysimError(f"evolve: need 1 <= min_planes <= max_planes, got {self.min_planes}, {self.max_planes}")
        if not (0.0 < self.voxel < 0.5):
            raise PolysimError(f"evolve: voxel must be in (0, 0.5) of the diagonal, got {self.voxel}")


@dataclass(frozen=True)
class PolytopeTerms:
    """Cached per-polytope quantities."""

    fp: float  # F_p: fraction of its voxels inside the target
    cover: np.ndarray  # packed bits: sampled points within ε of its surface
    covered: int  # number of those points
    voxels: int  # number of voxel nodes inside it


def _popcount(bits: np.ndarray) -> int:
    return int(np.bitwise_count(bits).sum())


class ClusterFitness:
    """Fitness of individuals for one cluster, with every per-plane term precomputed.

    Attributes:
        pool: the planes a polytope may use: the cluster's planes P_c and their G_N neighbours.
        oriented: (2·|pool|, 2) int64 rows (plane id, sign), both signs of every pool plane.
        primary: plane id -> the sign whose inner side holds most of the cluster's points.
        seeds: the sampled cluster points moved 2ε inward along their normals (inside the solid).
    """

    def __init__(self, problem: ClusterProblem, config: EvolveConfig, rng: np.random.Generator):
        self.problem = problem
        self.config = config
        planes = np.asarray(problem.planes, dtype=np.float64).reshape(-1, 4)
        k = len(planes)
        own = np.unique(np.asarray(problem.plane_ids, dtype=np.int64))
        if len(own) == 0 or own.min() < 0 or own.max() >= k:
            raise PolysimError(f"evolve: cluster {problem.index} has no valid planes")
        adjacency = np.asarray(problem.adjacency, dtype=bool)
        pool = np.union1d(own, np.flatnonzero(adjacency[own].any(axis=0)))
        pts = np.asarray(problem.points, dtype=np.float64).reshape(-1, 3)
        if len(pts) == 0:
            raise PolysimError(f"evolve: cluster {problem.index} has no points")
        self._sample = np.arange(len(pts))
        if len(pts) > config.max_points:
            self._sample = np.sort(rng.choice(len(pts), config.max_points, replace=False))
            pts = pts[self._sample]
        self.points = pts
        eps = float(problem.epsilon)
        self.epsilon = eps
        # Orientation. Every pool plane is offered with both signs; a new polytope orients its planes
        # so that one interior seed point (a cluster point pushed 2ε inside) is inside all of them.
        # ``primary`` is the side holding most of the cluster (used for the all-planes polytope).
        side = planes[pool, 3][:, None] - planes[pool, :3] @ pts.T  # >0 inner side
        out_pos = (side < -eps).mean(axis=1)
        out_neg = (side > eps).mean(axis=1)
        rows: list[tuple[int, int]] = []
        self.primary: dict[int, int] = {}
        for j, pid in enumerate(pool):
            primary = 1 if out_pos[j] <= out_neg[j] else -1
            self.primary[int(pid)] = primary
            rows += [(int(pid), primary), (int(pid), -primary)]
        self.oriented = np.array(rows, dtype=np.int64)
        self.index_of = {(int(p), int(s)): i for i, (p, s) in enumerate(self.oriented)}
        nrm = np.asarray(problem.normals, dtype=np.float64).reshape(-1, 3)
        if len(nrm) != len(np.asarray(problem.points).reshape(-1, 3)):
            raise PolysimError(f"evolve: cluster {problem.index} needs one normal per point")
        if len(nrm) > len(pts):
            nrm = nrm[self._sample]
        self.seeds = pts - 2.0 * eps * nrm  # just inside the surface
        on_plane = np.abs(side) < eps
        self.on_plane = {int(pid): np.flatnonzero(on_plane[j]) for j, pid in enumerate(pool)}
        self.own = own
        self.pool = pool
        self.neighbours = {int(p): [int(q) for q in pool if adjacency[p, q]] for p in pool}
        signed = planes[self.oriented[:, 0]] * self.oriented[:, 1:2].astype(np.float64)
        self.signed_planes = signed
        # F_g: signed distance of every sampled point to every oriented plane, plus the bounds box.
        lo, hi = np.asarray(problem.bounds, dtype=np.float64)
        self.bounds = (lo, hi)
        self.point_sd = signed[:, 3][:, None] - signed[:, :3] @ pts.T
        box_sd = np.minimum(pts - lo, hi - pts).min(axis=1)
        self.box_sd = box_sd
        # F_p: voxel nodes over the bounds; bit mask per oriented plane and of the target's inside.
        diag = float(np.linalg.norm(hi - lo))
        step = config.voxel * diag
        origin, shape = grid_for(lo, hi, step)
        nodes = grid_nodes(origin, step, shape)
        nodes = nodes[np.all((nodes >= lo) & (nodes <= hi), axis=1)]
        tau = config.inside_tolerance * step
        self.target_bits = np.packbits(problem.volume(nodes) < tau)
        self.plane_bits = np.packbits((signed[:, 3][:, None] - signed[:, :3] @ nodes.T) >= 0.0, axis=1)
        self.n_nodes = len(nodes)
        self.nodes = nodes
        self.voxel_step = step
        self.cache: dict[Key, PolytopeTerms] = {}
        # the input points near each oriented pool plane and facing its way, with their weights
        # exp(-r²/2σ²) by their distance r from it (σ = ε / FACE_BAND, the noise ε was set from)
        self.face_points: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        if problem.samples is not None:
            cloud, cloud_normals = (np.asarray(a, dtype=np.float64).reshape(-1, 3) for a in problem.samples)
            sigma = eps / FACE_BAND
            facing = np.cos(np.radians(FACE_FACING))
            for pid in pool:
                r = cloud @ planes[pid, :3] - planes[pid, 3]
                along = cloud_normals @ planes[pid, :3]
                for sign in (1, -1):
                    near = np.flatnonzero((np.abs(r) <= FACE_BAND * sigma) & (sign * along >= facing))
                    self.face_points[(int(pid), sign)] = (cloud[near], np.exp(-0.5 * (r[near] / sigma) ** 2))
        self.support_cache: dict[tuple[Key, tuple[int, int]], float] = {}

    # ------------------------------------------------------------------ per polytope
    def terms(self, key: Key) -> PolytopeTerms:
        """F_p, coverage and voxel count of a polytope (cached by its key)."""
        hit = self.cache.get(key)
        if hit is not None:
            return hit
        idx = [self.index_of[ps] for ps in key]
        inside = np.bitwise_and.reduce(self.plane_bits[idx], axis=0)
        voxels = _popcount(inside)
        fp = _popcount(inside & self.target_bits) / voxels if voxels else 0.0
        sd = np.minimum(self.point_sd[idx].min(axis=0), self.box_sd)
        near = np.abs(sd) < self.epsilon
        terms = PolytopeTerms(fp=float(fp), cover=np.packbits(near), covered=int(near.sum()), voxels=voxels)
        self.cache[key] = terms
        return terms

    def support(self, key: Key, face: tuple[int, int]) -> float:
        """How well the input points sit on one face of a polytope: the points facing the face's
        way near its plane and inside every other half-space of the polytope and the bounds, each
        weighted by the Gaussian of its distance to the plane at the noise σ (cached). 0 without
        ``ClusterProblem.samples``."""
        hit = self.support_cache.get((key, face))
        if hit is not None:
            return hit
        pts, weight = self.face_points.get(face, (np.zeros((0, 3)), np.zeros(0)))
        total = 0.0
        if len(pts):
            lo, hi = self.bounds
            others = self.signed_planes[[self.index_of[ps] for ps in key if ps != face]]
            inside = (others[:, 3][:, None] - others[:, :3] @ pts.T >= 0.0).all(axis=0)
            inside &= np.all((pts >= lo) & (pts <= hi), axis=1)
            total = float(weight[inside].sum())
        self.support_cache[(key, face)] = total
        return total

    def valid(self, key: Key) -> bool:
        return len(key) > 0 and self.terms(key).voxels >= self.config.min_voxels

    # ------------------------------------------------------------------ per individual
    def parts(self, individual: Individual) -> tuple[float, float]:
        """(F_g, F_p) of an individual (F_p is the mean over its polytopes, see the module doc)."""
        if not individual:
            return 0.0, 0.0
        terms = [self.terms(k) for k in individual]
        cover = np.bitwise_or.reduce(np.stack([t.cover for t in terms]), axis=0)
        fg = _popcount(cover) / len(self.points)
        fp = float(np.mean([t.fp for t in terms]))
        return fg, fp

    def __call__(self, individual: Individual) -> float:
        if not individual:
            return -np.inf
        fg, fp = self.parts(individual)
        c = self.config
        return c.alpha * fg + c.beta * fp - c.gamma * len(individual) / c.max_polytopes

    def all_planes_key(self) -> Key:
        """The polytope of every cluster plane in its primary orientation (the early-accept test)."""
        return tuple(sorted((int(p), self.primary[int(p)]) for p in self.own))

    def sign_for(self, pid: int, point: np.ndarray) -> int:
        """The orientation of plane ``pid`` that keeps ``point`` inside."""
        row = self.problem.planes[pid]
        return 1 if row[3] - row[:3] @ point >= 0.0 else -1

    def interior_point(self, key: Key) -> np.ndarray:
        """A point inside a polytope: the mean of its voxel nodes (inside, as it is convex)."""
        idx = [self.index_of[ps] for ps in key]
        inside = np.unpackbits(np.bitwise_and.reduce(self.plane_bits[idx], axis=0), count=self.n_nodes).astype(bool)
        return self.nodes[inside].mean(axis=0)


# ---------------------------------------------------------------------- variation
class Operators:
    """Random polytopes, crossover and mutation, all drawing from one Generator."""

    def __init__(self, fit: ClusterFitness, config: EvolveConfig, rng: np.random.Generator):
        self.fit = fit
        self.config = config
        self.rng = rng

    def random_polytope(self, attempts: int = 8) -> Key | None:
        """A random cluster plane, then a random walk to neighbours on G_N (paper: initialisation).

        Each plane is oriented so that a seed point just inside the start plane's face stays inside.
        """
        c, rng, fit = self.config, self.rng, self.fit
        for _ in range(attempts):
            count = int(rng.integers(c.min_planes, c.max_planes + 1))
            current = int(fit.own[rng.integers(len(fit.own))])
            members = fit.on_plane[current]
            if len(members) == 0:
                continue
            seed = fit.seeds[members[rng.integers(len(members))]]
            chosen = {current: fit.sign_for(current, seed)}
            while len(chosen) < min(count, len(fit.pool)):
                options = [q for q in fit.neighbours[current] if q not in chosen]
                if not options:  # no unused neighbour left: any unused pool plane (as the authors)
                    options = [int(q) for q in fit.pool if int(q) not in chosen]
                current = options[int(rng.integers(len(options)))]
                chosen[current] = fit.sign_for(current, seed)
            key = self._close(tuple(sorted(chosen.items())), seed)
            if fit.valid(key):
                return key
        return None

    def _close(self, key: Key, seed: np.ndarray) -> Key:
        """Add the G_N neighbour plane (oriented to keep ``seed`` inside) that raises F_p most, while
        one does and F_p < ``accept_score``: the planes of the seed's part that the walk missed (a
        polytope that already fits is left alone, so a roof's eaves are not trimmed to the walls).
        A thin part (a table leg: six planes, four of them in parallel pairs) is rarely drawn whole
        by the walk, and one missing plane lets it leak far out of the target, so selection never
        keeps it to be repaired."""
        fit = self.fit
        fp = fit.terms(key).fp
        while fp < self.config.accept_score:
            used = {p for p, _ in key}
            options = sorted({q for p in used for q in fit.neighbours[p]} - used)
            trials = [tuple(sorted(key + ((q, fit.sign_for(q, seed)),))) for q in options]
            trials = [t for t in trials if fit.valid(t)]
            if not trials:
                break
            best = max(trials, key=lambda t: fit.terms(t).fp)
            if fit.terms(best).fp <= fp:
                break
            key, fp = best, fit.terms(best).fp
        return key

    def random_individual(self) -> Individual:
        size = int(self.rng.integers(1, self.config.max_polytopes + 1))
        out: list[Key] = []
        for _ in range(size):
            key = self.random_polytope()
            if key is not None and key not in out:
                out.append(key)
        return tuple(out)

    def crossover(self, a: Individual, b: Individual) -> tuple[Individual, Individual]:
        """Exchange tails: a[:i] + b[j:] and b[:j] + a[i:] (sequences of polytopes swap)."""
        if not a or not b:
            return a, b
        i = int(self.rng.integers(len(a) + 1))
        j = int(self.rng.integers(len(b) + 1))
        return self._clean(a[:i] + b[j:]), self._clean(b[:j] + a[i:])

    def mutate(self, ind: Individual) -> Individual:
        """One of the paper's three modes: replace polytopes, add/remove a polytope, modify a polytope
        (add a plane as the paper, swap one as the authors' code does, or drop one)."""
        rng, fit = self.rng, self.fit
        mode = int(rng.integers(3))
        out = list(ind)
        if mode == 0 and out:  # replace random polytopes by new random ones
            for pos in np.flatnonzero(rng.random(len(out)) < max(0.5, 1.0 / len(out))):
                new = self.random_polytope()
                if new is not None:
                    out[int(pos)] = new
        elif mode == 1:  # add or remove a random polytope
            if out and (len(out) >= self.config.max_polytopes or rng.random() < 0.5):
                del out[int(rng.integers(len(out)))]
            else:
                new = self.random_polytope()
                if new is not None:
                    out.insert(int(rng.integers(len(out) + 1)), new)
        elif out:  # modify a polytope: add a plane (paper), swap one (authors' MODIFY) or drop one
            pos = int(rng.integers(len(out)))
            key = out[pos]
            used = {p for p, _ in key}
            options = sorted({q for p in used for q in fit.neighbours[p]} - used)
            if not options:
                options = sorted({int(q) for q in fit.pool} - used)
            if options:
                pid = options[int(rng.integers(len(options)))]
                centre = fit.interior_point(key)
                how = int(rng.integers(3)) if len(key) > 1 else 0  # 0 add, 1 swap, 2 remove
                kept = key
                if how:
                    drop = int(rng.integers(len(key)))
                    kept = key[:drop] + key[drop + 1:]
                new = kept if how == 2 else tuple(sorted(kept + ((pid, fit.sign_for(pid, centre)),)))
                if fit.valid(new):
                    out[pos] = new
        return self._clean(tuple(out))

    def _clean(self, ind: Individual) -> Individual:
        seen: list[Key] = []
        for k in ind:
            if k not in seen:
                seen.append(k)
        return tuple(seen[: self.config.max_polytopes])


def _elite(fit: ClusterFitness, population: Sequence[Individual], n_max: int) -> Individual:
    """Assemble an individual from the population-wide best polytopes (paper: elite selection).

    Distinct polytopes are ranked by F_p (ties: more covered points first) and added greedily while
    the fitness improves: the best per-polytope scores, without padding with redundant slivers.
    """
    keys = sorted({k for ind in population for k in ind})
    ranked = sorted(keys, key=lambda k: (-fit.terms(k).fp, -fit.terms(k).covered, k))
    elite: Individual = ()
    best = -np.inf
    for key in ranked:
        if len(elite) >= n_max:
            break
        trial = elite + (key,)
        score = fit(trial)
        if score > best + 1e-12:
            elite, best = trial, score
    return elite


def _tournament(scores: np.ndarray, size: int, rng: np.random.Generator) -> int:
    picks = rng.integers(len(scores), size=size)
    return int(picks[np.argmax(scores[picks])])


# ---------------------------------------------------------------------- the solver
#: ε is this many noise σ (``StructureConfig.noise_multiple``); face support counts points within
#: this many σ of a face's plane (:meth:`ClusterFitness.support`).
FACE_BAND = 3.0
#: ... whose outward normals are within this angle of the face's (degrees).
FACE_FACING = 45.0

#: Non-empty individuals the initial population holds before a spent time limit stops it: the
#: best of a few random guesses, not the first one.
MIN_POPULATION_AT_LIMIT = 8


def evolve_cluster(problem: ClusterProblem, config: EvolveConfig = EvolveConfig(),
                   rng: np.random.Generator | None = None, progress=None,
                   deadline: Deadline | None = None) -> list[PolytopeCandidate]:
    """Polytopes fitting one cluster: the fittest of ``config.restarts`` runs of the paper's EA,
    each ending in a greedy :func:`polish` of its best individual.

    Args:
        problem: the cluster (points, planes P_c, G_N, target volume, ε, bounds).
        config: EA parameters.
        rng: the only source of randomness (same rng state -> same result).
        progress: a ``Progress`` (a bar over generations) or None.
        deadline: a wall-clock budget; once it is spent the generations (and the polish) stop and
            the best individual so far is returned (``deadline.hit`` then says so). The initial
            population stops growing at the limit once it holds ``MIN_POPULATION_AT_LIMIT``
            non-empty individuals.

    Returns:
        The polytopes of the best individual (empty ones never occur), each with its F_p as score.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    fit = ClusterFitness(problem, config, rng)
    ops = Operators(fit, config, rng)
    label = f"cluster {problem.index}" if problem.index >= 0 else "object"
    full = fit.all_planes_key()
    if fit.valid(full):
        fg, fp = fit.parts((full,))
        if fp >= config.accept_score and fg >= config.accept_score:
            if progress is not None:
                progress.bar(1, 1, label)
            return _candidates(fit, (full,))
    best: Individual = ()
    total = config.restarts * config.max_iterations
    for run in range(config.restarts):  # past the limit, the runs already made stand
        if run and deadline is not None and deadline.expired():
            break
        found = _evolve(fit, ops, config, rng, progress, deadline, label, run)
        if not best or fit(found) > fit(best) + 1e-12:
            best = found
    if progress is not None:
        progress.bar(total, total, label)
    return _candidates(fit, refine_faces(fit, best, deadline))


def _evolve(fit: ClusterFitness, ops: Operators, config: EvolveConfig, rng: np.random.Generator, progress,
            deadline: Deadline | None, label: str, run: int) -> Individual:
    """Run ``run`` of the EA from a random population, its best individual polished (the
    progress bar counts the generations of every run)."""
    full = fit.all_planes_key()
    population: list[Individual] = []
    for _ in range(config.population):  # past the limit, stop once a few non-empty individuals exist
        population.append(ops.random_individual())
        if (deadline is not None and sum(map(bool, population)) >= MIN_POPULATION_AT_LIMIT
                and deadline.expired()):
            break
    population = [ind for ind in population if ind] or [((full,) if fit.valid(full) else ())]
    best: Individual = max(population, key=fit)
    best_score = fit(best)
    stall = 0
    for gen in range(config.max_iterations):
        if deadline is not None and deadline.expired():
            break
        if progress is not None:
            progress.bar(run * config.max_iterations + gen, config.restarts * config.max_iterations, label)
        elite = _elite(fit, population, config.max_polytopes)
        scores = np.array([fit(ind) for ind in population])
        nxt: list[Individual] = [best] + ([elite] if elite else [])
        while len(nxt) < config.population:
            if deadline is not None and deadline.expired():  # a large problem's generation is long
                break
            a = population[_tournament(scores, config.tournament, rng)]
            b = population[_tournament(scores, config.tournament, rng)]
            if rng.random() < config.crossover_rate:
                a, b = ops.crossover(a, b)
            for child in (a, b):
                if rng.random() < config.mutation_rate:
                    child = ops.mutate(child)
                if child and len(nxt) < config.population:
                    nxt.append(child)
        population = nxt
        gen_best = max(population, key=fit)
        gen_score = fit(gen_best)
        if gen_score > best_score + 1e-9:
            best, best_score, stall = gen_best, gen_score, 0
        else:
            stall += 1
            if stall >= config.stall_iterations:
                break
    return polish(fit, best, deadline)


def polish(fit: ClusterFitness, individual: Individual, deadline: Deadline | None = None) -> Individual:
    """Greedy local search on the best individual, deterministic and cheap (terms are cached).

    Moves: drop a polytope, drop a plane, or swap a plane for another pool plane (oriented to keep
    the polytope's centroid inside). A move is taken when it raises ``(fitness to 1e-3, voxels of all
    polytopes, -planes)`` lexicographically, so the search ends. Growing one piece to a whole
    part at equal fitness lets its twin piece go next: two-step moves the random operators rarely
    hit (an H-shape's uprights found as two overlapping halves each). Stops early, keeping the
    moves made so far, once ``deadline`` is spent.
    """

    def potential(ind: Individual) -> tuple[float, int, int]:
        return (round(fit(ind), 3), sum(fit.terms(k).voxels for k in ind), -sum(len(k) for k in ind))

    best = individual
    current = potential(best)
    while deadline is None or not deadline.expired():
        move = None
        for i, key in enumerate(best):
            trials: list[Individual] = []
            if len(best) > 1:
                trials.append(best[:i] + best[i + 1:])
            centre = fit.interior_point(key)
            used = {p for p, _ in key}
            for j in range(len(key)):
                rest = key[:j] + key[j + 1:]
                options = [rest] + [tuple(sorted(rest + ((int(q), fit.sign_for(int(q), centre)),)))
                                    for q in fit.pool if int(q) not in used]
                trials += [tuple(dict.fromkeys(best[:i] + (k,) + best[i + 1:])) for k in options if fit.valid(k)]
            for trial in trials:
                value = potential(trial)
                if value > current:
                    move, current = trial, value
                    break
            if move is not None:
                break
        if move is None:
            return best
        best = move
    return best


def refine_faces(fit: ClusterFitness, individual: Individual, deadline: Deadline | None = None) -> Individual:
    """Each face of the result moved to the near-parallel pool plane (outward normals within
    ``face_angle``) on which the input points sit better (``ClusterFitness.support``), while the
    fitness stays within ``face_tolerance`` per polytope of the individual's.

    Parallel faces closer than the fit band ε (a table leg's outer face beside the top's side
    plane, at noise as wide as their gap) are the same to the fitness: it counts points within ε
    of any surface and voxels of a target blurred by the noise. Where the noisy points lie tells
    the two planes apart. Greedy (the largest gain first) and deterministic; no individual is
    visited twice, and the moves made so far stand once ``deadline`` is spent.
    """
    if not individual or not fit.face_points:
        return individual
    c = fit.config
    planes = np.asarray(fit.problem.planes, dtype=np.float64)
    floor = fit(individual) - c.face_tolerance * len(individual)
    cos = np.cos(np.radians(c.face_angle))
    best, seen = individual, {individual}
    while deadline is None or not deadline.expired():
        move, gain = None, 0.0
        for i, key in enumerate(best):
            used = {p for p, _ in key}
            for j, (pid, sign) in enumerate(key):
                own = fit.support(key, (pid, sign))
                dots = planes[fit.pool, :3] @ (sign * planes[pid, :3])
                for q, dot in zip(fit.pool, dots):
                    if int(q) in used or abs(dot) < cos:
                        continue
                    face = (int(q), 1 if dot > 0 else -1)
                    new = tuple(sorted(key[:j] + key[j + 1:] + (face,)))
                    if not fit.valid(new) or fit.support(new, face) - own <= gain:
                        continue
                    trial = tuple(dict.fromkeys(best[:i] + (new,) + best[i + 1:]))
                    if trial not in seen and fit(trial) >= floor:
                        move, gain = trial, fit.support(new, face) - own
        if move is None:
            return best
        best = move
        seen.add(best)
    return best


def _candidates(fit: ClusterFitness, individual: Individual) -> list[PolytopeCandidate]:
    out = []
    planes = np.asarray(fit.problem.planes, dtype=np.float64)
    for key in individual:
        try:
            poly = polytope_of(planes, key, np.asarray(fit.problem.bounds, dtype=np.float64),
                               fit.interior_point(key))
            if poly.is_empty:
                continue
        except PolysimError:  # numerically degenerate plane set: not a usable part
            continue
        out.append(PolytopeCandidate(
            plane_ids=tuple(p for p, _ in key),
            signs=tuple(s for _, s in key),
            polytope=poly,
            score=fit.terms(key).fp,
            cluster=int(fit.problem.index),
        ))
    return out


#: The EA behind the solver seam: settings ``Config.evolve``, the whole object by default.
SOLVER = Solver(solve=evolve_cluster, settings="evolve", scope="object")
