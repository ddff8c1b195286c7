"""Fault injection: the functions behind ``scripts/faults/*.py``, usable from tests too.

On a bus (any python-can bus from :func:`~evsil_harness.udpbus.open_bus`):

* :func:`spoof`: forged commands (default ``VCU_MotorCmd`` asking for high
  torque), each sent right after a real frame: with valid E2E (the counter
  continuing the real sequence, correct CRC) or invalid E2E (CRC wrong);
* :func:`replay`: frames of a recorded candump log sent again, original spacing;
* :func:`flood`: a burst of high-rate frames, unknown IDs and known E2E IDs
  with junk that certainly fails the CRC.

Through the gateway (:class:`~evsil_harness.gateway.GatewayClient`): drop,
delay, corrupt, range (rewrite with a recomputed CRC).

On a process: :func:`freeze` (SIGSTOP / SIGCONT) and :func:`kill` (SIGKILL;
restarting is the launcher's job, :meth:`Bench.restart` in tests).

Each CLI prints one JSON line summarising what it did (the last stdout line).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import sys
import time

import can
from can.interfaces.udp_multicast.utils import pack_message

from . import e2e
from .gateway import DEFAULT_CONTROL, GatewayClient
from . import paths
from .signals import choice_names, signal_of
from .machine import steal_ms
from .udpbus import EvsilUdpBus, open_bus

#: IDs the DBC does not define (evsil's network uses 0x0A0-0x140 and 0x700-0x731).
UNKNOWN_IDS = tuple(range(0x200, 0x240))


def _db(path: str | None = None):
    import cantools

    return cantools.database.load_file(path or str(paths.dbc_path()))


def spoof(bus: can.BusABC, db, *, message: str = "VCU_MotorCmd", signals: dict | None = None,
          valid_e2e: bool = True, duration: float = 0.5, count: int | None = None,
          wait_timeout: float = 2.0) -> dict:
    """Sends a forged ``message`` after each real one seen on ``bus`` for ``duration`` s (or ``count`` frames).

    Valid E2E: counter = the real frame's + 1 (the one the real sender will
    use next), correct CRC. Invalid E2E: the same, with a CRC that is certainly
    wrong. ``signals`` default: ``MotorMode=DRIVE, MotorTorqueReq=250``.
    """
    msg = _message(db, message)
    tx = e2e.E2eSender(db, message, strict=False)
    # The given signals over the defaults: `--set MotorTorqueReq=250` keeps MotorMode=DRIVE.
    defaults = {"MotorMode": "DRIVE", "MotorTorqueReq": 250.0} if message == "VCU_MotorCmd" else {}
    values = {**defaults, **(signals or {})}
    _check_values(msg, values)
    if not duration > 0 or (count is not None and count < 1):
        raise ValueError(f"duration {duration} s and count {count}: give a duration > 0 and a count >= 1")
    sent, frames = 0, []
    first = None
    end = None
    wait_end = time.monotonic() + wait_timeout
    while True:
        now = time.monotonic()
        if end is not None and now >= end:
            break
        if count is not None and sent >= count:
            break
        if end is None and now > wait_end:
            raise TimeoutError(f"no {message} seen on the bus within {wait_timeout} s: nothing to follow")
        m = bus.recv(timeout=0.05)
        if m is None or m.arbitration_id != msg.frame_id or not e2e.crc_ok(msg.frame_id, m.data):
            continue
        c = e2e.next_counter(e2e.counter_of(m.data))
        f = tx.frame(counter=c, crc="ok" if valid_e2e else "wrong", **values)
        bus.send(f)
        t = time.time()
        if first is None:
            first = t
            end = time.monotonic() + duration
        sent += 1
        frames.append([t, bytes(f.data).hex()])
    return {"fault": "spoof", "message": message, "valid_e2e": valid_e2e, "sent": sent, "first_t": first,
            "frames": frames}


def replay(bus: can.BusABC, log_path: str, *, ids: set[int] | None = None, speed: float = 1.0,
           start: float | None = None, end: float | None = None) -> dict:
    """Sends the frames of a recorded log again (``ids`` only; ``start``/``end`` in s from its first frame),
    with the original spacing divided by ``speed``."""
    if not 0 < speed < float("inf"):
        raise ValueError(f"speed {speed}: give a factor > 0 (1 = the recorded pace, 2 = twice as fast)")
    frames = []
    t_first = None
    for m in can.LogReader(str(log_path)):
        if t_first is None:
            t_first = m.timestamp
        rel = m.timestamp - t_first
        if (ids is not None and m.arbitration_id not in ids) or (start is not None and rel < start) or \
                (end is not None and rel > end) or m.is_error_frame:
            continue
        frames.append((rel, m))
    if not frames:
        raise ValueError(f"{log_path}: no frame to replay (ids {sorted(ids) if ids else 'all'}, "
                         f"window {start}..{end} s)")
    base = frames[0][0]
    t0 = time.monotonic()
    sent = 0
    first = None
    for rel, m in frames:
        delay = t0 + (rel - base) / speed - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        bus.send(can.Message(arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id,
                             is_remote_frame=m.is_remote_frame, dlc=m.dlc, data=m.data))
        sent += 1
        first = first or time.time()
    return {"fault": "replay", "log": str(log_path), "sent": sent, "first_t": first, "last_t": time.time()}


def _message(db, name: str):
    """The DBC's message ``name``, or a ValueError listing them."""
    try:
        return db.get_message_by_name(name)
    except KeyError:
        names = ", ".join(m.name for m in db.messages)
        raise ValueError(f"no message {name!r} in the DBC (its messages: {names})") from None


def _check_values(msg, values: dict) -> None:
    """Refuses, before anything is sent, signals ``msg`` does not have, choice names it does not know and
    values its raw bits cannot hold (outside the DBC's range is allowed: that is the point of a spoof)."""
    for name, v in values.items():
        sig = signal_of(msg, name)
        if isinstance(v, str):
            choices = choice_names(sig)
            if v not in choices:
                raise ValueError(f"{name}={v}: not a number nor one of its values ({', '.join(choices) or 'none'})")
    try:
        tx = {s.name: 0 for s in msg.signals}
        tx.update(values)
        msg.encode(tx, strict=False, scaling=True)
    except Exception as e:  # noqa: BLE001 - cantools' encode errors have no common base but Exception
        raise ValueError(f"{msg.name} cannot carry {values}: {e}") from None


def _junk(db, rng: random.Random, can_id: int) -> bytes:
    msg = db.get_message_by_frame_id(can_id)
    raw = bytes(rng.getrandbits(8) for _ in range(msg.length))
    return e2e.with_wrong_crc(can_id, raw)


def flood(bus: can.BusABC, db, *, duration: float = 1.0, rate: float = 4000.0, unknown: bool = True,
          junk: bool = True, seed: int = 1) -> dict:
    """``rate`` frames/s for ``duration`` s: unknown IDs and/or every E2E-protected ID of the DBC with random
    bytes and a certainly wrong CRC (so no junk frame can ever pass as valid)."""
    rng = random.Random(seed)
    protected = [m.frame_id for m in db.messages if e2e.is_protected(m)]
    pool: list[tuple[int, bytes]] = []
    u = j = 0
    for i in range(512):
        if unknown and (not junk or i % 2 == 0):
            cid = UNKNOWN_IDS[u % len(UNKNOWN_IDS)]
            u += 1
            pool.append((cid, bytes(rng.getrandbits(8) for _ in range(8))))
        elif junk:
            cid = protected[j % len(protected)]
            j += 1
            pool.append((cid, _junk(db, rng, cid)))
    if not pool:
        raise ValueError("flood needs unknown and/or junk frames")
    raw = isinstance(bus, EvsilUdpBus)
    items = [pack_message(can.Message(timestamp=time.time(), arbitration_id=c, is_extended_id=False, data=d))
             if raw else can.Message(arbitration_id=c, is_extended_id=False, data=d) for c, d in pool]
    counts: dict[str, int] = {}
    sent = errors = 0
    steal0 = steal_ms()
    t0 = time.monotonic()
    first = time.time()
    k = 0
    while True:
        now = time.monotonic()
        if now - t0 >= duration:
            break
        due = int((now - t0) * rate) + 1
        while k < due:
            i = k % len(pool)
            try:
                if raw:
                    bus.send_raw(items[i])
                else:
                    bus.send(items[i])
                sent += 1
                counts[f"{pool[i][0]:03X}"] = counts.get(f"{pool[i][0]:03X}", 0) + 1
            except can.CanError:
                errors += 1
            k += 1
        time.sleep(0.001)
    last = time.time()
    steal1 = steal_ms()
    return {"fault": "flood", "sent": sent, "errors": errors, "rate": sent / max(1e-9, last - first),
            "first_t": first, "last_t": last, "by_id": counts,
            "steal_ms": {c: round(steal1[c] - steal0.get(c, 0.0), 1) for c in steal1}}


def freeze(pid: int, duration: float) -> dict:
    """SIGSTOP, ``duration`` s, SIGCONT."""
    t = time.time()
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(duration)
    finally:
        os.kill(pid, signal.SIGCONT)
    return {"fault": "freeze", "pid": pid, "stop_t": t, "cont_t": time.time()}


def kill(pid: int) -> dict:
    """SIGKILL (no clean-up, no report: a crash as the peers see it)."""
    t = time.time()
    os.kill(pid, signal.SIGKILL)
    return {"fault": "kill", "pid": pid, "t": t}


# -- command line ----------------------------------------------------------------------------------
def _ids(db, items) -> list[int] | None:
    if not items:
        return None
    out = []
    for it in items:
        for part in str(it).split(","):
            part = part.strip()
            if not part:
                continue
            try:
                out.append(db.get_message_by_name(part).frame_id)
            except KeyError:
                try:
                    out.append(int(part, 16))
                except ValueError:
                    raise SystemExit(f"{part!r} is neither a message of the DBC nor a hex CAN ID") from None
    return out


def _print(d: dict) -> int:
    print(json.dumps(d))
    return 0


def _gateway_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--control", default=os.environ.get("EVSIL_GATEWAY", DEFAULT_CONTROL),
                    help="the gateway's control socket (default %(default)s)")
    ap.add_argument("--from", dest="source", choices=("vcu", "plant", "both"), default="both",
                    help="frames coming from this side (default %(default)s)")
    ap.add_argument("--id", action="append", default=[],
                    help="a message name or hex ID (repeat or comma-separate; default: every frame)")
    ap.add_argument("--duration", type=float, default=0.3, help="seconds (default %(default)s)")
    ap.add_argument("--after", type=float, default=0.0,
                    help="start this many seconds from now (default %(default)s: at once)")
    ap.add_argument("--every", type=int, default=1, help="act on every N-th matching frame (default 1)")
    ap.add_argument("--wait", action="store_true",
                    help="wait for the fault to end and print what it did; exit 1 when it acted on no frame")


def _gateway_run(args, kind: str, **extra) -> int:
    db = _db()
    gw = GatewayClient(args.control)
    rule = gw.fault(kind, source=args.source, ids=_ids(db, args.id), duration=args.duration, every=args.every,
                    after=args.after, **extra)
    out = {"fault": kind, "rule": rule}
    if not args.wait:
        return _print(out)
    time.sleep(args.after + args.duration + 0.05)
    out.update(gw.rule(rule))
    _print(out)
    # A fault that touched nothing did not happen: a test must not take it for one that did.
    if not out.get("acted"):
        why = ("no frame matched: is a run going through this gateway, and do --from/--id name its frames?"
               if not out.get("matched") else
               f"{out.get('matched')} frame(s) matched, none could be changed ({out.get('failed', 0)} failed; "
               "the gateway's stderr says why)")
        print(f"{kind}: the fault acted on no frame: {why}", file=sys.stderr)
        return 1
    return 0


def main_drop(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="drop.py", description="The gateway drops chosen frames for a duration.")
    _gateway_args(ap)
    return _gateway_run(ap.parse_args(argv), "drop")


def main_delay(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="delay.py", description="The gateway delays chosen frames (order kept).")
    _gateway_args(ap)
    ap.add_argument("--delay", type=float, required=True, help="seconds each frame is held")
    args = ap.parse_args(argv)
    return _gateway_run(args, "delay", delay=args.delay)


def main_corrupt(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="corrupt.py",
                                 description="The gateway flips bits in chosen frames (the CRC is left as it was).")
    _gateway_args(ap)
    ap.add_argument("--bit", type=int, action="append", default=[],
                    help="payload bit to flip, byte*8+bit (repeat; default 30)")
    ap.add_argument("--truncate", action="store_true", help="shorten the frame by one byte instead")
    args = ap.parse_args(argv)
    return _gateway_run(args, "corrupt", bits=args.bit or [30], mode="truncate" if args.truncate else "flip")


def main_range(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="range.py",
        description="The gateway rewrites a signal of forwarded frames to a value outside its physical range, "
                    "keeping the counter and recomputing the CRC and, for the authenticated commands, the SecOC MAC "
                    "with the test keys or $EVSIL_SECOC_KEYS (valid E2E and MAC, implausible value).")
    _gateway_args(ap)
    ap.add_argument("--message", default="VCU_MotorCmd")
    ap.add_argument("--signal", default="MotorTorqueReq")
    ap.add_argument("--value", type=float, default=3000.0, help="physical value (default %(default)s)")
    args = ap.parse_args(argv)
    args.id = [args.message]
    return _gateway_run(args, "rewrite", signal=args.signal, value=args.value)


def _bus_arg(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--bus", default=os.environ.get("EVSIL_BUS", "udp:239.74.163.3:43114"),
                    help="where to send: udp:GROUP:PORT or socketcan:IFACE (default %(default)s, the plant's "
                         "bus of the gateway topology)")


def main_spoof(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="spoof.py",
                                 description="Forged commands right after each real one, with valid or invalid E2E.")
    _bus_arg(ap)
    ap.add_argument("--message", default="VCU_MotorCmd")
    ap.add_argument("--set", action="append", default=[], metavar="SIGNAL=VALUE",
                    help="signal values (default MotorMode=DRIVE, MotorTorqueReq=250)")
    ap.add_argument("--e2e", choices=("valid", "invalid"), default="valid")
    ap.add_argument("--duration", type=float, default=0.5)
    ap.add_argument("--count", type=int)
    args = ap.parse_args(argv)
    sig = {}
    for kv in args.set:
        k, _, v = kv.partition("=")
        try:
            sig[k] = float(v)
        except ValueError:
            sig[k] = v
    db = _db()
    bus = open_bus(args.bus)
    try:
        return _print(spoof(bus, db, message=args.message, signals=sig or None, valid_e2e=args.e2e == "valid",
                            duration=args.duration, count=args.count))
    finally:
        bus.shutdown()


def main_replay(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="replay.py", description="Frames of a recorded candump log, sent again.")
    _bus_arg(ap)
    ap.add_argument("log", help="candump log (evsil dump --log, candump -l, python-can .log)")
    ap.add_argument("--id", action="append", default=[], help="message name or hex ID (repeat; default all)")
    ap.add_argument("--start", type=float, help="from this many seconds after the log's first frame")
    ap.add_argument("--end", type=float, help="up to this many seconds after the log's first frame")
    ap.add_argument("--speed", type=float, default=1.0, help="time scale (2 = twice as fast)")
    args = ap.parse_args(argv)
    db = _db()
    ids = _ids(db, args.id)
    bus = open_bus(args.bus)
    try:
        return _print(replay(bus, args.log, ids=set(ids) if ids else None, speed=args.speed, start=args.start,
                             end=args.end))
    finally:
        bus.shutdown()


def main_flood(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="flood.py",
                                 description="A burst of high-rate frames: unknown IDs and known IDs with junk.")
    _bus_arg(ap)
    ap.add_argument("--duration", type=float, default=1.0)
    ap.add_argument("--rate", type=float, default=4000.0,
                    help="frames/s (default %(default)s: more than a 500 kbit/s bus carries)")
    ap.add_argument("--only", choices=("unknown", "junk"), help="only one kind (default both)")
    args = ap.parse_args(argv)
    db = _db()
    bus = open_bus(args.bus)
    try:
        return _print(flood(bus, db, duration=args.duration, rate=args.rate, unknown=args.only != "junk",
                            junk=args.only != "unknown"))
    finally:
        bus.shutdown()


def main_freeze(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="freeze.py", description="SIGSTOP a process, then SIGCONT it.")
    ap.add_argument("pid", type=int)
    ap.add_argument("--duration", type=float, default=0.3)
    args = ap.parse_args(argv)
    return _print(freeze(args.pid, args.duration))


def main_kill(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="kill.py",
                                 description="SIGKILL a process; with -- CMD..., start CMD after --restart-after s.")
    ap.add_argument("pid", type=int)
    ap.add_argument("--restart-after", type=float, default=0.3)
    ap.add_argument("cmd", nargs=argparse.REMAINDER, help="-- command line to start again (optional)")
    args = ap.parse_args(argv)
    out = kill(args.pid)
    cmd = [c for c in args.cmd if c != "--"]
    if cmd:
        import subprocess

        time.sleep(args.restart_after)
        p = subprocess.Popen(cmd)
        out.update({"restarted_pid": p.pid, "restart_t": time.time()})
    return _print(out)


def cli(name: str) -> int:
    """Entry point of ``scripts/faults/<name>.py``."""
    mains = {"drop": main_drop, "delay": main_delay, "corrupt": main_corrupt, "range": main_range,
             "spoof": main_spoof, "replay": main_replay, "flood": main_flood, "freeze": main_freeze,
             "kill": main_kill}
    try:
        return mains[name]()
    except (ConnectionError, ValueError, TimeoutError, OSError, can.CanError, KeyError, OverflowError) as e:
        print(f"{name}: {e}", file=sys.stderr)
        return 1
