"""The health monitor and the safe-mode supervisor of the physics core (issue 11, section 2),
against SciPy's chi-square quantiles, simulated chi-square innovations and hand-worked ramps."""
import math

import numpy as np
import pytest
from scipy import stats

from amdcosim_physics import (Actuator, HealthMonitor, HealthSettings, ParameterError,
                              SafetySupervisor, SupervisorSettings)
from amdcosim_physics.health import (ALARM_COVARIANCE, ALARM_NIS, ALARM_NO_DATA,
                                     ALARM_NON_FINITE, ALARM_OUT_OF_BOUNDS, chi2_upper_quantile)
from amdcosim_physics.supervisor import (LOAD_CELL_FRACTION, LOAD_CELL_HOLD_TIME,
                                         LOAD_CELL_TOLERANCE, MODE_ACTIVE, MODE_RAMP, MODE_SAFE,
                                         REASON_ACTUATOR, REASON_COMMAND, REASON_ESTIMATOR,
                                         REASON_FORCE, REASON_INPUT, REASON_STROKE,
                                         REASON_SURFACE, ActuatorMonitor)

X0 = np.zeros(11)
P0 = np.eye(18) * 1e-6
ONES = np.ones(7)          # parameters equal to the (unit) nominal values


@pytest.mark.parametrize("p, dof", [(1e-6, 1200), (1e-3, 600), (1e-9, 6000), (0.01, 200)])
def test_chi2_quantile_against_scipy(p, dof):
    assert chi2_upper_quantile(p, dof) == pytest.approx(stats.chi2.isf(p, dof), rel=2e-3)


def _feed(mon, nis_values, dof=6):
    first = None
    for k, v in enumerate(nis_values):
        if mon.update(v, dof, False, False, X0, P0, ONES) & ALARM_NIS and first is None:
            first = k
    return first


def test_consistent_innovations_false_alarm_rate():
    """Chi-square(6) NIS: with the bound of probability 1e-2 (no inflation) the fraction of
    windows in alarm is near 1e-2; with the defaults (1e-6, x15) there is none."""
    rng = np.random.default_rng(1)
    nis = rng.chisquare(6, 200_000)
    mon = HealthMonitor(HealthSettings(window_steps=200, false_alarm_probability=1e-2,
                                       nis_inflation=1.0))
    flags = 0
    for k, v in enumerate(nis):
        bits = mon.update(v, 6, False, False, X0, P0, ONES)
        if (k + 1) % 200 == 0 and k >= 200:       # disjoint windows
            flags += bool(bits & ALARM_NIS)
    rate = flags / (len(nis) // 200 - 1)
    assert 0.002 < rate < 0.03
    assert _feed(HealthMonitor(), nis) is None


def test_inconsistent_innovations_detected_within_a_window():
    """NIS 25 times too large (innovations 5 times the assumed std): the window mean 150
    passes the default bound 15 x 7.23 = 108 within the window (once 70 % of it is new)."""
    assert HealthMonitor().bound(1200) / 200 == pytest.approx(15 * 7.23, rel=2e-3)
    rng = np.random.default_rng(2)
    nis = np.concatenate([rng.chisquare(6, 3000), 25 * rng.chisquare(6, 3000)])
    first = _feed(HealthMonitor(), nis)
    assert first is not None and 3000 <= first < 3200


def test_other_alarms():
    mon = HealthMonitor(HealthSettings(max_refused=3))
    for _ in range(2):
        assert mon.update(0.0, 6, True, False, X0, P0, ONES) == 0
    assert mon.update(0.0, 6, True, False, X0, P0, ONES) & ALARM_NO_DATA
    x = X0.copy()
    x[2] = math.nan
    assert mon.update(6.0, 6, False, False, x, P0, ONES) & ALARM_NON_FINITE
    assert mon.update(math.inf, 6, False, False, X0, P0, ONES) & ALARM_NON_FINITE
    x = X0.copy()
    x[9] = 1.6          # A = beta + gamma = 1 (the unit "estimates"): the bound of |z| is 1
    assert mon.update(6.0, 6, False, False, x, P0, ONES) & ALARM_OUT_OF_BOUNDS
    p = ONES.copy()
    p[4] = 8.0          # A = 8, beta + gamma = 2: bound 4^(1/5) = 1.32, 1.5 x = 1.98
    assert not mon.update(6.0, 6, False, False, x, P0, p) & ALARM_OUT_OF_BOUNDS
    x = X0.copy()
    x[3] = 6.0
    assert mon.update(6.0, 6, False, False, x, P0, ONES) & ALARM_OUT_OF_BOUNDS
    r = ONES.copy()
    r[3] = 0.001                                   # alpha at 0.1 % of its nominal value
    assert mon.update(6.0, 6, False, False, X0, P0, r) & ALARM_OUT_OF_BOUNDS
    P = P0.copy()
    P[4, 4] = -1.0
    assert mon.update(6.0, 6, False, False, X0, P, ONES) & ALARM_COVARIANCE
    P[4, 4] = 4.0                                  # a velocity std of 2 m/s
    assert mon.update(6.0, 6, False, False, X0, P, ONES) & ALARM_COVARIANCE
    assert mon.update(6.0, 6, False, False, X0, P0, ONES) == 0
    assert mon.first_alarm_step == 3
    with pytest.raises(ParameterError, match="window_steps"):
        HealthSettings(window_steps=0).validate()


def _drive(sup, U, n, dt=0.001, **kw):
    return [sup.apply((k + 1) * dt, dt, U, **kw) for k in range(n)]


def test_ramp_latch_and_reset():
    dt = 0.001
    sup = SafetySupervisor(SupervisorSettings(ramp_time=0.1))
    assert _drive(sup, 1000.0, 10) == [1000.0] * 10
    t_sw = 0.011
    out = [sup.apply(t_sw + k * dt, dt, 5e3, health_alarm=(k == 0)) for k in range(150)]
    assert sup.reason == REASON_ESTIMATOR and sup.switched_at == pytest.approx(t_sw)
    # linear from the last applied force (1000 N, no step) to 0 at t_sw + 0.1 s, then 0
    expect = [max(0.0, 1000.0 * (1 - k * dt / 0.1)) for k in range(150)]
    np.testing.assert_allclose(out, expect, atol=1e-9)
    assert sup.mode == MODE_SAFE
    assert _drive(sup, 5e3, 100) == [0.0] * 100          # latched: the alarm is gone
    sup.reset()
    assert sup.mode == MODE_ACTIVE and _drive(sup, 5e3, 3) == [5e3] * 3


def test_hold_time_force_stroke_surface_and_limit():
    s = SupervisorSettings(ramp_time=0.0, hold_time=0.01, force_limit=2e3, force_alarm=3e3,
                           stroke_alarm=1.0, surface_alarm=2.0)
    sup = SafetySupervisor(s)
    assert _drive(sup, 1e4, 5, force=2.5e3) == [2e3] * 5        # clipped, below the alarm
    out = _drive(sup, 1e4, 20, force=4e3)      # 10 steps = hold_time beyond the alarm
    assert out[:9] == [2e3] * 9 and out[9:] == [0.0] * 11 and sup.reason == REASON_FORCE
    for kw, reason in (({"stroke": 1.5}, REASON_STROKE), ({"surface": -3.0}, REASON_SURFACE)):
        sup = SafetySupervisor(s)
        _drive(sup, 0.0, 5, **kw)
        _drive(sup, 0.0, 4)                     # an interruption restarts the timer
        assert sup.mode == MODE_ACTIVE
        _drive(sup, 0.0, 10, **kw)
        assert sup.mode == MODE_SAFE and sup.reason == reason
    sup = SafetySupervisor(s)
    assert sup.apply(0.001, 0.001, math.nan) == 0.0 and sup.reason == REASON_COMMAND
    sup = SafetySupervisor(SupervisorSettings(ramp_time=0.05))
    sup.apply(0.001, 0.001, 10.0)
    sup.flag(REASON_INPUT, "input a_g = nan refused")
    assert sup.apply(0.002, 0.001, 10.0) == 10.0 and sup.mode == MODE_RAMP
    assert sup.reason == REASON_INPUT and "a_g" in sup.detail
    with pytest.raises(ParameterError, match="ramp_time"):
        SupervisorSettings(ramp_time=-1).validate()


def test_braking_ramp_hand_computed():
    """U = f (U_switch - c_s v), f = 1 - (t - t_s)/ramp_time, then 0; clipped to the limit."""
    dt, c_s = 0.001, 2e5
    sup = SafetySupervisor(SupervisorSettings(ramp_time=0.5, safe_damping=c_s, force_limit=3e5))
    sup.apply(dt, dt, 1e5)
    v = np.sin(np.arange(700) * 0.02)
    out = [sup.apply(2 * dt + k * dt, dt, 9e9, health_alarm=True, stroke_rate=v[k])
           for k in range(700)]
    f = np.maximum(0.0, 1 - np.arange(700) * dt / 0.5)
    expect = np.clip(f * (1e5 - c_s * v), -3e5, 3e5)
    expect[f <= 0] = 0.0
    np.testing.assert_allclose(out, expect, rtol=1e-12, atol=1e-9)
    assert sup.mode == MODE_SAFE


def test_shape_parameters_bounded_as_the_bouc_wen_symmetry_allows():
    """beta and gamma move as lambda^(n-1) along the scaling symmetry, A as 1/lambda
    (docs/estimator.md): with A within the factor 20, they are bounded by 20^(n-1), not 20.
    A parameter set equivalent to the nominal one (equivalent_parameters, lambda = 0.4:
    beta and gamma at 0.4^4 = 0.026 of nominal) is no alarm; beta and gamma beyond 20^4,
    or k, alpha, A beyond 20, are."""
    from amdcosim_physics import equivalent_parameters
    from amdcosim_physics.health import shape_parameter_factor
    assert shape_parameter_factor(20.0, 5.0) == pytest.approx(20.0 ** 4)
    assert shape_parameter_factor(20.0, [2.0, 5.0, 3.0]) == pytest.approx(20.0 ** 4)
    assert shape_parameter_factor(20.0, 2.0) == pytest.approx(20.0)
    assert shape_parameter_factor(20.0, 1.0) == pytest.approx(20.0)   # no symmetry in beta
    assert shape_parameter_factor(1e300, 5.0) == math.inf
    names = ("k_1", "k_2", "k_3", "alpha", "A", "beta", "gamma")
    nominal = dict(zip(names, (9.3e7, 7.6e7, 6.2e7, 0.5, 1.0, 0.5, 0.5)))
    nom = np.array(list(nominal.values()))
    mon = HealthMonitor(nominal=nom, n_exponent=5.0)
    eq = equivalent_parameters(nominal, 5.0, 0.4)
    p = np.array([eq[k] for k in names])
    assert p[5] / nom[5] == pytest.approx(0.4 ** 4)
    assert mon.update(6.0, 6, False, False, X0, P0, p) == 0
    for j, factor in ((5, 20.0 ** 4 * 1.01), (6, 1 / (20.0 ** 4 * 1.01)), (4, 20.2),
                      (0, 1 / 20.2), (3, 1 / 20.2)):
        q = nom.copy()
        q[j] *= factor
        assert mon.update(6.0, 6, False, False, X0, P0, q) & ALARM_OUT_OF_BOUNDS, names[j]
        q[j] = nom[j] * (factor ** 0.99 if j >= 5 else 19.8 ** math.copysign(1, factor - 1))
        assert not mon.update(6.0, 6, False, False, X0, P0, q) & ALARM_OUT_OF_BOUNDS, names[j]


def test_zero_nominal_parameter_found_by_the_fuzz_suite():
    """beta = 0 as the estimator's nominal value once divided by zero in the bounds check."""
    nominal = np.array([9.3e7, 7.6e7, 6.2e7, 0.5, 1.0, 0.0, 1.0])
    mon = HealthMonitor(nominal=nominal)
    assert mon.update(6.0, 6, False, False, X0, P0, nominal) == 0
    bad = nominal.copy()
    bad[5] = math.nan
    assert mon.update(6.0, 6, False, False, X0, P0, bad) & ALARM_NON_FINITE


# -- the actuator's load cell (ActuatorMonitor) ------------------------------------------
DT = 1e-3


def _load_cell_run(measure, command, n, **kw):
    """Steps of the check: ``command(k)`` the U sent at step k, ``measure(k, history)`` the
    load cell's reading of the force that acted over step k; the first alarm step or None."""
    mon = ActuatorMonitor(**kw)
    sent = []
    for k in range(n):
        detail = mon.check(measure(k, sent), DT)
        if detail is not None:
            return k, detail, mon
        U = command(k)
        sent.append(U)
        mon.command(U, DT)
    return None, None, mon


def _sine(amplitude=1e6, f=1.0):
    return lambda k: amplitude * math.sin(2 * math.pi * f * k * DT)


def test_load_cell_healthy_actuator_with_delay_and_lag_never_alarms():
    """The plant's own actuator model (delay 5 ms, lag 20 ms, limit 0.8 MN) as the load
    cell: the check's copy of it predicts the force to rounding."""
    plant = Actuator(force_limit=8e5, lag=0.02, delay=0.005)
    applied = []

    def measure(k, sent):
        if k == 0:
            return 0.0
        applied.append(plant.apply(sent[k - 1], DT))
        return applied[-1]
    k, _, mon = _load_cell_run(measure, _sine(), 3000, delay=0.005, lag=0.02, force_limit=8e5)
    assert k is None and mon.error < 1e-6
    assert max(abs(a) for a in applied) == pytest.approx(8e5)       # the limit acted


def test_load_cell_detects_loss_stuck_and_delay_after_its_hold_time():
    hold = round(LOAD_CELL_HOLD_TIME / DT)
    # lost from step 100: |error| = |U| > 0.1 MN + 0.1 |U| as soon as |U| > 0.111 MN
    U = _sine()
    k, detail, _ = _load_cell_run(lambda k, s: s[-1] if 0 < k < 100 else 0.0, U, 2000)
    first_over = next(j for j in range(100, 2000)
                      if abs(U(j - 1)) > LOAD_CELL_TOLERANCE / (1 - LOAD_CELL_FRACTION))
    assert k == first_over + hold - 1 and "expected" in detail
    # stuck at 0.5 MN from step 300 (the command at that time is 0.95 MN)
    k, _, _ = _load_cell_run(lambda k, s: s[-1] if 0 < k < 300 else (5e5 if k else 0.0), U, 2000)
    assert k == 300 + hold - 1
    # 50 ms late: |U(t - d) - U(t)| up to 2 sin(pi f d) A = 0.31 MN at 1 Hz, 1 MN
    late = round(0.05 / DT)
    k, _, _ = _load_cell_run(lambda k, s: s[k - 1 - late] if k > late else 0.0, U, 2000)
    assert k is not None and k < 600
    # one step late (a Jacobi master's shift): 2 sin(pi f dt) A = 6 kN, never
    k, _, _ = _load_cell_run(lambda k, s: s[k - 2] if k > 1 else 0.0, U, 3000)
    assert k is None
    # a non-finite reading counts as an error
    k, _, _ = _load_cell_run(lambda k, s: math.nan, U, 100)
    assert k == hold - 1


def test_actuator_fault_releases_fast_without_brake():
    """After REASON_ACTUATOR: U(t) = U_switch (1 - (t - t_s) / actuator_ramp_time), no brake
    (a faulty actuator is not asked to brake), whatever ramp_time and safe_damping say."""
    s = SafetySupervisor(SupervisorSettings(ramp_time=1.0, safe_damping=1e6,
                                            actuator_ramp_time=0.01))
    assert s.apply(0.001, DT, 2e5) == 2e5
    s.flag(REASON_ACTUATOR, "load cell")
    out = [s.apply((k + 2) * DT, DT, 3e5, stroke_rate=0.5) for k in range(12)]
    assert s.reason == REASON_ACTUATOR and s.switched_at == pytest.approx(0.002)
    for k, U in enumerate(out[:10]):
        assert U == pytest.approx(2e5 * (1 - k * DT / 0.01), abs=1e-6)
    assert out[10:] == [0.0, 0.0] and s.mode == MODE_SAFE
    s.reset()
    s.flag(REASON_INPUT, "x")
    assert s.apply(0.001, DT, 0.0) == 0.0 and s.ramp_in_use == 1.0 and s.brake_in_use == 1e6
