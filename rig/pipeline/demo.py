"""``rig demo``: the pipeline on the embedded simulated rig, scored against the simulator."""

from __future__ import annotations

import dataclasses
import time
from importlib import resources
from pathlib import Path
from typing import Any

from drivers.files import write_json
from rig.config import load_config
from rig.pipeline.report import build_report, summary_table
from rig.pipeline.run import run_rig
from rig.pipeline.session import Session
from rig.pipeline.visualise import write_rrd

__all__ = ["demo_config_path", "run_demo"]


def demo_config_path() -> Path:
    return Path(str(resources.files("rig.demo") / "sim-rig.toml"))


def run_demo(out: str | Path, *, resume: bool = False) -> dict[str, Any]:
    """Run the demo into ``out``; returns the report (plus ``_table``, the printed summary)."""
    t0 = time.monotonic()
    out = Path(out)
    cfg = load_config(demo_config_path())
    cfg = dataclasses.replace(cfg, state_dir=out / "state")
    with Session(cfg) as session:
        # The truth the calibration stages are scored against: the rig before any head moves.
        truth_before = session.world.ground_truth()
        run = run_rig(cfg, resume=resume, session=session)
        report = build_report(cfg, truth_before, session.world.ground_truth(), run["results"])
    report["rrd"] = str(write_rrd(cfg, out / "demo.rrd"))
    report["seconds"] = round(time.monotonic() - t0, 2)
    write_json(out / "report.json", report)
    report["_table"] = summary_table(report) + f"\nwrote {out / 'report.json'}"
    return report
