"""``rig plan``: coverage-optimal pan/tilt for every camera."""

from __future__ import annotations

import argparse

from rig.cli.common import add_command, emit, positive_float
from rig.coverage.instance import read_instance, write_plan


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = add_command(
        sub, common, "plan", func=run,
        help="choose each camera's pan/tilt for the best coverage of the room",
        description="Choose each camera's pan/tilt to maximise (weighted, M-fold) coverage of the\n"
                    "room grid (Hörster & Lienhart section 3). Small instances are solved exactly\n"
                    "(proven optimal); large ones within a reported upper bound.",
        epilog="example: rig plan room.json --out plan.json --time-limit 30",
    )
    p.add_argument("instance", help="coverage instance JSON (design section 4)")
    p.add_argument("--out", required=True, help="plan JSON to write")
    p.add_argument("--time-limit", type=positive_float, default=60.0, metavar="S",
                   help="seconds the solver may use (default 60)")


def run(args: argparse.Namespace) -> int:
    instance = read_instance(args.instance)
    from rig.coverage.solve import solve

    plan = solve(instance, time_limit_s=args.time_limit)
    write_plan(args.out, plan)
    emit(args, plan, f"coverage {plan['coverage']:.4f} ({plan['covered']}/{plan['total']}), "
                     f"optimal: {plan['optimal']}; wrote {args.out}")
    return 0
