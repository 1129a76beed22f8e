"""The pattern display: a page any browser shows full-screen, driven by the calibration."""

from rig.display.server import DisplayServer, scale_for_view

__all__ = ["DisplayServer", "scale_for_view"]
