"""Equations of motion of the frame with the mass damper, and their integrator.

State-vector layout (the one place it is defined)
-------------------------------------------------
A state is an array whose last axis has ``N_STATE = 11`` entries::

    index  0 1 2   x_1 x_2 x_3   floor displacements relative to the ground (m)
    index  3       x_4           damper displacement relative to floor 3 (m)
    index  4..7    dx_1..dx_4    their time derivatives (m/s)
    index  8..10   z_1 z_2 z_3   Bouc-Wen hysteretic states (dimensionless)

Parameter-vector layout
-----------------------
The model parameters travel as one float vector of ``N_PARAM = 30`` entries
(named slices in :data:`PARAM`): m_1..3, c_1..3, k_1..3, Dy_1..3, n_1..3,
alpha_1..3, A_1..3, beta_1..3, gamma_1..3, m_a, k_a, c_a, and the end-stops
stroke_max, k_stop, c_stop (``N_PARAM = 33``; stroke_max = 0: no end-stops). A batch of states
``(B, 11)`` is paired with either one parameter vector ``(30,)`` or one per
state ``(B, 30)``: the estimator propagates all its sigma points at once, each
with its own k, alpha, A, beta, gamma, through the very same right-hand side.

Free-body diagrams (SI, relative coordinates, a_g the ground acceleration)
---------------------------------------------------------------------------
Interstory drift y_1 = x_1, y_2 = x_2 - x_1, y_3 = x_3 - x_2, and the story
force (eq. 6a per story) F_i = c_i dy_i + alpha_i k_i y_i + (1 - alpha_i) k_i Dy_i z_i.
The damper force on the damper mass is -(k_a x_4 + c_a dx_4) + U + f_stop; floor 3
receives its reaction (eq. 5 and the f_c vector of eq. 6a)::

    m_1 (ddx_1 + a_g) = -F_1 + F_2
    m_2 (ddx_2 + a_g) = -F_2 + F_3
    m_3 (ddx_3 + a_g) = -F_3 + k_a x_4 + c_a dx_4 - U - f_stop               (eq. 7)
    m_a (ddx_3 + ddx_4 + a_g) = -k_a x_4 - c_a dx_4 + U + f_stop             (eq. 5)

f_stop is the end-stop force (zero inside +-stroke_max, see :func:`endstop_force`).

Eliminating ddx_3 from the last line gives the paper's eq. 8. The hysteretic
state follows the standard Bouc-Wen law (eq. 6b with the factor z_i restored
in the beta term, which the print drops)::

    dz_i = (A_i dy_i - beta_i |dy_i| |z_i|^(n_i - 1) z_i - gamma_i dy_i |z_i|^n_i) / Dy_i

Configurations (integer codes): 0 ``none`` drops the damper (x_4 = dx_4 = 0 stay
zero, no damper force on floor 3); 1 ``locked`` adds m_a to floor 3 and keeps
x_4 = 0; 2 ``tmd`` ignores U; 3 ``amd`` applies U.

The kernels are compiled with numba when it is installed (the results are
the same without it, only slower).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .modal import damper_from_design
from .parameters import (PAPER_MU, Configuration, DamperParameters,
                         StructureParameters, paper_structure)

try:  # numba is optional: the same code runs as plain Python without it
    from numba import njit
    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised only where numba is absent
    HAVE_NUMBA = False

    def njit(*args, **kwargs):
        if args and callable(args[0]):
            return args[0]
        return lambda f: f

N_STATE = 11
DISPLACEMENT = slice(0, 4)
VELOCITY = slice(4, 8)
HYSTERETIC = slice(8, 11)
#: index of the damper stroke x_4 and of its rate in the state vector
STROKE, STROKE_RATE = 3, 7

#: named slices of the parameter vector
PARAM = {
    "m": slice(0, 3), "c": slice(3, 6), "k": slice(6, 9), "Dy": slice(9, 12),
    "n": slice(12, 15), "alpha": slice(15, 18), "A": slice(18, 21),
    "beta": slice(21, 24), "gamma": slice(24, 27),
    "m_a": 27, "k_a": 28, "c_a": 29, "stroke_max": 30, "k_stop": 31, "c_stop": 32,
}
N_PARAM = 33
_M, _C, _K, _DY, _N, _ALPHA, _A, _BETA, _GAMMA = 0, 3, 6, 9, 12, 15, 18, 21, 24
_MA, _KA, _CA = 27, 28, 29
_SMAX, _KSTOP, _CSTOP = 30, 31, 32

#: indices of the integrated energy terms
E_INPUT, E_ACTUATOR, E_VISCOUS, E_HYSTERETIC, E_ENDSTOP = 0, 1, 2, 3, 4
N_ENERGY_RATES = 5


def parameter_vector(structure: StructureParameters, damper: DamperParameters) -> np.ndarray:
    """Pack a structure and its damper into the :data:`PARAM` layout."""
    p = np.empty(N_PARAM)
    for name in ("m", "c", "k", "Dy", "n", "alpha", "A", "beta", "gamma"):
        p[PARAM[name]] = getattr(structure, name)
    p[_MA], p[_KA], p[_CA] = damper.m_a, damper.k_a, damper.c_a
    p[_SMAX], p[_KSTOP], p[_CSTOP] = damper.stroke_max, damper.k_stop, damper.c_stop
    return p


class PlantModel(NamedTuple):
    """A validated structure, its damper and the configuration."""

    structure: StructureParameters
    damper: DamperParameters
    configuration: Configuration

    @classmethod
    def build(cls, structure: StructureParameters | None = None, mu: float = PAPER_MU,
              configuration: str | Configuration = Configuration.TMD,
              damper_design: str = "eq4", k_a: float | None = None,
              c_a: float | None = None) -> "PlantModel":
        structure = (structure or paper_structure()).validate()
        configuration = Configuration.parse(configuration)
        damper = damper_from_design(structure, mu, damper_design, k_a, c_a)
        return cls(structure, damper, configuration)

    def parameters(self) -> np.ndarray:
        return parameter_vector(self.structure, self.damper)

    @property
    def config(self) -> int:
        return self.configuration.code


# --------------------------------------------------------------------------
# Kernels on one trajectory (row); every public function loops over rows.
# --------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _abs_power(a, e):
    """a ** e for a = |z| >= 0 in the Bouc-Wen law (eq. 6b): by repeated squaring when
    e is a whole number in [0, 64] (the paper's n = 5: |z|^4 = (|z|^2)^2), ``**``
    otherwise. The two differ by rounding only; pow costs about 20 times more."""
    if e >= 0.0 and e <= 64.0 and e == np.floor(e):
        k = int(e)
        result = 1.0
        while k:
            if k & 1:
                result *= a
            a *= a
            k >>= 1
        return result
    return a ** e


@njit(cache=True)
def _endstop_row(x4, v4, p):
    """End-stop force on the damper mass (N): a stiff spring and dashpot beyond
    +-stroke_max that only pushes back (never pulls); 0 when stroke_max = 0."""
    smax = p[_SMAX]
    if smax <= 0.0:
        return 0.0
    s = 1.0 if x4 > 0.0 else -1.0
    depth = s * x4 - smax
    if depth <= 0.0:
        return 0.0
    f = p[_KSTOP] * depth + p[_CSTOP] * v4 * s
    return -s * f if f > 0.0 else 0.0


def endstop_force(x4: float, v4: float, p: np.ndarray) -> float:
    """f_stop (N) on the damper mass at stroke ``x4`` (m) and rate ``v4`` (m/s)."""
    return float(_endstop_row(float(x4), float(v4), np.asarray(p, dtype=float)))


@njit(cache=True)
def _derivative_row(x, a_g, U, p, config, out):
    """dx/dt of one state row ``x`` (11,) with parameters ``p`` (30,) into ``out``."""
    # interstory drifts and rates (y_1 = x_1, y_i = x_i - x_(i-1))
    y0 = x[0]
    y1 = x[1] - x[0]
    y2 = x[2] - x[1]
    dy0 = x[4]
    dy1 = x[5] - x[4]
    dy2 = x[6] - x[5]
    F0 = p[_C] * dy0 + p[_ALPHA] * p[_K] * y0 + (1.0 - p[_ALPHA]) * p[_K] * p[_DY] * x[8]
    F1 = (p[_C + 1] * dy1 + p[_ALPHA + 1] * p[_K + 1] * y1
          + (1.0 - p[_ALPHA + 1]) * p[_K + 1] * p[_DY + 1] * x[9])
    F2 = (p[_C + 2] * dy2 + p[_ALPHA + 2] * p[_K + 2] * y2
          + (1.0 - p[_ALPHA + 2]) * p[_K + 2] * p[_DY + 2] * x[10])
    out[0] = x[4]
    out[1] = x[5]
    out[2] = x[6]
    out[3] = x[7]
    out[4] = (F1 - F0) / p[_M] - a_g
    out[5] = (F2 - F1) / p[_M + 1] - a_g
    if config >= 2:  # tmd, amd: x_4 is a degree of freedom
        u = U if config == 3 else 0.0
        f_damper = p[_KA] * x[3] + p[_CA] * x[7] - _endstop_row(x[3], x[7], p)
        acc3 = (f_damper - u - F2) / p[_M + 2] - a_g
        out[6] = acc3
        out[7] = (u - f_damper) / p[_MA] - a_g - acc3
    else:
        top = p[_M + 2] + (p[_MA] if config == 1 else 0.0)
        out[6] = -F2 / top - a_g
        out[7] = 0.0
    # Bouc-Wen, eq. 6b (standard form)
    for i in range(3):
        dy = dy0 if i == 0 else (dy1 if i == 1 else dy2)
        z = x[8 + i]
        az = abs(z)
        az_nm1 = _abs_power(az, p[_N + i] - 1.0)
        out[8 + i] = (p[_A + i] * dy - p[_BETA + i] * abs(dy) * az_nm1 * z
                      - p[_GAMMA + i] * dy * az_nm1 * az) / p[_DY + i]


@njit(cache=True)
def _derivative_rows(X, a_g, U, P, config, out):
    shared = P.shape[0] == 1
    for r in range(X.shape[0]):
        _derivative_row(X[r], a_g, U, P[0] if shared else P[r], config, out[r])


@njit(cache=True)
def _energy_rates_row(x, a_g, U, p, config, out):
    """Powers of the integrated energy terms for one row (see :func:`energy_rates`)."""
    v0, v1, v2, v3 = x[4], x[5], x[6], x[7]
    dy0 = v0
    dy1 = v1 - v0
    dy2 = v2 - v1
    momentum = p[_M] * v0 + p[_M + 1] * v1
    if config >= 2:
        momentum += p[_M + 2] * v2 + p[_MA] * (v2 + v3)
    elif config == 1:
        momentum += (p[_M + 2] + p[_MA]) * v2
    else:
        momentum += p[_M + 2] * v2
    out[0] = -a_g * momentum
    out[1] = U * v3 if config == 3 else 0.0
    visc = p[_C] * dy0 * dy0 + p[_C + 1] * dy1 * dy1 + p[_C + 2] * dy2 * dy2
    if config >= 2:
        visc += p[_CA] * v3 * v3
    out[2] = visc
    out[3] = ((1.0 - p[_ALPHA]) * p[_K] * p[_DY] * x[8] * dy0
              + (1.0 - p[_ALPHA + 1]) * p[_K + 1] * p[_DY + 1] * x[9] * dy1
              + (1.0 - p[_ALPHA + 2]) * p[_K + 2] * p[_DY + 2] * x[10] * dy2)
    # work absorbed by the end-stops (stored in their spring plus dissipated)
    out[4] = -_endstop_row(x[3], v3, p) * v3 if config >= 2 else 0.0


@njit(cache=True)
def _rk4_rows(X, a_g, U, P, config, h, substeps, with_energy, E, work, ework):
    """In-place RK4 on rows of X (and, if ``with_energy``, the energy rows E).

    ``work`` is scratch of shape (5, 11), ``ework`` of shape (4, N_ENERGY_RATES)
    (only used with ``with_energy``).
    """
    shared = P.shape[0] == 1
    k1, k2, k3, k4, xs = work[0], work[1], work[2], work[3], work[4]
    e1, e2, e3, e4 = ework[0], ework[1], ework[2], ework[3]
    for r in range(X.shape[0]):
        p = P[0] if shared else P[r]
        x = X[r]
        for _ in range(substeps):
            _derivative_row(x, a_g, U, p, config, k1)
            if with_energy:
                _energy_rates_row(x, a_g, U, p, config, e1)
            for j in range(N_STATE):
                xs[j] = x[j] + 0.5 * h * k1[j]
            _derivative_row(xs, a_g, U, p, config, k2)
            if with_energy:
                _energy_rates_row(xs, a_g, U, p, config, e2)
            for j in range(N_STATE):
                xs[j] = x[j] + 0.5 * h * k2[j]
            _derivative_row(xs, a_g, U, p, config, k3)
            if with_energy:
                _energy_rates_row(xs, a_g, U, p, config, e3)
            for j in range(N_STATE):
                xs[j] = x[j] + h * k3[j]
            _derivative_row(xs, a_g, U, p, config, k4)
            if with_energy:
                _energy_rates_row(xs, a_g, U, p, config, e4)
                for j in range(N_ENERGY_RATES):
                    E[r, j] += (h / 6.0) * (e1[j] + 2.0 * e2[j] + 2.0 * e3[j] + e4[j])
            for j in range(N_STATE):
                x[j] += (h / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


# --------------------------------------------------------------------------
# Public, shape-flexible API
# --------------------------------------------------------------------------
def _as_rows(x, width):
    x = np.asarray(x, dtype=float)
    return x.reshape(-1, width), x.shape


def state_derivative(x: np.ndarray, a_g: float, U: float, p: np.ndarray,
                     config: int) -> np.ndarray:
    """dx/dt for states ``x`` of shape ``(11,)`` or ``(B, 11)`` (layout in the module doc).

    ``p`` is one parameter vector ``(30,)`` or one per state ``(B, 30)``;
    ``config`` the :attr:`Configuration.code`. a_g in m/s^2, U in N.
    """
    X, shape = _as_rows(x, N_STATE)
    P, _ = _as_rows(p, N_PARAM)
    out = np.empty_like(X)
    _derivative_rows(X, float(a_g), float(U), P, int(config), out)
    return out.reshape(shape)


def energy_rates(x: np.ndarray, a_g: float, U: float, p: np.ndarray, config: int) -> np.ndarray:
    """Powers of the five integrated energy terms, shape ``(..., 5)``.

    Multiplying each equation of motion by its velocity relative to the ground
    and summing gives d/dt(E_kinetic + E_elastic) + P_viscous + P_hysteretic
    = P_input + P_actuator with

    * P_input      = -a_g * sum_j m_j v_j           (ground motion, relative formulation)
    * P_actuator   = U dx_4                         (U on the damper mass, -U on floor 3)
    * P_viscous    = sum_i c_i dy_i^2 + c_a dx_4^2
    * P_hysteretic = sum_i (1 - alpha_i) k_i Dy_i z_i dy_i
    * P_endstop    = -f_stop dx_4                   (absorbed by the end-stops)
    """
    X, shape = _as_rows(x, N_STATE)
    P, _ = _as_rows(p, N_PARAM)
    out = np.empty((X.shape[0], N_ENERGY_RATES))
    for r in range(X.shape[0]):
        _energy_rates_row(X[r], float(a_g), float(U), P[0] if P.shape[0] == 1 else P[r],
                          int(config), out[r])
    return out.reshape(shape[:-1] + (N_ENERGY_RATES,))


class RK4Integrator:
    """Classical RK4 with ``substeps`` equal sub-steps per call, in place, no allocation.

    Inputs are held constant over the step (zero-order hold, the FMI
    co-simulation convention). ``step`` works on one state ``(11,)`` or a
    batch ``(B, 11)``; with ``energy`` (shape ``(4,)`` or ``(B, 4)``) it also
    integrates :func:`energy_rates` with the same stages, i.e. RK4 on the
    state augmented with the energy integrals (shape ``(N_ENERGY_RATES,)``).
    """

    def __init__(self, config: int, substeps: int = 1):
        self.config = int(config)
        self.substeps = int(substeps)
        self._work = np.empty((5, N_STATE))
        self._ework = np.empty((4, N_ENERGY_RATES))
        self._no_energy = np.zeros((1, N_ENERGY_RATES))

    def step(self, x: np.ndarray, a_g: float, U: float, p: np.ndarray, dt: float,
             energy: np.ndarray | None = None) -> None:
        X = x if x.ndim == 2 else x.reshape(1, N_STATE)
        P = p if p.ndim == 2 else p.reshape(1, N_PARAM)
        if energy is None:
            E, with_energy = self._no_energy, False
        else:
            E, with_energy = (energy if energy.ndim == 2 else energy.reshape(1, N_ENERGY_RATES)), True
        _rk4_rows(X, float(a_g), float(U), P, self.config, dt / self.substeps,
                  self.substeps, with_energy, E, self._work, self._ework)


def rk4_step(x: np.ndarray, a_g: float, U: float, p: np.ndarray, config: int,
             dt: float, substeps: int = 1) -> np.ndarray:
    """Functional form of :class:`RK4Integrator` (returns a new array)."""
    out = np.array(x, dtype=float, copy=True)
    RK4Integrator(config, substeps).step(out, a_g, U, np.asarray(p, dtype=float), dt)
    return out


@njit(cache=True)
def _equilibrium_z_row(x, p, config, acc, U, out):
    """Kernel of :func:`hysteretic_state_from_equilibrium` for one state (eq. 18)."""
    damper = 0.0
    if config >= 2:
        damper = p[_KA] * x[3] + p[_CA] * x[7] - (U if config == 3 else 0.0)
    inertia = 0.0
    for i in range(2, -1, -1):
        m = p[_M + i] + (p[_MA] if (i == 2 and config == 1) else 0.0)
        inertia += m * acc[i]
        y = x[i] - (x[i - 1] if i > 0 else 0.0)
        dy = x[4 + i] - (x[3 + i] if i > 0 else 0.0)
        alpha, k = p[_ALPHA + i], p[_K + i]
        denom = (1.0 - alpha) * k * p[_DY + i]
        F = -inertia + damper
        if denom > 0.0:
            out[i] = (F - p[_C + i] * dy - alpha * k * y) / denom
        else:
            out[i] = np.nan


def hysteretic_state_from_equilibrium(x: np.ndarray, p: np.ndarray, config: int,
                                      abs_acceleration: np.ndarray, U: float,
                                      out: np.ndarray | None = None) -> np.ndarray:
    """z_1..z_3 from force equilibrium, eq. 18, given states and measured accelerations.

    Cutting the frame above story i, the story force F_i balances the inertia
    of the floors above and the damper's force on floor 3::

        F_i = -sum_{j >= i} m_j a_j + (k_a x_4 + c_a dx_4 - U)    (a_j absolute)

    and F_i = c_i dy_i + alpha_i k_i y_i + (1 - alpha_i) k_i Dy_i z_i is solved
    for z_i. This is the paper's eq. 18 (there with m_j = m_s); ``locked`` lumps
    m_a into floor 3 and ``none`` has no damper term. ``x`` is one state
    ``(11,)``, ``abs_acceleration`` the three floor accelerations (m/s2).
    Returns NaN for a story with (1 - alpha_i) k_i Dy_i = 0 (no hysteresis).
    """
    out = np.empty(3) if out is None else out
    _equilibrium_z_row(np.asarray(x, dtype=float), np.asarray(p, dtype=float), int(config),
                       np.asarray(abs_acceleration, dtype=float), float(U), out)
    return out


def interstory_drift(floor_values: np.ndarray) -> np.ndarray:
    """y_i = x_i - x_(i-1) with x_0 = 0, from floor values ``(..., >=3)``.

    Works for displacements and, identically, for velocities.
    """
    floor_values = np.asarray(floor_values, dtype=float)
    y = floor_values[..., 0:3].copy()
    y[..., 1:3] -= floor_values[..., 0:2]
    return y
