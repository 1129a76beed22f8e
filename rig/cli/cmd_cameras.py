"""``rig cameras list``: the V4L2 cameras on this machine, by their stable names."""

from __future__ import annotations

import argparse

from drivers.v4l2_devices import list_devices
from rig.cli.common import add_command, emit


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = add_command(
        sub, common, "cameras", func=lambda a: a.action_func(a),
        help="list the V4L2 cameras (stable id path, name, USB serial, formats)",
        description="Camera tools. 'rig cameras list' prints every V4L2 video-capture device\n"
                    "with its stable /dev/v4l/by-id path (use it in camera URLs: it survives\n"
                    "replugging and reboots), its name, USB serial number and the formats and\n"
                    "frame sizes it offers.",
        epilog="examples:\n  rig cameras list\n  rig cameras list --json\n"
               "then in a rig config:  url = \"v4l2:///dev/v4l/by-id/usb-...-video-index0"
               "?fourcc=MJPG&width=1280&height=720&fps=30\"",
    )
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True,
                               parser_class=type(p))
    lp = actions.add_parser("list", parents=[common], help="list the V4L2 cameras",
                            description="List every V4L2 video-capture device.",
                            epilog="example: rig cameras list --json",
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    lp.set_defaults(action_func=run_list)


def run_list(args: argparse.Namespace) -> int:
    devices = [d.as_dict() for d in list_devices()]
    if not devices:
        text = "no V4L2 cameras found (is one plugged in, and may this user open /dev/video*?)"
    else:
        lines = []
        for d in devices:
            lines.append(f"{d['url']}\n  name: {d['name']}  serial: {d['serial'] or '?'}  "
                         f"usb: {d['usb_id'] or '?'}  node: {d['node']}")
            for f in d["formats"]:
                sizes = " ".join(f"{w}x{h}" for w, h in f["sizes"][:12])
                more = " ..." if len(f["sizes"]) > 12 else ""
                lines.append(f"  {f['fourcc']:4s} {f['description']}: {sizes}{more}")
        text = "\n".join(lines)
    emit(args, {"cameras": devices}, text)
    return 0
