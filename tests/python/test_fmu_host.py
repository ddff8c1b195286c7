"""evsil-fmu-host as a process on the UDP bus, started by hand as `evsil run
--vcu fmu:PATH` will start it: exported FMUs next to the native peer, in
lockstep and in real time. The exit report names the FMU and the mapping.
(The byte-for-byte comparison with the native nodes is fmu/host/tests/inproc.rs.)"""

from __future__ import annotations

import json
import subprocess
import time

import pytest

from conftest import ROOT

fmpy = pytest.importorskip("fmpy")


def binary(evsil_bin, name):
    p = evsil_bin.parent / name
    assert p.exists(), f"{p} is missing: cargo build --release --workspace"
    return str(p)


@pytest.fixture(scope="module")
def fmus(evsil_bin, tmp_path_factory):
    out = tmp_path_factory.mktemp("fmus")
    made = {}
    for side, v in (("vcu", 2), ("plant", 3)):
        path = out / f"{side}{v}.fmu"
        subprocess.run(
            [str(evsil_bin), "fmu", "export", side, "--fmi", str(v), "--out", str(path)], check=True, timeout=60
        )
        made[side] = path
    return made


def run_pair(plant_cmd, vcu_cmd, timeout=60):
    """Starts both, waits for both; returns (plant, vcu) (returncode, stderr)."""
    v = subprocess.Popen(vcu_cmd, stderr=subprocess.PIPE, text=True)
    p = subprocess.Popen(plant_cmd, stderr=subprocess.PIPE, text=True)
    try:
        pe = p.communicate(timeout=timeout)[1]
        ve = v.communicate(timeout=timeout)[1]
    finally:
        for proc in (p, v):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    return (p.returncode, pe), (v.returncode, ve)


def test_vcu_fmu_in_lockstep_on_udp_matches_the_native_vcu(netns, evsil_bin, fmus, tmp_path):
    scenario = str(ROOT / "scenarios" / "accel-50.toml")
    reports = {}
    for label, vcu in (
        ("native", [binary(evsil_bin, "evsil-ecu")]),
        ("fmu", [binary(evsil_bin, "evsil-fmu-host"), "--side", "vcu", "--fmu", str(fmus["vcu"])]),
    ):
        pr, vr = tmp_path / f"{label}-plant.json", tmp_path / f"{label}-vcu.json"
        common = ["--scenario", scenario, "--bus", "udp"]
        plant = [binary(evsil_bin, "evsil-plant"), *common, "--duration", "10", "--report", str(pr)]
        (pc, pe), (vc, ve) = run_pair(plant, [*vcu, *common, "--report", str(vr)])
        assert (pc, vc) == (0, 0), f"{label}: plant {pc} {pe[-2000:]}\nvcu {vc} {ve[-2000:]}"
        reports[label] = (json.loads(pr.read_text()), json.loads(vr.read_text()))
    (np_, nv), (fp, fv) = reports["native"], reports["fmu"]
    # The plant saw the same traffic from both VCUs, all of it valid.
    for key in ("ticks", "frames_received", "e2e_rejected"):
        assert fp[key] == np_[key], key
    assert fp["stats"]["e2e"] == np_["stats"]["e2e"]
    assert fp["e2e_rejected"] == 0 and fv["e2e_rejected"] == 0
    # The host authenticated the FMU's commands as the native VCU does: the
    # plant verified every one of them and rejected none.
    assert fp["stats"]["secoc"] == np_["stats"]["secoc"]
    assert fp["counters"]["secoc_rejected"] == 0
    assert fp["counters"]["secoc_ok"] == np_["counters"]["secoc_ok"] > 0
    md = fmpy.read_model_description(str(fmus["vcu"]))
    fmu = fv["fmu"]
    assert fmu["model_name"] == md.modelName
    assert fmu["token"] == md.guid
    assert fmu["generation_tool"].startswith("evsil")
    assert fmu["version"] == "2.0"
    assert fmu["mapping"]["file"] is None
    assert fmu["mapping"]["inputs"]["VehicleSpeed"] == "VehicleSpeed"
    assert fmu["mapping"]["outputs"]["MotorTorqueReq"] == "MotorTorqueReq"


def test_plant_fmu_in_real_time_against_the_native_vcu(netns, evsil_bin, fmus, tmp_path):
    scenario = str(ROOT / "scenarios" / "accel-50.toml")
    start = time.monotonic_ns() + 1_500_000_000
    common = ["--scenario", scenario, "--bus", "udp", "--mode", "realtime", "--start-at-ns", str(start)]
    pr, vr = tmp_path / "plant.json", tmp_path / "vcu.json"
    plant = [binary(evsil_bin, "evsil-fmu-host"), "--side", "plant", "--fmu", str(fmus["plant"]), *common]
    plant += ["--duration", "2", "--report", str(pr)]
    vcu = [binary(evsil_bin, "evsil-ecu"), *common, "--max-time", "2", "--report", str(vr)]
    (pc, pe), (vc, ve) = run_pair(plant, vcu)
    assert (pc, vc) == (0, 0), f"plant {pc} {pe[-2000:]}\nvcu {vc} {ve[-2000:]}"
    p, v = json.loads(pr.read_text()), json.loads(vr.read_text())
    assert p["mode"] == "realtime" and p["ticks"] >= 190
    assert p["fmu"]["version"] == "3.0" and p["fmu"]["model_name"].startswith("evsil plant")
    # The host verified the native VCU's commands for the plant FMU (counted per message).
    assert set(p["stats"]["secoc"]) == {"VCU_MotorCmd", "VCU_BrakeCmd", "VCU_Status"}
    assert all(c["ok"] > 0 for c in p["stats"]["secoc"].values())
    # The VCU received the plant FMU's frames every tick, E2E intact.
    assert v["e2e_rejected"] == 0
    assert v["frames_received"] >= 5 * 190
