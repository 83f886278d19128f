"""Exact polytope solver: plane arrangement + minimum set cover, no randomness.

``solve.py`` runs the steps: ``arrangement`` (cells), ``labelling`` (inside/outside), ``candidates``
(maximal convex unions of inside cells) and ``selection`` (the minimum cover, an integer program).
"""

from polysim.solvers.exact.config import TIE_BREAKS, ExactConfig
from polysim.solvers.exact.solve import SOLVER, ExactResult, merge_problems, solve, solve_cluster, solve_detailed

__all__ = ["SOLVER", "ExactConfig", "ExactResult", "TIE_BREAKS", "merge_problems", "solve", "solve_cluster",
           "solve_detailed"]
