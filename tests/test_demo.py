"""``rig demo``: the whole loop on the embedded simulated rig, as ``make demo`` runs it.

The figures themselves are benchmarks (docs/benchmarks/demo.md); here: the report has every
contract field, the loop closed (heads arrived, coverage improved, moved cameras verified), and
``demo.rrd`` loads with rerun's own reader."""

from __future__ import annotations

import json

import pytest
from conftest import run_rig

from rig.viz import load_rrd_entities

pytestmark = pytest.mark.xdist_group("demo")


def test_demo_writes_report_and_rrd(tmp_path):
    out = tmp_path / "demo"
    proc = run_rig("demo", "--out", out, "--json", timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    cams = [f"cam{k}" for k in range(6)]
    assert sorted(report["intrinsics"]) == cams
    for r in report["intrinsics"].values():
        assert {"focal_rel_err", "model_err_mean_px"} <= set(r)
        assert r["model_err_mean_px"] < 0.5          # a broken calibration, not the target
    for section, keys in {"extrinsics": ("rot_err_deg_max", "pos_err_m_max"),
                          "slat": ("rms_pos_m", "rms_yaw_deg"),
                          "coverage": ("before", "after", "optimal"),
                          "heads": ("commanded", "arrived"), "verify": ("rot_err_deg_max",)
                          }.items():
        assert all(report[section][k] is not None for k in keys), section
    assert report["heads"]["arrived"] == report["heads"]["commanded"] == 6
    assert report["coverage"]["after"] > report["coverage"]["before"]
    assert report["verify"]["verified"] == 6
    assert report["seconds"] > 0
    assert json.loads(proc.stdout)["heads"]["arrived"] == 6
    entities = load_rrd_entities(out / "demo.rrd")
    for e in ("/world/cameras/cam0", "/world/points", "/world/coverage",
              "/world/slat/trajectory", "/slat/advice", "/lcd/cam0"):
        assert e in entities, (e, sorted(entities)[:20])
