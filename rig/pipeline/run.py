"""Assemble the stages for a rig and run them (``rig run``, ``rig demo``)."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

from rig.config import RigConfig
from rig.pipeline import (
    stage_apply,
    stage_extrinsics,
    stage_heads,
    stage_intrinsics,
    stage_plan,
    stage_slat,
    stage_verify,
)
from rig.pipeline.runner import Stage, run_stages
from rig.pipeline.session import Session
from rig.pipeline.state import StateDir

log = logging.getLogger("rig.pipeline")

__all__ = ["STAGES", "run_rig"]


def stages() -> list[Stage]:
    """The pipeline, in order."""
    return [
        Stage("intrinsics", stage_intrinsics.run, inputs=stage_intrinsics.inputs),
        Stage("extrinsics", stage_extrinsics.run, needs=("intrinsics",),
              inputs=stage_extrinsics.inputs),
        Stage("heads", stage_heads.run, needs=("intrinsics", "extrinsics"),
              inputs=stage_heads.inputs),
        Stage("slat", stage_slat.run, needs=("intrinsics", "extrinsics"),
              inputs=stage_slat.inputs),
        Stage("plan", stage_plan.run, needs=("intrinsics", "extrinsics", "heads", "slat"),
              inputs=stage_plan.inputs),
        Stage("apply", stage_apply.run, needs=("plan", "heads"), inputs=stage_apply.inputs),
        Stage("verify", stage_verify.run, needs=("apply",), inputs=stage_verify.inputs),
    ]


STAGES = [s.name for s in stages()]


def run_rig(config: RigConfig, *, resume: bool, state_dir: Path | None = None,
            options: dict[str, Any] | None = None, only: list[str] | None = None,
            session: Session | None = None) -> dict[str, Any]:
    """Run the pipeline on ``config``; returns every stage's result and the seconds taken.

    ``session``: devices already open (the demo keeps them to read the simulator's truth);
    otherwise they are opened here and closed at the end (torque off on an abort).
    """
    t0 = time.monotonic()
    state = StateDir(state_dir or config.state_dir)
    todo = [s for s in stages() if only is None or s.name in only]
    if session is None:
        with Session(config) as own:
            return run_rig(config, resume=resume, state_dir=state.root, options=options,
                           only=only, session=own)
    opts = {"config": config, "session": session, **(options or {})}
    results = run_stages(todo, state, opts, resume=resume)
    return {"results": results, "seconds": time.monotonic() - t0, "state_dir": str(state.root)}
