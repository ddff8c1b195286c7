"""Where the repository, the DBC and the built binaries are."""

from __future__ import annotations

import os
import pathlib
import shutil

#: The repository root (this file is tests/python/evsil_harness/paths.py).
ROOT = pathlib.Path(__file__).resolve().parents[3]
#: The network definition.
DBC_PATH = ROOT / "dbc" / "evsil.dbc"
#: The fault scripts.
FAULTS_DIR = ROOT / "scripts" / "faults"


class HarnessError(RuntimeError):
    """The bench could not be set up: the message says what is missing and what to do."""


def binary(name: str) -> pathlib.Path:
    """A built binary of the workspace: ``$EVSIL_<NAME>_BIN``, else target/release, else target/debug.

    ``name`` is ``evsil``, ``evsil-plant`` or ``evsil-ecu``.
    """
    env = os.environ.get(f"{name.upper().replace('-', '_')}_BIN")
    candidates = [pathlib.Path(env)] if env else []
    candidates += [ROOT / "target" / "release" / name, ROOT / "target" / "debug" / name]
    for c in candidates:
        if c.is_file() and os.access(c, os.X_OK):
            return c
    raise HarnessError(f"{name} is not built: run `cargo build --release` (or set {name.upper().replace('-', '_')}_BIN)")


def which(tool: str) -> str | None:
    """A system tool on PATH, or None."""
    return shutil.which(tool)
