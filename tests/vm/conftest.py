"""The VM suite: what only real SocketCAN can show, run inside scripts/vm-test.sh (see docs/vm.md).

    scripts/vm/ci.sh                                  # CI: smoke test, SocketCAN Rust tests, this suite
    scripts/vm-test.sh -- .venv/bin/python -m pytest -q tests/vm -k lockstep

Outside the VM every test skips unless vcan0 and vcan1 exist (scripts/vcan-up.sh vcan0 vcan1,
as root); inside it (EVSIL_VM=1) a missing interface is a failure. Real-time requirements are
judged only on runs where the bench kept real time; when every attempt stalled they are
reported as NOT VERIFIED (xfail, or a failure with EVSIL_VM_STRICT=1), never with a wider limit.

At the end: every test's outcome and duration, the measured figures, what could not be
verified; with EVSIL_VM_RESULTS=FILE also as JSON (scripts/vm/ci.sh prints its summary from it).
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys
import time

import pytest

_HERE = pathlib.Path(__file__).resolve().parent
for p in (_HERE, _HERE.parents[1] / "harness"):  # vmlib; the harness (evsil_harness)
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

import vmlib  # noqa: E402

_RESULTS: list[dict] = []
_BY_ID: dict[str, dict] = {}
_T0 = time.monotonic()


def vcan_missing(ifaces=(vmlib.VCU_IFACE, vmlib.PLANT_IFACE)) -> list[str]:
    return [i for i in ifaces if not os.path.exists(f"/sys/class/net/{i}")]


@pytest.fixture(scope="session")
def vcan():
    """vcan0 and vcan1 are there (skip outside the VM, fail inside), with no can-gw rules left over."""
    missing = vcan_missing()
    if missing:
        msg = (f"{', '.join(missing)} missing: run inside scripts/vm-test.sh, or "
               f"sudo scripts/vcan-up.sh {vmlib.VCU_IFACE} {vmlib.PLANT_IFACE}")
        if vmlib.IN_VM:
            pytest.fail(msg + " (EVSIL_VM=1: the VM always has them)")
        pytest.skip(msg)
    _flush_cangw()
    yield
    _flush_cangw()


def _flush_cangw() -> None:
    if vmlib.IN_VM:  # never touch a host's own gateway rules
        subprocess.run(["cangw", "-F"], capture_output=True, timeout=30)


@pytest.fixture(scope="session")
def evsil(vcan) -> pathlib.Path:
    """The evsil binary (its node binaries next to it)."""
    try:
        for n in ("evsil-plant", "evsil-ecu"):
            vmlib.binary(n)
        return vmlib.binary("evsil")
    except FileNotFoundError as e:
        pytest.fail(str(e))


def pytest_runtest_logreport(report):
    """One entry per test: its outcome, and its time with its share of fixture set-up (the scenarios
    run in module fixtures, so their time shows up on the first test that needs them)."""
    r = _BY_ID.get(report.nodeid)
    if r is None:
        r = _BY_ID[report.nodeid] = {"test": report.nodeid, "outcome": "passed", "seconds": 0.0, "reason": ""}
        _RESULTS.append(r)
    r["seconds"] = round(r["seconds"] + report.duration, 2)
    if report.when == "call" or report.outcome != "passed":
        if r["outcome"] not in ("passed",) and report.when == "teardown":
            return
        outcome = report.outcome
        if hasattr(report, "wasxfail"):
            outcome = "xfailed" if report.skipped else "xpassed"
        elif report.failed and report.when != "call":
            outcome = "error"
        r["outcome"] = outcome
        if report.outcome == "skipped" and isinstance(report.longrepr, tuple):
            r["reason"] = str(report.longrepr[2])
        elif hasattr(report, "wasxfail"):
            r["reason"] = str(report.wasxfail)
        elif report.failed:
            r["reason"] = str(report.longrepr).strip().splitlines()[-1][:300] if report.longrepr else ""


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    tr = terminalreporter
    if _RESULTS:
        tr.section("evsil VM suite: tests (duration in the VM)")
        for r in _RESULTS:
            tr.write_line(f"{r['outcome']:8} {r['seconds']:7.1f} s  {r['test']}"
                          + (f"  -- {r['reason']}" if r["reason"] and r["outcome"] != "passed" else ""))
    harness = sys.modules.get("evsil_harness.measure")
    if vmlib.FIGURES or (harness is not None and harness.FIGURES):
        tr.section("evsil VM suite: measured figures")
        for test, name, value, unit, req in vmlib.FIGURES:
            tr.write_line(f"{test}: {name} = {value} {unit}" + (f" ({req})" if req else ""))
        if harness is not None:
            for test, fig in harness.FIGURES:
                tr.write_line(f"{'ok  ' if fig.ok() else 'MISS'} {test}: {fig}")
            for s in harness.STALLS:
                tr.write_line(f"repeated after a platform stall: {s}")
    if vmlib.NOT_VERIFIED:
        tr.section("evsil VM suite: requirements NOT VERIFIED (the platform missed real time)")
        for s in vmlib.NOT_VERIFIED:
            tr.write_line(s)
    path = os.environ.get("EVSIL_VM_RESULTS")
    if path:
        figures = [{"test": t, "name": n, "value": v, "unit": u, "requirement": q} for t, n, v, u, q in vmlib.FIGURES]
        if harness is not None:
            figures += [{"test": t, "name": f.name, "value": f.value, "unit": f.unit,
                         "requirement": "" if f.limit is None else f"{f.op} {f.limit:g}", "ok": f.ok()}
                        for t, f in harness.FIGURES]
        doc = {"results": _RESULTS, "figures": figures, "not_verified": vmlib.NOT_VERIFIED,
               "stalls": list(harness.STALLS) if harness is not None else [],
               "seconds": round(time.monotonic() - _T0, 1), "exitstatus": int(exitstatus)}
        pathlib.Path(path).write_text(json.dumps(doc, indent=1, default=str))
