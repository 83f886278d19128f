"""Checks of polysim's outputs: physics of a collision asset in MuJoCo (``report``: convexity per
part and drop tests) and fidelity of the parts to their input (``fidelity``).

The names load lazily: the pipeline measures fidelity without importing MuJoCo, whose GL backend
is fixed by its first import (the preview renders before the physics check for that reason).
"""

from __future__ import annotations

from importlib import import_module

_REPORT = ("ORIENTATIONS", "QUICK", "Asset", "CheckConfig", "CheckReport", "Comparison", "DropReport", "Geom",
           "PartReport", "asset_from_mujoco", "asset_from_parts", "check", "check_asset", "check_parts",
           "drop_scene", "drop_test", "load_against", "load_asset", "part_report", "quick_check", "time_scale")
_FIDELITY = ("Fidelity", "FidelityThresholds", "measure")

__all__ = [*_REPORT, *_FIDELITY]


def __getattr__(name: str):
    if name in _REPORT:
        return getattr(import_module("polysim.checks.report"), name)
    if name in _FIDELITY:
        return getattr(import_module("polysim.checks.fidelity"), name)
    raise AttributeError(f"module 'polysim.checks' has no attribute {name!r}")
