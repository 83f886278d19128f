"""Polytope solvers: a ``ClusterProblem`` in, ``PolytopeCandidate``s out (``polysim.solvers.problem``)."""
