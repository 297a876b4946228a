"""LQG controller FMU: H2 acceleration feedback of the active mass damper.

A thin wrapper over ``amd_lqg_physics.LQGController`` (derivation in the core's
``lqg`` module). At initialisation the linear model is derived from the
controller's structural parameters and the regulator and steady-state Kalman
filter are computed with SciPy's Riccati solvers for ``design_step``; a step
of another size is refused. At ``doStep(t_k, h)`` the inputs are the four
measured absolute accelerations at t_k + h (the plant's outputs in a
Gauss-Seidel master that steps the plant first); U is computed, limited and
held by the master over the next step. The controller needs no estimator.
"""
from pathlib import Path

import numpy as np

from amd_lqg_fmi import AmdSlave as Fmi2Slave
from amd_lqg_fmi import (CALCULATED, INPUT, OUTPUT, PARAMETER, actuator_limit,
                         declare_actuator_limits, declare_model_parameters, import_core,
                         model_from_parameters)

core = import_core(Path(__file__).parent, "amd_lqg_physics")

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


class AmdLqg(Fmi2Slave):
    """LQG (H2) controller of the active mass damper fed by four accelerometers."""

    description = ("LQG (H2) controller of the active mass damper: LQR on the linearised frame "
                   "and a steady-state Kalman filter of the four measured absolute accelerations")
    state_attributes = ("_ctrl", "_y", "_out", "saturation", "saturated_steps", "_derived")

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
                      description=f"measured absolute acceleration of {what} (from the plant's {name})",
                      getter=(lambda j=j: self._y[j]),
                      setter=(lambda v, j=j: self._y.__setitem__(j, v)))
        self._out = np.zeros(6)
        for j, (name, unit, text) in enumerate((
                ("U", "N", "actuator force U on the damper mass (reaction on floor 3)"),
                ("U_unlimited", "N", "U before the force and stroke limits"),
                ("estimated_drift_1", "m", "Kalman estimate of the interstory drift of story 1"),
                ("estimated_drift_2", "m", "Kalman estimate of the interstory drift of story 2"),
                ("estimated_drift_3", "m", "Kalman estimate of the interstory drift of story 3"),
                ("estimated_damper_stroke", "m", "Kalman estimate of the damper stroke x_4"))):
            self.port(name, OUTPUT, unit=unit, start=0.0, description=text,
                      getter=(lambda j=j: self._out[j]), depends_on=())
        self.saturation = 0
        self.port("saturation", OUTPUT, int, start=0, depends_on=(),
                  description="bit flags: 1 force limit active, 2 stroke limit active")
        self.saturated_steps = 0
        self.port("saturated_steps", OUTPUT, int, start=0, depends_on=(),
                  description="number of steps so far with a force or stroke limit active")
        self.refused_measurements = 0
        self.port("refused_measurements", OUTPUT, int, start=0, depends_on=(),
                  description="steps whose measurements were not finite (no filter update)")
        self._derived = {"regulator_spectral_radius": 0.0, "estimator_spectral_radius": 0.0}
        for name, text in (("regulator_spectral_radius", "max |eig(A_d - B_d K)|"),
                           ("estimator_spectral_radius", "max |eig(A_d - L C A_d)|")):
            self.port(name, CALCULATED, unit="1", start=0.0,
                      description=f"{text} of the design (below 1: stable)",
                      getter=(lambda n=name: self._derived[n]))
        self._ctrl = None

    def initialize(self):
        model = model_from_parameters(self, core, per_story_boucwen=False)
        weights = core.LQGWeights(**{name: float(getattr(self, name)) for name, _, _ in _WEIGHTS})
        self._ctrl = core.LQGController(model, weights, float(self.design_step),
                                        force_limit=actuator_limit(self.force_limit),
                                        stroke_limit=actuator_limit(self.stroke_limit))
        d = self._ctrl.design
        self._derived["regulator_spectral_radius"] = float(np.max(np.abs(d.regulator_poles)))
        self._derived["estimator_spectral_radius"] = float(np.max(np.abs(d.estimator_poles)))
        self.saturated_steps = 0
        self.refused_measurements = 0
        self._out[:] = 0.0

    def step(self, current_time, step_size):
        c = self._ctrl
        if abs(step_size - c.h) > 1e-9 * c.h:
            raise ValueError(f"step size {step_size:g} s: the design is discretised for "
                             f"design_step = {c.h:g} s (set design_step)")
        out = self._out
        out[0] = c.step(self._y)
        out[1] = c.U_unlimited
        xf = c.x_filt
        out[2] = xf[0]
        out[3] = xf[1] - xf[0]
        out[4] = xf[2] - xf[1]
        out[5] = xf[3]
        self.saturation = int(c.saturation)
        if self.saturation:
            self.saturated_steps += 1
        self.refused_measurements = int(c.refused_measurements)
