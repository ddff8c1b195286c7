"""Recorded candump logs as decoded, time-stamped records, for measuring reactions.

The recorder (``evsil dump --log FILE``) stamps every frame with the kernel's
receive time. Reaction times measured here are differences of those stamps:
Python's own clock and scheduling never enter the figure.

    log = read_log(path, db)
    cmds = log.of("VCU_MotorCmd")                     # records of one message, in order
    r = cmds[0]; r.t, r.id, r.data, r["MotorTorqueReq"], r.e2e_ok
    log.first("VCU_Status", lambda s: s["VcuState"] == "SAFE", after=t0)
"""

from __future__ import annotations

import bisect
import pathlib
from typing import Callable, Iterable, Iterator

import can

from . import e2e

Predicate = Callable[["Record"], bool]


class LogError(AssertionError):
    """A log that is not what a complete recording looks like."""


class Record:
    """One recorded frame: kernel receive time ``t`` (s since the epoch), ID, bytes, decoded signals."""

    __slots__ = ("t", "id", "data", "name", "_db", "_sig", "_msg", "line")

    def __init__(self, t: float, can_id: int, data: bytes, db=None, line: int = 0):
        self.t = t
        self.id = can_id
        self.data = bytes(data)
        self._db = db
        self._sig = None
        self._msg = _lookup(db, can_id)
        self.name = self._msg.name if self._msg is not None else None
        self.line = line

    @property
    def signals(self) -> dict:
        """The decoded signal values (enums as their names); {} for unknown IDs or undecodable bytes."""
        if self._sig is None:
            self._sig = {}
            if self._msg is not None:
                try:
                    self._sig = dict(self._msg.decode(self.data, decode_choices=True, scaling=True))
                except Exception:  # noqa: BLE001 - junk frames are normal input
                    self._sig = {}
        return self._sig

    def __getitem__(self, signal: str):
        return self.signals[signal]

    def get(self, signal: str, default=None):
        return self.signals.get(signal, default)

    @property
    def e2e_ok(self) -> bool | None:
        """CRC and length right (None for a message without E2E protection)."""
        if self._msg is None or not e2e.is_protected(self._msg):
            return None
        return len(self.data) == self._msg.length and e2e.crc_ok(self.id, self.data)

    @property
    def counter(self) -> int:
        return e2e.counter_of(self.data)

    def __repr__(self) -> str:
        sig = ", ".join(f"{k}={_fmt(v)}" for k, v in self.signals.items() if not k.endswith(("_CRC",)))
        return f"{self.name or hex(self.id)} @{self.t:.6f} [{self.data.hex().upper()}] {sig}"


def _fmt(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


_CACHE: dict[tuple[int, int], object] = {}


def _lookup(db, can_id: int):
    if db is None:
        return None
    key = (id(db), can_id)
    if key not in _CACHE:
        try:
            _CACHE[key] = db.get_message_by_frame_id(can_id)
        except KeyError:
            _CACHE[key] = None
    return _CACHE[key]


class Log:
    """The records of one bus, in the order the recorder received them."""

    def __init__(self, records: list[Record], path: pathlib.Path | None = None):
        self.records = records
        self.path = path
        self._in_order: dict[str, list[Record]] = {}
        for r in records:
            if r.name:
                self._in_order.setdefault(r.name, []).append(r)
        # Time windows use the time stamps in order. The kernel stamps a datagram when it is queued; one
        # queued on a CPU that then stalls can reach the recorder after a later-stamped one, so the log's
        # order (the order every receiver got the frames in) and the stamps' order may differ by a few ms.
        self._by_name = {n: sorted(rs, key=lambda r: r.t) for n, rs in self._in_order.items()}
        self._times = {n: [r.t for r in rs] for n, rs in self._by_name.items()}

    def in_order(self, name: str) -> list[Record]:
        """Records of one message in the order the bus delivered them (what a receiver's E2E check saw)."""
        return self._in_order.get(name, [])

    def __len__(self) -> int:
        return len(self.records)

    def __iter__(self) -> Iterator[Record]:
        return iter(self.records)

    def of(self, name: str, after: float | None = None, before: float | None = None) -> list[Record]:
        """Records of one message, optionally within (after, before)."""
        rs = self._by_name.get(name, [])
        ts = self._times.get(name, [])
        lo = 0 if after is None else bisect.bisect_right(ts, after)
        hi = len(rs) if before is None else bisect.bisect_left(ts, before)
        return rs[lo:hi]

    def first(self, name: str, pred: Predicate | None = None, after: float | None = None,
              before: float | None = None) -> Record | None:
        """The first record of ``name`` after ``after`` satisfying ``pred``."""
        for r in self.of(name, after, before):
            if pred is None or pred(r):
                return r
        return None

    def last(self, name: str, pred: Predicate | None = None, before: float | None = None,
             after: float | None = None) -> Record | None:
        """The last record of ``name`` before ``before`` satisfying ``pred``."""
        for r in reversed(self.of(name, after, before)):
            if pred is None or pred(r):
                return r
        return None

    def count(self, name: str, pred: Predicate | None = None, after: float | None = None,
              before: float | None = None) -> int:
        return sum(1 for r in self.of(name, after, before) if pred is None or pred(r))

    def where(self, pred: Predicate, after: float | None = None, before: float | None = None) -> list[Record]:
        return [r for r in self.records if (after is None or r.t > after) and (before is None or r.t < before)
                and pred(r)]

    def tail(self, name: str, n: int = 5, before: float | None = None) -> str:
        """The last ``n`` records of a message as text (for failure messages)."""
        rs = self.of(name, before=before)[-n:]
        return "\n".join(f"    {r!r}" for r in rs) or f"    (no {name} in {self.path or 'the log'})"

    @property
    def start(self) -> float:
        return self.records[0].t if self.records else 0.0


def read_log(path: str | pathlib.Path, db=None) -> Log:
    """Reads a candump log (what ``evsil dump --log`` and can-utils write) with python-can's reader.

    Every line must parse: a line ``can.LogReader`` does not understand, or a
    line count that differs from the frame count, raises :class:`LogError`
    naming the file and line.
    """
    path = pathlib.Path(path)
    lines = [ln for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    records: list[Record] = []
    try:
        for i, m in enumerate(can.LogReader(str(path)), start=1):
            records.append(Record(m.timestamp, m.arbitration_id, bytes(m.data), db, line=i))
    except Exception as e:  # noqa: BLE001 - python-can raises ValueError/IndexError on bad lines
        bad = len(records) + 1
        raise LogError(f"{path}: line {bad} does not parse with can.LogReader ({e}): "
                       f"{lines[bad - 1] if bad <= len(lines) else '?'}") from e
    if len(records) != len(lines):
        raise LogError(f"{path}: {len(lines)} lines but can.LogReader read {len(records)} frames")
    return Log(records, path)


def transmitted_by(db, node: str) -> set[int]:
    """The IDs the DBC says ``node`` (or, for "plant", MCU/BMS/ESC) sends."""
    nodes = {"plant": {"MCU", "BMS", "ESC"}, "vcu": {"VCU"}}.get(node, {node})
    return {m.frame_id for m in db.messages if set(m.senders) & nodes}


def legitimate(log: Log, ids: Iterable[int]) -> list[Record]:
    """Frames with these IDs that a real node could have sent: right CRC for E2E messages, any bytes else.

    Injected junk (CRC deliberately wrong) drops out; injected frames with a
    valid CRC (spoof, replay) must be subtracted by the caller.
    """
    ids = set(ids)
    return [r for r in log.records if r.id in ids and r.e2e_ok is not False]
