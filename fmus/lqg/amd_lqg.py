"""LQG controller FMU: H2 acceleration feedback of the active mass damper.

A thin wrapper over ``amd_lqg_physics.LQGController`` (derivation in the core's
``lqg`` module). At initialisation the linear model is derived from the
controller's structural parameters and the regulator and steady-state Kalman
filter are computed with SciPy's Riccati solvers for ``design_step``; a step
of another size is refused. At ``doStep(t_k, h)`` the inputs are the four
measured absolute accelerations at t_k + h (the plant's outputs in a
Gauss-Seidel master that steps the plant first); U is computed, limited and
held by the master over the next step.

The safe mode is the MRSMC's (docs/safety.md, ``amd_lqg_ports.SafeMode``): the
estimator's ``health_alarm`` (the UKF watches the same four accelerometers),
the actuator's load cell ``actuator_force``, the command, the force and the
filter's stroke x_4 are checked; on a fault U ramps to 0 (by default fast and
without a brake: docs/safety.md) and stays 0 until ``safe_mode_reset`` (or, with
``recovery_time`` > 0, until every check has been clean that long). The Kalman
filter predicts with the force actually sent. Refused inputs (non-finite or
beyond their range) are logged with their name; a refused measurement is
left out of the filter's update, which then uses the other sensors (the core's
gap update, ``refused_measurements``), a refused health_alarm or reset holds its
last valid value, and the law runs on: only a gap longer than ``bridge_time``
(``amd_lqg_ports.SafeMode.input_refused``) sends the loop to its safe mode.
"""
import math
from pathlib import Path

import numpy as np
from pythonfmu.enums import Fmi2Status

from amd_lqg_fmi import AmdSlave as Fmi2Slave
from amd_lqg_fmi import CALCULATED, INPUT, OUTPUT, PARAMETER, import_core
from amd_lqg_declare import (actuator_limit, declare_actuator_limits, declare_model_parameters,
                             model_from_parameters)
import amd_lqg_guard
from amd_lqg_guard import InputGuard
from amd_lqg_ports import (FAILED_SENSOR_INPUTS, SafeMode, check_ruled_parameters,
                           count_saturation, declare_limit_ports,
                           declare_safety_ports, failed_mask, refuse_design)

core = import_core(Path(__file__).parent, "amd_lqg_physics")

#: s, the longest communication step a design is made for (its own refusal; 1 Hz control
#: of a building with a 0.5 s first period is already meaningless)
_MAX_DESIGN_STEP = 1.0
#: what the filter does with a refused measurement (the log line of a refusal)
_GAP_ACTION = "the filter updates on the other sensors"
_MEASUREMENTS = ("measured_acceleration_1", "measured_acceleration_2", "measured_acceleration_3",
                 "measured_damper_acceleration")
_WEIGHTS = (
    ("drift_weight_1", "1", "regulator weight q_1 on (y_1 / Dy_1)^2, y_1 the drift of story 1"),
    ("drift_weight_2", "1", "regulator weight q_2 on (y_2 / Dy_2)^2"),
    ("drift_weight_3", "1", "regulator weight q_3 on (y_3 / Dy_3)^2"),
    ("velocity_weight", "1", "regulator weight q_v on (dy_i / (omega_1 Dy_i))^2"),
    ("stroke_weight", "1", "regulator weight q_s on (x_4 / Dy_3)^2 (U weighted as (U / weight)^2)"),
    ("ground_intensity", "m2/s3", "intensity S_g of the white process noise: a_g itself, or the "
                                  "Kanai-Tajimi filter's input (Kalman filter)"),
    ("ground_filter_frequency", "rad/s", "omega_g of the Kanai-Tajimi ground filter of the design "
                                         "(0: a_g white)"),
    ("ground_filter_damping", "1", "zeta_g of the Kanai-Tajimi ground filter of the design"),
    ("design_stiffness_ratio", "1", "design story stiffness / pre-yield stiffness (1: pre-yield)"),
    ("stroke_brake", "1", "braking stroke guard at this fraction of the force limit (0: off)"),
    ("acceleration_weight", "1", "regulator weight q_a on the floor accelerations (a_i / g)^2"),
    ("noise_rms", "m/s2", "sensor-noise RMS per sample assumed by the Kalman filter"),
)


class SupervisedLQG(core.LQGController):
    """The LQG with the safe mode between its limits and the actuator: the filter predicts
    with (and the measurement model feeds through) the force actually sent."""

    safe = None                   # SafeMode, set by the FMU
    # the step's context, set by the FMU before step(): its end, length, the health alarm
    # and the reset input (their last valid values), the load cell's reading
    t_end, dt, alarm, reset, load_cell = 0.0, 0.0, 0.0, 0.0, 0.0

    def command(self, U_unlimited):
        U = super().command(U_unlimited)
        xf = self.x_filt
        U = self.safe.apply(self.t_end, self.dt, U, U_unlimited, self.alarm, self.reset,
                            self.load_cell, stroke=xf[3], stroke_rate=xf[7])
        self.U = U
        return U


class AmdLqg(Fmi2Slave):
    """LQG (H2) controller of the active mass damper fed by four accelerometers."""

    description = ("LQG (H2) controller of the active mass damper: LQR on the linearised frame "
                   "and a steady-state Kalman filter of the four measured absolute accelerations")
    #: under amd-cosim's export library: the outputs written in place into its output
    #: buffer, the inputs read from its input buffer (amd_fmi.AmdSlave)
    buffer_attributes = ("_out",)
    #: the per-step log line of a refused input (amd_fmi.AmdSlave.input_refused)
    refusal_action = ("a measurement is left out of the filter's update, any other input held "
                      "(bridged for bridge_time, then the safe mode)")
    direct_inputs = (_MEASUREMENTS + ("health_alarm", "safe_mode_reset") + FAILED_SENSOR_INPUTS
                     + ("actuator_force",))
    state_attributes = ("_ctrl", "_y", "_out", "saturation", "saturated_steps", "_derived",
                        "_safe", "safe_mode", "safe_mode_reason", "safe_mode_at",
                        "refused_measurements", "safe_mode_recoveries")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        declare_model_parameters(self, core, per_story_boucwen=False, role=" (controller model)",
                                 configuration="amd")
        default = core.LQGWeights()
        for name, unit, text in _WEIGHTS:
            self.port(name, PARAMETER, unit=unit, start=float(getattr(default, name)),
                      description=text)
        self.port("design_step", PARAMETER, unit="s", start=0.001,
                  description="communication step the design is discretised for (s); "
                              "doStep refuses another")
        declare_actuator_limits(self, stroke_source="an estimated ")
        self._y = np.zeros(4)
        for j, name in enumerate(_MEASUREMENTS):
            what = f"floor {j + 1}" if j < 3 else "the damper mass"
            self.port(name, INPUT, unit="m/s2", start=0.0,
                      description=f"measured absolute acceleration of {what} (from the plant's {name})")
        declare_safety_ports(self, core, surface=False, stroke_source="the filter's estimated ",
                             release=core.supervisor.SAFE_MODE_RELEASE,
                             alarms=core.supervisor.LQG_ALARMS, failed_sensors=True)
        self._out = np.zeros(6)
        for j, (name, unit, text) in enumerate((
                ("U", "N", "actuator force U on the damper mass (reaction on floor 3)"),
                ("U_unlimited", "N", "U before the force and stroke limits"),
                ("estimated_drift_1", "m", "Kalman estimate of the interstory drift of story 1"),
                ("estimated_drift_2", "m", "Kalman estimate of the interstory drift of story 2"),
                ("estimated_drift_3", "m", "Kalman estimate of the interstory drift of story 3"),
                ("estimated_damper_stroke", "m", "Kalman estimate of the damper stroke x_4"))):
            self.port(name, OUTPUT, unit=unit, start=0.0, description=text,
                      source=("_out", j), depends_on=())
        declare_limit_ports(self)
        self.refused_measurements = 0
        self.port("refused_measurements", OUTPUT, int, start=0, depends_on=(),
                  description="steps with a refused measurement (non-finite or out of "
                              "range: the filter updates on the other sensors)")
        self._inputs = _MEASUREMENTS + ("health_alarm", "safe_mode_reset") + FAILED_SENSOR_INPUTS
        self._guard = InputGuard(self, self._inputs)
        # for the compiled check of the common case (core.control.admit_inputs): the guard's
        # ranges, the admitted values, where the measurements go (y)
        self._lo, self._hi = self._guard.bounds()
        self._valid = np.zeros(len(self._inputs))
        self._dest = np.array([0, 1, 2, 3] + [-1] * (len(self._inputs) - 4), dtype=np.intp)
        self._safe = None
        self._derived = {"regulator_spectral_radius": 0.0, "estimator_spectral_radius": 0.0}
        for name, text in (("regulator_spectral_radius", "max |eig(A_d - B_d K)|"),
                           ("estimator_spectral_radius", "max |eig(A_d - L C A_d)|")):
            self.port(name, CALCULATED, unit="1", start=0.0,
                      description=f"{text} of the design (below 1: stable)",
                      getter=(lambda n=name: self._derived[n]))
        self._ctrl = None

    def initialize(self):
        check_ruled_parameters(self, amd_lqg_guard)
        step = float(self.design_step)
        if not 0.0 < step <= _MAX_DESIGN_STEP:
            raise ValueError(f"design_step = {step!r} is outside its admissible range "
                             f"(0, {_MAX_DESIGN_STEP:g}] s")
        model = model_from_parameters(self, core, per_story_boucwen=False)
        weights = core.LQGWeights(**{name: float(getattr(self, name)) for name, _, _ in _WEIGHTS})
        try:
            self._ctrl = SupervisedLQG(model, weights, step,
                                       force_limit=actuator_limit(self.force_limit),
                                       stroke_limit=actuator_limit(self.stroke_limit))
        except (ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
            if isinstance(exc, core.ParameterError):
                raise
            raise refuse_design(self, "the LQG design (Riccati equations)", exc) from None
        self._safe = self._ctrl.safe = SafeMode(self, core, model.damper)
        d = self._ctrl.design
        self._derived["regulator_spectral_radius"] = float(np.max(np.abs(d.regulator_poles)))
        self._derived["estimator_spectral_radius"] = float(np.max(np.abs(d.estimator_poles)))
        self.saturated_steps = 0
        self.refused_measurements = 0
        self._out[:] = 0.0

    def _refused(self, t, dt, bad) -> None:
        """A refused input: bridged for bridge_time, then the safe mode; logged with its
        name once per run of refusals (amd_lqg_ports.SafeMode.input_refused)."""
        self._safe.input_refused(self, t, dt, self._guard.message(*bad),
                                 _GAP_ACTION if bad[0] in _MEASUREMENTS else "its last valid "
                                 "value is held")

    def step(self, current_time, step_size):
        c = self._ctrl
        if abs(step_size - c.h) > 1e-9 * c.h:
            raise ValueError(f"step size {step_size:g} s: the design is discretised for "
                             f"design_step = {c.h:g} s (set design_step)")
        inputs = self._input_array
        if inputs is not None and core.control.admit_inputs(inputs, self._lo, self._hi,
                                                             self._valid, self._y, self._dest):
            # the common case (InputGuard.bad() is None): y written by the check
            self._safe.inputs_valid()
            valid = self._valid
            c.alarm, c.reset = valid[4], valid[5]
            self._safe.sensors_failed(c, failed_mask(valid[6:10]), current_time)
            self._finish_step(current_time, step_size, inputs[-1])
            return
        if inputs is not None:         # the guard and the hold read the attributes
            self.__dict__.update(zip(self.direct_inputs, inputs.tolist()))
        y = self._y
        y[0] = self.measured_acceleration_1
        y[1] = self.measured_acceleration_2
        y[2] = self.measured_acceleration_3
        y[3] = self.measured_damper_acceleration
        alarm, reset = float(self.health_alarm), float(self.safe_mode_reset)
        self._safe.take_failed_flags(self, c, current_time)
        failed = self._safe.failed_readings(_MEASUREMENTS)
        bad = self._guard.bad_except(*failed) if failed else self._guard.bad()
        if bad is not None:
            self._refused(current_time, step_size, bad)
            for j, (name, bound, _) in enumerate(self._guard.checks[:4]):
                if not abs(y[j]) <= bound:
                    y[j] = math.nan          # the core's refusal: not in the update, counted
            if 0.0 <= alarm <= 1.0:
                c.alarm = alarm
            if 0.0 <= reset <= 1.0:
                c.reset = reset
        else:
            self._safe.inputs_valid()
            c.alarm, c.reset = alarm, reset
        self._finish_step(current_time, step_size, float(self.actuator_force))

    def _finish_step(self, current_time, step_size, load_cell):
        """The law and the safe mode on the checked inputs; the outputs."""
        c = self._ctrl
        c.t_end, c.dt, c.load_cell = current_time + step_size, step_size, load_cell
        out = self._out
        out[0] = c.step(self._y)
        self._safe.publish(self)
        out[1] = c.U_unlimited if math.isfinite(c.U_unlimited) else 0.0
        xf = c.x_filt
        out[2] = xf[0]
        out[3] = xf[1] - xf[0]
        out[4] = xf[2] - xf[1]
        out[5] = xf[3]
        if not math.isfinite(out[2] + out[3] + out[4] + out[5]):
            for j in range(2, 6):        # no non-finite output with status OK
                if not math.isfinite(out[j]):
                    out[j] = 0.0
        count_saturation(self, c.saturation)
        self.refused_measurements = int(c.refused_measurements)
