#!/usr/bin/env python3
"""evsil's macro benchmarks, run by scripts/bench.sh; writes results.json and results.md into --out.

Each comparison is measured side by side in the same run, on the same machine, whose CPU, cores,
kernel and load go into the results:

1. engine   in-process CLTC-P (the plant, the VCU, every frame encoded, E2E-protected and decoded)
            per simulated second against FASTSim 3 (bench/fastsim), with a profile of where the
            time goes (perf, else callgrind);
2. lockstep CLTC-P over the UDP bus in lockstep (`evsil run cltc`, recorder included): wall time,
            ratio to real time, system calls and context switches per tick, and the two nodes
            without the recorder;
3. realtime 60 s (10 s with --quick) of NEDC in real time, idle and with both cores loaded by
            CPU hogs, with and without --rt: tick lateness against the 10 ms grid (p50/p99/max)
            and deadline misses per process, from the exit reports;
4. latency  loop latency from the real-time logs: the plant's MCU_State of tick k, the VCU's
            VCU_MotorCmd answering it, the plant tick that applies it (ticks and microseconds);
5. memory   peak RSS of every process, and RSS sampled from /proc over range-cltc in lockstep
            (the battery from full to SOC_min; --quick: one hour of driving).
6. sweep    points per second of `evsil sweep` on 1..all cores and on a local Ray.
7. instructions  the CLTC-P engine's instruction count (callgrind) against bench/instructions.json:
            the gate that does not move with the machine's load (bench/instructions.py).

Python standard library only. Usage (from the repository root, after `cargo build --release`):

    python3 bench/macro.py [--quick] [--only engine,lockstep,...] [--out DIR] [--merge] [--gate]

By default the results go to bench/out/ (gitignored, beside the run folders); the project's
committed figures, bench/results.json and bench/results.md, are refreshed only on request:
`--out bench` (with --only, together with --merge, so the other sections are kept).

Results are written after every section (marked partial until the last one is done), so an
interrupted run (Ctrl-C, SIGTERM, SIGHUP) keeps what it measured; the busy loops of section 3
die with the bench. At the end a verdict table (target, measured, met) goes to stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shlex
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import cargo_bench  # bench/cargo_bench.py, beside this file (a script's directory is on sys.path)

ROOT = Path(__file__).resolve().parents[1]
TARGET = ROOT / "target" / "release"
EVSIL = TARGET / "evsil"
PLANT = TARGET / "evsil-plant"
ECU = TARGET / "evsil-ecu"
FASTSIM = ROOT / "bench" / "fastsim"
BENCHES = ("engine", "lockstep", "realtime", "latency", "memory", "sweep", "instructions")
#: Where results.json/.md and the run folders go unless --out says otherwise (gitignored).
DEFAULT_OUT = ROOT / "bench" / "out"
#: Where the project's committed figures are (written only with an explicit --out bench).
COMMITTED_OUT = ROOT / "bench"

# Targets from the task (and the project's README).
# Issue 18: an evsil tick (plant, VCU, network) costs at most a tenth of a FASTSim step at the same
# 10 ms step (FASTSim's walk() over CLTC-P resampled to 10 ms), measured side by side in one run.
TARGET_TICK_OVER_FASTSIM_STEP = 0.1
TARGET_LOCKSTEP_S = 18.0  # CLTC-P (1800 s) in 18 s or less: 100x real time
# Proposed for issue 18: a lockstep tick with the recorder <= this many round trips of the same
# ping-pong in the tick's own shape with a listener (the floor of the exchange), same run.
SHAPED_FLOOR_FACTOR = 2.0
TARGET_P99_US = 200.0  # real time, idle
# Issue 18: idle max lateness within 0.5 ms of what `evsil tickprobe` measures at the same time.
TARGET_MAX_OVER_PROBE_US = 500.0
JUDGE_BELOW_STEAL_PCT = 1.0  # real time: proposed in issue 18, a run is judged only below this steal
TARGET_LATENCY_TICKS = 2
TARGET_RSS_KB = 20 * 1024
GROWTH_LIMIT_KB = 256  # "no growth": at most 64 pages between the end of warm-up and the end


class BenchError(RuntimeError):
    """A benchmark could not run (missing binary, failed run)."""


def log(msg: str) -> None:
    print(f"[bench] {msg}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------------------------
# Interruption: SIGINT, SIGTERM and SIGHUP stop the bench the same way, and nothing it started
# outlives it.

#: The signal that interrupted the run (None while it runs).
INTERRUPTED: dict[str, int | None] = {"signal": None}
#: Processes started with Popen that may still run when the bench is interrupted (the busy
#: loops, the tick probe, the run being watched, a node): ended by end_children().
_CHILDREN: list[subprocess.Popen] = []


def _interrupt(signum: int, _frame: Any) -> None:
    """SIGINT, SIGTERM, SIGHUP: a KeyboardInterrupt, once (the clean-up it starts is bounded and
    should not be cut short by a second Ctrl-C)."""
    if INTERRUPTED["signal"] is None:
        INTERRUPTED["signal"] = signum
        raise KeyboardInterrupt


def install_signal_handlers() -> None:
    for sig_ in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig_, _interrupt)


def _die_with_parent(parent: int) -> Any:
    """A preexec_fn: the child gets SIGKILL when the bench dies, however it dies (SIGKILL
    included): prctl(PR_SET_PDEATHSIG). Linux only; elsewhere a no-op (end_children() remains)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
    except (OSError, AttributeError):
        return None
    PR_SET_PDEATHSIG = 1

    def preexec() -> None:
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != parent:  # the bench died before prctl: no signal would come
            os._exit(1)
    return preexec


def track(p: subprocess.Popen) -> subprocess.Popen:
    """Registers a child for end_children() (the finished ones are forgotten here)."""
    _CHILDREN[:] = [c for c in _CHILDREN if c.returncode is None and c.poll() is None]
    _CHILDREN.append(p)
    return p


def end_children(grace_s: float = 3.0) -> None:
    """SIGTERM to every tracked process still running, SIGKILL after `grace_s`."""
    alive = [p for p in _CHILDREN if p.poll() is None]
    for p in alive:
        try:
            p.send_signal(signal.SIGTERM)
        except OSError:
            pass
    deadline = time.monotonic() + grace_s
    for p in alive:
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
    _CHILDREN[:] = [p for p in _CHILDREN if p.poll() is None]


# ---------------------------------------------------------------------------------------------
# Machine, processes, files


def loadavg() -> list[float]:
    try:
        return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]
    except OSError:
        return []


def machine() -> dict[str, Any]:
    info: dict[str, Any] = {
        "kernel": platform.release(),
        "kernel_version": platform.version(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "loadavg_1_5_15": loadavg(),
        "python": platform.python_version(),
    }
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu_model"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                info["mem_total_mb"] = int(line.split()[1]) // 1024
    except OSError:
        pass
    virt = subprocess.run(["systemd-detect-virt"], capture_output=True, text=True) if shutil.which(
        "systemd-detect-virt"
    ) else None
    if virt is not None and virt.returncode == 0:
        info["virtualization"] = virt.stdout.strip()
    for tool, args in (("rustc", ["--version"]), ("git", ["-C", str(ROOT), "rev-parse", "--short", "HEAD"])):
        if shutil.which(tool):
            r = subprocess.run([tool, *args], capture_output=True, text=True)
            info[tool] = r.stdout.strip()
    if shutil.which("git"):
        r = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True)
        info["git_dirty"] = bool(r.stdout.strip())
    return info


def env_with_cycles() -> dict[str, str]:
    env = dict(os.environ)
    # CLTC-P is built into evsil; extra folders, if any, absolute: cargo runs benches in the package folder.
    cycles = env.get("EVSIL_CYCLE_PATH", "")
    if cycles:
        env["EVSIL_CYCLE_PATH"] = ":".join(str(Path(p).resolve()) for p in cycles.split(":") if p)
    env.pop("EVSIL_BUS", None)
    env.pop("EVSIL_BENCH_LAUNCHER", None)  # scripts/bench.sh's note to macro.py, not to the runs
    return env


def private_bus(slot: int) -> str:
    """A UDP group and port of this benchmark alone: other runs on the machine use the default."""
    pid = os.getpid()
    return f"udp:239.74.170.{1 + (pid + slot) % 250}:{45000 + (pid * 7 + slot) % 15000}"


def median(xs: list[float]) -> float | None:
    return statistics.median(xs) if xs else None


def pct(xs: list[float], q: float) -> float | None:
    if not xs:
        return None
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * (len(s) - 1) + 0.5))]


def children(pid: int) -> list[int]:
    out: list[int] = []
    try:
        for t in os.listdir(f"/proc/{pid}/task"):
            out += [int(x) for x in Path(f"/proc/{pid}/task/{t}/children").read_text().split()]
    except OSError:
        pass
    return out


def proc_sample(pid: int) -> dict[str, Any] | None:
    """Name, CPU seconds (all threads), RSS and context switches (all threads) of a process."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        name = stat[stat.index("(") + 1: stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2:].split()
        tck = os.sysconf("SC_CLK_TCK")
        status = Path(f"/proc/{pid}/status").read_text()
        kv = {line.split(":", 1)[0]: line.split(":", 1)[1].strip() for line in status.splitlines() if ":" in line}
        vol = invol = 0
        for t in os.listdir(f"/proc/{pid}/task"):
            ts = Path(f"/proc/{pid}/task/{t}/status").read_text()
            for line in ts.splitlines():
                if line.startswith("voluntary_ctxt_switches"):
                    vol += int(line.split()[1])
                elif line.startswith("nonvoluntary_ctxt_switches"):
                    invol += int(line.split()[1])
        return {
            "name": name,
            "cpu_s": (int(fields[11]) + int(fields[12])) / tck,
            "rss_kb": int(kv.get("VmRSS", "0 kB").split()[0]),
            "hwm_kb": int(kv.get("VmHWM", "0 kB").split()[0]),
            "voluntary_cs": vol,
            "involuntary_cs": invol,
        }
    except (OSError, ValueError, IndexError):
        return None


def watched(cmd: list[str], env: dict[str, str], log_path: Path, period_s: float = 0.25,
            timeout_s: float = 3600.0, rss_series: bool = False) -> dict[str, Any]:
    """Runs `cmd`, sampling it and its children from /proc; returns wall time, exit code and,
    per process name, the last sample (and an RSS series if asked)."""
    t0 = time.monotonic()
    with log_path.open("w") as logf:
        p = track(subprocess.Popen(cmd, env=env, stdout=logf, stderr=subprocess.STDOUT, cwd=ROOT))
        last: dict[int, dict[str, Any]] = {}
        series: dict[str, list[tuple[float, int]]] = {}
        while p.poll() is None:
            for pid in [p.pid, *children(p.pid)]:
                s = proc_sample(pid)
                if s:
                    # A process that just exited reads as a zombie (no memory): keep the highest seen.
                    prev = last.get(pid)
                    if prev:
                        s["hwm_kb"] = max(s["hwm_kb"], prev["hwm_kb"])
                        s["cpu_s"] = max(s["cpu_s"], prev["cpu_s"])
                        s["voluntary_cs"] = max(s["voluntary_cs"], prev["voluntary_cs"])
                        s["involuntary_cs"] = max(s["involuntary_cs"], prev["involuntary_cs"])
                    last[pid] = s
                    if rss_series:
                        series.setdefault(s["name"], []).append((time.monotonic() - t0, s["rss_kb"]))
            if time.monotonic() - t0 > timeout_s:
                p.kill()
                raise BenchError(f"{' '.join(cmd)} took more than {timeout_s} s (log: {log_path})")
            time.sleep(period_s)
    wall = time.monotonic() - t0
    procs = {s["name"]: s for s in last.values()}
    return {"wall_s": wall, "returncode": p.returncode, "procs": procs, "rss_series": series}


#: --keep-logs: the run folders the bench keeps (scenario, summary, reports, plots) keep their
#: bus.log and trace.csv too. Otherwise those are deleted once the figures are taken from them
#: (a CLTC-P run's bus.log is about 70 MB and nothing reads it afterwards; the latency section
#: reads the real-time and lockstep logs, so they go at the end of the bench).
KEEP_LOGS = False
BIG_FILES = ("bus.log", "trace.csv")
#: The run folders the bench makes under --raw (only these are pruned: --raw may hold others).
RUN_PREFIXES = ("run-mem-", "lockstep-", "rt-", "range-cltc")


def drop_logs(run_dir: Path) -> None:
    """Deletes the big files of a run folder whose figures are taken (unless --keep-logs)."""
    if KEEP_LOGS:
        return
    for name in BIG_FILES:
        (run_dir / name).unlink(missing_ok=True)


def prune_runs(raw: Path) -> None:
    """drop_logs() on every run folder of the bench under `raw` (at the end, or when interrupted)."""
    if KEEP_LOGS or not raw.is_dir():
        return
    for d in raw.iterdir():
        if d.is_dir() and d.name.startswith(RUN_PREFIXES):
            drop_logs(d)


def read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise BenchError(f"cannot read {path}: {e}") from e


def evsil_run(scenario: str, out: Path, logs: Path, extra: list[str], env: dict[str, str],
              rss_series: bool = False, timeout_s: float = 3600.0) -> dict[str, Any]:
    if out.exists():
        shutil.rmtree(out)
    cmd = [str(EVSIL), "run", scenario, "--quiet", "--out", str(out), *extra]
    r = watched(cmd, env, logs / f"{out.name}.log", rss_series=rss_series, timeout_s=timeout_s)
    if not (out / "summary.json").exists():
        raise BenchError(f"{' '.join(cmd)} wrote no summary (exit {r['returncode']}, log {logs / (out.name + '.log')})")
    r["summary"] = read_json(out / "summary.json")
    for node in ("plant", "vcu"):
        p = out / f"{node}.json"
        r[node] = read_json(p) if p.exists() else None
    r["cmd"] = " ".join(cmd)
    return r


# ---------------------------------------------------------------------------------------------
# 1. In-process engine against FASTSim


def cargo_engine_bench(args: list[str], env: dict[str, str], logs: Path) -> tuple[str, str]:
    """Runs tests/benches/engine.rs through cargo; returns its stdout and the binary it ran."""
    cmd = ["cargo", "bench", "-q", "-p", "evsil-tests", "--bench", "engine", "--", *args]
    r = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True)
    (logs / "engine-bench.log").write_text(r.stderr)
    if r.returncode != 0:
        raise BenchError(f"{' '.join(cmd)} failed: {r.stderr[-2000:]}")
    # The binary cargo just built (for the profile), as cargo names it.
    try:
        binary = str(cargo_bench.bench_binary("engine", env))
    except cargo_bench.BuildError as e:
        log(f"engine benchmark: {e}")
        binary = ""
    return r.stdout, binary


SYMBOL_PARTS = (
    ("plant model (RK4, motor, battery, lookups)", ("evsil_plant::plant", "evsil_plant::motor", "evsil_plant::battery",
                                                   "evsil_plant::lookup", "evsil_plant::vehicle", "evsil_plant::road",
                                                   "evsil_plant::drivetrain", "libm", "__atan", "__sincos", "__sin", "__cos")),
    ("plant node (MCU/BMS/ESC: checks, policies, frames)", ("evsil_plant::node", "<evsil_plant::node")),
    ("VCU (step and node)", ("evsil_ecu", "<evsil_ecu")),
    ("E2E (CRC, counters)", ("evsil_dbc::e2e",)),
    ("SecOC (AES-128-CMAC, freshness)", ("evsil_dbc::secoc", "<aes::", "aes::", "evsil_dbc::node::send_auth")),
    ("codecs (encode, decode, frames)", ("evsil_dbc::signal", "evsil_dbc::msg", "<evsil_dbc::msg", "evsil_dbc::frame",
                                        "<evsil_dbc::frame", "__memmove", "__memcpy", "__memset")),
    ("engine loop and tick timing", ("evsil_node", "__vdso", "clock_gettime", "hdrhistogram", "std::time")),
)


def profile_engine(binary: str, env: dict[str, str], raw: Path, logs: Path) -> dict[str, Any]:
    """Where the time of the in-process engine goes, by component: perf if it can sample, else callgrind."""
    if not binary or not Path(binary).exists():
        return {"tool": None, "note": "engine bench binary not found"}
    scenario = str(ROOT / "scenarios" / "cltc.toml")
    run = [binary, "--scenario", scenario, "--repeat", "3", "--engine-only"]
    symbols: list[tuple[float, str]] = []
    tool = None
    if shutil.which("perf"):
        data = raw / "engine.perf.data"
        r = subprocess.run(["perf", "record", "-F", "1999", "-o", str(data), "--", *run], env=env,
                           cwd=ROOT / "tests", capture_output=True, text=True)
        if r.returncode == 0:
            rep = subprocess.run(["perf", "report", "-i", str(data), "--no-children", "--sort", "symbol",
                                  "--stdio", "--percent-limit", "0.01"], capture_output=True, text=True)
            for line in rep.stdout.splitlines():
                m = re.match(r"\s*([0-9.]+)%\s+\[[.k]\]\s+(.*)", line)
                if m:
                    symbols.append((float(m.group(1)), m.group(2).strip()))
            tool = "perf record -F 1999 (cpu-clock)"
        (logs / "perf.log").write_text(r.stderr)
    if not symbols and shutil.which("valgrind"):
        # Callgrind is ~50x slower: profile one minute of the cycle.
        short = raw / "cltc-60s.toml"
        short.write_text("duration = 60.0\n" + (ROOT / "scenarios" / "cltc.toml").read_text())
        out = raw / "callgrind.out"
        r = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", binary,
                            "--scenario", str(short), "--repeat", "1", "--engine-only"], env=env,
                           cwd=ROOT / "tests", capture_output=True, text=True)
        if r.returncode == 0 and shutil.which("callgrind_annotate"):
            ann = subprocess.run(["callgrind_annotate", str(out)], capture_output=True, text=True).stdout
            total = None
            for line in ann.splitlines():
                m = re.match(r"\s*([\d,]+)\s+\(\s*([\d.]+)%\)\s+(\S.*?)(?:\s\[.*\])?$", line)
                if m and total is not None:
                    symbols.append((float(m.group(2)), m.group(3).split(":", 1)[-1]))
                if "PROGRAM TOTALS" in line:
                    total = line
            tool = "valgrind --tool=callgrind (instructions)"
    if not symbols:
        return {"tool": None, "note": "neither perf nor callgrind could profile on this machine"}
    parts: dict[str, float] = {name: 0.0 for name, _ in SYMBOL_PARTS}
    parts["other"] = 0.0
    for share, sym in symbols:
        for name, prefixes in SYMBOL_PARTS:
            if any(p in sym for p in prefixes):
                parts[name] += share
                break
        else:
            parts["other"] += share
    return {
        "tool": tool,
        "command": " ".join(run),
        "parts_pct": {k: round(v, 1) for k, v in parts.items()},
        "top_symbols": [{"pct": s, "symbol": n[:160]} for s, n in symbols[:15]],
    }


def bench_engine(quick: bool, env: dict[str, str], raw: Path, logs: Path) -> dict[str, Any]:
    repeat = 5 if quick else 20
    log(f"1. in-process CLTC-P: evsil engine ({repeat} runs after a warm-up)")
    out_json = raw / "evsil_engine.json"
    _, binary = cargo_engine_bench(["--scenario", str(ROOT / "scenarios" / "cltc.toml"), "--repeat", str(repeat),
                                    "--json", str(out_json)], env, logs)
    evsil = read_json(out_json)

    log("1. FASTSim 3 over the same CLTC-P")
    fastsim: dict[str, Any] | None = None
    fastsim_nohist: dict[str, Any] | None = None
    fastsim_10ms: dict[str, Any] | None = None
    fastsim_10ms_nohist: dict[str, Any] | None = None
    evsil_after: dict[str, Any] | None = None
    fast_note = None
    setup = subprocess.run([str(FASTSIM / "setup.sh")], capture_output=True, text=True)
    if setup.returncode != 0:
        fast_note = f"bench/fastsim/setup.sh failed: {setup.stderr.strip()[-500:]}"
    else:
        py = FASTSIM / ".venv" / "bin" / "python"
        cycle = ROOT / "ecu" / "cycles" / "cltc_p.csv"
        for variant, extra in (("default", []), ("no_history", ["--no-history"]),
                               ("step_10ms", ["--step-s", "0.01"]),
                               ("step_10ms_no_history", ["--step-s", "0.01", "--no-history"])):
            out = raw / f"fastsim_cltc_{variant}.json"
            # 1 s steps: 1800 per run, so more runs; 10 ms: 180 000 steps per run, like evsil's.
            n = repeat if variant == "default" else repeat * 5 if variant == "no_history" else max(3, repeat // 2)
            r = subprocess.run([str(py), str(FASTSIM / "fastsim_cltc.py"), "--cycle", str(cycle),
                                "--repeat", str(n), "--json", str(out),
                                *extra], env=env, capture_output=True, text=True)
            (logs / f"fastsim-{variant}.log").write_text(r.stderr)
            if r.returncode != 0:
                fast_note = f"fastsim_cltc.py failed: {r.stderr.strip()[-500:]}"
                break
            if variant == "default":
                fastsim = read_json(out)
            elif variant == "no_history":
                fastsim_nohist = read_json(out)
            elif variant == "step_10ms":
                fastsim_10ms = read_json(out)
            else:
                fastsim_10ms_nohist = read_json(out)

    log("1. evsil engine again (the FASTSim runs took their turn in between)")
    out_json2 = raw / "evsil_engine_after.json"
    cargo_engine_bench(["--scenario", str(ROOT / "scenarios" / "cltc.toml"), "--repeat", str(repeat),
                        "--json", str(out_json2)], env, logs)
    evsil_after = read_json(out_json2)

    log("1. evsil run cltc --bus mem (the whole command: engine, bus.log, analysis, plots)")
    runs = []
    for i in range(2 if quick else 3):
        r = evsil_run("cltc", raw / f"run-mem-{i}", logs, ["--bus", "mem"], env)
        drop_logs(raw / f"run-mem-{i}")
        runs.append({"process_wall_s": r["wall_s"], "engine_and_log_s": r["summary"]["wall_time_s"],
                     "engine_time_s": r["summary"].get("engine_time_s")})

    log("1. profile of the engine")
    prof = profile_engine(binary, env, raw, logs)

    sim_s = evsil["sim_seconds"]
    res: dict[str, Any] = {
        "scenario": "cltc (CLTC-P, 1800 s, 10 ms ticks)",
        "evsil_engine": {
            "what": "plant + VCU + every frame encoded, E2E protected, passed in memory, checked and decoded",
            "ticks": evsil["ticks"],
            "steps_per_sim_second": round(1.0 / evsil["tick_s"]),
            "rk4_steps_per_tick": max(1, round(evsil["tick_s"] / evsil["sub_step_s"])),
            "repeat": evsil["repeat"],
            "wall_ms": evsil["engine_ms"],
            "cpu_ms": evsil["engine_cpu_ms"],
            "us_per_sim_second_median": evsil["engine_us_per_sim_second_median"],
            "ns_per_tick_median": evsil["engine_ns_per_tick_median"],
            "realtime_factor_median": evsil["engine_realtime_factor_median"],
            "frames_per_tick": evsil["frames"] / max(1, evsil["ticks"]),
            "frames_hash": evsil["frames_hash"],
            "ns_per_tick_median_after_fastsim":
                evsil_after["engine_ns_per_tick_median"] if evsil_after else None,
        },
        "evsil_plant_only": {
            "what": "Plant::step over the inputs the engine applied (the vehicle model alone, like FASTSim's walk)",
            "wall_ms": evsil["plant_only_ms"],
            "cpu_ms": evsil["plant_only_cpu_ms"],
            "us_per_sim_second_median": evsil["plant_only_us_per_sim_second_median"],
            "ns_per_step_median": evsil["plant_only_ns_per_step_median"],
            "distance_km": evsil["plant_only_distance_m"] / 1000.0,
        },
        "evsil_run_mem": {
            "command": "evsil run cltc --bus mem --quiet",
            "runs": runs,
            "process_wall_s_median": median([r["process_wall_s"] for r in runs]),
            "engine_and_log_s_median": median([r["engine_and_log_s"] for r in runs]),
            "engine_time_s_median": median([r["engine_time_s"] for r in runs if r["engine_time_s"] is not None]),
        },
        "rust_backtrace_env": evsil.get("rust_backtrace_env"),
        "profile": prof,
    }
    if fastsim:
        f_us = fastsim["walk_us_per_sim_second_median"]
        e_us = res["evsil_engine"]["us_per_sim_second_median"]
        p_us = res["evsil_plant_only"]["us_per_sim_second_median"]
        res["fastsim"] = {
            "version": fastsim["fastsim_version"],
            "vehicle": fastsim["vehicle"]["name"],
            "steps": fastsim["steps"],
            "step_s": fastsim["step_s"],
            "walk_ms": fastsim["walk_ms"],
            "us_per_sim_second_median": f_us,
            "us_per_step_median": fastsim["walk_us_per_step_median"],
            "no_history_us_per_sim_second_median":
                fastsim_nohist["walk_us_per_sim_second_median"] if fastsim_nohist else None,
            "rust_backtrace_env": fastsim["rust_backtrace_env"],
            "distance_km": fastsim["result"]["distance_km"],
            "consumption_kwh_per_100km": fastsim["result"]["consumption_kwh_per_100km"],
        }
        tick_ns = [evsil["engine_ns_per_tick_median"]]
        if evsil_after:
            tick_ns.append(evsil_after["engine_ns_per_tick_median"])
        # The better of the two evsil runs around the FASTSim runs: both saw the same machine.
        tick_us = min(tick_ns) / 1e3
        res["comparison"] = {
            "fastsim_over_evsil_engine_per_sim_second": f_us / e_us,
            "fastsim_over_evsil_plant_per_sim_second": f_us / p_us,
            "fastsim_step_over_evsil_tick": fastsim["walk_us_per_step_median"] * 1e3 / evsil["engine_ns_per_tick_median"],
            "fastsim_step_over_evsil_plant_step":
                fastsim["walk_us_per_step_median"] * 1e3 / evsil["plant_only_ns_per_step_median"],
        }
        if fastsim_10ms:
            f10 = fastsim_10ms["walk_us_per_step_median"]
            res["fastsim_10ms"] = {
                "steps": fastsim_10ms["steps"],
                "step_s": fastsim_10ms["step_s"],
                "walk_ms": fastsim_10ms["walk_ms"],
                "us_per_step_median": f10,
                "us_per_sim_second_median": fastsim_10ms["walk_us_per_sim_second_median"],
                "no_history_us_per_step_median":
                    fastsim_10ms_nohist["walk_us_per_step_median"] if fastsim_10ms_nohist else None,
                "distance_km": fastsim_10ms["result"]["distance_km"],
                "consumption_kwh_per_100km": fastsim_10ms["result"]["consumption_kwh_per_100km"],
            }
            ratio = tick_us / f10
            res["comparison"].update({
                "evsil_tick_us": tick_us,
                "evsil_tick_over_fastsim_10ms_step": ratio,
                "evsil_plant_step_over_fastsim_10ms_step": evsil["plant_only_ns_per_step_median"] / 1e3 / f10,
                "target": f"evsil tick <= {TARGET_TICK_OVER_FASTSIM_STEP} x FASTSim step at 10 ms",
                "target_met": ratio <= TARGET_TICK_OVER_FASTSIM_STEP,
                "short_by_factor": ratio / TARGET_TICK_OVER_FASTSIM_STEP,
            })
    else:
        res["fastsim"] = {"note": fast_note}
    return res


# ---------------------------------------------------------------------------------------------
# 6. Sweeps: points per second on 1..all cores, and on a local Ray


SWEEP_KP = ["0.2", "0.3", "0.5", "0.7", "1", "1.5", "2", "3"]


def bench_instructions() -> dict[str, Any]:
    """7. The engine's instruction count against its budget (bench/instructions.py)."""
    import instructions  # bench/instructions.py, beside this file

    if shutil.which("valgrind") is None:
        log("7. instruction count: skipped, valgrind not found")
        return {"skipped": "valgrind not found (Debian: apt-get install valgrind)"}
    log("7. instruction count of the CLTC-P engine under callgrind (about 80 s)")
    try:
        res = instructions.measure()
    except instructions.GateError as e:
        raise BenchError(str(e)) from e
    return res


def bench_sweep(quick: bool, env: dict[str, str], raw: Path, logs: Path) -> dict[str, Any]:
    cores = os.cpu_count() or 1
    kp = SWEEP_KP[:4] if quick else SWEEP_KP
    base = [str(EVSIL), "sweep", "nedc", "--set", "driver.kp=" + ",".join(kp), "--quiet"]
    rows = []
    jobs_list = sorted({1, cores} | ({2} if cores >= 2 else set()))
    for jobs in jobs_list:
        for rep in range(1 if quick else 2):
            # Interleaved, in turns: every point's whole run directory, and only its summary
            # (--keep summary), the order swapped each repetition.
            for keep in ("all", "summary") if rep % 2 == 0 else ("summary", "all"):
                out = raw / f"sweep-j{jobs}-{keep}-{rep}"
                shutil.rmtree(out, ignore_errors=True)
                log(f"6. evsil sweep nedc ({len(kp)} points) --jobs {jobs} --keep {keep}")
                t0 = time.perf_counter()
                r = subprocess.run([*base, "--jobs", str(jobs), "--keep", keep, "--out", str(out)], env=env,
                                   capture_output=True, text=True)
                wall = time.perf_counter() - t0
                (logs / f"sweep-j{jobs}-{keep}-{rep}.log").write_text(r.stderr)
                if r.returncode != 0:
                    raise BenchError(f"evsil sweep --jobs {jobs} --keep {keep} failed: {r.stderr.strip()[-400:]}")
                rows.append({"runner": "threads", "jobs": jobs, "keep": keep, "wall_s": wall, "points": len(kp),
                             "disk_bytes": dir_bytes(out)})
                shutil.rmtree(out, ignore_errors=True)
    ray_py = ROOT / ".venv" / "bin" / "python"
    ray_note = None
    if ray_py.exists() and subprocess.run([str(ray_py), "-c", "import ray"], capture_output=True).returncode == 0:
        out = raw / "sweep-ray-local"
        shutil.rmtree(out, ignore_errors=True)
        log(f"6. evsil sweep nedc ({len(kp)} points) --ray local (Ray start included)")
        t0 = time.perf_counter()
        r = subprocess.run([*base, "--jobs", str(cores), "--ray", "local", "--ray-python", str(ray_py),
                            "--out", str(out)], env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        (logs / "sweep-ray-local.log").write_text(r.stderr)
        if r.returncode == 0:
            rows.append({"runner": "ray local", "jobs": cores, "keep": "summary (workers)", "wall_s": wall,
                         "points": len(kp), "disk_bytes": dir_bytes(out)})
        else:
            ray_note = f"--ray local failed: {r.stderr.strip()[-400:]}"
        shutil.rmtree(out, ignore_errors=True)
    else:
        ray_note = "no .venv with ray (scripts/setup.sh): Ray not measured"
    by_jobs: dict[str, dict[int, list[float]]] = {}
    for row in rows:
        row["points_per_s"] = row["points"] / row["wall_s"]
        if row["runner"] == "threads":
            by_jobs.setdefault(row["keep"], {}).setdefault(row["jobs"], []).append(row["wall_s"])
    best = {j: min(w) for j, w in by_jobs.get("all", {}).items()}
    best_summary = {j: min(w) for j, w in by_jobs.get("summary", {}).items()}
    one = best.get(1)
    return {
        "command": " ".join(base[1:]).replace(",".join(kp), f"<{len(kp)} values>") + " --jobs N --keep all|summary",
        "what": "each point a whole evsil run nedc --bus mem (1180 s simulated): engine, summary and report.md, "
                "with --keep all also bus.log, trace.csv and plots",
        "cores": cores,
        "runs": rows,
        "best_wall_s_by_jobs": best,
        "best_wall_s_by_jobs_keep_summary": best_summary,
        "points_per_s_all_cores": len(kp) / best[cores] if cores in best else None,
        "points_per_s_all_cores_keep_summary": len(kp) / best_summary[cores] if cores in best_summary else None,
        "scaling_1_to_all": one / best[cores] if one and cores in best else None,
        "ray_note": ray_note,
    }


def dir_bytes(path: Path) -> int:
    """Bytes of the files under ``path`` (what a sweep left on disk)."""
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.exists() else 0


# ---------------------------------------------------------------------------------------------
# 2. Lockstep over UDP


def strace_counts(env: dict[str, str], raw: Path, logs: Path, bus: str,
                  name: str = "strace") -> dict[str, Any] | None:
    """System calls per tick of a 100 s NEDC lockstep run (10 001 ticks), all three processes."""
    if not shutil.which("strace"):
        return None
    out = raw / f"{name}.txt"
    run_dir = raw / f"lockstep-{name}"
    if run_dir.exists():
        shutil.rmtree(run_dir)
    cmd = ["strace", "-c", "-f", "-o", str(out), str(EVSIL), "run", "nedc", "--set", "duration=100", "--quiet",
           "--bus", bus, "--out", str(run_dir)]
    r = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True)
    (logs / f"{name}-run.log").write_text(r.stderr)
    drop_logs(run_dir)
    if not out.exists():
        return None
    ticks = 10001
    calls: dict[str, dict[str, float]] = {}
    for line in out.read_text().splitlines():
        m = re.match(r"\s*[\d.]+\s+[\d.]+\s+\d+\s+(\d+)\s+(\d*)\s*(\w+)$", line)
        if m and m.group(3) != "total":
            n = int(m.group(1))
            calls[m.group(3)] = {"calls": n, "per_tick": round(n / ticks, 2),
                                 "errors": int(m.group(2) or 0)}
    hot = {k: v for k, v in calls.items() if v["per_tick"] >= 0.1}
    return {"command": " ".join(cmd), "ticks": ticks, "per_tick": dict(sorted(hot.items(), key=lambda kv: -kv[1]["calls"]))}


def udp_pingpong(env: dict[str, str], raw: Path, logs: Path, name: str = "udp_pingpong",
                 extra: tuple[str, ...] = ()) -> dict[str, Any] | None:
    """tests/benches/udp_pingpong.rs inside scripts/netns-run: the bare round trip under a lockstep tick
    (`extra`: `--shape OUT,BACK` for a tick's datagrams each way, `--listener` for a recorder's share)."""
    try:
        exe = str(cargo_bench.bench_binary("udp_pingpong", env))
    except cargo_bench.BuildError as e:
        log(f"udp_pingpong: not built: {str(e)[-300:]}")
        return None
    out = raw / f"{name}.json"
    r = subprocess.run([str(ROOT / "scripts" / "netns-run"), exe, "--rounds", "20000", "--json", str(out), *extra],
                       env=env, capture_output=True, text=True)
    (logs / f"{name}.log").write_text(r.stderr)
    if r.returncode != 0 or not out.exists():
        log(f"{name} failed: {r.stderr.strip()[-300:]}")
        return None
    return read_json(out)


def tick_shape(run: dict[str, Any]) -> tuple[int, int]:
    """Datagrams per tick each way in a lockstep run (plant's frames and tick marker, VCU's and its ack)."""
    def per_tick(rep: dict[str, Any] | None, default: int) -> int:
        rep = rep or {}
        sent, ticks = rep.get("frames_sent"), rep.get("ticks")
        return max(1, round(sent / ticks)) if sent and ticks else default
    return per_tick(run.get("plant"), 6), per_tick(run.get("vcu"), 5)


def batched(bus: str) -> str:
    """The same UDP bus with each send's frames in one datagram (`udp+batch:...`)."""
    return "udp+batch:" + bus.removeprefix("udp:")


def lockstep_record(r: dict[str, Any], others: dict[str, Any]) -> dict[str, Any]:
    """One `evsil run` in lockstep: wall time, and each process's CPU and context switches per tick."""
    s = r["summary"]
    ticks = s["ticks"]
    procs = {}
    for name, p in r["procs"].items():
        procs[name] = {
            "cpu_s": p["cpu_s"],
            "voluntary_cs_per_tick": round(p["voluntary_cs"] / ticks, 2),
            "involuntary_cs_per_tick": round(p["involuntary_cs"] / ticks, 2),
            "peak_rss_kb": p["hwm_kb"],
        }
    return {
        "wall_time_s": s["wall_time_s"],
        "realtime_factor": s["sim_time_s"] / s["wall_time_s"] if s["wall_time_s"] else None,
        "process_wall_s": r["wall_s"],
        "pass": s["pass"],
        "log_complete": s.get("log_complete"),
        "ticks": ticks,
        "processes": procs,
        "loadavg_after": loadavg(),
        "other_load": others,
        "plant_tick_work_us": (r["plant"] or {}).get("tick_work_us"),
        "vcu_tick_work_us": (r["vcu"] or {}).get("tick_work_us"),
    }


def nodes_alone(scenario: Path, bus: str, tag: str, env: dict[str, str], raw: Path,
                logs: Path) -> dict[str, Any] | None:
    """evsil-plant and evsil-ecu in lockstep on `bus`, no recorder, no log: wall time of the plant."""
    if not scenario.exists():
        return None
    ecu = track(subprocess.Popen([str(ECU), "--scenario", str(scenario), "--bus", bus, "--mode", "lockstep",
                                  "--report", str(raw / f"{tag}-vcu.json")], env=env, stdout=subprocess.DEVNULL,
                                 stderr=(logs / f"{tag}-ecu.log").open("w")))
    t0 = time.monotonic()
    p = subprocess.run([str(PLANT), "--scenario", str(scenario), "--bus", bus, "--mode", "lockstep",
                        "--report", str(raw / f"{tag}-plant.json")], env=env, stdout=subprocess.DEVNULL,
                       stderr=(logs / f"{tag}-plant.log").open("w"))
    wall = time.monotonic() - t0
    try:
        ecu.wait(timeout=10)
    except subprocess.TimeoutExpired:
        ecu.kill()
    report = raw / f"{tag}-plant.json"
    rep = read_json(report) if report.exists() else {}
    return {"wall_s": wall, "ticks": rep.get("ticks"), "exit": p.returncode, "bus": bus,
            "realtime_factor": (rep.get("sim_time_s") or 0) / wall if wall else None}


def bench_lockstep(quick: bool, env: dict[str, str], raw: Path, logs: Path) -> dict[str, Any]:
    n = 1 if quick else 3
    bus = private_bus(2)
    bus_b = batched(private_bus(5))
    log(f"2. lockstep CLTC-P over {bus} and, interleaved, over {bus_b} ({n} run(s) each)")
    runs, runs_b = [], []
    shape = (6, 5)
    for i in range(n):
        snap = cpu_snapshot()
        r = evsil_run("cltc", raw / f"lockstep-{i}", logs, ["--bus", bus], env)
        if i == 0:
            shape = tick_shape(r)
        runs.append(lockstep_record(r, other_load(snap, cpu_snapshot(), {"evsil", "evsil-plant", "evsil-ecu"})))
        snap = cpu_snapshot()
        rb = evsil_run("cltc", raw / f"lockstep-batch-{i}", logs, ["--bus", bus_b], env)
        drop_logs(raw / f"lockstep-batch-{i}")
        runs_b.append(lockstep_record(rb, other_load(snap, cpu_snapshot(), {"evsil", "evsil-plant", "evsil-ecu"})))
        for keep_dir in (raw / f"lockstep-{i}", raw / f"lockstep-batch-{i}"):
            if i > 0:
                shutil.rmtree(keep_dir, ignore_errors=True)
    walls = [r["wall_time_s"] for r in runs]
    walls_b = [r["wall_time_s"] for r in runs_b]

    log("2. the two nodes alone (no recorder): evsil-plant and evsil-ecu in lockstep, per frame and batched")
    scenario = raw / "lockstep-0" / "scenario.toml"
    pair = nodes_alone(scenario, private_bus(3), "pair", env, raw, logs)
    pair_b = nodes_alone(scenario, batched(private_bus(6)), "pair-batch", env, raw, logs)

    log("2. system calls per tick (strace -c -f, 100 s of NEDC), per frame and batched")
    sc = strace_counts(env, raw, logs, private_bus(4))
    sc_b = strace_counts(env, raw, logs, batched(private_bus(7)), "strace-batch")

    log("2. bare UDP multicast ping-pong between two processes (scripts/netns-run)")
    ping = udp_pingpong(env, raw, logs)
    shape_arg = f"{shape[0]},{shape[1]}"
    log(f"2. the same ping-pong in a tick's shape ({shape_arg} datagrams), alone and with a listener")
    ping_shaped = udp_pingpong(env, raw, logs, "udp_pingpong_shaped", ("--shape", shape_arg))
    ping_listener = udp_pingpong(env, raw, logs, "udp_pingpong_shaped_listener", ("--shape", shape_arg, "--listener"))
    med = median(walls)
    tick_us = med / runs[0]["ticks"] * 1e6 if runs and runs[0]["ticks"] else None
    pair_tick_us = (pair["wall_s"] / pair["ticks"] * 1e6) if pair and pair.get("ticks") else None
    med_b = median(walls_b)
    tick_us_b = med_b / runs_b[0]["ticks"] * 1e6 if med_b and runs_b and runs_b[0]["ticks"] else None
    pair_tick_us_b = (pair_b["wall_s"] / pair_b["ticks"] * 1e6) if pair_b and pair_b.get("ticks") else None
    rtt = (ping or {}).get("rtt_us", {}).get("p50")
    rtt_shaped = (ping_shaped or {}).get("rtt_us", {}).get("p50")
    rtt_listener = (ping_listener or {}).get("rtt_us", {}).get("p50")
    return {
        "tick_us_median": tick_us,
        "nodes_alone_tick_us": pair_tick_us,
        "udp_pingpong": ping,
        "tick_shape": list(shape),
        "udp_pingpong_shaped": ping_shaped,
        "udp_pingpong_shaped_listener": ping_listener,
        # Against the floor of the tick's own shape: the nodes alone against the two-process
        # exchange, the run with its recorder against the exchange with a third listener.
        "nodes_alone_tick_over_shaped_floor": pair_tick_us / rtt_shaped if pair_tick_us and rtt_shaped else None,
        "tick_over_shaped_floor_with_listener": tick_us / rtt_listener if tick_us and rtt_listener else None,
        # Proposed in issue 18 in place of "two bare round trips" (not adopted yet).
        "shaped_floor_target_met": (tick_us <= SHAPED_FLOOR_FACTOR * rtt_listener) if tick_us and rtt_listener
        else None,
        "tick_over_round_trip": tick_us / rtt if tick_us and rtt else None,
        "nodes_alone_tick_over_round_trip": pair_tick_us / rtt if pair_tick_us and rtt else None,
        "target_round_trips": 2,
        "round_trip_target_met": bool(tick_us and rtt and tick_us <= 2 * rtt),
        "command": f"evsil run cltc --bus {bus} (lockstep, recorder included)",
        "runs": runs,
        "wall_time_s_median": median(walls),
        "wall_time_s_min": min(walls),
        "realtime_factor_median": 1800.0 / median(walls) if walls else None,
        "target": f"CLTC-P in <= {TARGET_LOCKSTEP_S} s (100x real time)",
        "target_met": bool(walls) and median(walls) <= TARGET_LOCKSTEP_S,
        "nodes_without_recorder": pair,
        "syscalls": sc,
        # The same runs with each tick's frames in one datagram each way (`udp+batch`).
        "batched": {
            "command": f"evsil run cltc --bus {bus_b} (lockstep, recorder included)",
            "runs": runs_b,
            "wall_time_s_median": med_b,
            "wall_time_s_min": min(walls_b) if walls_b else None,
            "realtime_factor_median": 1800.0 / med_b if med_b else None,
            "tick_us_median": tick_us_b,
            "nodes_alone_tick_us": pair_tick_us_b,
            "nodes_without_recorder": pair_b,
            "tick_over_round_trip": tick_us_b / rtt if tick_us_b and rtt else None,
            "nodes_alone_tick_over_round_trip": pair_tick_us_b / rtt if pair_tick_us_b and rtt else None,
            "round_trip_target_met": bool(tick_us_b and rtt and tick_us_b <= 2 * rtt),
            "target_met": bool(med_b) and med_b <= TARGET_LOCKSTEP_S,
            "logs_complete": all(r.get("log_complete") for r in runs_b),
            "syscalls": sc_b,
        },
    }


# ---------------------------------------------------------------------------------------------
# 3. Real time (and 4. loop latency from its logs)


def cpu_snapshot() -> dict[str, Any]:
    """CPU seconds of every process, and the machine's steal time (/proc/stat), now."""
    tck = os.sysconf("SC_CLK_TCK")
    procs: dict[int, tuple[str, float]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            st = Path(f"/proc/{d}/stat").read_text()
            fields = st[st.rindex(")") + 2:].split()
            procs[int(d)] = (st[st.index("(") + 1: st.rindex(")")], (int(fields[11]) + int(fields[12])) / tck)
        except (OSError, ValueError, IndexError):
            continue
    steal = total = 0.0
    try:
        cpu = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
        vals = [int(x) for x in cpu]
        total = sum(vals[:8]) / tck
        steal = (vals[7] if len(vals) > 7 else 0) / tck
    except (OSError, ValueError, IndexError):
        pass
    return {"t": time.monotonic(), "procs": procs, "steal_s": steal, "total_s": total}


def other_load(before: dict[str, Any], after: dict[str, Any], ours: set[str]) -> dict[str, Any]:
    """What else used the CPU between two snapshots: the top processes that are not the run's."""
    wall = max(1e-9, after["t"] - before["t"])
    used = []
    for pid, (name, cpu) in after["procs"].items():
        prev = before["procs"].get(pid, (name, 0.0))[1]
        if name not in ours and cpu - prev > 0.05 * wall:
            used.append((cpu - prev, name))
    used.sort(reverse=True)
    dt_total = max(1e-9, after["total_s"] - before["total_s"])
    return {
        "others_top": [{"name": n, "cores": round(c / wall, 2)} for c, n in used[:4]],
        "others_cores": round(sum(c for c, _ in used) / wall, 2),
        "steal_pct": round(100.0 * (after["steal_s"] - before["steal_s"]) / dt_total, 2),
    }


def hogs(n: int) -> list[subprocess.Popen]:
    """`n` busy loops, one per core: the 'both cores loaded' condition. They die with the bench
    (PR_SET_PDEATHSIG), ignore the terminal's Ctrl-C (the bench stops them) and print nothing."""
    code = "import signal\nsignal.signal(signal.SIGINT, signal.SIG_IGN)\nwhile True: pass"
    return [track(subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL,
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                   preexec_fn=_die_with_parent(os.getpid())))
            for _ in range(n)]


def stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()


def node_timing(rep: dict[str, Any] | None) -> dict[str, Any] | None:
    if not rep:
        return None
    lat = rep.get("tick_lateness_us") or {}
    return {
        "lateness_p50_us": lat.get("p50"),
        "lateness_p99_us": lat.get("p99"),
        "lateness_max_us": lat.get("max"),
        "ticks": lat.get("count"),
        "deadline_misses": rep.get("deadline_misses"),
        "peak_rss_kb": rep.get("peak_rss_kb"),
        "rt": rep.get("rt"),
        "work_p99_us": (rep.get("tick_work_us") or {}).get("p99"),
    }


def start_probe(seconds: float, rt: bool, env: dict[str, str]) -> subprocess.Popen:
    """`evsil tickprobe` beside the run: a bare tick thread on the nodes' clock (same --rt), no bus,
    no model. Its lateness is the machine's floor; its most late wake-ups, lined up with the nodes',
    tell a stall of the machine from one of ours."""
    cmd = [str(EVSIL), "tickprobe", "--seconds", f"{seconds:g}", "--json"] + (["--rt"] if rt else [])
    return track(subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))


def finish_probe(p: subprocess.Popen) -> dict[str, Any] | None:
    p.send_signal(signal.SIGTERM)
    try:
        out, err = p.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        p.kill()
        return None
    try:
        return json.loads(out.strip().splitlines()[-1])
    except (IndexError, json.JSONDecodeError):
        log(f"tickprobe printed no result: {err[-500:]}")
        return None


#: A node's wake-up this late counts as a stall; the probe shares it if it woke at least
#: STALL_SHARED_US late within STALL_WINDOW_NS of the node's deadline.
STALL_US = 1000.0
STALL_SHARED_US = 500.0
STALL_WINDOW_NS = 20_000_000


def shared_stalls(run: dict[str, Any], probe: dict[str, Any] | None) -> dict[str, Any] | None:
    """Of the nodes' most late wake-ups over STALL_US, how many the bare probe suffered at the same time."""
    if not probe:
        return None
    pw = [w for w in probe.get("worst") or [] if w["late_us"] >= STALL_SHARED_US]
    stalls, shared = [], 0
    for node in ("plant", "vcu"):
        for w in (run.get(node) or {}).get("tick_lateness_worst") or []:
            if w["late_us"] < STALL_US:
                continue
            near = [x for x in pw if abs(x["deadline_ns"] - w["deadline_ns"]) <= STALL_WINDOW_NS]
            shared += bool(near)
            stalls.append({"node": node, "late_us": round(w["late_us"]), "probe_late_us":
                           round(max(x["late_us"] for x in near)) if near else None})
    return {"node_stalls": len(stalls), "shared_with_probe": shared, "stalls": stalls}


def bench_realtime(quick: bool, env: dict[str, str], raw: Path, logs: Path,
                   idle_only: bool = False) -> dict[str, Any]:
    seconds = 10 if quick else 60
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    conds = []
    for loaded in ((False,) if idle_only else (False, True)):
        for rt in (False, True):
            name = f"{'loaded' if loaded else 'idle'}{'-rt' if rt else ''}"
            log(f"3. real time, {seconds} s of NEDC, {name}")
            h = hogs(cores) if loaded else []
            try:
                time.sleep(0.5 if loaded else 0)
                load_before = loadavg()
                extra = ["--realtime", "--set", f"duration={seconds}", "--bus", private_bus(10 + len(conds))]
                if rt:
                    extra.append("--rt")
                snap = cpu_snapshot()
                probe = start_probe(seconds + 3, rt, env)
                try:
                    r = evsil_run("nedc", raw / f"rt-{name}", logs, extra, env)
                finally:
                    probed = finish_probe(probe)
                others = other_load(snap, cpu_snapshot(), {"evsil", "evsil-plant", "evsil-ecu", "python3",
                                                           Path(sys.executable).name})
            finally:
                stop(h)
            conds.append({
                "condition": name,
                "loaded_by": f"{cores} busy loops (python while True)" if loaded else None,
                "rt_requested": rt,
                "loadavg_before": load_before,
                "other_load": others,
                "plant": node_timing(r["plant"]),
                "vcu": node_timing(r["vcu"]),
                "probe": probed,
                "stalls_shared": shared_stalls(r, probed),
                "summary_pass": r["summary"]["pass"],
                "log": str(raw / f"rt-{name}" / "bus.log"),
            })
    idle = next(c for c in conds if c["condition"] == "idle")
    worst = lambda c, k: max((c[n] or {}).get(k) or 0 for n in ("plant", "vcu"))  # noqa: E731
    rt_status = (idle["plant"] or {}).get("rt")
    for c in conds:
        if c["rt_requested"]:
            rt_status = (c["plant"] or {}).get("rt")
    return {
        "command": f"evsil run nedc --realtime --set duration={seconds} [--rt] (plant, VCU and the recorder)",
        "seconds": seconds,
        "conditions": conds,
        "rt_permitted": rt_status,
        "targets_idle": f"p99 <= {TARGET_P99_US} us, max within {TARGET_MAX_OVER_PROBE_US} us of the bare "
                        f"timer thread's (evsil tickprobe beside the run), no deadline misses",
        "targets_idle_met": {
            c["condition"]: worst(c, "lateness_p99_us") <= TARGET_P99_US
            and worst(c, "lateness_max_us")
            <= ((c.get("probe") or {}).get("lateness_us") or {}).get("max", 0.0) + TARGET_MAX_OVER_PROBE_US
            and worst(c, "deadline_misses") == 0
            for c in conds if c["condition"].startswith("idle")
        },
        "idle_worst_p99_us": worst(idle, "lateness_p99_us"),
        # Proposed in issue 18: a verdict counts only when the hypervisor stole less than this
        # share of the CPUs during the run (the bare tickprobe misses deadlines too when it steals).
        "judged_below_steal_pct": JUDGE_BELOW_STEAL_PCT,
        "steal_pct": {c["condition"]: (c.get("other_load") or {}).get("steal_pct") for c in conds},
    }


def dbc_signals(names: dict[str, tuple[str, str]]) -> dict[str, tuple[int, int, bool, float, float]]:
    """Layouts of a few little-endian signals from dbc/evsil.dbc: (start, size, signed, factor, offset)."""
    text = (ROOT / "dbc" / "evsil.dbc").read_text()
    found: dict[str, tuple[int, int, bool, float, float]] = {}
    msg = None
    for line in text.splitlines():
        m = re.match(r"BO_ (\d+) (\w+):", line)
        if m:
            msg = m.group(2)
            continue
        m = re.match(r"\s*SG_ (\w+) : (\d+)\|(\d+)@1([+-]) \(([^,]+),([^)]+)\)", line)
        if m and msg:
            for key, (mname, sname) in names.items():
                if mname == msg and sname == m.group(1):
                    found[key] = (int(m.group(2)), int(m.group(3)), m.group(4) == "-", float(m.group(5)),
                                  float(m.group(6)))
    missing = set(names) - set(found)
    if missing:
        raise BenchError(f"dbc/evsil.dbc: no little-endian signal for {sorted(missing)}")
    return found


def sig(data: bytes, layout: tuple[int, int, bool, float, float]) -> float:
    start, size, signed, factor, offset = layout
    raw = (int.from_bytes(data.ljust(8, b"\0"), "little") >> start) & ((1 << size) - 1)
    if signed and raw & (1 << (size - 1)):
        raw -= 1 << size
    return raw * factor + offset


def read_log(path: Path) -> list[tuple[int, int, bytes]]:
    """(timestamp ns, CAN ID, data) of every data frame of a candump log."""
    out = []
    with path.open() as f:
        for line in f:
            parts = line.split()
            if len(parts) < 3 or "#" not in parts[2]:
                continue
            ts = parts[0].strip("()")
            sec, _, frac = ts.partition(".")
            ident, _, data = parts[2].partition("#")
            if data.startswith("R"):
                continue
            try:
                out.append((int(sec) * 1_000_000_000 + int((frac + "000000000")[:9]), int(ident, 16),
                            bytes.fromhex(data)))
            except ValueError:
                continue
    return out


def loop_latency(path: Path) -> dict[str, Any]:
    """From a recorded log, for every `VCU_MotorCmd`: the plant's last `MCU_State` before it (tick k,
    the state it answers) and the plant's first `MCU_State` after it (tick k', the tick that applies
    it). Ticks from the `SIL_Tick` closing each plant tick; microseconds from the recorder's receive
    timestamps (meaningful in real time only)."""
    import bisect

    lay = dbc_signals({
        "tick": ("SIL_Tick", "TickIndex"),
        "req": ("VCU_MotorCmd", "MotorTorqueReq"),
        "torque": ("MCU_State", "MotorTorque"),
    })
    mcu_state, motor_cmd, sil_tick = 0x120, 0xA0, 0x700
    frames = read_log(path)
    # Plant ticks: (log position, time, reported torque) of MCU_State, and the index of its tick.
    states: list[tuple[int, int, float]] = []
    state_tick: list[int] = []
    pending: tuple[int, int, float] | None = None
    cmds: list[tuple[int, int, float]] = []
    for i, (ts, ident, data) in enumerate(frames):
        if ident == mcu_state:
            pending = (i, ts, sig(data, lay["torque"]))
        elif ident == sil_tick and pending is not None:
            states.append(pending)
            state_tick.append(int(sig(data, lay["tick"])))
            pending = None
        elif ident == motor_cmd:
            cmds.append((i, ts, sig(data, lay["req"])))
    positions = [p for p, _, _ in states]
    ticks: list[int] = []
    to_cmd: list[float] = []
    to_apply: list[float] = []
    total: list[float] = []
    applied = 0
    answered = set()
    for cpos, cts, req in cmds:
        j = bisect.bisect_right(positions, cpos)  # first state after the command
        if j == 0 or j >= len(states):
            continue
        s = j - 1
        answered.add(s)
        ticks.append(state_tick[j] - state_tick[s])
        to_cmd.append((cts - states[s][1]) / 1e3)
        to_apply.append((states[j][1] - cts) / 1e3)
        total.append((states[j][1] - states[s][1]) / 1e3)
        # Applied as sent: the torque the plant reports in the applying tick is the request
        # (within an LSB or two; the capability may clamp, standstill may zero it).
        if abs(states[j][2] - req) <= 1.0:
            applied += 1
    hist: dict[str, int] = {}
    for t in ticks:
        hist[str(t)] = hist.get(str(t), 0) + 1

    def st(xs: list[float]) -> dict[str, Any]:
        return {"p50": pct(xs, 0.5), "p99": pct(xs, 0.99), "max": max(xs) if xs else None, "count": len(xs)}

    return {
        "log": str(path),
        "commands": len(ticks),
        "plant_ticks": len(states),
        "plant_ticks_unanswered": max(0, len(states) - 1 - len(answered)),
        "ticks_histogram": hist,
        "ticks_p99": pct([float(t) for t in ticks], 0.99),
        "ticks_max": max(ticks) if ticks else None,
        "state_to_command_us": st(to_cmd),
        "command_to_applying_tick_us": st(to_apply),
        "state_to_applying_tick_us": st(total),
        "commands_applied_as_sent_pct": 100.0 * applied / len(ticks) if ticks else None,
    }


def bench_latency(rt_result: dict[str, Any] | None, lockstep_dir: Path, raw: Path, logs: Path,
                  env: dict[str, str]) -> dict[str, Any]:
    log("4. loop latency from the logs")
    out: dict[str, Any] = {"target": f"<= {TARGET_LATENCY_TICKS} ticks"}
    for c in (rt_result or {}).get("conditions", []):
        if c["condition"] in ("idle", "idle-rt") and Path(c["log"]).exists():
            out[f"realtime_{c['condition']}"] = loop_latency(Path(c["log"]))
    # No real-time log of this run (section 3 not run, or kept from an earlier run by --merge,
    # whose logs are gone): a 10 s run of its own.
    if not any(k.startswith("realtime_") for k in out):
        r = evsil_run("nedc", raw / "rt-latency", logs, ["--realtime", "--set", "duration=10", "--bus",
                                                          private_bus(20)], env)
        out["realtime_idle"] = loop_latency(raw / "rt-latency" / "bus.log")
        del r
    lock_log = lockstep_dir / "bus.log"
    if lock_log.exists():
        lk = loop_latency(lock_log)
        out["lockstep_ticks"] = {"ticks_histogram": lk["ticks_histogram"], "ticks_p99": lk["ticks_p99"],
                                 "ticks_max": lk["ticks_max"],
                                 "commands_applied_as_sent_pct": lk["commands_applied_as_sent_pct"]}
    # Judged on the 99th percentile: a tick late by a deadline miss (section 3) shows in the max.
    p99s = [v["ticks_p99"] for k, v in out.items() if isinstance(v, dict) and v.get("ticks_p99") is not None]
    out["target_met"] = bool(p99s) and max(p99s) <= TARGET_LATENCY_TICKS
    out["target"] = f"<= {TARGET_LATENCY_TICKS} ticks (p99; the max shows deadline misses)"
    return out


# ---------------------------------------------------------------------------------------------
# 5. Memory


def growth(series: list[tuple[float, int]], warmup_s: float) -> dict[str, Any]:
    after = [(t, kb) for t, kb in series if t >= warmup_s]
    if len(after) < 3:
        return {"samples": len(series), "note": "too few samples after warm-up"}
    ts = [t for t, _ in after]
    kbs = [kb for _, kb in after]
    n = len(after)
    mt, mk = sum(ts) / n, sum(kbs) / n
    var = sum((t - mt) ** 2 for t in ts)
    slope = sum((t - mt) * (k - mk) for t, k in after) / var if var else 0.0
    return {
        "samples": len(series),
        "warmup_s": warmup_s,
        "rss_kb_after_warmup": kbs[0],
        "rss_kb_min": min(kbs),
        "rss_kb_max": max(kbs),
        "rss_kb_last": kbs[-1],
        "growth_kb": kbs[-1] - kbs[0],
        "slope_kb_per_min": slope * 60.0,
        "no_growth": kbs[-1] - kbs[0] <= GROWTH_LIMIT_KB and max(kbs) - kbs[0] <= GROWTH_LIMIT_KB,
    }


def bench_memory(quick: bool, env: dict[str, str], raw: Path, logs: Path,
                 others: dict[str, Any]) -> dict[str, Any]:
    extra = ["--bus", private_bus(30)]
    what = "range-cltc in lockstep (CLTC-P repeated until SOC_min)"
    if quick:
        extra += ["--set", "duration=3600"]
        what = "range-cltc in lockstep, first 3600 s of driving (--quick)"
    log(f"5. memory: {what}, RSS sampled every second")
    out_dir = raw / "range-cltc"
    r = evsil_run("range-cltc", out_dir, logs, extra, env, rss_series=True, timeout_s=4 * 3600)
    s = r["summary"]
    series = r["rss_series"]
    wall = r["wall_s"]
    warm = min(10.0, wall * 0.1)
    res: dict[str, Any] = {
        "command": r["cmd"],
        "what": what,
        "sim_time_s": s["sim_time_s"],
        "wall_time_s": s["wall_time_s"],
        "soc_end": s["soc_end"],
        "nodes": {},
    }
    for name, node in (("evsil-plant", "plant"), ("evsil-ecu", "vcu")):
        res["nodes"][name] = {
            "peak_rss_kb_report": (r[node] or {}).get("peak_rss_kb"),
            "rss": growth(series.get(name, []), warm),
        }
    rec = series.get("evsil", [])
    res["recorder_evsil"] = {
        "peak_rss_kb": max((kb for _, kb in rec), default=None),
        "note": "the launcher holds the trace for the report: it grows with the run by design",
    }
    peaks = {}
    for bench, data in others.items():
        for run in (data or {}).get("runs", []) or []:
            for pname, p in (run.get("processes") or {}).items():
                peaks.setdefault(f"{bench}:{pname}", []).append(p.get("peak_rss_kb") or 0)
        for c in (data or {}).get("conditions", []) or []:
            for node in ("plant", "vcu"):
                v = (c.get(node) or {}).get("peak_rss_kb")
                if v:
                    peaks.setdefault(f"{bench}:{node}", []).append(v)
    res["peak_rss_kb_other_runs"] = {k: max(v) for k, v in peaks.items()}
    node_peaks = [v["peak_rss_kb_report"] or 0 for v in res["nodes"].values()]
    node_peaks += [v for k, v in res["peak_rss_kb_other_runs"].items()
                   if k.endswith(("plant", "vcu", "evsil-plant", "evsil-ecu"))]
    res["target"] = f"node peak RSS <= {TARGET_RSS_KB} kB, no growth (<= {GROWTH_LIMIT_KB} kB after warm-up)"
    res["target_met"] = max(node_peaks, default=0) <= TARGET_RSS_KB and all(
        v["rss"].get("no_growth") for v in res["nodes"].values())
    # The log of a full range run is gigabytes: keep only the small files.
    (out_dir / "bus.log").unlink(missing_ok=True)
    (out_dir / "trace.csv").unlink(missing_ok=True)
    return res


# ---------------------------------------------------------------------------------------------
# Markdown


def hist_text(hist: dict[str, int]) -> str:
    """A ticks histogram ({"1": 998, "2": 2}) as "1 (998), 2 (2)": ticks, and how many commands took them."""
    def key(kv: tuple[str, int]) -> tuple[int, str]:
        return (int(kv[0]), "") if kv[0].lstrip("-").isdigit() else (0, kv[0])
    return ", ".join(f"{k} ({v:,})" for k, v in sorted(hist.items(), key=key)) or "-"


def f(v: Any, digits: int = 1, unit: str = "") -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "**no**"
    if isinstance(v, (int, float)):
        return f"{v:,.{digits}f}{unit}"
    return str(v)


def markdown(res: dict[str, Any]) -> str:
    m = res["machine"]
    command = res.get("command") or f"scripts/bench.sh{' --quick' if res['quick'] else ''}"
    partial = res.get("partial")
    lines = [
        "# evsil benchmarks",
        "",
        *([f"**Partial results** ({partial['state']}): sections done "
           f"{', '.join(partial.get('done') or []) or 'none'}; not run {', '.join(partial.get('not_run') or []) or 'none'}.",
           ""] if partial else []),
        f"`{command}` on {res['date_utc']} UTC, git {m.get('git', '?')}"
        f"{' (uncommitted changes)' if m.get('git_dirty') else ''}"
        + (f"; sections from earlier runs kept (--merge): "
           + ", ".join(f"{k} {v or '?'}" for k, v in res["merged_from"].items())
           + ". Each section says when it was measured; the machine line is this run's"
           if res.get("merged_from") else "") + ".",
        "",
        f"Machine: {m.get('cpu_model', '?')}, {m.get('cpu_count')} cores ({m.get('cpu_affinity')} usable), "
        f"{m.get('mem_total_mb', '?')} MB, Linux {m.get('kernel')}"
        f"{', ' + m['virtualization'] if m.get('virtualization') else ''}; load average at the start "
        f"{', '.join(f'{x:.2f}' for x in m.get('loadavg_1_5_15', []))}, at the end "
        f"{', '.join(f'{x:.2f}' for x in res.get('loadavg_end', []))}. {m.get('rustc', '')}.",
        "",
    ]
    def when(sec: dict[str, Any]) -> list[str]:
        if not sec.get("measured_utc"):
            return []
        return [f"_Measured {sec['measured_utc']} UTC{' (--quick)' if sec.get('quick') else ''}, load average "
                f"{', '.join(f'{x:.2f}' for x in sec.get('loadavg_before', []))} before._", ""]

    e = res.get("engine")
    if e:
        ee, pp, fs = e["evsil_engine"], e["evsil_plant_only"], e.get("fastsim", {})
        cmp_ = e.get("comparison", {})
        lines += [
            "## 1. In-process CLTC-P against FASTSim 3",
            "",
            *when(e),
            f"Medians of {ee['repeat']} runs after a warm-up (`cargo bench -p evsil-tests --bench engine`, "
            f"`bench/fastsim/fastsim_cltc.py`), one after the other in this run. FASTSim with "
            f"RUST_LIB_BACKTRACE=0 (its README: error-value backtraces make `walk()` 12-15x slower); evsil "
            f"with RUST_BACKTRACE={(e.get('rust_backtrace_env') or {}).get('RUST_BACKTRACE')}, which costs it "
            f"nothing: its loop creates no error values.",
            "",
            "| | steps per simulated s | time per simulated s | time per step | CLTC-P (1800 s) |",
            "|---|---|---|---|---|",
            f"| evsil engine: plant + VCU + codecs + E2E + in-memory bus | {ee['steps_per_sim_second']} "
            f"(RK4 steps per tick: {ee['rk4_steps_per_tick']}) | {f(ee['us_per_sim_second_median'], 1, ' us')} | "
            f"{f(ee['ns_per_tick_median'] / 1e3, 2, ' us')} | {f(ee['wall_ms']['median'], 1, ' ms')} |",
            f"| evsil plant alone (`Plant::step`) | {ee['steps_per_sim_second']} | "
            f"{f(pp['us_per_sim_second_median'], 1, ' us')} | {f(pp['ns_per_step_median'] / 1e3, 3, ' us')} | "
            f"{f(pp['wall_ms']['median'], 1, ' ms')} |",
        ]
        if fs.get("version"):
            lines.append(
                f"| FASTSim {fs['version']} `walk()`, {fs['vehicle']} | {round(1 / fs['step_s'])} | "
                f"{f(fs['us_per_sim_second_median'], 2, ' us')} (no history: "
                f"{f(fs.get('no_history_us_per_sim_second_median'), 2, ' us')}) | "
                f"{f(fs['us_per_step_median'], 2, ' us')} | {f(fs['walk_ms']['median'], 2, ' ms')} |")
        f10 = e.get("fastsim_10ms") or {}
        if f10.get("us_per_step_median"):
            lines.append(
                f"| FASTSim {fs.get('version', '')} `walk()`, CLTC-P resampled to 10 ms | {round(1 / f10['step_s'])} | "
                f"{f(f10['us_per_sim_second_median'], 1, ' us')} | {f(f10['us_per_step_median'], 2, ' us')} "
                f"(no history: {f(f10.get('no_history_us_per_step_median'), 2, ' us')}) | "
                f"{f(f10['walk_ms']['median'], 1, ' ms')} |")
        lines.append("")
        if cmp_:
            lines += [
                f"At its own 1 s steps FASTSim is {f(1 / cmp_['fastsim_over_evsil_engine_per_sim_second'], 0)}x "
                f"faster per simulated second than the whole evsil engine at 10 ms ticks (plant, VCU, "
                f"{f(ee['frames_per_tick'], 0)} frames per tick) and "
                f"{f(1 / cmp_['fastsim_over_evsil_plant_per_sim_second'], 0)}x faster than evsil's plant alone.",
                "",
            ]
        if cmp_.get("target"):
            lines += [
                f"At the same 10 ms step: evsil's tick {f(cmp_['evsil_tick_us'], 2, ' us')} (the better of the "
                f"engine runs before and after FASTSim's: {f(ee['ns_per_tick_median'] / 1e3, 2, ' us')}, "
                f"{f((ee.get('ns_per_tick_median_after_fastsim') or 0) / 1e3, 2, ' us')}) is "
                f"{f(cmp_['evsil_tick_over_fastsim_10ms_step'], 2)}x a FASTSim step, evsil's plant step alone "
                f"{f(cmp_['evsil_plant_step_over_fastsim_10ms_step'], 2)}x. Target ({cmp_['target']}): "
                f"{f(cmp_['target_met'])}" + ("" if cmp_['target_met'] else
                                              f"; short by {f(cmp_['short_by_factor'], 1)}x") + ".",
                "",
            ]
        rm = e["evsil_run_mem"]
        lines += [
            f"The whole `{rm['command']}` (engine, bus.log of 1.8 million frames, trace, summary, plots): "
            f"{f(rm['process_wall_s_median'], 2, ' s')} (engine and log {f(rm['engine_and_log_s_median'], 2, ' s')}; "
            f"`engine_time_s`, the tick loop without the log: {f(rm.get('engine_time_s_median'), 3, ' s')}).",
            "",
        ]
        prof = e.get("profile") or {}
        if prof.get("parts_pct"):
            lines += [f"Where the engine's time goes ({prof['tool']}):", "", "| part | share |", "|---|---|"]
            for k, v in sorted(prof["parts_pct"].items(), key=lambda kv: -kv[1]):
                lines.append(f"| {k} | {v:.1f} % |")
            lines.append("")
    lk = res.get("lockstep")
    if lk and lk.get("udp_pingpong"):
        pp = lk["udp_pingpong"]["rtt_us"]
        lk_rtt_lines = [
            f"Against the floor: a bare UDP multicast ping-pong between two processes on loopback "
            f"(`tests/benches/udp_pingpong.rs` in scripts/netns-run, 20 000 round trips, blocking recv): "
            f"median {f(pp['p50'], 1, ' us')}, p99 {f(pp['p99'], 1, ' us')}. A lockstep tick with the recorder "
            f"costs {f(lk.get('tick_us_median'), 1, ' us')} = {f(lk.get('tick_over_round_trip'), 1)} round trips "
            f"(the two nodes alone: {f(lk.get('nodes_alone_tick_us'), 1, ' us')} = "
            f"{f(lk.get('nodes_alone_tick_over_round_trip'), 1)}). Target (<= 2 round trips): "
            f"{f(lk.get('round_trip_target_met'))}.",
            "",
        ]
        shp, shl = lk.get("udp_pingpong_shaped"), lk.get("udp_pingpong_shaped_listener")
        if shp or shl:
            o, b = lk.get("tick_shape") or (6, 5)
            lk_rtt_lines += [
                f"What bounds it: a tick is not one datagram each way but {o} out (the plant's frames and its "
                f"tick marker) and {b} back (the VCU's frames and its ack), one per CAN frame as python-can's "
                f"`udp_multicast` carries them. The same ping-pong in that shape (`--shape {o},{b}`: "
                f"`sendmmsg` out, `poll` and `recvmmsg` in, the nodes' system calls; no CAN, no model): median "
                f"{f((shp or {}).get('rtt_us', {}).get('p50'), 1, ' us')}; with a third process draining both "
                f"groups as the recorder does (`--listener`): "
                f"{f((shl or {}).get('rtt_us', {}).get('p50'), 1, ' us')}. The two nodes alone cost "
                f"{f(lk.get('nodes_alone_tick_over_shaped_floor'), 2)}x that floor, the run with its recorder "
                f"{f(lk.get('tick_over_shaped_floor_with_listener'), 2)}x the floor with a listener: the rest is "
                f"the nodes' own work per tick (model, codecs, E2E, SecOC, the runtime's wake-ups) and the "
                f"recorder's log. Proposed target (issue 18, not adopted): <= {SHAPED_FLOOR_FACTOR:g}x that floor: "
                f"{f(lk.get('shaped_floor_target_met'))}.",
                "",
            ]
    else:
        lk_rtt_lines = []
    if lk:
        lines += [
            "## 2. Lockstep over the UDP bus",
            "",
            *when(lk),
            f"`{lk['command']}`, {len(lk['runs'])} run(s): CLTC-P in {f(lk['wall_time_s_median'], 2, ' s')} "
            f"(median; min {f(lk['wall_time_s_min'], 2, ' s')}) = {f(lk['realtime_factor_median'], 0)}x real time. "
            f"Target ({lk['target']}): {f(lk['target_met'])}.",
            "",
        ]
        lines += ["Runs: " + "; ".join(
            f"{f(r['wall_time_s'], 2, ' s')} (other work {r['other_load']['others_cores']} cores"
            + (", " + ", ".join(o["name"] for o in r["other_load"]["others_top"]) if r["other_load"]["others_top"] else "")
            + ")" for r in lk["runs"]) + ".", ""]
        if lk["runs"]:
            r0 = lk["runs"][0]
            lines += ["| process | CPU (s) | voluntary switches per tick | involuntary per tick | peak RSS |",
                      "|---|---|---|---|---|"]
            for name, p in r0["processes"].items():
                lines.append(f"| {name} | {f(p['cpu_s'], 2)} | {f(p['voluntary_cs_per_tick'], 2)} | "
                             f"{f(p['involuntary_cs_per_tick'], 2)} | {f(p['peak_rss_kb'], 0, ' kB')} |")
            lines.append("")
        pair = lk.get("nodes_without_recorder")
        if pair:
            lines += [f"The two nodes alone (no recorder, no log): {f(pair['wall_s'], 2, ' s')} "
                      f"({f(pair['realtime_factor'], 0)}x real time).", ""]
        sc = lk.get("syscalls")
        if sc:
            lines += [f"System calls per tick, plant + VCU + recorder (`strace -c -f`, {sc['ticks']} ticks): " +
                      ", ".join(f"{k} {v['per_tick']}" for k, v in sc["per_tick"].items()) + ".", ""]
        lines += lk_rtt_lines
        bt = lk.get("batched")
        if bt and bt.get("runs"):
            sc_b = bt.get("syscalls")
            lines += [
                "### Batched datagrams (`udp+batch`)",
                "",
                f"`{bt['command']}`, interleaved with the runs above: each send's frames in one datagram "
                f"(python-can messages one after the other; evsil's processes only, python-can cannot read "
                f"them), so a tick is one datagram each way. CLTC-P in {f(bt['wall_time_s_median'], 2, ' s')} "
                f"(median; min {f(bt['wall_time_s_min'], 2, ' s')}) = {f(bt['realtime_factor_median'], 0)}x real "
                f"time, logs complete: {f(bt.get('logs_complete'))}. Runs: "
                + "; ".join(f(r["wall_time_s"], 2, " s") for r in bt["runs"]) + ".",
                "",
                f"A tick {f(bt.get('tick_us_median'), 1, ' us')} = {f(bt.get('tick_over_round_trip'), 2)} bare "
                f"round trips (the two nodes alone: {f(bt.get('nodes_alone_tick_us'), 1, ' us')} = "
                f"{f(bt.get('nodes_alone_tick_over_round_trip'), 2)}). Target (<= 2 round trips): "
                f"{f(bt.get('round_trip_target_met'))}; target ({lk['target']}): {f(bt.get('target_met'))}.",
                "",
            ]
            if bt["runs"][0].get("processes"):
                lines += ["| process | CPU (s) | voluntary switches per tick | involuntary per tick | peak RSS |",
                          "|---|---|---|---|---|"]
                for name, p in bt["runs"][0]["processes"].items():
                    lines.append(f"| {name} | {f(p['cpu_s'], 2)} | {f(p['voluntary_cs_per_tick'], 2)} | "
                                 f"{f(p['involuntary_cs_per_tick'], 2)} | {f(p['peak_rss_kb'], 0, ' kB')} |")
                lines.append("")
            if sc_b:
                lines += [f"System calls per tick, batched (`strace -c -f`, {sc_b['ticks']} ticks): " +
                          ", ".join(f"{k} {v['per_tick']}" for k, v in sc_b["per_tick"].items()) + ".", ""]
    rt = res.get("realtime")
    if rt:
        lines += [
            f"## 3. Real time: {rt['seconds']} s of NEDC",
            "",
            *when(rt),
            f"`{rt['command']}`. Tick lateness against the ideal 10 ms grid, from each process's exit report.",
            "",
            "| condition | node | p50 | p99 | max | deadline misses | SCHED_FIFO / mlockall |",
            "|---|---|---|---|---|---|---|",
        ]
        def timing_row(c: dict[str, Any], who: str, p50, p99, mx, misses, rts: dict[str, Any]) -> str:
            got = f"{'yes' if rts.get('sched_fifo') else 'no'} / {'yes' if rts.get('mlockall') else 'no'}" \
                if c["rt_requested"] else "-"
            return (f"| {c['condition']} | {who} | {f(p50, 0, ' us')} | {f(p99, 0, ' us')} | {f(mx, 0, ' us')} | "
                    f"{f(misses, 0)} | {got} |")

        for c in rt["conditions"]:
            for node in ("plant", "vcu"):
                t = c[node] or {}
                lines.append(timing_row(c, node, t.get("lateness_p50_us"), t.get("lateness_p99_us"),
                                        t.get("lateness_max_us"), t.get("deadline_misses"), t.get("rt") or {}))
            pr = c.get("probe") or {}
            if pr:
                lat = pr.get("lateness_us") or {}
                lines.append(timing_row(c, "_bare timer thread_", lat.get("p50"), lat.get("p99"), lat.get("max"),
                                        pr.get("deadline_misses"), pr.get("rt") or {}))
        lines += ["", "_bare timer thread_: `evsil tickprobe` running beside the nodes at the same time: the "
                  "nodes' clock and `--rt`, no bus, no model, so it shows what the machine gives any "
                  "10 ms thread. Wake-ups of the nodes over "
                  f"{STALL_US:.0f} us that the probe shared (it woke >= {STALL_SHARED_US:.0f} us late within "
                  f"{STALL_WINDOW_NS // 1_000_000} ms of the same instant): " + "; ".join(
                      f"{c['condition']} {c['stalls_shared']['shared_with_probe']} of "
                      f"{c['stalls_shared']['node_stalls']}"
                      for c in rt["conditions"] if c.get("stalls_shared")) + "."]
        lines += ["", "Other work on the machine during each run (not ours): " + "; ".join(
            f"{c['condition']}: {c['other_load']['others_cores']} cores"
            + (" (" + ", ".join(f"{o['name']} {o['cores']}" for o in c["other_load"]["others_top"]) + ")"
               if c["other_load"]["others_top"] else "")
            + f", steal {c['other_load']['steal_pct']} %"
            for c in rt["conditions"]) + ".", ""]
        steal = rt.get("steal_pct") or {}
        limit = rt.get("judged_below_steal_pct")

        def judged(cond: str) -> str:
            pct = steal.get(cond)
            if limit is None or pct is None:
                return ""
            return (f" (steal {pct} %: judged)" if pct < limit
                    else f" (steal {pct} %: the host's, not judged under the rule proposed in issue 18)")
        lines += [f"Targets idle ({rt['targets_idle']}): " +
                  ", ".join(f"{k} {f(v)}{judged(k)}" for k, v in rt["targets_idle_met"].items()) + ".", ""]
        perm = rt.get("rt_permitted") or {}
        if perm:
            lines += [f"--rt on this machine: SCHED_FIFO {'granted' if perm.get('sched_fifo') else 'refused'}, "
                      f"mlockall {'granted' if perm.get('mlockall') else 'refused'}"
                      f"{' (' + perm['note'] + ')' if perm.get('note') else ''}.", ""]
    la = res.get("latency")
    if la:
        lines += ["## 4. Loop latency", "", *when(la),
                  "Plant `MCU_State` of tick k -> the VCU's `VCU_MotorCmd` after it -> the first plant tick after "
                  "that command (the one that applies it), from the recorded logs (receive timestamps).", "",
                  "| run | ticks (commands) | state -> command (p50 / p99) | command -> applying tick (p50 / p99) | "
                  "state -> applying tick (p50 / p99 / max) | applied as sent |",
                  "|---|---|---|---|---|---|"]
        for k, v in la.items():
            if not isinstance(v, dict) or "ticks_histogram" not in v:
                continue
            if "state_to_command_us" in v:
                a, b, c = v["state_to_command_us"], v["command_to_applying_tick_us"], v["state_to_applying_tick_us"]
                lines.append(f"| {k} | {hist_text(v['ticks_histogram'])} | {f(a['p50'], 0)} / {f(a['p99'], 0)} us | "
                             f"{f(b['p50'], 0)} / {f(b['p99'], 0)} us | {f(c['p50'], 0)} / {f(c['p99'], 0)} / "
                             f"{f(c['max'], 0)} us | {f(v['commands_applied_as_sent_pct'], 1, ' %')} |")
            else:
                lines.append(f"| {k} | {hist_text(v['ticks_histogram'])} | - | - | - | "
                             f"{f(v['commands_applied_as_sent_pct'], 1, ' %')} |")
        lines += ["", f"Target ({la['target']}): {f(la['target_met'])}; ticks p99 / max: " + ", ".join(
            f"{k} {f(v.get('ticks_p99'), 0)} / {f(v.get('ticks_max'), 0)}" for k, v in la.items()
            if isinstance(v, dict) and "ticks_histogram" in v) + ".", ""]
    me = res.get("memory")
    if me:
        lines += ["## 5. Memory", "", *when(me), f"`{me['command']}`: {me['what']}; {f(me['sim_time_s'], 0)} s simulated in "
                  f"{f(me['wall_time_s'], 1)} s, SOC at the end {f(me['soc_end'], 1, ' %')}. RSS from /proc every second.",
                  "", "| process | peak RSS (report) | RSS after warm-up | max | last | growth | slope |",
                  "|---|---|---|---|---|---|---|"]
        for name, v in me["nodes"].items():
            g = v["rss"]
            lines.append(f"| {name} | {f(v['peak_rss_kb_report'], 0, ' kB')} | "
                         f"{f(g.get('rss_kb_after_warmup'), 0, ' kB')} | {f(g.get('rss_kb_max'), 0, ' kB')} | "
                         f"{f(g.get('rss_kb_last'), 0, ' kB')} | {f(g.get('growth_kb'), 0, ' kB')} | "
                         f"{f(g.get('slope_kb_per_min'), 1, ' kB/min')} |")
        lines += ["", f"The launcher (recorder and report, `evsil`): peak {f(me['recorder_evsil']['peak_rss_kb'], 0, ' kB')}"
                  f" ({me['recorder_evsil']['note']}).", ""]
        if me.get("peak_rss_kb_other_runs"):
            lines += ["Peak RSS in the other benchmarks: " + ", ".join(
                f"{k} {v:,} kB" for k, v in sorted(me["peak_rss_kb_other_runs"].items())) + ".", ""]
        lines += [f"Target ({me['target']}): {f(me['target_met'])}.", ""]
    sw = res.get("sweep")
    if sw:
        lines += [
            "## 6. Sweeps",
            "",
            *when(sw),
            f"`{sw['command']}`: {sw['what']}. {sw['cores']} core(s).",
            "",
            "| runner | jobs | --keep | wall | points per s | on disk |",
            "|---|---|---|---|---|---|",
        ]
        for r in sw["runs"]:
            disk = f"{r['disk_bytes'] / 1e6:,.1f} MB" if isinstance(r.get("disk_bytes"), int) else "-"
            lines.append(f"| {r['runner']} | {r['jobs']} | {r.get('keep', 'all')} | {f(r['wall_s'], 2, ' s')} | "
                         f"{f(r['points_per_s'], 2)} | {disk} |")
        lines += [
            "",
            f"All cores: {f(sw.get('points_per_s_all_cores'), 2)} points per s with every file, "
            f"{f(sw.get('points_per_s_all_cores_keep_summary'), 2)} with `--keep summary`; scaling from 1 to "
            f"{sw['cores']} core(s): {f(sw.get('scaling_1_to_all'), 2)}x (best run of each, every file)."
            + (f" {sw['ray_note']}." if sw.get("ray_note") else " The Ray row includes starting and stopping a local Ray."),
            "",
        ]
    ins = res.get("instructions")
    if ins and ins.get("skipped"):
        lines += ["## 7. Instruction count", "", *when(ins), f"Skipped: {ins['skipped']}.", ""]
    elif ins:
        lines += [
            "## 7. Instruction count",
            "",
            *when(ins),
            f"`valgrind --tool=callgrind` of `{ins['command']}` (a warm-up and one timed CLTC-P through the "
            f"in-process engine, SecOC included): {ins['text']}. {ins.get('rustc', '')}. Unlike the wall "
            "times above this does not move with the machine's load; `python3 bench/instructions.py` is the "
            "gate (exit 1 over budget).",
            "",
        ]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# Verdict: the targets above, what this run measured, met or not (stderr, and results.json)


def verdict(res: dict[str, Any], sections: list[str]) -> list[dict[str, Any]]:
    """One row per target of the sections measured in this run: section, target, measured, met
    (True, False, or None: nothing to judge). Proposed targets (issue 18, not adopted) stay out."""
    rows: list[dict[str, Any]] = []

    def row(section: str, target: str, measured: str, met: bool | None) -> None:
        rows.append({"section": section, "target": target, "measured": measured, "met": met})

    def num(v: Any, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    errors = res.get("errors") or {}
    for name in sections:
        sec = res.get(name)
        over_budget = name == "instructions" and (sec or {}).get("verdict") == "over"
        if name in errors and not over_budget:
            row(name, "the section runs", f"FAILED: {errors[name][:120]}", False)
            continue
        if not sec:
            continue
        if name == "engine":
            c = sec.get("comparison") or {}
            if c.get("target"):
                row(name, f"tick <= {TARGET_TICK_OVER_FASTSIM_STEP:g}x a FASTSim step (10 ms)",
                    f"{num(c.get('evsil_tick_over_fastsim_10ms_step'), '.2f')}x "
                    f"({num(c.get('evsil_tick_us'), '.2f')} us a tick)", c.get("target_met"))
            else:
                row(name, f"tick <= {TARGET_TICK_OVER_FASTSIM_STEP:g}x a FASTSim step (10 ms)",
                    f"FASTSim not measured: {((sec.get('fastsim') or {}).get('note') or '?')[:80]}", None)
        elif name == "lockstep":
            row(name, f"CLTC-P over udp <= {TARGET_LOCKSTEP_S:g} s",
                f"{num(sec.get('wall_time_s_median'), '.2f')} s median "
                f"({num(sec.get('realtime_factor_median'), '.0f')}x real time)", sec.get("target_met"))
            rt_ok = sec.get("round_trip_target_met") if sec.get("tick_over_round_trip") else None
            row(name, "tick over udp <= 2 bare round trips",
                f"{num(sec.get('tick_over_round_trip'), '.1f')} round trips "
                f"({num(sec.get('tick_us_median'), '.1f')} us)", rt_ok)
            bt = sec.get("batched") or {}
            if bt.get("runs"):
                row(name, f"CLTC-P over udp+batch <= {TARGET_LOCKSTEP_S:g} s",
                    f"{num(bt.get('wall_time_s_median'), '.2f')} s median", bt.get("target_met"))
                rt_b = bt.get("round_trip_target_met") if bt.get("tick_over_round_trip") else None
                row(name, "tick over udp+batch <= 2 bare round trips",
                    f"{num(bt.get('tick_over_round_trip'), '.2f')} round trips", rt_b)
        elif name == "realtime":
            limit = sec.get("judged_below_steal_pct")
            for cond, met in (sec.get("targets_idle_met") or {}).items():
                c = next((x for x in sec.get("conditions", []) if x["condition"] == cond), {})
                worst = lambda k: max(((c.get(n) or {}).get(k) or 0) for n in ("plant", "vcu"))  # noqa: E731
                probe_max = ((c.get("probe") or {}).get("lateness_us") or {}).get("max")
                measured = (f"p99 {worst('lateness_p99_us'):.0f} us, max {worst('lateness_max_us'):.0f} us "
                            f"(probe {num(probe_max, '.0f')} us), {worst('deadline_misses'):.0f} misses")
                steal = (sec.get("steal_pct") or {}).get(cond)
                if not met and limit is not None and steal is not None and steal >= limit:
                    measured += f"; steal {steal} %: not judged"
                    met = None
                row(name, f"{cond}: p99 <= {TARGET_P99_US:g} us, max <= probe + {TARGET_MAX_OVER_PROBE_US:g} us, "
                          "no misses", measured, met)
        elif name == "latency":
            p99s = {k: v.get("ticks_p99") for k, v in sec.items() if isinstance(v, dict) and "ticks_histogram" in v}
            row(name, f"loop latency p99 <= {TARGET_LATENCY_TICKS} ticks",
                ", ".join(f"{k} {num(v, '.0f')}" for k, v in p99s.items()) or "-", sec.get("target_met"))
        elif name == "memory":
            nodes = sec.get("nodes") or {}
            peaks = ", ".join(f"{k} {num(v.get('peak_rss_kb_report'), ',')} kB" for k, v in nodes.items())
            growth_ = ", ".join(f"{num((v.get('rss') or {}).get('growth_kb'), ',')}" for v in nodes.values())
            row(name, f"node peak RSS <= {TARGET_RSS_KB:,} kB, growth <= {GROWTH_LIMIT_KB} kB",
                f"{peaks}; growth {growth_} kB", sec.get("target_met"))
        elif name == "sweep":
            row(name, "points/s and scaling reported",
                f"{num(sec.get('points_per_s_all_cores'), '.2f')} points/s on {sec.get('cores')} core(s), "
                f"scaling {num(sec.get('scaling_1_to_all'), '.2f')}x", None)
        elif name == "instructions":
            if sec.get("skipped"):
                row(name, "within 1 % of bench/instructions.json", f"skipped: {sec['skipped']}", None)
            else:
                v = sec.get("verdict")
                row(name, "within 1 % of bench/instructions.json",
                    f"{sec.get('instructions', 0):,} = {num(sec.get('ratio'), '.4f')}x the budget ({v})",
                    None if v == "no budget" else v != "over")
    return rows


def print_verdict(rows: list[dict[str, Any]], gate: bool) -> None:
    if not rows:
        return
    met = {True: "yes", False: "NO", None: "-"}
    table = [("section", "target", "measured", "met")] + [
        (r["section"], r["target"], r["measured"], met[r["met"]]) for r in rows]
    widths = [max(len(t[i]) for t in table) for i in range(3)]
    missed = sum(1 for r in rows if r["met"] is False)
    log(f"verdict of this run: {len(rows)} target(s), {missed} missed"
        + (" (exit status 0 all the same: --gate makes a miss exit 1)" if missed and not gate else ""))
    for t in table:
        print("  " + "  ".join(c.ljust(w) for c, w in zip(t[:3], widths)) + "  " + t[3], file=sys.stderr)
    sys.stderr.flush()


# ---------------------------------------------------------------------------------------------


EPILOG = """\
Sections, in the order they run: engine (in-process CLTC-P against FASTSim 3), lockstep (CLTC-P
over the UDP bus, per frame and batched), realtime (NEDC in real time, idle and beside busy
loops, with and without --rt), latency (plant state -> VCU command -> applying tick, from the
logs), memory (RSS over range-cltc), sweep (evsil sweep points per second), instructions (the
engine's callgrind count against bench/instructions.json; skipped without valgrind).

Output: OUT/results.json and OUT/results.md, rewritten after every section (marked partial until
the last one is done); run folders and logs in RAW. The default OUT is bench/out/ (gitignored):
the project's committed figures, bench/results.*, change only with an explicit `--out bench`
(with --only, also --merge, so the other sections are kept). The bus.log and trace.csv of the
run folders are deleted once their figures are taken (--keep-logs keeps them).

At the end a verdict table (target, measured, met) goes to stderr.

Exit status: 0 when every selected section ran, whether or not its targets were met; 1 when a
section failed to run, or the instruction count is over its budget (bench/instructions.json: a
count does not move with the machine's load), or, with --gate, when a target was missed; 2 on a
usage error or missing binaries; 128+N when stopped by signal N (130 Ctrl-C, 143 SIGTERM, 129
SIGHUP), after the busy loops were stopped and the partial results written.
"""


def folder(text: str) -> Path:
    """--out, --raw: a path, not an empty word (which would be the current folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path (the current folder?): name the folder")
    return Path(text)


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=os.environ.get("EVSIL_BENCH_LAUNCHER") or "bench/macro.py",
                                 description=__doc__.split("\n\n", 1)[0], epilog=EPILOG,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer repetitions, 10 s real-time runs, 1 h of range")
    ap.add_argument("--only", default=",".join(BENCHES), metavar="SECTIONS",
                    help=f"comma-separated subset of {','.join(BENCHES)} (default: all)")
    ap.add_argument("--out", type=folder, default=DEFAULT_OUT,
                    help="where results.json/.md go (default bench/out; `--out bench` refreshes the "
                         "committed figures)")
    ap.add_argument("--raw", type=folder, default=None,
                    help="raw data and run folders (default bench/out with --out bench or bench/out, else OUT/out)")
    ap.add_argument("--merge", action="store_true",
                    help="with --only: keep the other sections of an existing OUT/results.json (each section "
                         "records when it was measured)")
    ap.add_argument("--realtime-idle-only", action="store_true",
                    help="real time: only the idle conditions (no busy loops beside a shared machine's other work)")
    ap.add_argument("--gate", action="store_true", help="exit 1 when a target of the verdict table was missed")
    ap.add_argument("--keep-logs", action="store_true",
                    help="keep the bus.log and trace.csv of the run folders (not range-cltc's: gigabytes)")
    # scripts/bench.sh: check the arguments (usage errors, exit 2) before it builds anything.
    ap.add_argument("--check-args", action="store_true", help=argparse.SUPPRESS)
    return ap


def command_line(argv: list[str]) -> str:
    """The command as it was typed (scripts/bench.sh says it is the launcher)."""
    launcher = os.environ.get("EVSIL_BENCH_LAUNCHER") or "python3 bench/macro.py"
    return " ".join([launcher, *(shlex.quote(a) for a in argv)])


def write_results(res: dict[str, Any], out: Path) -> None:
    """results.json and results.md, each replaced whole (a kill mid-write leaves the previous one)."""
    out.mkdir(parents=True, exist_ok=True)
    # The checkout's location is the machine's, not the result's: recorded as <repo>.
    for name, text in (("results.json", json.dumps(res, indent=2)), ("results.md", markdown(res))):
        tmp = out / f".{name}.tmp"
        tmp.write_text(text.replace(str(ROOT), "<repo>") + "\n")
        os.replace(tmp, out / name)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = parser()
    args = ap.parse_args(argv)
    only = [b.strip() for b in args.only.split(",") if b.strip()]
    if not only:
        ap.error(f"--only {args.only!r} names no section; choose from {', '.join(BENCHES)}")
    bad = [b for b in only if b not in BENCHES]
    if bad:
        ap.error(f"--only: unknown section(s) {', '.join(bad)}; choose from {', '.join(BENCHES)}")
    only = [b for b in BENCHES if b in only]  # the order they run in, each once
    out: Path = args.out
    committed = out.resolve() == COMMITTED_OUT.resolve()
    if committed and len(only) < len(BENCHES) and not args.merge:
        ap.error("--out bench with --only would drop the other sections from the committed "
                 "bench/results.*: add --merge (or drop --only)")
    if args.check_args:
        return 0
    for exe in (EVSIL, PLANT, ECU):
        if not exe.exists():
            print(f"bench: {exe} not found: run `cargo build --release` first (scripts/bench.sh does)",
                  file=sys.stderr)
            return 2
    global KEEP_LOGS
    KEEP_LOGS = args.keep_logs
    if args.raw:
        raw = args.raw
    elif committed or out.resolve() == DEFAULT_OUT.resolve():
        raw = DEFAULT_OUT
    else:
        raw = out / "out"
    install_signal_handlers()
    state: dict[str, Any] = {"argv": argv, "current": None, "done": [], "not_run": list(only)}
    res: dict[str, Any] = {}
    started = time.time()
    try:
        return run_sections(args, only, out, raw, res, state, started)
    except KeyboardInterrupt:
        for s_ in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(s_, signal.SIG_IGN)  # the clean-up is short: let it finish
        signum = INTERRUPTED["signal"] or signal.SIGINT
        name = signal.Signals(signum).name
        end_children()
        prune_runs(raw)
        where = f" during {state['current']}" if state["current"] else ""
        wrote = f"; no section done, {out / 'results.json'} left as it was"
        if state["done"]:
            res["partial"] = {"state": f"interrupted by {name}{where}", "done": state["done"],
                              "not_run": state["not_run"]}
            res["loadavg_end"] = loadavg()
            res["bench_wall_s"] = time.time() - started
            try:
                write_results(res, out)
                wrote = f"; partial results in {out / 'results.json'} ({', '.join(state['done']) or 'no section'} done)"
            except OSError as e:
                wrote = f"; could not write the partial results: {e}"
        print(f"[bench] interrupted ({name}){where}{wrote}", file=sys.stderr, flush=True)
        return 128 + signum
    except Exception as e:  # a bug: the finished sections are kept all the same, then the traceback
        if state["done"]:
            res["partial"] = {"state": f"crashed during {state['current'] or '?'}: {type(e).__name__}: {e}",
                              "done": state["done"], "not_run": state["not_run"]}
            try:
                write_results(res, out)
            except Exception:  # noqa: BLE001 (the original error is the one to see)
                pass
        raise
    finally:
        end_children()


def run_sections(args: argparse.Namespace, only: list[str], out: Path, raw: Path, res: dict[str, Any],
                 state: dict[str, Any], started: float) -> int:
    logs = raw / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    env = env_with_cycles()
    res.update({
        "command": command_line(state["argv"]),
        "quick": args.quick,
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime(started)),
        "machine": machine(),
        "env": {"EVSIL_CYCLE_PATH": env.get("EVSIL_CYCLE_PATH"), "RUST_BACKTRACE": env.get("RUST_BACKTRACE"),
                "RUST_LIB_BACKTRACE": env.get("RUST_LIB_BACKTRACE")},
    })
    errors: dict[str, str] = {}

    if args.merge and (out / "results.json").exists():
        try:
            old = json.loads((out / "results.json").read_text())
        except (OSError, json.JSONDecodeError):
            old = {}
        for name in BENCHES:
            if name not in only and name in old:
                res[name] = old[name]
        res["merged_from"] = {n: old.get(n, {}).get("measured_utc") for n in BENCHES if n not in only and n in old}

    def checkpoint(final: bool) -> None:
        res["errors"] = errors
        res["loadavg_end"] = loadavg()
        res["bench_wall_s"] = time.time() - started
        if final:
            res.pop("partial", None)
        else:
            res["partial"] = {"state": "running, or stopped without a word (killed)", "done": state["done"],
                              "not_run": state["not_run"]}
        write_results(res, out)

    def attempt(name: str, fn: Any) -> None:
        if name not in only:
            return
        state["current"] = name
        try:
            t0 = time.strftime("%Y-%m-%d %H:%M", time.gmtime())
            load0 = loadavg()
            res[name] = fn()
            res[name]["measured_utc"] = t0
            res[name]["loadavg_before"] = load0
            res[name]["quick"] = args.quick
        except BenchError as e:
            errors[name] = str(e)
            log(f"{name} FAILED: {e}")
        state["current"] = None
        state["done"].append(name)
        state["not_run"].remove(name)
        if state["not_run"]:
            checkpoint(final=False)

    attempt("engine", lambda: bench_engine(args.quick, env, raw, logs))
    attempt("lockstep", lambda: bench_lockstep(args.quick, env, raw, logs))
    attempt("realtime", lambda: bench_realtime(args.quick, env, raw, logs, args.realtime_idle_only))
    attempt("latency", lambda: bench_latency(res.get("realtime") if "realtime" in only else None,
                                             raw / "lockstep-0", raw, logs, env))
    attempt("memory", lambda: bench_memory(args.quick, env, raw, logs,
                                           {k: res.get(k) for k in ("lockstep", "realtime")}))
    attempt("sweep", lambda: bench_sweep(args.quick, env, raw, logs))
    attempt("instructions", bench_instructions)
    if res.get("instructions", {}).get("verdict") == "over" and "instructions" in only:
        # The one gate that does not move with the machine's load: a failed one exits 1.
        errors["instructions"] = f"instruction budget exceeded: {res['instructions']['text']}"
    prune_runs(raw)
    rows = verdict(res, only)
    res["verdict"] = rows
    checkpoint(final=True)
    log(f"wrote {out / 'results.json'} and {out / 'results.md'} in {res['bench_wall_s']:.0f} s")
    print_verdict(rows, args.gate)
    missed = any(r["met"] is False for r in rows)
    return 1 if errors or (args.gate and missed) else 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:  # before main() installed its handlers, or after it returned
        print("[bench] interrupted", file=sys.stderr)
        sys.exit(128 + (INTERRUPTED["signal"] or signal.SIGINT))
