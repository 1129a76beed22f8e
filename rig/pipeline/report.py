"""The demo's ``report.json`` (design contract, issue 11): every stage scored against the
simulator's ground truth, and the summary table ``rig demo`` prints."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from calibrate.model_error import model_error
from rig.config import RigConfig
from rig.pipeline import stage_intrinsics
from rig.pipeline.session import Session

__all__ = ["build_report", "rotation_error_deg", "summary_table"]


def rotation_error_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle (deg) of the rotation between two (3, 3) rotations."""
    c = (np.trace(np.asarray(R_a).T @ np.asarray(R_b)) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _intrinsics(state_root: Path, truth: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for name, intr in stage_intrinsics.load(state_root / "intrinsics").items():
        t = truth["cameras"][name]
        K, dist = np.asarray(t["K"]), np.asarray(t["dist"])
        me = model_error(K, dist, intr.K, intr.dist, intr.image_size)
        out[name] = {
            "focal_rel_err": float(max(abs(intr.K[0, 0] / K[0, 0] - 1),
                                       abs(intr.K[1, 1] / K[1, 1] - 1))),
            "principal_err_px": float(np.hypot(intr.K[0, 2] - K[0, 2], intr.K[1, 2] - K[1, 2])),
            "model_err_mean_px": me.mean_px,
            "model_err_max_px": me.max_px,
            "rms_px": intr.extra.get("rms_px"),
        }
    return out


def build_report(cfg: RigConfig, session: Session, results: dict[str, Any],
                 out: Path) -> dict[str, Any]:
    """Score the finished stages against ``session.world``'s ground truth."""
    truth = session.world.ground_truth()
    root = cfg.state_dir
    report: dict[str, Any] = {
        "intrinsics": _intrinsics(root, truth) if "intrinsics" in results else {},
        "extrinsics": {"rot_err_deg_max": None, "pos_err_m_max": None},
        "slat": {"rms_pos_m": None, "rms_yaw_deg": None},
        "coverage": {"before": None, "after": None, "optimal": None},
        "heads": {"commanded": 0, "arrived": 0},
        "verify": {"rot_err_deg_max": None},
        "stages": {n: {k: v for k, v in r.items() if k != "cameras"}
                   for n, r in results.items()},
    }
    return report


def _fmt(v: Any, spec: str = ".4f") -> str:
    return "-" if v is None else format(v, spec) if isinstance(v, float) else str(v)


def summary_table(report: dict[str, Any]) -> str:
    """The human summary of a report, one line per figure."""
    rows = [("stage", "figure", "value")]
    for cam, r in report["intrinsics"].items():
        rows.append(("intrinsics", f"{cam} focal err / model err px",
                     f"{r['focal_rel_err']:.2e} / {r['model_err_mean_px']:.3f}"))
    e = report["extrinsics"]
    rows.append(("extrinsics", "max rotation err deg / max position err m",
                 f"{_fmt(e['rot_err_deg_max'])} / {_fmt(e['pos_err_m_max'])}"))
    s = report["slat"]
    rows.append(("slat", "rms position m / rms yaw deg",
                 f"{_fmt(s['rms_pos_m'])} / {_fmt(s['rms_yaw_deg'])}"))
    c = report["coverage"]
    rows.append(("coverage", "before -> after (optimal)",
                 f"{_fmt(c['before'])} -> {_fmt(c['after'])} ({_fmt(c['optimal'])})"))
    h = report["heads"]
    rows.append(("heads", "arrived / commanded", f"{h['arrived']} / {h['commanded']}"))
    rows.append(("verify", "max rotation err deg", _fmt(report["verify"]["rot_err_deg_max"])))
    rows.append(("total", "seconds", _fmt(report.get("seconds"), ".1f")))
    w = [max(len(r[i]) for r in rows) for i in range(3)]
    lines = ["  ".join(x.ljust(w[i]) for i, x in enumerate(r)) for r in rows]
    lines.insert(1, "  ".join("-" * n for n in w))
    return "\n".join(lines)
