"""The pytest plugin of evsil_harness, registered by the ``pytest11`` entry point of the package
(``pip install <repo>/harness``; in the repository, tests/python/conftest.py registers it).

Fixtures: ``bench`` (start a bench: ``b = bench(topology="gateway", scenario={...})``; stopped at
teardown), ``bench_db`` (the DBC in cantools), ``bench_transport`` (skips where the bus cannot run).
Options: ``--evsil-root DIR`` (the evsil checkout: its ``dbc/evsil.dbc``, ``scripts/``, ``target/``)
and ``--evsil-bin DIR`` (where ``evsil``, ``evsil-plant``, ``evsil-ecu`` are); without them
``EVSIL_ROOT`` / ``EVSIL_BIN_DIR``, else the repository the package came from (see
:mod:`evsil_harness.paths`).
"""

from __future__ import annotations

from . import paths
from .fixtures import bench, bench_db, bench_transport, pytest_terminal_summary  # noqa: F401


def pytest_addoption(parser):
    g = parser.getgroup("evsil", "evsil bench (evsil_harness)")
    g.addoption("--evsil-root", metavar="DIR", default=None,
                help=f"the evsil repository (default: ${paths.ENV_ROOT}, else the one evsil_harness came from)")
    g.addoption("--evsil-bin", metavar="DIR", default=None,
                help=f"folder of the evsil, evsil-plant and evsil-ecu binaries (default: ${paths.ENV_BIN_DIR}, "
                     "else target/release of the repository)")


def pytest_configure(config):
    paths.configure(root=config.getoption("--evsil-root"), bin_dir=config.getoption("--evsil-bin"))


def pytest_report_header(config):
    try:
        root, how = paths.root_and_origin()
    except paths.HarnessError as e:
        return [f"evsil: {e}"]
    lines = [f"evsil: repository {root} (from {how})"]
    lacking = paths.missing()
    if lacking:
        lines += [f"evsil: {m}" for m in lacking]
    else:
        lines.append(f"evsil: binaries in {paths.binary('evsil-plant').parent}")
    return lines
