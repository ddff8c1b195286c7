"""The fault-injection gateway: the VCU on one bus, the plant on another, this process between them.

::

    evsil-ecu  <->  VCU bus (udp:239.74.163.2:43113 | vcan0)
                         |
                      gateway   <- fault rules, over a control socket
                         |
    evsil-plant <-> plant bus (udp:239.74.163.3:43114 | vcan1)

Every frame received on one bus is sent on the other, unchanged, unless an
active rule says otherwise, routed by ID as a CAN gateway does: a frame whose
ID the DBC gives to a node on the destination side (a ``VCU_MotorCmd`` spoofed
on the plant's bus) is not sent there (``--route-all`` forwards everything). Rules (each for a duration, on frames *from* one
side or both, on chosen IDs or all):

* ``drop``: the frame is not forwarded;
* ``delay``: forwarded ``delay`` seconds after it arrived (order kept: a
  frame never overtakes one queued before it for the same bus);
* ``corrupt``: bits flipped (``bits``, payload bit numbers, byte*8+bit) or the
  frame shortened by one byte (``mode: "truncate"``), on every ``every``-th
  matching frame; the CRC is left as it was, so the receiver must catch it;
* ``rewrite``: one signal set to ``value`` (also outside the DBC's range),
  the counter kept and the CRC recomputed (``e2e: "recompute"``), so only a
  plausibility check can catch it (the ``range`` fault).

Rules come as JSON datagrams on a UNIX socket (abstract name, per network
namespace): ``{"cmd": "fault", "kind": "drop", "from": "plant", "ids": [288],
"duration": 0.3}``; ``{"cmd": "stats"}``; ``{"cmd": "clear"}``. Every frame a
rule acted on is written to the events file (JSON lines, with the gateway's
kernel receive time), so a test knows exactly which frames were touched.

UDP: each bus is an :class:`~evsil_harness.udpbus.EvsilUdpBus` (separate send
socket, own echoes dropped, loopback only), so the gateway never forwards its
own output back. Raw datagrams are forwarded as they came when no rule acts.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import heapq
import json
import math
import os
import select
import signal
import socket
import sys
import time
import uuid

import can
import msgpack
from can.interfaces.udp_multicast.utils import pack_message

from . import e2e
from . import paths
from .signals import signal_of
from .udpbus import EvsilUdpBus, open_bus

SIDES = ("vcu", "plant")
DEFAULT_CONTROL = "evsil-gateway"
KINDS = ("drop", "delay", "corrupt", "rewrite")
#: VCU_MotorCmd and VCU_BrakeCmd: SecOC authenticated in their own bytes 4..7 (docs/secoc.md).
SECOC_COMMANDS = (0x0A0, 0x0A1)
SECOC_FRESHNESS_BYTE = 4


def other(side: str) -> str:
    return "plant" if side == "vcu" else "vcu"


def control_address(name: str) -> str:
    """A control name as a socket address: ``@NAME`` or a bare name is abstract, a path is a path."""
    if name.startswith("/") or name.startswith("."):
        return name
    return "\0" + name.lstrip("@")


@dataclasses.dataclass
class Rule:
    """One active fault."""

    id: int
    kind: str
    source: str  # "vcu", "plant" or "both": frames arriving from that side
    ids: frozenset | None
    start: float  # time.monotonic()
    until: float
    every: int = 1
    delay: float = 0.0
    bits: tuple = (30,)
    mode: str = "flip"
    signal: str = ""
    value: float = 0.0
    recompute: bool = True
    matched: int = 0
    acted: int = 0
    #: Matching frames the rule could not act on (a rewrite that would not encode, bits past a short
    #: frame's end): counted, said once on stderr.
    failed: int = 0

    def matches(self, side: str, can_id: int, now: float) -> bool:
        return (self.start <= now < self.until and (self.source == "both" or self.source == side)
                and (self.ids is None or can_id in self.ids))

    def summary(self) -> dict:
        d = {k: v for k, v in dataclasses.asdict(self).items() if k not in ("start", "until")}
        d["ids"] = sorted(self.ids) if self.ids is not None else None
        d["active"] = time.monotonic() < self.until
        return d


class Gateway:
    """Forwards between two buses under fault rules. Single-threaded: one select() loop."""

    def __init__(self, vcu_url: str, plant_url: str, control: str = DEFAULT_CONTROL, events_path: str | None = None,
                 db=None, route_all: bool = False):
        self.urls = {"vcu": vcu_url, "plant": plant_url}
        self.buses = {s: open_bus(u) for s, u in self.urls.items()}
        self.raw = {s: isinstance(b, EvsilUdpBus) for s, b in self.buses.items()}
        self.db = db
        # Routing as a CAN gateway does it, by ID: a frame whose ID the DBC gives to a node of the
        # destination side (e.g. a VCU_MotorCmd spoofed on the plant's bus) is not forwarded there.
        self.route_all = route_all or db is None
        self.not_routed = {s: 0 for s in SIDES}
        self._owned = {s: set() for s in SIDES}
        if db is not None:
            for m in db.messages:
                if "VCU" in m.senders:
                    self._owned["vcu"].add(m.frame_id)
                if set(m.senders) & {"MCU", "BMS", "ESC"}:
                    self._owned["plant"].add(m.frame_id)
        self.rules: list[Rule] = []
        self._next_rule = 1
        self.forwarded = {s: 0 for s in SIDES}  # frames from side s sent on to the other side
        self.received = {s: 0 for s in SIDES}
        self.errors = 0
        self._pending: list = []  # heap of (release, seq, dest, payload)
        self._seq = 0
        self._last_release = {s: 0.0 for s in SIDES}
        self._events = open(events_path, "a", buffering=1 << 16) if events_path else None
        # The full SecOC freshness value of each authenticated command seen (docs/secoc.md), so that a
        # rewrite can re-authenticate with the same one; the keys are loaded on the first rewrite.
        self._fv: dict[int, int] = {}
        self._keys: dict[int, bytes] | None = None
        self.ctl = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.ctl.bind(control_address(control))
        self.ctl.setblocking(False)
        self.control = control
        self.running = True

    # -- rules -------------------------------------------------------------------------------------
    def _ids(self, ids) -> frozenset | None:
        if ids is None or ids == "all":
            return None
        out = set()
        for i in ids:
            if isinstance(i, int):
                out.add(i)
            elif isinstance(i, str) and self.db is not None and not _is_hex(i):
                out.add(self.db.get_message_by_name(i).frame_id)
            else:
                out.add(int(str(i), 16))
        return frozenset(out)

    def add_rule(self, req: dict) -> Rule:
        kind = req.get("kind")
        if kind not in KINDS:
            raise ValueError(f"kind {kind!r}: one of {', '.join(KINDS)}")
        source = req.get("from", "both")
        if source not in ("vcu", "plant", "both"):
            raise ValueError(f"from {source!r}: vcu, plant or both")
        now = time.monotonic()
        duration = float(req.get("duration", 1.0))
        if not 0 < duration < math.inf:
            raise ValueError(f"duration {duration}: must be > 0 s")
        after = float(req.get("after", 0.0))
        if not 0 <= after < math.inf:
            raise ValueError(f"after {after}: must be >= 0 s")
        every = req.get("every", 1)
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"every {every!r}: must be a whole number >= 1 (1 = every matching frame)")
        r = Rule(self._next_rule, kind, source, self._ids(req.get("ids")), now + after, now + after + duration,
                 every=every)
        if kind == "delay":
            r.delay = float(req.get("delay", 0.05))
            if not 0 <= r.delay < math.inf:
                raise ValueError(f"delay {r.delay}: must be >= 0 s")
        if kind == "corrupt":
            r.bits = tuple(int(b) for b in req.get("bits", (30,)))
            bad = [b for b in r.bits if not 0 <= b < 64]
            if bad or not r.bits:
                raise ValueError(f"bits {list(r.bits)}: each a payload bit 0..63 (byte*8 + bit of a classic CAN frame)")
            r.mode = req.get("mode", "flip")
            if r.mode not in ("flip", "truncate"):
                raise ValueError("mode: flip or truncate")
        if kind == "rewrite":
            if self.db is None:
                raise ValueError("rewrite needs the DBC")
            r.signal = str(req["signal"])
            r.value = float(req["value"])
            r.recompute = req.get("e2e", "recompute") == "recompute"
            if r.ids is None or len(r.ids) != 1:
                raise ValueError("rewrite needs exactly one message in ids")
            _check_rewrite(self.db.get_message_by_frame_id(next(iter(r.ids))), r.signal, r.value)
        self._next_rule += 1
        self.rules.append(r)
        return r

    # -- frames ------------------------------------------------------------------------------------
    def _event(self, rule: Rule, side: str, ts: float, can_id: int, data: bytes, out: bytes | None) -> None:
        if self._events is not None:
            self._events.write(json.dumps({
                "t": ts, "rule": rule.id, "kind": rule.kind, "from": side, "id": can_id,
                "data": data.hex(), "out": None if out is None else out.hex(),
            }) + "\n")

    def _rewrite(self, rule: Rule, can_id: int, data: bytes) -> bytes:
        msg = self.db.get_message_by_frame_id(can_id)
        vals = dict(msg.decode(data, decode_choices=False, scaling=True))
        vals[rule.signal] = rule.value
        new = bytearray(msg.encode(vals, strict=False, scaling=True))
        if e2e.is_protected(msg) and rule.recompute:
            new = bytearray(e2e.protect(can_id, new, e2e.counter_of(data)))
            if can_id in SECOC_COMMANDS and can_id in self._fv:
                # A faulty sender that holds the key (the test keys, or $EVSIL_SECOC_KEYS): the MAC
                # is recomputed over the new payload under the frame's own freshness value.
                from . import secoc

                if self._keys is None:
                    self._keys = secoc.load_keys()
                fv = self._fv[can_id]
                new = bytearray(secoc.with_authenticator(can_id, bytes(new), fv,
                                                         secoc.mac(self._keys[can_id], can_id, bytes(new), fv)))
        return bytes(new)

    def _failed(self, rule: Rule, can_id: int, why: str) -> None:
        """A matching frame the rule could not act on: counted (``failed``), said once."""
        rule.failed += 1
        if rule.failed == 1:
            print(f"gateway: rule {rule.id} ({rule.kind}) on {can_id:#x}: {why}; the frame is forwarded as it "
                  "came (further ones counted in the rule's 'failed')", file=sys.stderr)

    def handle(self, side: str, ts: float, can_id: int, data: bytes, payload, make) -> None:
        """One frame from ``side``: apply the rules, forward (now or later)."""
        if not self.route_all and can_id in self._owned[other(side)]:
            self.not_routed[side] += 1
            return
        if can_id in SECOC_COMMANDS and len(data) == 8:
            fv = self._fv.get(can_id, 0)
            low = (fv & ~0xFF) | data[SECOC_FRESHNESS_BYTE]
            self._fv[can_id] = low + 256 if low < fv else low
        now = time.monotonic()
        delay = 0.0
        out = data
        changed = False
        for r in self.rules:
            if not r.matches(side, can_id, now):
                continue
            r.matched += 1
            if (r.matched - 1) % r.every:
                continue
            if r.kind == "drop":
                r.acted += 1
                self._event(r, side, ts, can_id, data, None)
                return
            if r.kind == "delay":
                delay = max(delay, r.delay)
                r.acted += 1
                self._event(r, side, ts, can_id, data, out)
            elif r.kind == "corrupt":
                b = bytearray(out)
                if r.mode == "truncate" and b:
                    del b[-1]
                else:
                    # Only the bits the frame has: a bit past a short frame's end is not another bit.
                    inside = [bit for bit in r.bits if bit < 8 * len(b)]
                    if not inside:
                        self._failed(r, can_id, f"no bit {list(r.bits)} in its {len(b)} bytes")
                        continue
                    for bit in inside:
                        b[bit // 8] ^= 1 << (bit % 8)
                out = bytes(b)
                changed = True
                r.acted += 1
                self._event(r, side, ts, can_id, data, out)
            elif r.kind == "rewrite":
                try:
                    out = self._rewrite(r, can_id, out)
                except Exception as e:  # noqa: BLE001 - a frame that cannot be rewritten is forwarded as is
                    self._failed(r, can_id, f"cannot rewrite: {e}")
                    continue
                changed = True
                r.acted += 1
                self._event(r, side, ts, can_id, data, out)
        dest = other(side)
        item = make(out) if changed else payload
        release = max(now + delay, self._last_release[dest])
        if release <= now and not self._pending:
            self._send(dest, item)
            self.forwarded[side] += 1
        else:
            self._last_release[dest] = release
            self._seq += 1
            heapq.heappush(self._pending, (release, self._seq, dest, item, side))

    def _send(self, dest: str, item) -> None:
        try:
            if self.raw[dest] and isinstance(item, (bytes, bytearray)):
                self.buses[dest].send_raw(item)
            else:
                self.buses[dest].send(item)
        except can.CanError as e:
            self.errors += 1
            print(f"gateway: send to the {dest} bus failed: {e}", file=sys.stderr)

    def _release_due(self) -> None:
        now = time.monotonic()
        while self._pending and self._pending[0][0] <= now:
            _, _, dest, item, side = heapq.heappop(self._pending)
            self._send(dest, item)
            self.forwarded[side] += 1

    def _drain(self, side: str) -> None:
        bus = self.buses[side]
        if self.raw[side]:
            while True:
                got = bus.recv_raw()
                if got is None:
                    return
                datagram, ts = got
                try:
                    d = msgpack.unpackb(datagram, raw=False)
                    can_id = int(d["arbitration_id"])
                    data = bytes(d.get("data") or b"")
                except Exception:  # noqa: BLE001 - malformed datagrams are forwarded untouched
                    self.received[side] += 1
                    self._send(other(side), datagram)
                    continue
                self.received[side] += 1
                if d.get("is_error_frame") or d.get("is_remote_frame"):
                    self._send(other(side), datagram)
                    self.forwarded[side] += 1
                    continue

                def make(new: bytes, d=d) -> bytes:
                    m = can.Message(timestamp=d.get("timestamp") or time.time(), arbitration_id=d["arbitration_id"],
                                    is_extended_id=bool(d.get("is_extended_id")), data=new, dlc=len(new))
                    return pack_message(m)

                self.handle(side, ts, can_id, data, datagram, make)
        else:
            while True:
                m = bus.recv(timeout=0)
                if m is None:
                    return
                self.received[side] += 1
                if m.is_error_frame or m.is_remote_frame:
                    self._send(other(side), m)
                    self.forwarded[side] += 1
                    continue

                def make(new: bytes, m=m) -> can.Message:
                    return can.Message(arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id, data=new,
                                       dlc=len(new))

                self.handle(side, m.timestamp, m.arbitration_id, bytes(m.data), m, make)

    # -- control -----------------------------------------------------------------------------------
    def stats(self) -> dict:
        return {"received": dict(self.received), "forwarded": dict(self.forwarded),
                "not_routed": dict(self.not_routed), "errors": self.errors,
                "pending": len(self._pending), "rules": [r.summary() for r in self.rules]}

    def _control(self) -> None:
        while True:
            try:
                data, addr = self.ctl.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            try:
                req = json.loads(data)
                cmd = req.get("cmd", "fault")
                if cmd == "fault":
                    r = self.add_rule(req)
                    reply = {"ok": True, "rule": r.id}
                elif cmd == "stats":
                    reply = {"ok": True, **self.stats()}
                elif cmd == "clear":
                    now = time.monotonic()
                    for r in self.rules:
                        r.until = min(r.until, now)
                    reply = {"ok": True}
                elif cmd == "flush":
                    if self._events is not None:
                        self._events.flush()
                    reply = {"ok": True}
                elif cmd == "ping":
                    reply = {"ok": True, "buses": self.urls}
                else:
                    reply = {"ok": False, "error": f"unknown cmd {cmd!r}: fault, stats, clear, flush, ping"}
            except (ValueError, KeyError, TypeError) as e:
                reply = {"ok": False, "error": str(e)}
            if addr:
                try:
                    self.ctl.sendto(json.dumps(reply).encode(), addr)
                except OSError:
                    pass

    def run(self) -> None:
        fds = {self.buses[s].fileno(): s for s in SIDES}
        watch = list(fds) + [self.ctl.fileno()]
        while self.running:
            timeout = 0.2
            if self._pending:
                timeout = max(0.0, min(timeout, self._pending[0][0] - time.monotonic()))
            try:
                ready, _, _ = select.select(watch, [], [], timeout)
            except InterruptedError:
                continue
            for fd in ready:
                if fd in fds:
                    self._drain(fds[fd])
                else:
                    self._control()
            self._release_due()

    def close(self) -> None:
        if self._events is not None:
            self._events.close()
        for b in self.buses.values():
            b.shutdown()
        self.ctl.close()


def _check_rewrite(msg, signal: str, value: float) -> None:
    """Refuses a rewrite that could never act: a signal the message does not have, or a value its raw bits
    cannot hold (outside the DBC's range is the point of the fault; outside the bits is no fault at all)."""
    sig = signal_of(msg, signal)
    if not math.isfinite(value):
        raise ValueError(f"{signal} = {value}: give a finite number")
    lo_raw, hi_raw = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed else \
        (0, (1 << sig.length) - 1)
    ends = sorted((lo_raw * sig.scale + sig.offset, hi_raw * sig.scale + sig.offset))
    raw = round((value - sig.offset) / sig.scale)
    if not lo_raw <= raw <= hi_raw:
        raise ValueError(f"{signal} = {value:g}: its {sig.length} raw bits hold {ends[0]:g} .. {ends[1]:g} "
                         f"{sig.unit or ''}".rstrip() + "; give a value in that span (the DBC's own range is "
                         f"{sig.minimum} .. {sig.maximum})")


def _is_hex(s: str) -> bool:
    try:
        int(s, 16)
        return True
    except ValueError:
        return False


class GatewayClient:
    """Talks to a running gateway (from a test or a fault script)."""

    def __init__(self, control: str = DEFAULT_CONTROL, timeout: float = 2.0):
        self.addr = control_address(control)
        self.timeout = timeout

    def request(self, req: dict) -> dict:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            s.bind("\0evsil-gw-client-" + uuid.uuid4().hex)
            s.settimeout(self.timeout)
            s.sendto(json.dumps(req).encode(), self.addr)
            reply = json.loads(s.recv(1 << 20))
        except (OSError, socket.timeout) as e:
            raise ConnectionError(f"no gateway answers on {self.addr.lstrip(chr(0))!r}: {e} "
                                  "(start scripts/faults/gateway.py first, in the same namespace)") from e
        finally:
            s.close()
        if not reply.get("ok"):
            raise ValueError(f"gateway refused {req}: {reply.get('error')}")
        return reply

    def fault(self, kind: str, **kw) -> int:
        """Adds a rule; returns its id. See :class:`Gateway` for the keys."""
        if "source" in kw:
            kw["from"] = kw.pop("source")
        return self.request({"cmd": "fault", "kind": kind, **kw})["rule"]

    def drop(self, source: str = "both", ids=None, duration: float = 0.3, **kw) -> int:
        return self.fault("drop", source=source, ids=ids, duration=duration, **kw)

    def delay(self, delay: float, source: str = "both", ids=None, duration: float = 0.5, **kw) -> int:
        return self.fault("delay", source=source, ids=ids, duration=duration, delay=delay, **kw)

    def corrupt(self, source: str = "both", ids=None, duration: float = 0.5, bits=(30,), every: int = 1,
                **kw) -> int:
        return self.fault("corrupt", source=source, ids=ids, duration=duration, bits=list(bits), every=every, **kw)

    def rewrite(self, message: str, signal: str, value: float, duration: float = 0.5, source: str = "both",
                **kw) -> int:
        return self.fault("rewrite", source=source, ids=[message], signal=signal, value=value, duration=duration,
                          **kw)

    def stats(self) -> dict:
        return self.request({"cmd": "stats"})

    def rule(self, rule_id: int) -> dict:
        for r in self.stats()["rules"]:
            if r["id"] == rule_id:
                return r
        raise KeyError(f"no rule {rule_id}")

    def clear(self) -> None:
        self.request({"cmd": "clear"})

    def flush(self) -> None:
        self.request({"cmd": "flush"})

    def ping(self) -> dict:
        return self.request({"cmd": "ping"})


def read_events(path) -> list[dict]:
    """The events file as a list of dicts (missing file: [])."""
    try:
        with open(path) as f:
            return [json.loads(ln) for ln in f if ln.strip()]
    except FileNotFoundError:
        return []


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="gateway.py",
        description="Forward frames between the VCU's bus and the plant's bus, under fault rules "
                    "given by drop.py, delay.py, corrupt.py, range.py (or any client of the control socket).")
    ap.add_argument("--vcu-bus", default=os.environ.get("EVSIL_VCU_BUS", "udp:239.74.163.2:43113"),
                    help="the bus evsil-ecu is on (default %(default)s)")
    ap.add_argument("--plant-bus", default=os.environ.get("EVSIL_PLANT_BUS", "udp:239.74.163.3:43114"),
                    help="the bus evsil-plant is on (default %(default)s)")
    ap.add_argument("--control", default=DEFAULT_CONTROL,
                    help="control socket: an abstract name (default %(default)s) or a path")
    ap.add_argument("--events", help="append every frame a rule acted on to this file (JSON lines)")
    ap.add_argument("--stats", help="write the final counters to this file (JSON) at exit")
    ap.add_argument("--dbc", help="the DBC, for message names, routing and rewrite (default: dbc/evsil.dbc "
                                  "of the repository, see evsil_harness.paths)")
    ap.add_argument("--route-all", action="store_true",
                    help="forward every frame both ways (default: not to the side whose node sends that ID)")
    args = ap.parse_args(argv)

    import cantools

    db = cantools.database.load_file(args.dbc or str(paths.dbc_path()))
    try:
        gw = Gateway(args.vcu_bus, args.plant_bus, args.control, args.events, db, route_all=args.route_all)
    except (OSError, can.CanError, ValueError) as e:
        print(f"gateway: {e}", file=sys.stderr)
        return 2

    def stop(_sig, _frm):
        gw.running = False

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    # No collector pauses in the forwarding path: what is allocated per frame is freed by refcount.
    gc.collect()
    gc.freeze()
    gc.disable()
    print(f"gateway: ready: vcu {args.vcu_bus} <-> plant {args.plant_bus}, control @{args.control.lstrip('@')}",
          file=sys.stderr, flush=True)
    try:
        gw.run()
    finally:
        st = gw.stats()
        if args.stats:
            with open(args.stats, "w") as f:
                json.dump(st, f, indent=1)
        gw.close()
        print(f"gateway: stopped: received {st['received']}, forwarded {st['forwarded']}, "
              f"send errors {st['errors']}", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
