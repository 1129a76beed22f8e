"""Tracking: marker detection, SLAT models and filters, distributed filtering."""
