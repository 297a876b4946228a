"""Ports and safe mode shared by the controller FMUs (the MRSMC and the LQG).

``amd-cosim build`` copies this file into each FMU as ``<module>_ports.py``
(beside ``<module>_fmi.py``). One place for what every controller FMU of
amd-cosim declares besides its law (docs/safety.md):

* :func:`declare_limit_ports`: ``saturation`` and ``saturated_steps``;
* :func:`declare_safety_ports`: the safe mode's inputs (``health_alarm``,
  ``safe_mode_reset``, ``actuator_force`` -- the actuator's load cell, the
  plant's output of that name), its parameters (ramp, brake, alarms, the
  actuator model of the load-cell check) and outputs (``safe_mode``,
  ``safe_mode_reason``, ``safe_mode_at``);
* :class:`SafeMode`: built at initialisation from those parameters, it runs
  the physics core's :class:`SafetySupervisor` and :class:`ActuatorMonitor`
  each step and logs the switch with its reason. No allocation per step
  (a log line only when something happens).
"""
from __future__ import annotations

import math

#: pythonfmu's causalities as amd_fmi names them (AmdSlave.port)
_PARAMETER, _INPUT, _OUTPUT = "parameter", "input", "output"


def declare_limit_ports(slave) -> None:
    """``saturation`` (bit flags of the step) and ``saturated_steps`` (count)."""
    slave.saturation = 0
    slave.port("saturation", _OUTPUT, int, start=0, depends_on=(),
               description="bit flags: 1 force limit active, 2 stroke limit active")
    slave.saturated_steps = 0
    slave.port("saturated_steps", _OUTPUT, int, start=0, depends_on=(),
               description="number of steps so far with a force or stroke limit active")


def count_saturation(slave, bits) -> None:
    slave.saturation = int(bits)
    if slave.saturation:
        slave.saturated_steps += 1


def declare_safety_ports(slave, core, surface: bool, stroke_source: str, release: dict,
                         alarms: dict | None = None) -> None:
    """The safe mode's ports; ``surface``: the law has a sliding surface (its alarm);
    ``stroke_source``: where the x_4 the stroke alarm watches comes from; ``release``: the
    default ``ramp_time`` and ``safe_damping_ratio`` (the core's SAFE_MODE_* tables);
    ``alarms``: the default thresholds (the core's PAPER_AMD_ALARMS unless given)."""
    slave.port("health_alarm", _INPUT, unit="1", start=0.0,
               description="the estimator's health_alarm: above 0.5 the controller goes to "
                           "its safe mode")
    slave.port("safe_mode_reset", _INPUT, unit="1", start=0.0,
               description="above 0.5: leave the (latched) safe mode and resume control")
    slave.port("actuator_force", _INPUT, unit="N", start=0.0,
               description="the actuator's load cell: the force applied over the last step "
                           "(the plant's actuator_force), checked against the command")
    sv = core.SupervisorSettings()
    alarms = core.supervisor.PAPER_AMD_ALARMS if alarms is None else alarms
    rows = [("ramp_time", "s", release["ramp_time"],
             "in the safe mode U = f (U_switch - c_s dx_4/dt), f falling linearly from 1 to 0 "
             "over this time; then U = 0 (the passive TMD)"),
            ("safe_damping_ratio", "1", release["safe_damping_ratio"],
             "c_s = 2 safe_damping_ratio sqrt(k_a m_a): the brake on the damper during the ramp"),
            ("hold_time", "s", sv.hold_time, "time a force, stroke, surface or load-cell alarm "
                                             "must persist before the safe mode"),
            ("force_alarm", "N", _port_value(alarms["force_alarm"]),
             "|U| (before limits) beyond this for hold_time: safe mode (0: off)"),
            ("stroke_alarm", "m", _port_value(alarms["stroke_alarm"]),
             f"|{stroke_source}x_4| beyond this for hold_time: safe mode (0: off)")]
    if surface:
        rows.append(("surface_alarm", "m/s", _port_value(alarms["surface_alarm"]),
                     "|S| beyond this for hold_time: safe mode (a growing sliding surface; "
                     "0: off)"))
    rows += [("actuator_delay", "s", 0.0, "the actuator's pure delay assumed by the load-cell "
                                          "check (the plant's actuator_delay)"),
             ("actuator_lag", "s", 0.0, "the actuator's lag time constant assumed by the "
                                        "load-cell check (the plant's actuator_lag)"),
             ("actuator_force_limit", "N", 0.0, "the actuator's force limit assumed by the "
                                                "load-cell check (the plant's; 0: unlimited)")]
    for name, unit, value, text in rows:
        slave.port(name, _PARAMETER, unit=unit, start=float(value), description=text)
    slave.port("supervise", _PARAMETER, bool, start=True,
               description="false: no safe mode, U is the law's within force_limit (to "
                           "watch an unstable law diverge; experts)")
    slave.port("use_health", _PARAMETER, bool, start=True,
               description="act on the health_alarm input (false: the supervisor's own "
                           "checks only)")
    slave.safe_mode = 0
    slave.port("safe_mode", _OUTPUT, int, start=0, depends_on=(),
               description="0 active control, 1 ramping U to 0, 2 safe mode (U = 0, the "
                           "passive TMD); latched until safe_mode_reset")
    slave.safe_mode_reason = 0
    slave.port("safe_mode_reason", _OUTPUT, int, start=0, depends_on=(),
               description="why the safe mode was entered: bits 1 estimator health alarm, "
                           "2 refused input, 4 non-finite command, 8 force, 16 stroke, "
                           "32 sliding surface, 64 actuator (load cell)")
    slave.safe_mode_at = -1.0
    slave.port("safe_mode_at", _OUTPUT, unit="s", start=-1.0, depends_on=(),
               description="time the safe mode was entered (-1: not entered)")


def check_ruled_parameters(slave, guard) -> None:
    """``guard.check_parameters`` for the parameters that have a rule in its table; the
    others (the LQG's design weights and step) are checked by the physics core, also with a
    message naming them."""
    from pythonfmu.enums import Fmi2Causality
    for v in slave.vars.values():
        rule = guard.rule_for(v.name) if v.causality == Fmi2Causality.parameter else None
        if rule is not None:
            message = guard.check_value(v.name, v.getter(), rule)
            if message:
                raise ValueError(message)


def refuse_design(slave, what: str, exc: Exception) -> ValueError:
    """The refusal of a design that failed numerically (SciPy's LinAlgError, an overflow, ...)
    for admissible parameters: it names every parameter set away from its start value."""
    from pythonfmu.enums import Fmi2Causality
    changed = ", ".join(f"{v.name} = {v.getter()!r}" for v in slave.vars.values()
                        if v.causality == Fmi2Causality.parameter and v.getter() != v.start)
    return ValueError(f"{what} has no finite solution for {changed or 'the start values'} "
                      f"({type(exc).__name__}: {exc})")


def _port_value(threshold: float) -> float:
    """A threshold of the core (inf: off) as its parameter's start value (0: off)."""
    return 0.0 if math.isinf(threshold) else float(threshold)


def _limit(value) -> float:
    return math.inf if float(value) == 0 else float(value)


class SafeMode:
    """The supervisor and the load-cell check of one controller FMU instance.

    Part of the FMU's state (deep-copied by fmi2GetFMUstate): it holds no reference to the
    slave or to a module. :meth:`apply` computes U; :meth:`publish` sets the slave's outputs
    and logs what happened."""

    def __init__(self, slave, core, damper):
        sv = core.supervisor
        self.supervised = bool(slave.supervise)
        self.use_health = bool(slave.use_health)
        surface = getattr(slave, "surface_alarm", 0.0)
        self.supervisor = core.SafetySupervisor(core.SupervisorSettings(
            ramp_time=float(slave.ramp_time), hold_time=float(slave.hold_time),
            safe_damping=2.0 * float(slave.safe_damping_ratio) * math.sqrt(damper.k_a * damper.m_a),
            force_limit=_limit(slave.force_limit), force_alarm=_limit(slave.force_alarm),
            stroke_alarm=_limit(slave.stroke_alarm), surface_alarm=_limit(surface)))
        limit = min(_limit(slave.force_limit), _limit(slave.actuator_force_limit))
        self.load_cell = sv.ActuatorMonitor(
            delay=float(slave.actuator_delay), lag=float(slave.actuator_lag), force_limit=limit)
        self._active, self._actuator, self._input = sv.MODE_ACTIVE, sv.REASON_ACTUATOR, sv.REASON_INPUT
        self._describe = sv.describe_reason
        self.safe_mode_at = -1.0
        self.messages: list[str] = []      # log lines of the step (events only)
        self.publish(slave)

    def apply(self, t_end: float, dt: float, U: float, U_unlimited: float, alarm: float,
              reset: float, load_cell: float, stroke: float, stroke_rate: float,
              surface: float = 0.0) -> float:
        """The force to send for the law's ``U`` at the end ``t_end`` of a step;
        ``load_cell`` the actuator_force input (the force over the step)."""
        sup = self.supervisor
        if reset > 0.5 and sup.mode != self._active:
            self.messages.append(f"t={t_end:.6g} s: safe mode reset by the master; active "
                                 "control resumes")
            sup.reset()
            self.safe_mode_at = -1.0
        if not self.supervised:
            U = sup.limit(U)
            self.load_cell.command(U, dt)
            return U
        if sup.mode == self._active:
            detail = self.load_cell.check(load_cell, dt)
            if detail is not None:
                sup.flag(self._actuator, f"actuator_force: {detail}")
            if not (math.isfinite(alarm) and math.isfinite(reset)):
                sup.flag(self._input, f"non-finite input health_alarm = {alarm!r} or "
                                      f"safe_mode_reset = {reset!r}")
        was = sup.mode
        U = sup.apply(t_end, dt, U, health_alarm=self.use_health and alarm > 0.5,
                      stroke=stroke, surface=surface, force=U_unlimited,
                      stroke_rate=stroke_rate)
        self.load_cell.command(U, dt)
        if was == self._active and sup.mode != was:
            self.safe_mode_at = t_end
            self.messages.append(
                f"t={t_end:.6g} s: safe mode: {self._describe(sup.reason)} ({sup.detail}); "
                f"U ramps to 0 over {sup.ramp_in_use:g} s"
                f"{', braking the damper,' if sup.brake_in_use > 0 else ''} and stays 0 until "
                "reset")
        return U

    def publish(self, slave) -> None:
        """The outputs ``safe_mode``, ``safe_mode_reason``, ``safe_mode_at``; the log lines."""
        sup = self.supervisor
        slave.safe_mode = sup.mode
        slave.safe_mode_reason = sup.reason
        slave.safe_mode_at = self.safe_mode_at
        if self.messages:
            for text in self.messages:
                slave.log(f"{slave.instance_name}: {text}", _warning())
            self.messages.clear()


def _warning():
    from pythonfmu.enums import Fmi2Status
    return Fmi2Status.warning
