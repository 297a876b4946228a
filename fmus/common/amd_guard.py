"""Parameter ranges and input guards of the amd-cosim FMUs: the one table.

``amd-cosim build`` copies this file into each FMU as ``<module>_guard.py``
(beside ``<module>_fmi.py``).

* :data:`PARAMETER_RULES`: every parameter of every FMU matches one rule
  (a regular expression over its name): a real range, an integer range, an
  exact enumeration or a Boolean. :func:`check_parameters` runs at
  initialisation, before the physics core sees a value, and refuses the first
  bad one with a message naming it, its value and the admissible range. The
  core then applies its own cross-parameter checks (beta + gamma > 0, ...).
* :data:`INPUT_RANGES`: the admissible magnitude of each input.
  :class:`InputGuard` lists the inputs that are non-finite or beyond it; each
  FMU documents what it does with them (the plant refuses the step with
  fmi2Discard, the estimator drops the measurement, the controller holds the
  last valid value and goes to its safe mode), always with a log line naming
  the variable and its value; a step that went on without the input ends with
  fmi2Warning (``amd_fmi.AmdSlave.input_refused``).
* :class:`InputRefused`: raised by ``step`` to refuse one step; the FMI
  support (``amd_fmi``) returns fmi2Discard for that step only, and the FMU
  continues once valid inputs return.
"""
from __future__ import annotations

import math
import re

INF = math.inf

# (pattern, rule); rule = ("real", lo, hi, lo_open, hi_open) | ("int", lo, hi)
#                       | ("enum", choices) | ("bool",) | ("known",) | ("text",)
_R = lambda lo, hi, lo_open=False, hi_open=False: ("real", lo, hi, lo_open, hi_open)
PARAMETER_RULES: list[tuple[str, tuple]] = [
    # the structure and its damper (plant, estimator and controller models)
    (r"configuration", ("enum", ("none", "locked", "tmd", "amd"))),
    (r"damper_design", ("enum", ("eq4", "manual"))),
    (r"m_[123]", _R(0.0, 1e9, lo_open=True)),            # kg: up to 1 Mt per floor
    (r"k_[123]", _R(0.0, 1e12, lo_open=True)),           # N/m
    (r"c_[123]", _R(0.0, 1e11)),                         # N s/m
    (r"Dy_[123]", _R(1e-6, 10.0)),                       # m
    (r"n_[123]", _R(1.0, 50.0)),                         # Bouc-Wen exponent
    (r"alpha(_[123])?", _R(0.0, 1.0)),
    (r"A(_[123])?", _R(0.0, 100.0, lo_open=True)),
    (r"(beta|gamma)(_[123])?", _R(-100.0, 100.0)),       # and beta + gamma > 0 (core)
    (r"mu", _R(0.0, 1.0, lo_open=True)),
    (r"k_a_manual", _R(0.0, 1e12)),
    (r"c_a_manual", _R(0.0, 1e11)),
    (r"substeps", ("int", 1, 10_000)),
    # plant end-stops and physical actuator (issue 10)
    (r"stroke_max", _R(0.0, 100.0)),                     # m, 0: no end-stops
    (r"k_stop", _R(0.0, 1e13)),                          # N/m
    (r"c_stop", _R(0.0, 1e11)),                          # N s/m
    (r"actuator_force_limit", _R(0.0, 1e9)),             # N, 0: unlimited
    (r"actuator_lag|actuator_delay", _R(0.0, 10.0)),     # s
    # controller filters of the floor-3 error (issue 10)
    (r"T_w|T_f", _R(0.0, 1e3)),                          # s, 0: none
    # plant sensors
    (r"noise_rms", _R(0.0, 100.0)),                      # m/s2 (estimator: > 0, core)
    (r"noise_seed", ("int", 0, 2**31 - 1)),
    # plant fault injection (ranges of the core's faults.FIELD_RANGES, checked there too)
    (r"(sensor[1-4]|actuator)_fault_(start|end)", _R(0.0, 1e6)),
    (r"sensor[1-4]_(stuck|dropout)", ("bool",)),
    (r"sensor[1-4]_(stuck_value|bias|drift_rate)", _R(-1e3, 1e3)),
    (r"sensor[1-4]_gain_error", _R(-100.0, 100.0)),       # -2: a reversed sensor
    (r"sensor[1-4]_noise_rms", _R(0.0, 1e3)),
    (r"sensor[1-4]_(saturation|spike_size)", _R(0.0, 1e3)),  # m/s2, 0: none
    (r"sensor[1-4]_spike_rate", _R(0.0, 1e6)),           # 1/s (and rate x step <= 1, core)
    (r"actuator_force_scale", _R(-10.0, 10.0)),
    (r"actuator_stuck", ("bool",)),
    (r"actuator_stuck_force", _R(-1e9, 1e9)),
    (r"actuator_fault_delay", _R(0.0, 10.0)),
    # the load cell (the plant's actuator_force output): forces in N
    (r"loadcell_fault_(start|end)", _R(0.0, 1e6)),
    (r"loadcell_(stuck|dropout)", ("bool",)),
    (r"loadcell_(stuck_value|bias)", _R(-1e9, 1e9)),     # N
    (r"loadcell_drift_rate", _R(-1e9, 1e9)),             # N/s
    (r"loadcell_gain_error", _R(-100.0, 100.0)),
    (r"loadcell_(noise_rms|saturation|spike_size)", _R(0.0, 1e9)),   # N, 0: none
    (r"loadcell_spike_rate", _R(0.0, 1e6)),              # 1/s
    # estimator
    (r"observer", ("enum", ("modified", "acceleration"))),
    (r"known", ("known",)),
    (r"use_damper_acceleration|redraw_sigma_points", ("bool",)),
    (r"measurement_timing", ("enum", ("end", "start", "replay"))),
    (r"sigma_points", ("enum", ("symmetric", "merwe"))),
    (r"initial_factor", _R(0.0, 10.0, lo_open=True)),
    (r"pseudo_observation_std", _R(0.0, 100.0, lo_open=True)),
    (r"(p0|q)_(displacement|velocity|hysteretic|parameter)_std", _R(0.0, 1e3)),
    (r"nis_window", ("int", 1, 1_000_000)),
    (r"health_window", ("int", 1, 1_000_000)),
    (r"health_false_alarm_probability", _R(0.0, 0.5, lo_open=True, hi_open=True)),
    (r"health_max_refused", ("int", 1, 1_000_000)),
    (r"health_nis_inflation", _R(1.0, 1e3)),
    (r"isolation", ("bool",)),
    (r"isolation_detect_level|isolation_alarm_level", _R(0.0, 1e12, lo_open=True)),
    (r"isolation_ratio", _R(1.0, 1e12, lo_open=True)),
    (r"isolation_hold_steps", ("int", 1, 1_000_000)),
    # controller
    (r"C_c", _R(0.0, 1e3, lo_open=True)),
    (r"a", _R(0.0, 1e3, lo_open=True)),
    (r"b", _R(-1e3, 1e3)),                               # and b != 0 (core)
    (r"w1|w2|q2", _R(-100.0, 100.0)),
    (r"D", _R(0.0, 1e3)),
    (r"sharpness", _R(0.0, 1e6, lo_open=True)),
    (r"force_limit|force_alarm", _R(0.0, 1e9)),          # N, 0: unlimited / off
    (r"stroke_limit|stroke_alarm", _R(0.0, 100.0)),      # m, 0: unlimited / off
    (r"surface_alarm", _R(0.0, 1e6)),                    # m/s, 0: off
    (r"ramp_time|hold_time", _R(0.0, 60.0)),             # s
    (r"bridge_time", _R(0.0, 1.0)),                      # s, 0: the first refusal is a fault
    (r"recovery_time", _R(0.0, 600.0)),                  # s, 0: the safe mode latches
    (r"safe_damping_ratio", _R(0.0, 10.0)),
    (r"allow_unstable|use_health|supervise|do_no_harm", ("bool",)),
    # the do-no-harm governor (and ratio_low < ratio_high, core's HarmSettings)
    (r"harm_ratio_(low|high)", _R(0.0, 10.0, lo_open=True)),
    (r"harm_alpha_min", _R(0.0, 1.0)),
    (r"harm_time_constant", _R(0.0, 600.0, lo_open=True)),   # s
    (r"harm_rms_floor", _R(0.0, 1.0, lo_open=True)),          # m
    # ground motion (the record file itself is checked by its reader)
    (r"record", ("text",)),
    (r"record_units", ("enum", ("", "g", "m/s2", "cm/s2"))),
    (r"record_layout", ("enum", ("auto", "values", "columns"))),
    (r"record_dt", _R(0.0, 10.0)),                       # s, 0: not given
    (r"pga", _R(0.0, 100.0)),                            # m/s2, 0: unscaled
    (r"start_delay", _R(0.0, 1e6)),
]
_COMPILED = [(re.compile(p + r"\Z"), rule) for p, rule in PARAMETER_RULES]

#: admissible |value| of each input (non-finite is always refused)
INPUT_RANGES = {
    "a_g": 100.0,                                  # m/s2, about 10 g
    "U": 1e9,                                      # N
    "measured_acceleration_1": 1e3, "measured_acceleration_2": 1e3,
    "measured_acceleration_3": 1e3, "measured_damper_acceleration": 1e3,   # m/s2, 100 g
    "est_displacement_1": 10.0, "est_displacement_2": 10.0, "est_displacement_3": 10.0, "est_damper_stroke": 10.0,  # m
    "est_velocity_2": 50.0, "est_velocity_3": 50.0, "est_damper_velocity": 50.0,        # m/s
    "est_hysteretic_state_3": 10.0,
    "est_k_3": 1e12, "est_alpha": 1.0,
    "health_alarm": 1.0, "safe_mode_reset": 1.0,
    "sensor_failed_1": 1.0, "sensor_failed_2": 1.0, "sensor_failed_3": 1.0,
    "sensor_failed_4": 1.0,
}
#: inputs that must also be positive (True) or non-negative (False). est_k_3 may be 0: a
#: master that starts its connectors at 0 (fmpy's SSP runner) feeds 0 before the first
#: estimate arrives
INPUT_POSITIVE = {"est_k_3": False, "est_alpha": False, "health_alarm": False,
                  "safe_mode_reset": False, "sensor_failed_1": False, "sensor_failed_2": False,
                  "sensor_failed_3": False, "sensor_failed_4": False}


class InputRefused(ValueError):
    """An input refused for one step: fmi2Discard for this step, no latched failure."""

    transient = True


def rule_for(name: str):
    for pattern, rule in _COMPILED:
        if pattern.match(name):
            return rule
    return None


def _fmt_range(rule) -> str:
    if rule[0] == "real":
        _, lo, hi, lo_open, hi_open = rule
        return f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    if rule[0] == "int":
        return f"whole numbers in [{rule[1]}, {rule[2]}]"
    if rule[0] == "enum":
        return "exactly one of " + ", ".join(repr(c) for c in rule[1])
    if rule[0] == "bool":
        return "true or false"
    return "any text"


def check_value(name: str, value, rule) -> str | None:
    """None if ``value`` is admissible, else the message."""
    kind = rule[0]
    if kind == "real":
        _, lo, hi, lo_open, hi_open = rule
        v = float(value)
        ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
        return None if ok else f"{name} = {v!r} is outside its admissible range {_fmt_range(rule)}"
    if kind == "int":
        v = int(value)
        ok = rule[1] <= v <= rule[2]
        return None if ok else f"{name} = {v!r} is outside its admissible range {_fmt_range(rule)}"
    if kind == "enum":
        return None if value in rule[1] else (f"{name} = {value!r} is not "
                                               f"{_fmt_range(rule)}")
    if kind == "known":
        allowed = {"k", "k_1", "k_2", "k_3", "alpha", "A", "beta", "gamma"}
        items = [s.strip() for s in str(value).split(",") if s.strip()]
        bad = [s for s in items if s not in allowed]
        return None if not bad else (f"{name}: {bad[0]!r} is not one of "
                                     f"{', '.join(sorted(allowed))} (in {name} = {value!r})")
    return None


def check_parameters(slave) -> None:
    """Raise ValueError naming the first parameter outside its rule (initialisation)."""
    from pythonfmu.enums import Fmi2Causality
    for v in slave.vars.values():
        if v.causality != Fmi2Causality.parameter:
            continue
        rule = rule_for(v.name)
        if rule is None:
            raise ValueError(f"parameter {v.name} has no admissible range in amd_guard "
                             "(a developer's omission)")
        message = check_value(v.name, v.getter(), rule)
        if message:
            raise ValueError(message)


class InputGuard:
    """The inputs ``names`` of ``slave`` checked against :data:`INPUT_RANGES`."""

    def __init__(self, slave, names):
        self.slave = slave
        self.checks = [(n, INPUT_RANGES[n], INPUT_POSITIVE.get(n)) for n in names]

    def bad(self):
        """(name, value) of the first refused input, or None (no allocation when all pass).

        A refusal is reported to the slave (``AmdSlave.input_refused``): the step then
        ends with fmi2Warning and a log line naming the input and its value (unless the
        step raises, as the plant does: fmi2Discard)."""
        s = self.slave
        for name, bound, positive in self.checks:
            v = float(getattr(s, name))
            if not (abs(v) <= bound) or (positive is True and not v > 0) or (
                    positive is False and v < 0):           # NaN fails the first test
                report = getattr(s, "input_refused", None)
                if report is not None:
                    report(name, v)
                return name, v
        return None

    def bad_except(self, *skipped: str):
        """:meth:`bad` over every input but those ``skipped`` (e.g. sensors isolated as
        failed, whose readings are no longer used)."""
        s = self.slave
        for name, bound, positive in self.checks:
            if name in skipped:
                continue
            v = float(getattr(s, name))
            if not (abs(v) <= bound) or (positive is True and not v > 0) or (
                    positive is False and v < 0):
                report = getattr(s, "input_refused", None)
                if report is not None:
                    report(name, v)
                return name, v
        return None

    def bounds(self):
        """(lo, hi): numpy arrays such that ``lo[j] <= v <= hi[j]`` holds exactly when
        :meth:`bad` admits the value v of input j (for a compiled check of all inputs at
        once: ``admit_inputs`` of the physics core's ``control`` module)."""
        import numpy as np
        lo = [-bound if positive is None else (max(-bound, 0.0) if positive is False
                                                else math.ulp(0.0))   # > 0: the least double
              for _, bound, positive in self.checks]
        return np.array(lo, dtype=float), np.array([b for _, b, _ in self.checks], dtype=float)

    @staticmethod
    def message(name: str, value: float) -> str:
        kind = "out-of-range" if math.isfinite(value) else "non-finite"
        return (f"{kind} input {name} = {value!r} refused (admissible: finite, |{name}| <= "
                f"{INPUT_RANGES[name]:g}{', > 0' if INPUT_POSITIVE.get(name) else ''}"
                f"{', >= 0' if INPUT_POSITIVE.get(name) is False else ''})")


def first_non_finite(names, values):
    """(name, value) of the first non-finite output, or None."""
    for n, v in zip(names, values):
        if not math.isfinite(v):
            return n, v
    return None
