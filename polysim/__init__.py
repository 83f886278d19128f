"""polysim: a point cloud in, a small union of exact convex polytopes out, as physics assets.

Heavy modules load lazily so that ``import polysim`` and ``polysim --help`` stay fast.
"""

from __future__ import annotations

from importlib import import_module

from polysim.geometry.cloud import PointCloud
from polysim.errors import PolysimError

__version__ = "0.1.0"

# public name -> module that defines it
_LAZY = {
    "load": "polysim.io",
    "Polytope": "polysim.geometry.polytope",
    "reconstruct": "polysim.pipeline",
    "Reconstruction": "polysim.pipeline",
    "Config": "polysim.pipeline",
}

__all__ = ["PointCloud", "PolysimError", "__version__", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'polysim' has no attribute {name!r}")
