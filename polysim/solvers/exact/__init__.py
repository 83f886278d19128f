"""Exact polytope solver: plane arrangement + minimum set cover, no randomness (``solve.py`` runs it)."""

from polysim.solvers.exact.config import SCOPES, TIE_BREAKS, ExactConfig
from polysim.solvers.exact.solve import ExactResult, merge_problems, solve_cluster, solve_detailed

__all__ = ["ExactConfig", "ExactResult", "SCOPES", "TIE_BREAKS", "merge_problems", "solve_cluster", "solve_detailed"]
