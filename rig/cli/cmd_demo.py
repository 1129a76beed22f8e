"""``rig demo``: the whole loop on the embedded simulated rig, nothing to set up."""

from __future__ import annotations

import argparse

from rig.cli.common import add_command, emit


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = add_command(
        sub, common, "demo", func=run,
        help="the whole pipeline on the embedded simulated rig (a few minutes)",
        description="Run 'rig run' on the embedded simulated rig: six cameras on pan-tilt heads\n"
                    "in an 8 x 6 x 3 m room, their servos on a simulated Dynamixel bus. The rig\n"
                    "calibrates every camera from the LCD pattern, calibrates the extrinsics,\n"
                    "localizes the cameras from a tracked marker, plans the pan/tilt with the\n"
                    "best coverage, drives the heads there and verifies the new poses.\n"
                    "Writes DIR/report.json (errors against the simulator's ground truth),\n"
                    "DIR/demo.rrd (open with: rerun DIR/demo.rrd) and DIR/state/.",
        epilog="example: rig demo --out out/demo",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--resume", action="store_true",
                   help="reuse the stages a previous demo in DIR finished")


def run(args: argparse.Namespace) -> int:
    from rig.pipeline.demo import run_demo

    report = run_demo(args.out, resume=args.resume)
    emit(args, report, report.pop("_table", None))
    return 0
