"""``rig intrinsics``: calibrate one camera from a recording of a pattern or board."""

from __future__ import annotations

import argparse
from pathlib import Path

from calibrate.exports import write_opencv_yaml, write_ros_yaml
from calibrate.intrinsics import calibrate_views, select_views
from calibrate.intrinsics_file import Intrinsics, write_intrinsics
from calibrate.targets import parse_target
from calibrate.views import detector_for
from drivers.errors import CalibrationError, UsageError
from drivers.recording import Recording
from rig.cli.common import add_command, emit, positive_int
from rig.progress import progress

EXAMPLE = """examples:
  rig intrinsics rec/ --camera cam0 --target pattern/pattern.json --out cam0.json
  rig intrinsics rec/ --camera cam0 --target chessboard:9x6:0.025 --out cam0.json \\
      --export-yaml cam0.yml --export-ros cam0_ros.yaml --plot cam0.png

targets:
  DIR/pattern.json                            the LCD pattern of 'rig pattern'
  chessboard:COLSxROWS:SQUARE_M               inner corners, as cv2.findChessboardCorners
  charuco:COLSxROWS:SQUARE_M:MARKER_M:DICT    squares, as cv2.aruco.CharucoBoard"""


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = add_command(
        sub, common, "intrinsics", func=run, epilog=EXAMPLE,
        help="calibrate one camera (K, distortion) from a recorded target",
        description="Detect the target in every frame of one camera of a recording, choose the\n"
                    "views that cover the image best, and solve OpenCV's model (fx, fy, cx, cy,\n"
                    "k1, k2, p1, p2; k3 when cross-validation says it helps) with outlier points\n"
                    "and views removed. Writes the intrinsics JSON (design section 4) with\n"
                    "per-parameter standard deviations.",
    )
    p.add_argument("rec", metavar="REC", help="recording folder (design section 4)")
    p.add_argument("--camera", required=True, metavar="NAME", help="camera in the recording")
    p.add_argument("--target", required=True, metavar="T", help="target (see below)")
    p.add_argument("--out", required=True, metavar="FILE", help="intrinsics JSON to write")
    p.add_argument("--export-yaml", metavar="F", help="also write OpenCV FileStorage YAML")
    p.add_argument("--export-ros", metavar="F", help="also write ROS camera_info YAML")
    p.add_argument("--plot", metavar="PNG", help="also write the residual plot")
    p.add_argument("--rerun", metavar="RRD", help="also write the residuals to a rerun file")
    p.add_argument("--max-views", type=positive_int, default=60, metavar="N",
                   help="use at most N views, chosen for image coverage (default 60)")
    p.add_argument("--k3", choices=("auto", "on", "off"), default="auto",
                   help="fit k3: auto = when cross-validation says it helps (default)")


def run(args: argparse.Namespace) -> int:
    target = parse_target(args.target)
    rec = Recording(args.rec)
    info = rec.camera(args.camera)
    frames = rec.frames(args.camera)
    if not frames:
        raise UsageError(f"camera {args.camera!r} has no frames", where=str(args.rec))
    detect = detector_for(target)
    views = []
    for fr in progress(frames, desc=f"detecting in {args.camera}"):
        img = rec.read_image(fr)
        if (img.shape[1], img.shape[0]) != (info.width, info.height):
            raise CalibrationError(f"frame {fr.index} is {img.shape[1]}x{img.shape[0]}, the "
                                   f"recording says {info.width}x{info.height}",
                                   where=str(fr.path))
        v = detect(img, fr.file)
        if v is not None:
            views.append(v)
    if len(views) < 3:
        raise CalibrationError(f"target {target.spec} found in {len(views)} of {len(frames)} "
                               f"frames of {args.camera}; need at least 3")
    size = (info.width, info.height)
    if len(views) > args.max_views:
        views = [views[i] for i in select_views(views, size, args.max_views)]
    k3 = {"auto": None, "on": True, "off": False}[args.k3]
    res = calibrate_views(views, size, k3=k3)
    intr = Intrinsics(args.camera, size, res.K, res.dist, {
        "rms_px": res.rms_px, "views_used": res.views_used, "std": res.std,
        "target": target.spec, "points_used": res.points_used, "k3": res.k3,
        "frames": len(frames), "frames_detected": len(views) if len(views) <= args.max_views
        else None, "dropped_views": res.dropped_views, "dropped_points": res.dropped_points,
        "per_view_rms_px": dict(zip(res.view_names, res.per_view_rms_px))})
    write_intrinsics(args.out, intr)
    if args.export_yaml:
        write_opencv_yaml(args.export_yaml, intr)
    if args.export_ros:
        write_ros_yaml(args.export_ros, intr)
    if args.plot:
        from rig.plot_intrinsics import write_residual_plot

        write_residual_plot(args.plot, res, args.camera)
    if args.rerun:
        from rig.plot_intrinsics import log_residuals
        from rig.viz import Viz

        with Viz(Path(args.rerun), "rig-intrinsics") as viz:
            log_residuals(viz, res, args.camera)
    fx, fy, cx, cy = res.K[0, 0], res.K[1, 1], res.K[0, 2], res.K[1, 2]
    emit(args, intr.to_json(),
         f"{args.camera}: fx {fx:.2f}±{res.std['fx']:.2f} fy {fy:.2f}±{res.std['fy']:.2f} "
         f"cx {cx:.2f}±{res.std['cx']:.2f} cy {cy:.2f}±{res.std['cy']:.2f}, RMS "
         f"{res.rms_px:.3f} px over {res.views_used} views; wrote {args.out}")
    return 0
