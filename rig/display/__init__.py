"""Pages any browser shows, driven by the rig: the calibration pattern (full-screen) and the
SLAT walker's page (the marker and what is left to walk)."""

from rig.display.server import DisplayServer, scale_for_view
from rig.display.walk import WalkPage

__all__ = ["DisplayServer", "WalkPage", "scale_for_view"]
