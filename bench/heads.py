"""Benchmark: Dynamixel control cycles for 1, 4 and 16 pan-tilt heads.

For each head count: packets and bytes of one control cycle (one Sync Write of every goal, one
Sync Read of every present position) against the protocol minimum, and cycles per second
against the simulated bus with byte timing at 57,600 bps and 1 Mbps (return delay 0), as a
fraction of the wire limit (bits on the line per cycle / baud rate).

Run: .venv/bin/python bench/heads.py [--seconds 2] [--pty]
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time

from drivers.dynamixel.head import PanTiltHead, control_cycle, move_heads
from drivers.dynamixel.port import open_bus
from drivers.errors import RigError
from drivers.head_config import HeadConfig
from drivers.registry import open_device


def protocol_minimum(n_servos: int, data_bytes: int = 4) -> tuple[int, int]:
    """(packets, bytes) of the smallest cycle: Sync Write + Sync Read + N status packets."""
    sync_write = 14 + n_servos * (1 + data_bytes)
    sync_read = 14 + n_servos
    status = n_servos * (11 + data_bytes)
    return 2 + n_servos, sync_write + sync_read + status


def make_heads(n_heads: int, url: str) -> list[PanTiltHead]:
    bus = open_bus(url)
    heads = [PanTiltHead(bus, HeadConfig(f"h{k}", url, 2 * k + 1, 2 * k + 2))
             for k in range(n_heads)]
    for h in heads:
        h.limits_rad()
        h.prepare()
    return heads


def run_one(n_heads: int, baud: int, seconds: float, pty: bool) -> dict:
    ids = ",".join(str(i) for i in range(1, 2 * n_heads + 1))
    name = f"bench-{n_heads}-{baud}-{'pty' if pty else 'mem'}"
    query = f"ids={ids}&name={name}&baud={baud}&return_delay_us=0&speed=1"
    server = None
    if pty:
        server = open_device("simulators", f"dxlsim://?{query}")
        threading.Thread(target=server.serve_forever, daemon=True).start()
        url = f"dxl://{server.path}?baud={baud}"
    else:
        url = f"dxlsim://?{query}"
    heads = make_heads(n_heads, url)
    bus = heads[0].bus
    try:
        # a slow sweep so goals change every cycle (as a tracking loop's would)
        def goals(k: int) -> list[tuple[PanTiltHead, float, float]]:
            a = 0.3 * math.sin(k * 0.01)
            return [(h, a, -a) for h in heads]

        counts = []               # a few cycles: the one without a retry is the cost
        for k in range(5):
            s0 = bus.stats.snapshot()
            control_cycle(goals(k))
            s1 = bus.stats.snapshot()
            counts.append(((s1["tx_packets"] - s0["tx_packets"])
                           + (s1["rx_packets"] - s0["rx_packets"]),
                           (s1["tx_bytes"] - s0["tx_bytes"]) + (s1["rx_bytes"] - s0["rx_bytes"])))
        packets, nbytes = min(counts)
        k, t0, c0 = 0, time.perf_counter(), time.process_time()
        retries0 = bus.stats.retries
        durations = []
        while time.perf_counter() - t0 < seconds:
            t = time.perf_counter()
            control_cycle(goals(k))
            durations.append(time.perf_counter() - t)
            k += 1
        rate = k / (time.perf_counter() - t0)
        cpu_us = (time.process_time() - c0) / k * 1e6
        durations.sort()
        median_hz = 1.0 / durations[len(durations) // 2]
        p10_hz = 1.0 / durations[len(durations) // 10]   # the fastest tenth: when not preempted
        min_packets, min_bytes = protocol_minimum(2 * n_heads)
        wire_hz = baud / (10.0 * min_bytes)
        # the full move API for reference: one arrival (sync write + polls of moving+position)
        t1 = time.perf_counter()
        move_heads([(h, 0.2, -0.2) for h in heads])
        move_s = time.perf_counter() - t1
        return {"heads": n_heads, "baud": baud, "transport": "pty" if pty else "in-process",
                "packets": packets, "min_packets": min_packets, "bytes": nbytes,
                "min_bytes": min_bytes, "cycles_per_s": rate, "wire_limit_hz": wire_hz,
                "fraction": rate / wire_hz, "cpu_us": cpu_us, "median_hz": median_hz,
                "p10_hz": p10_hz,
                "retries": bus.stats.retries - retries0, "move_s": move_s}
    finally:
        for h in heads:
            h.torque(False)
        bus.close()
        if server:
            server.close()


def software_cost_us(n_heads: int, cycles: int) -> tuple[float, float]:
    """(driver + SDK, simulator) thread-CPU us per cycle, without byte timing."""
    ids = ",".join(str(i) for i in range(1, 2 * n_heads + 1))
    heads = make_heads(n_heads, f"dxlsim://?ids={ids}&name=cost-{n_heads}&baud=1000000"
                                "&return_delay_us=0&timing=0")
    bus = heads[0].bus
    sim = bus.port.bus          # the simulated servos behind the dxlsim:// port
    spent = [0.0]
    original = sim.handle

    def timed(data, baud=None):
        t = time.thread_time()
        try:
            return original(data, baud)
        finally:
            spent[0] += time.thread_time() - t
    sim.handle = timed
    goals = [(h, 0.1, -0.1) for h in heads]
    for _ in range(20):
        control_cycle(goals)
    spent[0], c0 = 0.0, time.thread_time()
    for _ in range(cycles):
        control_cycle(goals)
    total = (time.thread_time() - c0) / cycles * 1e6
    bus.close()
    return total - spent[0] / cycles * 1e6, spent[0] / cycles * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="measuring time per case")
    ap.add_argument("--pty", action="store_true", help="also over a pty (server thread)")
    args = ap.parse_args()
    # the pty server is a thread of this process: switch the GIL often so it can answer
    sys.setswitchinterval(0.0002)
    rows = []
    with open("/proc/loadavg") as f:
        load = f.read().split()[0]
    for transport in ([False, True] if args.pty else [False]):
        for baud in (57600, 1000000):
            for n in (1, 4, 16):
                try:
                    rows.append(run_one(n, baud, args.seconds, transport))
                except RigError as exc:
                    print(f"{n} heads, {baud} bps, pty={transport}: {exc}", file=sys.stderr)
                print(".", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    print(f"load average at start: {load} (2 cores)")
    print("| heads | baud | transport | packets/cycle (min) | bytes/cycle (min) | cycles/s | "
          "wire limit Hz | of limit | median cycle Hz | fastest 10 % Hz | CPU us/cycle | retries | "
          "0.2 rad move s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['heads']} | {r['baud']} | {r['transport']} | {r['packets']} "
              f"({r['min_packets']}) | {r['bytes']} ({r['min_bytes']}) | "
              f"{r['cycles_per_s']:.1f} | {r['wire_limit_hz']:.1f} | {100 * r['fraction']:.1f} % "
              f"| {r['median_hz']:.1f} | {r['p10_hz']:.1f} | {r['cpu_us']:.0f} | {r['retries']} "
              f"| {r['move_s']:.3f} |")
    print()
    print("| heads | driver + SDK CPU us/cycle | simulator CPU us/cycle | 1 Mbps line time us |")
    print("|---|---|---|---|")
    for n in (1, 4, 16):
        drv, sim = software_cost_us(n, 1000 if n < 16 else 300)
        print(f"| {n} | {drv:.0f} | {sim:.0f} | {protocol_minimum(2 * n)[1] * 10} |")


if __name__ == "__main__":
    main()
