"""Stage 1, plane extraction: ``extract_planes(cloud, PlaneConfig())`` -> ``Planes``."""

from polysim.stages.planes.extract import (PlaneConfig, Planes, extract_planes, fit_plane, local_pca, match_planes,
                                           occupied_cells, residuals, robust_sigma)

__all__ = ["PlaneConfig", "Planes", "extract_planes", "fit_plane", "local_pca", "match_planes", "occupied_cells",
           "residuals", "robust_sigma"]
