"""Stage: each head's kinematics, so a camera's pose at any pan/tilt is known without
recalibrating (the paper recalibrates after every move; we fit the head once).

Every head visits a few joint angles together with the others (one sync write per bus); at each
the camera is relocalized against the extrinsics map; the poses are fitted by
:func:`calibrate.head_fit.fit_head`. The heads end back where they started.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from calibrate.head_fit import HeadSample, fit_head
from calibrate.relocalize import relocalize
from drivers.dynamixel.head import move_heads
from drivers.errors import CalibrationError
from drivers.files import write_json
from rig.pipeline import stage_extrinsics, stage_intrinsics
from rig.pipeline.runner import Context
from rig.pipeline.session import Session
from rig.pipeline.stage_verify import rotation_error_deg
from rig.progress import progress

log = logging.getLogger("rig.pipeline")

# (pan, tilt) joint offsets visited, degrees: a grid over most of the joints' range, so the
# fitted model is interpolated where the plan will send the heads, not extrapolated; offsets
# beyond a joint's limits are pulled inside them.
SAMPLES_DEG = [(p, t) for t in (-15, 0, 15) for p in (-32, -16, 0, 16, 32)]
OUTLIER_DEG = 0.2   # a sample this far (and 4x the median) from the fitted head is dropped


def inputs(options: dict[str, Any]) -> Any:
    cfg = options["config"]
    return {"heads": {n: [h.bus, h.pan_id, h.tilt_id, h.pan, h.tilt] for n, h in
                      cfg.heads.items()}, "samples": SAMPLES_DEG}


def _within(head, pan_rad: float, tilt_rad: float) -> tuple[float, float]:
    """The angles moved inside the head's joint limits (a sample near a limit still counts)."""
    lim = head.limits_rad()
    margin = math.radians(0.5)
    return (min(max(pan_rad, lim["pan"][0] + margin), lim["pan"][1] - margin),
            min(max(tilt_rad, lim["tilt"][0] + margin), lim["tilt"][1] - margin))


def _robust_fit(samples: list[HeadSample]) -> tuple[Any, dict, int]:
    """:func:`fit_head`, then again without the samples it explains worst when they are far
    off (a wrong relocalization must not bend the whole head)."""
    kin, fit = fit_head(samples)
    err = np.array([rotation_error_deg(kin.rt_cam_world(s.pan_rad, s.tilt_rad)[0],
                                       s.R_cam_world) for s in samples])
    keep = err <= max(OUTLIER_DEG, 4.0 * float(np.median(err)))
    if keep.all() or keep.sum() < 6:
        return kin, fit, 0
    kin, fit = fit_head([s for s, k in zip(samples, keep) if k])
    return kin, fit, int((~keep).sum())


def run(ctx: Context) -> dict[str, Any]:
    session: Session = ctx.options["session"]
    intr = stage_intrinsics.load(ctx.state.folder("intrinsics"))
    pmap = stage_extrinsics.load_map(ctx.state.folder("extrinsics"))
    cams = {n: session.head_of(n) for n in session.cameras if session.head_of(n) is not None}
    start = {n: h.angles() for n, h in cams.items()}
    samples: dict[str, list[HeadSample]] = {n: [] for n in cams}
    misses: dict[str, int] = {n: 0 for n in cams}
    try:
        for dp, dt in progress(SAMPLES_DEG, "head kinematics", total=len(SAMPLES_DEG)):
            moves = [(h, *_within(h, start[n][0] + math.radians(dp),
                                  start[n][1] + math.radians(dt))) for n, h in cams.items()]
            measured = move_heads(moves)
            for (n, _), (pan, tilt) in zip(cams.items(), measured):
                i = intr[n]
                try:
                    R, t, _ = relocalize(session.cameras[n].grab().image, i.K, i.dist, pmap)
                except CalibrationError:
                    misses[n] += 1
                    continue
                samples[n].append(HeadSample(pan, tilt, R, t))
    finally:
        move_heads([(h, *start[n]) for n, h in cams.items()])
    heads, fits = {}, {}
    for n, ss in samples.items():
        head = cams[n].config.name
        try:
            kin, fit, dropped = _robust_fit(ss)
        except CalibrationError as exc:
            fits[head] = {"camera": n, "fitted": False, "reason": str(exc),
                          "relocalized": len(ss), "missed": misses[n]}
            log.warning("head %s: %s", head, exc)
            continue
        heads[head] = kin.to_dict()
        fits[head] = {"camera": n, "fitted": True, "relocalized": len(ss), "missed": misses[n],
                      "outliers_dropped": dropped,
                      **{k: v for k, v in fit.items() if np.isscalar(v)}}
    write_json(ctx.work / "kinematics.json", {"heads": heads})
    return {"heads": fits}
