"""Controller FMU: model-reference sliding-mode control of the active mass damper
(eqs. 12-17, typos corrected; derivation in the core's ``control`` module).

A thin wrapper over ``amd_controller_physics.MRSMC``. At ``doStep(t_k, h)`` the
reference model (the TMD structure, nominal parameters, its own hysteretic
states) advances over [t_k, t_k + h] with the a_g input; then U is computed
from the estimates (the estimator's outputs at t_k + h in a Gauss-Seidel
master that steps plant, estimator, controller in that order). That U acts on
the plant over the next step: the loop's one-step delay.

At initialisation the eigenvalues of the linearised zero dynamics on S = 0 are
computed; unstable gains are refused with a message that explains why and
names the remedy, unless ``allow_unstable`` is set.
"""
import math
from pathlib import Path

import numpy as np
from pythonfmu.enums import Fmi2Status

from amd_controller_fmi import AmdSlave as Fmi2Slave
from amd_controller_fmi import CALCULATED, INPUT, OUTPUT, PARAMETER, import_core
from amd_controller_declare import (actuator_limit, declare_actuator_limits,
                                    declare_model_parameters, model_from_parameters)
from amd_controller_guard import InputGuard, check_parameters
from amd_controller_ports import (SafeMode, count_saturation, declare_limit_ports,
                                  declare_safety_ports, refuse_design)

core = import_core(Path(__file__).parent, "amd_controller_physics")

#: inputs: estimator outputs the law uses -> index in the core's state vector
_STATE_INPUTS = (
    ("est_displacement_1", 0, "m"), ("est_displacement_2", 1, "m"), ("est_displacement_3", 2, "m"), ("est_damper_stroke", 3, "m"),
    ("est_velocity_2", 5, "m/s"), ("est_velocity_3", 6, "m/s"), ("est_damper_velocity", 7, "m/s"),
    ("est_hysteretic_state_3", 10, "1"),
)
_GAINS = (
    ("C_c", "1/s", "sliding-surface coefficient C_c of S = C_c e + de/dt (eq. 12)"),
    ("a", "1", "weight a of the floor-3 error in e"),
    ("b", "1", "weight b of the damper-stroke error in e (b < 0: x_4 counted the other way)"),
    ("w1", "1", "x_d3 = w1 x_m3"),
    ("w2", "1", "x_d4 = w2 x_m4"),
    ("D", "m/s2", "switching gain D, a bound of |a_g| (eq. 14)"),
    ("sharpness", "s/m", "kappa in sat(S) = (2/pi) arctan(kappa S), the smooth sign(S)"),
    ("T_w", "s", "washout time constant of the floor-3 error: x_3 - w1 x_m3 is tracked relative "
                 "to its slowly varying equilibrium (0: none, the paper's surface)"),
    ("T_f", "s", "lag time constant of the floor-3 error in e (0: none, the paper's surface)"),
    ("q2", "1", "weight of floor 2 in the tracked displacement x_3 - w1 x_m3 + q2 (x_2 - w1 x_m2)"),
)
#: the do-no-harm governor's parameters (the core's HarmSettings field after "harm_")
_HARM = (
    ("harm_ratio_low", "1", "do no harm: harm ratio q (largest story RMS drift so far over the "
                            "passive reference's) at or below which U is left alone"),
    ("harm_ratio_high", "1", "do no harm: q at or above which U is scaled to harm_alpha_min"),
    ("harm_alpha_min", "1", "do no harm: the smallest share of U the governor leaves"),
    ("harm_time_constant", "s", "do no harm: time the scale takes to move by 1 (rate limit)"),
    ("harm_rms_floor", "m", "do no harm: reference RMS drift every story must reach before q "
                            "is used"),
)


class AmdController(Fmi2Slave):
    """MRSMC of the active mass damper with the TMD structure as reference model."""

    description = ("Model-reference sliding-mode controller (MRSMC) of the active mass damper; "
                   "reference model: the structure with the passive TMD")
    #: under amd-cosim's export library: U ... U_unlimited written in place into its output
    #: buffer, and the inputs read from its input buffer (amd_fmi.AmdSlave)
    buffer_attributes = ("_out",)
    direct_inputs = tuple(n for n, _, _ in _STATE_INPUTS) + (
        "est_k_3", "est_alpha", "a_g", "health_alarm", "safe_mode_reset", "actuator_force")
    state_attributes = ("_ctrl", "_out", "_x", "saturation", "saturated_steps", "_derived",
                        "_safe", "_valid", "safe_mode", "safe_mode_reason", "safe_mode_at",
                        "safe_mode_recoveries")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        declare_model_parameters(self, core, per_story_boucwen=False, role=" (controller model)",
                                 configuration="amd")
        default = core.GAIN_SETS["default"]
        for name, unit, text in _GAINS:
            self.port(name, PARAMETER, unit=unit, start=float(getattr(default, name)),
                      description=text)
        declare_actuator_limits(self)
        self.port("allow_unstable", PARAMETER, bool, start=False,
                  description="run even if the zero dynamics on S = 0 are unstable (experts)")
        self.port("substeps", PARAMETER, int, start=1,
                  description="RK4 sub-steps of the reference model per step")
        self.port("do_no_harm", PARAMETER, bool, start=False,
                  description="scale U down while the estimated drifts' RMS runs above the "
                              "reference (TMD) model's (the core's HarmGovernor; docs/controllers.md)")
        harm = core.HarmSettings()
        for name, unit, text in _HARM:
            self.port(name, PARAMETER, unit=unit, start=float(getattr(harm, name[5:])),
                      description=text)
        self._x = np.zeros(11)
        for name, j, unit in _STATE_INPUTS:
            self.port(name, INPUT, unit=unit, start=0.0, description=f"estimate of state {j} "
                      f"(from the estimator's {name})")
        self.port("est_k_3", INPUT, unit="N/m", start=float(core.paper_structure().k[2]),
                  description="estimate of k_3")
        self.port("est_alpha", INPUT, unit="1", start=float(core.paper_structure().alpha[0]),
                  description="estimate of alpha")
        self.port("a_g", INPUT, unit="m/s2", start=0.0, description="ground acceleration a_g")
        # the safe mode (the core's supervisor module; docs/safety.md)
        declare_safety_ports(self, core, surface=True, stroke_source="estimated ",
                             release=core.supervisor.SAFE_MODE_FOR_GAINS["default"])
        self._safe = None
        self._input_names = ([n for n, _, _ in _STATE_INPUTS]
                             + ["est_k_3", "est_alpha", "a_g", "health_alarm", "safe_mode_reset"])
        self._valid = np.zeros(len(self._input_names))
        self._guard = InputGuard(self, self._input_names)
        # the guard's ranges and where each admitted input goes in the state vector, for
        # the compiled check of the common case (core.control.admit_inputs)
        self._lo, self._hi = self._guard.bounds()
        self._dest = np.array([i for _, i, _ in _STATE_INPUTS]
                              + [-1] * (len(self._input_names) - len(_STATE_INPUTS)), dtype=np.intp)
        self._out = np.zeros(8)
        self._out[6] = 1.0
        for j, (name, unit, text) in enumerate((
                ("U", "N", "actuator force U on the damper mass (reaction on floor 3)"),
                ("sliding_surface", "m/s", "S = C_c e + de/dt (eq. 12)"),
                ("tracking_error", "m", "e = a (x_3 - w1 x_m3) + b (x_4 - w2 x_m4)"),
                ("reference_displacement_3", "m", "x_m3: floor 3 of the reference (TMD) model"),
                ("reference_stroke", "m", "x_m4: damper stroke of the reference (TMD) model"),
                ("U_unlimited", "N", "U before the force and stroke limits"),
                ("harm_scale", "1", "do no harm: the share alpha of the law's U sent (1 with "
                                    "do_no_harm off)"),
                ("harm_ratio", "1", "do no harm: q, the largest story's RMS drift so far over "
                                    "the reference model's (0 before its floor or when off)"))):
            self.port(name, OUTPUT, unit=unit, start=float(self._out[j]), description=text,
                      source=("_out", j), depends_on=())
        declare_limit_ports(self)
        self._derived = {"effective_top_mass": 0.0, "zero_dynamics_growth_rate": 0.0,
                         "zero_dynamics_min_damping_ratio": 0.0}
        self.port("zero_dynamics_min_damping_ratio", CALCULATED, unit="1", start=0.0,
                  description="smallest damping ratio of the zero-dynamics modes (a warning "
                              "is logged below 0.05)",
                  getter=lambda: self._derived["zero_dynamics_min_damping_ratio"])
        self.port("effective_top_mass", CALCULATED, unit="kg", start=0.0,
                  description="m_3 + m_a (1 - a/b): floor 3 plus damper on S = 0",
                  getter=lambda: self._derived["effective_top_mass"])
        self.port("zero_dynamics_growth_rate", CALCULATED, unit="1/s", start=0.0,
                  description="largest real part of the linearised zero-dynamics eigenvalues "
                              "(negative: stable)",
                  getter=lambda: self._derived["zero_dynamics_growth_rate"])
        self._ctrl = None

    def initialize(self):
        check_parameters(self)
        model = model_from_parameters(self, core, per_story_boucwen=False)
        gains = core.GainSet(**{name: float(getattr(self, name)) for name, _, _ in _GAINS})
        harm = (core.HarmSettings(**{name[5:]: float(getattr(self, name)) for name, _, _ in _HARM})
                if self.do_no_harm else None)
        try:
            self._ctrl = core.MRSMC(model, gains, force_limit=actuator_limit(self.force_limit),
                                    stroke_limit=actuator_limit(self.stroke_limit),
                                    allow_unstable=bool(self.allow_unstable),
                                    substeps=int(self.substeps), harm=harm)
        except (ArithmeticError, np.linalg.LinAlgError) as exc:
            raise refuse_design(self, "the zero-dynamics analysis of these gains", exc) from None
        self.saturated_steps = 0
        self._safe = SafeMode(self, core, model.damper)
        for j, name in enumerate(self._input_names):
            self._valid[j] = float(getattr(self, name))
        self._derived["effective_top_mass"] = self._ctrl.m_eff
        self._derived["zero_dynamics_growth_rate"] = float(np.max(self._ctrl.eigenvalues.real))
        self._derived["zero_dynamics_min_damping_ratio"] = min(
            m["damping_ratio"] for m in self._ctrl.modes)
        for text in self._ctrl.warnings:
            self.log(f"{self.instance_name}: {text}", Fmi2Status.warning)
        if not self._ctrl.stable:
            self.log(f"{self.instance_name}: running with unstable gains: "
                     f"{self._ctrl.instability_message()}", Fmi2Status.warning)

    def _inputs(self, t, dt):
        """The inputs, each replaced by its last valid value if refused (documented hold);
        a refusal is logged with the variable and value and, once the gap is longer than
        bridge_time, sends the loop to safe mode (amd_controller_ports.SafeMode)."""
        valid = self._valid
        bad = self._guard.bad()
        if bad is None:
            for j, name in enumerate(self._input_names):
                valid[j] = getattr(self, name)
            self._safe.inputs_valid()
            return
        guard = self._guard
        for j, (name, bound, positive) in enumerate(guard.checks):
            v = float(getattr(self, name))
            if abs(v) <= bound and not (positive is True and not v > 0) and not (
                    positive is False and v < 0):
                valid[j] = v
        self._safe.input_refused(self, t, dt, guard.message(*bad), "its last valid value is held")

    def step(self, current_time, step_size):
        valid = self._valid
        x = self._x
        inputs = self._input_array
        if inputs is not None and core.control.admit_inputs(inputs, self._lo, self._hi, valid,
                                                             x, self._dest):
            # the common case (InputGuard.bad() is None): valid and x written by the check
            self._safe.inputs_valid()
            load_cell = inputs[-1]
        else:
            if inputs is not None:     # the guard and the hold read the attributes
                self.__dict__.update(zip(self.direct_inputs, inputs.tolist()))
            self._inputs(current_time, step_size)
            for j, (name, i, _) in enumerate(_STATE_INPUTS):
                x[i] = valid[j]
            load_cell = float(self.actuator_force)
        n = len(_STATE_INPUTS)
        k_3, alpha, a_g, alarm, reset = valid[n], valid[n + 1], valid[n + 2], valid[n + 3], valid[n + 4]
        c = self._ctrl
        c.step(x, alpha, k_3, a_g, step_size)
        safe = self._safe
        S = c.sliding_surface
        U = safe.apply(current_time + step_size, step_size, c.U, c.U_unlimited, alarm, reset,
                       load_cell, stroke=x[3], stroke_rate=x[7], surface=S)
        safe.publish(self)
        out = self._out
        ref = c.ref
        out[0] = U
        out[1] = S
        out[2] = c.tracking_error
        out[3] = ref[2]
        out[4] = ref[3]
        out[5] = c.U_unlimited
        if c.harm is not None:
            out[6] = c.harm.alpha
            out[7] = c.harm.ratio
        else:
            out[6] = 1.0
        if not math.isfinite(S + out[2] + out[3] + out[4] + out[5] + out[7]):
            for j in range(1, 8):        # no non-finite output with status OK
                if not math.isfinite(out[j]):
                    out[j] = 0.0
        count_saturation(self, c.saturation)
