"""evsil_harness: python-can/pytest harness for the evsil bench.

Start the plant and the VCU in real time (:class:`Bench`, or the ``bench``
fixture), watch the bus (:meth:`Bench.expect`), inject faults (the gateway,
:mod:`evsil_harness.faults`, ``scripts/faults/*.py``), and measure reactions
from the recorders' kernel time stamps (:mod:`evsil_harness.measure`).
See docs/faults.md.
"""

from .bench import CRUISE_AFTER_S, DEFAULT_SCENARIO, Bench, load_db, scenario_text
from .canlog import Log, LogError, Record, read_log
from .e2e import Checker, E2eSender, Status, crc, crc8_j1850, protect, with_wrong_crc
from .gateway import GatewayClient
from .observe import PeriodicSender, Watcher, expect
from .paths import HarnessError, binary, dbc_path, root
from .udpbus import EvsilUdpBus, open_bus

__all__ = [
    "Bench", "CRUISE_AFTER_S", "DEFAULT_SCENARIO", "load_db", "scenario_text",
    "Log", "LogError", "Record", "read_log",
    "Checker", "E2eSender", "Status", "crc", "crc8_j1850", "protect", "with_wrong_crc",
    "GatewayClient", "PeriodicSender", "Watcher", "expect",
    "HarnessError", "binary", "dbc_path", "root", "EvsilUdpBus", "open_bus",
]
