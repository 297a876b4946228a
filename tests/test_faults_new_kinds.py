"""Fault injection, issue 23: the reversed sensor (gain below -1), the saturating sensor,
spikes, and the load cell as a fault target. The core against hand computation, the
--fault syntax and its errors, the faults through the plant FMU against a fault-free run,
the FMU state restoring the spike stream bit for bit, and the command accepting a
reversed sensor."""
import json
import math

import numpy as np
import pytest

from amdcosim_physics import ParameterError, parse_fault, parse_faults
from amdcosim_physics.faults import (LOADCELL_BIT, FaultInjector, LoadCellFault, SensorFault,
                                     describe_flags)
from conftest import run_cli

DT = 1e-3


def _injector(sensor=None, index=2, loadcell=None, seed=0):
    sensors = [SensorFault() for _ in range(4)]
    if sensor is not None:
        sensors[index] = sensor
    return FaultInjector(sensors, seed=seed, loadcell=loadcell)


def _readings(inj, values, times, dt=DT):
    """The four readings at each time for the true accelerations ``values`` (n, 4)."""
    out = np.array(values, dtype=float, copy=True)
    for k, t in enumerate(times):
        inj.corrupt_measurements(t, out[k], dt)
    return out


def _binomial_bound(n, p, sigmas=5.0):
    return sigmas * math.sqrt(n * p * (1 - p))


# -- the core, against hand computation ------------------------------------------------
def test_reversed_sensor_reads_minus_a():
    a = np.array([-3.25, -1.0, 0.0, 0.5, 2.0, 7.125])
    values = np.tile(a[:, None], (1, 4))
    out = _readings(_injector(SensorFault(gain_error=-2.0)), values, np.zeros(len(a)))
    np.testing.assert_array_equal(out[:, 2], -a)                 # exactly: (1 - 2) a
    np.testing.assert_array_equal(out[:, [0, 1, 3]], values[:, [0, 1, 3]])
    out = _readings(_injector(SensorFault(gain_error=-1.0)), values, np.zeros(len(a)))
    np.testing.assert_array_equal(out[:, 2], 0.0)                # a dead sensor reads 0
    out = _readings(_injector(SensorFault(gain_error=-100.0, bias=0.5)), values,
                    np.zeros(len(a)))
    np.testing.assert_array_equal(out[:, 2], -99.0 * a + 0.5)
    with pytest.raises(ParameterError, match=r"sensor3_gain_error = -100.5.*\[-100, 100\]"):
        _injector(SensorFault(gain_error=-100.5))


def test_saturation_clips_exactly_after_the_other_faults():
    a = np.array([-5.0, -1.6, -1.5, -1.49, 0.0, 0.3, 1.2, 1.5, 3.0])
    values = np.tile(a[:, None], (1, 4))
    times = np.full(len(a), 1.0)
    out = _readings(_injector(SensorFault(saturation=1.5)), values, times)
    np.testing.assert_array_equal(out[:, 2], np.clip(a, -1.5, 1.5))
    # the bias and the gain act first, then the clip
    out = _readings(_injector(SensorFault(saturation=1.5, bias=0.5, gain_error=0.5)), values,
                    times)
    np.testing.assert_array_equal(out[:, 2], np.clip(1.5 * a + 0.5, -1.5, 1.5))
    # a stuck value beyond the range is clipped; a dropout stays NaN
    out = _readings(_injector(SensorFault(saturation=1.5, stuck=True, stuck_value=-4.0)),
                    values, times)
    np.testing.assert_array_equal(out[:, 2], -1.5)
    out = _readings(_injector(SensorFault(saturation=1.5, dropout=True)), values, times)
    assert np.isnan(out[:, 2]).all()
    # outside the window the reading is not clipped
    out = _readings(_injector(SensorFault(saturation=1.5, fault_start=2.0)), values, times)
    np.testing.assert_array_equal(out[:, 2], a)


def _spike_run(seed=0, index=2, rate=10.0, size=4.0, n=200_000, start=0.0, others=None):
    sensors = [SensorFault() for _ in range(4)] if others is None else others
    sensors[index] = SensorFault(spike_size=size, spike_rate=rate, fault_start=start)
    inj = FaultInjector(sensors, seed=seed)
    out = np.zeros((n, 4))
    acc = np.zeros(4)
    for k in range(n):
        acc[:] = 0.0
        inj.corrupt_measurements(k * DT, acc, DT)
        out[k] = acc
    return out[:, index], inj


def test_spike_count_sizes_and_signs_match_the_rate():
    n, rate, size = 200_000, 10.0, 4.0
    x, inj = _spike_run(n=n, rate=rate, size=size)
    spikes = x[x != 0.0]
    p = rate * DT
    assert abs(len(spikes) - n * p) < _binomial_bound(n, p), (len(spikes), n * p)
    assert set(np.unique(spikes)) == {-size, size}
    positive = int(np.sum(spikes > 0))
    assert abs(positive - len(spikes) / 2) < _binomial_bound(len(spikes), 0.5)
    assert inj.acted == 4 and describe_flags(inj.acted) == ["sensor3"]
    # the window: no spike before its start
    x, _ = _spike_run(n=20_000, rate=100.0, start=10.0)
    assert not x[:10_000].any() and np.count_nonzero(x[10_000:]) > 500


def test_spikes_reproducible_with_the_seed_and_a_stream_per_sensor():
    a, _ = _spike_run(seed=7, n=50_000)
    b, _ = _spike_run(seed=7, n=50_000)
    np.testing.assert_array_equal(a, b)
    c, _ = _spike_run(seed=8, n=50_000)
    assert not np.array_equal(a, c)
    d, _ = _spike_run(seed=7, n=50_000, index=1)                # another sensor's stream
    assert not np.array_equal(a, d)
    # the spikes of sensor 3 do not depend on the faults of another sensor
    others = [SensorFault(noise_rms=0.3, spike_size=1.0, spike_rate=50.0)] + [
        SensorFault() for _ in range(3)]
    e, _ = _spike_run(seed=7, n=50_000, others=others)
    np.testing.assert_array_equal(a, e)


def test_spike_parameters_validated():
    with pytest.raises(ParameterError, match="sensor2_spike_size = 3.0, sensor2_spike_rate = 0.0"):
        _injector(SensorFault(spike_size=3.0), index=1)
    with pytest.raises(ParameterError, match="loadcell_spike_size = 0.0, loadcell_spike_rate = 5.0"):
        _injector(loadcell=LoadCellFault(spike_rate=5.0))
    inj = _injector(SensorFault(spike_size=1.0, spike_rate=2000.0))
    with pytest.raises(ParameterError, match=r"sensor3_spike_rate = 2000.0: at most one spike a step"):
        inj.corrupt_measurements(0.0, np.zeros(4), DT)            # 2000 Hz x 1 ms = 2 > 1


def test_load_cell_faults_change_only_the_reported_force():
    F = np.array([-3e5, -1e5, 0.0, 2e5, 4e5])
    times = np.linspace(1.0, 1.4, len(F))

    def read(fault, times=times):
        inj = _injector(loadcell=fault)
        acc = np.full(4, 2.0)
        out = [inj.corrupt_load_cell(t, f, DT) for t, f in zip(times, F)]
        inj.corrupt_measurements(times[-1], acc, DT)
        np.testing.assert_array_equal(acc, 2.0)                # the accelerometers untouched
        return np.array(out), inj
    out, inj = read(LoadCellFault(bias=2e5, fault_start=1.0))
    np.testing.assert_array_equal(out, F + 2e5)
    assert inj.acted == LOADCELL_BIT and describe_flags(inj.acted) == ["loadcell"]
    np.testing.assert_array_equal(read(LoadCellFault(gain_error=-2.0))[0], -F)
    np.testing.assert_array_equal(read(LoadCellFault(stuck=True, stuck_value=1e5))[0], 1e5)
    np.testing.assert_array_equal(read(LoadCellFault(drift_rate=1e4, fault_start=1.0))[0],
                                  F + 1e4 * (times - 1.0))
    np.testing.assert_array_equal(read(LoadCellFault(saturation=2.5e5))[0],
                                  np.clip(F, -2.5e5, 2.5e5))
    assert np.isnan(read(LoadCellFault(dropout=True))[0]).all()
    out, inj = read(LoadCellFault(bias=2e5, fault_start=1.2, fault_end=1.3))
    on = (times >= 1.2) & (times < 1.3)
    np.testing.assert_array_equal(out[on], F[on] + 2e5)
    np.testing.assert_array_equal(out[~on], F[~on])
    assert inj.loadcell_active == 0 and inj.acted == LOADCELL_BIT   # ended, but it acted
    # the load cell's noise and spikes: their own streams, the accelerometers' unchanged
    n = 20_000
    inj = _injector(SensorFault(noise_rms=0.2),
                    loadcell=LoadCellFault(noise_rms=1e4, spike_size=5e5, spike_rate=20.0))
    ref = _injector(SensorFault(noise_rms=0.2))
    reading = np.array([inj.corrupt_load_cell(k * DT, 0.0, DT) for k in range(n)])
    spikes = np.abs(reading) > 2e5                               # 20 sigma of the noise
    assert abs(spikes.sum() - n * 20 * DT) < _binomial_bound(n, 20 * DT)
    assert abs(np.std(reading[~spikes]) / 1e4 - 1) < 0.05
    values = np.zeros((200, 4))
    np.testing.assert_array_equal(_readings(inj, values, np.zeros(200)),
                                  _readings(ref, values, np.zeros(200)))
    with pytest.raises(ParameterError, match=r"loadcell_bias = 2000000000.0.*\[-1e\+09, 1e\+09\]"):
        _injector(loadcell=LoadCellFault(bias=2e9))


# -- the syntax ---------------------------------------------------------------------------
@pytest.mark.parametrize("spec, expect", [
    ("sensor3:gain=-2", {"sensor3_gain_error": -2.0}),
    ("sensor3:gain=-2@5s", {"sensor3_gain_error": -2.0, "sensor3_fault_start": 5.0}),
    ("sensor1:saturate=3@1-2s", {"sensor1_saturation": 3.0, "sensor1_fault_start": 1.0,
                                 "sensor1_fault_end": 2.0}),
    ("sensor2:spike=5,spike_rate=2@1s", {"sensor2_spike_size": 5.0, "sensor2_spike_rate": 2.0,
                                         "sensor2_fault_start": 1.0}),
    ("sensor4:spike_rate=0.5,spike=1e-1,saturate=20", {
        "sensor4_spike_size": 0.1, "sensor4_spike_rate": 0.5, "sensor4_saturation": 20.0}),
    ("loadcell:bias=2e5@5s", {"loadcell_bias": 2e5, "loadcell_fault_start": 5.0}),
    ("loadcell:stuck=-1e5", {"loadcell_stuck_value": -1e5, "loadcell_stuck": True}),
    ("loadcell:gain=-2,noise=1e4,drift=1e3", {"loadcell_gain_error": -2.0,
                                              "loadcell_noise_rms": 1e4,
                                              "loadcell_drift_rate": 1e3}),
    ("loadcell:dropout@5-6", {"loadcell_dropout": True, "loadcell_fault_start": 5.0,
                              "loadcell_fault_end": 6.0}),
    ("loadcell:saturate=1e6,spike=3e5,spike_rate=4", {
        "loadcell_saturation": 1e6, "loadcell_spike_size": 3e5, "loadcell_spike_rate": 4.0}),
])
def test_parse_new_kinds_round_trip(spec, expect):
    """spec -> plant parameters -> the core's fault, as the plant FMU builds it."""
    got = parse_fault(spec)
    assert got == expect
    prefix = spec.split(":")[0]
    fields = {k[len(prefix) + 1:]: v for k, v in got.items()}
    fault = (LoadCellFault(**fields).validate() if prefix == "loadcell"
             else SensorFault(**fields).validate(prefix))
    assert fault.configured
    for name, v in fields.items():
        assert getattr(fault, name) == v
    assert parse_faults([spec, "actuator:loss=0.5"]) == {**expect, "actuator_force_scale": 0.5}


@pytest.mark.parametrize("spec, words", [
    ("sensor3:gain=-101", ["sensor3_gain_error", "[-100, 100]"]),
    ("sensor3:saturate=0", ["saturate=0", "must be > 0 m/s2"]),
    ("sensor3:saturate=-2", ["saturate=-2", "must be > 0"]),
    ("sensor3:saturate=nan", ["sensor3_saturation", "finite"]),
    ("sensor3:saturate=1e4", ["sensor3_saturation", "[0, 1000]"]),
    ("sensor3:saturate", ["saturate needs a value"]),
    ("sensor3:spike=5", ["spike=SIZE needs its rate, spike_rate=HZ"]),
    ("sensor3:spike_rate=5", ["spike_rate without spike=SIZE"]),
    ("sensor3:spike=0,spike_rate=5", ["spike=0", "must be > 0 m/s2"]),
    ("sensor3:spike=5,spike_rate=0", ["spike_rate=0", "must be > 0 Hz"]),
    ("sensor3:spike=inf,spike_rate=5", ["sensor3_spike_size", "finite"]),
    ("sensor3:spike=5,spike_rate=2e6", ["sensor3_spike_rate", "[0, 1e+06]"]),
    ("sensor3:spike=5,spike_rate=2,spike=1", ["spike given twice"]),
    ("loadcell:bias=2e9", ["loadcell_bias", "[-1e+09, 1e+09]"]),
    ("loadcell:saturate=0", ["must be > 0 N"]),
    ("loadcell:scale=0.5", ["loadcell has no fault 'scale'", "saturate, spike"]),
    ("load_cell:bias=1", ["unknown target 'load_cell'", "loadcell"]),
    ("actuator:saturate=1", ["actuator has no fault 'saturate'"]),
])
def test_parse_new_kinds_errors_name_the_part(spec, words):
    with pytest.raises(ParameterError) as e:
        parse_fault(spec)
    text = str(e.value)
    assert "\n" not in text and spec in text
    for w in words:
        assert w in text, text


def test_one_load_cell_option():
    with pytest.raises(ParameterError, match="loadcell already has a fault"):
        parse_faults(["loadcell:bias=1", "loadcell:noise=1"])


# -- through the plant FMU ------------------------------------------------------------------
NAMES = ([f"measured_acceleration_{i}" for i in (1, 2, 3)]
         + ["measured_damper_acceleration", "actuator_force", "U_applied", "interstory_drift_1",
            "damper_stroke", "faults_active"])
MEAS, FORCE, APPLIED, DRIFT, STROKE, ACTIVE = slice(0, 4), 4, 5, 6, 7, 8


def _plant(fmu_dir, sets, name):
    from amd_cosim.cosim.fmi_host import Component
    c = Component(fmu_dir / "plant.fmu", name)
    c.set_start_values({"configuration": "amd", "noise_rms": 0.05, **sets})
    c.initialize(0.0)
    return c


def _steps(c, a_g, U, k0=0):
    inp, out = c.bind(["a_g", "U"], NAMES)
    rows = []
    for k in range(k0, k0 + len(a_g)):
        inp[:] = (a_g[k - k0], U[k - k0])
        c.set_inputs()
        c.do_step(k * DT, DT)
        c.read_outputs()
        rows.append(out.copy())
    return np.array(rows)


def _plant_run(fmu_dir, a_g, U, sets, name="plant_new_faults"):
    c = _plant(fmu_dir, sets, name)
    rows = _steps(c, a_g, U)
    acted = c.get(["faults_acted"])[0]
    c.terminate()
    return rows, acted


@pytest.fixture(scope="module")
def drive(elcentro_490):
    n = 3000
    return elcentro_490[:n], 2e5 * np.sin(np.arange(n) * DT * 2 * np.pi)


@pytest.fixture(scope="module")
def clean(fmu_dir, drive):
    rows, acted = _plant_run(fmu_dir, *drive, {}, "plant_clean")
    assert acted == 0
    return rows


def test_plant_fmu_new_kinds_against_a_fault_free_run(fmu_dir, drive, clean):
    sets = {"sensor3_gain_error": -2.0, "sensor3_fault_start": 0.5,
            "sensor1_saturation": 2.0, "sensor1_fault_start": 0.2,
            "sensor2_spike_size": 5.0, "sensor2_spike_rate": 20.0, "sensor2_fault_start": 1.0,
            "loadcell_bias": 2e5, "loadcell_saturation": 2.5e5, "loadcell_fault_start": 0.8,
            "loadcell_fault_end": 2.5}
    faulty, acted = _plant_run(fmu_dir, *drive, sets)
    assert acted == 1 | 2 | 4 | LOADCELL_BIT
    t = (np.arange(len(faulty)) + 1) * DT          # measurement time of row k
    # the structure, the force that acted and the damper are those of the fault-free run
    for j in (APPLIED, DRIFT, STROKE):
        np.testing.assert_array_equal(faulty[:, j], clean[:, j])
    on = t >= 0.5                                   # reversed: exactly -a
    np.testing.assert_array_equal(faulty[on, 2], -clean[on, 2])
    np.testing.assert_array_equal(faulty[~on, 2], clean[~on, 2])
    on = t >= 0.2                                   # saturated: exactly the clip
    assert np.abs(clean[on, 0]).max() > 2.5         # the clip is exercised
    np.testing.assert_array_equal(faulty[on, 0], np.clip(clean[on, 0], -2.0, 2.0))
    np.testing.assert_array_equal(faulty[~on, 0], clean[~on, 0])
    d = faulty[:, 1] - clean[:, 1]                  # spikes: 0 or +-5 after 1 s
    spike = np.abs(d) > 1e-9
    assert not spike[t < 1.0].any()
    np.testing.assert_allclose(np.abs(d[spike]), 5.0, rtol=0, atol=1e-12)
    n_on, p = int(np.sum(t >= 1.0)), 20.0 * DT
    assert abs(spike.sum() - n_on * p) < _binomial_bound(n_on, p), spike.sum()
    on = (t >= 0.8) & (t < 2.5)                     # the load cell: clip(F + bias)
    np.testing.assert_array_equal(faulty[on, FORCE], np.clip(clean[on, FORCE] + 2e5,
                                                             -2.5e5, 2.5e5))
    np.testing.assert_array_equal(faulty[~on, FORCE], clean[~on, FORCE])
    assert np.any(faulty[on, FORCE] == 2.5e5)
    np.testing.assert_array_equal(faulty[:, 3], clean[:, 3])      # sensor 4 untouched
    active = faulty[:, ACTIVE].astype(int)
    assert np.all((active[on] & LOADCELL_BIT) != 0) and np.all((active[~on] & LOADCELL_BIT) == 0)


def test_plant_fmu_spikes_reproducible_and_seeded(fmu_dir, drive):
    a_g, U = (x[:1500] for x in drive)
    sets = {"sensor4_spike_size": 2.0, "sensor4_spike_rate": 50.0,
            "loadcell_spike_size": 1e5, "loadcell_spike_rate": 50.0}
    one, _ = _plant_run(fmu_dir, a_g, U, sets, "plant_spikes_a")
    two, _ = _plant_run(fmu_dir, a_g, U, sets, "plant_spikes_b")
    np.testing.assert_array_equal(one, two)
    other, _ = _plant_run(fmu_dir, a_g, U, {**sets, "noise_seed": 1}, "plant_spikes_c")
    for j in (3, FORCE):                       # the noise differs too: compare spike times
        times = [np.flatnonzero(np.abs(np.diff(r[:, j])) > 0.9 * (2.0 if j == 3 else 1e5))
                 for r in (one, other)]
        assert len(times[0]) > 20 and not np.array_equal(*times)


def test_plant_fmu_state_round_trip_with_spikes_bit_for_bit(fmu_dir, elcentro_490):
    """fmi2GetFMUstate with spikes (and the load cell's noise) acting; the steps after
    fmi2SetFMUstate and after a serialised copy repeat the first continuation exactly.
    The continuation crosses a refill of the streams' 4096-draw buffers (at step 4096),
    so a generator left out of the state would show."""
    n0, n1 = 3500, 1500
    a_g = elcentro_490[:n0 + n1]
    U = 2e5 * np.sin(np.arange(n0 + n1) * DT * 2 * np.pi)
    sets = {"sensor2_spike_size": 3.0, "sensor2_spike_rate": 80.0,
            "sensor3_noise_rms": 0.1, "loadcell_noise_rms": 1e3,
            "loadcell_spike_size": 2e5, "loadcell_spike_rate": 80.0}
    c = _plant(fmu_dir, sets, "plant_state")
    try:
        _steps(c, a_g[:n0], U[:n0])
        saved = c.get_state()
        blob = c.serialize_state(saved)
        rest = (a_g[n0:], U[n0:])
        first = _steps(c, *rest, k0=n0)
        c.set_state(saved)
        again = _steps(c, *rest, k0=n0)
        c.set_state(c.deserialize_state(blob))
        third = _steps(c, *rest, k0=n0)
    finally:
        c.terminate()
    late = np.arange(n0, n0 + n1) >= 4096 + 10         # after the refill
    for j in (1, FORCE):                                # spikes acted after the refill
        jumps = np.abs(np.diff(first[:, j])) > (2.0 if j == 1 else 1.5e5)
        assert np.count_nonzero(jumps[late[1:]]) > 20
    assert first.tobytes() == again.tobytes() == third.tobytes()


def test_plant_fmu_refuses_bad_spike_parameters_naming_them(fmu_dir):
    from amd_cosim.cosim.fmi_host import FmiCallError
    with pytest.raises(FmiCallError, match="sensor1_spike_size = 2.0, sensor1_spike_rate = 0.0"):
        _plant(fmu_dir, {"sensor1_spike_size": 2.0}, "plant_bad_spike")
    with pytest.raises(FmiCallError, match=r"loadcell_gain_error = -200.0 .*\[-100, 100\]"):
        _plant(fmu_dir, {"loadcell_gain_error": -200.0}, "plant_bad_gain")
    c = _plant(fmu_dir, {"sensor1_spike_size": 2.0, "sensor1_spike_rate": 5e3}, "plant_fast")
    c.bind(["a_g", "U"], ["faults_active"])
    with pytest.raises(FmiCallError, match="sensor1_spike_rate = 5000.0: at most one spike a step"):
        c.do_step(0.0, DT)


# -- the command ----------------------------------------------------------------------------
def test_cli_accepts_a_reversed_sensor(tmp_path, fmu_dir):
    out = tmp_path / "r"
    p = run_cli("run", "--fault", "sensor3:gain=-2@0.5s", "--duration", "1",
                "--strategies", "amd", "--no-figures", "--quiet", "--fmus", fmu_dir,
                "--out", out, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    assert m["scenario"]["faults"] == ["sensor3:gain=-2@0.5s"]
    assert m["scenario"]["fault_parameters"]["sensor3_gain_error"] == -2.0
    assert m["runs"]["amd"]["faults_acted"] == ["sensor3"]



@pytest.mark.parametrize("spec, text", [
    ("sensor2:spike=1,spike_rate=2000", "spike_rate=2000 Hz is more than one spike a step at "
                                        "--step 0.001 s (at most 1000 Hz)"),
    ("loadcell:spike=1e5", "spike=SIZE needs its rate, spike_rate=HZ"),
    ("sensor3:saturate=0", "saturate=0 (sensor3_saturation) must be > 0 m/s2"),
])
def test_cli_refuses_bad_new_kinds_before_any_work(tmp_path, spec, text):
    p = run_cli("run", "--fault", spec, "--out", tmp_path / "r", "--fmus", tmp_path / "no_fmus",
                timeout=120)
    assert p.returncode == 2 and text in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists() and not (tmp_path / "no_fmus").exists()

def test_load_cell_dropout_is_not_a_divergence():
    """The master's divergence monitor: a NaN load cell (actuator_force, an injected dropout)
    is by design, as a NaN accelerometer is; a NaN response is a divergence."""
    from amd_cosim.cosim.system import PLANT_LOOP_RECORD
    from amd_cosim.evaluation.scenario import divergence_monitor
    monitor = divergence_monitor(PLANT_LOOP_RECORD)
    row = np.zeros(len(PLANT_LOOP_RECORD))
    row[PLANT_LOOP_RECORD.index("actuator_force")] = math.nan
    assert monitor(0, {"plant": [row]}) is None
    row[PLANT_LOOP_RECORD.index("damper_velocity")] = math.nan
    assert monitor(0, {"plant": [row]}) == "non-finite plant response"
