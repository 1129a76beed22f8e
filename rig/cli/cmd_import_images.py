"""``rig import-images 'GLOB' --camera NAME --out REC``: photos -> a recording."""

from __future__ import annotations

import argparse
import glob
import os
import re
import time
from pathlib import Path

from drivers.camera import Frame, encoding_of, image_size_of
from drivers.errors import FormatError, UsageError
from drivers.recording import Recording, RecordingWriter, check_camera_name
from rig.cli.common import add_command, emit, positive_float
from rig.progress import progress

_PLAIN = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.+-]*$")


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = add_command(
        sub, common, "import-images", func=run,
        help="turn a set of photos (PNG/JPEG) into a recording",
        description="Copy the images a glob matches (sorted by name) into a new recording, as\n"
                    "one camera. The bytes and file names are kept; frame i gets index i and the\n"
                    "timestamp i * --period (a recording needs timestamps; photos have none).\n"
                    "Quote the glob so the shell does not expand it.",
        epilog="example: rig import-images 'photos/left*.jpg' --camera left --out rec/",
    )
    p.add_argument("pattern", metavar="GLOB", help="e.g. 'calib/left*.jpg' (quoted)")
    p.add_argument("--camera", required=True, help="camera name in the recording")
    p.add_argument("--out", required=True, help="recording folder to create")
    p.add_argument("--period", type=positive_float, default=1.0, metavar="S",
                   help="seconds between frame timestamps (default 1)")


def run(args: argparse.Namespace) -> int:
    check_camera_name(args.camera)
    files = sorted(glob.glob(os.path.expanduser(args.pattern)))
    files = [f for f in files if Path(f).is_file()]
    if not files:
        raise UsageError(f"no files match {args.pattern!r}")
    period_ns = round(args.period * 1e9)
    names = [Path(f).name for f in files]
    keep_names = len(set(names)) == len(names)   # else two folders hold the same name
    size = None
    with RecordingWriter(args.out, meta={"imported_from": args.pattern,
                                         "imported_at_unix_s": time.time()}) as w:
        for i, f in enumerate(progress(files, "import", total=len(files))):
            data = _read(f)
            fmt = encoding_of(data)
            wh = image_size_of(data)
            if fmt is None or wh is None:
                raise FormatError("not a PNG or JPEG image", file=f)
            if size is None:
                size = wh
            elif wh != size:
                raise FormatError(f"image is {wh[0]}x{wh[1]}, the first one was "
                                  f"{size[0]}x{size[1]} (one camera, one size)", file=f)
            frame = Frame(None, i * period_ns, i, args.camera, encoded=data, encoding=fmt)
            try:
                frame.image  # noqa: B018 (decode once: refuse files cv2 cannot read)
            except Exception:
                raise FormatError("corrupt image (cv2 cannot decode it)", file=f) from None
            w.write(frame, file=names[i] if keep_names and _PLAIN.match(names[i]) else None)
    Recording(args.out).frames(args.camera)   # what we wrote must read back
    emit(args, {"out": args.out, "camera": args.camera, "frames": len(files),
                "width": size[0], "height": size[1]},
         f"wrote {args.out}: {len(files)} frames of {size[0]}x{size[1]} as camera "
         f"{args.camera!r}")
    return 0


def _read(f: str) -> bytes:
    try:
        return Path(f).read_bytes()
    except OSError as exc:
        raise FormatError(f"cannot read: {exc.strerror or exc}", file=f) from None
