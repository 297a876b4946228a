"""Plant FMU: the 3-story Bouc-Wen shear frame with a mass damper on floor 3.

A thin wrapper: every port maps onto the physics core (a private copy,
``amd_plant_physics``, packed into this FMU by ``amd-cosim build``).

Inputs ``a_g`` (m/s2) and ``U`` (N) are held over each communication step.
Outputs are the values at the end of a step computed with the inputs that
acted during it, so none depends directly on an input (ModelStructure says
so, and a master sees no algebraic loop through the plant).

Injected faults (parameters ``sensor1..4_*``, ``loadcell_*`` and
``actuator_*``, off by default; the core's ``faults`` module) act on the
measured accelerations, on the load cell's reading ``actuator_force`` (never
on the force acting on the structure, the output ``applied_force``, which
equals ``actuator_force`` bit for bit while no load-cell fault acts) and on U
before it reaches the structure. A non-finite or out-of-range input
(|a_g| > 100 m/s2, |U| > 1e9 N) refuses the step with fmi2Discard and a log
line naming it; the state is unchanged and the next step with valid inputs
proceeds. The one non-finite output by design is an injected dropout
(``sensorN_dropout``, ``loadcell_dropout``: the reading is NaN, logged as a
warning when it starts).
A state that became non-finite is a latched failure (restore a
saved FMU state to continue).
"""
from pathlib import Path

from pythonfmu.enums import Fmi2Status

from amd_plant_fmi import AmdSlave as Fmi2Slave
from amd_plant_fmi import CALCULATED, INPUT, OUTPUT, PARAMETER, import_core
from amd_plant_declare import declare_model_parameters, model_from_parameters
from amd_plant_guard import INPUT_RANGES, InputGuard, InputRefused, check_parameters

core = import_core(Path(__file__).parent, "amd_plant_physics")

#: response vector of the core -> (port name, unit, description)
_RESPONSE_PORTS = {
    "displacement": [
        ("displacement_1", "m", "x_1: floor 1 displacement relative to the ground"),
        ("displacement_2", "m", "x_2: floor 2 displacement relative to the ground"),
        ("displacement_3", "m", "x_3: floor 3 displacement relative to the ground"),
        ("damper_stroke", "m", "x_4: damper displacement relative to floor 3"),
    ],
    "velocity": [
        ("velocity_1", "m/s", "dx_1/dt: floor 1 velocity relative to the ground"),
        ("velocity_2", "m/s", "dx_2/dt: floor 2 velocity relative to the ground"),
        ("velocity_3", "m/s", "dx_3/dt: floor 3 velocity relative to the ground"),
        ("damper_velocity", "m/s", "dx_4/dt: damper velocity relative to floor 3"),
    ],
    "abs_acceleration": [
        ("abs_acceleration_1", "m/s2", "absolute acceleration of floor 1 (true)"),
        ("abs_acceleration_2", "m/s2", "absolute acceleration of floor 2 (true)"),
        ("abs_acceleration_3", "m/s2", "absolute acceleration of floor 3 (true)"),
        ("damper_abs_acceleration", "m/s2", "absolute acceleration of the damper mass (true)"),
    ],
    "measured_acceleration": [
        ("measured_acceleration_1", "m/s2", "floor 1 absolute acceleration plus sensor noise"),
        ("measured_acceleration_2", "m/s2", "floor 2 absolute acceleration plus sensor noise"),
        ("measured_acceleration_3", "m/s2", "floor 3 absolute acceleration plus sensor noise"),
        ("measured_damper_acceleration", "m/s2",
         "damper-mass absolute acceleration plus sensor noise"),
    ],
    "interstory_drift": [
        (f"interstory_drift_{i}", "m", f"y_{i}: interstory drift of story {i}") for i in (1, 2, 3)
    ],
    "hysteretic_state": [
        (f"hysteretic_state_{i}", "1", f"z_{i}: Bouc-Wen hysteretic state of story {i} (eq. 6b)")
        for i in (1, 2, 3)
    ],
    "story_force": [
        (f"story_force_{i}", "N",
         f"F_{i} = c dy + alpha k y + (1-alpha) k Dy z: restoring force of story {i}")
        for i in (1, 2, 3)
    ],
    "energy": [
        ("energy_input", "J", "ground-motion input energy -int a_g sum m_j v_j dt"),
        ("energy_actuator", "J", "work of the actuator int U dx_4 dt"),
        ("energy_kinetic", "J", "kinetic energy relative to the ground"),
        ("energy_elastic", "J", "energy stored in the linear springs (alpha k, k_a)"),
        ("energy_viscous", "J", "energy dissipated by the dashpots (c_i, c_a)"),
        ("energy_hysteretic", "J", "work of the hysteretic story forces (1-alpha) k Dy z"),
        ("energy_endstop", "J", "work absorbed by the damper's end-stops int -f_stop dx_4 dt"),
    ],
    "actuator": [
        ("actuator_force", "N", "the load cell: U applied to the damper (after the actuator's "
                                "delay, lag and force limit), as read with the loadcell_* faults"),
        ("endstop_force", "N", "f_stop: force of the end-stops on the damper mass (impact force)"),
    ],
}

#: the physical actuator and the end-stops: port -> (unit, start, description)
_ACTUATOR_PARAMETERS = (
    ("stroke_max", "m", 0.0, "end-stops at |x_4| = stroke_max (0: no end-stops)"),
    ("k_stop", "N/m", 5e8, "stiffness of the end-stops beyond stroke_max"),
    ("c_stop", "N.s/m", 3e6, "damping of the end-stops beyond stroke_max (they never pull)"),
    ("actuator_force_limit", "N", 0.0, "the actuator delivers |U| <= actuator_force_limit "
                                       "(0: unlimited)"),
    ("actuator_lag", "s", 0.0, "first-order lag time constant of the actuator (0: none)"),
    ("actuator_delay", "s", 0.0, "pure time delay of the actuator, a whole number of "
                                 "communication steps (0: none)"),
)


_MEASURED = core.RESPONSE["measured_acceleration"]
_LOAD_CELL = core.RESPONSE["actuator"].start          # actuator_force: the load cell's reading
# the guard's ranges of the inputs (amd_guard; neither has a sign rule)
_AG_RANGE, _U_RANGE = INPUT_RANGES["a_g"], INPUT_RANGES["U"]


class AmdPlant(Fmi2Slave):
    """3-story Bouc-Wen shear frame with a tuned/active mass damper on floor 3."""

    description = ("3-story Bouc-Wen shear frame with a mass damper on floor 3 "
                   "(none, locked, tmd or amd), driven by a_g and the actuator force U")
    direct_inputs = ("a_g", "U")       # amd_fmi: read from the input buffer in step
    state_attributes = ("_sim", "_response", "_derived", "_faults", "_U_applied",
                        "_applied_force", "faults_active", "faults_acted")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        declare_model_parameters(self, core, per_story_boucwen=True)
        self.port("substeps", PARAMETER, int, start=1,
                  description="RK4 sub-steps per communication step")
        self.port("noise_rms", PARAMETER, unit="m/s2", start=0.0,
                  description="RMS of the Gaussian noise added to measured accelerations")
        self.port("noise_seed", PARAMETER, int, start=0,
                  description="seed of the sensor-noise generator")
        for name, unit, start, text in _ACTUATOR_PARAMETERS:
            self.port(name, PARAMETER, unit=unit, start=start, description=text)
        self.port("a_g", INPUT, unit="m/s2", start=0.0,
                  description="ground acceleration a_g")
        self.port("U", INPUT, unit="N", start=0.0,
                  description="actuator force U on the damper mass (reaction on floor 3); "
                              "used only when configuration = amd")

        # fault injection (off by default; docs/safety.md, the core's faults module)
        for prefix, fields, what in (
                [(f"sensor{i}", core.faults.SENSOR_FIELDS,
                  f"accelerometer {i} ({core.faults.SENSOR_LABELS[i - 1]})") for i in (1, 2, 3, 4)]
                + [("actuator", core.faults.ACTUATOR_FIELDS, "actuator"),
                   ("loadcell", core.faults.LOADCELL_FIELDS, "load cell (actuator_force)")]):
            for name, kind, unit, neutral, text in fields:
                self.port(f"{prefix}_{name}", PARAMETER, kind, unit=unit, start=neutral,
                          description=f"fault injection, {what}: {text}")
        self._U_applied = 0.0
        self.port("U_applied", OUTPUT, unit="N", start=0.0, depends_on=(),
                  getter=lambda: self._U_applied,
                  description="actuator force that acted over the last step (U after the "
                              "injected actuator faults)")
        self._applied_force = 0.0
        self.port("applied_force", OUTPUT, unit="N", start=0.0, depends_on=(),
                  getter=lambda: self._applied_force,
                  description="force the actuator applied to the damper and floor 3 (the "
                              "truth; actuator_force is the load cell's reading)")
        self.faults_active = 0
        self.port("faults_active", OUTPUT, int, start=0, depends_on=(),
                  description="injected faults acting at the last step: bits 1, 2, 4, 8 "
                              "sensors 1-4, 16 actuator, 32 load cell")
        self.faults_acted = 0
        self.port("faults_acted", OUTPUT, int, start=0, depends_on=(),
                  description="bitwise OR of faults_active over the run")
        self._faults = None
        self._guard = InputGuard(self, ("a_g", "U"))

        self._sim = None
        self._response = core.PlantSimulator(core.PlantModel.build()).response.copy()
        for group, ports in _RESPONSE_PORTS.items():
            sl = core.RESPONSE[group]
            for offset, (name, unit, text) in enumerate(ports):
                j = sl.start + offset
                self.port(name, OUTPUT, unit=unit, start=0.0, description=text,
                          source=("_response", j), depends_on=())

        self._derived = {"omega_1": 0.0, "omega_2": 0.0, "omega_3": 0.0,
                         "m_a": 0.0, "k_a": 0.0, "c_a": 0.0}
        for i in (1, 2, 3):
            self.port(f"omega_{i}", CALCULATED, unit="rad/s", start=0.0,
                      description=f"natural circular frequency {i} of the bare frame "
                                  "at initial stiffness",
                      getter=(lambda n=f"omega_{i}": self._derived[n]))
        for name, unit, text in (("m_a", "kg", "damper mass mu (m_1+m_2+m_3)"),
                                 ("k_a", "N/m", "damper stiffness (eq. 4 or manual)"),
                                 ("c_a", "N.s/m", "damper damping (eq. 4 or manual)")):
            self.port(name, CALCULATED, unit=unit, start=0.0, description=text,
                      getter=(lambda n=name: self._derived[n]))

    def _fault_model(self):
        f = core.faults
        sensors = [f.SensorFault(**{name: getattr(self, f"sensor{i}_{name}")
                                    for name, *_ in f.SENSOR_FIELDS}) for i in (1, 2, 3, 4)]
        actuator = f.ActuatorFault(**{name: getattr(self, f"actuator_{name}")
                                      for name, *_ in f.ACTUATOR_FIELDS})
        loadcell = f.LoadCellFault(**{name: getattr(self, f"loadcell_{name}")
                                      for name, *_ in f.LOADCELL_FIELDS})
        return f.FaultInjector(sensors, actuator, seed=int(self.noise_seed), loadcell=loadcell)

    def initialize(self):
        check_parameters(self)
        self._faults = self._fault_model()
        self.faults_active = self.faults_acted = 0
        self._U_applied = 0.0
        self._applied_force = 0.0
        model = model_from_parameters(self, core, per_story_boucwen=True)
        model = model._replace(damper=core.DamperParameters(
            model.damper.m_a, model.damper.k_a, model.damper.c_a, float(self.stroke_max),
            float(self.k_stop), float(self.c_stop)).validate())
        limit = float(self.actuator_force_limit)
        actuator = core.Actuator(force_limit=limit if limit != 0 else float("inf"),
                                 lag=float(self.actuator_lag), delay=float(self.actuator_delay))
        self._sim = core.PlantSimulator(model, substeps=int(self.substeps),
                                        noise_rms=float(self.noise_rms),
                                        noise_seed=int(self.noise_seed), actuator=actuator)
        self._response = self._sim.response
        omega, _ = core.natural_frequencies(model.structure)
        for i in range(3):
            self._derived[f"omega_{i + 1}"] = float(omega[i])
        self._derived.update(m_a=model.damper.m_a, k_a=model.damper.k_a, c_a=model.damper.c_a)

    def step(self, current_time, step_size):
        view = self._input_view
        if view is not None:
            a_g, U = view
        else:
            a_g, U = float(self.a_g), float(self.U)
        if not (abs(a_g) <= _AG_RANGE and abs(U) <= _U_RANGE):   # InputGuard's test
            if view is not None:
                self.a_g, self.U = a_g, U
            bad = self._guard.bad()
            if bad is not None:                 # refused before anything changes
                raise InputRefused(self._guard.message(*bad))
        faults = self._faults
        if faults.enabled:
            U = faults.actuate(current_time, U, step_size)
        self._sim.step(a_g, U, step_size)
        self._U_applied = U if self._sim.config == 3 else 0.0
        # the force that acted (after the actuator model), read before the load cell's
        # faults: the same float as actuator_force whenever no load-cell fault acts
        self._applied_force = float(self._response[_LOAD_CELL])
        if faults.enabled:
            t_end = current_time + step_size
            response = self._response
            faults.corrupt_measurements(t_end, response[_MEASURED], step_size)
            response[_LOAD_CELL] = faults.corrupt_load_cell(t_end, response[_LOAD_CELL],
                                                            step_size)
            new = faults.active & ~self.faults_acted
            if new:
                dropout = (any(getattr(self, f"sensor{i + 1}_dropout") and new & (1 << i)
                               for i in range(4))
                           or (self.loadcell_dropout and new & core.faults.LOADCELL_BIT))
                self.log(f"{self.instance_name}: t={t_end:.6g} s: injected "
                         f"fault acting on {', '.join(core.faults.describe_flags(new))}"
                         + (" (dropout: the reading is NaN by design)" if dropout else ""),
                         Fmi2Status.warning)
            self.faults_active = faults.active
            self.faults_acted = faults.acted
