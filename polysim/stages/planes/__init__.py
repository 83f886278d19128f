"""Stage 1, plane extraction (paper §3.1): ``extract_planes(cloud, PlaneConfig())`` -> ``Planes``.

``extract`` runs it: ``segments`` grows and merges plane segments, ``assignment`` gives every point
its plane, ``fitting`` fits planes with the measured noise; ``config`` holds what goes in and out.
"""

from polysim.stages.planes.config import PlaneConfig, Planes
from polysim.stages.planes.extract import extract_planes
from polysim.stages.planes.fitting import fit_plane, local_pca, occupied_cells, residuals, robust_sigma

__all__ = ["PlaneConfig", "Planes", "extract_planes", "fit_plane", "local_pca", "occupied_cells", "residuals",
           "robust_sigma"]
