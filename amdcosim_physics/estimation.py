"""Unscented Kalman filters for the states and Bouc-Wen parameters (Sec. 2, Appendix A).

The augmented state is ``x = [structural state (11, layout in dynamics.py);
unknown parameters in a transformed space]``. The parameters that may be
unknown are k_1, k_2, k_3, alpha, A, beta, gamma (alpha, A, beta, gamma shared
by the three stories, as in the paper); n and Dy are known. They are estimated
where they are physical by construction:

* k_i, A, beta, gamma: ``phi = log(value / nominal)`` (positive),
* alpha: ``phi = logit(alpha)`` (in (0, 1)).

The process model ``fx`` is the physics core's right-hand side integrated by
its RK4 for all sigma points at once, each with its own parameters; the
parameters follow a random walk. The measurement model ``hx`` gives the
absolute floor accelerations (and optionally the damper mass's) from the same
right-hand side.

Observers
---------
``acceleration``  y = measured absolute accelerations (Table 2, right column).
``modified``      the paper's modified UKF: y = [accelerations; z^e], where
                  z^e = g1(x_(k-1)^+, theta_(k-1)^+, u_(k-1)) is the hysteretic
                  state from force equilibrium (eq. 18) evaluated with the
                  previous posterior estimate and that step's measured
                  accelerations and inputs (Appendix A, eq. A.3), used as an
                  observation of the sigma points' z at step k (A.6).

Names follow filterpy: x, P, Q, R, K, ``fx``/``hx``, sigma-point schemes as
objects with weights ``Wm``, ``Wc``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .dynamics import (N_STATE, PARAM, PlantModel, _derivative_rows, _equilibrium_z_row,
                       _rk4_rows, njit)
from .parameters import ParameterError

PARAMETER_NAMES = ("k_1", "k_2", "k_3", "alpha", "A", "beta", "gamma")
OBSERVERS = ("modified", "acceleration")

# health flag bits
HEALTH_OK = 0
HEALTH_COVARIANCE_REPAIRED = 1
HEALTH_OUT_OF_BOUNDS = 2
HEALTH_INNOVATION_INCONSISTENT = 4
HEALTH_MEASUREMENT_REFUSED = 8

_PHI_LIMIT = 8.0      # |phi| clip: a factor e^8 ~ 3000 around the nominal value


# parameter kinds in the transformed augmented state
_KIND_LOG, _KIND_LOGIT = 0, 1


@njit(cache=True)
def _fill_param_rows(S, kind, scol, tstart, tcount, nom, Pb):
    """Natural-unit parameter rows Pb (N, 30) for transformed sigma points S (N, n)."""
    for r in range(S.shape[0]):
        for j in range(kind.shape[0]):
            # sigma points may reach far beyond the mean: keep every one physical
            v = min(max(S[r, scol[j]], -_PHI_LIMIT), _PHI_LIMIT)
            if kind[j] == _KIND_LOGIT:
                val = 1.0 / (1.0 + math.exp(-v))
            else:
                val = nom[j] * math.exp(v)
            for c in range(tstart[j], tstart[j] + tcount[j]):
                Pb[r, c] = val


@njit(cache=True)
def _draw_sigmas(x, P, scale, center, sigmas):
    """Sigma points x, x +/- columns of the Cholesky factor of scale * P (eq. A.2)."""
    n = x.shape[0]
    L = np.linalg.cholesky(scale * P)
    off = 0
    if center:
        sigmas[0, :] = x
        off = 1
    for i in range(n):
        for j in range(n):
            sigmas[off + i, j] = x[j] + L[j, i]
            sigmas[off + n + i, j] = x[j] - L[j, i]


@njit(cache=True)
def _weighted_mean(W, A, out):
    """out[j] = sum_r W[r] A[r, j] (eqs. A.5, A.7)."""
    for j in range(A.shape[1]):
        acc = 0.0
        for r in range(A.shape[0]):
            acc += W[r] * A[r, j]
        out[j] = acc


@njit(cache=True)
def _weighted_cov(W, A, a_mean, B, b_mean, add, out, symmetric):
    """out = add + sum_r W[r] (A[r] - a_mean)(B[r] - b_mean)^T (eqs. A.5, A.7).

    ``symmetric`` (A is B): only the upper triangle is summed, then mirrored.
    """
    for a in range(A.shape[1]):
        for b in range(a if symmetric else 0, B.shape[1]):
            acc = add[a, b]
            for r in range(A.shape[0]):
                acc += W[r] * (A[r, a] - a_mean[a]) * (B[r, b] - b_mean[b])
            out[a, b] = acc
            if symmetric:
                out[b, a] = acc


@njit(cache=True)
def _ukf_predict(x, P, Q, sigmas, Wm, Wc, scale, center, kind, scol, tstart, tcount, nom,
                 Pb, X, a_g, U, config, h, substeps, work, ework, no_energy):
    """Sigma points (A.2), propagation through the core (A.4), mean and covariance (A.5)."""
    N = sigmas.shape[0]
    _draw_sigmas(x, P, scale, center, sigmas)
    _fill_param_rows(sigmas, kind, scol, tstart, tcount, nom, Pb)
    for r in range(N):
        for j in range(N_STATE):
            X[r, j] = sigmas[r, j]
    _rk4_rows(X, a_g, U, Pb, config, h, substeps, False, no_energy, work, ework)
    for r in range(N):
        for j in range(N_STATE):
            sigmas[r, j] = X[r, j]
    _weighted_mean(Wm, sigmas, x)
    _weighted_cov(Wc, sigmas, x, sigmas, x, Q, P, True)


@njit(cache=True)
def _ukf_update(x, P, sigmas, Wm, Wc, Pb, X, Xdot, a_g, U, config, n_acc, z_rows, y, R,
                Y, y_pred, nu):
    """Observation sigma points (A.6), their statistics (A.7) and the update (A.8).

    ``z_rows`` > 0 appends the sigma points' z_1..z_3 (modified observer).
    Returns the normalised innovation squared.
    """
    n = x.shape[0]
    N = sigmas.shape[0]
    m = n_acc + z_rows
    for r in range(N):
        for j in range(N_STATE):
            X[r, j] = sigmas[r, j]
    _derivative_rows(X, a_g, U, Pb, config, Xdot)
    for r in range(N):
        for j in range(3):
            Y[r, j] = Xdot[r, 4 + j] + a_g
        if n_acc == 4:
            Y[r, 3] = Xdot[r, 6] + Xdot[r, 7] + a_g
        for j in range(z_rows):
            Y[r, n_acc + j] = sigmas[r, 8 + j]
    _weighted_mean(Wm, Y, y_pred)
    S = np.empty((m, m))
    _weighted_cov(Wc, Y, y_pred, Y, y_pred, R, S, True)
    Pxy = np.empty((n, m))
    _weighted_cov(Wc, sigmas, x, Y, y_pred, np.zeros((n, m)), Pxy, False)
    np.linalg.cholesky(S)            # raises if S is not positive definite
    Sinv = np.linalg.inv(S)
    K = Pxy @ Sinv
    for j in range(m):
        nu[j] = y[j] - y_pred[j]
    nis = 0.0
    for a in range(m):
        for b in range(m):
            nis += nu[a] * Sinv[a, b] * nu[b]
    for a in range(n):
        acc = 0.0
        for j in range(m):
            acc += K[a, j] * nu[j]
        x[a] += acc
    KS = K @ S
    for a in range(n):
        for b in range(a, n):
            acc = 0.0
            for j in range(m):
                acc += KS[a, j] * K[b, j]
            v = 0.5 * ((P[a, b] - acc) + (P[b, a] - acc))
            P[a, b] = v
            P[b, a] = v
    return nis


@njit(cache=True)
def _output_vector(x, P, index7, kind7, nominal7, z_pseudo, has_z, nis, out):
    """The estimator's outputs: 11 states, 7 parameters (natural units), their standard
    deviations (delta method), z^e and the NIS, into ``out`` (40,)."""
    for j in range(11):
        out[j] = x[j]
        out[18 + j] = math.sqrt(max(P[j, j], 0.0))
    for j in range(7):
        i = index7[j]
        if i < 0:                      # known: nominal value, no spread
            out[11 + j] = nominal7[j]
            out[29 + j] = 0.0
            continue
        v = x[i]
        sd = math.sqrt(max(P[i, i], 0.0))
        if kind7[j] == _KIND_LOGIT:
            val = 1.0 / (1.0 + math.exp(-v))
            out[29 + j] = val * (1.0 - val) * sd
        else:
            val = nominal7[j] * math.exp(v)
            out[29 + j] = val * sd
        out[11 + j] = val
    ok = has_z
    if ok:
        for j in range(3):
            if not math.isfinite(z_pseudo[j]):
                ok = False
    for j in range(3):
        out[36 + j] = z_pseudo[j] if ok else 0.0
    out[39] = nis


class SymmetricSigmaPoints:
    """The paper's scheme (eq. A.2): 2n points x +/- columns of sqrt(n P), weights 1/(2n)."""

    center = False

    def __init__(self, n: int):
        self.n = n
        self.num_sigmas = 2 * n
        self.scale = float(n)
        self.Wm = np.full(2 * n, 1.0 / (2 * n))
        self.Wc = self.Wm.copy()

    def sigma_points(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        L = np.linalg.cholesky(self.scale * P)
        return np.vstack([x + L.T, x - L.T])


class MerweScaledSigmaPoints:
    """Van der Merwe's scaled scheme: 2n + 1 points with parameters alpha, beta, kappa."""

    center = True

    def __init__(self, n: int, alpha: float = 1.0, beta: float = 2.0, kappa: float = 0.0):
        self.n = n
        self.num_sigmas = 2 * n + 1
        lam = alpha ** 2 * (n + kappa) - n
        self.scale = float(n + lam)
        self.Wm = np.full(2 * n + 1, 1.0 / (2 * self.scale))
        self.Wc = self.Wm.copy()
        self.Wm[0] = lam / self.scale
        self.Wc[0] = lam / self.scale + (1 - alpha ** 2 + beta)

    def sigma_points(self, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        L = np.linalg.cholesky(self.scale * P)
        return np.vstack([x, x + L.T, x - L.T])


@dataclass
class ObserverSettings:
    """Tuning of the estimator (defaults documented in docs/estimator.md)."""

    observer: str = "modified"
    known: tuple[str, ...] = ()              # parameters taken as known (nominal values)
    initial_factor: float = 0.6              # initial guess = factor x nominal (paper: 0.6)
    use_damper_acceleration: bool = False
    noise_rms: float = 0.05                  # assumed sensor noise (m/s2): R = noise_rms^2
    pseudo_observation_std: float = 0.05     # std of z^e in the modified observer
    p0_displacement_std: float = 1e-6        # m
    p0_velocity_std: float = 1e-6            # m/s
    p0_hysteretic_std: float = 1e-3
    p0_parameter_std: float = 0.5            # transformed units (log, logit)
    q_displacement_std: float = 1e-9         # per step
    q_velocity_std: float = 1e-6             # per step
    q_hysteretic_std: float = 1e-4           # per step
    q_parameter_std: float = 1e-6            # per step, transformed units
    substeps: int = 1
    sigma_points: str = "symmetric"          # symmetric (paper A.2) or merwe
    redraw_sigma_points: bool = False        # paper (A.6): reuse the propagated points
    nis_window: int = 1000                   # steps of the NIS moving average

    def validate(self) -> "ObserverSettings":
        if self.observer not in OBSERVERS:
            raise ParameterError(f"observer: {self.observer!r} is not one of {', '.join(OBSERVERS)}")
        for name in self.known:
            if name not in PARAMETER_NAMES:
                raise ParameterError(
                    f"known: {name!r} is not one of {', '.join(PARAMETER_NAMES)}")
        if int(self.nis_window) != self.nis_window or self.nis_window < 1:
            raise ParameterError(f"nis_window = {self.nis_window!r}: must be a whole number >= 1")
        for name in ("initial_factor", "noise_rms", "pseudo_observation_std"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(f"{name} = {v!r}: must be a positive number")
        for name in ("p0_displacement_std", "p0_velocity_std", "p0_hysteretic_std",
                     "p0_parameter_std", "q_displacement_std", "q_velocity_std",
                     "q_hysteretic_std", "q_parameter_std"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ParameterError(f"{name} = {v!r}: must be a number >= 0")
        if int(self.substeps) != self.substeps or self.substeps < 1:
            raise ParameterError(f"substeps = {self.substeps!r}: must be a whole number >= 1")
        if self.sigma_points not in ("symmetric", "merwe"):
            raise ParameterError(f"sigma_points: {self.sigma_points!r} is not symmetric or merwe")
        return self


def parse_known(text: str) -> tuple[str, ...]:
    """``"A"``, ``"k,alpha"`` (``k`` means k_1, k_2, k_3), ``""`` -> parameter names."""
    out = []
    for tok in str(text).replace(";", ",").split(","):
        tok = tok.strip()
        if not tok:
            continue
        if tok == "k":
            out += ["k_1", "k_2", "k_3"]
        elif tok in PARAMETER_NAMES:
            out.append(tok)
        else:
            raise ParameterError(f"known: {tok!r} is not one of k, {', '.join(PARAMETER_NAMES)}")
    return tuple(dict.fromkeys(out))


INVARIANT_NAMES = ("alpha*k_1", "alpha*k_2", "alpha*k_3", "A*(1-alpha)/alpha",
                   "beta*A^(n-1)", "gamma*A^(n-1)")


def identifiable_combinations(p: dict, n: float) -> dict[str, float]:
    """The six combinations of k_1..k_3, alpha, A, beta, gamma that data can determine.

    With n and Dy known, z -> z / lam together with :func:`equivalent_parameters`
    leaves every response unchanged, so only these invariants are identifiable:
    the post-yield stiffnesses alpha k_i, the ratio of the hysteretic to the
    linear initial stiffness A (1 - alpha) / alpha, and beta A^(n-1), gamma A^(n-1).
    """
    a, A = p["alpha"], p["A"]
    return {"alpha*k_1": a * p["k_1"], "alpha*k_2": a * p["k_2"], "alpha*k_3": a * p["k_3"],
            "A*(1-alpha)/alpha": A * (1 - a) / a,
            "beta*A^(n-1)": p["beta"] * A ** (n - 1), "gamma*A^(n-1)": p["gamma"] * A ** (n - 1)}


def equivalent_parameters(p: dict, n: float, lam: float) -> dict[str, float]:
    """Another parameter set with exactly the same responses (z scaled by 1/lam).

    Writing z = lam z', eq. 6b for z' has A' = A / lam, beta' = beta lam^(n-1),
    gamma' = gamma lam^(n-1), and the story force keeps its form with
    alpha' k_i' = alpha k_i and (1 - alpha') k_i' = (1 - alpha) k_i lam, i.e.
    k_i' = k_i (alpha + (1 - alpha) lam), alpha' = alpha / (alpha + (1 - alpha) lam)
    (the same for every story, so a shared alpha stays shared).
    """
    a = p["alpha"]
    f = a + (1 - a) * lam
    return {"k_1": p["k_1"] * f, "k_2": p["k_2"] * f, "k_3": p["k_3"] * f, "alpha": a / f,
            "A": p["A"] / lam, "beta": p["beta"] * lam ** (n - 1),
            "gamma": p["gamma"] * lam ** (n - 1)}


def require_lapack() -> None:
    """numba's np.linalg (Cholesky, inverse) calls SciPy's LAPACK: without SciPy the
    compiled filter would abort the process, so refuse cleanly instead."""
    try:
        import scipy.linalg.cython_lapack  # noqa: F401
    except ImportError:
        raise ParameterError("the UKF needs SciPy at run time (numba's np.linalg uses SciPy's "
                             "LAPACK): pip install scipy") from None


def _logit(p):
    return math.log(p / (1.0 - p))


class BoucWenUKF:
    """UKF over the frame's 11 states and the unknown parameters.

    ``nominal`` is the estimator's model: masses, damping, Dy, n, the damper and
    the configuration are known; the unknown parameters start at
    ``initial_factor`` times their nominal values.
    """

    def __init__(self, nominal: PlantModel, settings: ObserverSettings | None = None):
        require_lapack()
        self.settings = s = (settings or ObserverSettings()).validate()
        self.model = nominal
        self.config = nominal.config
        self.base = nominal.parameters()
        st = nominal.structure
        for name in ("alpha", "A", "beta", "gamma"):
            if np.ptp(getattr(st, name)) != 0:
                raise ParameterError(f"{name}: the estimator shares {name} across stories; "
                                     f"got {getattr(st, name)}")
        self.nominal = {"k_1": st.k[0], "k_2": st.k[1], "k_3": st.k[2], "alpha": st.alpha[0],
                        "A": st.A[0], "beta": st.beta[0], "gamma": st.gamma[0]}
        self.unknown = tuple(n for n in PARAMETER_NAMES if n not in s.known)
        if s.observer == "modified" and np.any(st.alpha >= 1):
            raise ParameterError("observer: the modified observer needs alpha < 1 "
                                 "(eq. 18 divides by (1 - alpha) k Dy)")
        self.n = n = N_STATE + len(self.unknown)
        self.index = {name: N_STATE + j for j, name in enumerate(self.unknown)}
        # initial estimate
        self.x = np.zeros(n)
        for name in self.unknown:
            v0 = s.initial_factor * self.nominal[name]
            if name == "alpha":
                if not 0 < v0 < 1:
                    raise ParameterError(f"initial_factor: initial alpha = {v0!r} must lie in (0, 1)")
                self.x[self.index[name]] = _logit(v0)
            else:
                self.x[self.index[name]] = math.log(s.initial_factor)
        p0 = np.concatenate([np.full(4, s.p0_displacement_std), np.full(4, s.p0_velocity_std),
                             np.full(3, s.p0_hysteretic_std),
                             np.full(len(self.unknown), s.p0_parameter_std)])
        q = np.concatenate([np.full(4, s.q_displacement_std), np.full(4, s.q_velocity_std),
                            np.full(3, s.q_hysteretic_std),
                            np.full(len(self.unknown), s.q_parameter_std)])
        if not nominal.configuration.has_damper_dof:   # x_4, dx_4 are identically zero
            p0[[3, 7]] = 0.0
            q[[3, 7]] = 0.0
        self.P = np.diag(p0 ** 2)
        self.Q = np.diag(q ** 2)
        self._p_floor = 1e-30
        # measurements
        self.n_acc = 4 if (s.use_damper_acceleration and nominal.configuration.has_damper_dof) else 3
        self.n_z = 3 if s.observer == "modified" else 0
        self.m = self.n_acc + self.n_z
        self.R = np.diag(np.concatenate([np.full(self.n_acc, s.noise_rms ** 2),
                                         np.full(self.n_z, s.pseudo_observation_std ** 2)]))
        # sigma points and work buffers
        self.points = (SymmetricSigmaPoints(n) if s.sigma_points == "symmetric"
                       else MerweScaledSigmaPoints(n))
        N = self.points.num_sigmas
        self.sigmas = np.empty((N, n))
        self._X = np.empty((N, N_STATE))
        self._Xdot = np.empty((N, N_STATE))
        self._Pb = np.tile(self.base, (N, 1))
        self._Y = np.empty((N, self.m))
        self._y = np.empty(self.m)
        self._y_pred = np.empty(self.m)
        self._nu = np.empty(self.m)
        self._work = np.empty((5, N_STATE))
        self._ework = np.empty((4, 4))
        self._no_energy = np.zeros((1, 4))
        self._h = 1.0 / s.substeps
        self._p_post = self.base.copy()
        self._index7 = np.array([self.index.get(p, -1) for p in PARAMETER_NAMES], dtype=np.int64)
        self._kind7 = np.array([_KIND_LOGIT if p == "alpha" else _KIND_LOG for p in PARAMETER_NAMES],
                               dtype=np.int64)
        self._nominal7 = np.array([self.nominal[p] for p in PARAMETER_NAMES], dtype=float)
        self._no_z = np.zeros(3)
        self._x_saved = np.empty(n)
        self._P_saved = np.empty((n, n))
        self._prediction_failed = False
        # how each unknown maps onto the core's parameter vector
        kinds, scols, tstarts, tcounts, noms = [], [], [], [], []
        for name in self.unknown:
            scols.append(self.index[name])
            if name.startswith("k_"):
                kinds.append(_KIND_LOG); tstarts.append(PARAM["k"].start + int(name[2]) - 1)
                tcounts.append(1)
            else:
                kinds.append(_KIND_LOGIT if name == "alpha" else _KIND_LOG)
                tstarts.append(PARAM[name].start); tcounts.append(3)
            noms.append(self.nominal[name])
        self._map = (np.array(kinds, dtype=np.int64), np.array(scols, dtype=np.int64),
                     np.array(tstarts, dtype=np.int64), np.array(tcounts, dtype=np.int64),
                     np.array(noms, dtype=float))
        # pseudo-observation z^e from the previous posterior (None until the first update)
        self.z_pseudo: np.ndarray | None = None
        self.y_pred = np.zeros(self.m)
        self.innovation = np.zeros(self.m)
        self.nis = 0.0
        self._nis_avg = float(self.m)
        self.health = HEALTH_OK
        self.steps = 0
        self._last_inputs = (0.0, 0.0)

    # -- parameters ----------------------------------------------------------
    def _fill_parameters(self, S: np.ndarray) -> None:
        """Natural-unit parameter rows of the core for transformed sigma points S (N, n)."""
        _fill_param_rows(S, *self._map, self._Pb)

    def parameter_vector(self, x: np.ndarray | None = None) -> np.ndarray:
        """The core's parameter vector (30,) at the estimate ``x`` (default: current)."""
        x = self.x if x is None else x
        p = self.base.copy()
        _fill_param_rows(x[None, :], *self._map, p[None, :])
        return p

    def parameters(self, x: np.ndarray | None = None) -> dict[str, float]:
        """Estimates of all seven parameters in natural units (known ones: nominal)."""
        x = self.x if x is None else x
        out = dict(self.nominal)
        for name, j in self.index.items():
            v = x[j]
            out[name] = (1.0 / (1.0 + math.exp(-v)) if name == "alpha"
                         else self.nominal[name] * math.exp(v))
        return out

    def parameter_std(self) -> dict[str, float]:
        """Standard deviations in natural units (delta method through the transforms)."""
        est = self.parameters()
        out = {}
        for name in PARAMETER_NAMES:
            if name not in self.index:
                out[name] = 0.0
                continue
            sd = math.sqrt(max(self.P[self.index[name], self.index[name]], 0.0))
            v = est[name]
            out[name] = v * (1 - v) * sd if name == "alpha" else v * sd
        return out

    def outputs(self, out: np.ndarray) -> None:
        """Fill ``out`` (40,): states, parameters, their stds, z^e, NIS (the FMU's outputs)."""
        z = self.z_pseudo if self.z_pseudo is not None else self._no_z
        _output_vector(self.x, self.P, self._index7, self._kind7, self._nominal7, z,
                       self.n_z > 0 and self.z_pseudo is not None, self.nis, out)

    def state_std(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.P)[:N_STATE], 0.0))

    # -- the filter ------------------------------------------------------------
    def _repair_covariance(self) -> None:
        P = 0.5 * (self.P + self.P.T)
        w, V = np.linalg.eigh(P)
        floor = max(1e-12 * max(float(np.max(w)), 0.0), self._p_floor)
        self.P = np.ascontiguousarray((V * np.maximum(w, floor)) @ V.T)
        self.P = 0.5 * (self.P + self.P.T)
        self.health |= HEALTH_COVARIANCE_REPAIRED

    def fx(self, sigmas: np.ndarray, a_g: float, U: float, dt: float) -> np.ndarray:
        """Process model: propagate sigma points (N, n) over one step; returns a new array."""
        out = np.array(sigmas, dtype=float)
        Pb = np.tile(self.base, (len(out), 1))
        _fill_param_rows(out, *self._map, Pb)
        X = np.ascontiguousarray(out[:, :N_STATE])
        _rk4_rows(X, float(a_g), float(U), Pb, self.config, dt * self._h,
                  self.settings.substeps, False, self._no_energy, self._work, self._ework)
        out[:, :N_STATE] = X
        return out

    def hx(self, sigmas: np.ndarray, a_g: float, U: float) -> np.ndarray:
        """Measurement model: absolute accelerations (and z, modified) of sigma points."""
        sig = np.asarray(sigmas, dtype=float)
        Pb = np.tile(self.base, (len(sig), 1))
        _fill_param_rows(sig, *self._map, Pb)
        X = np.ascontiguousarray(sig[:, :N_STATE])
        Xdot = np.empty_like(X)
        _derivative_rows(X, float(a_g), float(U), Pb, self.config, Xdot)
        cols = [Xdot[:, 4] + a_g, Xdot[:, 5] + a_g, Xdot[:, 6] + a_g]
        if self.n_acc == 4:
            cols.append(Xdot[:, 6] + Xdot[:, 7] + a_g)
        if self.n_z:
            cols += [sig[:, 8], sig[:, 9], sig[:, 10]]
        return np.column_stack(cols)

    def predict(self, a_g: float, U: float, dt: float) -> None:
        """Eqs. A.2, A.4, A.5: sigma points through fx, predicted mean and covariance.

        If the prediction is not finite (a sigma point's parameters made the
        structure's RK4 unstable), the estimate before the step is kept and
        health bit 2 is set."""
        np.copyto(self._x_saved, self.x)
        np.copyto(self._P_saved, self.P)
        pts = self.points
        args = (self.Q, self.sigmas, pts.Wm, pts.Wc, pts.scale, pts.center, *self._map,
                self._Pb, self._X, float(a_g), float(U), self.config, dt * self._h,
                self.settings.substeps, self._work, self._ework, self._no_energy)
        try:
            _ukf_predict(self.x, self.P, *args)
        except np.linalg.LinAlgError:
            self._repair_covariance()
            _ukf_predict(self.x, self.P, *args)
        if not (math.isfinite(float(self.x.sum())) and math.isfinite(float(self.P.sum()))):
            np.copyto(self.x, self._x_saved)
            np.copyto(self.P, self._P_saved)
            self.health |= HEALTH_OUT_OF_BOUNDS
            self._prediction_failed = True
            return
        self._prediction_failed = False
        if self.settings.redraw_sigma_points:
            # sigma points of (x-, P-), so that Q enters S and Pxy (a linear KF exactly)
            try:
                _draw_sigmas(self.x, self.P, pts.scale, pts.center, self.sigmas)
            except np.linalg.LinAlgError:
                self._repair_covariance()
                _draw_sigmas(self.x, self.P, pts.scale, pts.center, self.sigmas)
            _fill_param_rows(self.sigmas, *self._map, self._Pb)

    def update(self, acc: np.ndarray, a_g: float, U: float) -> None:
        """Eqs. A.6-A.8 with the measured accelerations (and z^e, modified observer)."""
        s = self.settings
        y = self._y
        y[: self.n_acc] = acc[: self.n_acc]
        z_rows = 0
        if self.n_z and self.z_pseudo is not None and math.isfinite(float(self.z_pseudo.sum())):
            y[self.n_acc:] = self.z_pseudo
            z_rows = 3
        m = self.n_acc + z_rows
        R = self.R if z_rows == self.n_z else self.R[:m, :m]
        try:   # the kernel checks S before it touches x and P
            self.nis = _ukf_update(self.x, self.P, self.sigmas, self.points.Wm, self.points.Wc,
                                   self._Pb, self._X, self._Xdot, float(a_g), float(U),
                                   self.config, self.n_acc, z_rows, y[:m], R,
                                   self._Y[:, :m] if m < self.m else self._Y,
                                   self._y_pred[:m], self._nu[:m])
        except np.linalg.LinAlgError:
            # innovation covariance not positive definite: keep the prediction
            self.health |= HEALTH_COVARIANCE_REPAIRED
            self._keep_physical()
            return
        self.innovation[:] = 0.0
        self.innovation[:m] = self._nu[:m]
        self.y_pred[:] = 0.0
        self.y_pred[:m] = self._y_pred[:m]
        a = 1.0 / s.nis_window
        self._nis_avg = (1 - a) * self._nis_avg + a * self.nis
        if self._nis_avg > 3.0 * m and self.steps > s.nis_window:
            self.health |= HEALTH_INNOVATION_INCONSISTENT
        self._keep_physical()
        if self.n_z:
            # eq. 18 / A.3: z from force equilibrium with this posterior, for the next step
            if self.z_pseudo is None:
                self.z_pseudo = np.empty(3)
            _equilibrium_z_row(self.x, self._p_post, self.config, acc, float(U), self.z_pseudo)

    def _keep_physical(self) -> None:
        """Clip runaway transformed parameters; flag states beyond the Bouc-Wen bound."""
        x = self.x
        if not math.isfinite(float(x.sum())) or (
                self.n > N_STATE and float(np.abs(x[N_STATE:]).max()) > _PHI_LIMIT):
            x[N_STATE:] = np.clip(np.nan_to_num(x[N_STATE:]), -_PHI_LIMIT, _PHI_LIMIT)
            x[:N_STATE] = np.nan_to_num(x[:N_STATE])
            self.health |= HEALTH_OUT_OF_BOUNDS
        p = self._p_post
        _fill_param_rows(x[None, :], *self._map, p[None, :])
        bound = (p[PARAM["A"].start] / (p[PARAM["beta"].start] + p[PARAM["gamma"].start])
                 ) ** (1.0 / p[PARAM["n"].start])
        if max(abs(x[8]), abs(x[9]), abs(x[10])) > 1.5 * bound:
            self.health |= HEALTH_OUT_OF_BOUNDS

    def correct(self, acc: np.ndarray, a_g: float, U: float) -> None:
        """The measurement update with the accelerations ``acc`` (floors 1..3, damper)
        measured at the current time, ``a_g`` and ``U`` the inputs held over the step
        that ended there. A non-finite measurement or input is refused: no update,
        health bit 8."""
        acc = np.asarray(acc, dtype=float)
        if self._prediction_failed:
            self.z_pseudo = None
        elif (math.isfinite(a_g) and math.isfinite(U)
              and math.isfinite(float(acc[: self.n_acc].sum()))):
            self.update(acc, a_g, U)
        else:
            self.health |= HEALTH_MEASUREMENT_REFUSED
            self.z_pseudo = None     # the pseudo-observation needs this step's accelerations

    def propagate(self, a_g: float, U: float, dt: float) -> None:
        """:meth:`predict` with non-finite inputs replaced by the last finite ones."""
        if math.isfinite(a_g) and math.isfinite(U):
            self._last_inputs = (a_g, U)
        else:
            a_g, U = self._last_inputs
            self.health |= HEALTH_MEASUREMENT_REFUSED
        self.predict(a_g, U, dt)

    def step(self, acc: np.ndarray, a_g: float, U: float, dt: float) -> int:
        """Predict over [t_k, t_k + dt] with a_g, U held, then update with the
        accelerations measured at t_k + dt. A non-finite measurement is refused:
        prediction only, health flag 8. Returns the health flag of this step."""
        self.health = HEALTH_OK
        self.propagate(a_g, U, dt)
        self.correct(acc, a_g, U)
        self.steps += 1
        return self.health
