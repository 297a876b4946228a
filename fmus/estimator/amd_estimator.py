"""Estimator FMU: the modified UKF (paper, Sec. 2 and Appendix A) or the
acceleration-only UKF, over the frame's states and its unknown Bouc-Wen
parameters.

A thin wrapper over ``amd_estimator_physics.BoucWenUKF`` (the physics core's
private copy in this FMU).

Timing (``measurement_timing``; docs/estimator.md):

* ``end`` (default; a Gauss-Seidel master that steps the plant first): the
  inputs set before ``doStep(t_k, h)`` are the a_g and U that act over
  [t_k, t_k + h] and the accelerations measured at t_k + h. The filter
  predicts over the step and updates; outputs are estimates at t_k + h.
* ``start`` (a Jacobi master: every FMU steps on the values of t_k): the
  accelerations measured at t_k and the a_g and U that act over
  [t_k, t_k + h]. The filter updates with the accelerations (using the inputs
  of the previous step, kept from the last call), then predicts over the
  step; outputs are predictions for t_k + h.
* ``replay`` (replaying a plant's fmpy output CSV, whose row t_k holds the
  accelerations at t_k and the inputs that acted over [t_k - h, t_k]): the
  filter predicts over that previous step and updates, so the outputs are
  estimates at t_k, one step behind the communication point.
"""
import math
from pathlib import Path

import numpy as np
from pythonfmu.enums import Fmi2Status

from amd_estimator_fmi import AmdSlave as Fmi2Slave
from amd_estimator_fmi import INPUT, OUTPUT, PARAMETER, import_core
from amd_estimator_declare import declare_model_parameters, model_from_parameters
from amd_estimator_guard import INPUT_RANGES, InputGuard, check_parameters

core = import_core(Path(__file__).parent, "amd_estimator_physics")

_INPUTS = ("measured_acceleration_1", "measured_acceleration_2", "measured_acceleration_3",
           "measured_damper_acceleration", "a_g", "U")
# the guard's ranges (amd_guard.INPUT_RANGES; none of these inputs has a sign rule)
_ACC_RANGE = INPUT_RANGES["measured_acceleration_1"]
_AG_RANGE, _U_RANGE = INPUT_RANGES["a_g"], INPUT_RANGES["U"]
assert all(INPUT_RANGES[n] == _ACC_RANGE for n in _INPUTS[:4])

_STATE_PORTS = (
    [(f"est_displacement_{i}", "m", f"estimated x_{i}") for i in (1, 2, 3)]
    + [("est_damper_stroke", "m", "estimated x_4 (damper relative to floor 3)")]
    + [(f"est_velocity_{i}", "m/s", f"estimated dx_{i}/dt") for i in (1, 2, 3)]
    + [("est_damper_velocity", "m/s", "estimated dx_4/dt")]
    + [(f"est_hysteretic_state_{i}", "1", f"estimated z_{i}") for i in (1, 2, 3)]
)
#: the damper's end-stops, named and valued as the plant's (amd_plant._ACTUATOR_PARAMETERS)
_END_STOPS = (
    ("stroke_max", "m", 0.0, "end-stops at |x_4| = stroke_max in the filter's model "
                             "(0: none; the plant's value)"),
    ("k_stop", "N/m", 5e8, "stiffness of the end-stops beyond stroke_max (the plant's)"),
    ("c_stop", "N.s/m", 3e6, "damping of the end-stops beyond stroke_max (the plant's)"),
)
_PARAMETER_UNITS = {"k_1": "N/m", "k_2": "N/m", "k_3": "N/m", "alpha": "1", "A": "1",
                    "beta": "1", "gamma": "1"}
_SETTINGS = (
    # name, kind, unit, description
    ("initial_factor", float, "1", "initial guess of each unknown parameter = factor x nominal "
                                   "(paper: 0.6)"),
    ("noise_rms", float, "m/s2", "assumed RMS of the acceleration noise: R = noise_rms^2"),
    ("pseudo_observation_std", float, "1", "std of the eq. 18 pseudo-observation z^e (modified)"),
    ("p0_displacement_std", float, "m", "initial std of the displacements"),
    ("p0_velocity_std", float, "m/s", "initial std of the velocities"),
    ("p0_hysteretic_std", float, "1", "initial std of z_1..z_3"),
    ("p0_parameter_std", float, "1", "initial std of the transformed parameters (log, logit)"),
    ("q_displacement_std", float, "m", "process-noise std of the displacements per step"),
    ("q_velocity_std", float, "m/s", "process-noise std of the velocities per step"),
    ("q_hysteretic_std", float, "1", "process-noise std of z_1..z_3 per step"),
    ("q_parameter_std", float, "1", "random-walk std of the transformed parameters per step"),
    ("substeps", int, None, "RK4 sub-steps of the process model per step"),
    ("nis_window", int, None, "steps of the NIS moving average behind health flag 4"),
)


class AmdEstimator(Fmi2Slave):
    """UKF state and parameter estimator of the Bouc-Wen frame with a mass damper."""

    description = ("Modified (eq. 18 pseudo-observation) or acceleration-only UKF estimating "
                   "the states and k_1..k_3, alpha, A, beta, gamma of the Bouc-Wen frame")
    buffer_attributes = ("_out", "_alarm", "_isolation_out")     # amd_fmi: outputs written in place
    direct_inputs = _INPUTS
    refusal_action = ("prediction only (the measurement dropped, a_g and U at their last "
                      "valid values)")
    state_attributes = ("_ukf", "_first", "_previous_inputs", "_out", "_acc", "health",
                        "health_steps", "health_seen", "_monitor", "_alarm", "health_reason",
                        "health_alarm_reason", "_alarm_at", "_refused_logged", "_failed_outputs",
                        "_isolation", "failed_sensors", "_isolation_out", "_failed_logged")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        declare_model_parameters(self, core, per_story_boucwen=False, role=" (estimator model)")
        defaults = core.ObserverSettings()
        self.port("observer", PARAMETER, str, start=defaults.observer,
                  description="modified (accelerations + eq. 18 z^e, the paper's) | "
                              "acceleration (accelerations only)")
        self.port("known", PARAMETER, str, start="",
                  description="comma list of parameters taken as known at their nominal "
                              "value: k (or k_1, k_2, k_3), alpha, A, beta, gamma")
        self.port("use_damper_acceleration", PARAMETER, bool, start=False,
                  description="also observe the damper mass's absolute acceleration")
        self.port("measurement_timing", PARAMETER, str, start="end",
                  description="end: accelerations measured at the end of the step (plant "
                              "stepped first); start: at its start (Jacobi master); replay: "
                              "at its start with the previous step's inputs (fmpy CSV)")
        self.port("sigma_points", PARAMETER, str, start=defaults.sigma_points,
                  description="symmetric (the paper's eq. A.2, 2n points) | merwe (2n+1)")
        self.port("redraw_sigma_points", PARAMETER, bool, start=defaults.redraw_sigma_points,
                  description="redraw sigma points from (x-, P-) before the update (the "
                              "paper, A.6, reuses the propagated ones)")
        for name, kind, unit, text in _SETTINGS:
            self.port(name, PARAMETER, kind, unit=unit, start=getattr(defaults, name),
                      description=text)
        for i in (1, 2, 3):
            self.port(f"measured_acceleration_{i}", INPUT, unit="m/s2", start=0.0,
                      description=f"measured absolute acceleration of floor {i}")
        self.port("measured_damper_acceleration", INPUT, unit="m/s2", start=0.0,
                  description="measured absolute acceleration of the damper mass "
                              "(used if use_damper_acceleration)")
        self.port("a_g", INPUT, unit="m/s2", start=0.0, description="ground acceleration a_g")
        self.port("U", INPUT, unit="N", start=0.0, description="actuator force U")

        names = list(_STATE_PORTS)
        for p in core.PARAMETER_NAMES:
            names.append((f"est_{p}", _PARAMETER_UNITS[p], f"estimated {p}"))
        for name, unit, text in list(names):
            names.append((name.replace("est_", "std_", 1), unit,
                          f"standard deviation of the {text}"))
        names += [(f"pseudo_observation_{i}", "1",
                   f"z_{i}^e from force equilibrium, eq. 18 (modified observer; else 0)")
                  for i in (1, 2, 3)]
        names.append(("nis", "1", "normalised innovation squared of the last update"))
        self._out = np.zeros(len(names))     # layout: 11 states, 7 parameters, their stds, z^e, nis
        for j, (name, unit, text) in enumerate(names):
            self.port(name, OUTPUT, unit=unit, start=0.0, description=text,
                      source=("_out", j), depends_on=())
        self.health = 0
        self.port("health", OUTPUT, int, start=0, depends_on=(),
                  description="0 healthy; bit flags 1 covariance repaired, 2 estimate out of "
                              "physical bounds, 4 innovation persistently inconsistent, "
                              "8 measurement refused (prediction only)")
        self.health_steps = 0
        self.port("health_steps", OUTPUT, int, start=0, depends_on=(),
                  description="number of steps so far with a nonzero health flag")
        self.health_seen = 0
        self.port("health_seen", OUTPUT, int, start=0, depends_on=(),
                  description="bitwise OR of every health flag so far")
        # the health monitor (the core's health module; docs/safety.md)
        hs = core.HealthSettings()
        for name, kind, unit, value, text in (
                ("health_window", int, None, hs.window_steps,
                 "steps W of the windowed NIS test of health_alarm"),
                ("health_false_alarm_probability", float, "1", hs.false_alarm_probability,
                 "probability per window of the chi-square bound"),
                ("health_nis_inflation", float, "1", hs.nis_inflation,
                 "the NIS bound is this factor times the chi-square quantile"),
                # 51 (not the core's 20): the alarm at the first step of a gap longer than
                # the controllers' bridge_time = 0.05 s at 1 kHz, the step they flag it too
                ("health_max_refused", int, None, 51,
                 "consecutive steps with refused measurements before health_alarm (51: a "
                 "gap longer than the controllers' bridge_time = 0.05 s at 1 kHz)")):
            self.port(name, PARAMETER, kind, unit=unit, start=value, description=text)
        # the damper's end-stops (the plant's, so that impacts are in the filter's model)
        for name, unit, value, text in _END_STOPS:
            self.port(name, PARAMETER, float, unit=unit, start=value, description=text)
        # sensor-fault isolation (the core's isolation module; docs/safety.md)
        iso = core.IsolationSettings()
        for name, kind, unit, value, text in (
                ("isolation", bool, None, iso.enabled,
                 "isolate a failed accelerometer with a bank of reduced UKFs and continue "
                 "without it (timing end or replay; else off)"),
                ("isolation_detect_level", float, "1", iso.detect_level,
                 "windowed mean NIS per measurement above which the bank runs"),
                ("isolation_ratio", float, "1", iso.isolation_ratio,
                 "the filter without sensor j must be this much more consistent than "
                 "every other to isolate j"),
                ("isolation_hold_steps", int, None, iso.hold_steps,
                 "consecutive steps an isolation (or an unexplained inconsistency) must hold"),
                ("isolation_alarm_level", float, "1", iso.alarm_level,
                 "windowed mean NIS per measurement above which an inconsistency no single "
                 "sensor explains is the innovation alarm (with isolation)")):
            self.port(name, PARAMETER, kind, unit=unit, start=value, description=text)
        self.failed_sensors = 0
        self.port("failed_sensors", OUTPUT, int, start=0, depends_on=(),
                  description="bit j-1 set: accelerometer j isolated as failed (1, 2, 3 floors, "
                              "4 damper mass); the estimate continues without it")
        # isolation_statistic, failed_sensor_at, sensor_failed_1..4 (Reals: a master moves
        # Reals, so a controller with its own filter takes these by name, as health_alarm)
        self._isolation_out = np.zeros(6)
        for j, (name, unit, start, text) in enumerate((
                ("isolation_statistic", "1", 0.0,
                 "rho: the second-best reduced filter's windowed NIS over the best's (0 "
                 "while the bank is idle)"),
                ("failed_sensor_at", "s", -1.0, "time the failed sensor was isolated (-1: "
                                                "none)"),
                *((f"sensor_failed_{i}", "1", 0.0,
                   f"1 once accelerometer {i} ({label}) is isolated as failed, else 0")
                  for i, label in enumerate(("floor 1", "floor 2", "floor 3", "damper mass"),
                                            start=1)))):
            self.port(name, OUTPUT, unit=unit, start=start, description=text,
                      source=("_isolation_out", j), depends_on=())
        self._alarm = np.zeros(3)           # health_alarm, nis_statistic, health_alarm_at
        for j, (name, text) in enumerate((
                ("health_alarm", "1 while a health test fails (health_reason says which), "
                                 "else 0"),
                ("nis_statistic", "windowed NIS sum over its bound (above 1: the test fails)"),
                ("health_alarm_at", "time of the first health alarm (-1: none so far)"))):
            self.port(name, OUTPUT, unit="s" if name.endswith("_at") else "1",
                      start=-1.0 if name.endswith("_at") else 0.0, description=text,
                      source=("_alarm", j), depends_on=())
        self.health_reason = 0
        self.port("health_reason", OUTPUT, int, start=0, depends_on=(),
                  description="bits of the failed health tests: 1 windowed NIS, 2 covariance, "
                              "4 non-finite estimate, 8 estimate out of physical bounds, "
                              "16 measurements refused too long")
        self.health_alarm_reason = 0
        self.port("health_alarm_reason", OUTPUT, int, start=0, depends_on=(),
                  description="health_reason at health_alarm_at, the first health alarm, "
                              "latched (0: no alarm so far)")
        self._monitor = None
        self._alarm_at = -1.0
        self._refused_logged = False
        self._failed_outputs = None
        self._guard = InputGuard(self, _INPUTS)
        self._acc_view = None      # bind_input_buffer
        self._timing_end = True
        self._ukf = None
        self._isolation = None
        self._failed_logged = 0
        self._first = True
        self._acc = np.zeros(4)

    def initialize(self):
        check_parameters(self)
        model = model_from_parameters(self, core, per_story_boucwen=False)
        model = model._replace(damper=core.DamperParameters(
            model.damper.m_a, model.damper.k_a, model.damper.c_a, float(self.stroke_max),
            float(self.k_stop), float(self.c_stop)).validate())
        self._alarm[:] = (0.0, 0.0, -1.0)
        self.health_reason = self.health_alarm_reason = 0
        self._refused_logged = False
        self._failed_outputs = None
        kw = {name: (int(getattr(self, name)) if kind is int else float(getattr(self, name)))
              for name, kind, _, _ in _SETTINGS}
        settings = core.ObserverSettings(
            observer=str(self.observer), known=core.parse_known(self.known),
            use_damper_acceleration=bool(self.use_damper_acceleration),
            sigma_points=str(self.sigma_points),
            redraw_sigma_points=bool(self.redraw_sigma_points), **kw)
        if self.measurement_timing not in ("end", "start", "replay"):
            raise core.ParameterError(
                f"measurement_timing: {self.measurement_timing!r} is not end, start or replay")
        self._ukf = core.BoucWenUKF(model, settings)
        self._monitor = core.HealthMonitor(core.HealthSettings(
            window_steps=int(self.health_window),
            false_alarm_probability=float(self.health_false_alarm_probability),
            nis_inflation=float(self.health_nis_inflation),
            max_refused=int(self.health_max_refused)),
            nominal=[self._ukf.nominal[p] for p in core.PARAMETER_NAMES],
            n_exponent=model.structure.n)
        self._isolation = core.SensorIsolation(self._ukf, core.IsolationSettings(
            enabled=bool(self.isolation) and self.measurement_timing != "start",
            window_steps=int(self.health_window),
            detect_level=float(self.isolation_detect_level),
            isolation_ratio=float(self.isolation_ratio),
            hold_steps=int(self.isolation_hold_steps),
            alarm_level=float(self.isolation_alarm_level),
            max_missing_steps=int(self.health_max_refused) - 1))
        self.failed_sensors = 0
        self._failed_logged = 0
        self._isolation_out[:] = (0.0, -1.0, 0.0, 0.0, 0.0, 0.0)
        self._first = True
        self._timing_end = self.measurement_timing == "end"
        self._previous_inputs = (0.0, 0.0)
        self.health_steps = self.health_seen = 0
        self._refresh()

    def _refresh(self) -> int:
        """Write the outputs (layout: 11 states, 7 parameters, their stds, z^e, nis);
        returns the index of the first non-finite one, -1 if all are finite."""
        j = self._ukf.outputs(self._out)
        h = int(self._ukf.health)
        self.health = h
        if h:
            self.health_steps += 1
            self.health_seen |= h
        return j

    def bind_input_buffer(self, values):
        """Under amd-cosim's export library: the inputs are read from its buffer, and the
        four accelerations are handed to the filter as a view of it (no copy)."""
        super().bind_input_buffer(values)
        self._acc_view = None if values is None else values[:4]

    def step(self, current_time, step_size):
        if self._failed_outputs is not None:
            raise FloatingPointError(self._failed_outputs)
        view = self._input_view
        if view is not None:
            a1, a2, a3, a4, a_g, U = view
        else:
            a1, a2, a3, a4 = (self.measured_acceleration_1, self.measured_acceleration_2,
                              self.measured_acceleration_3, self.measured_damper_acceleration)
            a_g, U = float(self.a_g), float(self.U)
        if (self._timing_end and abs(a1) <= _ACC_RANGE and abs(a2) <= _ACC_RANGE
                and abs(a3) <= _ACC_RANGE and abs(a4) <= _ACC_RANGE and abs(a_g) <= _AG_RANGE
                and abs(U) <= _U_RANGE):
            # the common case: every input admissible (InputGuard.bad() is None), timing end
            self._refused_logged = False
            dof = self._ukf.dof
            if view is not None:
                acc = self._acc_view
            else:
                acc = self._acc
                acc[0], acc[1], acc[2], acc[3] = a1, a2, a3, a4
            self._isolation.step(acc, a_g, U, step_size)
            self._finish(current_time, step_size, dof, None)
            return
        if view is not None:      # the guard and the general path read the attributes
            self.__dict__.update(zip(_INPUTS, (a1, a2, a3, a4, a_g, U)))
        self._general_step(current_time, step_size)

    def _general_step(self, current_time, step_size):
        acc = self._acc
        acc[0] = self.measured_acceleration_1
        acc[1] = self.measured_acceleration_2
        acc[2] = self.measured_acceleration_3
        acc[3] = self.measured_damper_acceleration
        a_g, U = float(self.a_g), float(self.U)
        bad = self._guard.bad()
        failed = self._isolation.mask
        if bad is not None and failed and bad[0] == _INPUTS[self._isolation.isolated]:
            acc[self._isolation.isolated] = np.nan      # an isolated sensor: no longer read
            bad = self._guard.bad_except(bad[0])
        if bad is not None:
            # documented behaviour: a non-finite or out-of-range input is dropped like a
            # missing measurement (prediction only with the last valid a_g, U; flag 8)
            for j, name in enumerate(_INPUTS[:4]):
                if not abs(acc[j]) <= INPUT_RANGES[name]:
                    acc[j] = np.nan
            if not abs(a_g) <= INPUT_RANGES["a_g"]:
                a_g = np.nan
            if not abs(U) <= INPUT_RANGES["U"]:
                U = np.nan
            if not self._refused_logged:
                kind = "out-of-range" if np.isfinite(bad[1]) else "non-finite"
                self.log(f"{self.instance_name}: t={current_time:.6g} s: {kind} measurement "
                         f"or input refused: {self._guard.message(*bad)}; prediction only "
                         "(logged once per run of refusals)", Fmi2Status.warning)
                self._refused_logged = True
        else:
            self._refused_logged = False
        ukf = self._ukf
        dof = ukf.dof
        timing = self.measurement_timing
        ukf.health = 0
        if timing == "end":
            self._isolation.step(acc, a_g, U, step_size)
        elif timing == "start":
            if not self._first:          # t_0: the structure is at rest and known
                ukf.correct(acc, *self._previous_inputs)
            ukf.propagate(a_g, U, step_size)
            self._previous_inputs = (a_g, U)
        elif not self._first:            # replay; at t_0 there is nothing to do yet
            self._isolation.step(acc, a_g, U, step_size)
        self._finish(current_time, step_size, dof, bad)

    def _finish(self, current_time, step_size, dof, bad):
        """After the filter's step: outputs, health flags, the health monitor, its alarm
        outputs, and the non-finite estimate check."""
        ukf = self._ukf
        health = ukf.health
        refused = bool(health & core.HEALTH_MEASUREMENT_REFUSED)
        if refused and bad is None:
            self.log(f"{self.instance_name}: t={current_time:.6g} s: non-finite measurement "
                     "or input refused, prediction only", Fmi2Status.warning)
        self._first = False
        out = self._out
        monitor = self._monitor
        j, bits = ukf.outputs_and_health(out, monitor, dof, refused,
                                         bool(health & core.HEALTH_COVARIANCE_REPAIRED))
        isolation = self._isolation
        if isolation.settings.enabled:
            # with isolation, an inconsistency is a failed sensor (isolated, not an alarm)
            # or model error in strong motion unless beyond isolation_alarm_level
            bits = core.isolation.health_bits(bits, isolation)
            self._isolation_out[0] = isolation.ratio if isolation.active else 0.0
            if isolation.mask != self._failed_logged:
                self._failed_logged = self.failed_sensors = isolation.mask
                t_iso = current_time + step_size
                self._isolation_out[1] = t_iso
                for i in range(4):
                    self._isolation_out[2 + i] = float(isolation.mask >> i & 1)
                self.log(f"{self.instance_name}: t={t_iso:.6g} s: {isolation.describe()}; "
                         "the estimate continues without it", Fmi2Status.warning)
        self.health = health
        if health:
            self.health_steps += 1
            self.health_seen |= health
        t_end = current_time + step_size
        if bits and self._alarm_at < 0:
            self._alarm_at = t_end
            self.health_alarm_reason = bits
            self.log(f"{self.instance_name}: t={t_end:.6g} s: health alarm: "
                     f"{core.health.describe_alarm(bits)} (NIS statistic "
                     f"{monitor.statistic:.3g})", Fmi2Status.warning)
        alarm = self._alarm
        statistic = monitor.statistic
        alarm[0] = 1.0 if bits else 0.0
        alarm[1] = statistic if math.isfinite(statistic) else 0.0
        alarm[2] = self._alarm_at
        self.health_reason = bits
        if j >= 0:
            self._failed_outputs = (f"the estimate became non-finite at t={t_end:.6g} s "
                                    f"(output {j} = {out[j]!r}); restore a saved FMU state")
            out[~np.isfinite(out)] = 0.0
            raise FloatingPointError(self._failed_outputs)
