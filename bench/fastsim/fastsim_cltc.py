#!/usr/bin/env python3
"""FASTSim 3 reference benchmark: one bundled BEV driven over CLTC-P, timed per simulated second.

This is the comparison point for evsil's in-process plant speed. FASTSim is a backward-facing,
1 s-step vehicle model with a Rust core; evsil runs a forward model at 10 ms steps. Both are reduced to
wall-clock time per simulated second of the same cycle (see README.md for what that does and does not
compare).

Usage (from the repository root, after bench/fastsim/setup.sh):

    bench/fastsim/.venv/bin/python bench/fastsim/fastsim_cltc.py [--cycle PATH] [--repeat N] [--json OUT]

The vehicle and the cycle are loaded once. One cold run is timed and reported on its own (first-call
cost), then N timed runs each build a fresh ``SimDrive`` (reported as setup) and call ``walk()``
(reported as walk). A JSON report goes to stdout and, with --json, to a file; a one-line summary goes to
stderr.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import platform
import statistics
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# The CLTC-P table evsil builds in (ecu/cycles/, with its source in the README there).
DEFAULT_CYCLE = Path(__file__).resolve().parents[2] / "ecu" / "cycles" / "cltc_p.csv"

# Non-thermal BEV bundled with fastsim 3.1: no cabin/HVAC/battery-thermal model, so the timing is the
# plain longitudinal powertrain, which is what evsil's plant models.
DEFAULT_VEHICLE = "2022_Renault_Zoe_ZE50_R135.yaml"

# CLTC-P (GB/T 38146.1-2019, passenger cars): 1800 s, 14.48 km.
CLTC_P_DISTANCE_KM = 14.48

KMH_PER_MPS = 3.6
J_PER_KWH = 3.6e6


class CycleError(ValueError):
    """The drive-cycle file is missing, unreadable or not a valid speed trace."""


class BenchError(RuntimeError):
    """FASTSim could not be imported, or a run failed or did not drive the cycle."""


@dataclass(frozen=True)
class SpeedTrace:
    """A drive cycle as read from a ``time_s,speed_kmh`` CSV, speed already converted to m/s."""

    time_s: list[float]
    speed_mps: list[float]

    @property
    def duration_s(self) -> float:
        return self.time_s[-1] - self.time_s[0]

    @property
    def steps(self) -> int:
        """FASTSim takes one step per interval between samples."""
        return len(self.time_s) - 1

    def distance_km(self) -> float:
        """Trapezoidal distance of the trace itself, to compare with what the simulation drove."""
        metres = 0.0
        for i in range(1, len(self.time_s)):
            dt = self.time_s[i] - self.time_s[i - 1]
            metres += 0.5 * (self.speed_mps[i] + self.speed_mps[i - 1]) * dt
        return metres / 1000.0


def load_cycle_csv(path: Path) -> SpeedTrace:
    """Read a ``time_s,speed_kmh`` CSV (extra columns ignored) into a validated :class:`SpeedTrace`.

    Rejects, naming the file and line: a missing file or column, non-numeric or non-finite cells,
    negative speed, time that does not strictly increase, and traces with fewer than two samples.
    """
    try:
        handle = path.open(newline="", encoding="utf-8")
    except OSError as err:
        raise CycleError(
            f"cannot open cycle file {path}: {err.strerror}; pass --cycle PATH to a time_s,speed_kmh CSV"
        ) from err
    time_s: list[float] = []
    speed_mps: list[float] = []
    with handle:
        reader = csv.DictReader(handle)
        header = [name.strip() for name in (reader.fieldnames or [])]
        missing = [col for col in ("time_s", "speed_kmh") if col not in header]
        if missing:
            raise CycleError(
                f"{path}: header {header or '(empty file)'} lacks column(s) {missing}; "
                "expected a CSV whose first line names time_s and speed_kmh"
            )
        reader.fieldnames = header
        try:
            for row in reader:
                line = reader.line_num
                t = _finite_cell(path, line, "time_s", row.get("time_s"))
                kmh = _finite_cell(path, line, "speed_kmh", row.get("speed_kmh"))
                if kmh < 0.0:
                    raise CycleError(f"{path}:{line}: speed_kmh {kmh} is negative; a cycle speed is >= 0")
                if time_s and t <= time_s[-1]:
                    raise CycleError(
                        f"{path}:{line}: time_s {t} does not increase (previous {time_s[-1]}); "
                        "samples must be in strictly increasing time order"
                    )
                time_s.append(t)
                speed_mps.append(kmh / KMH_PER_MPS)
        except (csv.Error, UnicodeDecodeError) as err:
            raise CycleError(f"{path}: not a readable CSV ({err})") from err
    if len(time_s) < 2:
        raise CycleError(f"{path}: {len(time_s)} sample(s); a cycle needs at least two")
    return SpeedTrace(time_s=time_s, speed_mps=speed_mps)


def resample(trace: SpeedTrace, step_s: float) -> SpeedTrace:
    """The trace linearly interpolated onto a grid of ``step_s`` from its first sample (the last grid
    point is the trace's end when the duration is a whole number of steps, as for CLTC-P at 10 ms).

    FASTSim then takes one step per ``step_s``, which is how evsil's 10 ms tick is compared with a
    FASTSim step of the same length: the same cycle, the same number of steps per simulated second.
    """
    if not (step_s > 0.0 and math.isfinite(step_s)):
        raise CycleError(f"--step-s {step_s}: give a positive step in seconds")
    t0, duration = trace.time_s[0], trace.duration_s
    n = int(round(duration / step_s))
    if n < 1 or abs(n * step_s - duration) > 1e-9 * max(1.0, duration):
        raise CycleError(f"--step-s {step_s}: the cycle's {duration} s is not a whole number of steps")
    times = [t0 + k * step_s for k in range(n + 1)]
    speeds: list[float] = []
    j = 0
    for t in times:
        while j + 1 < len(trace.time_s) - 1 and trace.time_s[j + 1] < t:
            j += 1
        ta, tb = trace.time_s[j], trace.time_s[j + 1]
        va, vb = trace.speed_mps[j], trace.speed_mps[j + 1]
        f = min(1.0, max(0.0, (t - ta) / (tb - ta)))
        speeds.append(va + (vb - va) * f)
    return SpeedTrace(time_s=times, speed_mps=speeds)


def _finite_cell(path: Path, line: int, column: str, cell: str | None) -> float:
    if cell is None or cell.strip() == "":
        raise CycleError(f"{path}:{line}: {column} is empty")
    try:
        value = float(cell)
    except ValueError:
        raise CycleError(f"{path}:{line}: {column} {cell!r} is not a number") from None
    if not math.isfinite(value):
        raise CycleError(f"{path}:{line}: {column} {cell!r} is not finite")
    return value


# FASTSim's core builds `anyhow` errors on its normal path (and discards them). With RUST_BACKTRACE=1 in
# the environment, as on this project's Rust machines, every one of them captures a stack backtrace and
# walk() gets about 10x slower. RUST_LIB_BACKTRACE=0 turns that off for error values only (panics still
# print a backtrace). It has to be in the environment before the first capture, so before the import.
BACKTRACE_ENV = ("RUST_BACKTRACE", "RUST_LIB_BACKTRACE")


def configure_rust_backtraces(keep: bool) -> dict[str, str | None]:
    """Unless ``keep``, disable error-value backtraces in the Rust core; return the env as it then is."""
    if not keep:
        os.environ["RUST_LIB_BACKTRACE"] = "0"
    return {name: os.environ.get(name) for name in BACKTRACE_ENV}


def import_fastsim() -> Any:
    """Import fastsim, with a message that says how to get it when it is missing."""
    try:
        import fastsim  # noqa: PLC0415  (imported late so --help and the cycle checks work without it)
    except ImportError as err:
        raise BenchError(
            f"cannot import fastsim ({err}); run bench/fastsim/setup.sh and use bench/fastsim/.venv/bin/python"
        ) from err
    return fastsim


def vehicle_summary(veh: Any) -> dict[str, Any]:
    """Name and headline specs of a FASTSim vehicle, read from its serialized form."""
    d = veh.to_dict()
    summary: dict[str, Any] = {
        "name": d.get("name"),
        "type": veh.veh_type(),
        "mass_kg": d.get("mass_kilograms"),
        "save_interval": veh.save_interval,
    }
    bev = d.get("pt_type", {}).get("BEV")
    if bev is not None:
        summary["motor_power_max_kw"] = bev["em"]["pwr_out_max_watts"] / 1e3
        summary["battery_capacity_kwh"] = bev["res"]["energy_capacity_joules"] / J_PER_KWH
        summary["battery_soc_window"] = [bev["res"]["min_soc"], bev["res"]["max_soc"]]
        summary["transmission_eff"] = bev["transmission"]["eff_interp"]
    chassis = d.get("chassis", {})
    summary["drag_coef"] = chassis.get("drag_coef")
    summary["frontal_area_m2"] = chassis.get("frontal_area_square_meters")
    summary["rolling_resistance_coef"] = chassis.get("wheel_rr_coef")
    summary["aux_power_w"] = d.get("pwr_aux_base_watts")
    return summary


def result_summary(sim_drive: Any) -> dict[str, Any]:
    """What the finished run reports: distance, cycle trace met, energy at the wheels and the battery."""
    d = sim_drive.to_dict()
    veh = d["veh"]
    state = veh["state"]
    distance_km = state["dist_meters"] / 1000.0
    out: dict[str, Any] = {
        "distance_km": distance_km,
        "cycle_met": state["cyc_met_overall"],
        "simulated_until_s": state["time_seconds"],
        "energy_tractive_kwh": state["energy_tractive_joules"] / J_PER_KWH,
        "energy_drag_kwh": state["energy_drag_joules"] / J_PER_KWH,
        "energy_rolling_kwh": state["energy_rr_joules"] / J_PER_KWH,
        "energy_aux_kwh": state["energy_aux_joules"] / J_PER_KWH,
    }
    bev = veh.get("pt_type", {}).get("BEV")
    if bev is not None:
        res = bev["res"]["state"]
        electrical_kwh = res["energy_out_electrical_joules"] / J_PER_KWH
        out.update(
            battery_energy_out_electrical_kwh=electrical_kwh,
            battery_energy_out_chemical_kwh=res["energy_out_chemical_joules"] / J_PER_KWH,
            battery_soc_end=res["soc"],
            consumption_kwh_per_100km=(electrical_kwh / distance_km * 100.0) if distance_km > 0 else None,
        )
    return out


def _without_backtrace(err: Exception) -> str:
    """The Rust error's message without the stack dump anyhow appends when backtraces are enabled."""
    return str(err).split("\nStack backtrace:", 1)[0].rstrip()


@dataclass(frozen=True)
class RunTiming:
    setup_s: float
    walk_s: float
    walk_cpu_s: float


def timed_run(fastsim: Any, veh: Any, cyc: Any, method: str = "walk") -> tuple[RunTiming, Any]:
    """Build a SimDrive (copies vehicle and cycle into the Rust struct) and drive the whole cycle.

    ``method`` is ``walk`` or ``run``; in fastsim 3.1 ``walk`` is a deprecated alias of ``run``.
    """
    t0 = time.perf_counter()
    sim_drive = fastsim.SimDrive(veh, cyc)
    drive = getattr(sim_drive, method)
    t1 = time.perf_counter()
    c0 = time.process_time()
    drive()
    c1 = time.process_time()
    t2 = time.perf_counter()
    return RunTiming(setup_s=t1 - t0, walk_s=t2 - t1, walk_cpu_s=c1 - c0), sim_drive


def _us(seconds: float) -> float:
    return seconds * 1e6


def _stats_ms(values: list[float]) -> dict[str, float]:
    return {
        "min": min(values) * 1e3,
        "median": statistics.median(values) * 1e3,
        "mean": statistics.fmean(values) * 1e3,
        "max": max(values) * 1e3,
    }


def machine_info() -> dict[str, Any]:
    info: dict[str, Any] = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "loadavg_1_5_15": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }
    try:
        for line in Path("/proc/cpuinfo").read_text(encoding="utf-8").splitlines():
            if line.startswith("model name"):
                info["cpu_model"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return info


def default_cycle_path() -> Path:
    return DEFAULT_CYCLE


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    parser.add_argument(
        "--cycle",
        type=Path,
        default=default_cycle_path(),
        help="time_s,speed_kmh CSV (default: ecu/cycles/cltc_p.csv of this repository)",
    )
    parser.add_argument(
        "--step-s",
        type=float,
        default=None,
        help="resample the cycle linearly to this step (s), e.g. 0.01 for evsil's 10 ms tick "
        "(default: the file's own steps, 1 s for CLTC-P)",
    )
    parser.add_argument("--repeat", type=int, default=20, help="timed runs after the cold run (default: 20)")
    parser.add_argument("--json", type=Path, metavar="OUT", help="also write the JSON report to OUT")
    parser.add_argument(
        "--vehicle",
        default=DEFAULT_VEHICLE,
        help=f"bundled vehicle resource (fastsim.Vehicle.list_resources()) or a vehicle YAML path "
        f"(default: {DEFAULT_VEHICLE})",
    )
    parser.add_argument(
        "--method",
        choices=("walk", "run"),
        default="walk",
        help="SimDrive method to time (default: walk; fastsim >= 3.1 names it run and keeps walk as alias)",
    )
    parser.add_argument(
        "--rust-backtraces",
        action="store_true",
        help="keep RUST_(LIB_)BACKTRACE as inherited instead of forcing RUST_LIB_BACKTRACE=0 "
        "(with RUST_BACKTRACE=1 this measures backtrace capture, not the model)",
    )
    parser.add_argument(
        "--no-history",
        action="store_true",
        help="do not record per-step history (save_interval None); default keeps the vehicle file's",
    )
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error(f"--repeat must be at least 1, got {args.repeat}")
    return args


def load_vehicle(fastsim: Any, vehicle: str) -> Any:
    path = Path(vehicle)
    try:
        if path.suffix in (".yaml", ".yml", ".json", ".toml") and path.exists():
            return fastsim.Vehicle.from_file(str(path))
        return fastsim.Vehicle.from_resource(vehicle)
    except Exception as err:  # the Rust core raises plain Exception subclasses with its own message
        known = ", ".join(str(name) for name in fastsim.Vehicle.list_resources())
        raise BenchError(f"cannot load vehicle {vehicle!r}: {err}; bundled vehicles: {known}") from err


def run_benchmark(args: argparse.Namespace) -> dict[str, Any]:
    load_before = machine_info()
    trace = load_cycle_csv(args.cycle)
    if args.step_s is not None:
        trace = resample(trace, args.step_s)

    rust_env = configure_rust_backtraces(keep=args.rust_backtraces)
    t0 = time.perf_counter()
    fastsim = import_fastsim()
    import_s = time.perf_counter() - t0

    veh = load_vehicle(fastsim, args.vehicle)
    if args.no_history:
        veh.set_save_interval(None)
    try:
        cyc = fastsim.Cycle.from_dict(
            {"time_seconds": trace.time_s, "speed_meters_per_second": trace.speed_mps}
        )
    except Exception as err:
        raise BenchError(f"FASTSim rejected the cycle from {args.cycle}: {err}") from err

    # fastsim 3.1 warns on every walk() call that it is a deprecated alias of run(); the alias is what
    # this benchmark was asked to time, so say it once in the report instead of once per run.
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings(
                "ignore", message=r"SimDrive\.walk is deprecated", category=DeprecationWarning
            )
            cold, sim_drive = timed_run(fastsim, veh, cyc, args.method)
            runs: list[RunTiming] = []
            for _ in range(args.repeat):
                # Free the previous run outside the timed region so its deallocation is not billed to the next.
                del sim_drive
                timing, sim_drive = timed_run(fastsim, veh, cyc, args.method)
                runs.append(timing)
    except Exception as err:
        raise BenchError(
            f"FASTSim {args.method}() failed on {args.cycle} with {args.vehicle}: {_without_backtrace(err)}"
        ) from err

    result = result_summary(sim_drive)
    if not result["cycle_met"]:
        raise BenchError(
            f"{args.vehicle} did not follow the cycle trace (cyc_met_overall false); timings would not "
            "be comparable"
        )

    sim_seconds = trace.duration_s
    walk = [r.walk_s for r in runs]
    setup = [r.setup_s for r in runs]
    total = [r.setup_s + r.walk_s for r in runs]
    walk_median = statistics.median(walk)
    cpu_over_wall = sum(r.walk_cpu_s for r in runs) / sum(walk)

    return {
        "fastsim_version": fastsim.__version__,
        "api": f"SimDrive(veh, cyc).{args.method}()",
        "vehicle": vehicle_summary(veh),
        "cycle": {
            "path": str(args.cycle),
            "samples": len(trace.time_s),
            "trace_distance_km": trace.distance_km(),
            "reference_distance_km": CLTC_P_DISTANCE_KM,
        },
        "sim_seconds": sim_seconds,
        "steps": trace.steps,
        "step_s": sim_seconds / trace.steps,
        "repeat": args.repeat,
        "rust_backtrace_env": rust_env,
        "import_fastsim_s": import_s,
        "first_run_ms": {"setup": cold.setup_s * 1e3, "walk": cold.walk_s * 1e3},
        "setup_ms": _stats_ms(setup),
        "walk_ms": _stats_ms(walk),
        "setup_plus_walk_ms": _stats_ms(total),
        "walk_us_per_sim_second_median": _us(walk_median) / sim_seconds,
        "setup_plus_walk_us_per_sim_second_median": _us(statistics.median(total)) / sim_seconds,
        "walk_us_per_step_median": _us(walk_median) / trace.steps,
        "realtime_factor_median": sim_seconds / walk_median,
        # ~1.0 means walk() kept one core busy and no more: single-threaded.
        "walk_cpu_over_wall": cpu_over_wall,
        "result": result,
        "machine": {**load_before, "loadavg_after_1_5_15": machine_info()["loadavg_1_5_15"]},
    }


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        report = run_benchmark(args)
    except (CycleError, BenchError) as err:
        print(f"fastsim_cltc: error: {err}", file=sys.stderr)
        return 2
    text = json.dumps(report, indent=2)
    print(text)
    if args.json is not None:
        try:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(text + "\n", encoding="utf-8")
        except OSError as err:
            print(f"fastsim_cltc: error: cannot write {args.json}: {err.strerror}", file=sys.stderr)
            return 2
    r = report["result"]
    print(
        f"fastsim {report['fastsim_version']} {report['vehicle']['name']}: {args.method}() median "
        f"{report['walk_ms']['median']:.2f} ms = {report['walk_us_per_sim_second_median']:.2f} us/sim-s "
        f"({report['steps']} steps), {r['distance_km']:.3f} km, "
        f"{r.get('consumption_kwh_per_100km') or float('nan'):.2f} kWh/100km",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
