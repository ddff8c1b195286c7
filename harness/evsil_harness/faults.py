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
restarting is the launcher's job, :meth:`Bench.restart` in tests). Both refuse
PIDs <= 1 (``kill(-1)`` signals every process the caller may signal: as root,
the whole machine), this process, PIDs that do not exist and, unless
``force=True``, processes that are not evsil's (``evsil-*``), before any signal.

Each CLI prints one JSON line summarising what it did (the last stdout line).
Exit status: 0 done; 2 a usage or set-up error, said in one line before
anything is sent or signalled (a parameter no fault can have, an unknown
message or ID, a PID it must not signal, a DBC or checkout it cannot read);
1 a fault that was refused (the gateway's reasons) or failed, or under
``--wait`` acted on no frame.
A fault in force when its script gets SIGINT, SIGTERM or SIGHUP is undone
first (the target continued, the gateway rule cleared); flood, spoof and
replay stop sending and their line counts what was sent so far; the line is
marked ``interrupted`` and the script exits 128 + the signal's number.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import random
import re
import shutil
import signal
import sys
import threading
import time

import can
from can.interfaces.udp_multicast.utils import pack_message

from . import e2e
from .gateway import (DELAY_EVERY, DEFAULT_CONTROL, MAX_DELAY_S, MAX_FAULT_S, SECOC_COMMANDS, GatewayClient,
                      client_keys, load_dbc, setup_error)
from . import paths
from .signals import choice_names, signal_of
from .machine import steal_ms
from .udpbus import EvsilUdpBus, open_bus

#: IDs the DBC does not define (evsil's network uses 0x0A0-0x140 and 0x700-0x731).
UNKNOWN_IDS = tuple(range(0x200, 0x240))
#: The signals after which a fault script undoes its fault before it exits (their default action would
#: end it with the fault in force: a target stopped for good, a gateway rule active).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Interrupted(Exception):
    """A stop signal arrived while a fault was in force; the fault was undone before this was raised."""

    def __init__(self, signum: int, undo_error: str = ""):
        self.signum = signum
        self.name = signal.Signals(signum).name
        self.undo_error = undo_error
        #: What the fault had done when the signal came (flood, spoof, replay: the frames sent so far).
        self.partial: dict | None = None
        super().__init__(f"interrupted by {self.name}" + (f" (undoing the fault failed: {undo_error})"
                                                          if undo_error else ""))


class _StopSignals:
    """Catches :data:`STOP_SIGNALS` while a fault is in force: ``arm(undo)`` names what undoes it; the first
    signal then runs ``undo`` and raises :class:`Interrupted` (a signal that came before ``arm`` does so at
    ``arm``). Main thread only (elsewhere Python has no signal handlers: nothing is caught). Inside
    :func:`_uninterrupted` a signal is acted on at its end (a frame sent is a frame counted)."""

    #: The instance in force (entered in the main thread), for :func:`_uninterrupted`.
    active: "_StopSignals | None" = None

    def __init__(self):
        self.got: int | None = None
        self._undo = None
        self._old: dict = {}
        self._held = False

    def __enter__(self) -> "_StopSignals":
        if threading.current_thread() is threading.main_thread():
            for s in STOP_SIGNALS:
                self._old[s] = signal.signal(s, self._handler)
            self._outer, _StopSignals.active = _StopSignals.active, self
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._old.items():
            signal.signal(s, signal.SIG_DFL if h is None else h)  # None: a handler not set from Python
        if self._old:
            _StopSignals.active = self._outer

    def arm(self, undo) -> None:
        self._undo = undo
        self._fire()

    def _handler(self, signum, _frame) -> None:
        if self.got is None:
            self.got = signum
        if not self._held:
            self._fire()

    def _fire(self) -> None:
        if self.got is None or self._undo is None:
            return
        undo, self._undo = self._undo, None  # once: a second signal must not interrupt the clean-up
        try:
            undo()
        except Exception as e:  # noqa: BLE001 - said with the interruption, which must still be raised
            raise Interrupted(self.got, str(e)) from e
        raise Interrupted(self.got)


@contextlib.contextmanager
def _uninterrupted():
    """A step a stop signal must not cut in two (a frame sent and counted): the signal is acted on after it."""
    stop = _StopSignals.active
    if stop is None or stop._held:
        yield
        return
    stop._held = True
    try:
        yield
    finally:
        stop._held = False
        stop._fire()


class TargetError(ValueError):
    """A PID that freeze/kill refuse to signal (nothing was sent)."""


class SetupError(RuntimeError):
    """The checkout or its DBC cannot be found or read (exit 2, as a usage error)."""


def _db(path: str | None = None):
    db = load_dbc(path)
    if isinstance(db, str):
        raise SetupError(db)
    return db


def spoof(bus: can.BusABC, db, *, message: str = "VCU_MotorCmd", signals: dict | None = None,
          valid_e2e: bool = True, duration: float = 0.5, count: int | None = None,
          wait_timeout: float = 2.0) -> dict:
    """Sends a forged ``message`` after each real one seen on ``bus`` for ``duration`` s (or ``count`` frames).

    Valid E2E: counter = the real frame's + 1 (the one the real sender will
    use next), correct CRC. Invalid E2E: the same, with a CRC that is certainly
    wrong. ``signals`` default: ``MotorMode=DRIVE, MotorTorqueReq=250``.
    """
    msg, values = spoof_values(db, message, signals)
    tx = e2e.E2eSender(db, message, strict=False)
    if not 0 < duration < math.inf or (count is not None and count < 1):
        raise ValueError(f"duration {duration} s and count {count}: give a finite duration > 0 and a count >= 1")
    sent, frames = 0, []
    first = None
    end = None
    wait_end = time.monotonic() + wait_timeout

    def result() -> dict:
        return {"fault": "spoof", "message": message, "valid_e2e": valid_e2e, "sent": sent, "first_t": first,
                "frames": frames}

    try:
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
            with _uninterrupted():
                bus.send(f)
                t = time.time()
                if first is None:
                    first = t
                    end = time.monotonic() + duration
                sent += 1
                frames.append([t, bytes(f.data).hex()])
    except Interrupted as e:
        e.partial = result()  # what was sent before the stop signal, for the script's JSON line
        raise
    return result()


def spoof_values(db, message: str, signals: dict | None = None) -> tuple:
    """The message and the signal values :func:`spoof` would send (its defaults under ``signals``), or a
    ValueError saying what it could not send: an unknown message, one without E2E protection, an unknown
    signal or choice, a value the bits cannot hold, a signal spoof sets itself (the E2E counter and CRC)."""
    msg = _message(db, message)
    if not e2e.is_protected(msg):
        raise ValueError(f"{message} is not E2E protected (no {message}_CRC / _Counter): spoof.py forges a protected "
                         "message after each real one (an unprotected one: evsil send)")
    for sig in (f"{message}_CRC", f"{message}_Counter"):
        if sig in (signals or {}):
            raise ValueError(f"--set {sig}: refused: spoof.py sets it from the real frame (the counter the real one's "
                             "+ 1, the CRC right for --e2e valid, certainly wrong for --e2e invalid), so the value "
                             "would never reach the bus; a stale counter: replay.py, a wrong CRC: --e2e invalid")
    # The given signals over the defaults: `--set MotorTorqueReq=250` keeps MotorMode=DRIVE.
    defaults = {"MotorMode": "DRIVE", "MotorTorqueReq": 250.0} if message == "VCU_MotorCmd" else {}
    values = {**defaults, **(signals or {})}
    _check_values(msg, values)
    return msg, values


def replay(bus: can.BusABC, log_path: str, *, ids: set[int] | None = None, speed: float = 1.0,
           start: float | None = None, end: float | None = None) -> dict:
    """Sends the frames of a recorded log again (``ids`` only; ``start``/``end`` in s from its first frame),
    with the original spacing divided by ``speed``."""
    _check_speed(speed)
    return replay_frames(bus, replay_log(log_path, ids=ids, start=start, end=end), speed=speed, log_path=log_path)


def _check_speed(speed: float) -> None:
    if not 0 < speed < float("inf"):
        raise ValueError(f"speed {speed}: give a factor > 0 (1 = the recorded pace, 2 = twice as fast)")


def replay_log(log_path: str, *, ids: set[int] | None = None, start: float | None = None,
               end: float | None = None) -> list:
    """The frames :func:`replay` would send, as (seconds from the log's first frame, message), read before
    any bus is touched; a ValueError when the log cannot be read or holds none of them."""
    frames = []
    t_first = None
    try:
        for m in can.LogReader(str(log_path)):
            if t_first is None:
                t_first = m.timestamp
            rel = m.timestamp - t_first
            if (ids is not None and m.arbitration_id not in ids) or (start is not None and rel < start) or \
                    (end is not None and rel > end) or m.is_error_frame:
                continue
            frames.append((rel, m))
    except (OSError, ValueError, can.CanError) as e:
        what = e.strerror if isinstance(e, OSError) and e.strerror else e
        raise ValueError(f"{log_path}: cannot read it as a CAN log ({what}): give a candump log (evsil dump --log, "
                         "candump -l) or another format python-can reads by its suffix") from None
    if not frames:
        raise ValueError(f"{log_path}: no frame to replay (ids {sorted(ids) if ids else 'all'}, "
                         f"window {start}..{end} s)")
    return frames


def replay_frames(bus: can.BusABC, frames: list, *, speed: float = 1.0, log_path: str = "") -> dict:
    """Sends ``frames`` (from :func:`replay_log`) with their spacing divided by ``speed``."""
    _check_speed(speed)
    base = frames[0][0]
    t0 = time.monotonic()
    sent = 0
    first = last = None
    try:
        for rel, m in frames:
            delay = t0 + (rel - base) / speed - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            with _uninterrupted():
                bus.send(can.Message(arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id,
                                     is_remote_frame=m.is_remote_frame, dlc=m.dlc, data=m.data))
                sent += 1
                last = time.time()
                first = first or last
    except Interrupted as e:
        e.partial = {"fault": "replay", "log": str(log_path), "sent": sent, "of": len(frames), "first_t": first,
                     "last_t": last}
        raise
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
    _check_positive("duration", duration, "s")
    _check_positive("rate", rate, "frames/s")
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

    def result() -> dict:
        last = time.time()
        steal1 = steal_ms()
        return {"fault": "flood", "sent": sent, "errors": errors, "rate": sent / max(1e-9, last - first),
                "first_t": first, "last_t": last, "by_id": counts,
                "steal_ms": {c: round(steal1[c] - steal0.get(c, 0.0), 1) for c in steal1}}

    try:
        while True:
            now = time.monotonic()
            if now - t0 >= duration:
                break
            due = int((now - t0) * rate) + 1
            while k < due:
                # The clock, every 64 frames: at a rate the host cannot send, `due` runs ahead of what was sent
                # and the burst would outlast its duration (1e12 frames/s for 0.05 s ran 6 s).
                if not k % 64 and time.monotonic() - t0 >= duration:
                    break
                i = k % len(pool)
                with _uninterrupted():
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
    except Interrupted as e:
        e.partial = result()  # what was sent before the stop signal, for the script's JSON line
        raise
    return result()


def _check_positive(name: str, value, unit: str) -> float:
    """``value`` as a finite number > 0, or a ValueError naming ``name``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} {value!r}: give a number of {unit} > 0") from None
    if not 0 < v < math.inf:
        raise ValueError(f"{name} {value!r}: give a finite number of {unit} > 0")
    return v


def _proc(pid: int, name: str) -> str:
    try:
        with open(f"/proc/{pid}/{name}", "rb") as f:
            return f.read().decode(errors="replace")
    except OSError:
        return ""


def check_target(pid, *, force: bool = False) -> str:
    """Refuses a PID freeze/kill must not signal, before anything is sent; returns the process's name.

    Always refused: PIDs <= 1 (-1: every process the caller may signal, as root the whole machine; 0 and
    below: process groups; 1: init), this process (a freeze would never end) and PIDs that do not exist.
    Unless ``force``, also a process that is not evsil's: its name (``/proc/PID/comm``) or its program
    (``argv[0]``) does not start with ``evsil-`` (a PID typed wrong would stop someone else's process).
    """
    if isinstance(pid, bool) or not isinstance(pid, int):
        raise TargetError(f"PID {pid!r}: give a process ID (a whole number > 1)")
    _refuse_low(pid)
    if pid == os.getpid():
        raise TargetError(f"PID {pid}: refused: that is this script itself")
    try:
        os.kill(pid, 0)  # no signal: only whether it exists and may be signalled
    except (ProcessLookupError, OverflowError):  # OverflowError: past what a pid_t holds
        raise TargetError(f"PID {pid}: no such process (it has exited, or the PID is wrong)") from None
    except PermissionError:
        raise TargetError(f"PID {pid}: not allowed to signal it (another user's process)") from None
    comm = _proc(pid, "comm").strip()
    argv0 = _proc(pid, "cmdline").split("\0")[0]
    if not force and not (comm.startswith("evsil-") or os.path.basename(argv0).startswith("evsil-")):
        raise TargetError(f"PID {pid} ({comm or 'unknown name'}) is not an evsil node (evsil-plant, evsil-ecu, ...): "
                          "refused, so that a wrong PID does not stop someone else's process; --force (force=True) "
                          "signals it anyway (a node of your own, e.g.)")
    return comm


def _refuse_low(pid: int) -> None:
    """PIDs <= 1 are not one process: os.kill would signal many, or init."""
    if pid <= 1:
        what = {-1: "every process this user may signal (as root: the whole machine)", 0: "this process group",
                1: "init"}.get(pid, f"process group {-pid}")
        raise TargetError(f"PID {pid}: refused: it would signal {what}; give the PID of one evsil node")


def _cont(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGCONT)
    except ProcessLookupError:  # killed while stopped: nothing is left stopped
        pass


def freeze(pid: int, duration: float, *, force: bool = False) -> dict:
    """SIGSTOP, ``duration`` s, SIGCONT. Everything is checked before the SIGSTOP (:func:`check_target`, a
    finite duration > 0), and SIGINT / SIGTERM / SIGHUP during the freeze send SIGCONT before
    :class:`Interrupted` is raised: the target is never left stopped (only SIGKILL of this process can)."""
    duration = _check_positive("duration", duration, "s")
    if duration > MAX_FAULT_S:  # a value time.sleep cannot take (1e300) would fail only after the SIGSTOP
        raise ValueError(f"duration {duration:g} s: at most {MAX_FAULT_S:g} s (a day)")
    check_target(pid, force=force)
    with _StopSignals() as stop:
        stop.arm(lambda: _cont(pid))
        t = time.time()
        try:
            os.kill(pid, signal.SIGSTOP)
            time.sleep(duration)
        finally:
            _cont(pid)
    return {"fault": "freeze", "pid": pid, "stop_t": t, "cont_t": time.time()}


def kill(pid: int, *, force: bool = False) -> dict:
    """SIGKILL (no clean-up, no report: a crash as the peers see it), after :func:`check_target`."""
    check_target(pid, force=force)
    t = time.time()
    os.kill(pid, signal.SIGKILL)
    return {"fault": "kill", "pid": pid, "t": t}


# -- command line ----------------------------------------------------------------------------------
#: The largest standard (11-bit) CAN ID: every frame of the bench has one.
MAX_STD_ID = 0x7FF
#: How --id is written, for help texts and errors.
ID_FORMS = "a message name (MCU_State) or a CAN ID in hex, with or without 0x (0x120, 120), as candump writes it"


def parse_id(db, text: str) -> int:
    """One ``--id``: a message of the DBC by name, or a standard CAN ID in hex (``0x120`` or ``120``, as
    candump and ``evsil dump --id`` read it). A ValueError, saying how to write it, for anything else: IDs
    past 0x7FF, and a plain number that is a message's ID only when read as decimal (the DBC writes its
    IDs in decimal: ``--id 288`` meant MCU_State, and was read as 0x288, a frame no node sends)."""
    try:
        return db.get_message_by_name(text).frame_id
    except KeyError:
        pass
    if not re.fullmatch(r"(0[xX])?[0-9A-Fa-f]+", text):
        raise ValueError(f"--id {text}: neither a message of the DBC nor a hex CAN ID: give {ID_FORMS}")
    can_id = int(text, 16)
    if can_id > MAX_STD_ID:
        raise ValueError(f"--id {text}: 0x{can_id:X} is past 0x{MAX_STD_ID:X}, the largest standard (11-bit) CAN ID "
                         f"(every frame of the bench has one); give {ID_FORMS}")
    if text.isdigit() and not _frame_name(db, can_id) and _frame_name(db, int(text)):
        dec = int(text)
        raise ValueError(f"--id {text}: read as hex, 0x{can_id:03X}, which no message of the DBC has; in decimal, as "
                         f"the DBC writes IDs, it is {_frame_name(db, dec)} (0x{dec:03X}): give --id "
                         f"{_frame_name(db, dec)} or 0x{dec:03X} (or 0x{can_id:03X} for that other frame)")
    return can_id


def _frame_name(db, can_id: int) -> str:
    try:
        return db.get_message_by_frame_id(can_id).name
    except KeyError:
        return ""


def _ids(db, items, ap: argparse.ArgumentParser | None = None) -> list[int] | None:
    """The IDs of repeated / comma-separated ``--id`` (None: none given); a bad one is a usage error of ``ap``
    (exit 2), without ``ap`` a ValueError."""
    if not items:
        return None
    out = []
    for it in items:
        for part in str(it).split(","):
            part = part.strip()
            if not part:
                continue
            try:
                out.append(parse_id(db, part))
            except ValueError as e:
                if ap is None:
                    raise
                ap.error(str(e))
    return out


def _print(d: dict) -> int:
    print(json.dumps(d))
    return 0


def _positive(unit: str, most: float | None = None, zero: bool = False):
    """An argparse type: a finite number > 0 (>= 0 with ``zero``; <= ``most``), else a usage error (exit 2)."""
    bounds = (">= 0" if zero else "> 0") + (f" and at most {most:g}" if most else "")

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if not (0 <= v if zero else 0 < v) or not v < math.inf or (most is not None and v > most):
            raise argparse.ArgumentTypeError(f"{text}: give a finite number of {unit} {bounds}")
        return v
    return parse


def _count(text: str) -> int:
    """An argparse type: a whole number >= 1."""
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"{text}: give a whole number of frames >= 1")
    return n


def _pid(text: str) -> int:
    """An argparse type: a PID; <= 1 refused at once (exit 2), before anything else is looked at."""
    try:
        pid = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give a process ID (a whole number)") from None
    try:
        _refuse_low(pid)
    except TargetError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    most = _pid_max()
    if pid > most:
        raise argparse.ArgumentTypeError(f"PID {pid}: no such process: PIDs here go up to {most} "
                                         "(/proc/sys/kernel/pid_max); give the PID of the node ($! of its shell)")
    return pid


def _pid_max() -> int:
    """The largest PID of this machine (/proc/sys/kernel/pid_max; else Linux's limit, 2**22)."""
    try:
        with open("/proc/sys/kernel/pid_max") as f:
            return int(f.read().strip())
    except (OSError, ValueError):
        return 1 << 22


def _target(ap: argparse.ArgumentParser, pid: int, force: bool) -> None:
    """:func:`check_target`, its refusal a usage error (exit 2)."""
    try:
        check_target(pid, force=force)
    except TargetError as e:
        ap.error(str(e))


def _gateway_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--control", default=os.environ.get("EVSIL_GATEWAY", DEFAULT_CONTROL),
                    help="the gateway's control socket (default %(default)s)")
    ap.add_argument("--from", dest="source", choices=("vcu", "plant", "both"), default="both",
                    help="frames coming from this side (default %(default)s)")
    ap.add_argument("--id", action="append", default=[],
                    help=f"{ID_FORMS} (repeat or comma-separate; default: every frame)")
    ap.add_argument("--duration", type=_positive("s", MAX_FAULT_S), default=0.3,
                    help=f"seconds (> 0, at most {MAX_FAULT_S:g}; default %(default)s)")
    ap.add_argument("--after", type=_positive("s", MAX_FAULT_S, zero=True), default=0.0,
                    help=f"start this many seconds from now (>= 0, at most {MAX_FAULT_S:g}; default %(default)s: "
                         "at once)")
    ap.add_argument("--every", type=int, default=1,
                    help="act on every N-th matching frame of each ID (default 1; a delay takes only 1)")
    ap.add_argument("--wait", action="store_true",
                    help="wait for the fault to end and print what it did; exit 1 when it acted on no frame "
                         "(SIGINT/SIGTERM/SIGHUP meanwhile clear the rule)")


def _gateway_run(ap: argparse.ArgumentParser, args, kind: str, db=None, ids=None, **extra) -> int:
    db = db if db is not None else _db()
    gw = GatewayClient(args.control)
    ids = _ids(db, args.id, ap) if ids is None else ids

    def add() -> int:
        return gw.fault(kind, source=args.source, ids=ids, duration=args.duration, every=args.every,
                        after=args.after, **extra)

    if not args.wait:  # the rule outlives the script: nothing to undo at a signal
        return _print({"fault": kind, "rule": add()})
    with _StopSignals() as stop:
        rule = add()
        out = {"fault": kind, "rule": rule}
        # From here the rule is this script's: a stop signal clears it (a signal during the request above
        # is acted on now), so that a script killed mid-fault leaves no rule behind; so does any other
        # exception of the wait (the rule must not outlive a script that failed).
        ended = False
        try:
            stop.arm(lambda: gw.clear(rule))
            time.sleep(args.after + args.duration + 0.05)
            ended = True
        except Interrupted as e:
            ended = True
            out.update(gw.rule(rule) if not e.undo_error else {})
            out["interrupted"] = e.name
            _print(out)
            print(f"{kind}: {e}" + ("" if e.undo_error else f"; rule {rule} cleared"), file=sys.stderr)
            return 128 + e.signum
        finally:
            if not ended:
                _clear_after_failure(gw, kind, rule)
    out.update(gw.rule(rule))
    _print(out)
    # A fault that touched nothing did not happen: a test must not take it for one that did.
    if not out.get("acted"):
        why = ("no frame matched: is a run going through this gateway, and do --from/--id name its frames?"
               if not out.get("matched") else
               f"{out.get('matched')} frame(s) matched, none could be changed ({out.get('failed', 0)} failed: "
               f"{out.get('why') or 'the gateway stderr says why'})")
        print(f"{kind}: the fault acted on no frame: {why}", file=sys.stderr)
        return 1
    return 0


def _clear_after_failure(gw: GatewayClient, kind: str, rule: int) -> None:
    """Ends ``rule`` after its script failed mid-wait (the exception itself is said by the caller)."""
    try:
        gw.clear(rule)
        print(f"{kind}: failed while rule {rule} was in force; rule {rule} cleared", file=sys.stderr)
    except Exception as e:  # noqa: BLE001 - the original failure is the one to raise
        print(f"{kind}: failed while rule {rule} was in force, and clearing it failed too ({e}): end it with "
              f"clear.py --rule {rule}", file=sys.stderr)


def main_drop(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="drop.py", description="The gateway drops chosen frames for a duration.")
    _gateway_args(ap)
    return _gateway_run(ap, ap.parse_args(argv), "drop")


def main_delay(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="delay.py",
                                 description="The gateway delays chosen frames (order kept per ID; other IDs pass).")
    _gateway_args(ap)
    ap.add_argument("--delay", type=_positive("s", MAX_DELAY_S), required=True,
                    help=f"seconds each frame is held (> 0, at most {MAX_DELAY_S:g})")
    args = ap.parse_args(argv)
    if args.every != 1:
        ap.error(f"--every {args.every}: {DELAY_EVERY}")
    return _gateway_run(ap, args, "delay", delay=args.delay)


def main_corrupt(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="corrupt.py",
                                 description="The gateway flips bits in chosen frames (the CRC is left as it was).")
    _gateway_args(ap)
    ap.add_argument("--bit", type=int, action="append", default=[],
                    help="payload bit to flip, byte*8+bit (repeat; default 30)")
    ap.add_argument("--truncate", action="store_true", help="shorten the frame by one byte instead")
    args = ap.parse_args(argv)
    return _gateway_run(ap, args, "corrupt", bits=args.bit or [30], mode="truncate" if args.truncate else "flip")


def main_range(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="range.py",
        description="The gateway rewrites a signal of forwarded frames to a value outside its physical range, "
                    "keeping the counter and recomputing the CRC and, for the authenticated commands, the SecOC MAC "
                    "with this script's keys: --secoc-keys, else $EVSIL_SECOC_KEYS, else the INSECURE test keys "
                    "(valid E2E and MAC, implausible value).")
    _gateway_args(ap)
    ap.add_argument("--message", help="the message to rewrite (default VCU_MotorCmd; --id may name it instead; not "
                                      "VCU_Status, whose authenticator VCU_StatusAuth is not re-signed)")
    ap.add_argument("--signal", default="MotorTorqueReq")
    ap.add_argument("--value", type=float, default=3000.0, help="physical value (default %(default)s)")
    ap.add_argument("--secoc-keys", metavar="FILE",
                    help="the nodes' SecOC key file, to re-sign VCU_MotorCmd / VCU_BrakeCmd (default: "
                         "$EVSIL_SECOC_KEYS, else the INSECURE default keys); sent to the gateway as a path")
    args = ap.parse_args(argv)
    db = _db()
    msg = _range_message(ap, db, args)
    extra = {}
    if msg.frame_id in SECOC_COMMANDS:
        # This script's keys, not the gateway's environment: the gateway reads the file when the rule is added.
        extra["secoc_keys"] = client_keys(args.secoc_keys)
    return _gateway_run(ap, args, "rewrite", db=db, ids=[msg.frame_id], signal=args.signal, value=args.value, **extra)


def _range_message(ap: argparse.ArgumentParser, db, args):
    """The one message range.py rewrites: --message, or what --id names (both: the same one), default
    VCU_MotorCmd. A conflict is refused (a silent choice rewrote the other message)."""
    from_id = None
    if args.id:
        ids = set(_ids(db, args.id, ap))
        if len(ids) != 1:
            ap.error(f"--id names {len(ids)} messages; range.py rewrites one (--message NAME)")
        can_id = ids.pop()
        try:
            from_id = db.get_message_by_frame_id(can_id).name
        except KeyError:
            ap.error(f"--id {can_id:#x}: no message of the DBC has that ID")
    if args.message and from_id and args.message != from_id:
        ap.error(f"--message {args.message} and --id {from_id} name different messages; range.py rewrites one")
    return _message(db, args.message or from_id or "VCU_MotorCmd")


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
    ap.add_argument("--duration", type=_positive("s", MAX_FAULT_S), default=0.5,
                    help=f"seconds from the first forged frame (> 0, at most {MAX_FAULT_S:g}; default %(default)s)")
    ap.add_argument("--count", type=_count, help="stop after this many forged frames (>= 1)")
    args = ap.parse_args(argv)
    sig = {}
    for kv in args.set:
        k, eq, v = kv.partition("=")
        if not eq or not k.strip():
            ap.error(f"--set {kv}: give SIGNAL=VALUE (e.g. MotorTorqueReq=250)")
        try:
            sig[k.strip()] = float(v)
        except ValueError:
            sig[k.strip()] = v.strip()
    db = _db()
    try:  # everything it could not send refused before it joins the bus
        spoof_values(db, args.message, sig or None)
    except ValueError as e:
        ap.error(str(e))
    return _on_bus("spoof", args.bus, lambda bus: spoof(
        bus, db, message=args.message, signals=sig or None, valid_e2e=args.e2e == "valid", duration=args.duration,
        count=args.count))


def main_replay(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="replay.py", description="Frames of a recorded candump log, sent again.")
    _bus_arg(ap)
    ap.add_argument("log", help="candump log (evsil dump --log, candump -l, python-can .log)")
    ap.add_argument("--id", action="append", default=[],
                    help=f"{ID_FORMS} (repeat or comma-separate; default: every frame of the log)")
    ap.add_argument("--start", type=_positive("s", zero=True),
                    help="from this many seconds after the log's first frame")
    ap.add_argument("--end", type=_positive("s", zero=True),
                    help="up to this many seconds after the log's first frame")
    ap.add_argument("--speed", type=_positive("times the recorded pace"), default=1.0,
                    help="time scale (2 = twice as fast; > 0)")
    args = ap.parse_args(argv)
    db = _db()
    ids = _ids(db, args.id, ap)
    try:  # the log read before the bus is joined: a wrong path or window is a usage error, nothing sent
        frames = replay_log(args.log, ids=set(ids) if ids else None, start=args.start, end=args.end)
    except ValueError as e:
        ap.error(str(e))
    return _on_bus("replay", args.bus, lambda bus: replay_frames(bus, frames, speed=args.speed, log_path=args.log))


def main_flood(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="flood.py",
                                 description="A burst of high-rate frames: unknown IDs and known IDs with junk.")
    _bus_arg(ap)
    ap.add_argument("--duration", type=_positive("s"), default=1.0, help="seconds (default %(default)s)")
    ap.add_argument("--rate", type=_positive("frames/s"), default=4000.0,
                    help="frames/s (default %(default)s: more than a 500 kbit/s bus carries)")
    ap.add_argument("--only", choices=("unknown", "junk"), help="only one kind (default both)")
    args = ap.parse_args(argv)
    db = _db()
    return _on_bus("flood", args.bus, lambda bus: flood(bus, db, duration=args.duration, rate=args.rate,
                                                        unknown=args.only != "junk", junk=args.only != "unknown"))


def _on_bus(name: str, url: str, run) -> int:
    """``run(bus)`` on the bus ``url``, its summary printed; SIGINT / SIGTERM / SIGHUP meanwhile end it with
    the JSON line of what was sent so far, marked ``interrupted``, and exit status 128 + the signal."""
    with _StopSignals() as stop:
        bus = None
        try:
            stop.arm(lambda: None)  # nothing to undo: frames sent stay sent
            bus = open_bus(url)
            return _print(run(bus))
        except Interrupted as e:
            out = {**(e.partial or {"fault": name, "sent": 0}), "interrupted": e.name}
            _print(out)
            print(f"{name}: {e}; stopped after {out.get('sent', 0)} frame(s)", file=sys.stderr)
            return 128 + e.signum
        finally:
            if bus is not None:
                bus.shutdown()


_FORCE_HELP = "signal it even if it is not an evsil node (evsil-*): a node of your own (PIDs <= 1 are always refused)"


def main_freeze(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="freeze.py", description="SIGSTOP an evsil node, then SIGCONT it (also when "
                                 "this script gets SIGINT, SIGTERM or SIGHUP meanwhile).")
    ap.add_argument("pid", type=_pid, help="the node's PID (e.g. $! of the shell that started it)")
    ap.add_argument("--duration", type=_positive("s", MAX_FAULT_S), default=0.3,
                    help=f"seconds (default %(default)s; at most {MAX_FAULT_S:g})")
    ap.add_argument("--force", action="store_true", help=_FORCE_HELP)
    args = ap.parse_args(argv)
    _target(ap, args.pid, args.force)
    try:
        return _print(freeze(args.pid, args.duration, force=args.force))
    except Interrupted as e:
        _print({"fault": "freeze", "pid": args.pid, "interrupted": e.name, "cont_t": time.time()})
        print(f"freeze: {e}; PID {args.pid} continued (SIGCONT)", file=sys.stderr)
        return 128 + e.signum


def main_kill(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="kill.py", usage="%(prog)s [-h] [--restart-after S] [--restart-log FILE] "
                                                       "[--force] PID [-- CMD ...]",
                                 description="SIGKILL an evsil node; with -- CMD..., start CMD after "
                                             "--restart-after s.")
    ap.add_argument("pid", type=_pid, help="the node's PID (e.g. $! of the shell that started it)")
    ap.add_argument("--restart-after", type=_positive("s", MAX_FAULT_S, zero=True), metavar="S",
                    help=f"seconds between the kill and the restart (>= 0, at most {MAX_FAULT_S:g}; default 0.3; "
                         "needs -- CMD)")
    ap.add_argument("--restart-log", metavar="FILE",
                    help="append the restarted command's stdout and stderr to FILE (default: discarded). It runs in "
                         "a session of its own with stdin from /dev/null, so that it holds nothing of kill.py's: "
                         "a caller reading kill.py's output is not kept waiting until the node exits")
    ap.add_argument("--force", action="store_true", help=_FORCE_HELP)
    argv = list(sys.argv[1:] if argv is None else argv)
    # Split at the first `--` by hand: a positional PID followed by nargs=REMAINDER made every option after
    # the PID (--restart-after 1) part of the command. Everything after `--` is the command, `--` included.
    own, cmd = (argv[:argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv else (argv, None)
    args = ap.parse_args(own)
    if cmd is not None and not cmd:
        ap.error("nothing after `--`: give the command to start again, or leave out the `--`")
    if args.restart_after is not None and not cmd:
        ap.error("--restart-after: give the command to start again after `--`")
    if args.restart_log is not None and not cmd:
        ap.error("--restart-log: give the command to start again after `--`")
    if cmd and shutil.which(cmd[0]) is None:
        ap.error(f"{cmd[0]}: no such program (not found, or not executable): nothing was killed")
    _target(ap, args.pid, args.force)
    log = None
    if args.restart_log is not None:
        try:
            log = open(args.restart_log, "ab")
        except OSError as e:
            ap.error(f"--restart-log {args.restart_log}: cannot open it ({e.strerror}): nothing was killed")
    try:
        out = kill(args.pid, force=args.force)
        if cmd:
            import subprocess

            time.sleep(0.3 if args.restart_after is None else args.restart_after)
            # Nothing of this process's: with kill.py's stdout (a pipe of subprocess.run, $(...), Bench) the
            # caller waited for the restarted node to exit; its own session, so that kill.py's group or
            # terminal going does not signal it.
            p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log or subprocess.DEVNULL,
                                 stderr=subprocess.STDOUT if log else subprocess.DEVNULL, start_new_session=True)
            out.update({"restarted_pid": p.pid, "restart_t": time.time()})
    finally:
        if log is not None:
            log.close()
    return _print(out)


def main_clear(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="clear.py",
                                 description="End fault rules of a running gateway now (all, or --rule N): e.g. "
                                             "the rule of a fault script killed with SIGKILL.")
    ap.add_argument("--control", default=os.environ.get("EVSIL_GATEWAY", DEFAULT_CONTROL),
                    help="the gateway's control socket (default %(default)s)")
    ap.add_argument("--rule", type=int, action="append", default=[],
                    help="the rule's id (the `rule` of a fault script's JSON line; repeat; default: every rule)")
    args = ap.parse_args(argv)
    gw = GatewayClient(args.control)
    cleared = [c for r in args.rule for c in gw.clear(r)] if args.rule else gw.clear()
    return _print({"fault": "clear", "cleared": cleared})


def cli(name: str) -> int:
    """Entry point of ``scripts/faults/<name>.py``."""
    mains = {"drop": main_drop, "delay": main_delay, "corrupt": main_corrupt, "range": main_range,
             "spoof": main_spoof, "replay": main_replay, "flood": main_flood, "freeze": main_freeze,
             "kill": main_kill, "clear": main_clear}
    try:
        return mains[name]()
    except SetupError as e:
        print(f"{name}: {e}", file=sys.stderr)
        return 2
    except paths.HarnessError as e:
        print(f"{name}: {setup_error(e)}", file=sys.stderr)
        return 2
    except (ConnectionError, ValueError, TimeoutError, OSError, can.CanError, KeyError, OverflowError) as e:
        print(f"{name}: {e}", file=sys.stderr)
        return 1
