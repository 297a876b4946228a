"""Estimator health: does the filter's estimate still mean something?

A Kalman filter whose model matches the plant produces innovations nu_k with
covariance S_k, and the normalised innovation squared NIS_k = nu_k' S_k^-1 nu_k
is chi-square distributed with m_k degrees of freedom (m_k measurements used
at step k). Over a window of W steps, the sum of NIS is (for independent
innovations) chi-square with sum(m_k) degrees of freedom. :class:`HealthMonitor`
tests that sum against the upper chi-square quantile of a chosen false-alarm
probability, and adds the checks a filter can fail without a large innovation:

==== ======================= ==========================================================
bit  name                    condition
==== ======================= ==========================================================
1    ``ALARM_NIS``           windowed NIS sum above its chi-square bound (test below)
2    ``ALARM_COVARIANCE``    a covariance diagonal non-finite, negative, or a state std
                             above its physical bound (``max_state_std``), or the
                             covariance repaired more than ``max_repairs`` times in a row
4    ``ALARM_NON_FINITE``    a non-finite estimate or NIS
8    ``ALARM_OUT_OF_BOUNDS`` an estimate outside its physical bounds (displacement,
                             velocity, |z| beyond 1.5 times the Bouc-Wen bound of the
                             estimated A, beta, gamma, parameters beyond
                             ``parameter_factor`` times or below 1/``parameter_factor``
                             of their nominal values)
16   ``ALARM_NO_DATA``       ``max_refused`` consecutive steps with refused measurements
==== ======================= ==========================================================

The chi-square bound is Wilson and Hilferty's cube-root normal approximation of
the quantile (relative error below 1e-3 for the hundreds of degrees of
freedom of a window), so the core needs no SciPy for it. The sliding sum is
kept in a ring buffer (no allocation per step). The test starts once the first
window is full (plus ``warmup_steps``, 0 by default).

The filter's NIS is not chi-square: in quiet motion its mean is 4.5 to 5.2
for m = 6 (the eq. 18 pseudo-observation is computed from the filter's own
posterior, so it is not independent), and during strong motion, while the
parameters converge, the filter is overconfident: over fault-free runs of
five records at 490 Gal the 0.2 s window mean reached 23, 3.2 times the
chi-square bound of probability 1e-6 (7.23). The bound is therefore
multiplied by ``nis_inflation`` = 5: an empirical threshold, 1.56 times the
worst fault-free window measured (docs/safety.md), no longer a probability.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

from .dynamics import njit
from .parameters import ParameterError

ALARM_NIS = 1
ALARM_COVARIANCE = 2
ALARM_NON_FINITE = 4
ALARM_OUT_OF_BOUNDS = 8
ALARM_NO_DATA = 16
ALARM_NAMES = {ALARM_NIS: "innovation (windowed NIS) beyond its chi-square bound",
               ALARM_COVARIANCE: "covariance not sane",
               ALARM_NON_FINITE: "non-finite estimate",
               ALARM_OUT_OF_BOUNDS: "estimate outside its physical bounds",
               ALARM_NO_DATA: "measurements refused for too long"}


@njit(cache=True)
def _state_checks(x, P, parameters, nominal, n_exponent, max_var, max_displacement,
                  max_velocity, factor):
    """Alarm bits 2, 4, 8 of the module docstring for one estimate (no allocation)."""
    bits = 0
    for i in range(8):
        d = P[i, i]
        if not math.isfinite(d) or d < 0.0 or d > max_var:
            bits |= ALARM_COVARIANCE
    for i in range(11):
        if not math.isfinite(x[i]):
            bits |= ALARM_NON_FINITE
    for i in range(4):
        if abs(x[i]) > max_displacement or abs(x[4 + i]) > max_velocity:
            bits |= ALARM_OUT_OF_BOUNDS
    for j in range(7):
        if not math.isfinite(parameters[j]):
            bits |= ALARM_NON_FINITE
        elif nominal[j] != 0.0:          # a zero nominal (beta or gamma = 0) stays 0
            r = parameters[j] / nominal[j]
            if not (1.0 / factor <= r <= factor):
                bits |= ALARM_OUT_OF_BOUNDS
    shape = parameters[5] + parameters[6]
    if shape > 0 and parameters[4] > 0:
        ratio = parameters[4] / shape
        for i in range(3):
            if abs(x[8 + i]) > 1.5 * ratio ** (1.0 / n_exponent[i]):
                bits |= ALARM_OUT_OF_BOUNDS
    return bits


def chi2_upper_quantile(probability: float, dof: float) -> float:
    """x with P(chi2_dof > x) = probability (Wilson-Hilferty approximation)."""
    z = NormalDist().inv_cdf(1.0 - probability)
    c = 2.0 / (9.0 * dof)
    return dof * (1.0 - c + z * math.sqrt(c)) ** 3


def describe_alarm(bits: int) -> str:
    return "; ".join(text for b, text in ALARM_NAMES.items() if bits & b) or "healthy"


@dataclass(frozen=True)
class HealthSettings:
    """Thresholds of the health tests (defaults and their measured basis: docs/safety.md)."""

    window_steps: int = 200                  # W: NIS window, 0.2 s at 1 kHz
    false_alarm_probability: float = 1e-6    # per window of the chi-square test
    nis_inflation: float = 5.0               # bound = inflation x chi-square quantile
    warmup_steps: int = 0                    # steps without NIS test (after the first window)
    max_refused: int = 20                    # consecutive steps without a measurement update
    max_repairs: int = 20                    # consecutive covariance repairs
    max_displacement: float = 5.0            # m, |x_1..x_3|, |x_4| (5 m: far beyond collapse)
    max_velocity: float = 20.0               # m/s
    max_state_std: float = 1.0               # m, m/s: a state std this large is no estimate
    parameter_factor: float = 20.0           # parameters within [nominal/f, f nominal]

    def validate(self) -> "HealthSettings":
        for name in ("window_steps", "warmup_steps", "max_refused", "max_repairs"):
            v = getattr(self, name)
            lo = 0 if name == "warmup_steps" else 1
            if int(v) != v or not lo <= v <= 10_000_000:
                raise ParameterError(f"{name} = {v!r}: must be a whole number in [{lo}, 1e7]")
        if not (math.isfinite(self.nis_inflation) and 1 <= self.nis_inflation <= 1e3):
            raise ParameterError(f"nis_inflation = {self.nis_inflation!r}: must lie in [1, 1000]")
        if not 0 < self.false_alarm_probability < 0.5:
            raise ParameterError(f"false_alarm_probability = {self.false_alarm_probability!r}: "
                                 "must lie in (0, 0.5)")
        for name in ("max_displacement", "max_velocity", "max_state_std"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(f"{name} = {v!r}: must be a positive finite number")
        if not (math.isfinite(self.parameter_factor) and self.parameter_factor > 1):
            raise ParameterError(f"parameter_factor = {self.parameter_factor!r}: must be > 1")
        return self


class HealthMonitor:
    """Runs the tests of the module docstring once per filter step.

    ``bits`` holds the alarm bits of the last step, ``first_alarm_step`` the
    step of the first alarm (None while healthy), ``statistic`` the last
    windowed NIS sum divided by its bound (above 1: the test fails).
    """

    def __init__(self, settings: HealthSettings | None = None, nominal=None,
                 n_exponent=5.0):
        self.settings = s = (settings or HealthSettings()).validate()
        #: nominal k_1, k_2, k_3, alpha, A, beta, gamma (the estimator's PARAMETER_NAMES)
        self.nominal = np.ones(7) if nominal is None else np.asarray(nominal, dtype=float)
        #: Bouc-Wen exponent n of each story (one value: all stories)
        self.n_exponent = np.broadcast_to(np.asarray(n_exponent, dtype=float), (3,)).copy()
        self._nis = np.zeros(int(s.window_steps))
        self._dof = np.zeros(int(s.window_steps))
        self._pos = 0
        self._sum = 0.0
        self._dof_sum = 0.0
        self._bound_cache: dict[int, float] = {}
        self.steps = 0
        self.refused_run = 0
        self.repair_run = 0
        self.bits = 0
        self.seen = 0
        self.first_alarm_step: int | None = None
        self.statistic = 0.0

    def bound(self, dof: int) -> float:
        """Upper chi-square bound of a window sum with ``dof`` degrees of freedom."""
        b = self._bound_cache.get(dof)
        if b is None:
            b = self.settings.nis_inflation * chi2_upper_quantile(
                self.settings.false_alarm_probability, dof)
            self._bound_cache[dof] = b
        return b

    def update(self, nis: float, dof: int, refused: bool, repaired: bool,
               x: np.ndarray, P: np.ndarray, parameters) -> int:
        """One step. ``nis``/``dof``: the update's NIS and measurement count (ignored when
        ``refused``); ``x`` the 11 states, ``P`` the covariance, ``parameters`` the seven
        estimates k_1, k_2, k_3, alpha, A, beta, gamma in natural units.

        |z| is checked against the Bouc-Wen bound (A/(beta + gamma))^(1/n) of the
        *estimated* A, beta, gamma: the scaling symmetry z -> z/lambda (docs/estimator.md)
        lets the filter's z differ from the plant's while the story force is right."""
        s = self.settings
        bits = 0
        self.steps += 1
        # windowed NIS (a refused step adds nothing to the window)
        if refused:
            self.refused_run += 1
            nis_k, dof_k = 0.0, 0.0
        else:
            self.refused_run = 0
            if not math.isfinite(nis):
                bits |= ALARM_NON_FINITE
                nis_k, dof_k = 0.0, 0.0
            else:
                nis_k, dof_k = float(nis), float(dof)
        j = self._pos
        self._sum += nis_k - self._nis[j]
        self._dof_sum += dof_k - self._dof[j]
        self._nis[j] = nis_k
        self._dof[j] = dof_k
        self._pos = (j + 1) % len(self._nis)
        if self._pos == 0:        # re-sum once per window: no drift of the running sum
            self._sum = float(self._nis.sum())
            self._dof_sum = float(self._dof.sum())
        dof_w = int(round(self._dof_sum))
        if dof_w > 0:
            self.statistic = self._sum / self.bound(dof_w)
            if self.steps >= s.warmup_steps + s.window_steps and self.statistic > 1.0:
                bits |= ALARM_NIS
        if self.refused_run >= s.max_refused:
            bits |= ALARM_NO_DATA
        # covariance sanity
        self.repair_run = self.repair_run + 1 if repaired else 0
        if self.repair_run >= s.max_repairs:
            bits |= ALARM_COVARIANCE
        bits |= _state_checks(x, P, parameters, self.nominal, self.n_exponent,
                              s.max_state_std * s.max_state_std, s.max_displacement,
                              s.max_velocity, s.parameter_factor)
        self.bits = bits
        self.seen |= bits
        if bits and self.first_alarm_step is None:
            self.first_alarm_step = self.steps
        return bits
