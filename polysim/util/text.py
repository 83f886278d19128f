"""Numbers as text for the XML files polysim writes (assets and the checker's drop scenes)."""

from __future__ import annotations

import numpy as np


def fmt_floats(values) -> str:
    """Space-separated floats with 9 significant digits (XML attribute form)."""
    return " ".join(f"{float(v) + 0.0:.9g}" for v in np.ravel(values))  # + 0.0: no "-0"
