"""Ports and safe mode shared by the controller FMUs (the MRSMC and the LQG).

``amd-cosim build`` copies this file into each FMU as ``<module>_ports.py``
(beside ``<module>_fmi.py``). One place for what every controller FMU of
amd-cosim declares besides its law (docs/safety.md):

* :func:`declare_limit_ports`: ``saturation`` and ``saturated_steps``;
* :func:`declare_safety_ports`: the safe mode's inputs (``health_alarm``,
  ``safe_mode_reset``, ``actuator_force`` -- the actuator's load cell, the
  plant's output of that name), its parameters (ramp, brake, alarms, the
  actuator model of the load-cell check, ``bridge_time``, ``recovery_time``) and
  outputs (``safe_mode``, ``safe_mode_reason``, ``safe_mode_at``,
  ``safe_mode_recoveries``);
* :class:`SafeMode`: built at initialisation from those parameters, it runs
  the physics core's :class:`SafetySupervisor`, :class:`ActuatorMonitor` and
  :class:`GapBridge` each step: a refused input (:meth:`SafeMode.input_refused`)
  is bridged for ``bridge_time`` and then flagged, and every switch, return to
  active control and first refusal of a run is logged. No allocation per step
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


#: the estimator's failed-sensor flags (Real, 0 or 1), taken by a controller with its own
#: filter of the four accelerometers (docs/safety.md, isolation)
FAILED_SENSOR_INPUTS = tuple(f"sensor_failed_{i}" for i in (1, 2, 3, 4))
_SENSOR_LABELS = ("floor 1", "floor 2", "floor 3", "the damper mass")


def declare_failed_sensor_inputs(slave) -> None:
    """The inputs sensor_failed_1..4: above 0.5, accelerometer i has failed (the estimator
    isolated it) and the filter continues on the three left."""
    for name, label in zip(FAILED_SENSOR_INPUTS, _SENSOR_LABELS):
        slave.port(name, _INPUT, unit="1", start=0.0,
                   description=f"the estimator's {name}: above 0.5 the accelerometer of "
                               f"{label} has failed; the filter does without it (two or "
                               "more: the safe mode)")


def failed_mask(values) -> int:
    """Bit j set for each sensor_failed_(j+1) value above 0.5 (NaN: not set)."""
    mask = 0
    for j, v in enumerate(values):
        if v > 0.5:
            mask |= 1 << j
    return mask


def declare_safety_ports(slave, core, surface: bool, stroke_source: str, release: dict,
                         alarms: dict | None = None, failed_sensors: bool = False) -> None:
    """The safe mode's ports; ``surface``: the law has a sliding surface (its alarm);
    ``stroke_source``: where the x_4 the stroke alarm watches comes from; ``release``: the
    default ``ramp_time`` and ``safe_damping_ratio`` (the core's SAFE_MODE_* tables);
    ``alarms``: the default thresholds (the core's PAPER_AMD_ALARMS unless given);
    ``failed_sensors``: also the estimator's failed-sensor flags sensor_failed_1..4 (declared
    after safe_mode_reset, before actuator_force)."""
    slave.port("health_alarm", _INPUT, unit="1", start=0.0,
               description="the estimator's health_alarm: above 0.5 the controller goes to "
                           "its safe mode")
    slave.port("safe_mode_reset", _INPUT, unit="1", start=0.0,
               description="above 0.5: leave the (latched) safe mode and resume control")
    if failed_sensors:            # a controller with its own filter of the accelerometers
        declare_failed_sensor_inputs(slave)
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
    slave.port("bridge_time", _PARAMETER, unit="s", start=float(core.supervisor.BRIDGE_TIME),
               description="a refused input (non-finite or out of range) is bridged this "
                           "long by the law's prediction (the Kalman filter's update on the "
                           "other sensors, or the last valid value held); a longer gap sends "
                           "the loop to its safe mode (0: the first refusal does)")
    slave.port("recovery_time", _PARAMETER, unit="s", start=float(sv.recovery_time),
               description="after a safe mode for an estimator alarm or a refused input: "
                           "once every check has been clean this long, U ramps back to the "
                           "law's over ramp_time (0: the safe mode is latched; docs/safety.md)")
    slave.safe_mode = 0
    slave.port("safe_mode", _OUTPUT, int, start=0, depends_on=(),
               description="0 active control, 1 ramping U to 0, 2 safe mode (U = 0, the "
                           "passive TMD), 3 ramping back to active control (recovery_time); "
                           "latched until safe_mode_reset unless recovery_time > 0")
    slave.safe_mode_reason = 0
    slave.port("safe_mode_reason", _OUTPUT, int, start=0, depends_on=(),
               description="why the safe mode was entered: bits 1 estimator health alarm, "
                           "2 refused input (longer than bridge_time), 4 non-finite command, "
                           "8 force, 16 stroke, 32 sliding surface, 64 actuator (load cell)")
    slave.safe_mode_at = -1.0
    slave.port("safe_mode_at", _OUTPUT, unit="s", start=-1.0, depends_on=(),
               description="time the safe mode was (last) entered (-1: not entered)")
    slave.safe_mode_recoveries = 0
    slave.port("safe_mode_recoveries", _OUTPUT, int, start=0, depends_on=(),
               description="returns to active control begun after recovery_time clean "
                           "(0 unless recovery_time > 0)")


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

    Part of the FMU's state (deep-copied by fmi2GetFMUstate; a gap in progress included):
    it holds no reference to the slave or to a module. Each step the FMU calls
    :meth:`inputs_valid` or :meth:`input_refused`, then :meth:`apply` computes U and
    :meth:`publish` sets the slave's outputs and logs what happened."""

    def __init__(self, slave, core, damper):
        sv = core.supervisor
        self.supervised = bool(slave.supervise)
        self.use_health = bool(slave.use_health)
        surface = getattr(slave, "surface_alarm", 0.0)
        self.supervisor = core.SafetySupervisor(core.SupervisorSettings(
            ramp_time=float(slave.ramp_time), hold_time=float(slave.hold_time),
            safe_damping=2.0 * float(slave.safe_damping_ratio) * math.sqrt(damper.k_a * damper.m_a),
            force_limit=_limit(slave.force_limit), force_alarm=_limit(slave.force_alarm),
            stroke_alarm=_limit(slave.stroke_alarm), surface_alarm=_limit(surface),
            recovery_time=float(slave.recovery_time)))
        self.gap = sv.GapBridge(float(slave.bridge_time))
        self.input_logged = False          # the present run of refusals has been logged
        self._recovering = self.supervisor.settings.recovery_time > 0
        limit = min(_limit(slave.force_limit), _limit(slave.actuator_force_limit))
        self.load_cell = sv.ActuatorMonitor(
            delay=float(slave.actuator_delay), lag=float(slave.actuator_lag), force_limit=limit)
        self._active, self._actuator, self._input = sv.MODE_ACTIVE, sv.REASON_ACTUATOR, sv.REASON_INPUT
        self._recover = sv.MODE_RECOVER
        self._describe = sv.describe_reason
        self.safe_mode_at = -1.0
        self.messages: list[str] = []      # log lines of the step (events only)
        self.failed_sensors = 0            # the failed-sensor flags acted on
        self._estimator = sv.REASON_ESTIMATOR
        self.publish(slave)

    def sensors_failed(self, ctrl, mask: int, t: float) -> None:
        """The estimator's failed-sensor flags ``mask`` (bit j: sensor j + 1) at the step
        from ``t``: one failed sensor, ``ctrl`` (an LQG filter) continues on the three
        left (``set_failed_sensors``, designed in advance); two or more, the safe mode."""
        if mask == self.failed_sensors:
            return
        self.failed_sensors = mask
        names = ", ".join(f"sensor{j + 1} ({_SENSOR_LABELS[j]})" for j in range(4)
                          if mask >> j & 1)
        if bin(mask).count("1") > 1:
            self.supervisor.flag(self._estimator, f"two or more accelerometers failed: {names}")
            return
        ctrl.set_failed_sensors(mask)
        self.messages.append(f"t={t:.6g} s: " + (
            f"{names} failed (the estimator's flag): the filter continues on the other three, "
            "with its gain designed for them" if mask else "every accelerometer healthy again: "
            "the full filter"))

    def take_failed_flags(self, slave, ctrl, t: float) -> None:
        """:meth:`sensors_failed` with the slave's sensor_failed_1..4 inputs, when every one
        of them is admissible (a refused flag is the guard's: held, as any refused input)."""
        flags = [float(getattr(slave, n)) for n in FAILED_SENSOR_INPUTS]
        if all(0.0 <= v <= 1.0 for v in flags):
            self.sensors_failed(ctrl, failed_mask(flags), t)

    def failed_readings(self, names) -> tuple:
        """The input names of the accelerometers in ``names`` that have failed (their
        readings are no longer used, so not refused either)."""
        return tuple(n for j, n in enumerate(names) if self.failed_sensors >> j & 1)

    def inputs_valid(self) -> None:
        """Every input of the step admitted: a gap in progress ends."""
        if self.gap.steps:
            self.gap.valid()
        self.input_logged = False

    def input_refused(self, slave, t: float, dt: float, message: str, action: str) -> None:
        """A step (from ``t``, of length ``dt``) with a refused input, ``message`` naming it
        and ``action`` what the law does instead: bridged while the gap is at most
        ``bridge_time`` (the step is only not clean for ``recovery_time``), else flagged
        as ``REASON_INPUT``. Logged once per run of refusals (the step ends with fmi2Warning
        either way: the input guard reported it)."""
        gap = self.gap
        if gap.refused(dt):
            self.supervisor.flag(self._input, f"{message}, for {gap.gap:.3g} s > bridge_time "
                                              f"= {gap.bridge_time:g} s")
        else:
            self.supervisor.note_unclean()
        if not self.input_logged:
            slave.log(f"{slave.instance_name}: t={t:.6g} s: {message}; {action}, bridged for "
                      f"up to bridge_time = {gap.bridge_time:g} s before the safe mode (logged "
                      "once per run of refusals)", _warning())
            self.input_logged = True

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
        if sup.mode == self._active or self._recovering:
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
        mode = sup.mode
        if mode != was:
            self._log_transition(t_end, was, mode)
        return U

    def _log_transition(self, t_end: float, was: int, mode: int) -> None:
        sup = self.supervisor
        if was == self._active or (was == self._recover and mode != self._active):
            self.safe_mode_at = t_end
            self.messages.append(
                f"t={t_end:.6g} s: safe mode: {self._describe(sup.reason)} ({sup.detail}); "
                f"U ramps to 0 over {sup.ramp_in_use:g} s"
                f"{', braking the damper,' if sup.brake_in_use > 0 else ''} and stays 0 until "
                + (f"every check is clean for recovery_time = {sup.settings.recovery_time:g} s"
                   if sup.recoverable else "reset"))
        elif mode == self._recover or (mode == self._active and was != self._recover):
            self.messages.append(
                f"t={t_end:.6g} s: every check clean for {sup.settings.recovery_time:g} s "
                f"after the safe mode of t={self.safe_mode_at:.6g} s: U ramps back to the "
                f"law's over ramp_time = {sup.settings.ramp_time:g} s")
        elif mode == self._active:
            self.messages.append(f"t={t_end:.6g} s: active control resumed")

    def publish(self, slave) -> None:
        """The outputs ``safe_mode``, ``safe_mode_reason``, ``safe_mode_at``; the log lines."""
        sup = self.supervisor
        slave.safe_mode = sup.mode
        slave.safe_mode_reason = sup.reason
        slave.safe_mode_at = self.safe_mode_at
        slave.safe_mode_recoveries = sup.recoveries
        if self.messages:
            for text in self.messages:
                slave.log(f"{slave.instance_name}: {text}", _warning())
            self.messages.clear()


def _warning():
    from pythonfmu.enums import Fmi2Status
    return Fmi2Status.warning
