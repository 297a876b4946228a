"""Sensor-fault isolation in the physics core (issue 23): the masked UKF, the state copy,
and the bank of reduced UKFs on the passive frame (U = 0, the TMD) under El Centro, with
faults injected into the readings by hand. Independent checks: a masked reading has no
effect at all (garbage, NaN and the truth give the same estimate bit for bit); the bank
names the sensor that was corrupted; a fault-free run and a short gap isolate nothing."""
import dataclasses
import math

import numpy as np
import pytest

from amdcosim_physics import (RESPONSE, BoucWenUKF, IsolationSettings, ObserverSettings,
                              ParameterError, PlantModel, PlantSimulator, SensorIsolation)
from amdcosim_physics.isolation import CAUSE_MISSING, CAUSE_RESIDUAL

DT = 0.001
MEAS = RESPONSE["measured_acceleration"]


@pytest.fixture(scope="module")
def passive_run(elcentro_490):
    """12 s of the TMD (U = 0) under PEER El Centro at 490 Gal: readings (n, 4), a_g."""
    model = PlantModel.build(configuration="amd")
    sim = PlantSimulator(model, noise_rms=0.05, noise_seed=3)
    a_g = elcentro_490[:12_000]
    Y = np.zeros((len(a_g), 4))
    for k, a in enumerate(a_g):
        sim.step(a, 0.0, DT)
        Y[k] = sim.response[MEAS]
    return model, a_g, Y


def _bank(model, **settings):
    ukf = BoucWenUKF(model, ObserverSettings(noise_rms=0.05))
    return ukf, SensorIsolation(ukf, IsolationSettings(**settings))


def _run(iso, a_g, Y):
    for k in range(len(a_g)):
        iso.step(Y[k], a_g[k], 0.0, DT)
    return iso


def test_masked_reading_has_no_effect(passive_run):
    """A masked sensor's reading is never used: the truth, a stuck 0, garbage and NaN on it
    give bit-identical estimates, none of them refused; the other sensors still count."""
    model, a_g, Y = passive_run
    finals = []
    for corrupt in (None, 0.0, 123.0, math.nan):
        ukf = BoucWenUKF(model, ObserverSettings(noise_rms=0.05))
        ukf.mask_sensor(1)
        assert ukf.dof == 2                       # before the first pseudo-observation
        refused = 0
        for k in range(3000):
            y = Y[k].copy()
            if corrupt is not None:
                y[1] = corrupt
            refused += bool(ukf.step(y, a_g[k], 0.0, DT) & 8)
        assert refused == 0
        assert ukf.dof == 5                       # 2 accelerations + 3 pseudo-observations
        finals.append(ukf.x.copy())
    for x in finals[1:]:
        np.testing.assert_array_equal(x, finals[0])
    # and an unmasked filter does see the sensor: the estimate differs
    ukf = BoucWenUKF(model, ObserverSettings(noise_rms=0.05))
    for k in range(3000):
        ukf.step(Y[k], a_g[k], 0.0, DT)
    assert not np.allclose(ukf.x, finals[0])


def test_mask_sensor_refuses_a_bad_index(passive_run):
    ukf = BoucWenUKF(passive_run[0], ObserverSettings(noise_rms=0.05))
    with pytest.raises(ParameterError, match="accelerometers 0..2"):
        ukf.mask_sensor(3)


def test_copy_from_continues_identically(passive_run):
    model, a_g, Y = passive_run
    a = BoucWenUKF(model, ObserverSettings(noise_rms=0.05))
    for k in range(2000):
        a.step(Y[k], a_g[k], 0.0, DT)
    b = BoucWenUKF(model, ObserverSettings(noise_rms=0.05))
    b.copy_from(a)
    for k in range(2000, 2500):
        a.step(Y[k], a_g[k], 0.0, DT)
        b.step(Y[k], a_g[k], 0.0, DT)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.P, b.P)
    other = BoucWenUKF(model, ObserverSettings(noise_rms=0.05, known=("alpha",)))
    with pytest.raises(ParameterError, match="differ in size"):
        other.copy_from(a)


def test_fault_free_isolates_nothing(passive_run):
    model, a_g, Y = passive_run
    ukf, iso = _bank(model)
    _run(iso, a_g, Y)
    assert iso.isolated == -1 and not iso.unexplained
    assert iso.mask == 0 and iso.describe() == "no failed sensor"


@pytest.mark.parametrize("sensor, corrupt, within", [
    (0, lambda y, t: 0.0, 1000),                  # floor 1 stuck at 0
    (1, lambda y, t: y + 0.5, 1500),              # floor 2 biased by 0.5 m/s2
    (2, lambda y, t: -y, 1000),                   # floor 3 reversed (gain error -2)
    (1, lambda y, t: y + 0.3 * (t - 3.0), 2500),  # floor 2 drifting 0.3 m/s2 per s
], ids=["stuck1", "bias2", "reversed3", "drift2"])
def test_corrupted_sensor_is_named(passive_run, sensor, corrupt, within):
    """From 3 s the sensor is corrupted; the bank isolates that sensor, by its residuals,
    within 1 s (the 0.5 m/s2 bias, the smallest fault here: 1.5 s; the drift, which
    starts at 0: 2.5 s), and the main filter goes on without it (the estimate stays
    finite)."""
    model, a_g, Y = passive_run
    Yf = Y.copy()
    t = (np.arange(len(a_g)) + 1) * DT
    Yf[3000:, sensor] = [corrupt(y, tk) for y, tk in zip(Y[3000:, sensor], t[3000:])]
    ukf, iso = _bank(model)
    _run(iso, a_g, Yf)
    assert iso.isolated == sensor, iso.describe()
    assert iso.cause == CAUSE_RESIDUAL
    assert 3000 < iso.isolated_at < 3000 + within
    assert ukf.masked == 1 << sensor
    assert iso.mask == 1 << sensor
    assert np.all(np.isfinite(ukf.x))
    assert f"sensor{sensor + 1}" in iso.describe()


def test_missing_readings_bridged_then_isolated(passive_run):
    """A 30 ms gap (NaN) is bridged: nothing isolated. A reading missing for longer than
    max_missing_steps (50) is a failed sensor at the 51st missing step."""
    model, a_g, Y = passive_run
    Yg = Y.copy()
    Yg[4000:4030, 2] = np.nan
    ukf, iso = _bank(model)
    _run(iso, a_g[:6000], Yg)
    assert iso.isolated == -1
    Yd = Y.copy()
    Yd[4000:, 2] = np.nan
    ukf, iso = _bank(model)
    _run(iso, a_g[:6000], Yd)
    assert iso.isolated == 2 and iso.cause == CAUSE_MISSING
    assert iso.isolated_at == 4051          # the 51st missing sample, at its end
    assert np.all(np.isfinite(ukf.x))


def test_two_failed_sensors_are_not_explained(passive_run):
    """Floors 1 and 2 stuck at 0: no filter of the bank is consistent, so the inconsistency
    (beyond alarm_level, here 50) is the unexplained alarm within a window of the fault,
    before any single sensor could be isolated; after it the bank decides nothing more."""
    model, a_g, Y = passive_run
    Yf = Y.copy()
    Yf[3000:, :2] = 0.0
    ukf, iso = _bank(model, alarm_level=50.0)
    _run(iso, a_g, Yf)
    assert iso.unexplained and 3000 < iso.unexplained_at < 3200
    assert iso.isolated == -1


def test_disabled_bank_is_the_plain_filter(passive_run):
    """enabled=False: the main filter alone, bit for bit, and no isolation even of a
    reading missing for good."""
    model, a_g, Y = passive_run
    Yd = Y.copy()
    Yd[2000:, 0] = np.nan
    ukf, iso = _bank(model, enabled=False)
    plain = BoucWenUKF(model, ObserverSettings(noise_rms=0.05))
    for k in range(3000):
        iso.step(Yd[k], a_g[k], 0.0, DT)
        plain.step(Yd[k], a_g[k], 0.0, DT)
    np.testing.assert_array_equal(ukf.x, plain.x)
    assert iso.isolated == -1


def test_end_stops_in_the_filter_model():
    """The estimator's model takes the plant's end-stops (stroke_max, k_stop, c_stop)."""
    model = PlantModel.build(configuration="amd")
    stops = model._replace(damper=dataclasses.replace(model.damper, stroke_max=0.7))
    ukf = BoucWenUKF(stops, ObserverSettings(noise_rms=0.05))
    assert ukf.model.damper.stroke_max == 0.7


@pytest.mark.parametrize("field, value, match", [
    ("window_steps", 0, "whole number"), ("hold_steps", 2.5, "whole number"),
    ("detect_level", math.nan, "finite"), ("isolation_ratio", 1.0, "must be > 1"),
    ("alarm_level", 1.0, "at least isolation_detect_level")])
def test_settings_refused(field, value, match):
    with pytest.raises(ParameterError, match=match):
        IsolationSettings(**{field: value}).validate()
