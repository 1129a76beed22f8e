"""``rig apply PLAN --rig CONFIG``: drive the heads to a coverage plan and update the poses."""

from __future__ import annotations

import argparse

from rig.cli.common import add_command, emit, positive_float


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = add_command(
        sub, common, "apply", func=run,
        help="move every head to its planned pan/tilt and record the new camera poses",
        description="Turn each camera to the pan/tilt of a coverage plan (rig plan): the plan's\n"
                    "angles go through each head's kinematics and joint offsets to servo ticks,\n"
                    "all heads move together, arrival is confirmed from the encoders, and the\n"
                    "camera poses are recomputed through the kinematics at the measured angles\n"
                    "and written (atomically) as extrinsics.",
        epilog="example:\n  rig plan --rig rig.toml --out plan.json\n"
               "  rig apply plan.json --rig rig.toml --out state/lab/extrinsics/extrinsics.json",
    )
    p.add_argument("plan", help="plan JSON written by 'rig plan'")
    p.add_argument("--rig", required=True, metavar="CONFIG", help="rig config (TOML)")
    p.add_argument("--extrinsics", metavar="FILE",
                   help="calibrated extrinsics the plan was made from (default: the state "
                        "folder's extrinsics/extrinsics.json)")
    p.add_argument("--kinematics", metavar="FILE",
                   help='head kinematics JSON {"heads": {"h0": {...}}} (default: ideal heads '
                        "anchored on the calibrated poses)")
    p.add_argument("--out", metavar="FILE",
                   help="where to write the updated extrinsics (default: over --extrinsics)")
    p.add_argument("--max-axis-error", type=positive_float, default=1.0, metavar="DEG",
                   help="refuse when a head cannot point within this of the plan (default 1)")


def run(args: argparse.Namespace) -> int:
    from rig.coverage.apply import apply_plan

    rep = apply_plan(args.plan, args.rig, extrinsics=args.extrinsics, out=args.out,
                     kinematics=args.kinematics, max_axis_error_deg=args.max_axis_error)
    lines = [f"{n}: pan {c['measured_pan_deg']:+.2f} tilt {c['measured_tilt_deg']:+.2f} deg "
             f"(joint), ticks {c['goal_ticks']}" for n, c in rep["cameras"].items()]
    lines.append(f"moved {len(rep['cameras'])} head(s); wrote {rep['extrinsics']}")
    emit(args, rep, "\n".join(lines))
    return 0
