"""``rig heads``: scan a Dynamixel bus, move a pan-tilt head, show status, switch torque."""

from __future__ import annotations

import argparse
import contextlib
import math
from collections.abc import Iterator

from drivers.dynamixel.bus import SCAN_BAUDS, DxlBus
from drivers.dynamixel.head import PanTiltHead, move_heads
from drivers.dynamixel.port import open_bus
from drivers.errors import DeviceTimeout, UsageError
from drivers.head_config import HeadConfig
from rig.cli.common import add_command, emit, positive_float, positive_int

EXAMPLES = """examples:
  rig heads scan --port /dev/ttyUSB0                 # tries 57600, 1000000, ... bps
  rig heads scan --port dxl:///dev/ttyUSB0?baud=1000000 --json
  rig heads move --port /dev/ttyUSB0 --pan-id 1 --tilt-id 2 --pan 30 --tilt -15
  rig heads status --config rig.toml
  rig heads torque off --config rig.toml --head head0
  rig heads reboot --port /dev/ttyUSB0 --id 2        # clears a hardware error (overload)
  rig sim-bus --ids 1,2 &   # then use the printed /dev/pts/N as --port

--port takes a device path (/dev/ttyUSB0, /dev/pts/5) or a bus URL (dxl://..., dxlsim://...).
Angles: tick 2048 is 0 deg, increasing ticks are positive angles; with --config the head's
offset_deg/direction/limits apply, without it the servos' own position-limit registers do."""


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = add_command(
        sub, common, "heads", func=_no_action,
        help="scan a Dynamixel bus, move a pan-tilt head, status, torque",
        description="Work with the Dynamixel X-series pan-tilt heads (Protocol 2.0).",
        epilog=EXAMPLES)
    hs = p.add_subparsers(dest="heads_command", metavar="ACTION")

    def port_args(q: argparse.ArgumentParser, required: bool) -> None:
        q.add_argument("--port", required=required, metavar="PORT",
                       help="/dev/ttyUSB0, /dev/pts/N or a URL (dxl://..., dxlsim://...)")
        q.add_argument("--baud", type=positive_int, metavar="B",
                       help="baud rate (default: the URL's, else 57600)")

    q = add_command(hs, common, "scan", func=run_scan, help="list the servos on a bus",
                    description="Broadcast-ping the bus at each baud rate (--baud: only that "
                                "one) and list\nthe servos: id, model, model name, firmware.",
                    epilog="example: rig heads scan --port /dev/ttyUSB0 --json")
    port_args(q, True)
    q.add_argument("--all-bauds", action="store_true",
                   help="keep scanning after a baud rate where servos answered")
    q.add_argument("--ids", metavar="A-B",
                   help="also ping these ids one by one when the broadcast ping gets nothing")

    q = add_command(hs, common, "move", func=run_move, help="move one head, wait for arrival",
                    description="Move one head to (pan, tilt) degrees; returns after arrival "
                                "with the measured\nangles. Out of limits: refused (exit 2), "
                                "nothing written. A servo hardware error\n(e.g. overload): "
                                "exit 1 naming the servo.",
                    epilog="example: rig heads move --port /dev/ttyUSB0 --pan-id 1 --tilt-id 2 "
                           "--pan 30 --tilt -15")
    port_args(q, False)
    _head_args(q)
    q.add_argument("--pan", type=float, required=True, metavar="DEG", help="pan angle, deg")
    q.add_argument("--tilt", type=float, required=True, metavar="DEG", help="tilt angle, deg")
    q.add_argument("--velocity", type=positive_float, metavar="DEG_S",
                   help="profile velocity (default 90 deg/s or the config's)")
    q.add_argument("--timeout", type=positive_float, metavar="S",
                   help="give up after S seconds (default 10 or the config's)")

    q = add_command(hs, common, "status", func=run_status, help="angles, moving, temperature, "
                    "voltage, errors", description="Status of every configured head (or one).",
                    epilog="example: rig heads status --config rig.toml --json")
    port_args(q, False)
    _head_args(q)

    q = add_command(hs, common, "reboot", func=run_reboot,
                    help="reboot servos (clears a hardware error; torque comes back off)",
                    description="Reboot servos: the way to clear a hardware error (overload, "
                                "overheating, ...)\nafter fixing its cause. Torque is off "
                                "afterwards unless --torque-on.",
                    epilog="example: rig heads reboot --port /dev/ttyUSB0 --id 2")
    port_args(q, True)
    q.add_argument("--id", type=int, action="append", required=True, metavar="I",
                   help="servo id (repeat for several)")
    q.add_argument("--torque-on", action="store_true", help="switch torque on after the reboot")

    q = add_command(hs, common, "torque", func=run_torque, help="torque on/off",
                    description="Switch the torque of every configured head (or one) on or off.",
                    epilog="example: rig heads torque off --config rig.toml")
    q.add_argument("state", choices=["on", "off"])
    port_args(q, False)
    _head_args(q)


def _head_args(q: argparse.ArgumentParser) -> None:
    q.add_argument("--config", metavar="RIG_TOML", help="rig config: heads and their joints")
    q.add_argument("--head", metavar="NAME", help="one head of the config (default: all)")
    q.add_argument("--pan-id", type=int, metavar="I", help="pan servo id (without --config)")
    q.add_argument("--tilt-id", type=int, metavar="J", help="tilt servo id (without --config)")


def _no_action(args: argparse.Namespace) -> int:
    raise UsageError("rig heads needs an action: scan, move, status or torque "
                     "(see 'rig heads --help')")


@contextlib.contextmanager
def _bus(port: str, baud: int | None, probe_id: int | None = None) -> Iterator[DxlBus]:
    """The bus on ``port``. Without a baud rate anywhere (no --baud, none in the URL), the
    servo ``probe_id`` is looked for at each scan rate, starting with the factory 57600."""
    bus = open_bus(port, baud)
    try:
        if probe_id is not None and baud is None and "baud=" not in port:
            _find_baud(bus, probe_id)
        yield bus
    finally:
        bus.close()


def _find_baud(bus: DxlBus, sid: int) -> None:
    for rate in dict.fromkeys((bus.baud, *SCAN_BAUDS)):
        bus.set_baud(rate)
        try:
            bus.ping(sid)
            return
        except DeviceTimeout:
            continue
    bus.set_baud(SCAN_BAUDS[0])
    raise DeviceTimeout(f"no answer at {', '.join(map(str, SCAN_BAUDS))} bps (check the "
                        "power, the wiring, the id and --baud)", device=f"servo {sid}")


def _heads(args: argparse.Namespace, *, need_one: bool = False) -> list[HeadConfig]:
    """Head configs from --config/--head, or one from --port/--pan-id/--tilt-id."""
    if args.config:
        from rig.config import load_config

        cfg = load_config(args.config)
        if not cfg.heads:
            raise UsageError(f"{args.config}: no [heads] configured")
        if args.head:
            if args.head not in cfg.heads:
                raise UsageError(f"--head {args.head!r}: not in {args.config} (known: "
                                 f"{', '.join(sorted(cfg.heads))})")
            heads = [cfg.heads[args.head]]
        else:
            heads = list(cfg.heads.values())
        if args.port:
            heads = [HeadConfig(**{**h.__dict__, "bus": args.port}) for h in heads]
        if need_one and len(heads) != 1:
            raise UsageError("the config has several heads: choose one with --head")
        return heads
    missing = [o for o, v in (("--port", args.port), ("--pan-id", args.pan_id),
                              ("--tilt-id", args.tilt_id)) if v is None]
    if missing:
        raise UsageError(f"give --config, or {' and '.join(missing)}")
    for opt, v in (("--pan-id", args.pan_id), ("--tilt-id", args.tilt_id)):
        if not 0 <= v <= 252:
            raise UsageError(f"{opt} {v}: servo ids are 0..252")
    if args.pan_id == args.tilt_id:
        raise UsageError("--pan-id and --tilt-id must differ")
    return [HeadConfig(f"head({args.pan_id},{args.tilt_id})", args.port, args.pan_id,
                       args.tilt_id)]


def run_scan(args: argparse.Namespace) -> int:
    ids = None
    if args.ids:
        try:
            a, _, b = args.ids.partition("-")
            ids = range(int(a), int(b or a) + 1)
        except ValueError:
            raise UsageError(f"--ids {args.ids!r}: expected A-B, e.g. 0-20") from None
    bauds = [args.baud] if args.baud else list(SCAN_BAUDS)
    found = []
    with _bus(args.port, args.baud) as bus:
        for baud in bauds:
            for baud_found, servos in bus.scan([baud], ids).items():
                found += [{"id": s.id, "model": s.model, "model_name": s.model_name,
                           "firmware": s.firmware, "baud": baud_found} for s in servos]
            if found and not args.all_bauds:
                break
    text = "\n".join(f"id {s['id']:3d}  {s['model_name']:<11} (model {s['model']}, firmware "
                     f"{s['firmware']}) at {s['baud']} bps" for s in found) or \
        f"no servos answered at {', '.join(map(str, bauds))} bps"
    emit(args, found, text)
    return 0


def run_move(args: argparse.Namespace) -> int:
    (config,) = _heads(args, need_one=True)
    changes = {}
    if args.velocity:
        changes["profile_velocity_deg_s"] = args.velocity
    if args.timeout:
        changes["move_timeout_s"] = args.timeout
    if changes:
        config = HeadConfig(**{**config.__dict__, **changes})
    with _bus(config.bus, args.baud, config.pan_id) as bus:
        head = PanTiltHead(bus, config)
        pan_t, tilt_t = head.goal_ticks(math.radians(args.pan), math.radians(args.tilt))
        ((pan, tilt),) = move_heads([(head, math.radians(args.pan), math.radians(args.tilt))])
    result = {"head": config.name, "pan_deg": math.degrees(pan), "tilt_deg": math.degrees(tilt),
              "goal_ticks": [pan_t, tilt_t], "pan_id": config.pan_id, "tilt_id": config.tilt_id}
    emit(args, result, f"{config.name}: arrived at pan {result['pan_deg']:.2f} deg, tilt "
                       f"{result['tilt_deg']:.2f} deg (goal ticks {pan_t}, {tilt_t})")
    return 0


def run_status(args: argparse.Namespace) -> int:
    configs = _heads(args)
    out = []
    for c in configs:
        with _bus(c.bus, args.baud, c.pan_id) as bus:
            out.append(PanTiltHead(bus, c).status())
    lines = []
    for s in out:
        for j in ("pan", "tilt"):
            d = s[j]
            err = ", ".join(d["hardware_error"]) or "ok"
            lines.append(f"{s['head']} {j:<4} id {d['id']:3d}: {d['deg']:8.2f} deg  "
                         f"{'moving' if d['moving'] else 'still '}  torque "
                         f"{'on ' if d['torque'] else 'off'}  {d['voltage_v']:.1f} V  "
                         f"{d['temperature_c']} C  {err}")
    emit(args, out, "\n".join(lines))
    return 0


def run_torque(args: argparse.Namespace) -> int:
    configs = _heads(args)
    on = args.state == "on"
    for c in configs:
        with _bus(c.bus, args.baud, c.pan_id) as bus:
            PanTiltHead(bus, c).torque(on)
    emit(args, {"torque": on, "heads": [c.name for c in configs]},
         f"torque {args.state}: {', '.join(c.name for c in configs)}")
    return 0


def run_reboot(args: argparse.Namespace) -> int:
    out = []
    with _bus(args.port, args.baud, args.id[0]) as bus:
        for sid in args.id:
            before = bus.hardware_error(sid)
            bus.recover(sid, torque=args.torque_on)
            out.append({"id": sid, "cleared": list(before), "torque": args.torque_on})
    emit(args, out, "\n".join(f"servo {r['id']}: rebooted (cleared: "
                              f"{', '.join(r['cleared']) or 'nothing'}), torque "
                              f"{'on' if r['torque'] else 'off'}" for r in out))
    return 0
