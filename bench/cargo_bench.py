"""Where cargo put a benchmark of tests/benches: the one way bench/macro.py and bench/instructions.py
find the binary they run (cargo's own report, not a guess from file names or times)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


class BuildError(RuntimeError):
    """The benchmark could not be built, or cargo named no executable for it."""


def bench_binary(name: str, env: dict[str, str] | None = None) -> Path:
    """Builds `cargo bench -p evsil-tests --bench NAME` (release) without running it; returns the executable."""
    cmd = ["cargo", "bench", "-q", "-p", "evsil-tests", "--bench", name, "--no-run", "--message-format=json"]
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    if r.returncode != 0:
        raise BuildError(f"{' '.join(cmd)} failed:\n{r.stderr[-2000:]}")
    for line in r.stdout.splitlines():
        try:
            msg = json.loads(line)
        except json.JSONDecodeError:
            continue
        if msg.get("reason") == "compiler-artifact" and msg.get("target", {}).get("name") == name \
                and msg.get("executable"):
            return Path(msg["executable"])
    raise BuildError(f"{' '.join(cmd)} named no {name} executable")
