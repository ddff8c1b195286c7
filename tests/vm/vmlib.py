"""Helpers of the VM suite (tests/vm): binaries, processes, candump logs, real-time verdicts, figures.

The suite runs inside ``scripts/vm-test.sh`` (real SocketCAN: vcan0, vcan1, can-gw) under qemu
software emulation, where a process runs about 13 times slower than on the host and Python
imports about 50 times slower. So these helpers use the standard library only (no python-can,
no cantools): the tests that need python-can import it themselves.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import shutil
import signal
import subprocess
import tempfile
import time

#: The repository (this file is tests/vm/vmlib.py).
ROOT = pathlib.Path(__file__).resolve().parents[2]
#: The VCU's and the plant's bus in the two-bus (gateway) topology.
VCU_IFACE, PLANT_IFACE = "vcan0", "vcan1"
#: Inside scripts/vm-test.sh (vcan0/vcan1 always exist there: their absence is a failure).
IN_VM = os.environ.get("EVSIL_VM") == "1"
#: Real-time requirements not verifiable because the platform stalled fail instead of xfail (the
#: harness's ``EVSIL_STRICT_REALTIME``, evsil_harness.measure.not_verified, is honoured too: the same
#: policy, kept here in the standard library because the harness's imports cost seconds in the VM).
STRICT = os.environ.get("EVSIL_VM_STRICT") == "1" or os.environ.get("EVSIL_STRICT_REALTIME") == "1"
#: Handshake frames of the lockstep start-up (SIL_TickAck with tick index 0xFFFFFFFF).
HANDSHAKE_PREFIX = "701#FFFFFFFF"
#: IDs no node of the DBC sends or reads (kernel-filter checks inject them).
FOREIGN_STD, FOREIGN_EXT = 0x5A0, 0x15A00000


def binary(name: str) -> pathlib.Path:
    """``evsil``, ``evsil-plant`` or ``evsil-ecu``: ``$EVSIL_BIN``-style override, else target/release."""
    env = os.environ.get(f"{name.upper().replace('-', '_')}_BIN")
    for c in ([pathlib.Path(env)] if env else []) + [ROOT / "target" / "release" / name]:
        if c.is_file() and os.access(c, os.X_OK):
            return c
    raise FileNotFoundError(f"{name} is not built: cargo build --release -p evsil -p evsil-plant -p evsil-ecu")


def tool(name: str) -> str:
    """A system tool (can-utils, iproute2); a clear error if it is missing."""
    path = shutil.which(name)
    if path is None:
        raise FileNotFoundError(f"{name} is not installed (apt-get install can-utils iproute2)")
    return path


def env_for_nodes() -> dict:
    """The environment of evsil processes (the standard cycles are built into the binaries)."""
    return dict(os.environ)


# -- processes ---------------------------------------------------------------------------------------
@dataclasses.dataclass
class Done:
    """A finished command: its status and output, kept in ``workdir/<name>.{cmd,out,err}``."""

    argv: list
    returncode: int
    stdout: str
    stderr: str
    seconds: float

    def check(self, *ok: int) -> "Done":
        if self.returncode not in (ok or (0,)):
            raise AssertionError(f"{' '.join(map(str, self.argv))} exited {self.returncode} after "
                                 f"{self.seconds:.1f} s:\n{self.stderr[-3000:]}{self.stdout[-1000:]}")
        return self


def run(argv, workdir: pathlib.Path, name: str, timeout: float = 120.0, env: dict | None = None) -> Done:
    """Runs a command to its end (killed after ``timeout`` s: a hang is a failure, never a stuck suite)."""
    argv = [str(a) for a in argv]
    workdir.mkdir(parents=True, exist_ok=True)
    (workdir / f"{name}.cmd").write_text(" ".join(argv) + "\n")
    t = time.monotonic()
    try:
        p = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                           env=env or env_for_nodes(), stdin=subprocess.DEVNULL)
        rc, out, err = p.returncode, p.stdout, p.stderr
    except subprocess.TimeoutExpired as e:
        out = e.stdout.decode(errors="replace") if isinstance(e.stdout, bytes) else (e.stdout or "")
        err = e.stderr.decode(errors="replace") if isinstance(e.stderr, bytes) else (e.stderr or "")
        (workdir / f"{name}.out").write_text(out)
        (workdir / f"{name}.err").write_text(err)
        raise AssertionError(f"{' '.join(argv)} did not finish within {timeout:g} s:\n{err[-3000:]}") from None
    (workdir / f"{name}.out").write_text(out)
    (workdir / f"{name}.err").write_text(err)
    return Done(argv, rc, out, err, time.monotonic() - t)


class Background:
    """A process running while the test does something else; always stopped (``stop`` or at exit of ``with``).

    Its stdout goes to ``out`` (a file), stderr to ``<out>.err``.
    """

    def __init__(self, argv, out: pathlib.Path, env: dict | None = None):
        self.argv = [str(a) for a in argv]
        self.out = pathlib.Path(out)
        self.err = self.out.with_name(self.out.name + ".err")
        self.out.parent.mkdir(parents=True, exist_ok=True)
        with open(self.out, "wb") as o, open(self.err, "wb") as e:
            self.p = subprocess.Popen(self.argv, stdout=o, stderr=e, stdin=subprocess.DEVNULL, cwd=ROOT,
                                      env=env or env_for_nodes())

    def stderr(self) -> str:
        try:
            return self.err.read_text(errors="replace")
        except OSError:
            return ""

    def wait_for(self, text: str, timeout: float = 20.0) -> None:
        """Until ``text`` is in its stderr (``evsil dump`` says "listening on" once its socket is bound)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if text in self.stderr():
                return
            if self.p.poll() is not None:
                break
            time.sleep(0.02)
        raise AssertionError(f"{' '.join(self.argv)} did not say {text!r} within {timeout:g} s "
                             f"(status {self.p.poll()}): {self.stderr()[-2000:]}")

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int:
        if self.p.poll() is None:
            self.p.send_signal(sig)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
        return self.p.returncode

    def __enter__(self) -> "Background":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def can_receivers(iface: str) -> set[str]:
    """The kernel's CAN receive list entries of ``iface`` (/proc/net/can/rcvlist_*): one per bound filter."""
    out = set()
    for p in pathlib.Path("/proc/net/can").glob("rcvlist_*"):
        try:
            for ln in p.read_text().splitlines():
                if ln.split()[:1] == [iface]:
                    out.add(f"{p.name} {ln}")
        except OSError:
            continue
    return out


class Candump(Background):
    """``candump -L`` of one interface into a log; ``start`` returns once its socket is bound.

    Its output goes to a temporary file first (guest-local in the VM, not the shared file
    system: candump writes a line at a time) and is moved to ``log`` by :meth:`stop`.
    """

    def __init__(self, iface: str, log: pathlib.Path, *, errors: bool = False, timeout: float = 20.0):
        self.log = pathlib.Path(log)
        fd, tmp = tempfile.mkstemp(prefix="evsil-candump-", suffix=".log")
        os.close(fd)
        before = can_receivers(iface)
        spec = f"{iface},0:0,#FFFFFFFF" if errors else iface
        # -r: a receive buffer for seconds of traffic (the default holds ~0.2 s under emulation).
        super().__init__([tool("candump"), "-L", "-r", str(8 << 20), spec], pathlib.Path(tmp))
        end = time.monotonic() + timeout
        while not (can_receivers(iface) - before):
            if self.p.poll() is not None or time.monotonic() > end:
                self.stop()
                raise AssertionError(f"candump on {iface} did not bind within {timeout:g} s: {self.stderr()}")
            time.sleep(0.02)

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        rc = super().stop(sig, timeout)
        if self.out.exists():
            self.log.parent.mkdir(parents=True, exist_ok=True)
            shutil.move(str(self.out), self.log)
            err = self.err
            if err.exists():
                shutil.move(str(err), self.log.with_name(self.log.name + ".err"))
        return rc


# -- logs --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Line:
    """One candump log line: time stamp (s, as written), interface, ``ID#DATA``."""

    t: float
    iface: str
    frame: str

    @property
    def id(self) -> str:
        return self.frame.split("#", 1)[0]


def read_lines(path: pathlib.Path) -> list[Line]:
    """A candump ``-L`` log (evsil's bus.log, candump's, canplayer input); other lines are an error."""
    out = []
    for n, ln in enumerate(pathlib.Path(path).read_text().splitlines(), 1):
        if not ln.strip():
            continue
        parts = ln.split()
        if len(parts) != 3 or not (parts[0].startswith("(") and parts[0].endswith(")")) or "#" not in parts[2]:
            raise AssertionError(f"{path}:{n}: not a candump log line: {ln!r}")
        out.append(Line(float(parts[0][1:-1]), parts[1], parts[2]))
    return out


def frames(lines: list[Line], skip_handshake: bool = False) -> list[str]:
    return [ln.frame for ln in lines if not (skip_handshake and ln.frame.startswith(HANDSHAKE_PREFIX))]


def by_id(lines: list[Line]) -> dict[str, list[Line]]:
    out: dict[str, list[Line]] = {}
    for ln in lines:
        out.setdefault(ln.id, []).append(ln)
    return out


def first_difference(a: list[str], b: list[str], context: int = 3) -> str:
    """Where two frame sequences part, for a failure message."""
    for i, (x, y) in enumerate(zip(a, b)):
        if x != y:
            lo = max(0, i - context)
            return (f"frame {i}: {x} vs {y}; before it {a[lo:i]}; then {a[i:i + context]} vs {b[i:i + context]}")
    if len(a) != len(b):
        return f"one is a prefix of the other: {len(a)} vs {len(b)} frames"
    return "identical"


def dbc_senders(path: pathlib.Path = ROOT / "dbc" / "evsil.dbc") -> dict[str, str]:
    """``ID`` as candump writes it (``0A0``) -> who sends it: ``plant`` (MCU, BMS, ESC), ``vcu`` or
    ``recorder`` (TESTER: the recorder's flow control). Read from the DBC's ``BO_`` lines."""
    role = {"MCU": "plant", "BMS": "plant", "ESC": "plant", "VCU": "vcu", "TESTER": "recorder"}
    out = {}
    for ln in pathlib.Path(path).read_text().splitlines():
        parts = ln.split()
        if len(parts) >= 5 and parts[0] == "BO_":
            raw = int(parts[1])
            can_id = f"{raw & 0x1FFFFFFF:08X}" if raw & 0x80000000 else f"{raw:03X}"
            out[can_id] = role.get(parts[4], parts[4])
    return out


def per_sender(lines: list[Line], senders: dict[str, str], skip_handshake: bool = True) -> dict[str, list[str]]:
    """Each sender's frames in the order logged (``other`` for IDs the DBC does not have)."""
    out: dict[str, list[str]] = {}
    for f in frames(lines, skip_handshake):
        out.setdefault(senders.get(f.split("#", 1)[0], "other"), []).append(f)
    return out


def answers_before_cause(lines: list[Line]) -> int:
    """Lockstep logs: VCU frames logged before the SIL_Tick they answer (``701#`` carries the tick
    index it acknowledges; the recorder received the answer before the question)."""
    seen: set[int] = set()
    early = 0
    for f in frames(lines, skip_handshake=True):
        can_id, data = f.split("#", 1)
        if can_id == "700" and len(data) >= 8:
            seen.add(int.from_bytes(bytes.fromhex(data[:8]), "little"))
        elif can_id == "701" and len(data) >= 8:
            if int.from_bytes(bytes.fromhex(data[:8]), "little") not in seen:
                early += 1
    return early


def load_json(path: pathlib.Path) -> dict:
    try:
        return json.loads(pathlib.Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise AssertionError(f"{path}: not readable JSON ({e})") from None


# -- real time ---------------------------------------------------------------------------------------
def realtime_stalls(summary: dict, reports: dict[str, dict]) -> list[str]:
    """Why a real-time run says nothing about the control software: the platform did not run a node
    on its 10 ms grid (deadline misses, a node that started after tick 0, ticks without an answer).
    Empty when the bench kept real time throughout."""
    why = []
    for node, rep in reports.items():
        if rep.get("deadline_misses", 0):
            late = rep.get("tick_lateness_us") or {}
            why.append(f"{node}: {rep['deadline_misses']} deadline misses (tick lateness p99 "
                       f"{late.get('p99', '?')} us, max {late.get('max', '?')} us)")
    if summary.get("ticks_missing"):
        why.append(f"{summary['ticks_missing']} ticks missing (a node ticked late or started after tick 0)")
    if summary.get("ticks_unanswered"):
        why.append(f"{summary['ticks_unanswered']} plant ticks without a VCU answer")
    return why


#: Requirements that could not be judged because every attempt stalled (see :func:`not_verified`).
NOT_VERIFIED: list[str] = []
#: Measured figures of this session: (test, name, value, unit, requirement text or "").
FIGURES: list[tuple[str, str, float, str, str]] = []


def figure(test: str, name: str, value, unit: str = "", requirement: str = "") -> None:
    FIGURES.append((test, name, value, unit, requirement))
    print(f"figure: {test}: {name} = {value} {unit} {('(' + requirement + ')') if requirement else ''}")


def not_verified(what: str, why: list[str] | str) -> None:
    """Every attempt of a real-time scenario stalled: the requirement could not be judged.

    Marked xfail with the measurements (listed at the end of the run and by scripts/vm/ci.sh);
    with ``EVSIL_VM_STRICT=1`` a failure. The limit itself is never widened.
    """
    import pytest

    text = f"{what}: NOT VERIFIED, the emulated platform missed real time in every attempt: " + (
        "; ".join(why) if isinstance(why, list) else why)
    NOT_VERIFIED.append(text)
    if STRICT:
        pytest.fail(text + " (EVSIL_VM_STRICT=1)")
    pytest.xfail(text)
