"""Selection (step 4 of the exact solver): a minimum-cardinality, then minimum-overlap cover of the inside cells.

Integer program (HiGHS through ``scipy.optimize.milp``) over binary x_j (candidate j is a part),
binary u_i (required cell i stays uncovered) and y_k in [0, 1] (inside cell k is covered)::

    min  Σ_j x_j·c_j + Σ_i u_i·p_i − Σ_k y_k·g_k
    s.t. Σ_{j ∋ i} x_j + u_i >= 1   for every required cell i
         y_k <= Σ_{j ∋ k} x_j        for every inside cell k

The costs (built by the caller) are one per part plus small tie-breakers: c_j = 1 + w·(volume_j +
outside_j) and g_k = w·(1 + δ)·volume_k, so the tie-breaker is w·(overlap − δ·covered volume):
fewer parts first, then less overlap, then more of the inside covered; p_i is a cell's inside volume
in parts (negligible cells may stay uncovered). At the time limit the best cover found is used;
without one a greedy cover is (both reported).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import Bounds, LinearConstraint, milp
from scipy.sparse import coo_matrix, hstack, identity


@dataclass(frozen=True)
class Selection:
    """The chosen candidates and how they were found.

    Attributes:
        chosen: sorted indices into the candidate list.
        uncovered: indices (into the required cells) left uncovered.
        method: ``"milp"`` (proven optimal), ``"milp-time-limit"`` (best found at the limit) or
            ``"greedy"`` (fallback, no integer solution).
        objective: value of the objective for ``chosen``.
    """

    chosen: np.ndarray
    uncovered: np.ndarray
    method: str
    objective: float


def select_cover(cover: np.ndarray, costs: np.ndarray, penalties: np.ndarray, time_limit: float,
                 credit_cover: np.ndarray | None = None, credits: np.ndarray | None = None) -> Selection:
    """Solve the cover program (see the module docstring).

    Args:
        cover: (required cells, candidates) bool, candidate j covers required cell i.
        costs: (candidates,) cost of taking each, in parts.
        penalties: (required cells,) cost of leaving each uncovered, in parts.
        time_limit: seconds for HiGHS.
        credit_cover, credits: optional (cells, candidates) bool and (cells,) gains g_k for
            covering cells at all (the overlap / coverage tie-breaker).
    """
    n_cells, n_cand = cover.shape
    if n_cells == 0:
        return Selection(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64), "milp", 0.0)
    if credit_cover is None or credits is None:
        credit_cover, credits = np.zeros((0, n_cand), dtype=bool), np.zeros(0)
    n_credit = len(credits)
    need = hstack([coo_matrix(cover.astype(np.float64)), identity(n_cells, format="coo"),
                   coo_matrix((n_cells, n_credit))])
    gain = hstack([coo_matrix(-credit_cover.astype(np.float64)), coo_matrix((n_credit, n_cells)),
                   identity(n_credit, format="coo")])
    rows = [LinearConstraint(need.tocsr(), lb=np.ones(n_cells), ub=np.full(n_cells, np.inf))]
    if n_credit:
        rows.append(LinearConstraint(gain.tocsr(), lb=np.full(n_credit, -np.inf), ub=np.zeros(n_credit)))
    c = np.r_[costs, penalties, -credits]
    integrality = np.r_[np.ones(n_cand + n_cells), np.zeros(n_credit)]
    res = milp(c, constraints=rows, integrality=integrality, bounds=Bounds(0.0, 1.0),
               options={"time_limit": float(time_limit), "disp": False, "presolve": True})
    if res.x is not None:
        x = np.rint(res.x[:n_cand]).astype(bool)
        method = "milp" if res.status == 0 else "milp-time-limit"
    else:
        x = _greedy(cover, costs, penalties)
        method = "greedy"
    covered = cover[:, x].any(axis=1)
    objective = float(costs[x].sum() + penalties[~covered].sum() - credits[credit_cover[:, x].any(axis=1)].sum())
    return Selection(np.flatnonzero(x), np.flatnonzero(~covered), method, objective)


def _greedy(cover: np.ndarray, costs: np.ndarray, penalties: np.ndarray) -> np.ndarray:
    """Classic greedy set cover with penalties: take the candidate with the best penalty saved per
    cost while it saves more than it costs."""
    chosen = np.zeros(cover.shape[1], dtype=bool)
    open_cells = np.ones(cover.shape[0], dtype=bool)
    while chosen.size:  # no candidates (a search cut short before any grew): nothing to choose
        saved = (penalties * open_cells) @ cover
        saved[chosen] = 0.0
        ratio = saved / costs
        j = int(np.argmax(ratio))
        if saved[j] <= costs[j]:
            break
        chosen[j] = True
        open_cells &= ~cover[:, j]
    return chosen
