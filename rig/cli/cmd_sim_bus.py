"""``rig sim-bus``: serve the simulated Dynamixel bus on a pseudo-terminal."""

from __future__ import annotations

import argparse
import signal
import sys
from urllib.parse import urlencode

from drivers.errors import UsageError
from drivers.registry import open_device
from rig.cli.common import add_command, positive_float, positive_int

FAULTS_HELP = """faults (--faults, comma-separated KEY=VALUE):
  drop=P              drop each status packet with probability P
  corrupt=P           flip a bit in each status packet with probability P (CRC error)
  hwerr=ID:NAME@N     set hardware error NAME on servo ID after its N-th move
                      (NAME: input_voltage, overheating, motor_encoder, electrical_shock,
                      overload; several: hwerr=2:overload@1;1:overheating@0)
  vanish=N:S          the port vanishes after N instruction packets for S seconds
                      (the printed path is then a symlink that follows the new pty)
  timing=0            no byte timing (replies as fast as possible)
  return_delay_us=U   servos' Return Delay Time (default 500 us, the factory value)
  alert=0             hardware errors only in register 70 (no alert bit in status packets)
  seed=K              random seed for drop/corrupt"""


def register(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    p = add_command(
        sub, common, "sim-bus", func=run,
        help="serve a simulated Dynamixel bus on a pseudo-terminal, print its path",
        description="Serve simulated X-series servos (Protocol 2.0, e-manual) on a pty. The "
                    "pty path is the\nfirst line on stdout; serves until killed (Ctrl-C, "
                    "SIGTERM).",
        epilog="example: rig sim-bus --ids 1,2,3,4 --model xl430 --baud 1000000 "
               "--faults drop=0.05,hwerr=2:overload@3\n\n" + FAULTS_HELP)
    p.add_argument("--ids", default="1,2", help="servo ids, e.g. 1,2,3,4 (default 1,2)")
    p.add_argument("--model", default="xl430", help="xl430 (default), xm430 or xm540")
    p.add_argument("--baud", type=positive_int, default=57600,
                   help="the servos' baud rate (default 57600, their factory setting)")
    p.add_argument("--speed", type=positive_float, default=1.0,
                   help="simulated time runs this many times faster than real time")
    p.add_argument("--faults", default="", help="fault injection, see below")
    p.add_argument("--name", default="sim-bus", help="name of the simulated bus")


def _faults(text: str) -> dict[str, str]:
    out = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, sep, value = item.partition("=")
        if not sep:
            raise UsageError(f"--faults {item!r}: expected KEY=VALUE (see 'rig sim-bus --help')")
        out[key.strip()] = value.strip()
    known = {"drop", "corrupt", "hwerr", "vanish", "timing", "return_delay_us", "seed",
             "alert"}
    unknown = sorted(set(out) - known)
    if unknown:
        raise UsageError(f"--faults: unknown {', '.join(unknown)}; known: "
                         f"{', '.join(sorted(known))}")
    return out


def run(args: argparse.Namespace) -> int:
    query = {"ids": args.ids, "model": args.model, "baud": str(args.baud),
             "speed": str(args.speed), "name": args.name, **_faults(args.faults)}
    server = open_device("simulators", "dxlsim://?" + urlencode(query, safe=",:@;"))

    def stop(signum, frame):  # SIGTERM -> clean exit (pty closed, symlink removed)
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, stop)
    print(server.path, flush=True)
    print(f"serving servos {args.ids} ({args.model}) at {args.baud} bps on {server.path}",
          file=sys.stderr, flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
    return 0
