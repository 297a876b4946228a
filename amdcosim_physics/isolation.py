"""Sensor-fault isolation: which accelerometer failed, and an estimator that does without it.

The generalised observer scheme of fault diagnosis (Frank 1990; Chen and Patton 1999,
ch. 3) with the estimator's own nonlinear filter: beside the UKF of all m
accelerometers (the *main* filter) run m reduced UKFs, filter j reading every
accelerometer except j (:meth:`.estimation.BoucWenUKF.mask_sensor`: the same model,
Bouc-Wen states, identified parameters and tuning, sensor j's row of R made
uninformative). A fault on sensor j enters every filter that reads sensor j and none
that does not, so filter j stays consistent while the others' innovations grow.
Strong motion is different: where the frame yields or the damper meets its end-stops
faster than the filter's parameters follow, the model is wrong for *every* sensor,
and all m + 1 filters become inconsistent together. The test therefore compares the
filters with each other rather than with a chi-square bound, which a yielding frame
exceeds anyway (docs/safety.md: the fault-free NIS reaches thousands of times its
bound in the protocol's top stripes).

With e_f the windowed mean NIS per measurement of filter f over the last W steps
(the sum of NIS_f over the sum of its degrees of freedom):

* the bank runs while the main filter is suspect, e_main > ``detect_level``. It is
  started from a snapshot of the main filter taken W to 2W steps earlier and replays
  the inputs since (a ring of 2W + 2 steps), so a fault that began before the
  suspicion is still outside the snapshot; it stops after 2W steps with e_main below
  ``detect_level``. In quiet and moderate motion it costs nothing but the snapshot;
* the candidate j* = argmin_j e_j over the reduced filters, the isolation ratio
  rho = min_(i != j*) e_i / e_j*;
* the evidence for j*, a one-sided CUSUM of the log ratio (Page 1954; Basseville and
  Nikiforov 1993, ch. 2): G <- max(0, G + ln(rho / ``isolation_ratio``)) while the
  main filter is suspect and the candidate stays j* (restarted from the step's own
  term when the candidate changes, 0 when the filter is no longer suspect). Sensor j*
  is isolated once G >= ``isolation_evidence``. A gross fault (rho of 10^3 to 10^9: a
  stuck, reversed or dead sensor in strong motion) is isolated within a few tens of
  steps; a short excursion of rho in fault-free strong motion (an end-stop impact
  loads floor 3 directly, so for some tens of milliseconds the filter without
  floor 3's accelerometer fits best) gathers less than the threshold. The main filter
  then takes over reduced filter j*'s state (it never saw the faulty readings) and
  continues masked;
* a reading missing (non-finite) for more than ``max_missing_steps`` consecutive steps
  is a failed sensor too (a shorter gap is bridged: the main filter predicts and the
  step counts as refused, as before);
* what no single sensor explains is model error, not a sensor fault, up to a level:
  e_main above ``alarm_level`` for ``hold_steps`` with no isolation under way
  (:attr:`unexplained`) replaces the health monitor's chi-square NIS test as the
  estimator's innovation alarm. It is set above the largest fault-free e_main of the
  calibration, so it catches gross inconsistencies (two failed sensors, a diverged
  filter) and leaves strong motion alone;
* one sensor is isolated at most: after that the remaining filter is watched by the
  ``alarm_level`` test above and the health monitor's state and parameter bounds;
* while the bank runs, for at most ``max_defer_steps`` from its start, and only while a
  candidate gathers evidence (G > 0; or in the first ``EARLY_STEPS``), the estimator
  defers the health monitor's bound and covariance alarms (:attr:`deferring`): a
  failed sensor drives the main filter's estimate out of its bounds within
  milliseconds (a floor accelerometer stuck at 0 in strong motion: 4 ms), while the
  windowed statistics need some hundred steps to name it; the isolation that follows
  replaces that estimate by the reduced filter's. An alarm still standing after the
  deferral is raised then (at most ``max_defer_steps`` late). Fault free, no bound or
  covariance alarm occurred in the calibration runs, so the deferral costs nothing
  there.

The thresholds are measured, not probabilities: ``benchmarks/isolation_calibration.py``
runs the fault-free loop over the risk protocol's training records at every stripe
and docs/safety.md states the margin chosen and the counts on the evaluation records.

No allocation per step while the bank is idle (the snapshot copies into preallocated
arrays); the whole object is deep-copied with the estimator for an FMU state.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .health import ALARM_COVARIANCE, ALARM_NIS, ALARM_OUT_OF_BOUNDS
from .parameters import ParameterError

SENSOR_LABELS = ("floor 1", "floor 2", "floor 3", "damper mass")
CAUSE_RESIDUAL, CAUSE_MISSING = 1, 2
#: steps after the bank's start during which the bound alarms wait even without evidence:
#: the windows of W steps take some tens of steps to show a fault (rho rose from 3 to 21
#: in the first 6 steps of a floor accelerometer stuck at 0, tests/test_isolation_core.py)
EARLY_STEPS = 30
CAUSE_NAMES = {CAUSE_RESIDUAL: "its residuals (the filter without it is the only "
                               "consistent one)",
               CAUSE_MISSING: "missing readings"}


@dataclass(frozen=True)
class IsolationSettings:
    """The bank's thresholds (defaults and their measured basis: docs/safety.md)."""

    enabled: bool = True
    window_steps: int = 200           # W, 0.2 s at 1 kHz
    detect_level: float = 3.0         # e_main above it: the bank runs
    isolation_ratio: float = 20.0     # the CUSUM's reference ratio rho_0
    isolation_evidence: float = 250.0  # G above it: the candidate is isolated
    hold_steps: int = 50              # consecutive steps of an unexplained inconsistency
    alarm_level: float = 1.0e5        # e_main above it, unexplained: the innovation alarm
    max_missing_steps: int = 50       # a reading missing longer than this: failed
    max_defer_steps: int = 500        # the longest deferral of the bound alarms (0.5 s)

    def validate(self) -> "IsolationSettings":
        for name in ("window_steps", "hold_steps", "max_missing_steps", "max_defer_steps"):
            v = getattr(self, name)
            if int(v) != v or not 1 <= v <= 1_000_000:
                raise ParameterError(f"isolation_{name} = {v!r}: must be a whole number "
                                     "in [1, 1e6]")
        for name in ("detect_level", "isolation_ratio", "alarm_level", "isolation_evidence"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(f"isolation_{name} = {v!r}: must be a finite number > 0")
        if self.isolation_ratio <= 1:
            raise ParameterError(f"isolation_isolation_ratio = {self.isolation_ratio!r}: "
                                 "must be > 1 (the filter without the failed sensor must "
                                 "stand out)")
        if self.alarm_level < self.detect_level:
            raise ParameterError(f"isolation_alarm_level = {self.alarm_level!r}: must be at "
                                 f"least isolation_detect_level = {self.detect_level!r}")
        return self


class _Window:
    """Windowed sums of NIS and degrees of freedom over the last W steps."""

    __slots__ = ("nis", "dof", "pos", "sum_nis", "sum_dof", "count")

    def __init__(self, W: int):
        self.nis = np.zeros(W)
        self.dof = np.zeros(W)
        self.reset()

    def reset(self) -> None:
        self.nis[:] = 0.0
        self.dof[:] = 0.0
        self.pos = 0
        self.sum_nis = self.sum_dof = 0.0
        self.count = 0

    def add(self, nis: float, dof: float) -> None:
        j = self.pos
        self.sum_nis += nis - self.nis[j]
        self.sum_dof += dof - self.dof[j]
        self.nis[j], self.dof[j] = nis, dof
        self.pos = j = (j + 1) % self.nis.shape[0]
        self.count += 1
        if j == 0:                                  # re-sum: no drift of the running sums
            self.sum_nis = float(self.nis.sum())
            self.sum_dof = float(self.dof.sum())

    @property
    def full(self) -> bool:
        return self.count >= self.nis.shape[0]

    @property
    def mean(self) -> float:
        """e: NIS per measurement over the window (0 before any measurement)."""
        return self.sum_nis / self.sum_dof if self.sum_dof > 0.5 else 0.0


def _step_filter(ukf, acc, a_g: float, U: float, dt: float) -> tuple[float, float]:
    """One step of ``ukf``; its (NIS, degrees of freedom) for the window (0, 0 if refused)."""
    dof = ukf.dof
    health = ukf.step(acc, a_g, U, dt)
    if health & 8 or not math.isfinite(ukf.nis):      # HEALTH_MEASUREMENT_REFUSED
        return 0.0, 0.0
    return float(ukf.nis), float(dof)


class SensorIsolation:
    """The bank of the module docstring around the estimator's main UKF.

    :meth:`step` replaces ``ukf.step`` for the main filter: it steps it, keeps the
    snapshots and the input ring, runs the reduced filters while the main one is
    suspect and decides. :attr:`isolated` is the failed accelerometer (0-based, -1:
    none), :attr:`isolated_at` its step.
    """

    def __init__(self, ukf, settings: IsolationSettings | None = None):
        from .estimation import BoucWenUKF
        self.settings = s = (settings or IsolationSettings()).validate()
        self.main = ukf
        self.m = m = ukf.n_acc
        W = int(s.window_steps)
        self.reduced = []
        for j in range(m):
            f = BoucWenUKF(ukf.model, ukf.settings)
            f.mask_sensor(j)
            self.reduced.append(f)
        self._snap = [BoucWenUKF(ukf.model, ukf.settings) for _ in range(2)]
        self._snap_step = [-1, -1]
        self._ring_size = 2 * W + 2
        self._inputs = np.zeros((self._ring_size, m + 3))   # acc, a_g, U, dt
        self._main_window = _Window(W)
        self._windows = [_Window(W) for _ in range(m)]
        self._missing = np.zeros(m, dtype=np.int64)
        self.steps = 0
        self.active = False
        self._quiet = 0
        self._candidate = -1
        self.evidence = 0.0            # G, the CUSUM of the current candidate
        self._gathering = 0            # steps since the bank started (0: idle or decided)
        self.isolated = -1
        self.isolated_at: int | None = None
        self.cause = 0
        self.ratio = 0.0
        self.activations = 0
        self.bank_steps = 0            # reduced-filter steps run (the bank's cost)
        self._over = 0
        #: e_main beyond alarm_level for hold_steps with no isolation under way
        self.unexplained = False
        self.unexplained_at: int | None = None

    # -- results ---------------------------------------------------------------
    @property
    def mask(self) -> int:
        """Bit j set: accelerometer j + 1 failed (the estimator's ``failed_sensors``)."""
        return 0 if self.isolated < 0 else 1 << self.isolated

    @property
    def deferring(self) -> bool:
        """The bank runs and has not decided, for at most max_defer_steps from its start,
        and a candidate is gathering evidence (G > 0) or the bank started less than
        ``EARLY_STEPS`` ago (its windows still mostly hold the readings of before): the
        estimator holds back its bound and covariance alarms (module docstring)."""
        n = self._gathering
        return 0 < n <= self.settings.max_defer_steps and (n <= EARLY_STEPS
                                                          or self.evidence > 0)

    @property
    def consistency(self) -> np.ndarray:
        """e of the main filter, then of each reduced filter (0 while it is idle)."""
        return np.array([self._main_window.mean] + [w.mean for w in self._windows])

    def describe(self) -> str:
        if self.isolated < 0:
            return "no failed sensor"
        return (f"sensor{self.isolated + 1} ({SENSOR_LABELS[self.isolated]}) failed, "
                f"isolated by {CAUSE_NAMES[self.cause]}")

    # -- the step ------------------------------------------------------------------
    def step(self, acc, a_g: float, U: float, dt: float) -> int:
        """The main filter's step with the readings ``acc`` (floors 1..3 and, if used, the
        damper) at the end of the step over which ``a_g`` and ``U`` were held; then the
        bank. Returns the main filter's health flags of this step."""
        s = self.settings
        k = self.steps
        main = self.main
        if s.enabled and k % s.window_steps == 0 and self.isolated < 0:
            slot = (k // s.window_steps) % 2
            self._snap[slot].copy_from(main)
            self._snap_step[slot] = k
        row = self._inputs[k % self._ring_size]
        row[:self.m] = acc[:self.m]
        row[self.m], row[self.m + 1], row[self.m + 2] = a_g, U, dt
        # missing readings, before the step: the step that finds a sensor failed already
        # updates on the others (no refusal, so no "no data" alarm of the health monitor)
        if s.enabled and self.isolated < 0 and not self.unexplained:
            for j in range(self.m):
                if math.isfinite(acc[j]):
                    self._missing[j] = 0
                else:
                    self._missing[j] += 1
                    if self._missing[j] > s.max_missing_steps:
                        main.mask_sensor(j)
                        self._isolate(j, CAUSE_MISSING, k + 1)     # at this step's end
                        break
        dof = main.dof
        health = main.step(acc, a_g, U, dt)
        refused = bool(health & 8) or not math.isfinite(main.nis)
        window = self._main_window
        window.add(0.0 if refused else float(main.nis), 0.0 if refused else dof)
        self.steps = k + 1
        if not s.enabled:
            return health
        e_main = window.mean
        self._watch(e_main)
        if self.isolated >= 0 or self.unexplained:      # the alarm is the safe mode's
            return health
        suspect = window.full and e_main > s.detect_level
        if not self.active:
            if suspect:
                self._activate()
        else:
            for j, f in enumerate(self.reduced):
                self._windows[j].add(*_step_filter(f, acc, a_g, U, dt))
            self.bank_steps += self.m
            self._quiet = 0 if suspect else self._quiet + 1
            if self._quiet >= 2 * s.window_steps:
                self.active = False
                self._gathering = 0
                self.evidence = 0.0
                self._candidate = -1
                return health
        if self.active:
            self._decide(suspect)
        return health

    def _watch(self, e_main: float) -> None:
        """The unexplained-inconsistency test (module docstring) on the main filter's
        windowed mean ``e_main``, paused while a candidate is being confirmed."""
        s = self.settings
        if e_main > s.alarm_level and self.evidence == 0.0:
            self._over += 1
            if self._over >= s.hold_steps and not self.unexplained:
                self.unexplained = True
                self.unexplained_at = self.steps
        else:
            self._over = 0

    def _activate(self) -> None:
        """Start the reduced filters from the older snapshot and replay the inputs since."""
        s = self.settings
        older = 0 if self._snap_step[0] <= self._snap_step[1] else 1
        if self._snap_step[older] < 0:
            older = 1 - older
        start = self._snap_step[older]
        if start < 0:
            return
        for j, f in enumerate(self.reduced):
            f.copy_from(self._snap[older])
            f.mask_sensor(j)
            w = self._windows[j]
            w.reset()
            for k in range(start, self.steps):
                row = self._inputs[k % self._ring_size]
                w.add(*_step_filter(f, row[:self.m], row[self.m], row[self.m + 1],
                                    row[self.m + 2]))
            self.bank_steps += self.steps - start
        self.active = True
        self._quiet = 0
        self.activations += 1

    def _decide(self, suspect: bool) -> None:
        s = self.settings
        e = [w.mean for w in self._windows]
        best = int(np.argmin(e))
        other = min(e[i] for i in range(self.m) if i != best)
        self.ratio = other / e[best] if e[best] > 0 else 0.0
        self._gathering += 1
        if not (suspect and self.ratio > 0):
            self.evidence = 0.0
            self._candidate = -1
            return
        term = math.log(self.ratio / s.isolation_ratio)
        if best == self._candidate:
            self.evidence = max(0.0, self.evidence + term)
        else:
            self._candidate, self.evidence = best, max(0.0, term)
        if self.evidence >= s.isolation_evidence:
            self.main.copy_from(self.reduced[best])     # never saw the faulty readings
            self._isolate(best, CAUSE_RESIDUAL)

    def _isolate(self, j: int, cause: int, at: int | None = None) -> None:
        # the main filter's window restarts with the filter of the remaining sensors
        self._main_window.reset()
        self._over = 0
        self.isolated = j
        self.isolated_at = self.steps if at is None else at
        self.cause = cause
        self.active = False
        self._gathering = 0


def health_bits(bits: int, isolation: SensorIsolation) -> int:
    """The health monitor's alarm ``bits`` as the estimator reports them with the bank
    (module docstring): the chi-square NIS bit replaced by the unexplained-inconsistency
    test, the bound and covariance bits held back while the bank is deferring. Without
    the bank (disabled) the bits are the monitor's."""
    if not isolation.settings.enabled:
        return bits
    bits &= ~ALARM_NIS
    if isolation.deferring:
        bits &= ~(ALARM_OUT_OF_BOUNDS | ALARM_COVARIANCE)
    if isolation.unexplained:
        bits |= ALARM_NIS
    return bits
