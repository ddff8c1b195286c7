"""Reaction times from the recorders' kernel time stamps, and the checks behind each requirement.

Every figure is a difference of two time stamps in one recorder's log (the
kernel's receive times): the cause (e.g. the last valid ``MCU_State`` the VCU
could see) and the effect (the first ``VCU_MotorCmd`` with zero torque). Python
is never between the two.

Platform stalls. The bench runs on wall-clock time; when the machine does not
run a node on time (a whole-VM stall, a CPU-starved receive thread), the node's
frames leave its 10 ms grid. :func:`check_on_grid` looks at the reacting
node's own frames over the measured interval: if one is more than
``GRID_TOLERANCE_S`` late or a tick is missing, the measurement says nothing
about the control software and :class:`PlatformStall` is raised, so that
:func:`retry_on_stall` repeats the scenario. The limits themselves (40 ms, ...)
are never widened. Whether the *machine* stalled (not the bench) is told by
independent witnesses (:mod:`evsil_harness.machine`: steal time, a bare timer
thread): when it did in every attempt the requirement is NOT VERIFIED
(:func:`not_verified`, an xfail); when it did not, the stall is a finding.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import statistics
import time
from typing import TYPE_CHECKING, Callable

from .canlog import Log, Record

if TYPE_CHECKING:
    from .machine import Witness

TICK_S = 0.010
#: A node frame later than this after its grid slot means the node did not run on time.
GRID_TOLERANCE_S = 0.004
PHASE_S = {"plant": 0.0, "vcu": 0.005}
#: The periodic frame that marks each node's ticks.
TICK_MESSAGE = {"plant": "MCU_State", "vcu": "VCU_Status"}


class PlatformStall(AssertionError):
    """The bench itself missed real time during a measurement (not a finding about the node under test).

    ``window``: the wall-clock interval (s, as the logs' stamps) the stall lies in, for the
    witnesses to look at (:meth:`~evsil_harness.machine.Verdict.saw`); None: somewhere in the attempt.
    """

    def __init__(self, message: str, window: tuple[float, float] | None = None):
        super().__init__(message)
        self.window = window


@dataclasses.dataclass
class Figure:
    """One measured value and its requirement."""

    name: str
    value: float
    unit: str = "ms"
    limit: float | None = None
    op: str = "<="
    detail: str = ""

    def ok(self) -> bool:
        if self.limit is None:
            return True
        return {"<=": self.value <= self.limit, ">=": self.value >= self.limit, "==": self.value == self.limit,
                "<": self.value < self.limit}[self.op]

    def __str__(self) -> str:
        lim = "" if self.limit is None else f" (requirement {self.op} {self.limit:g} {self.unit})"
        return f"{self.name}: {self.value:.3f} {self.unit}{lim}{'; ' + self.detail if self.detail else ''}"


#: Figures measured in this pytest session (printed at the end, appended to $EVSIL_FAULT_FIGURES).
FIGURES: list[tuple[str, Figure]] = []
#: Scenarios repeated because the bench missed real time (printed at the end).
STALLS: list[str] = []


def record(test: str, fig: Figure) -> Figure:
    FIGURES.append((test, fig))
    print(fig)
    path = os.environ.get("EVSIL_FAULT_FIGURES")
    if path:
        with open(path, "a") as f:
            f.write(json.dumps({"test": test, **dataclasses.asdict(fig), "time": time.time()}) + "\n")
    return fig


def require(test: str, fig: Figure) -> Figure:
    """Records the figure and fails, with the measured value, when it misses its requirement."""
    record(test, fig)
    if not fig.ok():
        raise AssertionError(f"requirement missed: {fig}")
    return fig


# -- grid --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Grid:
    """A node's tick grid in wall-clock time: slot k starts at ``t0 + phase + k * 10 ms``.

    A frame belongs to the slot it follows by less than 8 ms (up to 2 ms early
    is tolerated: the fitted phase is approximate).
    """

    t0: float
    phase: float

    def slot(self, t: float) -> int:
        return int((t - self.t0 - self.phase + 0.002) // TICK_S)

    def lateness(self, t: float) -> float:
        return (t - self.t0 - self.phase) - self.slot(t) * TICK_S


def grid_of(log: Log, node: str, t0: float) -> Grid:
    """The node's grid, with the phase fitted to its own frames (the median offset, robust to stalls).

    ``t0`` (tick 0 in wall-clock time) is known to some microseconds from the
    start; fitting absorbs that error and the send latency.
    """
    base = PHASE_S[node]
    rs = tick_frames(log, node)
    if not rs:
        return Grid(t0, base)
    off = sorted(((r.t - t0 - base + 0.005) % TICK_S) - 0.005 for r in rs[: min(len(rs), 400)])
    return Grid(t0, base + off[len(off) // 2] - 0.0005)


def tick_frames(log: Log, node: str, after: float | None = None, before: float | None = None) -> list[Record]:
    """The node's own tick-marking frames (E2E-valid: injected junk with the same ID drops out)."""
    return [r for r in log.of(TICK_MESSAGE[node], after=after, before=before) if r.e2e_ok is not False]


@dataclasses.dataclass(frozen=True)
class OffGrid:
    """Slots ``first``..``last`` of a node's grid not ticked on time: late by ``late_ms``, or missing."""

    first: int
    last: int
    late_ms: float | None = None
    #: A second tick in the slot (a stalled tick thread catching up).
    twice: bool = False

    @property
    def slots(self) -> int:
        return self.last - self.first + 1

    def __str__(self) -> str:
        if self.twice:
            return f"slot {self.first} ticked twice"
        if self.late_ms is not None:
            return f"slot {self.first} {self.late_ms:.1f} ms late"
        return f"slots {self.first}..{self.last} missing"


def off_grid(log: Log, node: str, grid: Grid, t_from: float, t_to: float) -> list[OffGrid]:
    """The slots of ``node`` in [t_from, t_to] that were ticked late or not at all ([] when on time).

    Counted from the node's last tick before ``t_from`` (ticks skipped right at the start of the
    window count); a second tick in one slot is a tick off its grid too (a stalled tick thread
    catching up: its first late tick lands up to 2 ms "early" in the next slot).
    """
    rs = tick_frames(log, node, t_from - 1e-6, t_to + 1e-6)
    before = log.last(TICK_MESSAGE[node], lambda r: r.e2e_ok is not False, before=t_from - 1e-6)
    problems = []
    prev = grid.slot(before.t) if before is not None else None
    for r in rs:
        k, late = grid.slot(r.t), grid.lateness(r.t)
        if prev is not None and k > prev + 1:
            problems.append(OffGrid(prev + 1, k - 1))
        if prev is not None and k <= prev:
            problems.append(OffGrid(k, k, late * 1e3, twice=True))
        elif late > GRID_TOLERANCE_S:
            problems.append(OffGrid(k, k, late * 1e3))
        prev = max(k, prev) if prev is not None else k
    return problems


def check_on_grid(log: Log, node: str, grid: Grid, t_from: float, t_to: float, what: str) -> None:
    """Raises :class:`PlatformStall` if ``node`` ticked late or skipped a tick in [t_from, t_to]."""
    problems = off_grid(log, node, grid, t_from, t_to)
    if problems:
        raise PlatformStall(f"{what}: the {node} did not run on time between {t_from:.3f} and {t_to:.3f} "
                            f"({'; '.join(map(str, problems[:6]))}): the bench missed real time, not a finding",
                            window=(t_from, t_to))


def retry_on_stall(run: Callable[[int], object], attempts: int = 3,
                   witness: Callable[[], "Witness"] | None = None, settle: Callable[[], object] | None = None):
    """Runs ``run(attempt)`` until it does not raise :class:`PlatformStall` (at most ``attempts`` times).

    ``witness`` (a :class:`~evsil_harness.machine.Witness` factory) watches each attempt; ``settle``
    runs before each repeat (:func:`~evsil_harness.machine.wait_until_quiet`). When every attempt
    stalled: :class:`NotVerified` if the witness saw the machine stall in each of them (the
    requirement could not be measured here), else ``AssertionError`` (the bench missed real time
    while the machine did not: a finding).
    """
    if attempts < 1:
        raise ValueError(f"attempts must be at least 1, got {attempts} (EVSIL_TEST_ATTEMPTS)")
    stalls, unexplained = [], 0
    for a in range(1, attempts + 1):
        w = witness() if witness is not None else None
        try:
            if w is None:
                return run(a)
            with w:
                return run(a)
        except PlatformStall as e:
            verdict = w.verdict if w is not None else None
            seen = verdict is not None and verdict.saw(e.window)
            unexplained += not seen
            where = "in the stall's window" if e.window else "in the attempt"
            why = f"{e}" + (f" [machine {'stalled' if seen else 'on time'} {where}; {verdict}]" if verdict else "")
            stalls.append(f"attempt {a}: {why}")
            STALLS.append(why)
            print(f"platform stall, repeating the scenario: {why}")
            if settle is not None and a < attempts:
                settle()
    if unexplained == 0 and witness is not None:
        raise NotVerified("the machine missed real time in every attempt (its own witnesses saw it):\n"
                          + "\n".join(stalls))
    raise AssertionError("the bench missed real time in every attempt, the requirement could not be measured:\n"
                         + "\n".join(stalls))


class NotVerified(Exception):
    """Every attempt of a real-time measurement stalled with the machine: the requirement was not judged."""


#: Requirements NOT VERIFIED in this session (printed at the end, appended to $EVSIL_NOT_VERIFIED_LOG).
NOT_VERIFIED: list[str] = []
#: ``1``: a requirement NOT VERIFIED fails instead of being reported xfail (a dedicated rig).
STRICT_ENV = "EVSIL_STRICT_REALTIME"


def not_verified(what: str, why: str) -> None:
    """Reports a real-time requirement NOT VERIFIED: pytest xfail with the measurements, never a wider limit.

    With ``$EVSIL_STRICT_REALTIME=1`` (or the VM suite's ``EVSIL_VM_STRICT=1``) it fails instead.
    """
    import pytest

    text = f"{what}: NOT VERIFIED, {why}"
    NOT_VERIFIED.append(text)
    path = os.environ.get("EVSIL_NOT_VERIFIED_LOG")
    if path:
        with open(path, "a") as f:
            f.write(text.replace("\n", " | ") + "\n")
    if os.environ.get(STRICT_ENV) == "1" or os.environ.get("EVSIL_VM_STRICT") == "1":
        pytest.fail(text + f" ({STRICT_ENV}=1)", pytrace=False)
    # The whole account is in the session's summary ("requirements NOT VERIFIED"); each test says why.
    pytest.xfail(text.splitlines()[0])
    raise AssertionError(text)  # pytest --runxfail makes xfail() return: the requirement was not judged


# -- helpers for the required reactions ----------------------------------------------------------------
def valid(r: Record) -> bool:
    return r.e2e_ok is not False


def last_valid(log: Log, names: list[str], before: float, after: float | None = None) -> Record | None:
    """The latest E2E-valid frame of any of ``names`` before ``before``."""
    cands = [log.last(n, valid, before=before, after=after) for n in names]
    cands = [c for c in cands if c is not None]
    return max(cands, key=lambda r: r.t) if cands else None


def first_valid(log: Log, names: list[str], after: float) -> Record | None:
    cands = [log.first(n, valid, after=after) for n in names]
    cands = [c for c in cands if c is not None]
    return min(cands, key=lambda r: r.t) if cands else None


def ms(a: float, b: float) -> float:
    return (b - a) * 1e3


def vcu_safe(r: Record) -> bool:
    return r["MotorMode"] == "SAFE_OFF" and abs(r["MotorTorqueReq"]) < 1e-9


def summarize(values: list[float]) -> str:
    if not values:
        return "-"
    return f"min {min(values):.2f} / median {statistics.median(values):.2f} / max {max(values):.2f}"


def summary_table(path: str | pathlib.Path) -> str:
    """min/median/max per figure over every run appended to a figures file."""
    rows: dict[str, list[float]] = {}
    units: dict[str, str] = {}
    for ln in pathlib.Path(path).read_text().splitlines():
        d = json.loads(ln)
        rows.setdefault(d["name"], []).append(d["value"])
        units[d["name"]] = d["unit"]
    return "\n".join(f"{name} [{units[name]}]: {summarize(v)} (n={len(v)})" for name, v in sorted(rows.items()))
