"""Physics checks of a collision asset in MuJoCo: convexity per part and drop tests.

``assets`` reads what is checked, ``convexity`` and ``drops`` are the two kinds of check, ``report``
runs them and collects the verdict; ``config`` holds the thresholds.
"""

from polysim.checks.assets import Asset, Geom, asset_from_mujoco, asset_from_parts, load_asset
from polysim.checks.config import ORIENTATIONS, QUICK, CheckConfig
from polysim.checks.convexity import PartReport, part_report
from polysim.checks.drops import DropReport, drop_scene, drop_test
from polysim.checks.report import CheckReport, Comparison, check, check_asset, check_parts, quick_check

__all__ = ["ORIENTATIONS", "QUICK", "Asset", "CheckConfig", "CheckReport", "Comparison", "DropReport", "Geom",
           "PartReport", "asset_from_mujoco", "asset_from_parts", "check", "check_asset", "check_parts", "drop_scene",
           "drop_test", "load_asset", "part_report", "quick_check"]
