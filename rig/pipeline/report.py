"""The demo's ``report.json`` (design contract, issue 11): every stage scored against the
simulator's ground truth, and the summary table ``rig demo`` prints."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from calibrate.extrinsics_file import read_extrinsics
from calibrate.model_error import model_error
from rig.config import RigConfig
from rig.pipeline import stage_intrinsics
from rig.pipeline.stage_verify import rotation_error_deg
from track.gauge import align_rigid

__all__ = ["build_report", "summary_table"]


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


def _rotation_gauge(R_est: list[np.ndarray], R_true: list[np.ndarray]) -> np.ndarray:
    """The rotation G minimising sum |R_est_i G - R_true_i| (the rig rotation of the gauge)."""
    M = sum(Rt.T @ Re for Re, Rt in zip(R_est, R_true))
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return (U @ D @ Vt).T


def _extrinsics(state_root: Path, truth: dict[str, Any]) -> dict[str, Any]:
    """Errors of each linked group after its own gauge (the issue's: rig rotation from the
    orientations, then scale and shift from the centres), and in the room frame as written."""
    ext = read_extrinsics(state_root / "extrinsics" / "extrinsics.json")
    tc = truth["cameras"]
    rot, pos, per = [], [], {}
    for group in ext.extra.get("groups", [sorted(ext.cameras)]):
        Re = [ext.cameras[n].R_cam_world for n in group]
        Rt = [np.asarray(tc[n]["R"]) for n in group]
        G = _rotation_gauge(Re, Rt)          # R_est G ~ R_true (world change by G)
        ce = np.array([G.T @ ext.cameras[n].centre_world for n in group])
        ct = np.array([tc[n]["centre"] for n in group])
        s = float(np.sum((ce - ce.mean(0)) * (ct - ct.mean(0))) / np.sum((ce - ce.mean(0)) ** 2))
        shift = ct.mean(0) - s * ce.mean(0)
        for k, n in enumerate(group):
            r = rotation_error_deg(Re[k] @ G, Rt[k])
            p = float(np.linalg.norm(s * ce[k] + shift - ct[k]))
            per[n] = {"rot_err_deg": r, "pos_err_m": p,
                      "room_rot_err_deg": rotation_error_deg(Re[k], Rt[k]),
                      "room_pos_err_m": float(np.linalg.norm(ext.cameras[n].centre_world
                                                             - ct[k]))}
            rot.append(r)
            pos.append(p)
    return {"rot_err_deg_max": max(rot) if rot else None,
            "pos_err_m_max": max(pos) if pos else None,
            "rot_err_deg_median": float(np.median(rot)) if rot else None,
            "room_rot_err_deg_max": max((c["room_rot_err_deg"] for c in per.values()),
                                        default=None),
            "room_pos_err_m_max": max((c["room_pos_err_m"] for c in per.values()),
                                      default=None),
            "groups": ext.extra.get("groups"), "unlinked": ext.extra.get("unlinked", {}),
            "cameras": per}


def _slat(result: dict[str, Any], truth: dict[str, Any]) -> dict[str, Any]:
    """SLAT poses against the truth after the best rigid 2-D fit (SLAT's gauge is arbitrary)."""
    tc = truth["cameras"]
    names = sorted(result["cameras"])
    if len(names) < 2:
        return {"rms_pos_m": None, "rms_yaw_deg": None, "cameras": len(names)}
    est = np.array([result["cameras"][n]["xy"] for n in names])
    ref = np.array([np.asarray(tc[n]["centre"])[:2] for n in names])
    R, t = align_rigid(est, ref)
    err = np.linalg.norm(est @ R.T + t - ref, axis=1)
    dyaw = np.arctan2(R[1, 0], R[0, 0])
    yaw_true = []
    for n in names:
        axis = np.asarray(tc[n]["R"])[2]      # optical axis in the world
        yaw_true.append(np.arctan2(axis[1], axis[0]))
    yaw_err = np.angle(np.exp(1j * (np.array([result["cameras"][n]["yaw"] for n in names])
                                    + dyaw - np.array(yaw_true))))
    return {"rms_pos_m": float(np.sqrt(np.mean(err ** 2))),
            "rms_yaw_deg": float(np.degrees(np.sqrt(np.mean(yaw_err ** 2)))),
            "max_pos_m": float(err.max()), "cameras": len(names),
            "detections": result.get("detections")}


def build_report(cfg: RigConfig, truth: dict[str, Any], truth_after: dict[str, Any],
                 results: dict[str, Any]) -> dict[str, Any]:
    """Score the finished stages against the simulator's ground truth: ``truth`` as the rig
    was calibrated (heads at their starting angles), ``truth_after`` once the heads moved."""
    root = cfg.state_dir
    report: dict[str, Any] = {
        "intrinsics": _intrinsics(root, truth) if "intrinsics" in results else {},
        "extrinsics": _extrinsics(root, truth) if "extrinsics" in results else
        {"rot_err_deg_max": None, "pos_err_m_max": None},
        "slat": _slat(results["slat"], truth) if "slat" in results else
        {"rms_pos_m": None, "rms_yaw_deg": None},
        "coverage": {"before": None, "after": None, "optimal": None},
        "heads": {"commanded": 0, "arrived": 0},
        "verify": {"rot_err_deg_max": None},
        "stages": {n: {k: v for k, v in r.items() if k != "cameras"}
                   for n, r in results.items()},
    }
    if "plan" in results:
        p = results["plan"]
        report["coverage"] = {"before": p["initial_coverage"], "after": p["coverage"],
                              "optimal": p["optimal"], "upper_bound": p["upper_bound"]}
    if "apply" in results:
        a = results["apply"]
        report["heads"] = {"commanded": a["commanded"], "arrived": a["arrived"],
                           "kinematics": a["kinematics"]}
    if "verify" in results:
        v = results["verify"]
        report["verify"] = {"rot_err_deg_max": v["rot_err_deg_max"], "verified": v["verified"],
                            "cameras": v["cameras"]}
    if "apply" in results:
        # How far the poses the rig now believes (kinematics at the measured angles) are from
        # where the simulated cameras really point.
        ext = read_extrinsics(root / "apply" / "extrinsics.json")
        errs = {n: rotation_error_deg(p.R_cam_world, np.asarray(truth_after["cameras"][n]["R"]))
                for n, p in ext.cameras.items()}
        report["heads"]["pose_rot_err_deg_max"] = max(errs.values()) if errs else None
    if "heads" in results:
        report["kinematics"] = results["heads"]["heads"]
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
