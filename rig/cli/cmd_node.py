"""``rig node``: one camera's node of the distributed SLAT filter (a separate OS process)."""

from __future__ import annotations

import argparse
import os

from drivers.errors import UsageError
from drivers.files import read_json
from rig.cli.common import add_command, positive_float

EXAMPLE = """\
example (normally started by 'rig slat SCEN --distributed', one per camera):
  rig node --scenario scen/ --camera cam03 --layout run/layout.json \\
      --endpoint tcp/127.0.0.1:7451 --peers tcp/127.0.0.1:7450

The node listens on --endpoint, connects to --peers (the runner's endpoint, or neighbours'),
and follows the epoch clock on <prefix>/topic/clock until a stop tick. Real networks: put TLS
endpoints, certificates and access control into a Zenoh JSON5 file for --zenoh-config (see
docs/distributed.md)."""


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = add_command(
        sub, common, "node", func=run,
        help="run one camera's node of distributed SLAT (over Eclipse Zenoh)",
        description="One camera of the distributed SLAT filter (Funiak et al. section 7): holds\n"
                    "its BK clique(s), exchanges evidence with its neighbours in the network\n"
                    "junction tree over Zenoh, predicts and rolls up locally.",
        epilog=EXAMPLE)
    p.add_argument("--scenario", required=True, metavar="SCEN",
                   help="SLAT scenario folder (this camera's observations and intrinsics)")
    p.add_argument("--camera", required=True, metavar="NAME", help="the camera this node is")
    p.add_argument("--layout", metavar="FILE",
                   help="global model JSON (cliques, edges, holders) written by the runner; "
                        "default: computed from the scenario with --clique-size")
    p.add_argument("--clique-size", type=int, default=3, metavar="K",
                   help="cameras per BK clique when there is no --layout (default 3)")
    p.add_argument("--endpoint", action="append", default=[], metavar="EP",
                   help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7451 (repeatable)")
    p.add_argument("--peers", action="append", default=[], metavar="EP",
                   help="Zenoh endpoints to connect to (repeatable or comma-separated)")
    p.add_argument("--prefix", default="rig/slat", help="key prefix of this run (default rig/slat)")
    p.add_argument("--zenoh-config", metavar="FILE",
                   help="Zenoh JSON5 configuration (TLS, access control, ...) loaded first")
    p.add_argument("--faults", metavar="FILE",
                   help="fault plan JSON (loss, delay, partitions, seed) for experiments")
    p.add_argument("--loss", type=float, default=None, metavar="P",
                   help="message loss probability (overrides the fault plan's)")
    p.add_argument("--incarnation", type=int, default=0, metavar="STEP",
                   help="the step at which this node (re)started (0 at the start)")
    p.add_argument("--idle-timeout", type=positive_float, default=60.0, metavar="S",
                   help="leave after S seconds without a clock tick (default 60)")
    p.add_argument("--parent-pid", type=int, default=None, help=argparse.SUPPRESS)


def _split(values: list[str]) -> list[str]:
    return [v.strip() for item in values for v in item.split(",") if v.strip()]


def run(args: argparse.Namespace) -> int:
    from rig.distributed import faults_from_json, slat_layout
    from track.distributed.faults import FaultPlan, FaultyTransport
    from track.distributed.node import Node
    from track.distributed.runtime import serve_node
    from track.distributed.slat_model import SlatModel
    from track.distributed.spanning_tree import Layout
    from track.distributed.transport import ZenohTransport, zenoh_config
    from track.scenario import read_scenario

    sc = read_scenario(args.scenario)
    if args.camera not in sc.cameras:
        raise UsageError(f"--camera: expected one of {', '.join(sc.camera_names)}, "
                         f"got {args.camera!r}")
    listen, connect = _split(args.endpoint), _split(args.peers)
    if not listen and not connect and not args.zenoh_config:
        raise UsageError("expected --endpoint, --peers or --zenoh-config (where to talk)")
    if args.layout:
        try:
            layout = Layout.from_json(read_json(args.layout, kind="distributed layout file"))
        except (KeyError, TypeError, ValueError) as exc:
            raise UsageError(f"{args.layout}: not a layout file ({exc})") from None
    else:
        layout = slat_layout(sc, args.clique_size)
    plan = (faults_from_json(read_json(args.faults, kind="fault plan file"))
            if args.faults else FaultPlan())
    if args.loss is not None:
        if not 0 <= args.loss <= 1:
            raise UsageError(f"--loss: expected a probability in [0, 1], got {args.loss}")
        plan.loss = args.loss
    model = SlatModel(sc)
    obs = model.observations(sc)[args.camera]
    inner = ZenohTransport(args.camera, zenoh_config(listen=listen or None,
                                                     connect=connect or None,
                                                     config_file=args.zenoh_config),
                           prefix=args.prefix)
    transport = FaultyTransport(inner, plan, incarnation=args.incarnation)
    try:
        node = Node(args.camera, layout, model, transport, obs, incarnation=args.incarnation)
        if args.parent_pid is not None and os.getppid() != args.parent_pid:
            return 1        # the runner died while this process started
        return serve_node(node, transport, idle_timeout_s=args.idle_timeout,
                          parent_pid=args.parent_pid)
    finally:
        transport.close()
