"""Polytope solvers behind one seam: a ``ClusterProblem`` in, ``PolytopeCandidate``s out.

``SOLVERS`` maps a ``Config.solver`` name to the ``SOLVER`` record (``polysim.solvers.problem.Solver``)
of the module of that name in this package. A new solver is one module exposing ``SOLVER`` plus its
name in the tuple below; settings of its own are a frozen dataclass and one ``Config`` field.
``Config.solver = "auto"`` (the default) picks one of them per object by its plane count
(``polysim.config.Config.solver_for``).
"""

from importlib import import_module

from polysim.solvers.problem import ClusterProblem, PolytopeCandidate, Solver

SOLVERS: dict[str, Solver] = {name: import_module(f"polysim.solvers.{name}").SOLVER for name in ("ea", "exact")}
#: Every valid ``Config.solver``: a solver's name, or "auto".
SOLVER_NAMES: tuple[str, ...] = ("auto", *SOLVERS)

__all__ = ["SOLVERS", "SOLVER_NAMES", "ClusterProblem", "PolytopeCandidate", "Solver"]
