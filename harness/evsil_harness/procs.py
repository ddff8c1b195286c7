"""The processes of a bench: node binaries, recorders, the gateway; started, signalled, always stopped.

Real-time priority: where SCHED_FIFO is permitted (root, or CAP_SYS_NICE),
processes are started under ``chrt -f PRIO`` so that *every* thread inherits
it. The node shells' ``--rt`` raises only their tick thread; their receive
thread would otherwise stay SCHED_OTHER and, on a loaded 2-core machine, hand
frames to the tick late enough to look like lost frames (measured: 4 spurious
VCU timeouts in 6 s next to a busy ``cargo bench``, none under ``chrt``).
``EVSIL_TEST_RT=0`` turns this off.
"""

from __future__ import annotations

import atexit
import functools
import os
import pathlib
import signal
import subprocess
import time
import weakref

from .paths import HarnessError, which

_LIVE: "weakref.WeakSet[Proc]" = weakref.WeakSet()


@functools.lru_cache(maxsize=1)
def rt_permitted() -> bool:
    """True when ``chrt -f`` works here (and EVSIL_TEST_RT is not 0)."""
    if os.environ.get("EVSIL_TEST_RT", "1") in ("0", "no", "false"):
        return False
    chrt = which("chrt")
    if not chrt:
        return False
    try:
        return subprocess.run([chrt, "-f", "1", "true"], capture_output=True, timeout=5).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False


def rt_prefix(priority: int | None) -> list[str]:
    """``["chrt", "-f", PRIO]`` where permitted, else [] (the process runs with normal priority)."""
    if priority is None or not rt_permitted():
        return []
    return [which("chrt") or "chrt", "-f", str(priority)]


class Proc:
    """One child process; output to ``<dir>/<name>.out`` / ``.err``; stopped by :meth:`stop` whatever happens."""

    def __init__(self, name: str, argv: list[str], workdir: pathlib.Path, *, rt_priority: int | None = None,
                 env: dict | None = None, cwd=None):
        self.name = name
        self.cwd = cwd
        self.argv = [str(a) for a in argv]
        self.workdir = pathlib.Path(workdir)
        self.rt_priority = rt_priority
        self.env = env
        self.p: subprocess.Popen | None = None
        self.frozen = False
        self.killed = False  # SIGKILLed on purpose (a fault), not a crash
        self.started_at = 0.0
        self.stopped_at = 0.0
        self.hang_report = ""

    @property
    def out_path(self) -> pathlib.Path:
        return self.workdir / f"{self.name}.out"

    @property
    def err_path(self) -> pathlib.Path:
        return self.workdir / f"{self.name}.err"

    def start(self) -> "Proc":
        cmd = rt_prefix(self.rt_priority) + self.argv
        (self.workdir / f"{self.name}.cmd").write_text(" ".join(cmd) + "\n")
        env = dict(os.environ, **(self.env or {}))
        with open(self.out_path, "wb") as out, open(self.err_path, "wb") as err:
            try:
                self.p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=err, env=env,
                                          cwd=self.cwd or self.workdir)
            except OSError as e:
                raise HarnessError(f"cannot start {self.name} ({' '.join(cmd)}): {e}") from e
        self.started_at = time.time()
        _LIVE.add(self)
        return self

    @property
    def pid(self) -> int:
        if self.p is None:
            raise HarnessError(f"{self.name} was never started")
        return self.p.pid

    def alive(self) -> bool:
        return self.p is not None and self.p.poll() is None

    @property
    def returncode(self) -> int | None:
        return None if self.p is None else self.p.poll()

    def signal(self, sig: int) -> None:
        if self.alive():
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass

    def freeze(self) -> None:
        """SIGSTOP: the process stops dead (no tick, no frame) until :meth:`thaw`."""
        self.signal(signal.SIGSTOP)
        self.frozen = True

    def thaw(self) -> None:
        self.signal(signal.SIGCONT)
        self.frozen = False

    def kill(self) -> None:
        """SIGKILL on purpose (counted as a fault, not as a crash)."""
        self.killed = True
        self.signal(signal.SIGKILL)
        if self.p is not None:
            try:
                self.p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass
        self.stopped_at = time.time()

    def wait(self, timeout: float) -> int | None:
        if self.p is None:
            return None
        try:
            return self.p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None

    def stop(self, timeout: float = 3.0) -> int | None:
        """SIGCONT (if frozen), SIGTERM, then SIGKILL after ``timeout`` s. Returns the exit status."""
        if self.p is None:
            return None
        if self.alive():
            if self.frozen:
                self.thaw()
            self.signal(signal.SIGTERM)
            if self.wait(timeout) is None:
                self.hang_report = self.snapshot()
                with open(self.err_path, "a") as err:
                    err.write(f"\n[harness] no exit {timeout:g} s after SIGTERM: SIGKILL. Threads:\n"
                              f"{self.hang_report}\n")
                self.signal(signal.SIGKILL)
                self.wait(5)
        self.stopped_at = self.stopped_at or time.time()
        _LIVE.discard(self)
        return self.p.returncode

    def snapshot(self) -> str:
        """What each thread of the process is doing (state, kernel wait channel, syscall): for
        the report of a process that does not stop when asked."""
        lines = []
        for task in sorted(pathlib.Path(f"/proc/{self.pid}/task").glob("*")):
            def read(name: str) -> str:
                try:
                    return (task / name).read_text(errors="replace").strip()
                except OSError as e:
                    return f"({e.strerror})"
            stat = read("stat")
            state = stat.rsplit(")", 1)[-1].split()[0] if ")" in stat else "?"
            lines.append(f"  {task.name} {read('comm')}: state {state}, wchan {read('wchan')}, "
                         f"syscall {read('syscall').split(' ')[0]}")
        return "\n".join(lines) or "  (no /proc entry)"

    def stderr(self) -> str:
        try:
            return self.err_path.read_text(errors="replace")
        except OSError:
            return ""

    def wait_for_line(self, text: str, timeout: float, path: pathlib.Path | None = None) -> str:
        """Waits until ``text`` appears in the process's stderr (or ``path``); the matching line."""
        path = path or self.err_path
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                for line in path.read_text(errors="replace").splitlines():
                    if text in line:
                        return line
            except OSError:
                pass
            if not self.alive():
                break
            time.sleep(0.01)
        rc = self.returncode
        raise HarnessError(
            f"{self.name} did not say {text!r} within {timeout:g} s"
            f"{'' if rc is None else f' (it exited with {rc})'}: {self.stderr()[-2000:]}"
        )

    def __repr__(self) -> str:
        return f"<Proc {self.name} pid={self.p.pid if self.p else None} rc={self.returncode}>"


@atexit.register
def _stop_all() -> None:
    for p in list(_LIVE):
        try:
            p.stop(timeout=1)
        except Exception:  # noqa: BLE001 - best effort at interpreter exit
            pass
