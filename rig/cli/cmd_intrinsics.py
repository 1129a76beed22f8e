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
from rig.progress import progress, set_quiet

EXAMPLE = """examples:
  rig intrinsics rec/ --camera cam0 --target pattern/pattern.json --out cam0.json
  rig intrinsics rec/ --camera cam0 --target chessboard:9x6:0.025 --out cam0.json \\
      --export-yaml cam0.yml --export-ros cam0_ros.yaml --plot cam0.png
  rig intrinsics v4l2:///dev/video0 --live --display --camera cam0 \\
      --target pattern/ --out cam0.json      # wave the screen until it says done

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
    p.add_argument("rec", metavar="REC",
                   help="recording folder (design section 4), or with --live a camera URL")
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
    g = p.add_argument_group("live mode")
    g.add_argument("--live", action="store_true",
                   help="REC is a camera URL: calibrate from live frames, report coverage and "
                        "uncertainty, stop when fx, fy, cx, cy are known well enough")
    g.add_argument("--display", action="store_true",
                   help="serve the pattern page and drive its scale (pattern targets)")
    g.add_argument("--lan", action="store_true", help="serve the page to the local network")
    g.add_argument("--max-frames", type=positive_int, default=3000, metavar="N",
                   help="give up after N frames (default 3000)")
    g.add_argument("--focal-std", type=float, default=1e-3, metavar="REL",
                   help="done when std(fx)/fx and std(fy)/fy are below REL (default 0.001)")
    g.add_argument("--centre-std-px", type=float, default=0.5, metavar="PX",
                   help="done when std(cx), std(cy) are below PX (default 0.5)")


def _recorded_views(args: argparse.Namespace, target) -> tuple[list, tuple[int, int], int]:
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
    return views, (info.width, info.height), len(frames)


def _live_views(args: argparse.Namespace, target) -> tuple[list, tuple[int, int], int]:
    import sys

    from calibrate.intrinsics import LiveCalibration
    from calibrate.pattern import read_pattern
    from calibrate.pattern_features import PatternDetector
    from calibrate.targets import PatternTarget
    from drivers.registry import open_device
    from rig.live_intrinsics import run_live

    pattern_det = display = None
    if isinstance(target, PatternTarget):
        pattern = read_pattern(target.path)
        pattern_det = PatternDetector(pattern)
        if args.display:
            from rig.display import DisplayServer

            display = DisplayServer(pattern, lan=args.lan).start()
            print(f"pattern page: {display.url()}", file=sys.stderr)
            if args.lan:
                from rig.cli.cmd_display import qr_text

                print(qr_text(display.url()), file=sys.stderr)
    elif args.display:
        raise UsageError("--display shows the LCD pattern: use a DIR/pattern.json target")
    camera = open_device("cameras", args.rec)
    try:
        size = (camera.width, camera.height)
        live = LiveCalibration(size, focal_rel_std=args.focal_std,
                               centre_std_px=args.centre_std_px)

        def report(st) -> None:
            if not args.quiet:
                print(f"views {st.views}, coverage {st.coverage:.0%}: {st.message}",
                      file=sys.stderr)

        res = run_live(camera, detector_for(target), live, max_frames=args.max_frames,
                       display=display, pattern_detector=pattern_det, on_status=report)
    finally:
        camera.close()
        if display is not None:
            display.stop()
    if not res.status.done:
        print(f"warning: stopped after {res.frames} frames before the intrinsics were known "
              f"well enough ({res.status.message})", file=sys.stderr)
    return live.views, size, res.frames


def run(args: argparse.Namespace) -> int:
    set_quiet(bool(args.quiet))
    target = parse_target(args.target)
    if args.live:
        views, size, n_frames = _live_views(args, target)
    else:
        views, size, n_frames = _recorded_views(args, target)
    if len(views) < 3:
        raise CalibrationError(f"target {target.spec} found in {len(views)} of {n_frames} "
                               f"frames of {args.camera}; need at least 3")
    n_detected = len(views)
    if len(views) > args.max_views:
        views = [views[i] for i in select_views(views, size, args.max_views)]
    k3 = {"auto": None, "on": True, "off": False}[args.k3]
    res = calibrate_views(views, size, k3=k3)
    intr = Intrinsics(args.camera, size, res.K, res.dist, {
        "rms_px": res.rms_px, "views_used": res.views_used, "std": res.std,
        "target": target.spec, "points_used": res.points_used, "k3": res.k3,
        "frames": n_frames, "frames_detected": n_detected, "dropped_views": res.dropped_views,
        "dropped_points": res.dropped_points,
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
