"""The floor every other package stands on: exact convex polytopes, point clouds, plane frames, unions.

Nothing here imports a reconstruction stage, a solver, a check or an exporter.
"""
