"""Safe-mode supervisor of an active mass damper controller (any control law).

An active mass damper that fails safe is a passive tuned mass damper: with
U = 0 the damper mass on its spring and dashpot is the TMD it was designed
as (eq. 4). :class:`SafetySupervisor` sits between a control law and the
actuator. Each step it takes the law's command U, the estimator's health
alarm and the signals it checks itself, and returns the force to apply.

It switches to the safe mode, once, with a reason, when

* the estimator reports an alarm (``REASON_ESTIMATOR``),
* an input of the controller is non-finite or out of its range
  (``REASON_INPUT``; the controller holds the input's last valid value),
* the command U is non-finite (``REASON_COMMAND``),
* |U| stays above ``force_alarm`` for ``hold_time`` (``REASON_FORCE``),
* |x_4| (the damper stroke) stays above ``stroke_alarm`` for ``hold_time``
  (``REASON_STROKE``),
* |S| (a sliding surface, if the law has one) stays above ``surface_alarm``
  for ``hold_time`` (``REASON_SURFACE``: the surface grows instead of being
  reached),
* the actuator's load cell disagrees with the command (``REASON_ACTUATOR``,
  :class:`ActuatorMonitor`: a lost, stuck or late actuator).

In the safe mode the actuator lets go gradually while it sheds the damper's
surplus motion: from the switch at t_s,

    U(t) = f(t) [U_switch - c_s dx_4/dt],   f = max(0, 1 - (t - t_s)/ramp_time)

(after an actuator fault, ``REASON_ACTUATOR``, over ``actuator_ramp_time``
and with c_s = 0: a faulty actuator is not asked to brake)

U_switch the last force applied (so U has no step), c_s (``safe_damping``) a
pure damper between floor 3 and the damper mass, which can only take energy
out. After ``ramp_time`` U stays 0: the passive TMD. With c_s = 0 this is a
linear ramp from the last U to 0. The brake is what keeps a switch in the
middle of the strong motion within 5 % of the passive TMD (docs/safety.md):
the active damper moves about five times as far as the TMD, and released
without braking it hands that energy back to the structure.

By default the mode is latched: only :meth:`reset` (the master's reset input)
returns to active control, so the loop never chatters between modes. Optionally
(``recovery_time`` t_r > 0; off by default, docs/safety.md says why) a switch for a
recoverable reason (``RECOVERABLE``: the estimator's alarm, a refused input; never
the actuator, the command or a held alarm) is undone once every check has been
clean for t_r without a break: from that instant t_c the law's command U_law is
faded back in over ``ramp_time``,

    U(t) = (1 - g) U_c + g U_law,   g = min(1, (t - t_c)/ramp_time)

U_c the force applied at t_c (``MODE_RECOVER``; every check of active control
runs during it, and a failing one switches again at once). The clean time is the
hysteresis: a fault that comes and goes faster than t_r keeps the safe mode.
Whatever happens, the returned force is finite and |U| <= ``force_limit``.

Modes: ``MODE_ACTIVE`` 0, ``MODE_RAMP`` 1 (ramping to 0), ``MODE_SAFE`` 2
(U = 0, the passive TMD), ``MODE_RECOVER`` 3 (ramping back to active control).

:class:`GapBridge` is the controllers' input guard in time: a missing or refused
sample is bridged by the law's own prediction (held value) for ``bridge_time``
before it is reported here as a fault (``REASON_INPUT``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .parameters import ParameterError
from .simulation import Actuator

MODE_ACTIVE, MODE_RAMP, MODE_SAFE, MODE_RECOVER = 0, 1, 2, 3
REASON_ESTIMATOR = 1
REASON_INPUT = 2
REASON_COMMAND = 4
REASON_FORCE = 8
REASON_STROKE = 16
REASON_SURFACE = 32
REASON_ACTUATOR = 64
REASON_NAMES = {REASON_ESTIMATOR: "estimator health alarm",
                REASON_INPUT: "non-finite or out-of-range controller input",
                REASON_COMMAND: "non-finite control command",
                REASON_FORCE: "commanded force beyond force_alarm for hold_time",
                REASON_STROKE: "damper stroke beyond stroke_alarm for hold_time",
                REASON_SURFACE: "sliding surface beyond surface_alarm for hold_time",
                REASON_ACTUATOR: "actuator force (load cell) differs from the command"}
#: the reasons a switch may be undone with ``recovery_time`` (a fault of the data that can
#: clear); a faulty actuator, a non-finite command or a held force, stroke or surface alarm
#: (the law itself misbehaving) always latch
RECOVERABLE = REASON_ESTIMATOR | REASON_INPUT
#: s, the controllers' default ``bridge_time``: a refused sample is bridged by prediction
#: this long before it is a fault (50 steps at 1 kHz; the estimator's health_max_refused
#: is set to match, docs/safety.md)
BRIDGE_TIME = 0.05


#: alarm thresholds for the paper's AMD (the controller FMU's defaults): about twice the
#: largest |U| (2.9 MN), |x_4| (1.56 m) and five times the largest |S| (0.38 m/s) of the
#: fault-free runs over five records at 490 Gal (docs/safety.md)
PAPER_AMD_ALARMS = {"force_alarm": 8.0e6, "stroke_alarm": 3.0, "surface_alarm": 2.0}

#: the LQG FMU's alarm thresholds: no force alarm (math.inf: off; a user may set one).
#: Its command before the clip is -K times the filter's estimate, a linear function of
#: the response, so any threshold in newtons is passed by a strong enough record: at 1 MN /
#: 0.7 m and 490 Gal the shipped design commands 9.4 MN on S00E, 18.6 MN on ELC180 and up to
#: 69.4 MN on FEMA P695 far-field records, and the 40 MN alarm it had switched it to the TMD
#: on 4 of the 44 (docs/safety.md). A runaway it was to catch cannot happen: the filter is
#: stable (estimator spectral radius < 1) and fed range-checked measurements, so its state
#: and the command are bounded; the faults that corrupt them are the estimator's health
#: alarm's, the load cell's and the input guard's (every LQG fault case is caught by one of
#: those). The stroke alarm on the filter's x_4 stays.
LQG_ALARMS = {"force_alarm": math.inf, "stroke_alarm": 3.0}
#: the MPC FMU's: the LQG's (its QP bounds the command by the force limit, so a force
#: alarm would watch nothing; the stroke alarm on the filter's x_4 stays)
MPC_ALARMS = dict(LQG_ALARMS)

#: the safe mode's release (controller FMU parameters), measured in docs/safety.md: a
#: braked release over 1 s for the paper's default MRSMC gains, whose damper strokes about
#: five times as far as the TMD's (released mid-earthquake it must shed that energy), and a
#: fast release without brake for the practical MRSMC gains (force and stroke limited,
#: issue 10) and the LQG, which leave the damper near a TMD's motion: there a brake fed by
#: a faulty estimate hurts
SAFE_MODE_BRAKED = {"ramp_time": 1.0, "safe_damping_ratio": 1.0}
SAFE_MODE_RELEASE = {"ramp_time": 0.05, "safe_damping_ratio": 0.0}
#: MRSMC gain set -> its safe mode (the controller FMU's defaults are the "default" set's)
#: the practical MRSMC (force and stroke limited) has no force alarm either (0: off), for
#: the LQG's reason: its command before the clip grows with the response, and fault free
#: it passed the 8 MN alarm on 27 of 90 training cases of the risk protocol (every 5th
#: training record at its nine stripes; up to 46 MN at the top stripe, docs/safety.md).
#: A runaway law is the surface alarm's (|S| held beyond surface_alarm), the applied force
#: is clipped to the force limit, and the load cell checks the actuator
#: It also runs with the do-no-harm governor (:class:`HarmGovernor`, its defaults), which
#: on the risk protocol's training records lifted its peak-drift share at most 1.05 x the
#: TMD's from 68 to 82 % at an unchanged median drift (docs/controllers.md, "Do no harm")
PRACTICAL_MRSMC_SAFETY = {**SAFE_MODE_RELEASE, "force_alarm": 0.0, "do_no_harm": True}
SAFE_MODE_FOR_GAINS = {"default": SAFE_MODE_BRAKED, "practical": PRACTICAL_MRSMC_SAFETY}
#: the controller FMUs' parameters of the load-cell check, named and valued as the plant's
LOAD_CELL_PARAMETERS = ("actuator_delay", "actuator_lag", "actuator_force_limit")


#: s, the largest recovery_time and bridge_time (the guard's rules: amd_guard)
MAX_RECOVERY_TIME = 600.0
MAX_BRIDGE_TIME = 1.0


def describe_reason(bits: int) -> str:
    return "; ".join(text for b, text in REASON_NAMES.items() if bits & b) or "none"


@dataclass(frozen=True)
class SupervisorSettings:
    """Thresholds (inf: check off) and the ramp; defaults and their basis in docs/safety.md."""

    ramp_time: float = 1.0          # s, U -> 0 (with the brake) linearly
    safe_damping: float = 0.0       # N s/m, c_s of the braking force -c_s dx_4/dt
    hold_time: float = 0.05         # s a force, stroke or surface alarm must persist
    force_limit: float = math.inf   # N, |U| clipped to it always
    actuator_ramp_time: float = 0.05  # s, the ramp after an actuator fault (no brake)
    force_alarm: float = math.inf   # N
    stroke_alarm: float = math.inf  # m
    surface_alarm: float = math.inf  # unit of the law's surface (m/s for the MRSMC)
    #: s every check must stay clean before a recoverable switch is undone; 0: latched (off)
    recovery_time: float = 0.0

    def validate(self) -> "SupervisorSettings":
        if not (math.isfinite(self.safe_damping) and self.safe_damping >= 0):
            raise ParameterError(f"safe_damping = {self.safe_damping!r}: must be a finite "
                                 "number >= 0 (N s/m)")
        for name in ("ramp_time", "hold_time", "actuator_ramp_time"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 <= v <= 60):
                raise ParameterError(f"{name} = {v!r}: must be a finite number of seconds "
                                     "in [0, 60]")
        if not (math.isfinite(self.recovery_time) and 0 <= self.recovery_time <= MAX_RECOVERY_TIME):
            raise ParameterError(f"recovery_time = {self.recovery_time!r}: must be a finite "
                                 f"number of seconds in [0, {MAX_RECOVERY_TIME:g}] (0: latched)")
        for name in ("force_limit", "force_alarm", "stroke_alarm", "surface_alarm"):
            v = getattr(self, name)
            if not v > 0:
                raise ParameterError(f"{name} = {v!r}: must be > 0 (inf: off)")
        return self


class SafetySupervisor:
    """The latch (or the hysteresis of ``recovery_time``), the ramps and the checks of the
    module docstring (no allocation per step)."""

    def __init__(self, settings: SupervisorSettings | None = None):
        self.settings = (settings or SupervisorSettings()).validate()
        self.recoveries = 0           # returns to active control begun (recovery_time)
        self.reset()

    def reset(self) -> None:
        """Back to active control (the master's reset); clears the timers."""
        self.mode = MODE_ACTIVE
        self.reason = 0
        self.detail = ""
        self.switched_at: float | None = None
        self._U_switch = 0.0
        self.ramp_in_use = self.settings.ramp_time      # s, the ramp of this switch
        self.brake_in_use = self.settings.safe_damping  # N s/m, its brake (0: none)
        self.U = 0.0
        self._over = [0.0, 0.0, 0.0]      # time spent beyond force, stroke, surface alarms
        self._pending = 0
        self._pending_detail = ""
        self._unclean = False             # a check that did not pass this step (no fault)
        self.clean_time = 0.0             # s every check has been clean in the safe mode
        self.recoverable = False          # this switch may be undone (recovery_time)
        self.recovered_at: float | None = None   # start of the ramp back (MODE_RECOVER)
        self._U_recover = 0.0             # U_c: the force applied at that start

    def flag(self, reason: int, detail: str) -> None:
        """Report a fault found outside :meth:`apply` (e.g. a refused input); acted on at
        the next :meth:`apply`."""
        if not self._pending:
            self._pending_detail = detail
        self._pending |= reason

    def note_unclean(self) -> None:
        """Report a check that failed without being a fault (a refused input bridged by
        :class:`GapBridge`): no fault, but this step is not clean for ``recovery_time``."""
        self._unclean = True

    def apply(self, t: float, dt: float, U: float, health_alarm: bool = False,
              stroke: float = 0.0, surface: float = 0.0, force: float | None = None,
              stroke_rate: float = 0.0) -> float:
        """The force to apply at time ``t`` (the end of the step of length ``dt``) for the
        law's command ``U``; ``force`` (default ``U``) is the command checked against
        ``force_alarm`` (e.g. the law's force before its own limits)."""
        s = self.settings
        if force is None:
            force = U
        mode = self.mode
        if mode == MODE_ACTIVE or mode == MODE_RECOVER:
            reason, detail = self._pending, self._pending_detail
            if health_alarm:
                reason |= REASON_ESTIMATOR
                detail = detail or "the estimator's health_alarm is set"
            if not (math.isfinite(U) and math.isfinite(force)):
                reason |= REASON_COMMAND
                detail = detail or f"U = {U!r}"
            # the three held alarms, without building a tuple per step
            if self._beyond(0, force, s.force_alarm, dt):
                reason |= REASON_FORCE
                detail = detail or self._held_detail(0, "|U|", force, s.force_alarm)
            if self._beyond(1, stroke, s.stroke_alarm, dt):
                reason |= REASON_STROKE
                detail = detail or self._held_detail(1, "|x_4|", stroke, s.stroke_alarm)
            if self._beyond(2, surface, s.surface_alarm, dt):
                reason |= REASON_SURFACE
                detail = detail or self._held_detail(2, "|S|", surface, s.surface_alarm)
            self._pending = 0
            self._unclean = False
            if reason:
                if reason & REASON_ACTUATOR:
                    self.ramp_in_use, self.brake_in_use = s.actuator_ramp_time, 0.0
                else:
                    self.ramp_in_use, self.brake_in_use = s.ramp_time, s.safe_damping
                self.mode = MODE_RAMP if self.ramp_in_use > 0 else MODE_SAFE
                self.reason = reason
                self.detail = detail
                self.switched_at = t
                self._U_switch = self.U        # the last force applied: no step in U
                self.recoverable = s.recovery_time > 0 and not (reason & ~RECOVERABLE)
                self.clean_time = 0.0
                self.recovered_at = None
            elif mode == MODE_ACTIVE:
                self.U = self.limit(U)
                return self.U
            else:                              # ramping back: g from 0 to 1 over ramp_time
                g = (t - self.recovered_at) / s.ramp_time if s.ramp_time > 0 else 1.0
                if g >= 1.0:
                    self.mode = MODE_ACTIVE
                    self.U = self.limit(U)
                else:
                    self.U = self.limit((1.0 - g) * self._U_recover + g * self.limit(U))
                return self.U
        elif self.recoverable:
            self._watch(t, dt, U, force, health_alarm, stroke, surface)
            if self.mode == MODE_RECOVER or self.mode == MODE_ACTIVE:
                return self.U               # U_c (g = 0), or the law's (ramp_time 0)
        if self.mode == MODE_RAMP:
            elapsed = t - self.switched_at
            frac = 1.0 - elapsed / self.ramp_in_use if self.ramp_in_use > 0 else 0.0
            if frac <= 0.0:
                self.mode = MODE_SAFE
                self.U = 0.0
            else:
                brake = -self.brake_in_use * stroke_rate if math.isfinite(stroke_rate) else 0.0
                self.U = self.limit(frac * (self._U_switch + brake))
            return self.U
        self.U = 0.0
        return 0.0

    def _watch(self, t: float, dt: float, U: float, force: float, health_alarm: bool,
               stroke: float, surface: float) -> None:
        """In the safe mode of a recoverable switch: the clean time, and the start of the
        ramp back once it reaches ``recovery_time``. Clean: no flag and no bridged refusal,
        no health alarm, a finite command, |U|, |x_4|, |S| within their alarms (at this
        instant: their hold timers restart from 0 on the way back). A flag of a reason that
        is not recoverable (the load cell) makes the switch latch."""
        s = self.settings
        pending = self._pending
        if pending & ~RECOVERABLE:
            self.recoverable = False
        clean = not (pending or self._unclean or health_alarm) and (
            abs(force) <= s.force_alarm and abs(stroke) <= s.stroke_alarm
            and abs(surface) <= s.surface_alarm and math.isfinite(U))   # NaN: not <=
        self._pending = 0
        self._unclean = False
        self.clean_time = self.clean_time + dt if clean and self.recoverable else 0.0
        if self.clean_time >= s.recovery_time - 1e-12 and self.recoverable:
            self.mode = MODE_RECOVER
            self.recovered_at = t
            self.recoveries += 1
            self._U_recover = self.U          # the last force applied: no step in U
            self._over[0] = self._over[1] = self._over[2] = 0.0
            self.clean_time = 0.0
            if s.ramp_time <= 0:
                self.mode = MODE_ACTIVE
                self.U = self.limit(U)
            # else: g = 0 at this instant, U = U_c

    def _beyond(self, j: int, value: float, limit: float, dt: float) -> bool:
        """|value| above ``limit`` for ``hold_time`` (timer j); NaN compares False (it is
        the non-finite check's)."""
        if abs(value) > limit:
            self._over[j] += dt
            return self._over[j] >= self.settings.hold_time - 1e-12
        self._over[j] = 0.0
        return False

    def _held_detail(self, j: int, what: str, value: float, limit: float) -> str:
        return f"{what} = {abs(value):.4g} > {limit:.4g} for {self._over[j]:.3g} s"

    def limit(self, U: float) -> float:
        """U within +-force_limit; a non-finite U becomes 0."""
        if not math.isfinite(U):
            return 0.0
        lim = self.settings.force_limit
        return max(-lim, min(lim, U))


class GapBridge:
    """A missing or refused input sample bridged by prediction before it counts as a fault.

    A controller whose input is refused (non-finite or out of range: a sensor dropout, a
    lost estimate) goes on with its prediction: the Kalman filter's time update and its
    measurement update on the sensors still valid (LQG, MPC), the last valid estimate
    held (MRSMC). Each step it tells :meth:`refused` (at least one input refused) or
    :meth:`valid` (all inputs valid). With h the step, the gap

        g_k = g_k-1 + h  (a refused step),   g_k = 0  (a valid one)

    is the time since the last valid sample. A refused step is bridged while
    g <= ``bridge_time`` and is a fault (:meth:`refused` returns True: the controller
    flags ``REASON_INPUT`` to its :class:`SafetySupervisor`) once g > ``bridge_time``;
    ``bridge_time`` = 0: every refusal is a fault. At 1 kHz the default 0.05 s bridges up
    to 50 refused steps in a row and flags the 51st. Plain data (part of the FMU state);
    no allocation per step.
    """

    def __init__(self, bridge_time: float = BRIDGE_TIME):
        v = float(bridge_time)
        if not (math.isfinite(v) and 0 <= v <= MAX_BRIDGE_TIME):
            raise ParameterError(f"bridge_time = {bridge_time!r}: must be a finite number of "
                                 f"seconds in [0, {MAX_BRIDGE_TIME:g}] (0: every refused "
                                 "input is a fault)")
        self.bridge_time = v
        self.gap = 0.0          # s since the last valid sample
        self.steps = 0          # refused steps in a row

    def refused(self, dt: float) -> bool:
        """A step with a refused input; True if the gap is now longer than bridge_time."""
        self.gap += dt
        self.steps += 1
        return self.gap > self.bridge_time + 1e-12

    def valid(self) -> None:
        """A step with every input valid: the gap ends."""
        self.gap = 0.0
        self.steps = 0

    @property
    def bridging(self) -> bool:
        """A gap in progress that is not (yet) a fault."""
        return 0.0 < self.gap <= self.bridge_time + 1e-12


#: the load-cell check's tolerance: an alarm when |F_measured - F_expected| exceeds
#: LOAD_CELL_TOLERANCE + LOAD_CELL_FRACTION |F_expected| for hold_time (docs/safety.md)
LOAD_CELL_TOLERANCE = 1.0e5      # N, about 3 % of the 3 MN actuator
LOAD_CELL_FRACTION = 0.1
LOAD_CELL_HOLD_TIME = 0.02       # s


class ActuatorMonitor:
    """The actuator check of a real AMD: its load cell against the command.

    Each step the controller tells :meth:`command` the U it sends; an :class:`Actuator`
    with the configured delay, lag and force limit (the plant's, issue 10) turns it into
    the force the actuator should apply over the next step. :meth:`check` compares that
    with the load cell's reading of the force that did act (the plant's
    ``actuator_force``) and returns a reason text once the error has stayed above

        tolerance + fraction |F_expected|

    for ``hold_time``: a lost actuator (F = 0), a stuck one (F constant while U moves),
    one later than configured (the error grows with dU/dt). A non-finite reading counts
    as an error. With a healthy actuator and the plant's actuator settings the error is
    0 to rounding; the tolerance is for a real load cell's error and the master's
    one-step shift in a Jacobi scheme (dU over one step, kN). No allocation per step.
    """

    def __init__(self, delay: float = 0.0, lag: float = 0.0, force_limit: float = math.inf,
                 tolerance: float = LOAD_CELL_TOLERANCE, fraction: float = LOAD_CELL_FRACTION,
                 hold_time: float = LOAD_CELL_HOLD_TIME):
        if not (math.isfinite(tolerance) and tolerance > 0):
            raise ParameterError(f"load-cell tolerance = {tolerance!r}: must be a finite "
                                 "number > 0 (N)")
        if not (math.isfinite(fraction) and fraction >= 0):
            raise ParameterError(f"load-cell fraction = {fraction!r}: must be a finite "
                                 "number >= 0")
        self._model = Actuator(force_limit=force_limit, lag=lag, delay=delay)
        self.tolerance, self.fraction, self.hold_time = tolerance, fraction, hold_time
        self.expected = 0.0          # N, the force the last command should give
        self.error = 0.0             # N, |measured - expected| of the last check
        self._over = 0.0

    def check(self, measured: float, dt: float) -> str | None:
        """The load cell's reading of the force over the last step; a reason or None."""
        expected = self.expected
        error = abs(measured - expected)
        self.error = error
        if error <= self.tolerance + self.fraction * abs(expected):   # NaN: not <=
            self._over = 0.0
            return None
        self._over += dt
        if self._over < self.hold_time - 1e-12:
            return None
        return (f"load cell {measured:.4g} N against {expected:.4g} N expected for "
                f"{self._over:.3g} s")

    def command(self, U: float, dt: float) -> None:
        """The command sent for the next step."""
        self.expected = self._model.apply(U, dt)


@dataclass(frozen=True)
class HarmSettings:
    """The do-no-harm governor's settings (:class:`HarmGovernor`; docs/controllers.md, "Do
    no harm", for the values and what was measured with them)."""

    #: q at or below which the governor leaves the law's force alone (target alpha = 1)
    ratio_low: float = 0.9
    #: q at or above which it asks for ``alpha_min`` (linear in between)
    ratio_high: float = 1.05
    #: the smallest share of the law's force it leaves
    alpha_min: float = 0.3
    #: s, the time alpha takes to move by 1 (its rate limit, so U has no step)
    time_constant: float = 5.0
    #: m, the reference's RMS drift every story must reach before q is trusted
    rms_floor: float = 0.0005

    def validate(self) -> "HarmSettings":
        for name in ("ratio_low", "ratio_high", "alpha_min", "time_constant", "rms_floor"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ParameterError(f"harm_{name} = {v!r}: must be a finite number")
        if not 0 < self.ratio_low < self.ratio_high <= 10:
            raise ParameterError(f"harm_ratio_low = {self.ratio_low!r}, harm_ratio_high = "
                                 f"{self.ratio_high!r}: need 0 < low < high <= 10")
        if not 0 <= self.alpha_min <= 1:
            raise ParameterError(f"harm_alpha_min = {self.alpha_min!r}: must be in [0, 1]")
        if not 0 < self.time_constant <= 600:
            raise ParameterError(f"harm_time_constant = {self.time_constant!r}: must be in "
                                 "(0, 600] s")
        if not 0 < self.rms_floor <= 1:
            raise ParameterError(f"harm_rms_floor = {self.rms_floor!r}: must be in (0, 1] m")
        return self


class HarmGovernor:
    """Do no harm: scales a law's force by alpha while its drifts run above the TMD's.

    Each step it takes the estimated interstory drifts d_i of the building and the drifts
    r_i of a *passive reference*: the same structure with the damper left passive (U = 0,
    the TMD), driven by the measured a_g (the MRSMC's own reference model). With the
    running mean squares M_i = int_0^t d_i^2 and R_i = int_0^t r_i^2 (rectangle rule at the
    step ends), the harm ratio

        q(t) = max_i sqrt(M_i / R_i)

    is the largest ratio, over the stories, of the building's RMS drift so far to the one
    the TMD would have had; it is used once every story's reference RMS sqrt(R_i / t) has
    reached ``rms_floor`` (before that the target is 1). The target

        alpha* = clip((q_high - q) / (q_high - q_low), alpha_min, 1)

    is followed at a rate of at most 1 / ``time_constant`` per second, and the force sent
    is alpha U.

    What it guarantees, for any law and any input (tested on its own,
    tests/test_harm_governor.py):

    1. alpha_min <= alpha <= 1 and |alpha_k+1 - alpha_k| <= dt / time_constant;
    2. |alpha U| <= |U| with the sign of U: it never adds force or reverses it, so every
       limit the law keeps (force, stroke) still holds;
    3. if q <= q_low at every step so far (or the reference is still below its floor),
       alpha = 1: a law that does no harm in the RMS sense is passed bit for bit;
    4. once q >= q_high holds, alpha falls to alpha_min within (1 - alpha_min) x
       ``time_constant``;
    5. a non-finite drift (estimate or reference) is no number to trust: alpha falls as
       for q >= q_high, and ``refused`` counts the steps.

    What it does not guarantee: that the run ends with every story's peak or RMS drift
    at most the TMD's. The estimate and the reference model may be wrong; the force
    alpha_min U still acts; a peak already passed stays; and switching a law off abruptly
    leaves its part of the motion ringing (docs/controllers.md measures the
    alternatives: hard switch-off, tracking the reference, power clipping).
    """

    def __init__(self, settings: HarmSettings | None = None):
        self.settings = (settings or HarmSettings()).validate()
        self.reset()

    def reset(self) -> None:
        self.alpha = 1.0
        self.ratio = 0.0              # q, 0 until the reference passes its floor
        self.time = 0.0
        self.refused = 0
        self._M = [0.0, 0.0, 0.0]
        self._R = [0.0, 0.0, 0.0]

    def update(self, d1: float, d2: float, d3: float, r1: float, r2: float, r3: float,
               dt: float) -> float:
        """alpha after this step (end of a step of length ``dt``) for the estimated drifts
        d_i and the passive reference's r_i (m)."""
        s = self.settings
        M, R = self._M, self._R
        self.time += dt
        if not math.isfinite(d1 + d2 + d3 + r1 + r2 + r3):
            self.refused += 1
            target = s.alpha_min
        else:
            M[0] += d1 * d1 * dt
            M[1] += d2 * d2 * dt
            M[2] += d3 * d3 * dt
            R[0] += r1 * r1 * dt
            R[1] += r2 * r2 * dt
            R[2] += r3 * r3 * dt
            floor = s.rms_floor * s.rms_floor * self.time
            if R[0] > floor and R[1] > floor and R[2] > floor:
                q = math.sqrt(max(M[0] / R[0], M[1] / R[1], M[2] / R[2]))
                self.ratio = q
                target = (s.ratio_high - q) / (s.ratio_high - s.ratio_low)
                target = s.alpha_min if target < s.alpha_min else (1.0 if target > 1.0 else target)
            else:
                target = 1.0
        rate = dt / s.time_constant
        step = target - self.alpha
        if step > rate:
            step = rate
        elif step < -rate:
            step = -rate
        a = self.alpha + step
        self.alpha = s.alpha_min if a < s.alpha_min else (1.0 if a > 1.0 else a)
        return self.alpha
