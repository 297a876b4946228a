"""A single-trajectory plant simulator: the object the plant FMU wraps.

It owns the state, the energy integrals and the sensor-noise generator, and
fills one preallocated response vector whose layout is :data:`RESPONSE`.
"""
from __future__ import annotations

import math

import numpy as np

from .dynamics import (N_ENERGY_RATES, N_STATE, PlantModel, RK4Integrator, _derivative_row,
                       _rk4_rows,
                       _endstop_row, _ALPHA, _C, _DY, _K, _KA, _M, _MA, njit)
from .parameters import ParameterError


def _layout(*groups):
    out, start = {}, 0
    for name, size in groups:
        out[name] = slice(start, start + size)
        start += size
    return out, start


#: Named slices of the response vector returned by :meth:`PlantSimulator.response`.
RESPONSE, N_RESPONSE = _layout(
    ("displacement", 4),        # x_1, x_2, x_3, x_4 (x_4: damper stroke, relative to floor 3)
    ("velocity", 4),            # dx_1 .. dx_4
    ("abs_acceleration", 4),    # absolute accelerations of floors 1..3 and of the damper mass
    ("measured_acceleration", 4),  # the same plus Gaussian sensor noise
    ("interstory_drift", 3),    # y_1, y_2, y_3
    ("hysteretic_state", 3),    # z_1, z_2, z_3
    ("story_force", 3),         # F_1, F_2, F_3 (eq. 6a per story)
    ("energy", 7),              # input, actuator, kinetic, elastic, viscous, hysteretic, endstop
    ("actuator", 2),            # U applied (after delay, lag, force limit), end-stop force f_stop
)
ENERGY_NAMES = ("input", "actuator", "kinetic", "elastic", "viscous", "hysteretic", "endstop")


@njit(cache=True)
def _finite_sum(x):
    """Whether the sum of x is finite (x.sum() costs about 1 us a step from Python)."""
    total = 0.0
    for v in x:
        total += v
    return math.isfinite(total)


@njit(cache=True)
def _plant_advance(x, energy, a_g, U, p, config, h, substeps, work, ework, noise, xdot, out):
    """One step of the plant in one compiled call: ``substeps`` RK4 sub-steps of length
    ``h`` of the state ``x`` (11,) with its energy integrals ``energy`` (4,) (as
    :meth:`RK4Integrator.step` with energy), then, if the state is finite, the response
    ``out`` with the sensor noise row ``noise`` (:func:`_response_row`). Returns whether
    the state is finite (False: ``out`` is left as it was)."""
    _rk4_rows(x.reshape((1, x.shape[0])), a_g, U, p.reshape((1, p.shape[0])), config, h,
              substeps, True, energy.reshape((1, energy.shape[0])), work, ework)
    if not _finite_sum(x):
        return False
    _response_row(x, energy, a_g, U, p, config, noise, xdot, out)
    return True


@njit(cache=True)
def _response_row(x, energy, a_g, U, p, config, noise, xdot, out):
    """Fill the :data:`RESPONSE` vector ``out`` for one state (no allocation)."""
    _derivative_row(x, a_g, U, p, config, xdot)
    for j in range(4):
        out[j] = x[j]
        out[4 + j] = x[4 + j]
    # absolute accelerations: floor j ddx_j + a_g; damper mass ddx_3 + ddx_4 + a_g
    for j in range(3):
        out[8 + j] = xdot[4 + j] + a_g
    if config >= 2:
        out[11] = xdot[6] + xdot[7] + a_g
    elif config == 1:          # locked: the damper mass moves with floor 3
        out[11] = xdot[6] + a_g
    else:                      # none: there is no damper mass
        out[11] = 0.0
    for j in range(4):
        out[12 + j] = out[8 + j] + noise[j]
    kinetic = 0.0
    elastic = 0.0
    for i in range(3):
        y = x[i] - (x[i - 1] if i > 0 else 0.0)
        dy = x[4 + i] - (x[3 + i] if i > 0 else 0.0)
        z = x[8 + i]
        out[16 + i] = y
        out[19 + i] = z
        out[22 + i] = (p[_C + i] * dy + p[_ALPHA + i] * p[_K + i] * y
                       + (1.0 - p[_ALPHA + i]) * p[_K + i] * p[_DY + i] * z)
        elastic += 0.5 * p[_ALPHA + i] * p[_K + i] * y * y
        kinetic += 0.5 * p[_M + i] * x[4 + i] * x[4 + i]
    if config >= 2:
        vd = x[6] + x[7]
        kinetic += 0.5 * p[_MA] * vd * vd
        elastic += 0.5 * p[_KA] * x[3] * x[3]
    elif config == 1:
        kinetic += 0.5 * p[_MA] * x[6] * x[6]
    out[25] = energy[0]
    out[26] = energy[1]
    out[27] = kinetic
    out[28] = elastic
    out[29] = energy[2]
    out[30] = energy[3]
    out[31] = energy[4]
    out[32] = U if config == 3 else 0.0
    out[33] = _endstop_row(x[3], x[7], p) if config >= 2 else 0.0


class Actuator:
    """The physical actuator between the commanded and the applied force U (N).

    In this order: a pure time delay ``delay`` (s, a whole number of steps),
    a first-order lag ``lag`` (s, dU/dt = (U_cmd - U)/lag, discretised exactly
    with the command held over the step), and the force limit ``force_limit``
    (N, |U| <= force_limit). Defaults: none of them (the ideal actuator).
    """

    def __init__(self, force_limit: float = math.inf, lag: float = 0.0, delay: float = 0.0):
        for name, v in (("actuator_force_limit", force_limit), ("actuator_lag", lag),
                        ("actuator_delay", delay)):
            if math.isnan(v) or v < 0 or (name != "actuator_force_limit" and not math.isfinite(v)):
                raise ParameterError(f"{name} = {v!r}: must be a number >= 0")
        if force_limit == 0:
            raise ParameterError("actuator_force_limit = 0: must be > 0 (inf: unlimited)")
        self.force_limit, self.lag, self.delay = float(force_limit), float(lag), float(delay)
        self._buffer = None
        self._pos = 0
        self.U = 0.0

    def _allocate(self, dt: float) -> None:
        n = self.delay / dt
        if abs(n - round(n)) > 1e-6:
            raise ParameterError(f"actuator_delay = {self.delay!r} s: must be a whole number of "
                                 f"steps of {dt!r} s")
        self._buffer = np.zeros(int(round(n)))
        self._decay = math.exp(-dt / self.lag) if self.lag > 0 else 0.0
        self._dt = dt

    def apply(self, U_cmd: float, dt: float) -> float:
        """The force applied over the coming step for the command ``U_cmd``."""
        if self._buffer is None or dt != self._dt:
            self._allocate(dt)
        u = U_cmd
        if len(self._buffer):
            u, self._buffer[self._pos] = self._buffer[self._pos], U_cmd
            self._pos = (self._pos + 1) % len(self._buffer)
        self.U = self._decay * self.U + (1.0 - self._decay) * u
        return max(-self.force_limit, min(self.force_limit, self.U))


class PlantSimulator:
    """Fixed-step simulation of a :class:`PlantModel` driven by a_g and U.

    ``substeps`` RK4 sub-steps per call of :meth:`step`. Outputs after a step
    are the values at its end with the inputs that acted during it (left
    limits at the communication point), so no output depends directly on an
    input set afterwards. ``actuator`` (an :class:`Actuator`) turns the
    commanded U into the applied one (default: ideal).
    """

    def __init__(self, model: PlantModel, substeps: int = 1, noise_rms: float = 0.0,
                 noise_seed: int = 0, noise_block: int = 4096, actuator: Actuator | None = None):
        if int(substeps) != substeps or substeps < 1:
            raise ParameterError(f"substeps = {substeps!r}: must be a whole number >= 1")
        if not math.isfinite(noise_rms) or noise_rms < 0:
            raise ParameterError(f"noise_rms = {noise_rms!r}: must be a finite number >= 0")
        self.actuator = actuator
        self.model = model
        self.p = model.parameters()
        self.config = model.config
        self.substeps = int(substeps)
        self._integrator = RK4Integrator(self.config, self.substeps)
        self.noise_rms = float(noise_rms)
        self._rng = np.random.default_rng(int(noise_seed))
        self._noise_block = int(noise_block)
        self._noise = np.zeros((0, 4))
        self._noise_pos = 0
        self.x = np.zeros(N_STATE)
        self.energy = np.zeros(N_ENERGY_RATES)
        self.a_g = 0.0
        self.U = 0.0
        self.steps_taken = 0
        self._response = np.zeros(N_RESPONSE)
        self._xdot = np.zeros(N_STATE)
        self._zero_noise = np.zeros(4)
        self._update_response()

    def _next_noise(self) -> np.ndarray:
        if self._noise_pos >= len(self._noise):
            self._noise = self._rng.standard_normal((self._noise_block, 4)) * self.noise_rms
            self._noise_pos = 0
        n = self._noise[self._noise_pos]
        self._noise_pos += 1
        return n

    def step(self, a_g: float, U: float, dt: float) -> None:
        """Advance by ``dt`` with a_g (m/s^2) and U (N) held over the step."""
        if not (math.isfinite(a_g) and math.isfinite(U)):
            raise ValueError(f"non-finite input at step {self.steps_taken}: a_g={a_g!r}, U={U!r}")
        if self.actuator is not None and self.config == 3:
            U = self.actuator.apply(float(U), dt)
        self.a_g, self.U = a_g, U = float(a_g), float(U)
        # RK4 (RK4Integrator.step with the energy integrals), the finite check and the
        # response in one kernel call; the noise row drawn first (the same sequence)
        integrator = self._integrator
        noise = self._next_noise() if self.noise_rms > 0 else self._zero_noise
        self.steps_taken += 1
        if not _plant_advance(self.x, self.energy, a_g, U, self.p, self.config,
                              dt / integrator.substeps, integrator.substeps, integrator._work,
                              integrator._ework, noise, self._xdot, self._response):
            raise FloatingPointError(
                f"the plant state became non-finite at step {self.steps_taken}")

    def _update_response(self) -> None:
        noise = self._next_noise() if self.noise_rms > 0 else self._zero_noise
        _response_row(self.x, self.energy, self.a_g, self.U, self.p, self.config,
                      noise, self._xdot, self._response)

    @property
    def response(self) -> np.ndarray:
        """The response vector (a view; layout :data:`RESPONSE`)."""
        return self._response

    def energy_balance_error(self) -> float:
        """(input + actuator) - (kinetic + elastic + viscous + hysteretic + endstop), in J."""
        e = self._response[RESPONSE["energy"]]
        return float(e[0] + e[1] - (e[2] + e[3] + e[4] + e[5] + e[6]))


def simulate(model: PlantModel, a_g: np.ndarray, dt: float, U: np.ndarray | None = None,
             substeps: int = 1, noise_rms: float = 0.0, noise_seed: int = 0) -> np.ndarray:
    """Run a whole record in-process; returns the responses, shape ``(N+1, N_RESPONSE)``.

    Row k is the response at t = k dt; input k acts over [t_k, t_(k+1)).
    """
    sim = PlantSimulator(model, substeps, noise_rms, noise_seed)
    a_g = np.asarray(a_g, dtype=float)
    U = np.zeros_like(a_g) if U is None else np.asarray(U, dtype=float)
    out = np.empty((len(a_g) + 1, N_RESPONSE))
    out[0] = sim.response
    for i in range(len(a_g)):
        sim.step(a_g[i], U[i], dt)
        out[i + 1] = sim.response
    return out
