"""Hardened FMUs (issue 11, section 3): each bad value of the issue, fed through fmpy."""
import math
import re

import numpy as np
import pytest

from amd_cosim.cosim.fmi_host import Component, FmiCallError

STATE_INPUTS = ["est_displacement_2", "est_displacement_3", "est_damper_stroke", "est_velocity_2",
                "est_velocity_3", "est_damper_velocity", "est_hysteretic_state_3", "est_k_3",
                "est_alpha", "a_g", "health_alarm", "safe_mode_reset", "actuator_force"]
CTRL_OUT = ["U", "sliding_surface", "tracking_error", "reference_displacement_3",
            "reference_stroke", "U_unlimited", "safe_mode", "safe_mode_at"]


def _controller(fmu_dir, name, **sets):
    c = Component(fmu_dir / "controller.fmu", name)
    c.set_start_values(sets)
    c.initialize(0.0)
    inp, out = c.bind(STATE_INPUTS, CTRL_OUT)
    return c, inp, out


def _nominal(inp):
    inp[:] = 0.0
    inp[7], inp[8] = 6.165e7, 0.5


@pytest.mark.parametrize("j, value", [(0, math.nan), (2, math.inf), (9, math.nan),
                                      (1, 1e300), (7, -1.0), (8, 2.0)])
def test_controller_bad_input_held_logged_safe_mode(fmu_dir, j, value):
    # bridge_time 0: the first refusal is a fault (the 10 refused steps would be bridged by
    # the default 0.05 s; tests/test_transients.py tests that)
    c, inp, out = _controller(fmu_dir, f"ctrl_bad_{j}", force_limit=1e6, ramp_time=0.1,
                              bridge_time=0.0)
    _nominal(inp)
    rng = np.random.default_rng(j)
    for k in range(300):
        _nominal(inp)
        inp[:7] = rng.normal(0, 0.05, 7)
        inp[9] = rng.normal(0, 2.0)
        if 100 <= k < 110:
            inp[j] = value
        inp[12] = out[0]                         # a healthy actuator's load cell
        c.set_inputs()
        c.do_step(k * 1e-3, 1e-3)               # never discarded: documented hold
        c.read_outputs()
        assert np.all(np.isfinite(out)), out
        assert abs(out[0]) <= 1e6
    assert out[6] == 2 and abs(out[7] - 0.101) < 1e-9     # latched safe mode from t = 0.101 s
    assert out[0] == 0.0
    name = STATE_INPUTS[j]
    assert any(f"input {name} = " in line and "held" in line for line in c.log), list(c.log)[-5:]
    assert any("safe mode: non-finite or out-of-range controller input" in line for line in c.log)


def test_controller_huge_estimates_force_limit_and_reset(fmu_dir):
    c, inp, out = _controller(fmu_dir, "ctrl_huge", force_limit=2e6, ramp_time=0.01)
    _nominal(inp)
    inp[3] = 49.0                                # a finite, admissible but absurd velocity
    for k in range(100):
        inp[12] = out[0]
        c.set_inputs()
        c.do_step(k * 1e-3, 1e-3)
        c.read_outputs()
        assert abs(out[0]) <= 2e6 and np.all(np.isfinite(out))
    assert out[6] == 2                           # |U| beyond force_alarm for hold_time
    assert any("commanded force beyond force_alarm" in line for line in c.log)
    inp[3] = 0.0
    inp[11] = 1.0                                # the master's reset
    inp[12] = out[0]
    c.set_inputs()
    c.do_step(0.1, 1e-3)
    c.read_outputs()
    assert out[6] == 0 and out[7] == -1.0
    assert any("safe mode reset by the master" in line for line in c.log)


def test_estimator_refuses_huge_measurement_and_recovers(fmu_dir, elcentro_490):
    from amd_cosim.cosim.system import MEASUREMENTS
    p = Component(fmu_dir / "plant.fmu", "plant_h")
    p.set_start_values({"configuration": "tmd", "noise_rms": 0.05})
    p.initialize(0.0)
    e = Component(fmu_dir / "estimator.fmu", "est_h")
    e.set_start_values({"configuration": "tmd", "noise_rms": 0.05})
    e.initialize(0.0)
    meas = [m[0].split(".")[1] for m in MEASUREMENTS]
    pin, pout = p.bind(["a_g"], meas + ["displacement_3"])
    names = ["est_displacement_3", "est_alpha", "nis", "health_alarm", "measured_acceleration_3"]
    ein, eout = e.bind(meas + ["a_g", "U"], names[:4])
    for k in range(1500):
        a = elcentro_490[k]
        pin[0] = a
        p.set_inputs()
        p.do_step(k * 1e-3, 1e-3)
        p.read_outputs()
        ein[:4] = pout[:4]
        ein[4], ein[5] = a, 0.0
        if k == 600:
            ein[2] = 1e300
        if k == 700:
            ein[4] = 1e300
        if k == 800:
            ein[5] = -1e300
        e.set_inputs()
        e.do_step(k * 1e-3, 1e-3)
        e.read_outputs()
        assert np.all(np.isfinite(eout))
    assert abs(eout[0] - pout[4]) < 2e-3          # still tracking x_3 at 1.5 s
    assert 0.2 < eout[1] < 0.8                    # alpha not driven to 0 by one bad value
    for name in ("measured_acceleration_3 = 1e+300", "a_g = 1e+300", "U = -1e+300"):
        assert any(f"input {name}" in line for line in e.log), name


@pytest.mark.parametrize("fmu, name, value, words", [
    ("controller", "substeps", -1, ["substeps = -1", "[1, 10000]"]),
    ("controller", "substeps", 2 ** 31 - 1, ["substeps = 2147483647", "[1, 10000]"]),
    ("plant", "m_1", 1e30, ["m_1 = 1e+30", "(0, 1e+09]"]),
    ("plant", "noise_rms", 1.7e308, ["noise_rms = 1.7e+308", "[0, 100]"]),
    ("plant", "k_a_manual", math.inf, ["k_a_manual = inf"]),
    ("plant", "configuration", " amd ", ["configuration = ' amd '", "'amd'"]),
    ("estimator", "observer", "Modified", ["observer = 'Modified'"]),
    ("plant", "n_2", 0.5, ["n_2 = 0.5", "[1, 50]"]),
    ("plant", "alpha_1", 1.5, ["alpha_1 = 1.5", "[0, 1]"]),
    ("plant", "sensor3_bias", math.nan, ["sensor3_bias = nan"]),
    ("estimator", "health_window", 0, ["health_window = 0"]),
    ("controller", "ramp_time", -1.0, ["ramp_time = -1.0"]),
    ("lqg", "ramp_time", -1.0, ["ramp_time = -1.0"]),
    ("lqg", "m_2", 1e30, ["m_2 = 1e+30", "(0, 1e+09]"]),
    ("lqg", "design_step", 1e30, ["design_step = 1e+30", "(0, 1] s"]),
    # found by the fuzz suite: an admissible but absurd 1.5 kg floor; SciPy's Riccati solver
    # fails, and the refusal names what was set
    ("lqg", "m_1", 1.4960805522182323, ["no finite solution", "m_1 = 1.4960805522182323"]),
    # found by the fuzz suite too (q2 != 0 sent 1/T_f = inf into the zero dynamics): the core's
    # gain check now refuses a filter time constant between 0 and a microsecond by name
    ("controller", "T_f", 1e-300, ["T_f = 1e-300", "0 (no filter) or at least 1e-06 s"]),
    ("ground_motion", "pga", math.inf, ["pga = inf"]),
])
def test_parameter_refused_with_name_value_and_range(fmu_dir, fmu, name, value, words):
    c = Component(fmu_dir / f"{fmu}.fmu", f"{fmu}_param")
    c.set_start_values({name: value})
    with pytest.raises(FmiCallError) as e:
        c.initialize(0.0)
    text = str(e.value)
    for w in words:
        assert w in text, text


def test_every_parameter_has_a_range(fmu_dir):
    """The guard refuses a parameter without a rule; here every FMU's parameters have one."""
    import importlib.util
    from fmpy import read_model_description
    from amd_cosim.cosim import build
    spec = importlib.util.spec_from_file_location(
        "guard_under_test", build.fmu_sources_root() / "common" / "amd_guard.py")
    guard = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(guard)
    for fmu in ("plant", "estimator", "controller", "ground_motion"):
        md = read_model_description(str(fmu_dir / f"{fmu}.fmu"))
        for v in md.modelVariables:
            if v.causality == "parameter":
                rule = guard.rule_for(v.name)
                assert rule is not None, f"{fmu}.{v.name}"
                if v.type == "String":
                    assert rule[0] in ("enum", "known", "text"), (v.name, rule)
                    assert guard.check_value(v.name, v.start, rule) is None, v.name
                elif v.type == "Boolean":
                    assert rule[0] == "bool", v.name
                else:
                    assert guard.check_value(v.name, float(v.start) if v.type == "Real"
                                             else int(v.start), rule) is None, v.name


@pytest.mark.parametrize("j, value", [(1, 1e300), (3, math.nan), (4, math.nan), (5, -2.0)])
def test_lqg_bad_input_logged_safe_mode(fmu_dir, j, value):
    """The LQG FMU: a refused measurement is left out of the update (counted), a refused
    health_alarm or reset holds its last value; each is logged by name and, with
    bridge_time 0 (the default 0.05 s bridges one refused step: tests/test_transients.py),
    sends the loop to its safe mode."""
    names = ["measured_acceleration_1", "measured_acceleration_2", "measured_acceleration_3",
             "measured_damper_acceleration", "health_alarm", "safe_mode_reset", "actuator_force"]
    c = Component(fmu_dir / "lqg.fmu", f"lqg_bad_{j}")
    c.set_start_values({"force_limit": 1e6, "bridge_time": 0.0})
    c.initialize(0.0)
    inp, out = c.bind(names, ["U", "safe_mode", "safe_mode_at", "refused_measurements",
                              "estimated_damper_stroke"])
    rng = np.random.default_rng(j)
    for k in range(200):
        inp[:] = 0.0
        inp[:4] = rng.normal(0, 0.5, 4)
        inp[6] = out[0]                          # a healthy actuator's load cell
        if k == 100:
            inp[j] = value
        c.set_inputs()
        c.do_step(k * 1e-3, 1e-3)
        c.read_outputs()
        assert np.all(np.isfinite(out)) and abs(out[0]) <= 1e6
        if k < 100:
            assert out[1] == 0
    assert out[1] == 2 and abs(out[2] - 0.101) < 1e-9 and out[0] == 0.0
    assert out[3] == (1 if j < 4 else 0)
    assert any(f"input {names[j]} = " in line for line in c.log), list(c.log)[-3:]
    assert any("safe mode: non-finite or out-of-range controller input" in line for line in c.log)
