"""Fault injection: the sensor and actuator faults a reliability engineer tests.

The plant FMU applies these to what leaves it (the measured accelerations)
and to what enters it (the actuator command U, before any actuator model),
never to the structure's true response. Every fault is off by default.

Sensors are the four accelerometers of the plant: ``sensor1..sensor3`` on
floors 1-3 and ``sensor4`` on the damper mass. Per sensor, over a time window
[start, end) (end 0: to the end of the run), with a_true the noisy measured
value the sensor would give without a fault:

* ``stuck=V``   the output is V (m/s2), whatever the motion;
* ``bias=V``    a_true + V (m/s2);
* ``drift=V``   a_true + V (t - start) (m/s2 per s);
* ``gain=V``    (1 + V) a_true (a calibration error, V a fraction);
* ``noise=V``   a_true + V n_k, n_k standard normal (extra noise, m/s2 RMS);
* ``dropout``   NaN (no reading).

Stuck and dropout replace the value; bias, drift, gain and noise combine as
(1 + gain) a_true + bias + drift (t - start) + noise n_k.

The actuator (``actuator``), over its window:

* ``scale=V``   U_applied = V U (loss of force; ``loss=L`` is scale = 1 - L);
* ``stuck=F``   U_applied = F (N), whatever the command;
* ``delay=T``   U_applied(t) = U(t - T) (T a multiple of the step, s).

The command-line syntax, parsed by :func:`parse_fault` (one parser, used by
``amd-cosim run --fault``): ``TARGET:KIND[=VALUE][,KIND[=VALUE]...][@START[-END]]``,
times in seconds with an optional ``s``. Examples: ``sensor3:bias=0.5@5s``,
``sensor3:stuck=0@5s``, ``sensor2:dropout@5-6s``, ``actuator:loss=1@5s``,
``actuator:delay=0.05``.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from .parameters import ParameterError

N_SENSORS = 4
SENSOR_LABELS = ("floor 1", "floor 2", "floor 3", "damper mass")
#: fault-flag bits: sensor i (1..4) -> 1 << (i - 1); the actuator -> 16
ACTUATOR_BIT = 16

#: FMU parameter suffix -> (kind, unit, neutral value, description) per sensor
SENSOR_FIELDS = (
    ("fault_start", float, "s", 0.0, "start of the fault window"),
    ("fault_end", float, "s", 0.0, "end of the fault window (0: to the end of the run)"),
    ("stuck", bool, None, False, "stuck fault: the output is stuck_value"),
    ("stuck_value", float, "m/s2", 0.0, "value of a stuck sensor"),
    ("bias", float, "m/s2", 0.0, "bias added to the reading"),
    ("drift_rate", float, "m/s3", 0.0, "drift added per second since the fault's start"),
    ("gain_error", float, "1", 0.0, "relative gain error: reading = (1 + gain_error) a"),
    ("noise_rms", float, "m/s2", 0.0, "RMS of extra Gaussian noise on the reading"),
    ("dropout", bool, None, False, "dropout: the reading is NaN"),
)
ACTUATOR_FIELDS = (
    ("fault_start", float, "s", 0.0, "start of the actuator fault window"),
    ("fault_end", float, "s", 0.0, "end of the actuator fault window (0: to the end)"),
    ("force_scale", float, "1", 1.0, "applied force = force_scale U (0: force lost)"),
    ("stuck", bool, None, False, "stuck actuator: the applied force is stuck_force"),
    ("stuck_force", float, "N", 0.0, "force of a stuck actuator"),
    ("fault_delay", float, "s", 0.0, "time delay of the applied force behind the command U"),
)
#: admissible ranges of the numeric fault parameters (checked at initialisation)
FIELD_RANGES = {
    "fault_start": (0.0, 1e6), "fault_end": (0.0, 1e6), "stuck_value": (-1e3, 1e3),
    "bias": (-1e3, 1e3), "drift_rate": (-1e3, 1e3), "gain_error": (-1.0, 100.0),
    "noise_rms": (0.0, 1e3), "force_scale": (-10.0, 10.0), "stuck_force": (-1e9, 1e9),
    "fault_delay": (0.0, 10.0),
}
MAX_DELAY_STEPS = 100_000


def _check_range(name: str, value: float, field: str) -> float:
    lo, hi = FIELD_RANGES[field]
    v = float(value)
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ParameterError(f"{name} = {v!r}: must be a finite number in [{lo:g}, {hi:g}]")
    return v


def _validate(fault, prefix: str, fields):
    """Every numeric field in its range, and a window that ends after it starts."""
    for name, kind, _, _, _ in fields:
        if kind is float:
            _check_range(f"{prefix}_{name}", getattr(fault, name), name)
    if fault.fault_end and fault.fault_end <= fault.fault_start:
        raise ParameterError(f"{prefix}_fault_end = {fault.fault_end!r}: must be 0 (no end) "
                             f"or after {prefix}_fault_start = {fault.fault_start!r}")
    return fault


@dataclass
class SensorFault:
    """The fault of one accelerometer over [fault_start, fault_end) (end 0: no end)."""

    fault_start: float = 0.0
    fault_end: float = 0.0
    stuck: bool = False
    stuck_value: float = 0.0
    bias: float = 0.0
    drift_rate: float = 0.0
    gain_error: float = 0.0
    noise_rms: float = 0.0
    dropout: bool = False

    @property
    def configured(self) -> bool:
        return bool(self.stuck or self.dropout or self.bias or self.drift_rate
                    or self.gain_error or self.noise_rms)

    def validate(self, prefix: str) -> "SensorFault":
        return _validate(self, prefix, SENSOR_FIELDS)


@dataclass
class ActuatorFault:
    """The actuator's fault over [fault_start, fault_end) (end 0: no end)."""

    fault_start: float = 0.0
    fault_end: float = 0.0
    force_scale: float = 1.0
    stuck: bool = False
    stuck_force: float = 0.0
    fault_delay: float = 0.0

    @property
    def configured(self) -> bool:
        return bool(self.stuck or self.fault_delay or self.force_scale != 1.0)

    def validate(self, prefix: str = "actuator") -> "ActuatorFault":
        return _validate(self, prefix, ACTUATOR_FIELDS)


def _in_window(t: float, start: float, end: float) -> bool:
    return t >= start and (end <= 0.0 or t < end)


class FaultInjector:
    """Applies the configured faults, step by step, without allocating in the loop.

    :meth:`corrupt_measurements` acts on the four measured accelerations at the
    end of a step (time t + h); :meth:`actuate` on the command U held over
    [t, t + h]. ``active`` holds the flag bits acting at the last step,
    ``acted`` their OR over the run.
    """

    def __init__(self, sensors: list[SensorFault] | None = None,
                 actuator: ActuatorFault | None = None, seed: int = 0):
        self.sensors = list(sensors or [SensorFault() for _ in range(N_SENSORS)])
        if len(self.sensors) != N_SENSORS:
            raise ParameterError(f"expected {N_SENSORS} sensor faults, got {len(self.sensors)}")
        for i, s in enumerate(self.sensors):
            s.validate(f"sensor{i + 1}")
        self.actuator = (actuator or ActuatorFault()).validate()
        self.enabled = any(s.configured for s in self.sensors) or self.actuator.configured
        self._rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0xFA17])
        self._noise = np.zeros((0, N_SENSORS))
        self._noise_pos = 0
        self._delay_buf: np.ndarray | None = None
        self._delay_pos = 0
        self.active = 0
        self.acted = 0
        self.sensor_active = 0
        self.actuator_active = 0

    def _next_noise(self) -> np.ndarray:
        if self._noise_pos >= len(self._noise):
            self._noise = self._rng.standard_normal((4096, N_SENSORS))
            self._noise_pos = 0
        n = self._noise[self._noise_pos]
        self._noise_pos += 1
        return n

    def corrupt_measurements(self, t: float, acc: np.ndarray) -> int:
        """Apply the sensor faults acting at time ``t`` to ``acc`` (4,) in place."""
        flags = 0
        noise = None
        for i in range(N_SENSORS):
            f = self.sensors[i]
            if not f.configured or not _in_window(t, f.fault_start, f.fault_end):
                continue
            flags |= 1 << i
            if f.dropout:
                acc[i] = math.nan
            elif f.stuck:
                acc[i] = f.stuck_value
            else:
                v = (1.0 + f.gain_error) * acc[i] + f.bias + f.drift_rate * (t - f.fault_start)
                if f.noise_rms:
                    if noise is None:
                        noise = self._next_noise()
                    v += f.noise_rms * noise[i]
                acc[i] = v
        self.sensor_active = flags
        self.active = flags | self.actuator_active
        self.acted |= self.active
        return flags

    def actuate(self, t: float, U: float, dt: float) -> float:
        """The force applied over [t, t + dt] for the command ``U``."""
        a = self.actuator
        if not a.configured:
            return U
        applied = U
        if a.fault_delay > 0.0:
            if self._delay_buf is None:          # allocated once, at the first step
                n = int(round(a.fault_delay / dt))
                if abs(n * dt - a.fault_delay) > 1e-9 * max(1.0, a.fault_delay) or not 1 <= n <= MAX_DELAY_STEPS:
                    raise ParameterError(
                        f"actuator_fault_delay = {a.fault_delay!r}: must be a multiple of the step {dt!r} s "
                        f"between 1 and {MAX_DELAY_STEPS} steps")
                self._delay_buf = np.zeros(n)
            buf = self._delay_buf
            delayed = buf[self._delay_pos]
            buf[self._delay_pos] = U
            self._delay_pos = (self._delay_pos + 1) % len(buf)
        on = _in_window(t, a.fault_start, a.fault_end)
        if on:
            if a.fault_delay > 0.0:
                applied = delayed
            if a.stuck:
                applied = a.stuck_force
            else:
                applied = a.force_scale * applied
        self.actuator_active = ACTUATOR_BIT if on else 0
        return applied


# -- the command-line syntax ------------------------------------------------------
_SENSOR_KINDS = {"stuck": ("stuck_value", True), "bias": ("bias", True),
                 "drift": ("drift_rate", True), "gain": ("gain_error", True),
                 "noise": ("noise_rms", True), "dropout": (None, False)}
_ACTUATOR_KINDS = {"scale": ("force_scale", True), "loss": ("force_scale", True),
                   "stuck": ("stuck_force", True), "delay": ("fault_delay", True)}
_TARGETS = "sensor1, sensor2, sensor3 (floors), sensor4 (damper mass), actuator"
_TIME = r"([0-9.eE+-]+?)\s*s?"


def _time(spec: str, text: str) -> float:
    m = re.fullmatch(_TIME, text.strip())
    try:
        v = float(m.group(1)) if m else math.nan
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and v >= 0):
        raise ParameterError(f"--fault {spec!r}: time {text!r} is not a number of seconds >= 0")
    return v


def parse_fault(spec: str) -> dict[str, object]:
    """``TARGET:KIND[=VALUE][,...][@START[-END]]`` -> plant FMU parameters.

    Raises :class:`ParameterError` with a one-line message naming the part
    that is wrong.
    """
    text = spec.strip()
    if ":" not in text:
        raise ParameterError(f"--fault {spec!r}: expected TARGET:KIND[=VALUE][@START[-END]], "
                             "e.g. sensor3:bias=0.5@5s")
    target, rest = (s.strip() for s in text.split(":", 1))
    window = None
    if "@" in rest:
        rest, window = (s.strip() for s in rest.rsplit("@", 1))
    if target == "actuator":
        prefix, kinds = "actuator", _ACTUATOR_KINDS
    elif re.fullmatch(r"sensor[1-4]", target):
        prefix, kinds = target, _SENSOR_KINDS
    else:
        raise ParameterError(f"--fault {spec!r}: unknown target {target!r}; expected {_TARGETS}")
    out: dict[str, object] = {}
    if not rest:
        raise ParameterError(f"--fault {spec!r}: no fault kind; expected one of {', '.join(kinds)}")
    for item in rest.split(","):
        kind, _, value = (s.strip() for s in item.partition("="))
        if kind not in kinds:
            raise ParameterError(f"--fault {spec!r}: {target} has no fault {kind!r}; "
                                 f"expected {', '.join(kinds)}")
        field, needs_value = kinds[kind]
        if needs_value and not value:
            raise ParameterError(f"--fault {spec!r}: {kind} needs a value ({kind}=VALUE)")
        if not needs_value and value:
            raise ParameterError(f"--fault {spec!r}: {kind} takes no value")
        if field is None:
            out[f"{prefix}_dropout"] = True
            continue
        try:
            v = float(value)
        except ValueError:
            raise ParameterError(f"--fault {spec!r}: {kind}={value!r} is not a number") from None
        if kind == "loss":
            v = 1.0 - v
        name = f"{prefix}_{field}"
        _check_range(f"--fault {spec!r}: {kind} ({name})", v, field)
        if name in out:
            raise ParameterError(f"--fault {spec!r}: {kind} given twice")
        out[name] = v
        if kind == "stuck":
            out[f"{prefix}_stuck"] = True
    if window is not None:
        # a '-' inside an exponent (5e-1) is not a range separator
        m = re.fullmatch(r"\s*([0-9.]+(?:[eE][+-]?[0-9]+)?\s*s?)\s*(?:-\s*(.+))?", window)
        if not m:
            raise ParameterError(f"--fault {spec!r}: window {window!r} is not START[-END] in s")
        t0 = _time(spec, m.group(1))
        out[f"{prefix}_fault_start"] = t0
        if m.group(2) is not None:
            t1 = _time(spec, m.group(2))
            if t1 <= t0:
                raise ParameterError(f"--fault {spec!r}: the window ends ({t1:g} s) before it "
                                     f"starts ({t0:g} s)")
            out[f"{prefix}_fault_end"] = t1
    return out


def parse_faults(specs: list[str] | None) -> dict[str, object]:
    """Several ``--fault`` options; one per target (a second is refused)."""
    out: dict[str, object] = {}
    seen: dict[str, str] = {}
    for spec in specs or []:
        p = parse_fault(spec)
        prefix = next(iter(p)).split("_", 1)[0]
        if prefix in seen:
            raise ParameterError(f"--fault {spec!r}: {prefix} already has a fault "
                                 f"({seen[prefix]!r}); give all its faults in one option, "
                                 "e.g. sensor3:bias=0.5,noise=0.1@5s")
        seen[prefix] = spec
        out.update(p)
    return out


def describe_flags(flags: int) -> list[str]:
    """Names of the fault targets in a flag word (``sensor1`` ... ``actuator``)."""
    names = [f"sensor{i + 1}" for i in range(N_SENSORS) if flags & (1 << i)]
    if flags & ACTUATOR_BIT:
        names.append("actuator")
    return names
