"""pytest fixtures and hooks of the harness (the pytest plugin :mod:`evsil_harness.plugin` offers them).

* ``bench``: a factory, ``b = bench(topology="gateway", scenario={...})``, that
  starts a :class:`~evsil_harness.bench.Bench` in a folder of the test's
  ``tmp_path`` and always stops it at teardown, also when the test fails;
* ``bench_db``: the cantools database of ``dbc/evsil.dbc``;
* ``bench_transport``: skips unless the chosen transport can run here (UDP
  needs the private namespace of scripts/netns-run; socketcan needs vcan0/vcan1);
* :func:`run_scenario`: a module-scoped run with :func:`~evsil_harness.measure.retry_on_stall`,
  each attempt watched by :class:`~evsil_harness.machine.Witness` (NOT VERIFIED, an xfail, when
  the machine itself stalled in every attempt);
* a terminal summary listing every measured figure.
"""

from __future__ import annotations

import os

import pytest

from . import machine, measure, paths
from .bench import Bench, load_db
from .procs import rt_permitted
from .udpbus import in_private_netns, socketcan_available


def transport_skip_reason(topology: str = "gateway") -> str | None:
    transport = os.environ.get("EVSIL_TEST_TRANSPORT", "udp")
    if transport == "socketcan":
        need = ["vcan0", "vcan1"] if topology == "gateway" else ["vcan0"]
        missing = [i for i in need if not socketcan_available(i)]
        if missing:
            return f"{', '.join(missing)} missing: scripts/vcan-up.sh {' '.join(need)}"
        return None
    if not in_private_netns():
        return ("not inside a private network namespace: the bench's UDP buses must never reach a real "
                "interface; run the suite with scripts/netns-run")
    return None


@pytest.fixture
def bench_transport():
    reason = transport_skip_reason()
    if reason:
        pytest.skip(reason)


@pytest.fixture(scope="session")
def bench_db():
    return load_db()


@pytest.fixture
def bench(tmp_path, bench_transport):
    """``bench(**Bench kwargs) -> Bench`` (started); every bench made is stopped at teardown.

    Fails at once, saying what is missing and how to get it, when the repository or a binary is not found.
    """
    lacking = paths.missing()
    if lacking:
        pytest.fail("evsil bench not available:\n  " + "\n  ".join(lacking), pytrace=False)
    made: list[Bench] = []

    def make(**kw) -> Bench:
        b = Bench(tmp_path / f"bench{len(made) + 1}", **kw)
        made.append(b)
        return b.start()

    yield make
    for b in made:
        b.stop()


def run_scenario(tmp_path_factory, name: str, drive, analyze, attempts: int | None = None, **bench_kw):
    """Runs ``drive(bench)`` on a fresh bench, stops it, returns ``analyze(bench, drive's result)``.

    Repeated (at most ``attempts`` times, default $EVSIL_TEST_ATTEMPTS or 4) when the analysis raises
    :class:`~evsil_harness.measure.PlatformStall`. Skips when the transport is
    not available. Logs of every attempt stay in ``<basetemp>/<name>-<n>``.
    """
    attempts = attempts or int(os.environ.get("EVSIL_TEST_ATTEMPTS", "4"))
    reason = transport_skip_reason(bench_kw.get("topology", "direct"))
    if reason:
        pytest.skip(reason)

    def attempt(a: int):
        b = Bench(tmp_path_factory.mktemp(f"{name}-{a}", numbered=False), **bench_kw)
        try:
            with b:
                info = drive(b)
        except measure.PlatformStall:
            raise
        except AssertionError as e:
            # The drive waits for the bench's reactions in wall-clock time (expect's timeouts): on a
            # machine that keeps stalling they may never come (no 10 clean cycles to recover in). A
            # stall of the whole attempt, for the witnesses to judge; if they saw none, it fails.
            b.check_health()
            raise measure.PlatformStall(f"the scenario could not be driven: {str(e).splitlines()[0]}") from e
        try:
            return analyze(b, info)
        except measure.PlatformStall:
            # What does not depend on timing is judged on every attempt, stalled or not: a crash
            # or a frame lost from a log fails at once, whatever the machine did.
            b.check_health()
            raise

    try:
        evsil = paths.binary("evsil")
    except paths.HarnessError:
        evsil = None  # the bench fails with the reason; the witness falls back to steal time
    # The probe above every bench thread when those run SCHED_FIFO: a busy bench thread cannot make it late.
    prio = machine.PROBE_RT_PRIORITY if rt_permitted() else None
    try:
        return measure.retry_on_stall(attempt, attempts, witness=lambda: machine.Witness(evsil, prio),
                                      settle=machine.wait_until_quiet)
    except measure.NotVerified as e:
        measure.not_verified(f"{name} (real time)", str(e))


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if measure.STALLS:
        terminalreporter.section("evsil fault campaign: scenarios repeated after a platform stall")
        for s in measure.STALLS:
            terminalreporter.write_line(s)
    if measure.NOT_VERIFIED:
        terminalreporter.section("evsil fault campaign: requirements NOT VERIFIED (the machine missed real time)")
        for s in measure.NOT_VERIFIED:
            terminalreporter.write_line(s)
    if not measure.FIGURES:
        return
    terminalreporter.section("evsil fault campaign: measured figures")
    for test, fig in measure.FIGURES:
        mark = "ok " if fig.ok() else "MISS"
        terminalreporter.write_line(f"{mark} {test}: {fig}")
