"""``rig track``: a SLAT scenario folder from a recording of the marker walked past the rig."""

from __future__ import annotations

import argparse

import numpy as np

from drivers.errors import ConfigError, UsageError
from rig.cli.common import add_command, emit, positive_float

EXAMPLE = """\
example:
  rig track rec/ --intrinsics calib/ --rig rig.toml --out scen/ --marker 170-10
  rig slat scen/ --out poses.json

Each camera needs intrinsics (calib/<camera>.json) and, in the rig config, its tilt_deg and
position_m (only the height, position_m[2], is used: x, y and yaw are what SLAT finds).
Frames are put on a common time step of --step-ms by their timestamps."""


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = add_command(
        sub, common, "track", func=run,
        help="detect the coloured marker in a recording and write a SLAT scenario",
        description="Find the marker (colour threshold, connected components, sub-pixel\n"
                    "centroid) in every frame of every camera, among the pixels that differ\n"
                    "from the empty room, and write the SLAT scenario folder (design section 4)\n"
                    "that 'rig slat' reads. Markers cut by the image border are left out.",
        epilog=EXAMPLE)
    p.add_argument("recording", help="recording folder (design section 4)")
    p.add_argument("--intrinsics", required=True, metavar="DIR", help="folder of <camera>.json")
    p.add_argument("--rig", required=True, metavar="CONFIG", help="rig config (TOML)")
    p.add_argument("--out", required=True, metavar="SCEN", help="scenario folder to write")
    p.add_argument("--marker", default="170-10", metavar="HSV",
                   help="marker hue range HLO-HHI[:SMIN[:VMIN]] (OpenCV HSV; default red 170-10)")
    p.add_argument("--no-background", action="store_true",
                   help="find the marker by its colour alone; by default only pixels that "
                        "differ from the empty room (the median of 9 frames spread over the "
                        "recording) are searched, so red things that stay put are ignored. "
                        "Use it when the marker stands still for most of the recording")
    p.add_argument("--object-height", type=float, default=1.0, metavar="M",
                   help="height of the marker above the floor (default 1.0 m)")
    p.add_argument("--step-ms", type=positive_float, default=100.0,
                   help="time step of the filter (default 100 ms)")
    p.add_argument("--pixel-noise", type=positive_float, default=3.0, metavar="PX",
                   help="detection noise std (default 3 px)")
    p.add_argument("--velocity-noise", type=positive_float, default=0.03, metavar="M",
                   help="velocity change per step std (default 0.03 m)")


def run(args: argparse.Namespace) -> int:
    from calibrate.intrinsics_file import read_intrinsics_dir
    from drivers.recording import Recording
    from rig.config import load_config
    from rig.progress import progress
    from track.marker import MarkerSpec
    from track.marker_background import clear_of_border
    from track.scenario import Scenario, ScenarioCamera, write_scenario

    try:
        spec = MarkerSpec.parse(args.marker)
    except ValueError as exc:
        raise UsageError(f"--marker: {exc}") from None
    rec = Recording(args.recording)
    intr = read_intrinsics_dir(args.intrinsics)
    cfg = load_config(args.rig)
    cams = {}
    for name in rec.cameras:
        if name not in intr:
            raise UsageError(f"no intrinsics for camera {name} in {args.intrinsics}")
        cc = cfg.cameras.get(name)
        if cc is None or cc.tilt_deg is None or cc.position_m is None:
            raise ConfigError(f"camera {name} needs tilt_deg and position_m for SLAT",
                              file=str(args.rig))
        i = intr[name]
        cams[name] = ScenarioCamera(K=i.K, dist=i.dist, image_size=tuple(i.image_size),
                                    height=float(cc.position_m[2]),
                                    tilt_rad=float(np.deg2rad(cc.tilt_deg)))
    names = list(cams)
    frames = {n: rec.frames(n) for n in names}
    stamps = [f.timestamp_ns for fr in frames.values() for f in fr]
    if not stamps:
        raise UsageError(f"{args.recording}: the recording has no frames")
    t0, step_ns = min(stamps), int(args.step_ms * 1e6)
    rows = []
    total = sum(len(f) for f in frames.values())
    detectors = {n: _detector(rec, frames[n], spec, args.no_background) for n in names}
    it = ((ci, f) for ci, n in enumerate(names) for f in frames[n])
    for ci, f in progress(it, "marker", total=total):
        img = rec.read_image(f)
        uv = detectors[names[ci]](img)
        if uv is not None and clear_of_border(uv, img.shape):
            rows.append((round((f.timestamp_ns - t0) / step_ns), ci, uv))
    rows.sort(key=lambda r: (r[0], r[1]))
    sc = Scenario(object_height=args.object_height, pixel_noise_std=args.pixel_noise,
                  velocity_noise_std=args.velocity_noise, cameras=cams,
                  t=np.array([r[0] for r in rows], np.int64),
                  cam=np.array([r[1] for r in rows], np.int64),
                  uv=np.array([r[2] for r in rows], float).reshape(-1, 2),
                  extra={"source": str(args.recording)})
    write_scenario(args.out, sc)
    emit(args, {"out": args.out, "detections": len(rows), "frames": total},
         f"marker in {len(rows)} of {total} frames; wrote {args.out}")
    return 0


def _detector(rec, frames, spec, plain: bool):
    """image -> marker pixel or None for one camera's frames: change-gated against the median
    of frames spread over the recording, or (``plain``, or fewer than 3 frames) colour alone."""
    from track.marker import detect_marker
    from track.marker_background import ChangeGatedMarker

    if plain or len(frames) < 3:
        return lambda img: detect_marker(img, spec)
    return ChangeGatedMarker.from_walk(frames, spec, read=rec.read_image).detect
