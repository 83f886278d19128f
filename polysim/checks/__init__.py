"""Checks of polysim's outputs: the physics of a collision asset in MuJoCo and the fidelity of its
parts to the input they were made from.

``assets`` reads what is checked, ``convexity`` and ``drops`` are the two kinds of physics check,
``fidelity`` measures the parts against their input, ``report`` runs them and collects the
verdict; ``config`` holds the physics thresholds. The names load lazily: the pipeline measures
fidelity without importing MuJoCo, whose GL backend is fixed by its first import (the preview
renders before the physics check for that reason).
"""

from __future__ import annotations

from importlib import import_module

_NAMES = {
    "polysim.checks.assets": ("Asset", "Geom", "asset_from_mujoco", "asset_from_parts", "load_asset"),
    "polysim.checks.config": ("ORIENTATIONS", "QUICK", "CheckConfig"),
    "polysim.checks.convexity": ("PartReport", "part_report"),
    "polysim.checks.drops": ("DropReport", "drop_scene", "drop_test", "time_scale"),
    "polysim.checks.fidelity": ("Fidelity", "FidelityThresholds", "measure"),
    "polysim.checks.report": ("CheckReport", "Comparison", "check", "check_asset", "check_parts", "load_against",
                              "quick_check"),
}
_MODULE = {name: module for module, names in _NAMES.items() for name in names}

__all__ = sorted(_MODULE)


def __getattr__(name: str):
    if name in _MODULE:
        return getattr(import_module(_MODULE[name]), name)
    raise AttributeError(f"module 'polysim.checks' has no attribute {name!r}")
