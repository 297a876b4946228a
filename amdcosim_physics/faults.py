"""Fault injection: the sensor, load-cell and actuator faults a reliability engineer tests.

The plant FMU applies these to what leaves it (the measured accelerations and
the load cell's reading of the actuator force) and to what enters it (the
actuator command U, before any actuator model), never to the structure's true
response. Every fault is off by default.

Sensors are the four accelerometers of the plant: ``sensor1..sensor3`` on
floors 1-3 and ``sensor4`` on the damper mass; ``loadcell`` is the actuator's
load cell (the plant's ``actuator_force`` output, N). Per reading, over a
time window [start, end) (end 0: to the end of the run), with a_true the value
the sensor would give without a fault (the noisy measured acceleration, or
the force that acted):

* ``stuck=V``     the output is V (m/s2; N for the load cell), whatever the motion;
* ``bias=V``      a_true + V (m/s2; N);
* ``drift=V``     a_true + V (t - start) (m/s2 per s; N per s);
* ``gain=V``      (1 + V) a_true (a calibration error, V a fraction in [-100, 100]:
  ``gain=-1`` reads 0, ``gain=-2`` is a reversed sensor, -a_true);
* ``noise=V``     a_true + V n_k, n_k standard normal (extra noise, m/s2 RMS; N RMS);
* ``spike=S``     a_true + S s_k: at each step, with probability ``spike_rate`` x
  step, an outlier of size S (m/s2; N) and random sign (s_k = +-1, else 0);
  ``spike_rate=HZ`` (expected spikes per second, > 0) is required with it;
* ``saturate=R``  the reading (after every other fault) clipped to [-R, R] (R > 0,
  m/s2; N): a sensor at the end of its range;
* ``dropout``     NaN (no reading).

Stuck and dropout replace the value; bias, drift, gain, noise and spikes
combine as (1 + gain) a_true + bias + drift (t - start) + noise n_k + spike s_k;
saturation then clips whatever the sensor outputs (a stuck value included;
a dropout stays NaN). The extra noise of the accelerometers comes from one
generator seeded with the plant's ``noise_seed``; the load cell's extra noise
and each reading's spikes have generators of their own, seeded with
``noise_seed`` and the reading's index, so that a run is reproducible, the
spikes of one sensor do not depend on the faults of another, and the FMU
state (which holds the generators) restores them bit for bit. A load-cell
fault changes only the reported force, never the force on the structure.

The actuator (``actuator``), over its window:

* ``scale=V``   U_applied = V U (loss of force; ``loss=L`` is scale = 1 - L);
* ``stuck=F``   U_applied = F (N), whatever the command;
* ``delay=T``   U_applied(t) = U(t - T) (T a multiple of the step, s).

The command-line syntax, parsed by :func:`parse_fault` (one parser, used by
``amd-cosim run --fault``): ``TARGET:KIND[=VALUE][,KIND[=VALUE]...][@START[-END]]``,
times in seconds with an optional ``s``. Examples: ``sensor3:bias=0.5@5s``,
``sensor3:stuck=0@5s``, ``sensor2:dropout@5-6s``, ``sensor3:gain=-2@5s``,
``sensor1:saturate=3``, ``sensor2:spike=5,spike_rate=2@1s``,
``loadcell:bias=2e5@5s``, ``actuator:loss=1@5s``, ``actuator:delay=0.05``.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from .parameters import ParameterError

N_SENSORS = 4
SENSOR_LABELS = ("floor 1", "floor 2", "floor 3", "damper mass")
#: fault-flag bits: sensor i (1..4) -> 1 << (i - 1); the actuator -> 16; the load cell -> 32
ACTUATOR_BIT = 16
LOADCELL_BIT = 32
#: the readings a fault can corrupt, by index: the four accelerometers, then the load cell
READINGS = ("sensor1", "sensor2", "sensor3", "sensor4", "loadcell")
LOADCELL = 4


def _reading_fields(unit: str, drift_unit: str, what: str, symbol: str):
    """FMU parameter suffix -> (kind, unit, neutral value, description) of one reading."""
    return (
        ("fault_start", float, "s", 0.0, "start of the fault window"),
        ("fault_end", float, "s", 0.0, "end of the fault window (0: to the end of the run)"),
        ("stuck", bool, None, False, "stuck fault: the output is stuck_value"),
        ("stuck_value", float, unit, 0.0, f"value of a stuck {what}"),
        ("bias", float, unit, 0.0, "bias added to the reading"),
        ("drift_rate", float, drift_unit, 0.0, "drift added per second since the fault's start"),
        ("gain_error", float, "1", 0.0,
         f"relative gain error: reading = (1 + gain_error) {symbol} (-2: reversed)"),
        ("noise_rms", float, unit, 0.0, "RMS of extra Gaussian noise on the reading"),
        ("dropout", bool, None, False, "dropout: the reading is NaN"),
        ("saturation", float, unit, 0.0,
         "the reading is clipped to [-saturation, saturation] (0: no saturation)"),
        ("spike_size", float, unit, 0.0,
         "size of the spikes (outliers of random sign) added to the reading (0: none)"),
        ("spike_rate", float, "1/s", 0.0,
         "expected spikes per second (a spike at a step with probability spike_rate x step)"),
    )


#: FMU parameter suffix -> (kind, unit, neutral value, description) per accelerometer
SENSOR_FIELDS = _reading_fields("m/s2", "m/s3", "sensor", "a")
#: the same for the load cell (the plant's actuator_force output), in N
LOADCELL_FIELDS = _reading_fields("N", "N/s", "load cell", "F")
ACTUATOR_FIELDS = (
    ("fault_start", float, "s", 0.0, "start of the actuator fault window"),
    ("fault_end", float, "s", 0.0, "end of the actuator fault window (0: to the end)"),
    ("force_scale", float, "1", 1.0, "applied force = force_scale U (0: force lost)"),
    ("stuck", bool, None, False, "stuck actuator: the applied force is stuck_force"),
    ("stuck_force", float, "N", 0.0, "force of a stuck actuator"),
    ("fault_delay", float, "s", 0.0, "time delay of the applied force behind the command U"),
)
#: admissible ranges of the numeric fault parameters of the accelerometers and the
#: actuator (checked at initialisation)
FIELD_RANGES = {
    "fault_start": (0.0, 1e6), "fault_end": (0.0, 1e6), "stuck_value": (-1e3, 1e3),
    "bias": (-1e3, 1e3), "drift_rate": (-1e3, 1e3), "gain_error": (-100.0, 100.0),
    "noise_rms": (0.0, 1e3), "saturation": (0.0, 1e3), "spike_size": (0.0, 1e3),
    "spike_rate": (0.0, 1e6), "force_scale": (-10.0, 10.0), "stuck_force": (-1e9, 1e9),
    "fault_delay": (0.0, 10.0),
}
#: the load cell's: forces in N (the plant's admissible |U|, 1e9 N), rates in N/s
LOADCELL_RANGES = {**FIELD_RANGES, "stuck_value": (-1e9, 1e9), "bias": (-1e9, 1e9),
                   "drift_rate": (-1e9, 1e9), "noise_rms": (0.0, 1e9),
                   "saturation": (0.0, 1e9), "spike_size": (0.0, 1e9)}
MAX_DELAY_STEPS = 100_000


def _check_range(name: str, value: float, field: str, ranges=FIELD_RANGES) -> float:
    lo, hi = ranges[field]
    v = float(value)
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ParameterError(f"{name} = {v!r}: must be a finite number in [{lo:g}, {hi:g}]")
    return v


def _validate(fault, prefix: str, fields, ranges=FIELD_RANGES):
    """Every numeric field in its range, and a window that ends after it starts."""
    for name, kind, _, _, _ in fields:
        if kind is float:
            _check_range(f"{prefix}_{name}", getattr(fault, name), name, ranges)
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
    saturation: float = 0.0
    spike_size: float = 0.0
    spike_rate: float = 0.0

    _fields = SENSOR_FIELDS
    _ranges = FIELD_RANGES

    @property
    def configured(self) -> bool:
        return bool(self.stuck or self.dropout or self.bias or self.drift_rate
                    or self.gain_error or self.noise_rms or self.saturation or self.spike_size)

    def validate(self, prefix: str) -> "SensorFault":
        _validate(self, prefix, self._fields, self._ranges)
        if (self.spike_size > 0) != (self.spike_rate > 0):
            raise ParameterError(
                f"{prefix}_spike_size = {self.spike_size!r}, {prefix}_spike_rate = "
                f"{self.spike_rate!r}: a spike fault needs both > 0 (the size and the expected "
                "spikes per second), and neither without the other")
        return self


class LoadCellFault(SensorFault):
    """The fault of the actuator's load cell (its reading of the applied force, N)."""

    _fields = LOADCELL_FIELDS
    _ranges = LOADCELL_RANGES

    def validate(self, prefix: str = "loadcell") -> "LoadCellFault":
        return super().validate(prefix)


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


class _DrawStream:
    """The draws of one seeded generator, made :attr:`BLOCK` at a time into a buffer made
    once (no allocation per step). Standard normal or uniform on [0, 1). Plain data (the
    generator, the buffer, the position), so the FMU state copies it exactly."""

    BLOCK = 4096

    def __init__(self, entropy, normal: bool):
        self._rng = np.random.default_rng(entropy)
        self._normal = normal
        self._buf = np.empty(self.BLOCK)
        self._pos = self.BLOCK

    def next(self) -> float:
        if self._pos >= self.BLOCK:
            if self._normal:
                self._rng.standard_normal(out=self._buf)
            else:
                self._rng.random(out=self._buf)
            self._pos = 0
        v = self._buf[self._pos]
        self._pos += 1
        return v


class FaultInjector:
    """Applies the configured faults, step by step, without allocating in the loop.

    :meth:`corrupt_measurements` acts on the four measured accelerations and
    :meth:`corrupt_load_cell` on the load cell's reading, both at the end of a
    step (time t + h); :meth:`actuate` on the command U held over [t, t + h].
    ``active`` holds the flag bits acting at the last step, ``acted`` their OR
    over the run.

    Random streams, all seeded with ``seed`` (the plant's ``noise_seed``): the
    accelerometers' extra noise (one generator for the four), the load cell's
    extra noise, and one stream of spikes per reading (seeded also with its
    index, 1-4 the accelerometers, 5 the load cell). A stream draws only while
    its fault acts.
    """

    def __init__(self, sensors: list[SensorFault] | None = None,
                 actuator: ActuatorFault | None = None, seed: int = 0,
                 loadcell: LoadCellFault | None = None):
        self.sensors = list(sensors or [SensorFault() for _ in range(N_SENSORS)])
        if len(self.sensors) != N_SENSORS:
            raise ParameterError(f"expected {N_SENSORS} sensor faults, got {len(self.sensors)}")
        for i, s in enumerate(self.sensors):
            s.validate(f"sensor{i + 1}")
        self.actuator = (actuator or ActuatorFault()).validate()
        self.loadcell = (loadcell or LoadCellFault()).validate()
        readings = self.sensors + [self.loadcell]
        self.enabled = any(r.configured for r in readings) or self.actuator.configured
        seed = int(seed) & 0xFFFFFFFF
        self._rng = np.random.default_rng([seed, 0xFA17])
        self._noise = np.zeros((0, N_SENSORS))
        self._noise_pos = 0
        self._loadcell_noise = (_DrawStream([seed, 0xFA17, LOADCELL + 1], normal=True)
                                if self.loadcell.noise_rms else None)
        self._spikes = [_DrawStream([seed, 0x5B1CE, i + 1], normal=False) if r.spike_size
                        else None for i, r in enumerate(readings)]
        self._delay_buf: np.ndarray | None = None
        self._delay_pos = 0
        self.active = 0
        self.acted = 0
        self.sensor_active = 0
        self.actuator_active = 0
        self.loadcell_active = 0

    def _next_noise(self) -> np.ndarray:
        if self._noise_pos >= len(self._noise):
            self._noise = self._rng.standard_normal((4096, N_SENSORS))
            self._noise_pos = 0
        n = self._noise[self._noise_pos]
        self._noise_pos += 1
        return n

    def _spike(self, i: int, f: SensorFault, dt: float) -> float:
        """+-spike_size with probability spike_rate dt (each sign half of it), else 0."""
        p = f.spike_rate * dt
        if not 0.0 < p <= 1.0:
            raise ParameterError(
                f"{READINGS[i]}_spike_rate = {f.spike_rate!r}: at most one spike a step, "
                f"spike_rate x step ({dt!r} s) = {p!r} must be in (0, 1]")
        u = self._spikes[i].next()
        if u >= p:
            return 0.0
        return f.spike_size if u < 0.5 * p else -f.spike_size

    def _reading(self, i: int, f: SensorFault, t: float, dt: float, v: float,
                 noise: float) -> float:
        """Reading ``i`` under its fault ``f`` at time ``t`` in the window: ``v`` the value
        without the fault, ``noise`` a standard normal draw (used with noise_rms)."""
        if f.dropout:
            return math.nan
        if f.stuck:
            v = f.stuck_value
        else:
            v = (1.0 + f.gain_error) * v + f.bias + f.drift_rate * (t - f.fault_start)
            if f.noise_rms:
                v += f.noise_rms * noise
            if f.spike_size:
                v += self._spike(i, f, dt)
        if f.saturation:
            v = min(max(v, -f.saturation), f.saturation)
        return v

    def _update_flags(self) -> None:
        self.active = self.sensor_active | self.actuator_active | self.loadcell_active
        self.acted |= self.active

    def corrupt_measurements(self, t: float, acc: np.ndarray, dt: float = 0.0) -> int:
        """Apply the sensor faults acting at time ``t`` to ``acc`` (4,) in place; ``dt``
        the step (s), needed by a spike fault (probability spike_rate dt per step)."""
        flags = 0
        noise = None
        for i in range(N_SENSORS):
            f = self.sensors[i]
            if not f.configured or not _in_window(t, f.fault_start, f.fault_end):
                continue
            flags |= 1 << i
            n = 0.0
            if f.noise_rms and not (f.dropout or f.stuck):
                if noise is None:
                    noise = self._next_noise()
                n = noise[i]
            acc[i] = self._reading(i, f, t, dt, acc[i], n)
        self.sensor_active = flags
        self._update_flags()
        return flags

    def corrupt_load_cell(self, t: float, force: float, dt: float = 0.0) -> float:
        """The load cell's reading at time ``t`` of the applied ``force`` (N); ``dt`` as for
        :meth:`corrupt_measurements`. The force on the structure is not touched."""
        f = self.loadcell
        if not f.configured or not _in_window(t, f.fault_start, f.fault_end):
            self.loadcell_active = 0
            self._update_flags()
            return force
        n = (self._loadcell_noise.next() if f.noise_rms and not (f.dropout or f.stuck)
             else 0.0)
        out = self._reading(LOADCELL, f, t, dt, force, n)
        self.loadcell_active = LOADCELL_BIT
        self._update_flags()
        return out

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
#: kind -> (field, takes a value); the load cell's kinds are the accelerometers'
_SENSOR_KINDS = {"stuck": ("stuck_value", True), "bias": ("bias", True),
                 "drift": ("drift_rate", True), "gain": ("gain_error", True),
                 "noise": ("noise_rms", True), "dropout": (None, False),
                 "saturate": ("saturation", True), "spike": ("spike_size", True),
                 "spike_rate": ("spike_rate", True)}
_ACTUATOR_KINDS = {"scale": ("force_scale", True), "loss": ("force_scale", True),
                   "stuck": ("stuck_force", True), "delay": ("fault_delay", True)}
#: kinds whose value must be > 0 (0 would mean no fault), with the unit of the value
_POSITIVE = {"saturate": ("m/s2", "N"), "spike": ("m/s2", "N"), "spike_rate": ("Hz", "Hz")}
_TARGETS = ("sensor1, sensor2, sensor3 (floors), sensor4 (damper mass), loadcell (the "
            "actuator's load cell), actuator")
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
    ranges = FIELD_RANGES
    if target == "actuator":
        prefix, kinds = "actuator", _ACTUATOR_KINDS
    elif target == "loadcell":
        prefix, kinds, ranges = "loadcell", _SENSOR_KINDS, LOADCELL_RANGES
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
        if kind in _POSITIVE and math.isfinite(v) and v <= 0:
            unit = _POSITIVE[kind][target == "loadcell"]
            raise ParameterError(f"--fault {spec!r}: {kind}={value} ({name}) must be > 0 {unit}"
                                 + (", the reading clipped to [-R, R]" if kind == "saturate" else ""))
        _check_range(f"--fault {spec!r}: {kind} ({name})", v, field, ranges)
        if name in out:
            raise ParameterError(f"--fault {spec!r}: {kind} given twice")
        out[name] = v
        if kind == "stuck":
            out[f"{prefix}_stuck"] = True
    size, rate = f"{prefix}_spike_size" in out, f"{prefix}_spike_rate" in out
    if size and not rate:
        raise ParameterError(f"--fault {spec!r}: spike=SIZE needs its rate, spike_rate=HZ "
                             f"(expected spikes per second), e.g. {target}:spike=5,spike_rate=2")
    if rate and not size:
        raise ParameterError(f"--fault {spec!r}: spike_rate without spike=SIZE (the size of "
                             f"the spikes), e.g. {target}:spike=5,spike_rate=2")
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
    """Names of the fault targets in a flag word (``sensor1`` ... ``actuator``, ``loadcell``)."""
    names = [f"sensor{i + 1}" for i in range(N_SENSORS) if flags & (1 << i)]
    if flags & ACTUATOR_BIT:
        names.append("actuator")
    if flags & LOADCELL_BIT:
        names.append("loadcell")
    return names
