"""Polytope solvers behind one seam: a ``ClusterProblem`` in, ``PolytopeCandidate``s out.

``SOLVERS`` maps a ``Config.solver`` name to the ``SOLVER`` record (``polysim.solvers.problem.Solver``)
of the module of that name in this package. A new solver is one module exposing ``SOLVER`` plus its
name in the tuple below; settings of its own are a frozen dataclass and one ``Config`` field.
"""

from importlib import import_module

from polysim.solvers.problem import ClusterProblem, PolytopeCandidate, Solver

SOLVERS: dict[str, Solver] = {name: import_module(f"polysim.solvers.{name}").SOLVER for name in ("ea", "exact")}

__all__ = ["SOLVERS", "ClusterProblem", "PolytopeCandidate", "Solver"]
