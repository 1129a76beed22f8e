"""``rig extrinsics``: every camera's pose from a recording (scene features or a board)."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from calibrate.board_extrinsics import BoardView, board_extrinsics
from calibrate.extrinsics_export import write_colmap, write_kalibr
from calibrate.extrinsics_file import write_extrinsics
from calibrate.intrinsics_file import read_intrinsics_dir
from calibrate.scene_route import scene_extrinsics, solution_to_extrinsics
from calibrate.targets import parse_target
from calibrate.views import detector_for
from drivers.errors import CalibrationError, UsageError
from drivers.recording import Recording
from rig.cli.common import add_command, emit, positive_float, positive_int
from rig.progress import progress

EXAMPLE = """examples:
  rig extrinsics rec/ --intrinsics intr/ --out extrinsics.json
  rig extrinsics rec/ --intrinsics intr/ --out extrinsics.json --target chessboard:9x6:0.025
  rig extrinsics rec/ --intrinsics intr/ --out ext.json --kalibr camchain.yaml \\
      --colmap colmap/ --rerun ext.rrd

without --target (the scene route): keep the cameras still and record a few frames of a
textured room; people or objects moving between frames are ignored. Neighbouring cameras
should be within about 15-25 deg of each other. The result is up to scale ("relative")
unless --baseline gives a known distance between two cameras.

with --target (the board route): frames taken at the same moment (timestamps within
--sync-ms) by several cameras are joined; the result is metric."""


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = add_command(
        sub, common, "extrinsics", func=run, epilog=EXAMPLE,
        help="pose every camera of a recording in one frame",
        description="Find every camera's pose (design section 4 extrinsics JSON). Scene route\n"
                    "(Hörster & Lienhart section 2.4): SIFT per camera with moving keypoints\n"
                    "dropped, verified matches refined by affine Lucas-Kanade, camera triplets,\n"
                    "hierarchical registration with inconsistent triplets left out, one sparse\n"
                    "bundle adjustment. Board route: per-view PnP, pose graph, joint bundle\n"
                    "adjustment over board and camera poses.",
    )
    p.add_argument("rec", metavar="REC", help="recording folder (design section 4)")
    p.add_argument("--intrinsics", required=True, metavar="DIR",
                   help="folder of <camera>.json intrinsics")
    p.add_argument("--out", required=True, metavar="FILE", help="extrinsics JSON to write")
    p.add_argument("--target", metavar="T",
                   help="board route: DIR/pattern.json, chessboard:COLSxROWS:SQUARE_M or "
                        "charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT")
    p.add_argument("--cameras", metavar="A,B,..", help="only these cameras (default: all)")
    p.add_argument("--frames", type=positive_int, default=3, metavar="N",
                   help="scene route: frames per camera, spread over the recording (default 3)")
    p.add_argument("--baseline", nargs=3, metavar=("CAM_A", "CAM_B", "METRES"),
                   help="scene route: a measured distance between two camera centres")
    p.add_argument("--sync-ms", type=positive_float, default=20.0, metavar="MS",
                   help="board route: frames this close in time are one moment (default 20)")
    p.add_argument("--kalibr", metavar="F", help="also write a Kalibr camchain YAML")
    p.add_argument("--colmap", metavar="DIR", help="also write a COLMAP text model")
    p.add_argument("--rerun", metavar="RRD", help="also write cameras, points, residuals")


def _cameras(args: argparse.Namespace, rec: Recording, intr: dict) -> list[str]:
    names = args.cameras.split(",") if args.cameras else sorted(rec.cameras)
    for n in names:
        rec.camera(n)  # one-line error for an unknown camera
        if n not in intr:
            raise UsageError(f"no intrinsics for camera {n!r} in {args.intrinsics}")
    return names


def _scene(args, rec, names, intr):
    frames = {}
    for n in progress(names, desc="reading frames"):
        recs = rec.frames(n)
        if not recs:
            raise UsageError(f"camera {n!r} has no frames", where=str(args.rec))
        pick = np.unique(np.linspace(0, len(recs) - 1, min(args.frames, len(recs))).astype(int))
        frames[n] = [rec.read_image(recs[i]) for i in pick]
    bars: dict = {}

    def report(stage: str, done: int, total: int) -> None:
        if stage not in bars:
            bars[stage] = iter(progress(range(total), desc=stage, total=total))
        next(bars[stage], None)

    sol, stats = scene_extrinsics(frames, {n: intr[n] for n in names}, progress=report)
    ext = solution_to_extrinsics(sol, {"method": "scene", "stats": stats["seconds"]})
    if args.baseline:
        from calibrate.scale import apply_scale, scale_from_baseline

        a, b, d = args.baseline
        try:
            dist_m = float(d)
        except ValueError:
            raise UsageError(f"--baseline: expected a distance in metres, got {d!r}") from None
        ext = apply_scale(ext, scale_from_baseline(ext, a, b, dist_m))
    points = sol.points
    obs = sol.residuals
    return ext, points, obs, {"unlinked": sol.unlinked, "rejected": len(sol.rejected)}


def _board(args, rec, names, intr):
    target = parse_target(args.target)
    detect = detector_for(target)
    ref = names[0]
    ref_frames = rec.frames(ref)
    stamps = np.array([f.timestamp_ns for f in ref_frames], np.int64)
    tol_ns = int(args.sync_ms * 1e6)
    views = []
    for n in names:
        for fr in progress(rec.frames(n), desc=f"detecting in {n}"):
            if len(stamps) == 0:
                break
            k = int(np.argmin(np.abs(stamps - fr.timestamp_ns)))
            if abs(int(stamps[k]) - fr.timestamp_ns) > tol_ns:
                continue
            v = detect(rec.read_image(fr), f"{n}#{fr.index}")
            if v is not None and len(v.object_xyz) >= 6:
                views.append(BoardView(n, k, v.object_xyz, v.image_xy))
    if not views:
        raise CalibrationError(f"the target {args.target} was not found in any frame")
    ext, report = board_extrinsics(views, {n: intr[n] for n in names}, reference=ref)
    return ext, None, None, {"unlinked": report["unlinked"], "views": report["views"]}


def run(args: argparse.Namespace) -> int:
    intr = read_intrinsics_dir(args.intrinsics)
    rec = Recording(args.rec)
    names = _cameras(args, rec, intr)
    if args.target:
        ext, points, obs, info = _board(args, rec, names, intr)
    else:
        ext, points, obs, info = _scene(args, rec, names, intr)
    write_extrinsics(args.out, ext)
    if args.kalibr:
        write_kalibr(args.kalibr, ext, intr)
    if args.colmap:
        write_colmap(Path(args.colmap), ext, intr, points=points)
    if args.rerun:
        from rig.viz_extrinsics import log_extrinsics

        log_extrinsics(args.rerun, ext, intr, points, obs)
    result = {"out": args.out, "cameras": sorted(ext.cameras), "scale": ext.scale,
              "rms_px": ext.rms_px, **info}
    lines = [f"posed {len(ext.cameras)} camera(s), RMS {ext.rms_px:.3f} px, scale "
             f"{ext.scale}; wrote {args.out}"]
    lines += [f"  not posed: {why}" for why in info["unlinked"].values()]
    emit(args, result, "\n".join(lines))
    return 0 if ext.cameras else 1
