"""Coverage-optimal pan/tilt (Hörster & Lienhart section 3)."""
