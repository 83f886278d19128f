"""The reconstruction stages, in pipeline order (``polysim.pipeline`` wires them):

1. ``planes``     — fitted planes and a plane label per input point (paper §3.1).
2. ``structure``  — the structured cloud O_s: planar, crease and corner samples (§3.2).
3. ``clustering`` — weakly convex clusters of the structured cloud (§3.3; skipped at object scope).
4. ``volume``     — the target volume each solver problem is scored against (§3.4).
   (then ``polysim.solvers`` turns each problem into polytope candidates)
5. ``filter``     — the candidates kept as parts (§3.6).

Mesh files take their own path: ``mesh_decompose`` splits the mesh's winding-number solid
(``polysim.io.mesh_solid``) into convex parts within a tolerance (``polysim.pipeline`` wires it).
"""
