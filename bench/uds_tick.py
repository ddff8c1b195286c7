#!/usr/bin/env python3
"""Benchmark (not a test): does a diagnostic tester disturb the VCU's 10 ms tick?

Two real-time runs of the harness's default scenario (30 km/h step), one quiet, one with a
udsoncan tester (can-isotp on python-can's udp_multicast) reading every live value
(0x0100..0x0105: a 26-byte, multi-frame response) every 20 ms. From the VCU's exit report:
tick lateness against the grid (p50/p99/max), the tick's work (p50/p99/max), deadline misses;
and the tester's request count, failures and response times.

    scripts/netns-run .venv/bin/python bench/uds_tick.py [--seconds 15] [--no-rt] [--json out.json]

Runs inside the private network namespace (UDP multicast), after `cargo build --release`.
The machine is shared: compare the two columns of one run, not runs of different days.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile
import threading
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "harness"))
sys.path.insert(0, str(ROOT / "tests" / "python"))

import can  # noqa: E402
import isotp  # noqa: E402
import udsoncan  # noqa: E402
from udsoncan.client import Client  # noqa: E402
from udsoncan.connections import PythonIsoTpConnection  # noqa: E402

from evsil_harness import Bench  # noqa: E402
from evsil_harness.udpbus import parse_url  # noqa: E402

LIVE = [0x0100, 0x0101, 0x0102, 0x0103, 0x0104, 0x0105]


def poller(bus, stop: threading.Event, period: float, stats: dict) -> None:
    cfg = dict(udsoncan.configs.default_client_config)
    cfg["data_identifiers"] = {0x0100: ">h", 0x0101: ">H", 0x0102: ">B", 0x0103: ">H", 0x0104: ">HH", 0x0105: ">h"}
    cfg["request_timeout"] = 1.0
    cfg["use_server_timing"] = False
    addr = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=0x7E0, rxid=0x7E8)
    stack = isotp.CanStack(bus, address=addr, params={"tx_padding": 0xCC, "blocking_send": False})
    times = stats.setdefault("response_ms", [])
    with Client(PythonIsoTpConnection(stack), config=cfg) as client:
        nxt = time.monotonic()
        while not stop.is_set():
            t = time.monotonic()
            try:
                client.read_data_by_identifier(LIVE)
                times.append((time.monotonic() - t) * 1000)
            except Exception as e:  # noqa: BLE001 (counted: a benchmark keeps going)
                stats["failures"] = stats.get("failures", 0) + 1
                stats["last_error"] = repr(e)
            nxt += period
            time.sleep(max(0.0, nxt - time.monotonic()))


def one_run(workdir: pathlib.Path, seconds: float, tester: bool, rt: bool) -> dict:
    b = Bench(workdir, topology="direct", duration=seconds + 8, rt=rt)
    stats: dict = {}
    with b:
        b.wait_cruise(timeout=10)
        if tester:
            u = parse_url(b.urls["vcu"])
            bus = can.Bus(interface="udp_multicast", channel=u.group, port=u.port)
            stop = threading.Event()
            th = threading.Thread(target=poller, args=(bus, stop, 0.020, stats), daemon=True)
            th.start()
            time.sleep(seconds)
            stop.set()
            th.join(5)
            bus.shutdown()
        else:
            time.sleep(seconds)
    rep = b.report("vcu")
    out = {
        "tick_lateness_us": rep.get("tick_lateness_us"),
        "tick_work_us": rep.get("tick_work_us"),
        "deadline_misses": rep.get("deadline_misses"),
        "ticks": rep.get("ticks"),
    }
    if tester:
        t = sorted(stats.get("response_ms", []))
        pct = (lambda q: round(t[min(len(t) - 1, int(q * len(t)))], 2)) if t else (lambda q: None)
        out["tester"] = {"requests_ok": len(t), "failures": stats.get("failures", 0),
                         "last_error": stats.get("last_error"),
                         "response_ms": {"p50": pct(0.5), "p99": pct(0.99), "max": t[-1] if t else None}}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--no-rt", action="store_true", help="no SCHED_FIFO for the nodes (default: as the harness)")
    ap.add_argument("--json", type=pathlib.Path)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="evsil-uds-bench-") as d:
        res = {
            "quiet": one_run(pathlib.Path(d) / "quiet", args.seconds, False, False if args.no_rt else None),
            "tester_20ms": one_run(pathlib.Path(d) / "tester", args.seconds, True, False if args.no_rt else None),
        }
    print(json.dumps(res, indent=2))
    print()
    print("| VCU | quiet | tester every 20 ms |")
    print("|---|---|---|")
    for key, label in (("tick_lateness_us", "tick lateness, us"), ("tick_work_us", "tick work, us")):
        q, t = res["quiet"][key] or {}, res["tester_20ms"][key] or {}
        for p in ("p50", "p99", "max"):
            print(f"| {label} {p} | {q.get(p)} | {t.get(p)} |")
    print(f"| deadline misses | {res['quiet']['deadline_misses']} | {res['tester_20ms']['deadline_misses']} |")
    if args.json:
        args.json.write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
