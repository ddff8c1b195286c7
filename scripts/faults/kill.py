#!/usr/bin/env python3
"""kill: SIGKILL an evsil node, optionally start a command again after a pause.
    scripts/faults/kill.py PID --restart-after 0.3 -- target/release/evsil-ecu --realtime --start-at-ns T ...

Everything after the first `--` is the command (checked to exist before anything is killed), started in a
session of its own with stdin from /dev/null and its output discarded (--restart-log FILE: appended there).
PIDs <= 1 are always refused, a process not named evsil-* without --force.

Inside scripts/netns-run for UDP buses. Prints one JSON summary line. See docs/faults.md.
"""

import _harness  # noqa: F401

from evsil_harness.faults import cli

raise SystemExit(cli("kill"))
