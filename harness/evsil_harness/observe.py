"""Watching a bus from a test: ``expect()`` and a periodic sender.

A :class:`Watcher` reads one python-can bus in a background thread and keeps
what it saw, so ``expect()`` waits only for frames that arrive after it was
called (or after a mark) and its failure message can list the last values of
the message it waited for. Python's timing is never a measurement here:
reaction times come from the recorder's logs (:mod:`evsil_harness.measure`).
"""

from __future__ import annotations

import inspect
import threading
import time
from typing import Callable, Mapping

import can

from .canlog import Record

Pred = Callable[[Record], bool] | Mapping[str, object] | None


def describe(pred: Pred) -> str:
    """A readable form of a predicate for failure messages."""
    if pred is None:
        return "any value"
    if isinstance(pred, Mapping):
        return " and ".join(f"{k} == {v!r}" for k, v in pred.items())
    try:
        src = inspect.getsource(pred).strip()
        if "lambda" in src:
            src = src[src.index("lambda"):]
            depth, end = 0, len(src)
            for i, ch in enumerate(src):
                depth += ch in "([{"
                depth -= ch in ")]}"
                if depth < 0 or (depth == 0 and ch == ","):
                    end = i
                    break
            return src[:end].strip()
        return getattr(pred, "__name__", src)
    except (OSError, TypeError):
        return getattr(pred, "__name__", repr(pred))


def matches(pred: Pred, r: Record) -> bool:
    if pred is None:
        return True
    if isinstance(pred, Mapping):
        return all(r.get(k) == v for k, v in pred.items())
    try:
        return bool(pred(r))
    except (KeyError, TypeError, ValueError):
        return False


class Watcher:
    """Reads ``bus`` in a thread; ``expect()`` waits for a matching frame."""

    def __init__(self, bus: can.BusABC, db, name: str = "bus", keep: int = 50_000):
        self.bus = bus
        self.db = db
        self.name = name
        self._keep = keep
        self._frames: list[Record] = []
        self._base = 0  # sequence number of _frames[0] is _base + 1
        self._seq = 0
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"watch-{name}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                m = self.bus.recv(timeout=0.1)
            except (can.CanError, OSError, ValueError):
                if self._stop.is_set():
                    return
                time.sleep(0.01)
                continue
            if m is None or m.is_error_frame or m.is_remote_frame:
                continue
            r = Record(m.timestamp, m.arbitration_id, bytes(m.data), self.db)
            with self._cv:
                self._seq += 1
                self._frames.append(r)
                if len(self._frames) > 2 * self._keep:
                    drop = len(self._frames) - self._keep
                    del self._frames[:drop]
                    self._base += drop
                self._cv.notify_all()

    def mark(self) -> int:
        """A position: ``expect(..., since=mark)`` also considers frames from there on."""
        with self._cv:
            return self._seq

    def history(self, message: str, n: int = 5) -> list[Record]:
        with self._cv:
            rs = [r for r in self._frames[-2000:] if r.name == message]
        return rs[-n:]

    def _after(self, pos: int) -> tuple[list[Record], int]:
        """Frames after sequence number ``pos`` (call with the lock held) and the new position."""
        i = max(0, pos - self._base)
        return self._frames[i:], self._seq

    def save(self, path, message: str | None = None, after: float | None = None, before: float | None = None) -> int:
        """Writes what was seen (one message, a time window) as a candump log; returns the frame count."""
        with self._cv:
            rs = [r for r in self._frames if (message is None or r.name == message)
                  and (after is None or r.t > after) and (before is None or r.t < before)]
        with open(path, "w") as f:
            for r in rs:
                f.write(f"({r.t:.6f}) vcan0 {r.id:03X}#{r.data.hex().upper()}\n")
        return len(rs)

    def expect(self, message: str, predicate: Pred = None, timeout: float = 2.0, since: int | None = None,
               history: int = 5) -> Record:
        """The first ``message`` frame (after ``since``, default: now) for which ``predicate`` holds.

        ``predicate`` is a callable taking the decoded record (``r["Signal"]``,
        enums compare to their names) or a dict of signal values. On timeout an
        AssertionError lists the last ``history`` decoded values seen.
        """
        if self.db is not None:
            try:
                self.db.get_message_by_name(message)
            except KeyError:
                raise AssertionError(f"expect: the DBC has no message {message!r}") from None
        start = self.mark() if since is None else since
        end = time.monotonic() + timeout
        seen = 0
        pos = start
        while True:
            with self._cv:
                batch, pos = self._after(pos)
            for r in batch:
                if r.name != message:
                    continue
                seen += 1
                if matches(predicate, r):
                    return r
            left = end - time.monotonic()
            if left <= 0:
                break
            with self._cv:
                if self._seq <= pos:
                    self._cv.wait(min(left, 0.05))
        last = self.history(message, history)
        listing = "\n".join(f"    {r!r}" for r in last) or "    (none)"
        raise AssertionError(
            f"expect: no {message} with {describe(predicate)} within {timeout:g} s on the {self.name} bus "
            f"({seen} {message} frames seen); the last {len(last)}:\n{listing}"
        )

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)


def expect(watcher: Watcher, message: str, predicate: Pred = None, timeout: float = 2.0, **kw) -> Record:
    """``watcher.expect(...)`` as a function."""
    return watcher.expect(message, predicate, timeout, **kw)


class PeriodicSender:
    """Sends a frame every ``period`` seconds from a thread (absolute deadlines, no drift).

    ``make`` is a ``can.Message`` (sent as is) or a callable ``make(k) -> can.Message``
    for frame number k (so an :class:`~evsil_harness.e2e.E2eSender` advances its counter):

        tx = E2eSender(db, "VCU_MotorCmd")
        with PeriodicSender(bus, lambda k: tx.frame(MotorMode="DRIVE", MotorTorqueReq=20.0), 0.01, duration=1.0):
            ...
    """

    def __init__(self, bus: can.BusABC, make, period: float = 0.01, *, count: int | None = None,
                 duration: float | None = None):
        if period <= 0:
            raise ValueError("period must be > 0 s")
        self.bus = bus
        self.make = make if callable(make) else (lambda _k, m=make: m)
        self.period = period
        self.count = count
        self.duration = duration
        self.sent = 0
        self.errors = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> "PeriodicSender":
        self._thread = threading.Thread(target=self._run, name="periodic-sender", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        t0 = time.monotonic()
        k = 0
        while not self._stop.is_set():
            if self.count is not None and k >= self.count:
                break
            if self.duration is not None and time.monotonic() - t0 >= self.duration:
                break
            try:
                self.bus.send(self.make(k))
                self.sent += 1
            except can.CanError:
                self.errors += 1
            k += 1
            delay = t0 + k * self.period - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)

    def wait(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def stop(self) -> None:
        self._stop.set()
        self.wait(2)

    def __enter__(self) -> "PeriodicSender":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
