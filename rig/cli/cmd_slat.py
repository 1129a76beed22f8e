"""``rig slat``: camera poses (x, y, yaw) from a tracked marker (Funiak et al.)."""

from __future__ import annotations

import argparse
import sys
from contextlib import contextmanager

from tqdm import tqdm

from drivers.errors import UsageError
from rig.cli.common import add_command, emit, positive_float, positive_int

EXAMPLE = """\
examples:
  rig slat-sim corridor --out scen/ --seed 1        # a synthetic scenario with truth.json
  rig slat scen/ --out poses.json                    # joint Kalman filter (default)
  rig slat scen/ --out poses.json --method bk --clique-size 3 --plot poses.png
  rig slat scen/ --out poses.json --method batch     # offline MAP smoother (baseline)
  rig slat scen/ --out poses.json --no-relinearise   # the paper's filter, never re-linearised
  rig slat scen/ --distributed --loss 0.2 --epochs 20 --out poses.json

The result is in the paper's gauge: the first camera to see the marker is at the origin with
yaw 0. Each camera gets "x", "y", "yaw" and "cov" (3x3 over x, y, yaw); cameras never seen are
left out. Stop walking when every camera is "done" (95 % region under --stop-radius)."""


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = add_command(
        sub, common, "slat", func=run,
        help="localise cameras from a tracked marker (SLAT: KF, BK or batch)",
        description="Simultaneous localisation and tracking: a Kalman filter over the marker's\n"
                    "state and every camera pose, with the relative over-parameterisation and\n"
                    "hybrid conditional linearisation (KF), its Boyen-Koller approximation over\n"
                    "cliques of neighbouring cameras (BK), or the offline batch MAP (batch).",
        epilog=EXAMPLE)
    p.add_argument("scenario", help="SLAT scenario folder (scenario.json, observations.csv)")
    p.add_argument("--out", required=True, help="poses.json to write")
    p.add_argument("--method", choices=("kf", "bk", "batch"), default="kf",
                   help="estimator (default kf)")
    p.add_argument("--clique-size", type=positive_int, default=3, metavar="K",
                   help="cameras per BK clique (default 3)")
    p.add_argument("--lags", type=_lags, default=None, metavar="L",
                   help="with --method bk: past object positions kept in every clique "
                        "(default 16; 0 is the paper's BK: faster, over-confident when many "
                        "cameras see the marker at once; more lags cost time per step and "
                        "help a little where a dozen or more do)")
    p.add_argument("--cliques", choices=("chain", "tree"), default=None,
                   help="with --method bk: how cameras are grouped into cliques: 'tree' hangs "
                        "each camera under the one it sees the marker with most (co-"
                        "observation spanning tree), 'chain' slides a window along the order "
                        "in which the marker first reaches them (default: tree)")
    p.add_argument("--no-relinearise", action="store_true",
                   help="the paper's filter: each observation linearised once, never again "
                        "(faster; on long loops of cameras seen one at a time the chain "
                        "drifts). By default the past is re-linearised (a MAP solve) when a "
                        "loop closure moves a settled camera by more than 0.1 m or 0.1 rad")
    p.add_argument("--plot", metavar="PNG", help="also draw the 95%% regions into this PNG")
    p.add_argument("--rerun", metavar="RRD", help="also write a rerun recording")
    p.add_argument("--stop-radius", type=positive_float, default=0.10, metavar="M",
                   help="a camera is done when its 95%% position region is this small "
                        "(default 0.10 m)")
    p.add_argument("--distributed", action="store_true",
                   help="one OS process per camera over the messaging engine, on loopback")
    p.add_argument("--loss", type=float, default=0.0, metavar="P",
                   help="with --distributed: probability that a message is lost")
    p.add_argument("--epochs", type=positive_int, default=20, metavar="E",
                   help="with --distributed: message epochs per time step")


def _lags(s: str) -> int:
    v = int(s)
    if v < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {s}")
    return v


@contextmanager
def _bar(desc: str, total: int):
    """A progress callback (done, total) drawing a tqdm bar on stderr (quiet with -q)."""
    import rig.progress

    bar = tqdm(total=total, desc=desc, file=sys.stderr, leave=False, dynamic_ncols=True,
               disable=rig.progress._quiet)

    def cb(done: int, tot: int) -> None:
        bar.total = tot
        bar.n = done
        if done % 50 == 0 or done == tot:
            bar.refresh()

    try:
        yield cb
    finally:
        bar.close()


def run(args: argparse.Namespace) -> int:
    from track.scenario import read_scenario, write_result

    if not 0.0 <= args.loss < 1.0:
        raise UsageError(f"--loss: expected a probability in [0, 1), got {args.loss}")
    for opt, val in (("--lags", args.lags), ("--cliques", args.cliques)):
        if val is not None and (args.method != "bk" or args.distributed):
            raise UsageError(f"{opt} applies to --method bk only (the distributed filter runs "
                             f"the paper's BK), got --method {args.method}"
                             + (" --distributed" if args.distributed else ""))
    scenario = read_scenario(args.scenario)
    if args.distributed:
        from rig.distributed import run_distributed

        result = run_distributed(scenario, loss=args.loss, epochs=args.epochs,
                                 clique_size=args.clique_size, out=args.out)
        emit(args, {k: v for k, v in result.items() if k != "cameras"},
             f"distributed SLAT over {len(result.get('cameras', {}))} nodes; wrote {args.out}")
        return 0
    from track.bk import LAGS
    from track.slat import CLIQUES, solve
    from track.stopping import status

    lags = LAGS if args.lags is None else args.lags
    cliques = CLIQUES if args.cliques is None else args.cliques
    with _bar(f"slat {args.method}", scenario.steps) as cb:
        res = solve(scenario, args.method, args.clique_size, progress=cb, lags=lags,
                    relinearise=not args.no_relinearise, cliques=cliques)
    st = status(res.poses, scenario.camera_names, max_radius_m=args.stop_radius)
    todo = [s.name for s in st if not s.done]
    write_result(args.out, res.pose_json(), res.trajectory, method=args.method,
                 gauge=res.gauge, rejected_rows=int((~res.accepted).sum()),
                 still_need_marker=todo,
                 **({"relinearised": int(res.info["relinearised"])}
                    if "relinearised" in res.info else {}),
                 **({"bk_lags": lags, "bk_cliques": cliques} if args.method == "bk" else {}))
    if args.plot:
        from rig.viz_slat import plot_png

        plot_png(args.plot, res)
    if args.rerun:
        from rig.viz_slat import log_rerun

        log_rerun(args.rerun, res)
    seen = len(res.poses)
    emit(args, {"out": args.out, "method": args.method, "gauge": res.gauge, "posed": seen,
                "cameras": len(scenario.cameras), "still_need_marker": todo,
                "rejected_rows": int((~res.accepted).sum())},
         f"{args.method}: posed {seen}/{len(scenario.cameras)} cameras (gauge {res.gauge}); "
         f"{len(todo)} still need the marker{_names(todo)}; wrote {args.out}")
    return 0


def _names(todo: list[str], most: int = 6) -> str:
    if not todo:
        return ""
    return " (" + ", ".join(todo[:most]) + (", ..." if len(todo) > most else "") + ")"
