"""Sensor-fault isolation through the FMUs (issue 23): the estimator FMU names a failed
accelerometer and carries on without it, its ports are declared, its state round-trips
with the bank running, and the closed loop keeps active control where it used to go to
the safe mode."""
import json

import numpy as np
import pytest
from fmpy import read_model_description

from conftest import run_cli
from amd_cosim.cosim.fmi_host import Component
from amd_cosim.cosim.master import Master
from amd_cosim.cosim.system import MEASUREMENTS
from amdcosim_physics import RESPONSE, PlantModel, PlantSimulator

DT = 0.001


def test_isolation_ports_are_declared(fmu_dir):
    md = read_model_description(str(fmu_dir / "estimator.fmu"))
    by_name = {v.name: v for v in md.modelVariables}
    for name in ("isolation", "isolation_detect_level", "isolation_ratio",
                 "isolation_hold_steps", "isolation_alarm_level", "stroke_max", "k_stop",
                 "c_stop"):
        assert by_name[name].causality == "parameter", name
        assert by_name[name].description
    for name in ("failed_sensors", "isolation_statistic", "failed_sensor_at"):
        assert by_name[name].causality == "output"
        assert by_name[name].description and by_name[name].start is not None


def _pair(fmu_dir, a_g, n, plant_sets, estimator_sets=None):
    plant = Component(fmu_dir / "plant.fmu", "plant")
    est = Component(fmu_dir / "estimator.fmu", "estimator")
    m = Master([plant, est], MEASUREMENTS, external={"plant.a_g": a_g, "estimator.a_g": a_g},
               record={"estimator": ["failed_sensors", "failed_sensor_at", "health_alarm",
                                     "est_displacement_3"]},
               unconnected_ok={"plant.U", "estimator.U"})
    res = m.run({"plant": {"noise_rms": 0.05, "noise_seed": 5, "configuration": "amd",
                           **plant_sets},
                 "estimator": {"noise_rms": 0.05, "configuration": "amd",
                               **(estimator_sets or {})}}, DT, n)
    return res, est


def test_stuck_floor_accelerometer_isolated_through_fmpy(fmu_dir, elcentro_490):
    """The plant's floor-2 accelerometer stuck at 0 from 3 s: the estimator FMU reports
    sensor 2 (bit 1) failed within 1 s, logs it, raises no health alarm, and its estimate
    stays finite; fault free nothing is isolated."""
    res, est = _pair(fmu_dir, elcentro_490, 6000,
                     {"sensor2_stuck": True, "sensor2_stuck_value": 0.0,
                      "sensor2_fault_start": 3.0})
    failed = res["estimator.failed_sensors"]
    assert failed[-1] == 2
    at = res["estimator.failed_sensor_at"][-1]
    assert 3.0 < at < 4.0
    assert np.all(failed[res.time < at - 1e-9] == 0)
    assert np.all(res["estimator.health_alarm"] == 0)
    assert np.all(np.isfinite(res["estimator.est_displacement_3"]))
    assert any("sensor2 (floor 2) failed" in line for line in est.log)
    clean, _ = _pair(fmu_dir, elcentro_490, 6000, {})
    assert np.all(clean["estimator.failed_sensors"] == 0)
    assert clean["estimator.failed_sensor_at"][-1] == -1.0


def test_isolation_off_is_todays_estimator(fmu_dir, elcentro_490):
    res, _ = _pair(fmu_dir, elcentro_490, 5000,
                   {"sensor2_stuck": True, "sensor2_fault_start": 3.0}, {"isolation": False})
    assert np.all(res["estimator.failed_sensors"] == 0)
    assert res["estimator.health_alarm"][-1] == 1          # the NIS test, as before


def test_state_round_trip_with_the_bank_running(fmu_dir, elcentro_490):
    """fmi2GetFMUstate while the bank runs (a reading corrupted from step 100), then the
    same inputs again after fmi2SetFMUstate: the outputs repeat bit for bit."""
    model = PlantModel.build(configuration="amd")
    sim = PlantSimulator(model, noise_rms=0.05, noise_seed=1)
    meas = RESPONSE["measured_acceleration"]
    rows = []
    for k in range(2600):
        sim.step(elcentro_490[k], 0.0, DT)
        rows.append(sim.response[meas].copy())
    Y = np.array(rows)
    Y[2000:, 0] = 0.0                                       # floor 1 stuck
    c = Component(fmu_dir / "estimator.fmu", "estimator_state")
    c.set_start_values({"noise_rms": 0.05, "configuration": "amd"})
    c.initialize(0.0)
    names = ["measured_acceleration_1", "measured_acceleration_2", "measured_acceleration_3",
             "measured_damper_acceleration", "a_g", "U"]

    def go(k0, k1):
        out = []
        for k in range(k0, k1):
            c.set_reals(names, [*Y[k], elcentro_490[k], 0.0])
            c.do_step(k * DT, DT)
            out.append(c.get(["est_displacement_3", "isolation_statistic", "failed_sensors"]))
        return np.array(out, dtype=float)
    go(0, 2030)
    state = c.get_state()
    first = go(2030, 2600)
    assert first[-1, 2] == 1                                # isolated in this stretch
    assert np.any(first[:, 1] > 0)                          # the bank ran in it
    c.set_state(state)
    np.testing.assert_array_equal(go(2030, 2600), first)


def test_closed_loop_keeps_active_control_with_a_failed_accelerometer(tmp_path, fmu_dir):
    """The issue's case: one accelerometer stuck at 0 from 2 s sent both controllers to the
    TMD. With isolation the practical MRSMC continues without it: no safe mode, the sensor
    named in metrics.json and report.md."""
    out = tmp_path / "run"
    r = run_cli("run", "--record", "elcentro-s00e", "--controller", "mrsmc", "--force-limit",
                "1e6", "--stroke-limit", "0.7", "--strategies", "amd", "--duration", "12",
                "--fault", "sensor1:stuck=0@2s", "--fmus", str(fmu_dir), "--out", str(out),
                "--no-figures", "--quiet")
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())["runs"]["amd"]
    assert m["safe_mode"] is False
    assert m["sensor_isolated"] == "sensor1"
    assert 2.0 < m["sensor_isolated_at_s"] < 3.0
    assert "sensor1 at" in (out / "report.md").read_text()
