"""``rig plan``: coverage-optimal pan/tilt for every camera."""

from __future__ import annotations

import argparse

from drivers.errors import UsageError
from rig.cli.common import add_command, emit, positive_float, positive_int
from rig.coverage.instance import read_instance, write_plan


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = add_command(
        sub, common, "plan", func=run,
        help="choose each camera's pan/tilt for the best coverage of the room",
        description="Choose each camera's pan/tilt to maximise (weighted, M-fold) coverage of the\n"
                    "room grid (Hörster & Lienhart section 3). Small instances are solved exactly\n"
                    "(proven optimal); large ones within a reported upper bound.",
        epilog="examples:\n  rig plan room.json --out plan.json --time-limit 30\n"
               "  rig plan --rig rig.toml --out plan.json --picture coverage.png\n"
               "  rig plan room.json --out plan.json --min-cameras 2 --min-ray-angle 20"
               "   # triangulation\n"
               "then: rig apply plan.json --rig rig.toml",
    )
    p.add_argument("instance", nargs="?", help="coverage instance JSON (design section 4)")
    p.add_argument("--rig", metavar="CONFIG",
                   help="build the instance from a calibrated rig config instead")
    p.add_argument("--intrinsics", metavar="DIR",
                   help="with --rig: folder of <camera>.json (default: the state folder's)")
    p.add_argument("--extrinsics", metavar="FILE",
                   help="with --rig: extrinsics JSON (default: the state folder's)")
    p.add_argument("--kinematics", metavar="FILE",
                   help='with --rig: head kinematics JSON {"heads": {"h0": {...}}} (default: '
                        "ideal heads anchored on the calibrated poses)")
    p.add_argument("--picture", metavar="PNG",
                   help="also draw coverage before/after (top view) into this PNG")
    p.add_argument("--rerun", metavar="RRD",
                   help="also write a rerun recording of the grid before/after")
    p.add_argument("--seed", type=int, default=0, help="random seed of the search (default 0)")
    p.add_argument("--out", required=True, help="plan JSON to write")
    p.add_argument("--time-limit", type=positive_float, default=60.0, metavar="S",
                   help="seconds the solver may use (default 60)")
    p.add_argument("--min-cameras", type=positive_int, metavar="M",
                   help="M-fold coverage: a point counts when M cameras see it (overrides the "
                        "instance's or the rig config's min_cameras)")
    p.add_argument("--min-ray-angle", type=positive_float, metavar="DEG",
                   help="with M >= 2: two of the rays to a point at least DEG (< 90) apart, "
                        "so it can be triangulated (overrides min_ray_angle_deg)")


def run(args: argparse.Namespace) -> int:
    from rig.coverage.solve import solve
    from rig.progress import progress

    if getattr(args, "rig", None):
        from rig.coverage.from_rig import instance_from_rig

        instance = instance_from_rig(args.rig, intrinsics=args.intrinsics,
                                     extrinsics=args.extrinsics, kinematics=args.kinematics)
    elif args.instance:
        instance = read_instance(args.instance)
    else:
        raise UsageError("give a coverage INSTANCE file or --rig CONFIG (see 'rig plan --help')")
    instance = _with_rule(instance, args.min_cameras, args.min_ray_angle)
    bar = iter(progress(range(len(instance.cameras)), desc="visibility",
                        total=len(instance.cameras)))

    def tick(done: int, total: int) -> None:
        next(bar, None)
        if done == total:
            next(bar, None)          # exhausts the iterator: the bar closes

    next(bar, None)
    plan = solve(instance, time_limit_s=args.time_limit, seed=args.seed, progress=tick)
    write_plan(args.out, plan)
    if args.picture:
        from rig.viz_coverage import coverage_picture

        coverage_picture(instance, plan, args.picture)
    if args.rerun:
        from rig.viz_coverage import coverage_rerun

        coverage_rerun(instance, plan, args.rerun)
    ub = plan["upper_bound"]
    bound = "proven optimal" if plan["optimal"] else (
        f"upper bound {ub:.4f}" if ub is not None else "no bound")
    emit(args, plan, f"coverage {plan['coverage']:.4f} ({plan['covered']}/{plan['total']} "
                     f"points), was {plan['initial_coverage']:.4f}; {bound}; wrote {args.out}")
    return 0


def _with_rule(instance, min_cameras: int | None, angle_deg: float | None):
    """The instance with the command line's coverage rule, checked as the instance file is."""
    import dataclasses

    M = instance.min_cameras if min_cameras is None else min_cameras
    angle = instance.min_ray_angle_deg if angle_deg is None else angle_deg
    if angle is not None:
        if not angle < 90.0:
            raise UsageError(f"--min-ray-angle: expected an angle below 90 degrees, got {angle:g}")
        if M < 2:
            raise UsageError(f"--min-ray-angle needs M >= 2 cameras per point (--min-cameras), "
                             f"got M = {M}")
    return dataclasses.replace(instance, min_cameras=M, min_ray_angle_deg=angle)
