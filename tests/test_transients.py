"""Transients are not faults (issue 23): a refused input is bridged by prediction for
``bridge_time`` before the safe mode (the core's :class:`GapBridge`, the LQG's update of a
gap), and the optional recovery of a switch that clears (``recovery_time``), by hand on
the core and through fmpy on the three controller FMUs (docs/safety.md)."""
import json
import math

import numpy as np
import pytest

from amd_cosim.cosim.fmi_host import Component
from amdcosim_physics import (GapBridge, LQGController, LQGWeights, ParameterError, PlantModel,
                              SafetySupervisor, SupervisorSettings)
from amdcosim_physics.supervisor import (BRIDGE_TIME, MODE_ACTIVE, MODE_RAMP, MODE_RECOVER,
                                         MODE_SAFE, REASON_ACTUATOR, REASON_ESTIMATOR,
                                         REASON_INPUT, RECOVERABLE)
from conftest import run_cli

H = 0.001
OK, WARNING = 0, 1


# -- the gap counter of the core ---------------------------------------------------------------
def test_gap_bridged_up_to_bridge_time_flagged_after_reset_on_a_valid_sample():
    gap = GapBridge()
    assert gap.bridge_time == BRIDGE_TIME == 0.05
    # 1 kHz: 50 refused steps in a row are bridged (gap 1 ms ... 50 ms), the 51st is a fault
    assert [gap.refused(H) for _ in range(50)] == [False] * 50
    assert gap.steps == 50 and gap.gap == pytest.approx(0.05, abs=1e-15) and gap.bridging
    assert gap.refused(H) is True and gap.steps == 51 and not gap.bridging
    assert gap.refused(H) is True                     # and every later one
    gap.valid()
    assert gap.gap == 0.0 and gap.steps == 0 and not gap.bridging
    # a valid sample resets it: two 40-step gaps one sample apart are two bridged gaps
    for _ in range(2):
        assert not any(gap.refused(H) for _ in range(40))
        gap.valid()
    # another step: 10 ms, five refused steps bridged, the sixth flagged
    coarse = GapBridge(0.05)
    assert [coarse.refused(0.01) for _ in range(6)] == [False] * 5 + [True]


def test_bridge_time_zero_is_the_old_behaviour_and_bad_values_are_refused():
    gap = GapBridge(0.0)
    assert gap.refused(H) is True                     # the first refusal is a fault
    for bad in (-0.001, math.nan, math.inf, 1.5):
        with pytest.raises(ParameterError, match="bridge_time"):
            GapBridge(bad)


# -- the recovery hysteresis of the supervisor ---------------------------------------------------
def _steps(sup, k0, n, U=1e5, unclean=lambda k: False, alarm=lambda k: False):
    """n steps from step k0 (t = (k + 1) h); the modes and forces."""
    modes, forces = [], []
    for k in range(k0, k0 + n):
        if unclean(k):
            sup.note_unclean()
        forces.append(sup.apply((k + 1) * H, H, U, health_alarm=alarm(k)))
        modes.append(sup.mode)
    return modes, forces


def test_recovery_is_off_by_default_the_safe_mode_latches():
    assert SupervisorSettings().recovery_time == 0.0
    sup = SafetySupervisor(SupervisorSettings(ramp_time=0.05))
    _steps(sup, 0, 10)
    sup.flag(REASON_INPUT, "input x refused")
    modes, forces = _steps(sup, 10, 20_000)           # 20 s of clean checks after the switch
    assert modes[0] == MODE_RAMP and modes[-1] == MODE_SAFE and MODE_ACTIVE not in modes
    assert forces[-1] == 0.0 and sup.recoveries == 0 and not sup.recoverable


@pytest.mark.parametrize("interruption", ["bridged refusal", "health alarm"])
def test_recovery_after_recovery_time_clean_not_before(interruption):
    """recovery_time 0.2 s, ramp 0.05 s: a refused input at step 10 switches; the inputs stay
    refused (bridged, not clean) to step 99; one more bridged refusal or health alarm at
    step 200 restarts the clean time; from step 201 clean: the ramp back begins at the
    200th clean step (k = 400) from the U of the safe mode (0), and active control is
    whole 50 steps later."""
    s = SupervisorSettings(ramp_time=0.05, recovery_time=0.2)
    sup = SafetySupervisor(s)
    U = 2e5
    _steps(sup, 0, 10, U)
    sup.flag(REASON_INPUT, "input x refused")
    refusal = interruption == "bridged refusal"
    modes, forces = _steps(sup, 10, 500, U, unclean=lambda k: k < 100 or (refusal and k == 200),
                           alarm=lambda k: not refusal and k == 200)
    mode_at = dict(zip(range(10, 510), modes))
    force_at = dict(zip(range(10, 510), forces))
    assert mode_at[10] == MODE_RAMP and sup.recoverable is True
    assert all(mode_at[k] in (MODE_RAMP, MODE_SAFE) for k in range(10, 400))   # not before
    assert mode_at[399] == MODE_SAFE and force_at[399] == 0.0
    assert mode_at[400] == MODE_RECOVER and force_at[400] == 0.0 and sup.recoveries == 1
    # U = (1 - g) U_c + g U_law, g = (t - t_c) / ramp_time, U_c = 0
    for k in (401, 420, 440):
        g = ((k + 1) * H - 401 * H) / 0.05
        assert force_at[k] == pytest.approx(g * U, rel=1e-9), k
    first_active = min(k for k in range(401, 510) if mode_at[k] == MODE_ACTIVE)
    assert first_active in (450, 451)                 # g reaches 1 at t_c + 0.05 s (rounding)
    assert all(force_at[k] == U for k in range(first_active, 510))
    assert sup.reason == REASON_INPUT                 # the last switch's reason is kept


def test_a_fault_during_the_ramp_back_switches_again():
    """recovery_time 10 ms: the ramp back begins at the 10th clean step; a refused input
    five steps into it switches again, from the force then applied; with ramp_time 0 the
    return is immediate (the law's U at once)."""
    sup = SafetySupervisor(SupervisorSettings(ramp_time=0.05, recovery_time=0.01))
    _steps(sup, 0, 5)
    sup.flag(REASON_ESTIMATOR, "alarm")
    modes, _ = _steps(sup, 5, 11)                     # the switch at k = 5, clean from k = 6
    assert modes[-1] == MODE_RECOVER and MODE_RECOVER not in modes[:-1]
    _, forces = _steps(sup, 16, 5)
    assert sup.mode == MODE_RECOVER and 0 < forces[-1] < 1e5
    sup.flag(REASON_INPUT, "input y refused")
    assert sup.apply(22 * H, H, 1e5) == pytest.approx(forces[-1])    # no step in U
    assert sup.mode == MODE_RAMP and sup.switched_at == 22 * H and sup.reason == REASON_INPUT
    quick = SafetySupervisor(SupervisorSettings(ramp_time=0.0, recovery_time=0.003))
    quick.flag(REASON_INPUT, "x")
    modes, forces = _steps(quick, 0, 6, U=3e5)
    assert modes == [MODE_SAFE] * 3 + [MODE_ACTIVE] * 3 and forces == [0.0] * 3 + [3e5] * 3


@pytest.mark.parametrize("late", [False, True])
def test_actuator_faults_never_recover(late):
    """A switch for the load cell latches; so does a recoverable switch during which the
    load cell fails. A held force alarm (the law itself) is not recoverable either."""
    assert not RECOVERABLE & REASON_ACTUATOR
    sup = SafetySupervisor(SupervisorSettings(ramp_time=0.05, recovery_time=0.1,
                                              force_alarm=1e6))
    _steps(sup, 0, 5)
    sup.flag(REASON_INPUT if late else REASON_ACTUATOR, "fault")
    sup.apply(6 * H, H, 1e5)
    assert sup.mode == MODE_RAMP and sup.recoverable == late
    if late:
        sup.flag(REASON_ACTUATOR, "load cell")        # during the safe mode
    modes, _ = _steps(sup, 6, 5000)
    assert set(modes) <= {MODE_RAMP, MODE_SAFE} and sup.recoveries == 0
    held = SafetySupervisor(SupervisorSettings(ramp_time=0.05, recovery_time=0.1,
                                               force_alarm=1e6, hold_time=0.002))
    modes, _ = _steps(held, 0, 3, U=2e6)
    assert modes[-1] == MODE_RAMP and not held.recoverable
    assert MODE_ACTIVE not in _steps(held, 3, 2000, U=0.0)[0]


@pytest.mark.parametrize("value", [-1.0, math.nan, 601.0])
def test_recovery_time_validated(value):
    with pytest.raises(ParameterError, match="recovery_time"):
        SupervisorSettings(recovery_time=value).validate()


# -- the LQG's update in a gap -------------------------------------------------------------------
def test_the_lqg_updates_on_the_sensors_left_by_hand():
    """One step with sensor 2 missing: x+ = x- + L_S (y_S - C_S x- - D_u,S U) with
    L_S = P- C_S' (C_S P- C_S' + R_S)^-1, computed here from the design's P- (its Riccati
    equation again); the missing reading's estimate feeds the stroke observer. Every set's
    error dynamics (I - L_S C_S) A_d are stable; the full set is the design's L."""
    from scipy.linalg import solve_discrete_are
    model = PlantModel.build(configuration="amd")
    c = LQGController(model, LQGWeights(), H, 1e6, 0.7)
    d = c.design
    np.testing.assert_array_equal(d.L_subsets[0], 0.0)
    np.testing.assert_allclose(d.L_subsets[15], d.L, rtol=1e-12, atol=1e-15)
    for mask in range(16):
        rho = np.max(np.abs(np.linalg.eigvals(d.A_d - d.L_subsets[mask] @ d.C @ d.A_d)))
        assert rho < 1.0, (mask, rho)
    rng = np.random.default_rng(4)
    for y in rng.normal(0, 0.5, (30, 4)):
        c.step(y)
    xp, u = c.x_pred.copy(), c.U
    Pm = solve_discrete_are(d.A_d.T, d.C.T, d.Q_d, d.R)
    S = [0, 2, 3]
    Cs = d.C[S]
    Ls = Pm @ Cs.T @ np.linalg.inv(Cs @ Pm @ Cs.T + d.R[np.ix_(S, S)])
    y = np.array([0.3, math.nan, -0.2, 0.4])
    expected = xp + Ls @ (y[S] - Cs @ xp - d.linear.D_u[S] * u)
    refused = c.refused_measurements
    U = c.step(y)
    assert math.isfinite(U) and c.refused_measurements == refused + 1
    np.testing.assert_allclose(c.x_filt, expected, rtol=1e-9, atol=1e-12)
    y_est = d.C[1] @ c.x_filt + d.linear.D_u[1] * u
    assert c._y_bridge[1] == pytest.approx(y_est, rel=1e-12)
    # every sensor missing: the prediction alone
    xp = c.x_pred.copy()
    c.step(np.full(4, math.nan))
    np.testing.assert_array_equal(c.x_filt, xp)


# -- through fmpy, each controller FMU -----------------------------------------------------------
MEASURED = ["measured_acceleration_1", "measured_acceleration_2", "measured_acceleration_3",
            "measured_damper_acceleration", "health_alarm", "safe_mode_reset", "actuator_force"]
ESTIMATES = ["est_displacement_2", "est_displacement_3", "est_damper_stroke", "est_velocity_2",
             "est_velocity_3", "est_damper_velocity", "est_hysteretic_state_3", "est_k_3",
             "est_alpha", "a_g", "health_alarm", "safe_mode_reset", "actuator_force"]
OUTPUTS = ["U", "safe_mode", "safe_mode_at", "safe_mode_reason", "safe_mode_recoveries"]
#: FMU -> (inputs, the input the gap is on, the load cell's index)
FMUS = {"lqg": (MEASURED, 1, 6), "mpc": (MEASURED, 1, 6), "controller": (ESTIMATES, 4, 12)}


def _rows(fmu, n, gap, start=100, seed=0):
    """n input rows: small random measurements (or estimates), the chosen one NaN over
    ``gap`` steps from step ``start``; the load cell column is filled in the loop."""
    inputs, j, _ = FMUS[fmu]
    rng = np.random.default_rng(seed)
    rows = np.zeros((n, len(inputs)))
    if fmu == "controller":
        rows[:, :7] = rng.normal(0, 0.02, (n, 7))
        rows[:, 7], rows[:, 8] = 6.165e7, 0.5
        rows[:, 9] = rng.normal(0, 1.0, n)
    else:
        rows[:, :4] = rng.normal(0, 0.5, (n, 4))
    rows[start:start + gap, j] = math.nan
    return rows


def _component(fmu_dir, fmu, name, **sets):
    c = Component(fmu_dir / f"{fmu}.fmu", name)
    # the MRSMC's default release is 1 s (its default gains' braked one): 0.05 s as the LQG's
    c.set_start_values({"force_limit": 1e6, "ramp_time": 0.05, **sets})
    c.initialize(0.0)
    inp, out = c.bind(FMUS[fmu][0], OUTPUTS)
    return c, inp, out


def _run(c, inp, out, rows, k0, load_cell):
    """Steps k0.. over ``rows[k0:]``: statuses and outputs per step."""
    statuses, outs = [], []
    for k in range(k0, len(rows)):
        inp[:] = rows[k]
        inp[load_cell] = out[0]                      # a healthy actuator's load cell
        c.set_inputs()
        statuses.append(c.do_step(k * H, H))
        c.read_outputs()
        outs.append(out.copy())
    return statuses, np.array(outs)


@pytest.mark.parametrize("fmu", sorted(FMUS))
def test_a_10_ms_gap_is_bridged_with_warnings_and_a_60_ms_gap_is_a_fault(fmu_dir, fmu):
    inputs, j, lc = FMUS[fmu]
    c, inp, out = _component(fmu_dir, fmu, f"{fmu}_gap10")
    statuses, outs = _run(c, inp, out, _rows(fmu, 300, 10), 0, lc)
    assert np.all(np.isfinite(outs)) and np.all(np.abs(outs[:, 0]) <= 1e6)
    assert np.all(outs[:, 1] == 0) and np.all(outs[:, 2] == -1.0)      # no safe mode
    assert statuses[100:110] == [WARNING] * 10                          # the bridged steps
    assert statuses[:100] == [OK] * 100 and statuses[110:] == [OK] * 190
    name = inputs[j]
    first = [line for line in c.log if f"input {name} = nan refused" in line
             and "bridged for up to bridge_time = 0.05 s" in line]
    assert len(first) == 1 and "t=0.1 s" in first[0], first             # once per run
    assert sum(f"input {name} = nan refused" in line for line in c.log) == 10
    if fmu != "controller":
        assert c.get(["refused_measurements"])[0] == 10
    # 60 ms: the 51st refused step (t = 0.100 ... 0.150 s) is a gap beyond 0.05 s
    c, inp, out = _component(fmu_dir, fmu, f"{fmu}_gap60")
    statuses, outs = _run(c, inp, out, _rows(fmu, 300, 60), 0, lc)
    assert np.all(np.isfinite(outs))
    assert np.all(outs[:150, 1] == 0) and outs[150, 1] != 0
    assert outs[-1, 1] == 2 and outs[-1, 2] == pytest.approx(0.151, abs=1e-12)
    assert outs[-1, 3] == REASON_INPUT and outs[-1, 0] == 0.0
    assert statuses[100:160] == [WARNING] * 60
    assert any("safe mode: non-finite or out-of-range controller input" in line
               and "> bridge_time = 0.05 s" in line for line in c.log)


@pytest.mark.parametrize("fmu", sorted(FMUS))
def test_bridge_time_zero_the_first_refusal_is_a_fault(fmu_dir, fmu):
    c, inp, out = _component(fmu_dir, fmu, f"{fmu}_b0", bridge_time=0.0)
    _, outs = _run(c, inp, out, _rows(fmu, 200, 1), 0, FMUS[fmu][2])
    assert outs[99, 1] == 0 and outs[100, 1] != 0
    assert outs[-1, 2] == pytest.approx(0.101, abs=1e-12) and outs[-1, 3] == REASON_INPUT


@pytest.mark.parametrize("fmu", sorted(FMUS))
def test_state_round_trip_bit_for_bit_with_a_gap_in_progress(fmu_dir, fmu):
    """Saved 30 steps into a 60-step gap, the run on (through the flag at the 51st) is the
    same to the bit after the restore: the gap counter is part of the FMU state."""
    rows = _rows(fmu, 260, 60, seed=7)
    c, inp, out = _component(fmu_dir, fmu, f"{fmu}_state")
    _run(c, inp, out, rows[:130], 0, FMUS[fmu][2])
    state = c.get_state()
    saved_out = out.copy()
    st1, first = _run(c, inp, out, rows, 130, FMUS[fmu][2])
    assert first[19, 1] == 0 and first[20, 1] != 0          # the flag at step 150
    c.set_state(state)
    out[:] = saved_out
    st2, again = _run(c, inp, out, rows, 130, FMUS[fmu][2])
    np.testing.assert_array_equal(again, first)
    assert st1 == st2


def test_recovery_through_the_lqg_fmu(fmu_dir):
    """recovery_time 0.2 s: a 60 ms gap switches at 0.151 s; the refusals end at step 159,
    the 200th clean step (k = 359) starts the ramp back, active control after 0.05 s more.
    With the default (0) the same run stays in the safe mode."""
    rows = _rows("lqg", 600, 60)
    c, inp, out = _component(fmu_dir, "lqg", "lqg_recover", recovery_time=0.2)
    _, outs = _run(c, inp, out, rows, 0, 6)
    mode = outs[:, 1]
    assert np.all(mode[:150] == 0) and mode[150] == 1
    assert np.all((mode[150:359] == 1) | (mode[150:359] == 2)) and mode[359] == 3
    first_active = 359 + int(np.argmax(mode[359:] == 0))
    assert first_active in (409, 410) and np.all(mode[first_active:] == 0)
    assert outs[-1, 4] == 1 and outs[-1, 2] == pytest.approx(0.151, abs=1e-12)
    assert np.all(np.isfinite(outs)) and np.any(outs[first_active:, 0] != 0.0)
    assert any("U ramps back to the law's" in line for line in c.log)
    assert any("active control resumed" in line for line in c.log)
    c, inp, out = _component(fmu_dir, "lqg", "lqg_latched")
    _, outs = _run(c, inp, out, rows, 0, 6)
    assert np.all(outs[201:, 1] == 2) and outs[-1, 4] == 0


def test_new_parameters_declared_with_unit_description_and_start(fmus):
    from fmpy import read_model_description
    for fmu in ("controller", "lqg", "mpc"):
        md = read_model_description(str(fmus[fmu]))
        by_name = {v.name: v for v in md.modelVariables}
        for name, start in (("bridge_time", BRIDGE_TIME), ("recovery_time", 0.0)):
            v = by_name[name]
            assert v.causality == "parameter" and v.unit == "s" and v.description
            assert float(v.start) == start, (fmu, name)
        assert by_name["safe_mode_recoveries"].causality == "output"
    est = {v.name: v for v in read_model_description(str(fmus["estimator"])).modelVariables}
    # the estimator's no-data alarm at the step the controllers flag a gap: 51 at 1 kHz
    assert int(est["health_max_refused"].start) == round(BRIDGE_TIME / H) + 1


# -- the whole loop through the command ----------------------------------------------------------
def test_lqg_rides_through_a_10_ms_dropout_and_switches_on_a_60_ms_one(fmu_dir, tmp_path):
    """The issue's case, 8 s of S00E at 1 MN / 0.7 m: the 10 ms dropout of floor 2's
    accelerometer at 5 s no longer switches (the peak drift within 5 % of the fault-free
    run); a 60 ms one is a failed sensor at its 51st sample (5.050 s): with the estimator's
    isolation (the default) the sensor is isolated and the LQG continues on the other
    three; without it, the fault is flagged by the controller's gap and the estimator's
    no-data alarm in the same step."""
    def run(tag, *fault):
        out = tmp_path / tag
        p = run_cli("run", "--controller", "lqg", "--record", "elcentro-s00e", "--force-limit",
                    "1e6", "--stroke-limit", "0.7", "--duration", "8", "--strategies", "amd",
                    "--fmus", fmu_dir, "--out", out, "--quiet", "--no-figures", *fault)
        assert p.returncode == 0, p.stderr[-3000:]
        return json.loads((out / "metrics.json").read_text())["runs"]["amd"]
    free = run("free")
    short = run("d10", "--fault", "sensor2:dropout@5-5.01s")
    isolated = run("d60i", "--fault", "sensor2:dropout@5-5.06s")
    long = run("d60", "--fault", "sensor2:dropout@5-5.06s", "--set", "estimator.isolation=false")
    assert not free["safe_mode"] and not short["safe_mode"], short
    assert max(short["peak_drift_m"]) <= 1.05 * max(free["peak_drift_m"])
    assert not isolated["safe_mode"], isolated
    assert isolated["sensor_isolated"] == "sensor2"
    assert isolated["sensor_isolated_at_s"] == pytest.approx(5.050, abs=1e-9)
    assert long["safe_mode"] and long["safe_mode_at_s"] == pytest.approx(5.050, abs=1e-9)
    assert "controller input" in long["safe_mode_reason"], long["safe_mode_reason"]
    assert long["health_alarm_at_s"] == pytest.approx(5.050, abs=1e-9)
