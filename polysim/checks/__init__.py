"""Physics checks of a collision asset in MuJoCo: convexity per part and drop tests."""

from polysim.checks.report import (ORIENTATIONS, QUICK, Asset, CheckConfig, CheckReport, Comparison, DropReport, Geom,
                                   PartReport, asset_from_mujoco, asset_from_parts, check, check_asset, check_parts,
                                   drop_scene, drop_test, load_asset, part_report, quick_check)

__all__ = ["ORIENTATIONS", "QUICK", "Asset", "CheckConfig", "CheckReport", "Comparison", "DropReport", "Geom",
           "PartReport", "asset_from_mujoco", "asset_from_parts", "check", "check_asset", "check_parts", "drop_scene",
           "drop_test", "load_asset", "part_report", "quick_check"]
