"""fmi2Warning (issue 11 item, bridge side): a step that goes on without an input (the
controller holds its last valid value, the estimator drops the measurement and holds a_g
and U) ends with fmi2Warning and a log line naming the variable and its value, on every
such step; a step that logs a warning (a fault starting, a safe-mode switch) ends with
fmi2Warning; the plant refuses a bad input with fmi2Discard (its state unchanged), and a
clean step is fmi2OK. The ground-motion FMU has no inputs to refuse."""
import math

import numpy as np
import pytest

from amd_cosim.cosim.fmi_host import Component, FmiCallError
from amd_cosim.cosim.system import MEASUREMENTS

OK, WARNING = 0, 1
STATE_INPUTS = ["est_displacement_2", "est_displacement_3", "est_damper_stroke", "est_velocity_2",
                "est_velocity_3", "est_damper_velocity", "est_hysteretic_state_3", "est_k_3",
                "est_alpha", "a_g", "health_alarm", "safe_mode_reset"]


def _new_lines(c, before):
    return list(c.log)[before:]


@pytest.mark.parametrize("j, value", [(1, math.nan), (9, 1e300), (8, 2.0)])
def test_controller_held_input_is_a_warning_every_step(fmu_dir, j, value):
    c = Component(fmu_dir / "controller.fmu", f"ctrl_warn_{j}")
    c.set_start_values({"force_limit": 1e6})
    c.initialize(0.0)
    inp, _ = c.bind(STATE_INPUTS, ["U"])
    name = STATE_INPUTS[j]
    statuses, lines = [], []
    for k in range(60):
        inp[:] = 0.0
        inp[7], inp[8] = 6.165e7, 0.5
        if 20 <= k < 30:
            inp[j] = value
        c.set_inputs()
        before = len(c.log)
        statuses.append(c.do_step(k * 1e-3, 1e-3))
        lines.append(_new_lines(c, before))
    assert statuses[:20] == [OK] * 20
    assert statuses[20:30] == [WARNING] * 10
    for k in range(20, 30):            # each held step names the variable and its value
        assert any(line.startswith("[warning]") and f"input {name} = {value!r}" in line
                   for line in lines[k]), (k, lines[k])
    # the run of 10 refusals was bridged (bridge_time 0.05 s: no safe mode, whose switch would
    # warn too); after it no more warnings
    assert statuses[30:] == [OK] * (60 - 30), statuses


def _plant_and_estimator(fmu_dir, tag, plant_sets=None):
    meas = [m[0].split(".")[1] for m in MEASUREMENTS]
    p = Component(fmu_dir / "plant.fmu", f"plant_{tag}")
    p.set_start_values({"configuration": "tmd", **(plant_sets or {})})
    p.initialize(0.0)
    e = Component(fmu_dir / "estimator.fmu", f"est_{tag}")
    e.set_start_values({"configuration": "tmd"})
    e.initialize(0.0)
    pin, pout = p.bind(["a_g", "U"], meas)
    ein, eout = e.bind(meas + ["a_g", "U"], ["est_displacement_3", "health"])
    return p, e, pin, pout, ein, eout


def test_estimator_dropped_measurement_and_held_inputs_are_warnings(fmu_dir):
    p, e, pin, pout, ein, eout = _plant_and_estimator(fmu_dir, "warn")
    rng = np.random.default_rng(3)
    bad = {50: (2, math.nan), 51: (2, math.nan), 60: (4, 1e300), 70: (5, -math.inf),
           80: (0, 2e3)}
    inputs = ["measured_acceleration_1", "measured_acceleration_2", "measured_acceleration_3",
              "measured_damper_acceleration", "a_g", "U"]
    statuses, lines = [], []
    for k in range(120):
        pin[0], pin[1] = rng.normal(0, 0.5), 0.0
        p.set_inputs()
        assert p.do_step(k * 1e-3, 1e-3) == OK
        p.read_outputs()
        ein[:4] = pout[:4]
        ein[4], ein[5] = pin[0], 0.0
        if k in bad:
            ein[bad[k][0]] = bad[k][1]
        e.set_inputs()
        before = len(e.log)
        statuses.append(e.do_step(k * 1e-3, 1e-3))
        lines.append(_new_lines(e, before))
        e.read_outputs()
        assert np.all(np.isfinite(eout))
        assert bool(int(eout[1]) & 8) == (k in bad), (k, eout)    # health flag 8: refused
    for k in range(120):
        if k in bad:
            j, value = bad[k]
            assert statuses[k] == WARNING, (k, statuses[k], lines[k])
            assert any(line.startswith("[warning]") and f"{inputs[j]} = {value!r}" in line
                       for line in lines[k]), (k, lines[k])
        else:
            assert statuses[k] == OK, (k, lines[k])


def test_plant_refuses_bad_input_and_warns_when_a_fault_starts(fmu_dir):
    p, _, pin, pout, _, _ = _plant_and_estimator(
        fmu_dir, "fault", {"sensor2_fault_start": 0.0305, "sensor2_bias": 0.3})
    statuses = []
    for k in range(50):
        pin[0], pin[1] = 0.1, 0.0
        if k == 10:
            pin[0] = math.nan
            p.set_inputs()
            with pytest.raises(FmiCallError, match="discard"):
                p.do_step(k * 1e-3, 1e-3)
            assert any("a_g = nan" in line for line in p.log)
            statuses.append(None)
            continue
        p.set_inputs()
        statuses.append(p.do_step(k * 1e-3, 1e-3))
    # the fault starts acting at the end of step 30 (t = 0.031 s >= 0.0305 s): a warning
    assert statuses[30] == WARNING, statuses
    assert [s for k, s in enumerate(statuses) if k not in (10, 30)] == [OK] * 48
    assert any("[warning]" in line and "injected fault" in line for line in p.log)
