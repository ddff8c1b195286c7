"""Bring your own controller, in Python: a node for the evsil bench whose user writes only ``tick``.

    from evsil_harness.client import LockstepNode

    class Vcu(LockstepNode):
        def tick(self, now, frames):            # now: scenario time, s; frames: the plant's can.Messages
            esc = self.latest("ESC_State")       # decoded signals of the last valid one, or None
            return [*self.message("VCU_MotorCmd", {"MotorMode": "DRIVE", "MotorTorqueReq": 20.0}), ...]

    sys.exit(Vcu.from_args().run())              # lockstep or real time, as evsil run says; its status

``evsil run SCENARIO --vcu ".venv/bin/python my_vcu.py"`` starts it with the run in ``EVSIL_*``
variables and the node arguments (``--bus --mode --session --scenario --report``), which
:meth:`LockstepNode.from_args` reads. At the end :meth:`LockstepNode.run` writes a node report
(the JSON evsil's own nodes write: docs/report.md) to ``--report FILE`` / ``EVSIL_REPORT``, so
``evsil run`` and the harness (``Bench.check_health``) can check its frame counts. The protocol (docs/protocol.md) is done here: the start-up
announcement, waiting for each ``SIL_Tick`` and the frames it announces, ``SIL_TickAck``, the end.
:meth:`LockstepNode.message` fills the E2E counter and CRC and, on a network with SecOC
(``VCU_StatusAuth`` in the DBC), the freshness and the AES-128-CMAC authenticator with the
documented insecure default keys (``secoc=False`` or ``EVSIL_SECOC=0`` turns it off);
``VCU_StatusAuth`` is appended after ``VCU_Status`` by itself.

python-can's UDP bus joins a multicast group: run it inside ``scripts/netns-run`` (``evsil run``
there starts it there too).
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import math
import os
import signal
import sys
import time

import can

from . import e2e
from .signals import choice_names, signal_of

#: The messages SecOC protects (sender VCU): VCU_MotorCmd, VCU_BrakeCmd, VCU_Status.
SECURED = (0x0A0, 0x0A1, 0x0A2)
STATUS_AUTH_ID = 0x0A3
SIL_TICK_ID, SIL_TICK_ACK_ID = 0x700, 0x701
HELLO = 0xFFFFFFFF
HELLO_PERIOD_S = 0.05
MISSING_GRACE_S = 0.25
TICK_S = 0.01
#: The protocol's frames (SIL_Tick, SIL_TickAck, SIL_RecorderAck): (length, byte of the session).
PROTOCOL = {SIL_TICK_ID: (8, 6), SIL_TICK_ACK_ID: (8, 6), 0x702: (6, 4)}
#: Frames read per real-time period at most (a flood must not starve the ticks).
RT_DRAIN_MAX = 4096
#: Plant frames a lockstep node keeps waiting at most (more: the oldest go, counted as rx_overflow).
MAX_PENDING = 256


# -- the bus ----------------------------------------------------------------------------------------
def bus_to_open(url: str) -> str:
    """The URL this client opens for evsil's bus URL ``url``.

    evsil writes ``udp:GROUP:PORT@ADDR`` (dbc/bus/src/url.rs) for a bus on the interface with the address
    ``ADDR``. This client runs on loopback only (TTL 0): a loopback ``ADDR`` (127.0.0.0/8) is the bus it
    opens anyway, without the suffix; another interface's is a ValueError saying so."""
    if not url.startswith(("udp:", "udp+batch:")) or "@" not in url:
        return url
    scheme, _, rest = url.partition(":")
    rest, _, iface = rest.partition("@")
    try:
        addr = ipaddress.IPv4Address(iface)
    except ValueError:
        raise ValueError(f"{url}: {iface!r} after '@' must be the IPv4 address of an interface, "
                         "e.g. 127.0.0.1") from None
    if not addr.is_loopback:
        raise ValueError(f"{url}: this client runs on loopback only (TTL 0, nothing leaves the host), not on the "
                         f"interface of {addr}; run the bench on udp:GROUP:PORT or udp:GROUP:PORT@127.0.0.1")
    group, _, port = rest.partition(":")
    from .udpbus import DEFAULT_GROUP

    return f"{scheme}:{group or DEFAULT_GROUP}" + (f":{port}" if port else "")


#: Datagrams skipped (own echoes, undecodable) that a receive reads through at most once its timeout has
#: passed: a burst already queued is still read with timeout 0, a flood cannot hold it.
RECV_SKIP_BURST = 256

_UDP_BUS_CLASS = None


def _udp_bus_class():
    """:class:`evsil_harness.udpbus.EvsilUdpBus` with ``recv_from(timeout) -> (message, sender)``.

    It says who sent each message (the UDP source address: the lockstep gate fixes the plant's, as evsil's
    own gate does) and returns once ``timeout`` has passed whatever keeps arriving (the harness's
    ``EvsilUdpBus.recv`` reads through any number of undecodable datagrams before it looks at the clock). Made on first use: the
    harness's UDP bus needs python-can's msgpack only when a bus is opened."""
    global _UDP_BUS_CLASS
    if _UDP_BUS_CLASS is not None:
        return _UDP_BUS_CLASS
    import select
    import socket

    from can.interfaces.udp_multicast.utils import unpack_message

    from . import udpbus

    class ClientUdpBus(udpbus.EvsilUdpBus):
        def recv_from(self, timeout: float):
            end = time.monotonic() + max(timeout, 0.0)
            skipped = 0
            while True:
                try:
                    data, anc, _flags, addr = self._rx.recvmsg(udpbus._MAX_DATAGRAM, self._cmsg)
                except (BlockingIOError, InterruptedError):
                    left = end - time.monotonic()
                    if left <= 0:
                        return None, None
                    try:
                        select.select([self._rx], [], [], left)
                    except InterruptedError:
                        pass
                    continue
                if addr == self._own:
                    self.own_echoes += 1
                else:
                    ts = None
                    for level, kind, payload in anc:
                        if (level == socket.SOL_SOCKET and kind == udpbus.SO_TIMESTAMPNS
                                and len(payload) >= udpbus._TIMESPEC.size):
                            sec, nsec = udpbus._TIMESPEC.unpack_from(payload)
                            ts = sec + nsec * 1e-9
                    try:
                        msg = unpack_message(data, replace={"timestamp": ts if ts is not None else time.time(),
                                                            "channel": self._channel}, check=False)
                    except Exception:  # noqa: BLE001 - anything undecodable on the wire is counted, not raised
                        self.malformed += 1
                    else:
                        return msg, addr
                skipped += 1
                if skipped >= RECV_SKIP_BURST and time.monotonic() >= end:
                    return None, None

    _UDP_BUS_CLASS = ClientUdpBus
    return ClientUdpBus


def open_client_bus(url: str):
    """The bus a :class:`LockstepNode` runs on: :func:`evsil_harness.udpbus.open_bus`'s, but on UDP one that
    names each message's sender and keeps to its timeouts (see :func:`_udp_bus_class`)."""
    from .udpbus import open_bus, parse_url

    url = bus_to_open(url)
    u = parse_url(url)
    if u.kind != "udp":
        return open_bus(url)
    return _udp_bus_class()(u.group, u.port)


# -- dying with the launcher -----------------------------------------------------------------------
PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _parent_of(pid: int) -> int | None:
    """The parent of ``pid`` from /proc (Linux), or None."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read()
        return int(stat[stat.rindex(b")") + 1:].split()[1])  # "pid (comm) state ppid ...", comm may hold ")"
    except (OSError, ValueError, IndexError):
        return None


def die_with_launcher(log=None) -> str | None:
    """Ties this process to the ``evsil run`` in ``EVSIL_LAUNCHER_PID`` (evsil sets it for the programs it
    starts): the kernel sends SIGTERM when that parent goes, even SIGKILLed (Linux ``PR_SET_PDEATHSIG``, by
    ctypes), so a real-time controller does not go on commanding the bus. Returns None, or why the process
    must stop at once: the launcher is already gone (the parent is another process, not descending from
    it). Started through a wrapper (a script, ``sh -c`` without ``exec``: the launcher is further up), it
    says on ``log`` that the process dies with the wrapper instead. Unset: nothing is done. :meth:`run`
    calls it."""
    say = log or (lambda m: print(m, file=sys.stderr, flush=True))
    raw = os.environ.get("EVSIL_LAUNCHER_PID")
    if not raw:
        return None
    try:
        launcher = int(raw.strip())
    except ValueError:
        launcher = 0
    if launcher <= 1:
        say(f"EVSIL_LAUNCHER_PID={raw!r} is not a process id: not tied to a launcher")
        return None
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            if libc.prctl(PR_SET_PDEATHSIG, ctypes.c_ulong(signal.SIGTERM), ctypes.c_ulong(0), ctypes.c_ulong(0),
                          ctypes.c_ulong(0)) != 0:
                say(f"cannot ask to die with the launcher (PR_SET_PDEATHSIG): {os.strerror(ctypes.get_errno())}")
        except (OSError, AttributeError) as e:
            say(f"cannot ask to die with the launcher (PR_SET_PDEATHSIG): {e}")
    # Checked after the request: a launcher that dies from here on sends the signal.
    parent = os.getppid()
    if parent == launcher:
        return None
    pid, depth = parent, 0
    while pid is not None and pid > 1 and depth < 64:
        if pid == launcher:
            say(f"started by evsil run (pid {launcher}) through pid {parent}, not by it directly: this program "
                f"dies with pid {parent}, not with evsil run; start it with exec (sh -c 'exec my-vcu' sh)")
            return None
        pid, depth = _parent_of(pid), depth + 1
    return f"the launcher (pid {launcher}) is gone (parent now pid {parent}): stopping"


# -- SecOC -----------------------------------------------------------------------------------------
class SecocSender:
    """Freshness values (64-bit, first frame 1) and authenticators of the VCU's secured messages.

    Keys and MACs are :mod:`evsil_harness.secoc`'s (docs/secoc.md): ``keys`` by CAN ID, else the
    file in ``$EVSIL_SECOC_KEYS``, else the documented INSECURE test keys. The ``cryptography``
    package is imported only when SecOC is used."""

    def __init__(self, keys: dict[int, bytes] | None = None):
        from . import secoc

        self._mac = secoc.mac
        self.keys = secoc.load_keys() if keys is None else {**secoc.default_keys(), **keys}
        self.fv = {i: 0 for i in SECURED}

    def __repr__(self) -> str:
        return f"SecocSender(fv={self.fv}, keys=<redacted>)"

    def authenticator(self, can_id: int, authentic: bytes) -> bytes:
        """Bytes 4..7 (truncated freshness, MAC[0..3]) for the next frame of ``can_id`` with payload ``authentic``."""
        self.fv[can_id] += 1
        fv = self.fv[can_id]
        return bytes([fv & 0xFF]) + self._mac(self.keys[can_id], can_id, authentic, fv)


# -- the node --------------------------------------------------------------------------------------
def _env(name: str, default: str) -> str:
    v = os.environ.get(name)
    return v if v else default


class LockstepNode:
    """A bench node (the VCU by default): subclass it and write :meth:`tick`."""

    #: The DBC transmitter names this node plays; frames of the other side are handed to tick.
    side = "vcu"

    def __init__(self, bus: str | None = None, mode: str | None = None, session: int | None = None,
                 secoc: bool | None = None, db=None, peer_timeout_s: float = 10.0,
                 start_timeout_s: float = 30.0, log=None, report: str | None = None):
        from .bench import load_db

        self.bus_url = bus or _env("EVSIL_BUS", "udp")
        self.mode = mode or _env("EVSIL_MODE", "lockstep")
        if self.mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode {self.mode!r}: lockstep or realtime")
        self.session = int(_env("EVSIL_SESSION", "0"), 16) if session is None else session
        self.db = db if db is not None else load_db()
        has_auth = any(m.frame_id == STATUS_AUTH_ID for m in self.db.messages)
        if secoc is None:
            env = os.environ.get("EVSIL_SECOC")
            secoc = has_auth if env is None else env != "0"
        if secoc and not has_auth:
            raise ValueError("SecOC asked for, but this DBC has no VCU_StatusAuth (a network without SecOC): "
                             "use secoc=False")
        self.secoc = SecocSender() if secoc else None
        self.peer_timeout_s = peer_timeout_s
        self.start_timeout_s = start_timeout_s
        #: Where run() writes the node report at the end (``--report`` / ``EVSIL_REPORT``; None: nowhere).
        self.report_path = report if report is not None else (os.environ.get("EVSIL_REPORT") or None)
        self.log = log or (lambda msg: print(f"{type(self).__name__}: {msg}", file=sys.stderr, flush=True))
        self._counters: dict[int, int] = {}
        self._latest: dict[str, dict] = {}
        self._plant_ids = {m.frame_id for m in self.db.messages
                           if set(m.senders) & ({"MCU", "BMS", "ESC"} if self.side == "vcu" else {"VCU"})}
        self._plant_ids.discard(SIL_TICK_ID)
        self.ticks = 0
        self.sim_time_s = 0.0
        self.e2e_rejected = 0
        # The node report's counts (docs/byoc/python.md).
        self.frames_sent = 0          # every frame sent: start-up announcements, acks, the ticks' frames
        self.hello_sent = 0           # of them, the lockstep start-up announcements
        self.send_errors = 0
        self.frames_received = 0
        self.foreign_frames = 0       # protocol frames of another session, or that do not decode
        self.stray_markers = 0        # this session's SIL_Tick out of sequence
        self.stale_frames = 0         # lockstep: plant frames beyond the newest TickFrames at a marker, dropped
        self.rx_overflow = 0          # lockstep: plant frames dropped because MAX_PENDING were waiting
        self.rx_ignored = 0           # frames not from the other side, dropped
        self.lockstep_missing_frames = 0
        self.deadline_misses = 0      # real time: periods skipped
        self.overruns = 0             # real time: ticks (with their sends) of 10 ms or more
        self.exit_reason = ""
        self._lateness_us: list[float] = []
        self._work_us: list[float] = []
        self._stop = False
        self._sender = None           # the sender of the message _recv returned last, where the bus names it

    # -- what the user writes ------------------------------------------------------------------------
    def tick(self, now: float, frames: list[can.Message]) -> list[can.Message]:
        """One tick at scenario time ``now`` (s) with the other side's frames of it; returns this side's frames."""
        raise NotImplementedError("write tick(now, frames) -> frames")

    # -- helpers for tick ----------------------------------------------------------------------------
    def decode(self, msg: can.Message) -> tuple[str, dict] | None:
        """(name, signals) of a frame with a valid E2E CRC (E2E-protected messages), else None (counted)."""
        try:
            m = self.db.get_message_by_frame_id(msg.arbitration_id)
        except KeyError:
            return None
        if any(s.name.endswith("_CRC") for s in m.signals) and not e2e.crc_ok(msg.arbitration_id, msg.data):
            self.e2e_rejected += 1
            return None
        try:
            return m.name, m.decode(bytes(msg.data), decode_choices=False)
        except Exception:  # noqa: BLE001 - a frame that does not decode is bad input: counted, skipped
            self.e2e_rejected += 1
            return None

    def update(self, frames: list[can.Message]) -> None:
        """Decodes ``frames`` into :meth:`latest` (called before :meth:`tick`)."""
        for f in frames:
            d = self.decode(f)
            if d is not None:
                self._latest[d[0]] = d[1]

    def latest(self, name: str) -> dict | None:
        """The signals of the last valid frame of ``name`` received, or None."""
        return self._latest.get(name)

    def message(self, name: str, signals: dict) -> list[can.Message]:
        """The frame(s) of ``name``: E2E counter and CRC, SecOC authenticator where the network has one.
        A list, because VCU_Status is followed by its VCU_StatusAuth.

        Signals not given are 0. A number outside the DBC's range is saturated to it, as the C client does
        (the plant still judges the value); a signal the message does not have, or a choice name it does
        not know, is a ValueError naming it: a misspelt signal must not go out as 0."""
        m = self.db.get_message_by_name(name)
        values = {s.name: 0 for s in m.signals}
        for k, v in signals.items():
            sig = signal_of(m, k)
            if isinstance(v, str):
                if v not in choice_names(sig):
                    raise ValueError(f"{name}.{k} = {v!r}: not one of its values "
                                     f"({', '.join(choice_names(sig)) or 'none'})")
            elif sig.minimum is not None and sig.maximum is not None:
                v = min(max(float(v), sig.minimum), sig.maximum) if v == v else 0.0
            values[k] = v
        data = bytearray(m.encode(values, strict=False))
        cid = m.frame_id
        has_e2e = len(data) >= 2 and any(s.name.endswith("_Counter") for s in m.signals)
        if has_e2e:
            c = self._counters.get(cid, 0)
            self._counters[cid] = (c + 1) % e2e.COUNTER_MODULO
            data[1] = (data[1] & 0xF0) | c
        out = []
        if self.secoc is not None and cid in SECURED and cid != 0x0A2:
            data[4:8] = self.secoc.authenticator(cid, bytes(data))
        if has_e2e:
            data[0] = e2e.crc(cid, data)
        out.append(can.Message(arbitration_id=cid, data=bytes(data), is_extended_id=False))
        if self.secoc is not None and cid == 0x0A2:
            a = bytearray(8)
            c = self._counters.get(STATUS_AUTH_ID, 0)
            self._counters[STATUS_AUTH_ID] = (c + 1) % e2e.COUNTER_MODULO
            a[1] = c
            a[4:8] = self.secoc.authenticator(0x0A2, bytes(data))
            a[0] = e2e.crc(STATUS_AUTH_ID, a)
            out.append(can.Message(arbitration_id=STATUS_AUTH_ID, data=bytes(a), is_extended_id=False))
        return out

    # -- running -------------------------------------------------------------------------------------
    @classmethod
    def from_args(cls, argv: list[str] | None = None, **kw) -> "LockstepNode":
        """Built from the node arguments evsil run passes (unknown ones ignored) and the EVSIL_* variables."""
        p = argparse.ArgumentParser(add_help=False)
        p.add_argument("--bus")
        p.add_argument("--mode")
        p.add_argument("--realtime", action="store_true")
        p.add_argument("--session")
        p.add_argument("--report")
        p.add_argument("--no-secoc", action="store_true")
        a, _ = p.parse_known_args(argv)
        mode = "realtime" if a.realtime else a.mode
        if a.report:
            kw["report"] = a.report
        return cls(bus=a.bus, mode=mode, session=int(a.session, 16) if a.session else None,
                   secoc=False if a.no_secoc else kw.pop("secoc", None), **kw)

    def _on_signal(self, *_):
        self._stop = True

    def run(self) -> int:
        """Runs until the scenario's end (lockstep: the plant's last tick), SIGTERM or SIGINT; returns an exit status.

        Status 0 at the scenario's end or on a signal (the SIGTERM :func:`die_with_launcher` asks for when
        ``evsil run`` dies too), 1 when the plant falls silent or never starts, 2 for a bus URL this client
        does not open or when the ``evsil run`` that started it is already gone (said on stderr). At every way out after the bus is open (an
        exception in :meth:`tick` too) it prints its counts on stderr and writes the node report to
        :attr:`report_path` if set."""
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)
        gone = die_with_launcher(self.log)
        if gone:
            self.exit_reason = gone
            self.log(gone)
            self._finish()
            return 2
        try:
            bus = open_client_bus(self.bus_url)
        except ValueError as e:  # a URL that is no bus this client opens: said, status 2 (usage)
            self.exit_reason = f"bus {e}"
            self.log(self.exit_reason)
            return 2
        self.log(f"{self.mode} on {self.bus_url}, session {self.session:04x}, "
                 f"SecOC {'on' if self.secoc else 'off'}")
        try:
            return self._lockstep(bus) if self.mode == "lockstep" else self._realtime(bus)
        except BaseException as e:
            if not self.exit_reason or self.exit_reason in ("signal", "signal before the first tick"):
                self.exit_reason = (f"exit {e.code if e.code is not None else 0}" if isinstance(e, SystemExit)
                                    else f"{type(e).__name__}: {e}")
            raise
        finally:
            bus.shutdown()
            self._finish()

    # -- the node report -----------------------------------------------------------------------------
    def report(self) -> dict:
        """The node report: the fields of evsil's own nodes (node/src/report.rs, docs/report.md) this client has."""
        return {
            "node": self.side, "client": "evsil_harness.client (Python)", "mode": self.mode, "bus": self.bus_url,
            "ticks": self.ticks, "sim_time_s": round(self.sim_time_s, 2),
            "frames_sent": self.frames_sent, "frames_received": self.frames_received,
            "send_errors": self.send_errors, "deadline_misses": self.deadline_misses,
            "lockstep_missing_frames": self.lockstep_missing_frames, "foreign_frames": self.foreign_frames,
            "stray_markers": self.stray_markers, "peer_reordered": 0, "e2e_rejected": self.e2e_rejected,
            "tick_lateness_us": _percentiles(self._lateness_us), "tick_work_us": _percentiles(self._work_us),
            "rt": None,
            "counters": {"e2e_rejected": self.e2e_rejected, "hello_sent": self.hello_sent,
                         "overruns": self.overruns, "rx_ignored": self.rx_ignored, "rx_overflow": self.rx_overflow,
                         "stale_frames": self.stale_frames},
            "bus_stats": {"received": self.frames_received, "sent": self.frames_sent,
                          "send_errors": self.send_errors},
            "peak_rss_kb": _peak_rss_kb(),
            "exit_reason": self.exit_reason,
        }

    def _finish(self) -> None:
        self.log(f"{self.ticks} ticks ({self.sim_time_s:.2f} s), {self.frames_sent} frames sent "
                 f"({self.hello_sent} of them start-up announcements), {self.frames_received} received, "
                 f"{self.e2e_rejected} rejected by E2E, {self.deadline_misses} deadline misses, "
                 f"{self.overruns} overruns ({self.exit_reason})")
        if self.foreign_frames or self.stale_frames or self.rx_overflow:
            self.log(f"dropped {self.foreign_frames} foreign frames (another sender's, or of another session), "
                     f"{self.stale_frames} stale plant frames (beyond a tick's TickFrames) and {self.rx_overflow} "
                     "for want of room")
        if self.report_path:
            try:
                with open(self.report_path, "w") as f:
                    json.dump(self.report(), f, indent=2)
                    f.write("\n")
            except OSError as e:
                self.log(f"cannot write the report {self.report_path}: {e}")

    # -- the bus ---------------------------------------------------------------------------------------
    def _send(self, bus, msg: can.Message) -> bool:
        try:
            bus.send(msg)
        except (can.CanError, OSError) as e:
            if self.send_errors == 0:
                self.log(f"cannot send 0x{msg.arbitration_id:03X}: {e} (counted in send_errors)")
            self.send_errors += 1
            return False
        self.frames_sent += 1
        return True

    def _recv(self, bus, timeout: float) -> can.Message | None:
        """One message within ``timeout`` s, or None; on a bus that names senders (``recv_from``: the UDP bus
        of :func:`open_client_bus`) its sender is in ``self._sender`` (else None)."""
        recv_from = getattr(bus, "recv_from", None)
        if recv_from is not None:
            msg, self._sender = recv_from(timeout)
        else:
            msg, self._sender = bus.recv(timeout), None
        if msg is not None:
            self.frames_received += 1
        return msg

    def _foreign(self, msg: can.Message) -> bool:
        """A protocol frame of another session, or one that does not decode."""
        p = PROTOCOL.get(msg.arbitration_id)
        if p is None:
            return False
        n, at = p
        d = bytes(msg.data)
        return msg.is_extended_id or len(d) != n or int.from_bytes(d[at:at + 2], "little") != self.session

    def _tick_marker(self, msg: can.Message):
        if msg.arbitration_id != SIL_TICK_ID or msg.is_extended_id or len(msg.data) != 8:
            return None
        d = bytes(msg.data)
        index = int.from_bytes(d[0:4], "little")
        session = int.from_bytes(d[6:8], "little")
        if session != self.session:
            return None
        return index, d[4], bool(d[5] & 0x02)

    def _ack(self, index: int, frames: int) -> can.Message:
        d = index.to_bytes(4, "little") + bytes([frames, 0]) + self.session.to_bytes(2, "little")
        return can.Message(arbitration_id=SIL_TICK_ACK_ID, data=d, is_extended_id=False)

    def _run_tick(self, index: int, frames: list[can.Message]) -> list[can.Message]:
        self.update(frames)
        out = list(self.tick(index * TICK_S, frames) or [])
        self.ticks += 1
        self.sim_time_s = index * TICK_S
        return out

    def _lockstep(self, bus) -> int:
        # The plant's frames waiting for their tick, with their senders (None where the bus names none).
        pending: list[tuple[can.Message, object]] = []
        # The plant's sender address, fixed by its first SIL_Tick this node accepts (docs/protocol.md, Sender
        # address): from then on the plant's IDs from anyone else are foreign. None: not yet, or not named.
        plant = None
        stale_told = False
        expect, started = 0, False
        marker = None
        marker_at = 0.0
        # The peer timeout counts from the plant's last accepted marker of this session (or our last
        # ack), never from other traffic: another bench's frames must not keep this node waiting.
        t0 = last_heard = time.monotonic()
        next_hello = 0.0
        while not self._stop:
            now = time.monotonic()
            if not started and now >= next_hello:
                if now - t0 > self.start_timeout_s:
                    self.exit_reason = (f"no SIL_Tick 0 of session {self.session:04x} "
                                        f"within {self.start_timeout_s:.0f} s")
                    self.log(self.exit_reason)
                    return 1
                self.hello_sent += self._send(bus, self._ack(HELLO, 0))
                next_hello = now + HELLO_PERIOD_S
            if marker is not None and (len(pending) >= marker[1] or now - marker_at > MISSING_GRACE_S):
                index, n, end = marker
                frames = [m for m, _ in pending[:n]]
                del pending[:n]
                if len(frames) < n:
                    self.log(f"tick {index}: {len(frames)} of {n} announced frames arrived")
                    self.lockstep_missing_frames += n - len(frames)
                w0 = time.monotonic()
                out = self._run_tick(index, frames)
                for f in out:
                    self._send(bus, f)
                self._send(bus, self._ack(index, len(out)))
                last_heard = time.monotonic()
                self._work_us.append((last_heard - w0) * 1e6)
                if end:
                    self.exit_reason = "scenario end"
                    return 0
                expect, marker = index + 1, None
                continue
            msg = self._recv(bus, 0.01 if not started else (0.005 if marker else 0.1))
            # Checked whatever arrived (or nothing): see last_heard.
            if started and time.monotonic() - last_heard > self.peer_timeout_s:
                self.exit_reason = f"the plant was silent for {self.peer_timeout_s:.0f} s (waiting for tick {expect})"
                self.log(self.exit_reason)
                return 1
            if msg is None:
                continue
            sender, cid = self._sender, msg.arbitration_id
            plant_side = not msg.is_extended_id and (cid == SIL_TICK_ID or cid in self._plant_ids)
            if plant is not None and sender is not None and sender != plant and plant_side:
                # The plant's IDs (or its marker) from another sender: another bench, a spoofer, a replay. (The
                # recorder's SIL_RecorderAck and IDs this node does not read are ignored below.)
                self.foreign_frames += 1
                continue
            if cid == SIL_TICK_ID and not self._foreign(msg):
                m = self._tick_marker(msg)
                if m is None or m[0] != expect or marker is not None:
                    self.stray_markers += 1
                    continue
                if plant is None and sender is not None:
                    # The plant is who sent this marker; what other senders put in the queue before is foreign.
                    plant = sender
                    kept = [(f, s) for f, s in pending if s is None or s == plant]
                    self.foreign_frames += len(pending) - len(kept)
                    pending = kept
                extra = len(pending) - m[1]
                if extra > 0:
                    # The tick's frames are the newest TickFrames (before its marker, or just after); older ones
                    # are not this tick's: a late frame of an earlier tick, or another sender's on the plant's
                    # IDs where the bus names none. Taken, they would shift every later tick's input.
                    if started and not stale_told:
                        self.log(f"tick {m[0]}: {extra} plant frames more than its SIL_Tick announced were "
                                 "waiting: the oldest (late, or another sender's on the plant's IDs) are dropped "
                                 "(stale_frames in the report; said once)")
                        stale_told = True
                    del pending[:extra]
                    self.stale_frames += extra
                started, marker = True, m
                marker_at = last_heard = time.monotonic()
            elif self._foreign(msg):
                self.foreign_frames += 1
            elif cid in self._plant_ids and not msg.is_extended_id:
                pending.append((msg, sender))
                if len(pending) > MAX_PENDING:
                    del pending[0]
                    self.rx_overflow += 1
            else:
                self.rx_ignored += 1
        self.exit_reason = "signal" if started else "signal before the first tick"
        return 0

    def _realtime(self, bus) -> int:
        pending: list[can.Message] = []
        index, end = 0, False
        next_t = time.monotonic()
        warned = False
        self.exit_reason = "signal"
        while not self._stop:
            next_t += TICK_S
            # What is queued now, without waiting (a tick that ran late still gets the plant's latest
            # frames), then what arrives until the tick instant.
            got = 0
            while got < RT_DRAIN_MAX and not self._stop:
                left = next_t - time.monotonic()
                msg = self._recv(bus, max(left, 0.0))
                if msg is None:
                    if left <= 0:
                        break
                    continue
                got += 1
                if msg.arbitration_id == SIL_TICK_ID and not self._foreign(msg):
                    m = self._tick_marker(msg)
                    index, end = m[0], end or m[2]
                elif self._foreign(msg):
                    self.foreign_frames += 1
                elif msg.arbitration_id in self._plant_ids and not msg.is_extended_id:
                    pending.append(msg)
                else:
                    self.rx_ignored += 1
            if self._stop:
                break
            wait = next_t - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            woke = time.monotonic()
            late = woke - next_t
            self._lateness_us.append(max(late, 0.0) * 1e6)
            if late >= TICK_S:
                # A whole period or more late (a long tick, a stall): the periods in between are
                # skipped and the grid starts again from now, rather than bursting to catch up.
                self.deadline_misses += int(late / TICK_S)
                next_t = woke
            for f in self._run_tick(index, pending):
                self._send(bus, f)
            took = time.monotonic() - woke
            self._work_us.append(took * 1e6)
            if took >= TICK_S:
                self.overruns += 1
                if not warned:
                    warned = True
                    self.log(f"tick {self.ticks - 1} took {took * 1e3:.1f} ms, more than the 10 ms period: later "
                             "ticks start late or are skipped (overruns and deadline_misses in the report)")
            pending = []
            if end:
                self.exit_reason = "scenario end"
                break
        return 0


def _percentiles(us: list[float]) -> dict | None:
    """{p50, p99, max, count} of durations in us, as evsil's reports give them; None without samples."""
    if not us:
        return None
    s = sorted(us)

    def q(p):
        return round(s[min(len(s) - 1, max(0, math.ceil(p * len(s)) - 1))], 3)

    return {"p50": q(0.50), "p99": q(0.99), "max": round(s[-1], 3), "count": len(s)}


def _peak_rss_kb() -> int:
    try:
        import resource

        return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)  # kB on Linux
    except (ImportError, OSError, ValueError):
        return 0


def read_cycle(path: str | None = None) -> list[tuple[float, float]]:
    """The drive cycle evsil run writes (``EVSIL_CYCLE``, CSV ``time_s,speed_kmh``) as (t, v) pairs."""
    path = path or os.environ.get("EVSIL_CYCLE")
    if not path:
        raise ValueError("no drive cycle: EVSIL_CYCLE is not set (evsil run sets it)")
    rows = []
    with open(path) as f:
        for line in f:
            parts = line.strip().split(",")
            try:
                rows.append((float(parts[0]), float(parts[1])))
            except (ValueError, IndexError):
                continue  # the header
    if len(rows) < 2:
        raise ValueError(f"{path}: a drive cycle needs at least two rows time_s,speed_kmh")
    return rows


def interpolate(rows: list[tuple[float, float]], t: float, hint: list[int] | None = None) -> float:
    """The speed at ``t`` (linear between samples; first/last outside).

    ``hint`` ([i], kept by the caller from one call to the next) is where the last look-up stopped: a look-up
    near it moves a row or two, either way, instead of scanning from the start (a cycle of 359 000 rows, as
    range-cltc's, costs that per look-up). The value is the one a scan from the start gives; keep one hint
    per sequence of look-ups (t, t + 0.5 s, ...)."""
    if t <= rows[0][0]:
        return rows[0][1]
    n = len(rows)
    i = min(max(hint[0], 1), n) if hint else 1
    while i > 1 and rows[i - 1][0] >= t:
        i -= 1
    while i < n and rows[i][0] < t:
        i += 1
    if hint is not None:
        hint[:] = [i]
    if i >= n:
        return rows[-1][1]
    (t0, v0), (t1, v1) = rows[i - 1], rows[i]
    return v0 + (t - t0) / (t1 - t0) * (v1 - v0) if t1 > t0 else v1
