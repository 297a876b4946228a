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
                             estimated A, beta, gamma; k_1..k_3, alpha, A beyond
                             f = ``parameter_factor`` times or below 1/f of their
                             nominal values; beta and gamma beyond f^(n-1) or below
                             1/f^(n-1), :func:`shape_parameter_factor`)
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
chi-square bound of probability 1e-6 (7.23) with the paper's gains, and 11.8
times it with the practical gains in San Fernando's pulse (the filter's beta
and gamma at 2 % of nominal). The bound is therefore multiplied by
``nis_inflation`` = 15: an empirical threshold, 1.27 times the worst fault-free
window measured (docs/safety.md), no longer a probability.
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
                  max_velocity, factor, shape_factor):
    """Alarm bits 2, 4, 8 of the module docstring for one estimate (no allocation):
    k_1..k_3, alpha, A within ``factor`` of nominal, beta and gamma within
    ``shape_factor`` (:func:`shape_parameter_factor`)."""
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
            f = factor if j < 5 else shape_factor
            if not (1.0 / f <= r <= f):
                bits |= ALARM_OUT_OF_BOUNDS
    shape = parameters[5] + parameters[6]
    if shape > 0 and parameters[4] > 0:
        ratio = parameters[4] / shape
        for i in range(3):
            if abs(x[8 + i]) > 1.5 * ratio ** (1.0 / n_exponent[i]):
                bits |= ALARM_OUT_OF_BOUNDS
    return bits


def shape_parameter_factor(factor: float, n_exponent) -> float:
    """The bound on beta and gamma (factor of nominal) that matches ``factor`` on A.

    Along the Bouc-Wen scaling symmetry z -> z/lambda (docs/estimator.md, Finding 1)
    A moves as 1/lambda but beta and gamma as lambda^(n-1): with A held within
    ``factor`` of nominal, the symmetry alone takes them anywhere within
    ``factor``^(n-1) of theirs, with no change in any response. Bounding them by
    ``factor`` bounded lambda within factor^(1/(n-1)) (2.1 for 20 and n = 5), a move
    that no measurement can see; for n <= 2 they keep the bound of A.
    """
    log_f = math.log(factor) * max(1.0, float(np.max(np.asarray(n_exponent, dtype=float))) - 1.0)
    return math.exp(log_f) if log_f < 700.0 else math.inf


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
    nis_inflation: float = 15.0              # bound = inflation x chi-square quantile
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


# the monitor's state, in two arrays the kernel updates in place (no allocation per step)
_F_SUM, _F_DOF_SUM, _F_STATISTIC, _F_INFLATION, _F_Z, _F_MAX_VAR, _F_MAX_DISPLACEMENT, \
    _F_MAX_VELOCITY, _F_FACTOR, _F_NOMINAL, _F_N_EXPONENT = 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 16
_F_SHAPE_FACTOR = 19
_F_SIZE = 20
_I_POS, _I_STEPS, _I_REFUSED_RUN, _I_REPAIR_RUN, _I_BITS, _I_SEEN, _I_FIRST_ALARM, \
    _I_WINDOW, _I_WARMUP, _I_MAX_REFUSED, _I_MAX_REPAIRS = range(11)
_I_SIZE = 11


@njit(cache=True)
def _chi2_bound(inflation, z, dof):
    """inflation x :func:`chi2_upper_quantile` (z: the normal quantile of 1 - probability)."""
    c = 2.0 / (9.0 * dof)
    return inflation * (dof * math.pow(1.0 - c + z * math.sqrt(c), 3.0))


@njit(cache=True)
def _monitor_update(nis, dof, refused, repaired, x, P, parameters, fs, js, ring):
    """:meth:`HealthMonitor.update` on the state arrays ``fs``, ``js`` and the NIS ring
    ``ring`` (2, W): the tests of the module docstring for one step; returns the bits."""
    bits = 0
    js[_I_STEPS] += 1
    # windowed NIS (a refused step adds nothing to the window)
    nis_k = 0.0
    dof_k = 0.0
    if refused:
        js[_I_REFUSED_RUN] += 1
    else:
        js[_I_REFUSED_RUN] = 0
        if not math.isfinite(nis):
            bits |= ALARM_NON_FINITE
        else:
            nis_k = nis
            dof_k = float(dof)
    j = js[_I_POS]
    fs[_F_SUM] += nis_k - ring[0, j]
    fs[_F_DOF_SUM] += dof_k - ring[1, j]
    ring[0, j] = nis_k
    ring[1, j] = dof_k
    W = ring.shape[1]
    js[_I_POS] = (j + 1) % W
    if js[_I_POS] == 0:        # re-sum once per window: no drift of the running sum
        a = 0.0
        b = 0.0
        for i in range(W):
            a += ring[0, i]
            b += ring[1, i]
        fs[_F_SUM] = a
        fs[_F_DOF_SUM] = b
    dof_w = round(fs[_F_DOF_SUM])
    if dof_w > 0:
        fs[_F_STATISTIC] = fs[_F_SUM] / _chi2_bound(fs[_F_INFLATION], fs[_F_Z], dof_w)
        if js[_I_STEPS] >= js[_I_WARMUP] + js[_I_WINDOW] and fs[_F_STATISTIC] > 1.0:
            bits |= ALARM_NIS
    if js[_I_REFUSED_RUN] >= js[_I_MAX_REFUSED]:
        bits |= ALARM_NO_DATA
    # covariance sanity
    js[_I_REPAIR_RUN] = js[_I_REPAIR_RUN] + 1 if repaired else 0
    if js[_I_REPAIR_RUN] >= js[_I_MAX_REPAIRS]:
        bits |= ALARM_COVARIANCE
    bits |= _state_checks(x, P, parameters, fs[_F_NOMINAL:_F_NOMINAL + 7],
                          fs[_F_N_EXPONENT:_F_N_EXPONENT + 3], fs[_F_MAX_VAR],
                          fs[_F_MAX_DISPLACEMENT], fs[_F_MAX_VELOCITY], fs[_F_FACTOR],
                          fs[_F_SHAPE_FACTOR])
    js[_I_BITS] = bits
    js[_I_SEEN] |= bits
    if bits and js[_I_FIRST_ALARM] < 0:
        js[_I_FIRST_ALARM] = js[_I_STEPS]
    return bits


class HealthMonitor:
    """Runs the tests of the module docstring once per filter step.

    ``bits`` holds the alarm bits of the last step, ``first_alarm_step`` the
    step of the first alarm (None while healthy), ``statistic`` the last
    windowed NIS sum divided by its bound (above 1: the test fails).
    The state lives in arrays updated by one compiled kernel (no allocation per step).
    """

    def __init__(self, settings: HealthSettings | None = None, nominal=None,
                 n_exponent=5.0):
        self.settings = s = (settings or HealthSettings()).validate()
        fs = np.zeros(_F_SIZE)
        #: nominal k_1, k_2, k_3, alpha, A, beta, gamma (the estimator's PARAMETER_NAMES)
        fs[_F_NOMINAL:_F_NOMINAL + 7] = 1.0 if nominal is None else np.asarray(nominal, dtype=float)
        #: Bouc-Wen exponent n of each story (one value: all stories)
        fs[_F_N_EXPONENT:_F_N_EXPONENT + 3] = np.broadcast_to(
            np.asarray(n_exponent, dtype=float), (3,))
        fs[_F_INFLATION] = s.nis_inflation
        fs[_F_Z] = NormalDist().inv_cdf(1.0 - s.false_alarm_probability)
        fs[_F_MAX_VAR] = s.max_state_std * s.max_state_std
        fs[_F_MAX_DISPLACEMENT] = s.max_displacement
        fs[_F_MAX_VELOCITY] = s.max_velocity
        fs[_F_FACTOR] = s.parameter_factor
        fs[_F_SHAPE_FACTOR] = shape_parameter_factor(s.parameter_factor,
                                                     fs[_F_N_EXPONENT:_F_N_EXPONENT + 3])
        js = np.zeros(_I_SIZE, dtype=np.int64)
        js[_I_FIRST_ALARM] = -1
        js[_I_WINDOW] = int(s.window_steps)
        js[_I_WARMUP] = int(s.warmup_steps)
        js[_I_MAX_REFUSED] = int(s.max_refused)
        js[_I_MAX_REPAIRS] = int(s.max_repairs)
        self._fs, self._js = fs, js
        self._ring = np.zeros((2, int(s.window_steps)))     # NIS, degrees of freedom

    @property
    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The state arrays of :func:`_monitor_update` (for a fused kernel, such as
        ``BoucWenUKF.outputs_and_health``)."""
        return self._fs, self._js, self._ring

    @property
    def nominal(self) -> np.ndarray:
        return self._fs[_F_NOMINAL:_F_NOMINAL + 7]

    @property
    def n_exponent(self) -> np.ndarray:
        return self._fs[_F_N_EXPONENT:_F_N_EXPONENT + 3]

    steps = property(lambda self: int(self._js[_I_STEPS]), doc="steps so far")
    refused_run = property(lambda self: int(self._js[_I_REFUSED_RUN]),
                           doc="consecutive steps with refused measurements")
    repair_run = property(lambda self: int(self._js[_I_REPAIR_RUN]),
                          doc="consecutive steps with a covariance repair")
    bits = property(lambda self: int(self._js[_I_BITS]), doc="alarm bits of the last step")
    seen = property(lambda self: int(self._js[_I_SEEN]), doc="OR of every step's bits")
    statistic = property(lambda self: float(self._fs[_F_STATISTIC]),
                         doc="last windowed NIS sum over its bound")

    @property
    def first_alarm_step(self) -> int | None:
        k = int(self._js[_I_FIRST_ALARM])
        return None if k < 0 else k

    def bound(self, dof: int) -> float:
        """Upper chi-square bound of a window sum with ``dof`` degrees of freedom."""
        return float(_chi2_bound(self._fs[_F_INFLATION], self._fs[_F_Z], dof))

    def update(self, nis: float, dof: int, refused: bool, repaired: bool,
               x: np.ndarray, P: np.ndarray, parameters) -> int:
        """One step. ``nis``/``dof``: the update's NIS and measurement count (ignored when
        ``refused``); ``x`` the 11 states, ``P`` the covariance, ``parameters`` the seven
        estimates k_1, k_2, k_3, alpha, A, beta, gamma in natural units.

        |z| is checked against the Bouc-Wen bound (A/(beta + gamma))^(1/n) of the
        *estimated* A, beta, gamma: the scaling symmetry z -> z/lambda (docs/estimator.md)
        lets the filter's z differ from the plant's while the story force is right."""
        return _monitor_update(float(nis), int(dof), bool(refused), bool(repaired), x, P,
                               np.asarray(parameters, dtype=float), self._fs, self._js,
                               self._ring)
