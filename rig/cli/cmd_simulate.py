"""``rig simulate``: record a simulated scene, with its exact ground truth.

The world comes from the registry (``world://SCENE``), like any device; the frames go through
the recording writer, so the output is an ordinary recording (design section 4) that every
other command reads, plus ``truth.json``: intrinsics, camera poses, head kinematics, the
marker trajectory and, for intrinsics, the pose of the calibration target in every frame.
"""

from __future__ import annotations

import argparse
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from drivers.camera import Frame
from drivers.errors import UsageError
from drivers.files import read_json, write_json
from drivers.recording import RecordingWriter
from drivers.registry import open_device
from rig.cli.common import add_command, emit, positive_int
from rig.progress import progress, set_quiet

WHATS = ("intrinsics", "extrinsics", "track")
# The built-in LCD target: a chessboard of 9 x 6 inner corners, 120 screen pixels a square.
BOARD_INNER, BOARD_SQUARE_PX = (9, 6), 120


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = add_command(
        sub, common, "simulate", func=run,
        help="record a simulated scene (frames + exact ground truth)",
        description=(
            "Render a simulated scene into recordings, with the ground truth in truth.json.\n"
            "  intrinsics: the LCD held in front of each camera in --views poses, showing a\n"
            "              chessboard (or the pattern of --pattern), one camera at a time;\n"
            "  extrinsics: every camera, the static room (LCD put away), --frames frames;\n"
            "  track:      every camera while the marker moves, --frames frames;\n"
            "  all:        the three, in REC/intrinsics, REC/extrinsics, REC/track.\n"
            "SCENE is an embedded scene name (default) or a scene TOML file."),
        epilog="example: rig simulate default --out out/sim --what all\n"
               "         rig intrinsics out/sim/intrinsics --camera cam0 "
               "--target chessboard:9x6:0.0216 --out cam0.json",
    )
    p.add_argument("scene", help="embedded scene name (e.g. default) or scene TOML path")
    p.add_argument("--out", required=True, help="output folder (must not exist or be empty)")
    p.add_argument("--what", choices=(*WHATS, "all"), default="all",
                   help="what to record (default all)")
    p.add_argument("--views", type=positive_int, default=12,
                   help="LCD poses per camera for intrinsics (default 12)")
    p.add_argument("--frames", type=positive_int, default=None,
                   help="frames per camera for extrinsics (default 3) and track (default 90)")
    p.add_argument("--cameras", default=None,
                   help="comma-separated camera names (default: all in the scene)")
    p.add_argument("--pattern", default=None, metavar="DIR/pattern.json",
                   help="show this pattern (rig pattern) on the LCD instead of the chessboard")
    p.add_argument("--seed", type=int, default=0, help="seed of the LCD poses (default 0)")
    p.add_argument("--format", choices=("png", "jpeg"), default="png",
                   help="image format of the frames (default png)")


def run(args: argparse.Namespace) -> int:
    set_quiet(bool(args.quiet))
    # A world of its own (instance), so nothing else in this process moves its clock.
    url = f"world://{args.scene}?instance=rig-simulate-{uuid.uuid4().hex}"
    with open_device("simulators", url) as world:
        return _run(world, args)


def _run(world: Any, args: argparse.Namespace) -> int:
    cams = world.cameras
    if args.cameras:
        want = [c.strip() for c in args.cameras.split(",") if c.strip()]
        bad = [c for c in want if c not in cams]
        if bad:
            raise UsageError(f"--cameras: no camera {', '.join(bad)} in the scene (cameras: "
                             f"{', '.join(cams)})")
        cams = want
    whats = WHATS if args.what == "all" else (args.what,)
    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        raise UsageError("output folder exists and is not empty (choose another --out)",
                         where=str(out))
    summary: dict[str, Any] = {"scene": args.scene, "out": str(out), "recordings": {}}
    for what in whats:
        rec = out / what if len(whats) > 1 else out
        counts = _RECORDERS[what](world, cams, rec, args)
        summary["recordings"][what] = {"path": str(rec), "frames": counts}
    if len(whats) > 1:
        write_json(out / "truth.json", {"format": "rig-sim-truth", "version": 1,
                                        "scene": args.scene, "parts": list(whats),
                                        **world.ground_truth()})
    n = sum(sum(r["frames"].values()) for r in summary["recordings"].values())
    emit(args, summary, f"wrote {n} frames of scene {args.scene} to {out} "
                        f"({', '.join(whats)}) with truth.json")
    return 0


def _writer(rec: Path, args: argparse.Namespace, what: str) -> RecordingWriter:
    return RecordingWriter(rec, image_format=args.format,
                           meta={"source": f"rig simulate {args.scene}", "what": what})


def _frame(world: Any, cam: str, index: int) -> Frame:
    return Frame(image=world.render(cam), stamp_ns=world.stamp_ns, index=index, camera=cam)


def _heads(world: Any, w: RecordingWriter, cams: list[str]) -> None:
    gt = world.ground_truth()
    for cam in cams:
        c = gt["cameras"][cam]
        w.write_head(world.stamp_ns, c["head"], float(np.degrees(c["pan_rad"])),
                     float(np.degrees(c["tilt_rad"])))


def _truth(world: Any, what: str, args: argparse.Namespace, **extra: Any) -> dict:
    return {"format": "rig-sim-truth", "version": 1, "scene": args.scene, "what": what,
            **world.ground_truth(), **extra}


def _target(world: Any, args: argparse.Namespace) -> str:
    """Put the target image on the LCD; return the --target string that describes it."""
    if args.pattern:
        import cv2

        meta = read_json(args.pattern)
        for k in ("image", "pixel_pitch_mm"):
            if k not in meta:
                raise UsageError(f"{args.pattern}: missing field {k!r} (expected rig pattern's "
                                 "pattern.json)")
        img_path = Path(args.pattern).parent / str(meta["image"])
        img = cv2.imread(str(img_path), cv2.IMREAD_COLOR)
        if img is None:
            raise UsageError(f"cannot read the pattern image {img_path}")
        world.set_screen_image(img, float(meta["pixel_pitch_mm"]) / 1000.0)
        return str(args.pattern)
    from_scene = world.screen_geometry()
    if from_scene is None:
        raise UsageError(f"scene {args.scene!r} has no [screen] to show a target on")
    board = _chessboard(*BOARD_INNER, BOARD_SQUARE_PX)
    world.set_screen_image(board)
    square_m = BOARD_SQUARE_PX * world.screen_geometry()["pixel_pitch_m"]
    return f"chessboard:{BOARD_INNER[0]}x{BOARD_INNER[1]}:{square_m:.6g}"


def _chessboard(inner_cols: int, inner_rows: int, square_px: int) -> np.ndarray:
    # Same layout as a printed board: black top-left square, one white square of margin.
    cols, rows, m = inner_cols + 1, inner_rows + 1, square_px
    ii, jj = np.mgrid[0:rows * square_px, 0:cols * square_px] // square_px
    board = np.where((ii + jj) % 2 == 0, 0, 255).astype(np.uint8)
    return np.pad(board, m, constant_values=255)


def _intrinsics(world: Any, cams: list[str], rec: Path, args: argparse.Namespace) -> dict:
    target = _target(world, args)
    geom = world.screen_geometry()
    views: dict[str, list] = {}
    with _writer(rec, args, "intrinsics") as w:
        jobs = [(c, k, T) for i, c in enumerate(cams) for k, T in
                enumerate(world.screen_poses_facing(c, args.views, args.seed * 1000 + i))]
        for cam, k, T in progress(jobs, "simulate intrinsics"):
            world.set_screen_pose(T)
            w.write(_frame(world, cam, k))
            R, t = world.camera_pose(cam)
            views.setdefault(cam, []).append({
                "index": k, "timestamp_ns": world.stamp_ns, "T_world_screen": T.tolist(),
                "R_cam_screen": (R @ T[:3, :3]).tolist(),
                "t_cam_screen": (R @ T[:3, 3] + t).tolist()})
            world.advance()
        _heads(world, w, cams)
    counts = w.counts()   # after close: every frame committed
    world.set_screen_pose(None)
    world.set_screen_image(None)
    board = None
    if not args.pattern:
        board = {"inner_corners": list(BOARD_INNER), "square_px": BOARD_SQUARE_PX,
                 "margin_px": BOARD_SQUARE_PX,
                 "note": "corner (r, c) at ((c + 2) * square, (r + 2) * square, 0) in the "
                         "screen frame (m), row-major as cv2.findChessboardCorners"}
    write_json(rec / "truth.json", _truth(
        world, "intrinsics", args, target=target, board=board,
        screen={"pixel_pitch_m": geom["pixel_pitch_m"], "bezel_m": geom["bezel_m"],
                "width_px": geom["width_px"], "height_px": geom["height_px"]},
        views=views))
    return counts


def _extrinsics(world: Any, cams: list[str], rec: Path, args: argparse.Namespace) -> dict:
    world.hide_screen()
    n = args.frames or 3
    with _writer(rec, args, "extrinsics") as w:
        for k in progress(range(n), "simulate extrinsics"):
            for cam in cams:
                w.write(_frame(world, cam, k))
            _heads(world, w, cams)
            world.advance()
    counts = w.counts()   # after close: every frame committed
    world.set_screen_pose(None)
    write_json(rec / "truth.json", _truth(world, "extrinsics", args))
    return counts


def _track(world: Any, cams: list[str], rec: Path, args: argparse.Namespace) -> dict:
    world.hide_screen()
    n = args.frames or 90
    trajectory = []
    with _writer(rec, args, "track") as w:
        for k in progress(range(n), "simulate track"):
            for cam in cams:
                w.write(_frame(world, cam, k))
            _heads(world, w, cams)
            pos = world.marker_position()
            trajectory.append({"index": k, "t_s": world.time_s, "timestamp_ns": world.stamp_ns,
                               "position": None if pos is None else pos.tolist()})
            world.advance()
    counts = w.counts()   # after close: every frame committed
    world.set_screen_pose(None)
    write_json(rec / "truth.json", _truth(world, "track", args, trajectory=trajectory))
    return counts


_RECORDERS = {"intrinsics": _intrinsics, "extrinsics": _extrinsics, "track": _track}
