"""``rig pattern``: write the LCD calibration pattern (and its feature database)."""

from __future__ import annotations

import argparse

from calibrate.pattern import DB_FILE, generate_pattern, write_pattern
from rig.cli.common import add_command, emit, positive_float, positive_int


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = add_command(
        sub, common, "pattern", func=run,
        help="write the LCD calibration pattern (pattern.png, pattern.json)",
        description="Write a seeded, non-repeating, multi-scale pattern dense in SIFT features,\n"
                    "to be shown 1:1 (one image pixel per screen pixel) on a screen whose pixels\n"
                    "are --pixel-pitch-mm wide (e.g. 0.2 mm; a laptop's is its width in mm\n"
                    "divided by its horizontal resolution). Writes DIR/pattern.png,\n"
                    f"DIR/pattern.json and the feature database DIR/{DB_FILE}.\n"
                    "Then serve it with 'rig display' and wave the screen before each camera.",
        epilog="example: rig pattern --out pattern/ --width-px 1920 --height-px 1080 "
               "--pixel-pitch-mm 0.2",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="folder to write")
    p.add_argument("--width-px", type=positive_int, required=True, metavar="W",
                   help="screen width in pixels")
    p.add_argument("--height-px", type=positive_int, required=True, metavar="H",
                   help="screen height in pixels")
    p.add_argument("--pixel-pitch-mm", type=positive_float, required=True, metavar="P",
                   help="width of one screen pixel in mm")
    p.add_argument("--seed", type=int, default=0, help="pattern seed (default 0)")


def run(args: argparse.Namespace) -> int:
    pattern = generate_pattern(args.width_px, args.height_px, args.pixel_pitch_mm,
                               seed=args.seed)
    db = write_pattern(args.out, pattern)
    result = {**pattern.to_json(), "folder": str(args.out), "features": len(db.xy)}
    emit(args, result, f"wrote {args.out}/pattern.png ({args.width_px}x{args.height_px} px, "
                       f"{args.pixel_pitch_mm} mm pitch) with {len(db.xy)} features")
    return 0
