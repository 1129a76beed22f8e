"""``rig run``: the whole pipeline on a rig described by a config file."""

from __future__ import annotations

import argparse

from rig.cli.common import add_command, emit


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = add_command(
        sub, common, "run", func=run,
        help="the whole pipeline on a rig: calibrate, localize, plan, move, verify",
        description="Run every stage on the rig CONFIG describes: intrinsics -> extrinsics ->\n"
                    "SLAT (cameras without shared views) -> coverage plan -> apply to the heads\n"
                    "-> verify. Each stage's result goes to the rig's state folder; with --resume\n"
                    "finished stages whose inputs did not change are skipped, so a run stopped\n"
                    "by a crash or Ctrl-C continues where it stopped.",
        epilog="examples:\n  rig run examples/sim-rig.toml\n"
               "  rig run lab.toml --resume\n  rig run lab.toml --resume --only intrinsics",
    )
    p.add_argument("config", help="rig configuration (TOML), see examples/real-rig.toml")
    p.add_argument("--resume", action="store_true",
                   help="skip stages already finished with the same inputs")
    p.add_argument("--state", metavar="DIR", help="state folder (default: the config's "
                   "[rig] state_dir)")
    p.add_argument("--only", metavar="STAGE", action="append",
                   help="run only this stage (repeatable); earlier results come from --resume")
    p.add_argument("--check", action="store_true",
                   help="only validate the config and open every device, then stop")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from drivers.errors import UsageError
    from rig.config import load_config
    from rig.pipeline.run import STAGES, run_rig
    from rig.pipeline.session import Session

    cfg = load_config(args.config)
    if args.only:
        bad = [s for s in args.only if s not in STAGES]
        if bad:
            raise UsageError(f"unknown stage {bad[0]!r} (stages: {', '.join(STAGES)})")
    if args.check:
        with Session(cfg) as s:
            info = {"cameras": {n: [c.width, c.height] for n, c in s.cameras.items()},
                    "heads": {n: [round(a, 4) for a in h.angles()] for n, h in s.heads.items()}}
        emit(args, info, f"config OK: {len(info['cameras'])} cameras, {len(info['heads'])} "
                         "heads answered")
        return 0
    out = run_rig(cfg, resume=args.resume, state_dir=Path(args.state) if args.state else None,
                  only=args.only)
    emit(args, out, f"finished in {out['seconds']:.1f} s; results in {out['state_dir']}")
    return 0
