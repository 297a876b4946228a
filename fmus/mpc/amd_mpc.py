"""MPC controller FMU: constrained model predictive control of the active mass damper.

A thin wrapper over ``amd_mpc_physics.mpc.MPCController`` (derivation in the core's
``mpc`` module): the LQG's steady-state Kalman filter of the four measured absolute
accelerations at the loop's step, and every ``control_period`` a condensed QP over
``horizon`` periods with the force limit and the stroke limit (softened by a penalised
slack) as constraints, solved by DAQP, warm-started from the previous working set, with
at most ``max_iterations`` iterations. **The law runs at 1 / control_period** (100 Hz by
default); the command is held between two solves. The QP is built at initialisation for
``design_step`` (a step of another size is refused). Outputs include the QP's status and
iterations; a failed solve (or the iteration limit) is a logged warning and the previous
plan, shifted by one period.

The safe mode, the load cell, the input guard and the bridging of a refused measurement
for ``bridge_time`` are the LQG's (docs/safety.md, ``amd_mpc_ports.SafeMode``). Needs the
``daqp`` package in the host's Python (docs/interoperability.md).
"""
import math
from pathlib import Path

import numpy as np
from pythonfmu.enums import Fmi2Status

from amd_mpc_fmi import AmdSlave as Fmi2Slave
from amd_mpc_fmi import CALCULATED, INPUT, OUTPUT, PARAMETER, import_core
from amd_mpc_declare import (actuator_limit, declare_actuator_limits, declare_model_parameters,
                             model_from_parameters)
import amd_mpc_guard
from amd_mpc_guard import InputGuard
from amd_mpc_ports import (FAILED_SENSOR_INPUTS, SafeMode, check_ruled_parameters,
                           count_saturation, declare_limit_ports,
                           declare_safety_ports, failed_mask, refuse_design)

core = import_core(Path(__file__).parent, "amd_mpc_physics")

#: s, the longest communication step a design is made for
_MAX_DESIGN_STEP = 1.0
#: what the filter does with a refused measurement (the log line of a refusal)
_GAP_ACTION = "the filter updates on the other sensors"
_MEASUREMENTS = ("measured_acceleration_1", "measured_acceleration_2", "measured_acceleration_3",
                 "measured_damper_acceleration")
#: the design's parameters: (name, unit or int, description)
_WEIGHTS = (
    ("drift_weight_1", "1", "cost weight q_1 on (y_1 / Dy_1)^2, y_1 the drift of story 1"),
    ("drift_weight_2", "1", "cost weight q_2 on (y_2 / Dy_2)^2"),
    ("drift_weight_3", "1", "cost weight q_3 on (y_3 / Dy_3)^2"),
    ("acceleration_weight", "1", "cost weight q_a on the floor accelerations (a_i / g)^2"),
    ("stroke_weight", "1", "cost weight q_s on (x_4 / Dy_3)^2"),
    ("force_weight", "1", "cost weight r on (U / W)^2, W the building's weight"),
    ("force_rate_weight", "1", "cost weight r_d on ((U_j - U_j-1) / W)^2 per control period"),
    ("ground_intensity", "m2/s3", "intensity S_g of the white process noise: a_g itself, or the "
                                  "Kanai-Tajimi filter's input (Kalman filter)"),
    ("ground_filter_frequency", "rad/s", "omega_g of the Kanai-Tajimi ground model, the "
                                         "prediction's feed-forward (0: a_g white, none)"),
    ("ground_filter_damping", "1", "zeta_g of the Kanai-Tajimi ground model"),
    ("design_stiffness_ratio", "1", "design story stiffness / pre-yield stiffness (1: pre-yield)"),
    ("noise_rms", "m/s2", "sensor-noise RMS per sample assumed by the Kalman filter"),
    ("control_period", "s", "T_s: the QP is solved every T_s and U held over it (a whole "
                            "multiple of design_step; the law's rate is 1 / T_s)"),
    ("horizon", int, "N: control periods predicted"),
    ("block", int, "control periods per decision variable (move blocking; divides horizon)"),
    ("stroke_margin", "m", "the QP's stroke bound is stroke_limit minus this"),
    ("slack_weight", "1", "penalty rho of the stroke bound's slack (soft constraint)"),
    ("force_rise_time", "s", "bound on |dU/dt| of the plan: force_limit / force_rise_time "
                             "(0: none)"),
    ("max_iterations", int, "DAQP's iteration limit per solve (beyond: the shifted plan)"),
)
_STATUS_TEXT = {-1: "infeasible", -2: "cycling", -3: "unbounded", -4: "iteration limit",
                -5: "non-convex", -6: "initial point infeasible"}


class AmdMpc(Fmi2Slave):
    """Constrained MPC of the active mass damper fed by four accelerometers."""

    description = ("constrained MPC of the active mass damper: a QP over a horizon with the force "
                   "and stroke limits as constraints, on the linearised frame and a steady-state "
                   "Kalman filter of the four measured absolute accelerations")
    buffer_attributes = ("_out",)
    #: the per-step log line of a refused input (amd_fmi.AmdSlave.input_refused)
    refusal_action = ("a measurement is left out of the filter's update, any other input held "
                      "(bridged for bridge_time, then the safe mode)")
    direct_inputs = (_MEASUREMENTS + ("health_alarm", "safe_mode_reset") + FAILED_SENSOR_INPUTS
                     + ("actuator_force",))
    state_attributes = ("_ctrl", "_y", "_out", "saturation", "saturated_steps", "_derived",
                        "_safe", "safe_mode", "safe_mode_reason", "safe_mode_at",
                        "refused_measurements", "safe_mode_recoveries", "solve_status",
                        "solve_iterations", "failed_solves", "_failed_logged")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        declare_model_parameters(self, core, per_story_boucwen=False, role=" (controller model)",
                                 configuration="amd")
        default = core.MPCWeights()
        for name, unit, text in _WEIGHTS:
            if unit is int:
                self.port(name, PARAMETER, int, start=int(getattr(default, name)),
                          description=text)
            else:
                self.port(name, PARAMETER, unit=unit, start=float(getattr(default, name)),
                          description=text)
        self.port("design_step", PARAMETER, unit="s", start=0.001,
                  description="communication step the design is discretised for (s); "
                              "doStep refuses another")
        declare_actuator_limits(self, stroke_source="a predicted ")
        self._y = np.zeros(4)
        for j, name in enumerate(_MEASUREMENTS):
            what = f"floor {j + 1}" if j < 3 else "the damper mass"
            self.port(name, INPUT, unit="m/s2", start=0.0,
                      description=f"measured absolute acceleration of {what} (from the plant's {name})")
        declare_safety_ports(self, core, surface=False, stroke_source="the filter's estimated ",
                             release=core.supervisor.SAFE_MODE_RELEASE,
                             alarms=core.supervisor.MPC_ALARMS, failed_sensors=True)
        self._out = np.zeros(7)
        for j, (name, unit, text) in enumerate((
                ("U", "N", "actuator force U on the damper mass (reaction on floor 3)"),
                ("U_unlimited", "N", "U of the plan, before the plain guards and the safe mode"),
                ("estimated_drift_1", "m", "Kalman estimate of the interstory drift of story 1"),
                ("estimated_drift_2", "m", "Kalman estimate of the interstory drift of story 2"),
                ("estimated_drift_3", "m", "Kalman estimate of the interstory drift of story 3"),
                ("estimated_damper_stroke", "m", "the damper stroke x_4 of the stroke observer "
                                                 "(the QP's initial stroke)"),
                ("stroke_slack", "m", "the slack of the QP's stroke bound at the last solve "
                                      "(0: the hard bound held in the plan)"))):
            self.port(name, OUTPUT, unit=unit, start=0.0, description=text,
                      source=("_out", j), depends_on=())
        declare_limit_ports(self)
        self.refused_measurements = 0
        self.port("refused_measurements", OUTPUT, int, start=0, depends_on=(),
                  description="steps with a refused measurement (non-finite or out of "
                              "range: the filter updates on the other sensors)")
        for name, text in (
                ("solve_status", "the QP's status at this step: 1 optimal, 0 no solve (the "
                                 "command held between two periods), < 0 DAQP's failure code "
                                 "(-4 iteration limit; the shifted plan is used)"),
                ("solve_iterations", "DAQP's iterations at this step (0 between solves)"),
                ("failed_solves", "solves so far that failed or hit the iteration limit")):
            setattr(self, name, 0)
            self.port(name, OUTPUT, int, start=0, depends_on=(), description=text)
        self._failed_logged = False
        self._inputs = _MEASUREMENTS + ("health_alarm", "safe_mode_reset") + FAILED_SENSOR_INPUTS
        self._guard = InputGuard(self, self._inputs)
        self._lo, self._hi = self._guard.bounds()
        self._valid = np.zeros(len(self._inputs))
        self._dest = np.array([0, 1, 2, 3] + [-1] * (len(self._inputs) - 4), dtype=np.intp)
        self._safe = None
        self._derived = {"control_rate": 0.0, "regulator_spectral_radius": 0.0,
                         "estimator_spectral_radius": 0.0}
        for name, unit, text in (
                ("control_rate", "1/s", "the law's rate 1 / control_period (Hz)"),
                ("regulator_spectral_radius", "1", "max |eig(A_s - B_s K)| of the unconstrained "
                                                   "MPC (the LQR of its cost at control_period)"),
                ("estimator_spectral_radius", "1", "max |eig(A_d - L C A_d)| of the Kalman "
                                                   "filter")):
            self.port(name, CALCULATED, unit=unit, start=0.0, description=text,
                      getter=(lambda n=name: self._derived[n]))
        self._ctrl = None

    def initialize(self):
        check_ruled_parameters(self, amd_mpc_guard)
        step = float(self.design_step)
        if not 0.0 < step <= _MAX_DESIGN_STEP:
            raise ValueError(f"design_step = {step!r} is outside its admissible range "
                             f"(0, {_MAX_DESIGN_STEP:g}] s")
        model = model_from_parameters(self, core, per_story_boucwen=False)
        values = {name: (int(getattr(self, name)) if unit is int else float(getattr(self, name)))
                  for name, unit, _ in _WEIGHTS}
        weights = core.MPCWeights(**values)
        try:
            self._ctrl = core.MPCController(model, weights, step,
                                            force_limit=actuator_limit(self.force_limit),
                                            stroke_limit=actuator_limit(self.stroke_limit))
        except (ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
            if isinstance(exc, core.ParameterError):
                raise
            raise refuse_design(self, "the MPC design (Riccati equations)", exc) from None
        self._safe = self._ctrl.safe = SafeMode(self, core, model.damper)
        self._failed_logged = False
        c = self._ctrl
        K, d = c.mpc.K, c.mpc
        self._derived["control_rate"] = 1.0 / d.T_s
        self._derived["regulator_spectral_radius"] = float(np.max(np.abs(
            np.linalg.eigvals(d.A_s - np.outer(d.B_s, K)))))
        self._derived["estimator_spectral_radius"] = float(np.max(np.abs(c.design.estimator_poles)))
        self.saturated_steps = self.refused_measurements = self.failed_solves = 0
        self.solve_status = self.solve_iterations = 0
        self._out[:] = 0.0

    def _log_refusal(self, t, dt, bad) -> None:
        """A refused input: bridged for bridge_time, then the safe mode; logged with its
        name once per run of refusals (amd_mpc_ports.SafeMode.input_refused)."""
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
            self._safe.inputs_valid()           # the common case: y written by the check
            c.alarm, c.reset = self._valid[4], self._valid[5]
            self._safe.sensors_failed(c, failed_mask(self._valid[6:10]), current_time)
            self._finish_step(current_time, step_size, inputs[-1])
            return
        if inputs is not None:
            self.__dict__.update(zip(self.direct_inputs, inputs.tolist()))
        y = self._y
        for j, name in enumerate(_MEASUREMENTS):
            y[j] = getattr(self, name)
        alarm, reset = float(self.health_alarm), float(self.safe_mode_reset)
        self._safe.take_failed_flags(self, c, current_time)
        failed = self._safe.failed_readings(_MEASUREMENTS)
        bad = self._guard.bad_except(*failed) if failed else self._guard.bad()
        if bad is None:
            self._safe.inputs_valid()
            c.alarm, c.reset = alarm, reset
        else:
            self._log_refusal(current_time, step_size, bad)
            for j, (_, bound, _) in enumerate(self._guard.checks[:4]):
                if not abs(y[j]) <= bound:
                    y[j] = math.nan          # the core's refusal: not in the update, counted
            c.alarm = alarm if 0.0 <= alarm <= 1.0 else c.alarm
            c.reset = reset if 0.0 <= reset <= 1.0 else c.reset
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
        out[2], out[3], out[4] = xf[0], xf[1] - xf[0], xf[2] - xf[1]
        out[5], out[6] = c.stroke, c.slack
        if not math.isfinite(out[2] + out[3] + out[4] + out[5] + out[6]):
            out[2:][~np.isfinite(out[2:])] = 0.0     # no non-finite output with status OK
        count_saturation(self, c.saturation)
        self.refused_measurements = int(c.refused_measurements)
        self.solve_status, self.solve_iterations = c.solve_status, c.solve_iterations
        if c.failed_solves != self.failed_solves:
            self.failed_solves = int(c.failed_solves)
            if not self._failed_logged:
                self.log(f"{self.instance_name}: t={current_time + step_size:.6g} s: the QP "
                         f"failed (DAQP status {c.solve_status}: "
                         f"{_STATUS_TEXT.get(c.solve_status, 'unknown')}, "
                         f"{c.solve_iterations} iterations); the previous plan, shifted by one "
                         "period, is used (logged once per run of failures)", Fmi2Status.warning)
                self._failed_logged = True
        elif c.solve_status == core.mpc.STATUS_OPTIMAL:
            self._failed_logged = False
