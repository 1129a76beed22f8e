"""Small SLAT scenarios shared by the tests/test_slat_*.py modules (fixed seeds)."""

from __future__ import annotations

from functools import cache

import numpy as np

from track import synth


@cache
def small_tower(seed: int = 3, false_rate: float = 0.0):
    """The tower layout walked once (12 cameras, ~300 steps), optionally with false rows."""
    rng = np.random.default_rng(seed)
    sc, truth = synth.tower(seed=seed, laps=1)
    if false_rate:
        poses = {n: np.array([c["x"], c["y"], c["yaw"]]) for n, c in truth["cameras"].items()}
        sc, truth = synth._observe("tower", sc.cameras, poses, np.asarray(truth["trajectory"]),
                                   rng, false_rate=false_rate)
    for a in (sc.t, sc.cam, sc.uv):               # cached and shared: a test must copy to edit
        a.flags.writeable = False
    return sc, truth
