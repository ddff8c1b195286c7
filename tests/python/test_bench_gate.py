"""The instruction-count gate of bench/instructions.py (issue 18): its verdicts at the edges of the
tolerance, and that the recorded budget is a well-formed measurement of this checkout's engine."""

from __future__ import annotations

import importlib.util
import json
import re

import pytest

from conftest import ROOT

_spec = importlib.util.spec_from_file_location("bench_instructions", ROOT / "bench" / "instructions.py")
gate = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(gate)

BUDGET = {"instructions": 1_000_000_000, "rustc": "rustc 1.95.0", "git": "abc", "recorded_utc": "2026-12-21"}


@pytest.mark.parametrize("measured,verdict", [
    (1_010_000_000, "within"),  # exactly 1 % over: still within
    (1_010_000_001, "over"),
    (990_000_000, "within"),
    (989_999_999, "under"),
])
def test_the_gate_fails_only_beyond_the_tolerance(measured, verdict):
    got = gate.judge(measured, BUDGET, "rustc 1.95.0")
    assert got["verdict"] == verdict, got
    assert f"{measured:,} instructions" in got["text"]
    assert ("--update" in got["text"]) == (verdict == "under")
    assert "compiler change" not in got["text"]


def test_a_different_compiler_is_named_and_a_missing_budget_asks_for_one():
    assert "a compiler change moves the count" in gate.judge(10**9, BUDGET, "rustc 1.96.0")["text"]
    got = gate.judge(10**9, None, "rustc 1.95.0")
    assert got["verdict"] == "no budget" and "--update" in got["text"]


def test_the_recorded_budget_is_readable_and_plausible():
    b = gate.load_budget()
    assert b is not None, "bench/instructions.json missing: python3 bench/instructions.py --update"
    # CLTC-P is 180 000 ticks, run twice (warm-up and one timed run): some thousands of
    # instructions per tick, not some hundreds and not a million.
    per_tick = b["instructions"] / (2 * 180_000)
    assert 2_000 < per_tick < 200_000, per_tick
    # No path of the machine it was measured on (only paths inside the repository).
    assert b["rustc"].startswith("rustc ") and not re.search(r'(^|[\s"])/', json.dumps(b)), b


def test_an_unreadable_budget_is_a_clear_error(tmp_path):
    bad = tmp_path / "instructions.json"
    bad.write_text("{ not json")
    with pytest.raises(gate.GateError, match="unreadable budget.*--update"):
        gate.load_budget(bad)
