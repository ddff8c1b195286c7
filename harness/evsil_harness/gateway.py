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
* ``delay``: forwarded ``delay`` seconds (0 < delay <= 10) after it arrived,
  order kept per ID: a frame never overtakes an earlier one of the same ID to
  the same bus, and frames of the IDs the rule does not select pass at once;
* ``corrupt``: bits flipped (``bits``, payload bit numbers, byte*8+bit) or the
  frame shortened by one byte (``mode: "truncate"``); the CRC is left as it
  was, so the receiver must catch it;
* ``rewrite``: one signal set to ``value`` (also outside the DBC's range),
  the counter kept and the CRC recomputed (``e2e: "recompute"``), so only a
  plausibility check can catch it (the ``range`` fault). For ``VCU_MotorCmd``
  and ``VCU_BrakeCmd`` the SecOC MAC is recomputed too, with the keys of
  ``secoc_keys`` (a key file's path; ``null``: the INSECURE default keys),
  loaded when the rule is added and checked against the frames: a rule whose
  message's last frame does not verify under them is refused, a frame that
  does not is not re-signed (counted ``failed``). A request without
  ``secoc_keys`` gets the gateway's own keys (``--secoc-keys`` or its
  ``$EVSIL_SECOC_KEYS``), unchecked.

Every rule acts on every ``every``-th matching frame *of each ID* (default 1), except a delay, which
holds every frame of its IDs (``every`` > 1 is refused: the frames between would queue behind a held
one, since order is kept per ID, and be delayed as well, uncounted).

Rules come as JSON datagrams on a UNIX socket (abstract name, per network
namespace): ``{"cmd": "fault", "kind": "drop", "from": "plant", "ids": [288],
"duration": 0.3}``; ``{"cmd": "stats"}``; ``{"cmd": "clear"}`` (every rule) or
``{"cmd": "clear", "rule": 3}`` (that one). Every frame a rule acted on is
written to the events file (JSON lines, with the gateway's kernel receive
time), so a test knows exactly which frames were touched.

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
#: VCU_Status: authenticated by the separate VCU_StatusAuth (0x0A3) sent after it, which a rewrite cannot re-sign.
SECOC_STATUS = 0x0A2
SECOC_FRESHNESS_BYTE = 4
SECOC_MAC_BYTES = slice(5, 8)
#: The receivers' freshness window (``dbc/src/secoc/freshness.rs``, DEFAULT_WINDOW): a fresh frame's FV is
#: at most this far above the last accepted one.
SECOC_WINDOW = 16
#: A stream without an accepted frame this long (s; 3 cycles of 10 ms, the receivers' timeout) may resync:
#: a newer FV beyond the window (frames lost), or a restarted sender's 1..window.
SECOC_RESYNC_S = 0.03
#: Longest delay a rule may ask for, s: a frame held longer is a drop (drop.py), and the queue holds
#: every held frame.
MAX_DELAY_S = 10.0
#: Longest time any fault may take, s (a day): a rule's ``duration`` and its start (``after``), a freeze, the
#: pause before kill.py restarts a node. One bound for all: a value time.sleep cannot take (1e10, 1e300)
#: failed only once the fault was in force, leaving a rule active or a node killed and never restarted.
MAX_FAULT_S = 86400.0
#: Why a delay takes no ``every`` > 1.
DELAY_EVERY = ("a delay holds every frame of its IDs, so every must be 1: order is kept per ID, and a frame "
               "between two held ones would queue behind the first and be delayed too, though no event "
               "counts it; delay fewer frames with --id, or drop / corrupt every N-th (drop.py, corrupt.py "
               "--every N)")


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
    #: Why the first failed frame failed (for the client: the gateway's stderr is not the client's).
    why: str = ""
    #: Where a rewrite's SecOC keys came from (a path or "the INSECURE default keys"; never a key).
    keys: str = ""
    #: Matching frames seen per ID, for ``every`` (counted per ID: every 2nd VCU_MotorCmd, not every 2nd
    #: frame of whichever IDs the rule names).
    seen: dict = dataclasses.field(default_factory=dict)

    def matches(self, side: str, can_id: int, now: float) -> bool:
        return (self.start <= now < self.until and (self.source == "both" or self.source == side)
                and (self.ids is None or can_id in self.ids))

    def summary(self) -> dict:
        d = {k: v for k, v in dataclasses.asdict(self).items() if k not in ("start", "until", "seen")}
        d["ids"] = sorted(self.ids) if self.ids is not None else None
        d["active"] = time.monotonic() < self.until
        return d


class Gateway:
    """Forwards between two buses under fault rules. Single-threaded: one select() loop."""

    def __init__(self, vcu_url: str, plant_url: str, control: str = DEFAULT_CONTROL, events_path: str | None = None,
                 db=None, route_all: bool = False, secoc_keys: str | None = None):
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
        self._pending: list = []  # heap of (release, seq, dest, payload, side, (dest, id))
        self._seq = 0
        # Order is kept per (destination, ID): a delay on some IDs holds those, not every frame to that side.
        self._last_release: dict[tuple, float] = {}
        self._queued: dict[tuple, int] = {}
        self._events = open(events_path, "a", buffering=1 << 16) if events_path else None
        # The full SecOC freshness value of each authenticated command (docs/secoc.md), so that a rewrite
        # can re-authenticate with the same one, and the frame it came from, to check a rule's keys; moved
        # only by the sender's frames, as a receiver's (see _track_freshness).
        self._fv: dict[int, int] = {}
        self._last_auth: dict[int, bytes] = {}
        self._auth_t: dict[int, float] = {}
        self._auth_keys: dict[int, dict[int, bytes]] = {}
        self._load_secoc(secoc_keys)
        self.ctl = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.ctl.bind(control_address(control))
        self.ctl.setblocking(False)
        self.control = control
        self.running = True

    def _load_secoc(self, secoc_keys: str | None) -> None:
        """SecOC imported and the gateway's own keys loaded at start, never in the forwarding path (the import
        and the key file stalled it 35-50 ms at the first rewrite). A rule's own key file is read when the
        rule is added; errors go to the client that added it."""
        self._secoc, self._secoc_missing = _import_secoc()
        self._own_keys: dict[int, bytes] | None = None
        self.keys_error = ""
        own = secoc_keys or os.environ.get("EVSIL_SECOC_KEYS")
        self._own_source = f"key file {own}" if own else "the INSECURE default keys"
        if self._secoc is not None:
            try:
                self._own_keys = self._secoc.load_keys(own)
            except ValueError as e:  # KeyFileError: names the file and line, never a key
                self.keys_error = str(e)
        # Rule id -> (its keys, whether frames are checked against them: when the client named them).
        self._rule_keys: dict[int, tuple[dict[int, bytes], bool]] = {}

    def __getattr__(self, name: str):
        """State that a Gateway built without ``__init__`` (``Gateway.__new__``: the rule engine alone, as unit
        tests make it) has not set: made at first use. Only called when normal lookup fails."""
        if name in ("_queued", "_last_auth", "_auth_t", "_auth_keys"):
            setattr(self, name, {})
        elif name in ("_secoc", "_secoc_missing", "_own_keys", "keys_error", "_own_source", "_rule_keys"):
            self._load_secoc(None)
        else:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        return self.__dict__[name]

    # -- rules -------------------------------------------------------------------------------------
    def _ids(self, ids) -> frozenset | None:
        if ids is None or ids == "all":
            return None
        out = set()
        for i in ids:
            if isinstance(i, int) and not isinstance(i, bool):
                can_id = i
            elif isinstance(i, str) and self.db is not None and not _is_hex(i):
                try:
                    can_id = self.db.get_message_by_name(i).frame_id
                except KeyError:
                    raise ValueError(f"ids: {i!r} is neither a message of the DBC nor a CAN ID (an int, or hex text "
                                     "such as '0x120')") from None
            elif isinstance(i, str) and _is_hex(i):
                can_id = int(i, 16)
            else:
                raise ValueError(f"ids: {i!r} is neither a message of the DBC nor a CAN ID (an int, or hex text such "
                                 "as '0x120')")
            if not 0 <= can_id <= 0x7FF:
                raise ValueError(f"ids: {i!r} is outside 0..0x7FF, the standard (11-bit) CAN IDs of the bench")
            out.add(can_id)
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
        if not 0 < duration <= MAX_FAULT_S:
            raise ValueError(f"duration {duration:g}: give a number of seconds > 0 and at most {MAX_FAULT_S:g} (a day)")
        after = float(req.get("after", 0.0))
        if not 0 <= after <= MAX_FAULT_S:
            raise ValueError(f"after {after:g}: give a number of seconds >= 0 and at most {MAX_FAULT_S:g} (a day)")
        every = req.get("every", 1)
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"every {every!r}: must be a whole number >= 1 (1 = every matching frame)")
        r = Rule(self._next_rule, kind, source, self._ids(req.get("ids")), now + after, now + after + duration,
                 every=every)
        if kind == "delay":
            if every != 1:
                raise ValueError(DELAY_EVERY)
            r.delay = float(req.get("delay", 0.05))
            if not 0 < r.delay <= MAX_DELAY_S:
                raise ValueError(f"delay {r.delay}: give a number of seconds > 0 and at most {MAX_DELAY_S:g} "
                                 "(a frame held longer is a lost frame: drop.py)")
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
            can_id = next(iter(r.ids))
            _check_rewrite(self.db.get_message_by_frame_id(can_id), r.signal, r.value, r.recompute)
            if can_id in SECOC_COMMANDS and r.recompute:
                keys, r.keys = self._keys_for(req)
                # Keys a client names are checked against the frames (range.py always names its own); a
                # client that names none gets the gateway's, unchecked (a unit test's frames carry no MAC).
                check = "secoc_keys" in req
                if check:
                    self._check_keys(can_id, keys, r.keys)
                self._rule_keys[r.id] = (keys, check)
        self._next_rule += 1
        self.rules.append(r)
        return r

    def _keys_for(self, req: dict) -> tuple[dict[int, bytes], str]:
        """The SecOC keys of a rewrite rule and where they came from: the client's ``secoc_keys`` (a key
        file's path, or None for the INSECURE default keys), else the gateway's own."""
        if self._secoc is None:
            raise ValueError(f"a rewrite of an authenticated command recomputes its SecOC MAC, which needs the "
                             f"cryptography package ({self._secoc_missing}): pip install cryptography")
        if "secoc_keys" not in req:
            if self._own_keys is None:
                raise ValueError(f"the gateway's own SecOC keys: {self.keys_error}")
            return self._own_keys, f"the gateway's: {self._own_source}"
        path = req["secoc_keys"]
        if path is None:
            return self._secoc.default_keys(), "the INSECURE default keys"
        if not isinstance(path, str) or not path:
            raise ValueError("secoc_keys: a key file's path, or null for the INSECURE default keys")
        return self._secoc.load_keys(path), f"key file {path}"

    def _check_keys(self, can_id: int, keys: dict[int, bytes], source: str) -> None:
        """Refuses keys under which the last frame of ``can_id`` seen does not verify: the nodes use other
        keys, and every re-signed frame would be refused for its MAC, not tested for its value."""
        last = self._last_auth.get(can_id)
        if last is not None:
            if not self._mac_ok(keys, can_id, last):
                raise ValueError(_keys_mismatch(can_id, source, self._fv[can_id]))
            self._auth_keys[can_id] = keys  # the stream's keys: from now on its frames must verify

    def _mac_ok(self, keys: dict[int, bytes], can_id: int, data: bytes, fv: int | None = None) -> bool:
        fv = self._fv.get(can_id) if fv is None else fv
        return fv is not None and self._secoc.mac(keys[can_id], can_id, data, fv) == bytes(data[SECOC_MAC_BYTES])

    def _track_freshness(self, can_id: int, data: bytes, now: float) -> None:
        """Follows the freshness value of an authenticated command as its receiver does (dbc/src/secoc/), so
        that flood, spoof and replay frames leave it alone: only a frame with the right E2E CRC and an
        authenticator, whose FV is fresh (at most :data:`SECOC_WINDOW` above the last; after
        :data:`SECOC_RESYNC_S` without one, also a restarted sender's 1..window or a newer one) and, once the
        stream's keys are known (the gateway's own or a rewrite rule's, under which a frame of it verified),
        whose MAC verifies under them at that FV. Without known keys the freshness decides alone: a forged
        frame with the very next FV is then taken (the real one after it too, as the next)."""
        if len(data) != 8 or not e2e.crc_ok(can_id, data) or not any(data[SECOC_FRESHNESS_BYTE:]):
            return  # a wrong CRC (flood junk, corruption) or no authenticator (a sender without SecOC)
        t = data[SECOC_FRESHNESS_BYTE]
        last = self._fv.get(can_id)
        fresh = _reconstruct(last or 0, t)
        if last is None:
            cands = [fresh]  # the first frame: the gateway started with the nodes sees FV 1
        else:
            cands = [fresh] if fresh - last <= SECOC_WINDOW else []
            if now - self._auth_t.get(can_id, now) >= SECOC_RESYNC_S:
                cands += [c for c in ((t if 1 <= t <= SECOC_WINDOW else None), fresh) if c and c not in cands]
        if not cands:
            return
        known = self._auth_keys.get(can_id)
        if self._secoc is not None:
            keysets = [known] if known is not None else self._candidate_keys(can_id)
            for fv in cands:
                for keys in keysets:
                    if can_id in keys and self._mac_ok(keys, can_id, data, fv):
                        self._auth_keys[can_id] = keys
                        self._accept(can_id, data, fv, now)
                        return
        if known is None:
            self._accept(can_id, data, cands[0], now)

    def _candidate_keys(self, can_id: int) -> list[dict[int, bytes]]:
        """Keys a stream may verify under: the gateway's own and those of rewrite rules that check frames."""
        out = [self._own_keys] if self._own_keys is not None else []
        return out + [k for k, check in self._rule_keys.values() if check and k not in out]

    def _accept(self, can_id: int, data: bytes, fv: int, now: float) -> None:
        self._fv[can_id], self._last_auth[can_id], self._auth_t[can_id] = fv, data, now

    # -- frames ------------------------------------------------------------------------------------
    def _event(self, rule: Rule, side: str, ts: float, can_id: int, data: bytes, out: bytes | None) -> None:
        if self._events is not None:
            self._events.write(json.dumps({
                "t": ts, "rule": rule.id, "kind": rule.kind, "from": side, "id": can_id,
                "data": data.hex(), "out": None if out is None else out.hex(),
            }) + "\n")

    def _rewrite(self, rule: Rule, can_id: int, data: bytes, received: bytes) -> bytes:
        msg = self.db.get_message_by_frame_id(can_id)
        keys, check = self._rule_keys.get(rule.id, (None, False)) if can_id in SECOC_COMMANDS else (None, False)
        if check and (len(received) != 8 or not self._mac_ok(keys, can_id, received)):
            # Re-signed, this frame would be refused for its MAC, not tested for its value.
            raise ValueError(_keys_mismatch(can_id, rule.keys, self._fv.get(can_id, 0)))
        vals = dict(msg.decode(data, decode_choices=False, scaling=True))
        vals[rule.signal] = rule.value
        new = bytearray(msg.encode(vals, strict=False, scaling=True))
        if e2e.is_protected(msg) and rule.recompute:
            new = bytearray(e2e.protect(can_id, new, e2e.counter_of(data)))
            if keys is not None and can_id in self._fv:
                # A faulty sender that holds the key (the rule's keys): the MAC is recomputed over the
                # new payload under the frame's own freshness value.
                fv = self._fv[can_id]
                new = bytearray(self._secoc.with_authenticator(
                    can_id, bytes(new), fv, self._secoc.mac(keys[can_id], can_id, bytes(new), fv)))
        return bytes(new)

    def _failed(self, rule: Rule, can_id: int, why: str) -> None:
        """A matching frame the rule could not act on: counted (``failed``), said once."""
        rule.failed += 1
        if rule.failed == 1:
            rule.why = why
            print(f"gateway: rule {rule.id} ({rule.kind}) on {can_id:#x}: {why}; the frame is forwarded as it "
                  "came (further ones counted in the rule's 'failed')", file=sys.stderr)

    def handle(self, side: str, ts: float, can_id: int, data: bytes, payload, make) -> None:
        """One frame from ``side``: apply the rules, forward (now or later)."""
        if not self.route_all and can_id in self._owned[other(side)]:
            self.not_routed[side] += 1
            return
        now = time.monotonic()
        if can_id in SECOC_COMMANDS:
            self._track_freshness(can_id, data, now)
        delay = 0.0
        out = data
        changed = False
        for r in self.rules:
            if not r.matches(side, can_id, now):
                continue
            r.matched += 1
            n = r.seen[can_id] = r.seen.get(can_id, 0) + 1
            if (n - 1) % r.every:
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
                    out = self._rewrite(r, can_id, out, data)
                except Exception as e:  # noqa: BLE001 - a frame that cannot be rewritten is forwarded as is
                    self._failed(r, can_id, f"cannot rewrite: {e}")
                    continue
                changed = True
                r.acted += 1
                self._event(r, side, ts, can_id, data, out)
        dest = other(side)
        item = make(out) if changed else payload
        key = (dest, can_id)
        release = max(now + delay, self._last_release.get(key, 0.0))
        if release <= now and not self._queued.get(key):
            self._send(dest, item)
            self.forwarded[side] += 1
        else:
            self._last_release[key] = release
            self._queued[key] = self._queued.get(key, 0) + 1
            self._seq += 1
            heapq.heappush(self._pending, (release, self._seq, dest, item, side, key))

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
            _, _, dest, item, side, key = heapq.heappop(self._pending)
            self._send(dest, item)
            self.forwarded[side] += 1
            self._queued[key] -= 1
            if not self._queued[key]:  # nothing of this ID held: the next one goes at once
                del self._queued[key], self._last_release[key]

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

    def clear(self, rule_id=None) -> list[int]:
        """Ends rule ``rule_id`` (every rule: None) now; returns the ids of those that were still in force or
        still to come. Frames a delay already holds are still released at their time."""
        if rule_id is not None and (isinstance(rule_id, bool) or not isinstance(rule_id, int)):
            raise ValueError(f"rule {rule_id!r}: a rule's id, a whole number")
        chosen = [r for r in self.rules if rule_id is None or r.id == rule_id]
        if rule_id is not None and not chosen:
            raise ValueError(f"no rule {rule_id} (rules: {', '.join(str(r.id) for r in self.rules) or 'none'})")
        now = time.monotonic()
        ended = [r.id for r in chosen if r.until > now]
        for r in chosen:
            r.until = min(r.until, now)
            self._rule_keys.pop(r.id, None)
        return ended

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
                    reply = {"ok": True, "cleared": self.clear(req.get("rule"))}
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


def _import_secoc():
    """(the secoc module, None) or (None, why not): ``cryptography`` is only needed to re-sign a rewrite."""
    try:
        from . import secoc

        return secoc, ""
    except ImportError as e:
        return None, str(e)


def _reconstruct(last: int, truncated: int) -> int:
    """The FV with these low bits next above ``last`` (``dbc/src/secoc/freshness.rs``: reconstruct)."""
    c = (last & ~0xFF) | truncated
    return c + 256 if c <= last else c


def _keys_mismatch(can_id: int, source: str, fv: int) -> str:
    return (f"the {can_id:#05x} frames' SecOC MAC does not verify under {source} (freshness value {fv}): the nodes "
            "use other keys (give range.py theirs: --secoc-keys FILE or $EVSIL_SECOC_KEYS), or the gateway started "
            "after them and lost count of the freshness value; re-signed, the frames would be refused for their "
            "MAC, not for their value")


def _check_rewrite(msg, signal: str, value: float, recompute: bool = True) -> None:
    """Refuses a rewrite that could never act: a signal the message does not have, one the gateway sets
    again after the rewrite, or a value its raw bits cannot hold (outside the DBC's range is the point of
    the fault; outside the bits is no fault at all)."""
    if msg.frame_id == SECOC_STATUS:
        raise ValueError(f"{msg.name}: refused: it is authenticated by the VCU_StatusAuth frame sent after it, which "
                         "the gateway does not re-sign, so every rewritten frame would be a SecOC rejection at the "
                         "plant (its MAC), never a range check; rewrite VCU_MotorCmd or VCU_BrakeCmd (re-signed), "
                         "or forge a status with spoof.py")
    sig = signal_of(msg, signal)
    if recompute:
        overwritten = {f"{msg.name}_CRC": "the E2E CRC is recomputed after the rewrite (to break it: corrupt.py)",
                       f"{msg.name}_Counter": "the real frame's E2E counter is kept (a wrong counter: spoof.py, "
                                              "replay.py)"}
        if msg.frame_id in SECOC_COMMANDS:
            why = "the SecOC authenticator is recomputed after the rewrite (a forged MAC: spoof.py)"
            overwritten.update({f"{msg.name}_Freshness": why, f"{msg.name}_Mac": why})
        if signal in overwritten and e2e.is_protected(msg):
            raise ValueError(f"{signal}: refused: {overwritten[signal]}, so the value would never reach the bus")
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
        """A rewrite rule; an authenticated command is re-signed with ``secoc_keys`` (a key file; None: the
        INSECURE default keys; default: this process's ``$EVSIL_SECOC_KEYS``), checked against the frames."""
        kw.setdefault("secoc_keys", client_keys())
        return self.fault("rewrite", source=source, ids=[message], signal=signal, value=value, duration=duration,
                          **kw)

    def stats(self) -> dict:
        return self.request({"cmd": "stats"})

    def rule(self, rule_id: int) -> dict:
        for r in self.stats()["rules"]:
            if r["id"] == rule_id:
                return r
        raise KeyError(f"no rule {rule_id}")

    def clear(self, rule: int | None = None) -> list[int]:
        """Ends rule ``rule`` (default: every rule) now; returns the ids of those still in force or to come."""
        req = {"cmd": "clear"} if rule is None else {"cmd": "clear", "rule": rule}
        return self.request(req).get("cleared", [])

    def flush(self) -> None:
        self.request({"cmd": "flush"})

    def ping(self) -> dict:
        return self.request({"cmd": "ping"})


def client_keys(path: str | None = None) -> str | None:
    """The key file a client names in a rewrite rule: ``path``, else its own ``$EVSIL_SECOC_KEYS``, as an
    absolute path (the gateway runs elsewhere); None (the INSECURE default keys) when neither is set."""
    path = path or os.environ.get("EVSIL_SECOC_KEYS")
    return os.path.abspath(path) if path else None


def setup_error(e: Exception) -> str:
    """A :class:`~evsil_harness.paths.HarnessError` as one line that says what to do."""
    msg = " ".join(str(e).split())
    if msg.startswith(f"{paths.ENV_ROOT} is "):
        msg += f": set {paths.ENV_ROOT} to an evsil checkout (the folder that holds dbc/evsil.dbc), or unset it"
    return msg


def load_dbc(path: str | None = None):
    """The DBC (``path``, else the checkout's dbc/evsil.dbc) as cantools loads it, or a one-line message
    saying why it cannot be loaded and what to do (a set-up error, not a traceback)."""
    import cantools

    given = path
    try:
        path = path or str(paths.dbc_path())
    except paths.HarnessError as e:
        return setup_error(e)
    try:
        return cantools.database.load_file(path)
    except OSError as e:
        why = e.strerror or e
    except Exception as e:  # noqa: BLE001 - cantools' parse errors have no common base; none may be a traceback
        why = " ".join(str(e).split())
    if given:
        return f"--dbc {given}: cannot load it as a DBC ({why}): give the network's DBC file (default: the " \
               "checkout's dbc/evsil.dbc)"
    return f"the checkout's DBC {path}: cannot load it ({why}): restore it (git checkout -- dbc/evsil.dbc)"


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
    ap.add_argument("--secoc-keys", metavar="FILE",
                    help="SecOC keys for a rewrite rule that names none (default: $EVSIL_SECOC_KEYS, else the "
                         "INSECURE default keys; range.py always names its own)")
    args = ap.parse_args(argv)
    db = load_dbc(args.dbc)
    if isinstance(db, str):
        print(f"gateway: {db}", file=sys.stderr)
        return 2
    try:
        gw = Gateway(args.vcu_bus, args.plant_bus, args.control, args.events, db, route_all=args.route_all,
                     secoc_keys=args.secoc_keys)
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
    if gw.keys_error:
        # Not fatal: only a rewrite of an authenticated command that names no keys needs them (refused then).
        print(f"gateway: warning: {gw.keys_error}", file=sys.stderr, flush=True)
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
