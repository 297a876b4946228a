"""The plant's ``applied_force`` (the force that acted) against ``actuator_force`` (the load
cell's reading), through fmpy on the built plant FMU, and the run's force metrics computed
from the truth: finite under a load-cell dropout."""
import json
import math
import re

import h5py
import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from conftest import expect_clean_exit, run_cli

DT = 1e-3
N = 2000
#: an actuator that is not ideal, so that the force that acted is not the command:
#: a delay of 2 steps, a 10 ms lag and a 250 kN limit (the command reaches 300 kN)
ACTUATOR = {"actuator_delay": 0.002, "actuator_lag": 0.01, "actuator_force_limit": 2.5e5}
OUT = ["actuator_force", "applied_force", "interstory_drift_1", "damper_stroke"]
READ, TRUE, DRIFT, STROKE = range(4)
FORCE_METRICS = ("peak_applied_force_N", "peak_power_W", "mean_power_W",
                 "mean_abs_force_last_20s_N", "peak_force_over_weight")


@pytest.fixture(scope="module")
def plant(fmus, tmp_path_factory):
    """(model description, unzipped plant FMU, value references by name)."""
    path = str(fmus["plant"])
    md = read_model_description(path)
    unzip = extract(path, unzipdir=str(tmp_path_factory.mktemp("plant_applied_force")))
    return md, unzip, {v.name: v.valueReference for v in md.modelVariables}


@pytest.fixture(scope="module")
def drive(elcentro_490):
    t = np.arange(N) * DT
    return elcentro_490[:N], 3e5 * np.sin(2 * np.pi * 1.5 * t)


class Plant:
    """One plant instance through fmpy's FMU2Slave, configured ``amd``."""

    def __init__(self, plant, sets, name):
        md, unzip, self.vr = plant
        types = {v.name: v.type for v in md.modelVariables}
        self.s = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                           modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
        self.s.instantiate()
        self.s.setupExperiment(startTime=0.0)
        for k, v in {"configuration": "amd", "noise_rms": 0.05, **sets}.items():
            if types[k] == "String":
                self.s.setString([self.vr[k]], [v])
            elif types[k] == "Boolean":
                self.s.setBoolean([self.vr[k]], [bool(v)])
            elif types[k] == "Integer":
                self.s.setInteger([self.vr[k]], [int(v)])
            else:
                self.s.setReal([self.vr[k]], [float(v)])
        self.s.enterInitializationMode()
        self.s.exitInitializationMode()
        self.k = 0
        self._out = [self.vr[n] for n in OUT]

    def read(self):
        return self.s.getReal(self._out)

    def steps(self, a_g, U):
        rows = []
        for a, u in zip(a_g, U):
            self.s.setReal([self.vr["a_g"], self.vr["U"]], [float(a), float(u)])
            self.s.doStep(self.k * DT, DT)
            self.k += 1
            rows.append(self.read())
        return np.array(rows)

    def close(self):
        self.s.terminate()
        self.s.freeInstance()


def _run(plant, drive, sets, name):
    p = Plant(plant, {**ACTUATOR, **sets}, name)
    try:
        first = p.read()
        rows = p.steps(*drive)
    finally:
        p.close()
    return np.array(first), rows


@pytest.fixture(scope="module")
def clean(plant, drive):
    return _run(plant, drive, {}, "plant_af_clean")[1]


def test_applied_force_is_declared(plant):
    md, _, _ = plant
    var = {v.name: v for v in md.modelVariables}["applied_force"]
    assert (var.type, var.causality, var.unit) == ("Real", "output", "N")
    assert float(var.start) == 0.0
    assert var.description == ("force the actuator applied to the damper and floor 3 (the "
                               "truth; actuator_force is the load cell's reading)")
    (unknown,) = [u for u in md.outputs if u.variable.name == "applied_force"]
    assert unknown.dependencies == []          # no direct feedthrough from a_g or U


@pytest.mark.parametrize("sets", [
    {},
    # faults elsewhere (the fault injector runs) but none of the load cell; an actuator
    # fault changes the force that acts, and the load cell reads it
    {"sensor3_bias": 0.5, "sensor2_dropout": True, "sensor2_fault_start": 0.3,
     "actuator_force_scale": 0.5, "actuator_fault_start": 1.0},
    # a load-cell fault whose window has not started (it starts after the run)
    {"loadcell_bias": 2e5, "loadcell_fault_start": 100.0},
], ids=["fault-free", "other-faults", "loadcell-not-yet"])
def test_without_a_load_cell_fault_applied_force_is_actuator_force(plant, drive, sets):
    first, rows = _run(plant, drive, sets, "plant_af_equal")
    assert first.tolist() == [0.0, 0.0, 0.0, 0.0]
    # the same float, bit for bit, at every step
    assert rows[:, TRUE].tobytes() == rows[:, READ].tobytes()
    # and it is the force after the actuator model, not the command: the limit is reached
    assert np.all(np.isfinite(rows[:, TRUE]))
    assert np.max(np.abs(rows[:, TRUE])) == pytest.approx(2.5e5, rel=1e-12)
    assert not np.allclose(rows[:, TRUE], drive[1], rtol=0, atol=1e3)


def test_a_load_cell_bias_changes_the_reading_not_applied_force(plant, drive, clean):
    _, rows = _run(plant, drive, {"loadcell_bias": 2e5, "loadcell_fault_start": 0.8},
                   "plant_af_bias")
    t = (np.arange(N) + 1) * DT                    # the time of row k's outputs
    on = t >= 0.8
    assert on.any() and (~on).any()
    # the truth is the fault-free run's, bit for bit (the structure did not see the fault)
    for j in (TRUE, DRIFT, STROKE):
        assert rows[:, j].tobytes() == clean[:, j].tobytes()
    # the reading is the truth before the window, the truth plus the bias in it
    assert rows[~on, READ].tobytes() == rows[~on, TRUE].tobytes()
    np.testing.assert_array_equal(rows[on, READ], rows[on, TRUE] + 2e5)
    assert np.all(rows[on, READ] != rows[on, TRUE])


def test_a_load_cell_dropout_leaves_applied_force_finite(plant, drive, clean):
    _, rows = _run(plant, drive, {"loadcell_dropout": True, "loadcell_fault_start": 0.5},
                   "plant_af_dropout")
    t = (np.arange(N) + 1) * DT
    assert np.all(np.isnan(rows[t >= 0.5, READ])) and np.all(np.isfinite(rows[t < 0.5, READ]))
    assert np.all(np.isfinite(rows[:, TRUE]))
    assert rows[:, TRUE].tobytes() == clean[:, TRUE].tobytes()


def test_fmu_state_restores_applied_force(plant, drive):
    """fmi2GetFMUstate / fmi2SetFMUstate carry applied_force (a value of its own, not one
    of the response vector the load cell's reading overwrites)."""
    a_g, U = drive
    p = Plant(plant, {**ACTUATOR, "loadcell_bias": 2e5, "loadcell_fault_start": 0.2},
              "plant_af_state")
    try:
        p.steps(a_g[:700], U[:700])
        saved_values = p.read()
        state = p.s.getFMUstate()
        first = p.steps(a_g[700:900], U[700:900])
        assert first[-1][TRUE] != saved_values[TRUE]
        p.s.setFMUstate(state)
        p.k = 700
        assert p.read() == saved_values
        again = p.steps(a_g[700:900], U[700:900])
        p.s.freeFMUstate(state)
    finally:
        p.close()
    assert first.tobytes() == again.tobytes()


def test_cli_load_cell_dropout_gives_finite_force_metrics(tmp_path, fmu_dir):
    """A run with a load-cell dropout: the force metrics come from applied_force (finite),
    not from the NaN reading; they are the ones the recorded truth gives."""
    out = tmp_path / "r"
    p = run_cli("run", "--controller", "lqg", "--force-limit", "1e6", "--stroke-limit", "0.7",
                "--strategies", "amd", "--duration", "1.5", "--fault", "loadcell:dropout@0.5s",
                "--no-figures", "--fmus", fmu_dir, "--out", out, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())["runs"]["amd"]
    assert "loadcell" in m["faults_acted"]
    for key in FORCE_METRICS:
        assert isinstance(m[key], float) and math.isfinite(m[key]), (key, m[key])
    with h5py.File(out / "amd.h5") as h:
        t = h["time"][:]
        reading = h["plant/actuator_force"][:]
        true = h["plant/applied_force"][:]
        v4 = h["plant/damper_velocity"][:]
    assert np.all(np.isnan(reading[t >= 0.5])) and np.all(np.isfinite(true))
    assert reading[t < 0.5].tobytes() == true[t < 0.5].tobytes()
    assert m["peak_applied_force_N"] == float(np.max(np.abs(true))) > 0
    assert m["peak_power_W"] == float(np.max(np.abs(true * v4)))
    assert m["mean_power_W"] == float(np.mean(np.abs(true * v4)))
    assert m["mean_abs_force_last_20s_N"] == float(np.mean(np.abs(true)))   # 1.5 s < 20 s
    # the console's cost table and the report show numbers, not Python's "nan"
    assert re.search(r"\bnan\b", p.stdout) is None
    assert re.search(r"\bnan\b", (out / "report.md").read_text()) is None
    expect_clean_exit(p, "amd-cosim run --fault loadcell:dropout@0.5s")
