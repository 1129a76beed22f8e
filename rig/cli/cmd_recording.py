"""``rig recording convert|info``: recording folders and MCAP files."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from drivers.errors import FormatError, RigError, UsageError
from drivers.mcap_io import folder_to_mcap, mcap_to_folder
from drivers.recording import Recording, is_recording
from rig.cli.common import add_command, emit
from rig.progress import progress

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = add_command(
        sub, common, "recording", func=lambda a: a.action_func(a),
        help="convert recordings between folder and MCAP, or summarise one",
        description="A recording is a folder (recording.json, <camera>/frames.csv and images,\n"
                    "optional heads.csv; design section 4) or an MCAP file with Foxglove\n"
                    "image and joint-state messages (opens in Foxglove). Conversions keep the\n"
                    "image bytes, indices and timestamps exactly.",
        epilog="examples:\n  rig recording info rec/\n  rig recording convert rec/ rec.mcap\n"
               "  rig recording convert rec.mcap rec2/",
    )
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True,
                               parser_class=type(p))
    cp = actions.add_parser(
        "convert", parents=[common], formatter_class=argparse.RawDescriptionHelpFormatter,
        help="folder -> MCAP or MCAP -> folder (chosen from IN)",
        description="Convert a recording folder to an MCAP file, or an MCAP file to a folder.",
        epilog="example: rig recording convert rec/ rec.mcap")
    cp.add_argument("input", metavar="IN", help="a recording folder or an .mcap file")
    cp.add_argument("output", metavar="OUT", help="the .mcap file or folder to write")
    cp.set_defaults(action_func=run_convert)
    ip = actions.add_parser(
        "info", parents=[common], formatter_class=argparse.RawDescriptionHelpFormatter,
        help="cameras, frames, fps, dropped frames, head samples",
        description="Validate a recording folder and summarise it.",
        epilog="examples:\n  rig recording info rec/ --json\n  rig recording info rec/ --check")
    ip.add_argument("rec", metavar="REC", help="a recording folder")
    ip.add_argument("--check", action="store_true",
                    help="also decode every frame; exit 1 naming the unreadable ones")
    ip.set_defaults(action_func=run_info)


def run_convert(args: argparse.Namespace) -> int:
    src, dst = Path(args.input), Path(args.output)
    if dst.exists() and (dst.is_file() or any(dst.iterdir())):
        raise UsageError("output exists (choose another OUT)", where=str(dst))
    if src.is_dir():
        if not is_recording(src):
            raise UsageError("not a recording folder (no recording.json)", where=str(src))
        result = folder_to_mcap(src, dst)
        kind = "MCAP"
    elif src.is_file():
        result = mcap_to_folder(src, dst)
        Recording(dst)  # what we wrote must read back
        kind = "recording folder"
    else:
        raise UsageError("no such recording folder or MCAP file", where=str(src))
    frames = sum(result["frames"].values())
    emit(args, {"input": str(src), "output": str(dst), **result},
         f"wrote {kind} {dst}: {frames} frames from {len(result['frames'])} camera(s), "
         f"{result['head_samples']} head samples")
    return 0


def run_info(args: argparse.Namespace) -> int:
    if not Path(args.rec).is_dir() and Path(args.rec).is_file():
        raise UsageError("expected a recording folder (convert an MCAP file first: "
                         "rig recording convert REC.mcap REC/)", where=args.rec)
    rec = Recording(args.rec)
    s = rec.summary()
    lines = [f"{s['path']}: {len(s['cameras'])} camera(s), {s['head_samples']} head samples"]
    for name, c in s["cameras"].items():
        fps = f"{c['fps']:.2f} fps" if c["fps"] else "- fps"
        lines.append(f"  {name}: {c['width']}x{c['height']}, {c['frames']} frames, "
                     f"{c['duration_s']:.2f} s, {fps}, {c['dropped']} dropped")
    bad: list[str] = []
    if args.check:
        rows = [(n, r) for n in rec.cameras for r in rec.frames(n)]
        for name, r in progress(rows, "check", total=len(rows)):
            try:
                img = rec.read_image(r)
            except FormatError as exc:
                log.warning("%s", exc)
                bad.append(str(r.path))
                continue
            info = rec.cameras[name]
            if img.shape[:2] != (info.height, info.width):
                log.warning("%s: frame %d is %dx%d, recording.json says %dx%d", r.path,
                            r.index, img.shape[1], img.shape[0], info.width, info.height)
                bad.append(str(r.path))
        s["unreadable"] = bad
        lines.append(f"  checked {len(rows)} frames: {len(bad)} unreadable")
    emit(args, s, "\n".join(lines))
    if bad:
        raise RigError(f"{len(bad)} frame(s) unreadable (first: {bad[0]})", where=args.rec)
    return 0
