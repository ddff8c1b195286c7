"""Tests for fastsim_cltc.py: the cycle loader rejects bad files, and the benchmark really drives CLTC-P.

Run with the bench venv (stdlib unittest, no extra dependency):

    bench/fastsim/.venv/bin/python -m unittest discover -s bench/fastsim -v

The end-to-end tests are skipped when fastsim is not importable or the CLTC-P file (ecu/cycles/cltc_p.csv) is absent.
"""

from __future__ import annotations

import importlib.util
import io
import json
import sys
import tempfile
import unittest
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import fastsim_cltc as bench  # noqa: E402

# Only look for fastsim: importing it here would load the Rust core before main() has set
# RUST_LIB_BACKTRACE, which is part of what the end-to-end test checks.
HAVE_FASTSIM = importlib.util.find_spec("fastsim") is not None

CLTC_P = bench.default_cycle_path()


class CycleLoaderTest(unittest.TestCase):
    def setUp(self) -> None:
        self._dir = tempfile.TemporaryDirectory()
        self.dir = Path(self._dir.name)

    def tearDown(self) -> None:
        self._dir.cleanup()

    def write(self, text: str) -> Path:
        path = self.dir / "cycle.csv"
        path.write_text(text, encoding="utf-8")
        return path

    def assert_rejected(self, text: str, *fragments: str) -> None:
        with self.assertRaises(bench.CycleError) as caught:
            bench.load_cycle_csv(self.write(text))
        for fragment in fragments:
            self.assertIn(fragment, str(caught.exception))

    def test_converts_kmh_to_mps_and_counts_steps(self) -> None:
        trace = bench.load_cycle_csv(self.write("time_s,speed_kmh\n0,0\n1,36\n2,72\n3,0\n"))
        self.assertEqual(trace.speed_mps, [0.0, 10.0, 20.0, 0.0])
        self.assertEqual(trace.steps, 3)
        self.assertEqual(trace.duration_s, 3.0)
        # Trapezoids: 5 + 15 + 10 m.
        self.assertAlmostEqual(trace.distance_km(), 0.030, places=12)

    def test_ignores_extra_columns_and_header_whitespace(self) -> None:
        trace = bench.load_cycle_csv(self.write("time_s, speed_kmh ,grade\n0,18,0\n1,18,0.01\n"))
        self.assertEqual(trace.speed_mps, [5.0, 5.0])

    def test_rejects_missing_file(self) -> None:
        with self.assertRaises(bench.CycleError) as caught:
            bench.load_cycle_csv(self.dir / "absent.csv")
        self.assertIn("--cycle", str(caught.exception))

    def test_rejects_missing_column(self) -> None:
        self.assert_rejected("time_s,speed_mps\n0,0\n1,1\n", "speed_kmh")

    def test_rejects_empty_file(self) -> None:
        self.assert_rejected("", "empty file")

    def test_rejects_non_numeric_cell_with_line(self) -> None:
        self.assert_rejected("time_s,speed_kmh\n0,0\n1,fast\n", ":3:", "'fast'")

    def test_rejects_non_finite_speed(self) -> None:
        self.assert_rejected("time_s,speed_kmh\n0,0\n1,nan\n", "not finite")

    def test_rejects_empty_cell(self) -> None:
        self.assert_rejected("time_s,speed_kmh\n0,0\n1,\n", "speed_kmh is empty")

    def test_rejects_negative_speed(self) -> None:
        self.assert_rejected("time_s,speed_kmh\n0,0\n1,-3\n", "negative")

    def test_rejects_time_going_backwards(self) -> None:
        self.assert_rejected("time_s,speed_kmh\n0,0\n2,10\n1,10\n", ":4:", "does not increase")

    def test_rejects_single_sample(self) -> None:
        self.assert_rejected("time_s,speed_kmh\n0,0\n", "at least two")

    def test_main_reports_bad_cycle_as_error_exit(self) -> None:
        path = self.write("time_s,speed_kmh\n0,0\n1,-1\n")
        err = io.StringIO()
        with redirect_stderr(err), redirect_stdout(io.StringIO()):
            code = bench.main(["--cycle", str(path), "--repeat", "1"])
        self.assertEqual(code, 2)
        self.assertIn("negative", err.getvalue())


class ResampleTest(unittest.TestCase):
    """--step-s: the cycle on a finer grid, for FASTSim at evsil's 10 ms tick."""

    def test_interpolates_linearly_between_samples(self) -> None:
        trace = bench.SpeedTrace(time_s=[0.0, 1.0, 2.0], speed_mps=[0.0, 1.0, 3.0])
        fine = bench.resample(trace, 0.25)
        self.assertEqual(fine.time_s, [0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0])
        for got, want in zip(fine.speed_mps, [0.0, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0]):
            self.assertAlmostEqual(got, want, places=12)
        self.assertEqual(fine.steps, 8)

    def test_cltc_p_at_10_ms_keeps_its_length_and_distance(self) -> None:
        if not CLTC_P.exists():
            self.skipTest(f"{CLTC_P} not present")
        trace = bench.load_cycle_csv(CLTC_P)
        fine = bench.resample(trace, 0.01)
        self.assertEqual(fine.steps, 180_000)
        self.assertAlmostEqual(fine.duration_s, trace.duration_s, places=6)
        self.assertAlmostEqual(fine.distance_km(), trace.distance_km(), places=6)

    def test_rejects_a_step_that_does_not_divide_the_cycle(self) -> None:
        trace = bench.SpeedTrace(time_s=[0.0, 1.0], speed_mps=[0.0, 1.0])
        with self.assertRaisesRegex(bench.CycleError, "whole number of steps"):
            bench.resample(trace, 0.3)
        with self.assertRaisesRegex(bench.CycleError, "positive"):
            bench.resample(trace, 0.0)


@unittest.skipUnless(HAVE_FASTSIM, "fastsim not installed: run bench/fastsim/setup.sh")
@unittest.skipUnless(CLTC_P.exists(), f"CLTC-P cycle not found at {CLTC_P}")
class CltcPRunTest(unittest.TestCase):
    """One short benchmark run, checked as a physics result and not only as a timing."""

    report: dict

    @classmethod
    def setUpClass(cls) -> None:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "report.json"
            with redirect_stdout(io.StringIO()), redirect_stderr(io.StringIO()):
                code = bench.main(["--cycle", str(CLTC_P), "--repeat", "2", "--json", str(out)])
            if code != 0:
                raise AssertionError(f"fastsim_cltc.main exited {code}")
            cls.report = json.loads(out.read_text(encoding="utf-8"))

    def test_cycle_is_the_full_cltc_p(self) -> None:
        self.assertEqual(self.report["sim_seconds"], 1800.0)
        self.assertEqual(self.report["steps"], 1800)
        self.assertEqual(self.report["result"]["simulated_until_s"], 1800.0)

    def test_drives_the_cltc_p_distance(self) -> None:
        result = self.report["result"]
        self.assertTrue(result["cycle_met"])
        # GB/T 38146.1 gives 14.48 km; the simulated vehicle must follow the trace to within 0.5 %.
        self.assertAlmostEqual(result["distance_km"], bench.CLTC_P_DISTANCE_KM, delta=0.005 * 14.48)
        self.assertAlmostEqual(result["distance_km"], self.report["cycle"]["trace_distance_km"], places=6)

    def test_road_load_energy_balance(self) -> None:
        # Over a cycle that starts and ends at rest on flat ground, kinetic and potential terms cancel:
        # tractive energy equals aerodynamic drag plus rolling resistance.
        r = self.report["result"]
        self.assertAlmostEqual(
            r["energy_tractive_kwh"], r["energy_drag_kwh"] + r["energy_rolling_kwh"], delta=1e-6
        )

    def test_battery_supplies_more_than_the_wheels_need(self) -> None:
        r = self.report["result"]
        # Driveline and motor losses, aux load, regen recovery < 100 %: battery output exceeds the
        # net wheel energy plus aux, and chemical energy exceeds terminal energy (internal loss).
        self.assertGreater(r["battery_energy_out_electrical_kwh"], r["energy_tractive_kwh"] + r["energy_aux_kwh"])
        self.assertGreater(r["battery_energy_out_chemical_kwh"], r["battery_energy_out_electrical_kwh"])
        # A compact BEV on CLTC-P: roughly 10-16 kWh/100 km at the battery terminals.
        self.assertGreater(r["consumption_kwh_per_100km"], 8.0)
        self.assertLess(r["consumption_kwh_per_100km"], 20.0)

    def test_error_backtraces_are_off_while_timing(self) -> None:
        # With RUST_BACKTRACE=1 (set on this project's machines) FASTSim's discarded internal errors
        # each capture a backtrace; the benchmark must time the model, not that.
        self.assertEqual(self.report["rust_backtrace_env"]["RUST_LIB_BACKTRACE"], "0")

    def test_walk_is_single_threaded(self) -> None:
        # CPU time over wall time of walk(): one busy core gives 1; above 1.5 would mean FASTSim spread
        # the work over threads, and the per-core comparison with evsil would need restating.
        self.assertLess(self.report["walk_cpu_over_wall"], 1.5)

    def test_timings_are_consistent(self) -> None:
        rep = self.report
        walk = rep["walk_ms"]
        self.assertLessEqual(walk["min"], walk["median"])
        self.assertLessEqual(walk["median"], walk["max"])
        self.assertAlmostEqual(
            rep["walk_us_per_sim_second_median"], walk["median"] * 1e3 / rep["sim_seconds"], places=9
        )
        self.assertEqual(rep["vehicle"]["type"], "BEV")


if __name__ == "__main__":
    unittest.main()
