"""A message's signals by name, as the DBC defines them (cantools): one home for the client library, the
fault scripts and the gateway, so a misspelt signal is the same clear error everywhere, never a 0 sent."""

from __future__ import annotations

import difflib


def signal_of(msg, name: str):
    """The signal ``name`` of the cantools message ``msg``; a ValueError naming it and the nearest one."""
    for s in msg.signals:
        if s.name == name:
            return s
    names = [s.name for s in msg.signals]
    near = difflib.get_close_matches(name, names, n=1)
    hint = f"did you mean {near[0]}?" if near else f"its signals: {', '.join(names)}"
    raise ValueError(f"{msg.name} has no signal {name!r} ({hint})")


def choice_names(sig) -> list[str]:
    """The names of the signal's value table (``STANDBY``, ``DRIVE``, ...), empty without one."""
    return [str(c) for c in (sig.choices or {}).values()]
