"""Fixtures of the Python interop tests (python-can, cantools).

Run them as scripts/test.sh does:

    scripts/netns-run .venv/bin/python -m pytest -q tests/python

The UDP tests need the private network namespace of scripts/netns-run
(python-can's udp_multicast joins its group on "any" interface); outside it
they skip and say so. Everything else runs anywhere.
"""

from __future__ import annotations

import os
import pathlib
import select
import signal
import subprocess
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
DBC_PATH = ROOT / "dbc" / "evsil.dbc"

#: python-can's default udp_multicast group and port, what `--bus udp` means.
UDP_GROUP = "239.74.163.2"
UDP_PORT = 43113


def in_private_netns() -> bool:
    """True when loopback is the only network interface (scripts/netns-run)."""
    return interfaces() == ["lo"]


def interfaces() -> list[str]:
    """The network interfaces of this namespace (sysfs may show the host's)."""
    import socket

    try:
        return sorted(name for _, name in socket.if_nameindex())
    except OSError:
        return []


@pytest.fixture(scope="session")
def evsil_bin() -> pathlib.Path:
    """The built evsil binary: $EVSIL_BIN, else target/release/evsil, else target/debug/evsil."""
    env = os.environ.get("EVSIL_BIN")
    candidates = [pathlib.Path(env)] if env else []
    candidates += [ROOT / "target" / "release" / "evsil", ROOT / "target" / "debug" / "evsil"]
    for c in candidates:
        if c.is_file() and os.access(c, os.X_OK):
            return c
    pytest.fail("the evsil binary is not built: run `cargo build --release` (or set EVSIL_BIN)")


@pytest.fixture(scope="session")
def dbc():
    """The network as cantools loads it."""
    import cantools

    return cantools.database.load_file(str(DBC_PATH))


@pytest.fixture
def netns():
    """Skips unless inside the private network namespace."""
    if not in_private_netns():
        pytest.skip(
            "not inside a private network namespace (interfaces: "
            f"{', '.join(interfaces())}): python-can's UDP bus would put multicast "
            "on a real interface; run the suite with scripts/netns-run"
        )


@pytest.fixture
def pycan_bus(netns):
    """A python-can udp_multicast bus on evsil's default group, fresh per test."""
    import can

    bus = can.Bus(interface="udp_multicast", channel=UDP_GROUP, port=UDP_PORT)
    try:
        yield bus
    finally:
        bus.shutdown()


class Evsil:
    """Runs evsil subcommands."""

    def __init__(self, binary: pathlib.Path):
        self.binary = binary

    def run(self, *args: str, input: str | None = None, timeout: float = 30) -> subprocess.CompletedProcess:
        return subprocess.run(
            [str(self.binary), *args], input=input, capture_output=True, text=True, timeout=timeout
        )

    def start_dump(self, *args: str) -> subprocess.Popen:
        """Starts `evsil dump` and returns once it listens (its first stderr line)."""
        p = subprocess.Popen(
            [str(self.binary), "dump", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        assert p.stderr is not None
        ready, _, _ = select.select([p.stderr], [], [], 10)
        line = p.stderr.readline() if ready else ""
        if "listening on" not in line:
            p.kill()
            out, err = p.communicate(timeout=5)
            pytest.fail(f"evsil dump did not start: {line}{err}")
        return p

    @staticmethod
    def finish(p: subprocess.Popen, timeout: float = 10, sig: int | None = None) -> tuple[str, str, int]:
        if sig is not None:
            p.send_signal(sig)
        try:
            out, err = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.send_signal(signal.SIGKILL)
            out, err = p.communicate(timeout=5)
            pytest.fail(f"evsil dump did not stop within {timeout} s: {err}")
        return out, err, p.returncode


@pytest.fixture(scope="session")
def evsil(evsil_bin) -> Evsil:
    return Evsil(evsil_bin)


def candump_frame(msg) -> str:
    """The `ID#DATA` text can-utils writes for a python-can message."""
    if msg.is_error_frame:
        return f"{0x20000000 | msg.arbitration_id:08X}#{bytes(msg.data).hex().upper()}"
    ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    if msg.is_remote_frame:
        return f"{ident}#R{msg.dlc if msg.dlc else ''}"
    return f"{ident}#{bytes(msg.data).hex().upper()}"


def wait_until(pred, timeout: float = 5.0, step: float = 0.01) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step)
    return pred()


# -- the evsil_harness package (harness/evsil_harness): its pytest plugin -----------------------------
# Installed (pip install harness), the package registers the plugin by its pytest11 entry point
# (name "evsil_harness"); here, in the repository, it is registered once, by pytest_addoption below,
# unless the entry point already did (registering it twice would add its options twice).
import sys as _sys  # noqa: E402

_HARNESS = str(ROOT / "harness")
if _HARNESS not in _sys.path:
    _sys.path.insert(0, _HARNESS)

from evsil_harness import plugin as _harness_plugin  # noqa: E402

HARNESS_PLUGIN = "evsil_harness"


def pytest_addoption(parser, pluginmanager):
    if pluginmanager.get_plugin(HARNESS_PLUGIN) is None and not pluginmanager.is_registered(_harness_plugin):
        pluginmanager.register(_harness_plugin, HARNESS_PLUGIN)
