"""``rig slat-sim``: write a synthetic SLAT scenario folder with its ground truth."""

from __future__ import annotations

import argparse
from pathlib import Path

from rig.cli.common import add_command, emit

EXAMPLE = """\
examples:
  rig slat-sim corridor --out scen/corridor     # 44 side cameras, square corridor, two loops
  rig slat-sim grid --out scen/grid             # 50 overhead cameras in a 5 x 10 grid
  rig slat-sim mixed --out scen/mixed           # side + overhead, 2 % false detections
  rig slat-sim tower --out scen/tower           # 8 side + 4 overhead around a hallway
  rig slat-sim random --out scen/r7 --seed 7    # a random room (generalisation checks)

Writes SCEN/scenario.json, SCEN/observations.csv (design section 4) and SCEN/truth.json
(true camera poses, trajectory and the indices of false detections, in the simulator's
world frame)."""


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    from track.synth import LAYOUTS

    p = add_command(
        sub, common, "slat-sim", func=run,
        help="write a synthetic SLAT scenario (with ground truth)",
        description="Simulate a marker walking past cameras with known poses, and write the\n"
                    "scenario folder 'rig slat' reads plus truth.json for checking results.",
        epilog=EXAMPLE)
    p.add_argument("layout", choices=sorted(LAYOUTS), help="which layout to simulate")
    p.add_argument("--out", required=True, help="scenario folder to write")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")


def run(args: argparse.Namespace) -> int:
    from drivers.files import write_json
    from track.scenario import write_scenario
    from track.synth import generate

    sc, truth = generate(args.layout, args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_scenario(out, sc)
    write_json(out / "truth.json", truth)
    emit(args, {"out": str(out), "cameras": len(sc.cameras), "observations": int(sc.t.size),
                "steps": sc.steps, "false_detections": len(truth["false_rows"])},
         f"{args.layout}: {len(sc.cameras)} cameras, {sc.t.size} observations over "
         f"{sc.steps} steps ({len(truth['false_rows'])} false); wrote {out}")
    return 0
