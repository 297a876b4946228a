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
objects with weights ``Wm``, ``Wc`` (sigma_points.py, with the kernels of the
unscented transform).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .dynamics import (_A, _BETA, _GAMMA, _N, HAVE_NUMBA, N_PARAM, N_STATE, PARAM, PlantModel,
                       _derivative_rows, _equilibrium_z_row, _rk4_rows, njit)
from .health import _monitor_update
from .parameters import ParameterError
from .sigma_points import (MerweScaledSigmaPoints, SymmetricSigmaPoints, _cholesky_lower,
                           _deviations, _draw_sigmas, _weighted_cov, _weighted_mean)

PARAMETER_NAMES = ("k_1", "k_2", "k_3", "alpha", "A", "beta", "gamma")
OBSERVERS = ("modified", "acceleration")

# health flag bits
HEALTH_OK = 0
HEALTH_COVARIANCE_REPAIRED = 1
HEALTH_OUT_OF_BOUNDS = 2
HEALTH_INNOVATION_INCONSISTENT = 4
HEALTH_MEASUREMENT_REFUSED = 8
#: variance (m2/s4) given to a masked sensor's row of R: sigma = 1e6 m/s2, so that the update
#: takes nothing from it (its Kalman gain column is about 1e-12 of a healthy one's)
MASKED_VARIANCE = 1.0e12

_PHI_LIMIT = 8.0      # |phi| clip: a factor e^8 ~ 3000 around the nominal value
_FLOAT_MAX = float(np.finfo(np.float64).max)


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


# -- the filter's arrays ----------------------------------------------------------
# Everything the kernels use lives in one flat float array ``ws`` (the estimate x, P,
# Q, R, the sigma points and every work buffer), allocated once per filter, and one
# int array ``iw``: a header (settings), then ``(offset, rows, cols)`` of the 2-D
# buffer number i (the names below, in this order), then the rows of ``imap`` (see
# _fill_param_rows). Two arrays instead of thirty keep numba's per-call argument
# unboxing (about 0.1 us per array) out of the step.
_BUFFERS = ("x", "P", "Q", "R", "W", "scale", "nom", "base", "sigmas", "Pb", "X", "Xdot",
            "work", "ework", "no_energy", "L", "x_saved", "P_saved", "Dx", "WDx", "Y", "Dy",
            "WDy", "S", "Ls", "Pxy", "B", "vec", "p_post", "z")
(_B_X_EST, _B_P, _B_Q, _B_R, _B_W, _B_SCALE, _B_NOM, _B_BASE, _B_SIGMAS, _B_PB, _B_X, _B_XDOT,
 _B_WORK, _B_EWORK, _B_NO_ENERGY, _B_L, _B_X_SAVED, _B_P_SAVED, _B_DX, _B_WDX, _B_Y, _B_DY,
 _B_WDY, _B_S, _B_LS, _B_PXY, _B_B, _B_VEC, _B_P_POST, _B_Z) = range(len(_BUFFERS))
_N_BUFFERS = len(_BUFFERS)
# header of iw
(_I_CONFIG, _I_SUBSTEPS, _I_CENTER, _I_REDRAW, _I_N_ACC, _I_N_Z, _I_K) = range(7)
_I_LAYOUT = 7

# statuses of the predict and update kernels
_OK, _NOT_POSITIVE_DEFINITE, _NOT_FINITE, _REDRAW_NOT_POSITIVE_DEFINITE, _REFUSED = 0, 1, 2, 3, 4


def _buffer_shapes(n: int, N: int, m: int, k: int) -> dict[str, tuple[int, int]]:
    """Shapes of the work buffers: n states, N sigma points, m measurements at most,
    k unknown parameters."""
    return {"x": (1, n), "P": (n, n), "Q": (n, n), "R": (m, m), "W": (2, N), "scale": (1, 1),
            "nom": (1, k), "base": (1, N_PARAM), "sigmas": (N, n),
            "Pb": (N, N_PARAM), "X": (N, N_STATE), "Xdot": (N, N_STATE), "work": (5, N_STATE),
            "ework": (4, 4), "no_energy": (1, 4), "L": (n, n), "x_saved": (1, n),
            "P_saved": (n, n), "Dx": (n, N), "WDx": (n, N), "Y": (N, m), "Dy": (m, N),
            "WDy": (m, N), "S": (m, m), "Ls": (m, m), "Pxy": (n, m), "B": (n, m),
            "vec": (3, m), "p_post": (1, N_PARAM), "z": (1, 3)}


if HAVE_NUMBA:
    import numba
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def _float_pointer(typingctx, address):
        """The address (an integer) as a float64 pointer, for numba.carray."""
        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(types.CPointer(types.float64)))
        return types.CPointer(types.float64)(types.uintp), codegen

    @njit(cache=True)
    def _view(ws, offset, rows, cols):
        """ws[offset:offset + rows * cols] as a C-contiguous (rows, cols) array, inside a
        kernel only (it holds no reference to ws). reshape would cost 40 ns a call (a
        C helper), about 1.5 us per step over the 40 buffers a step uses."""
        return numba.carray(_float_pointer(ws.ctypes.data + 8 * offset), (rows, cols))
else:  # pragma: no cover - exercised only where numba is absent
    def _view(ws, offset, rows, cols):
        return ws[offset:offset + rows * cols].reshape(rows, cols)


@njit(cache=True)
def _copy_rows(dst, src):
    """dst[:] = src for 1-D arrays, as a loop: a slice assignment would compile numba's
    broadcast check with its formatted error message (seconds of compile, never used)."""
    for j in range(dst.shape[0]):
        dst[j] = src[j]


@njit(cache=True)
def _copy_matrix(dst, src):
    """dst[:, :] = src for 2-D arrays of the same shape (see :func:`_copy_rows`)."""
    for i in range(dst.shape[0]):
        for j in range(dst.shape[1]):
            dst[i, j] = src[i, j]


@njit(cache=True, inline="always")
def _buf(ws, iw, i):
    """Buffer i of the work array as a (rows, cols) view."""
    j = _I_LAYOUT + 3 * i
    return _view(ws, iw[j], iw[j + 1], iw[j + 2])


@njit(cache=True, inline="always")
def _part(ws, iw, i, rows, cols):
    """The first rows * cols entries of buffer i as a contiguous (rows, cols) view."""
    return _view(ws, iw[_I_LAYOUT + 3 * i], rows, cols)


@njit(cache=True)
def _fill_params(S, ws, iw, Pb):
    """_fill_param_rows for the rows S with the filter's map of unknown parameters."""
    k = iw[_I_K]
    o = _I_LAYOUT + 3 * _N_BUFFERS
    _fill_param_rows(S, iw[o:o + k], iw[o + k:o + 2 * k], iw[o + 2 * k:o + 3 * k],
                     iw[o + 3 * k:o + 4 * k], _buf(ws, iw, _B_NOM)[0], Pb)


@njit(cache=True)
def _fill_sigma_params(x, L, center, ws, iw, Pb):
    """The parameter rows Pb of the sigma points x, x + L[:, i], x - L[:, i] (eq. A.2):
    :func:`_fill_param_rows` with one exp per pair instead of two, e^(x +/- l) =
    e^x e^(+/-l) (equal up to rounding), and none where l = 0 (L is lower triangular,
    so a parameter's column is x itself for every sigma point past its own index)."""
    k = iw[_I_K]
    o = _I_LAYOUT + 3 * _N_BUFFERS
    kind, scol, tstart = iw[o:o + k], iw[o + k:o + 2 * k], iw[o + 2 * k:o + 3 * k]
    tcount, nom = iw[o + 3 * k:o + 4 * k], _buf(ws, iw, _B_NOM)[0]
    n = x.shape[0]
    off = 1 if center else 0
    for j in range(k):
        c = scol[j]
        logit = kind[j] == _KIND_LOGIT
        xc = x[c]
        e0 = math.exp(-xc if logit else xc)       # e^(-v) for the logit, e^v for the log
        for r in range(-off, n):                    # r = -1: the centre point
            l = 0.0 if r < 0 else L[c, r]
            v_plus, v_minus = xc + l, xc - l
            if l == 0.0 and abs(xc) <= _PHI_LIMIT:
                e_plus = e_minus = e0
            elif abs(v_plus) <= _PHI_LIMIT and abs(v_minus) <= _PHI_LIMIT:
                f = math.exp(-l if logit else l)
                e_plus, e_minus = e0 * f, e0 / f
            else:                                   # clipped as in _fill_param_rows
                v_plus = min(max(v_plus, -_PHI_LIMIT), _PHI_LIMIT)
                v_minus = min(max(v_minus, -_PHI_LIMIT), _PHI_LIMIT)
                e_plus = math.exp(-v_plus if logit else v_plus)
                e_minus = math.exp(-v_minus if logit else v_minus)
            if logit:
                val_plus, val_minus = 1.0 / (1.0 + e_plus), 1.0 / (1.0 + e_minus)
            else:
                val_plus, val_minus = nom[j] * e_plus, nom[j] * e_minus
            for col in range(tstart[j], tstart[j] + tcount[j]):
                if r < 0:
                    Pb[0, col] = val_plus
                else:
                    Pb[off + r, col] = val_plus
                    Pb[off + n + r, col] = val_minus


@njit(cache=True)
def _all_finite(A):
    for v in A.ravel():
        if not math.isfinite(v):
            return False
    return True


@njit(cache=True)
def _ukf_predict(ws, iw, a_g, U, h):
    """Sigma points (A.2), propagation through the core (A.4), mean and covariance (A.5).

    Returns _OK; _NOT_POSITIVE_DEFINITE (P could not be factorised: nothing changed);
    _NOT_FINITE (a sigma point's parameters made RK4 unstable: x and P restored);
    _REDRAW_NOT_POSITIVE_DEFINITE (redraw set: the predicted P could not be factorised
    to redraw the points from (x-, P-)). h: the RK4 step (dt / substeps).
    """
    x, P, Q = _buf(ws, iw, _B_X_EST)[0], _buf(ws, iw, _B_P), _buf(ws, iw, _B_Q)
    scale, center = _buf(ws, iw, _B_SCALE)[0, 0], iw[_I_CENTER] != 0
    sigmas, L = _buf(ws, iw, _B_SIGMAS), _buf(ws, iw, _B_L)
    if not _draw_sigmas(x, P, scale, center, sigmas, L):
        return _NOT_POSITIVE_DEFINITE
    W, Pb, X = _buf(ws, iw, _B_W), _buf(ws, iw, _B_PB), _buf(ws, iw, _B_X)
    _fill_sigma_params(x, L, center, ws, iw, Pb)
    N = sigmas.shape[0]
    for r in range(N):
        for j in range(N_STATE):
            X[r, j] = sigmas[r, j]
    _rk4_rows(X, a_g, U, Pb, iw[_I_CONFIG], h, iw[_I_SUBSTEPS], False,
              _buf(ws, iw, _B_NO_ENERGY), _buf(ws, iw, _B_WORK), _buf(ws, iw, _B_EWORK))
    for r in range(N):
        for j in range(N_STATE):
            sigmas[r, j] = X[r, j]
    x_saved, P_saved = _buf(ws, iw, _B_X_SAVED)[0], _buf(ws, iw, _B_P_SAVED)
    _copy_rows(x_saved, x)
    _copy_matrix(P_saved, P)
    Dx, WDx = _buf(ws, iw, _B_DX), _buf(ws, iw, _B_WDX)
    _weighted_mean(W[0], sigmas, x)
    _deviations(W[1], sigmas, x, Dx, WDx)
    _weighted_cov(WDx, Dx, Q, P, True)
    finite = _all_finite(x)
    for i in range(x.shape[0]):
        # (an off-diagonal entry is finite when both its diagonal entries are: the sums
        # are over products of the same deviations)
        finite = finite and math.isfinite(P[i, i])
    if not finite:
        _copy_rows(x, x_saved)
        _copy_matrix(P, P_saved)
        return _NOT_FINITE
    if iw[_I_REDRAW]:
        return _redraw_sigmas(ws, iw)
    return _OK


@njit(cache=True)
def _redraw_sigmas(ws, iw):
    """Sigma points of (x-, P-) with their parameter rows, so that Q enters S and Pxy."""
    sigmas = _buf(ws, iw, _B_SIGMAS)
    if not _draw_sigmas(_buf(ws, iw, _B_X_EST)[0], _buf(ws, iw, _B_P),
                        _buf(ws, iw, _B_SCALE)[0, 0], iw[_I_CENTER] != 0, sigmas,
                        _buf(ws, iw, _B_L)):
        return _REDRAW_NOT_POSITIVE_DEFINITE
    _fill_params(sigmas, ws, iw, _buf(ws, iw, _B_PB))
    return _OK


@njit(cache=True)
def _clip_to_physical(ws, iw):
    """Clip runaway transformed parameters (and replace non-finite states); flag states
    beyond 1.5 times the Bouc-Wen bound (A / (beta + gamma))^(1/n) of the estimate.
    Leaves the estimate's parameter vector in the ``p_post`` buffer; returns the
    health bits."""
    health = HEALTH_OK
    x = _buf(ws, iw, _B_X_EST)[0]
    n = x.shape[0]
    runaway = not _all_finite(x)
    for j in range(N_STATE, n):
        if abs(x[j]) > _PHI_LIMIT:
            runaway = True
    if runaway:                        # np.nan_to_num, then clip the parameters
        for j in range(n):
            v = x[j]
            if math.isnan(v):
                v = 0.0
            elif math.isinf(v):
                v = _FLOAT_MAX if v > 0 else -_FLOAT_MAX
            if j >= N_STATE:
                v = min(max(v, -_PHI_LIMIT), _PHI_LIMIT)
            x[j] = v
        health |= HEALTH_OUT_OF_BOUNDS
    p = _buf(ws, iw, _B_P_POST)
    _fill_params(_buf(ws, iw, _B_X_EST), ws, iw, p)
    p = p[0]
    bound = (p[_A] / (p[_BETA] + p[_GAMMA])) ** (1.0 / p[_N])
    if max(abs(x[8]), abs(x[9]), abs(x[10])) > 1.5 * bound:
        health |= HEALTH_OUT_OF_BOUNDS
    return health


@njit(cache=True)
def _ukf_update(ws, iw, acc, a_g, U, use_z):
    """Observation sigma points (A.6), their statistics (A.7) and the update (A.8).

    The measurements are ``acc[:n_acc]`` and, if ``use_z`` (modified observer), the
    pseudo-observation z^e of the ``z`` buffer (if finite) against the sigma points'
    z_1..z_3.
    With S = Ls Ls^T and B = Pxy Ls^-T: K nu = B (Ls^-1 nu), K S K^T = B B^T and
    NIS = |Ls^-1 nu|^2, so P stays symmetric by construction and no inverse is formed.
    Then the estimate is kept physical and, with ``n_z``, eq. 18 (A.3) gives the next
    z^e from this posterior. Returns (status, health bits, NIS, rows used): _REFUSED (a
    non-finite acceleration: nothing changed) or _NOT_POSITIVE_DEFINITE (S: nothing
    changed, the estimate only kept physical) or _OK.
    """
    n_acc, config = iw[_I_N_ACC], iw[_I_CONFIG]
    for j in range(n_acc):
        if not math.isfinite(acc[j]):
            return _REFUSED, HEALTH_OK, 0.0, 0
    x, P, R = _buf(ws, iw, _B_X_EST)[0], _buf(ws, iw, _B_P), _buf(ws, iw, _B_R)
    n = x.shape[0]
    sigmas, Pb, X, Xdot = (_buf(ws, iw, _B_SIGMAS), _buf(ws, iw, _B_PB),
                           _buf(ws, iw, _B_X), _buf(ws, iw, _B_XDOT))
    W, vec, zbuf = _buf(ws, iw, _B_W), _buf(ws, iw, _B_VEC), _buf(ws, iw, _B_Z)[0]
    N = sigmas.shape[0]
    z_rows = 3 if use_z else 0
    for j in range(z_rows):
        if not math.isfinite(zbuf[j]):
            z_rows = 0
    m = n_acc + z_rows
    for r in range(N):
        for j in range(N_STATE):
            X[r, j] = sigmas[r, j]
    _derivative_rows(X, a_g, U, Pb, config, Xdot)
    Y = _part(ws, iw, _B_Y, N, m)
    for r in range(N):
        for j in range(3):
            Y[r, j] = Xdot[r, 4 + j] + a_g
        if n_acc == 4:
            Y[r, 3] = Xdot[r, 6] + Xdot[r, 7] + a_g
        for j in range(z_rows):
            Y[r, n_acc + j] = sigmas[r, 8 + j]
    y_pred, nu, w = vec[0, :m], vec[1, :m], vec[2, :m]
    _weighted_mean(W[0], Y, y_pred)
    Dy, WDy = _part(ws, iw, _B_DY, m, N), _part(ws, iw, _B_WDY, m, N)
    _deviations(W[1], Y, y_pred, Dy, WDy)
    S = _part(ws, iw, _B_S, m, m)
    _weighted_cov(WDy, Dy, R[:m, :m], S, True)
    Ls = _part(ws, iw, _B_LS, m, m)
    if not _cholesky_lower(S, 1.0, Ls):
        return _NOT_POSITIVE_DEFINITE, _clip_to_physical(ws, iw), 0.0, m
    Dx, WDx = _buf(ws, iw, _B_DX), _buf(ws, iw, _B_WDX)
    if iw[_I_REDRAW]:        # otherwise the prediction's, of these very points about x
        _deviations(W[1], sigmas, x, Dx, WDx)
    Pxy = _part(ws, iw, _B_PXY, n, m)
    _weighted_cov(WDx, Dy, R[:0, :0], Pxy, False)
    B = _part(ws, iw, _B_B, n, m)
    for a in range(n):                 # B = Pxy Ls^-T: forward substitution per row
        for j in range(m):
            s = Pxy[a, j]
            for q in range(j):
                s -= B[a, q] * Ls[j, q]
            B[a, j] = s / Ls[j, j]
    nis = 0.0
    for j in range(m):                 # w = Ls^-1 nu
        nu[j] = (acc[j] if j < n_acc else zbuf[j - n_acc]) - y_pred[j]
        s = nu[j]
        for q in range(j):
            s -= Ls[j, q] * w[q]
        w[j] = s / Ls[j, j]
        nis += w[j] * w[j]
    for r in range(vec.shape[0]):
        for j in range(m, vec.shape[1]):
            vec[r, j] = 0.0
    for a in range(n):
        s = 0.0
        for j in range(m):
            s += B[a, j] * w[j]
        x[a] += s
    for a in range(n):
        for b in range(a, n):
            s = 0.0
            for j in range(m):
                s += B[a, j] * B[b, j]
            v = 0.5 * ((P[a, b] - s) + (P[b, a] - s))
            P[a, b] = v
            P[b, a] = v
    health = _clip_to_physical(ws, iw)
    if iw[_I_N_Z]:
        _equilibrium_z_row(x, _buf(ws, iw, _B_P_POST)[0], config, acc, U, zbuf)
    return _OK, health, nis, m


@njit(cache=True)
def _ukf_step(ws, iw, acc, a_g, U, h, use_z):
    """:func:`_ukf_predict`, then, if it succeeded, :func:`_ukf_update`: one call per
    step. Returns the predict status and the update's four results."""
    status = _ukf_predict(ws, iw, a_g, U, h)
    if status != _OK:
        return status, _OK, HEALTH_OK, 0.0, 0
    update_status, health, nis, m = _ukf_update(ws, iw, acc, a_g, U, use_z)
    return _OK, update_status, health, nis, m


@njit(cache=True)
def _output_vector(ws, iw, map7, has_z, nis, out):
    """The estimator's outputs: 11 states, 7 parameters (natural units), their standard
    deviations (delta method), z^e and the NIS, into ``out`` (40,). ``map7`` (3, 7): per
    parameter its column in x (-1: known), its transform, its nominal value. Returns the
    index of the first non-finite output, -1 if all are finite."""
    x, P, z_pseudo = _buf(ws, iw, _B_X_EST)[0], _buf(ws, iw, _B_P), _buf(ws, iw, _B_Z)[0]
    for j in range(11):
        out[j] = x[j]
        out[18 + j] = math.sqrt(max(P[j, j], 0.0))
    for j in range(7):
        i = int(map7[0, j])
        if i < 0:                      # known: nominal value, no spread
            out[11 + j] = map7[2, j]
            out[29 + j] = 0.0
            continue
        v = x[i]
        sd = math.sqrt(max(P[i, i], 0.0))
        if int(map7[1, j]) == _KIND_LOGIT:
            val = 1.0 / (1.0 + math.exp(-v))
            out[29 + j] = val * (1.0 - val) * sd
        else:
            val = map7[2, j] * math.exp(v)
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
    for j in range(40):
        if not math.isfinite(out[j]):
            return j
    return -1


@njit(cache=True)
def _outputs_and_health(ws, iw, map7, has_z, nis, out, dof, refused, repaired, fs, js, ring):
    """:func:`_output_vector`, then the health monitor's step (health._monitor_update) on
    this estimate, in one call: returns (first non-finite output or -1, alarm bits)."""
    j = _output_vector(ws, iw, map7, has_z, nis, out)
    bits = _monitor_update(nis, dof, refused, repaired, _buf(ws, iw, _B_X_EST)[0],
                           _buf(ws, iw, _B_P), out[11:18], fs, js, ring)
    return j, bits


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
        x0 = np.zeros(n)
        for name in self.unknown:
            v0 = s.initial_factor * self.nominal[name]
            if name == "alpha":
                if not 0 < v0 < 1:
                    raise ParameterError(f"initial_factor: initial alpha = {v0!r} must lie in (0, 1)")
                x0[self.index[name]] = _logit(v0)
            else:
                x0[self.index[name]] = math.log(s.initial_factor)
        p0 = np.concatenate([np.full(4, s.p0_displacement_std), np.full(4, s.p0_velocity_std),
                             np.full(3, s.p0_hysteretic_std),
                             np.full(len(self.unknown), s.p0_parameter_std)])
        q = np.concatenate([np.full(4, s.q_displacement_std), np.full(4, s.q_velocity_std),
                            np.full(3, s.q_hysteretic_std),
                            np.full(len(self.unknown), s.q_parameter_std)])
        if not nominal.configuration.has_damper_dof:   # x_4, dx_4 are identically zero
            p0[[3, 7]] = 0.0
            q[[3, 7]] = 0.0
        self._p_floor = 1e-30
        # measurements
        self.n_acc = 4 if (s.use_damper_acceleration and nominal.configuration.has_damper_dof) else 3
        self.n_z = 3 if s.observer == "modified" else 0
        self.m = self.n_acc + self.n_z
        # sigma points
        self.points = (SymmetricSigmaPoints(n) if s.sigma_points == "symmetric"
                       else MerweScaledSigmaPoints(n))
        N = self.points.num_sigmas
        # how each unknown maps onto the core's parameter vector (imap rows: kind, state
        # column, first parameter column, count), with the nominal values
        kinds, scols, tstarts, tcounts = [], [], [], []
        for name in self.unknown:
            scols.append(self.index[name])
            if name.startswith("k_"):
                kinds.append(_KIND_LOG); tstarts.append(PARAM["k"].start + int(name[2]) - 1)
                tcounts.append(1)
            else:
                kinds.append(_KIND_LOGIT if name == "alpha" else _KIND_LOG)
                tstarts.append(PARAM[name].start); tcounts.append(3)
        imap = np.array([kinds, scols, tstarts, tcounts], dtype=np.int64).reshape(4, -1)
        nom = np.array([self.nominal[name] for name in self.unknown], dtype=float)
        self._map = (*imap, nom)
        # the filter's arrays (see _BUFFERS)
        shapes = _buffer_shapes(n, N, self.m, len(self.unknown))
        layout, offset = [], 0
        for name in _BUFFERS:
            rows, cols = shapes[name]
            layout.append((offset, rows, cols))
            offset += rows * cols
        self._layout = {name: tuple(int(v) for v in row) for name, row in zip(_BUFFERS, layout)}
        header = [self.config, s.substeps, int(self.points.center),
                  int(s.redraw_sigma_points), self.n_acc, self.n_z, len(self.unknown)]
        assert len(header) == _I_LAYOUT
        self._iw = np.concatenate([np.array(header, dtype=np.int64),
                                   np.array(layout, dtype=np.int64).ravel(), imap.ravel()])
        self._ws = np.zeros(offset)
        self.x = x0
        self.P = np.diag(p0 ** 2)
        self.Q = np.diag(q ** 2)
        self.R = np.diag(np.concatenate([np.full(self.n_acc, s.noise_rms ** 2),
                                         np.full(self.n_z, s.pseudo_observation_std ** 2)]))
        self._buffer("W")[:] = (self.points.Wm, self.points.Wc)
        self._buffer("scale")[0, 0] = self.points.scale
        self._buffer("nom")[0] = nom
        self._buffer("base")[0] = self.base
        self._buffer("Pb")[:] = self.base
        self._buffer("p_post")[0] = self.base
        self._h = 1.0 / s.substeps
        self._index7 = np.array([self.index.get(p, -1) for p in PARAMETER_NAMES], dtype=np.int64)
        self._kind7 = np.array([_KIND_LOGIT if p == "alpha" else _KIND_LOG for p in PARAMETER_NAMES],
                               dtype=np.int64)
        self._nominal7 = np.array([self.nominal[p] for p in PARAMETER_NAMES], dtype=float)
        self._map7 = np.array([self._index7, self._kind7, self._nominal7], dtype=float)
        self._prediction_failed = False
        # pseudo-observation z^e from the previous posterior (none until the first update)
        self._has_z = False
        self.nis = 0.0
        self._nis_avg = float(self.m)
        self.health = HEALTH_OK
        self.steps = 0
        self._last_inputs = (0.0, 0.0)
        #: bit j set: accelerometer j + 1 is masked (:meth:`mask_sensor`)
        self.masked = 0
        self._acc = np.zeros(self.n_acc)

    # -- a reduced sensor set (fault isolation, :mod:`.isolation`) -----------------
    def mask_sensor(self, j: int) -> None:
        """Do without accelerometer ``j`` (0-based) from now on.

        Its row of R becomes :data:`MASKED_VARIANCE`, so the update takes nothing from it,
        and its reading is replaced by the filter's own predicted measurement of the last
        update before each step (what eq. 18's pseudo-observation and the update see; a
        non-finite or failed reading is then no longer a refusal). The filter is then the
        UKF of the remaining sensors, designed with the same model, noise and tuning: no
        table is needed. :attr:`dof` drops by one.
        """
        if not 0 <= j < self.n_acc:
            raise ParameterError(f"sensor index {j!r}: this filter reads accelerometers "
                                 f"0..{self.n_acc - 1}")
        R = self.R
        R[j, j] = MASKED_VARIANCE
        self.masked |= 1 << j

    @property
    def dof(self) -> int:
        """Measurements the next update uses: the unmasked accelerations and, once the
        pseudo-observation exists, its three rows."""
        used = self.n_acc - (bin(self.masked).count("1") if self.masked else 0)
        return used + (self.n_z if self.n_z and self._has_z else 0)

    def copy_from(self, other: "BoucWenUKF") -> None:
        """Take over the whole state of ``other`` (a filter of the same model and size):
        estimate, covariance, sigma points, R (with its masks), the pseudo-observation."""
        if other._ws.shape != self._ws.shape or not np.array_equal(other._iw, self._iw):
            raise ParameterError("copy_from: the filters differ in size or layout")
        self._ws[:] = other._ws
        for name in ("_has_z", "nis", "_nis_avg", "health", "steps", "_last_inputs",
                     "_prediction_failed", "masked"):
            setattr(self, name, getattr(other, name))

    def _substitute_masked(self, acc) -> np.ndarray:
        """``acc`` with each masked reading replaced by the last predicted measurement."""
        out = self._acc
        vec = self._buffer("vec")[0]
        for j in range(self.n_acc):
            out[j] = vec[j] if self.masked & (1 << j) else acc[j]
        return out

    # -- the filter's arrays: views into the one work array ----------------------
    def _buffer(self, name: str) -> np.ndarray:
        """A view of the buffer ``name`` (see _BUFFERS)."""
        offset, rows, cols = self._layout[name]
        return self._ws[offset:offset + rows * cols].reshape(rows, cols)

    @property
    def x(self) -> np.ndarray:
        """The estimate (n,): 11 states, then the unknown parameters (transformed)."""
        return self._buffer("x")[0]

    @x.setter
    def x(self, value) -> None:
        self._buffer("x")[0] = value

    @property
    def P(self) -> np.ndarray:
        """Its covariance (n, n)."""
        return self._buffer("P")

    @P.setter
    def P(self, value) -> None:
        self._buffer("P")[:] = value

    @property
    def Q(self) -> np.ndarray:
        """Process noise covariance per step (n, n)."""
        return self._buffer("Q")

    @Q.setter
    def Q(self, value) -> None:
        self._buffer("Q")[:] = value

    @property
    def R(self) -> np.ndarray:
        """Measurement noise covariance (m, m): accelerations, then z^e (modified)."""
        return self._buffer("R")

    @R.setter
    def R(self, value) -> None:
        self._buffer("R")[:] = value

    @property
    def sigmas(self) -> np.ndarray:
        """The current sigma points (N, n): propagated, or redrawn from (x-, P-)."""
        return self._buffer("sigmas")

    @property
    def z_pseudo(self) -> np.ndarray | None:
        """The eq. 18 pseudo-observation z^e for the next update (None until the first)."""
        return self._buffer("z")[0] if self._has_z else None

    @property
    def y_pred(self) -> np.ndarray:
        """Predicted measurement of the last update (zeros beyond the rows it used)."""
        return self._buffer("vec")[0].copy()

    @property
    def innovation(self) -> np.ndarray:
        """Innovation of the last update (zeros beyond the rows it used)."""
        return self._buffer("vec")[1].copy()

    # -- parameters ----------------------------------------------------------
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

    def outputs(self, out: np.ndarray) -> int:
        """Fill ``out`` (40,): states, parameters, their stds, z^e, NIS (the FMU's outputs).
        Returns the index of the first non-finite output, -1 if all are finite."""
        return _output_vector(self._ws, self._iw, self._map7, self.n_z > 0 and self._has_z,
                              self.nis, out)

    def outputs_and_health(self, out: np.ndarray, monitor, dof: int, refused: bool,
                           repaired: bool) -> tuple[int, int]:
        """:meth:`outputs`, then ``monitor.update`` (a :class:`HealthMonitor`) with this
        step's NIS over ``dof`` measurements, the estimate, its covariance and the seven
        parameters of ``out``, in one compiled call. Returns (the first non-finite output
        or -1, the monitor's alarm bits)."""
        return _outputs_and_health(self._ws, self._iw, self._map7,
                                   self.n_z > 0 and self._has_z, self.nis, out, dof,
                                   refused, repaired, *monitor.arrays)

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
                  self.settings.substeps, False, np.zeros((1, 4)), np.empty((5, N_STATE)),
                  np.empty((4, 4)))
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
        self._predicted(_ukf_predict(self._ws, self._iw, float(a_g), float(U), dt * self._h),
                        a_g, U, dt)

    def _predicted(self, status: int, a_g: float, U: float, dt: float) -> None:
        """Act on the status of the predict kernel."""
        if status == _NOT_POSITIVE_DEFINITE:
            self._repair_covariance()
            status = _ukf_predict(self._ws, self._iw, float(a_g), float(U), dt * self._h)
            if status == _NOT_POSITIVE_DEFINITE:
                raise np.linalg.LinAlgError("P is not positive definite after its repair")
        if status == _NOT_FINITE:
            self.health |= HEALTH_OUT_OF_BOUNDS
            self._prediction_failed = True
            return
        self._prediction_failed = False
        if status == _REDRAW_NOT_POSITIVE_DEFINITE:
            # sigma points of (x-, P-), so that Q enters S and Pxy (a linear KF exactly)
            self._repair_covariance()
            if _redraw_sigmas(self._ws, self._iw) != _OK:
                raise np.linalg.LinAlgError("P is not positive definite after its repair")

    def update(self, acc: np.ndarray, a_g: float, U: float) -> None:
        """Eqs. A.6-A.8 with the measured accelerations (and z^e, modified observer).
        A non-finite acceleration is refused (health bit 8, no update)."""
        self._updated(*_ukf_update(self._ws, self._iw, acc, float(a_g), float(U), self._has_z))

    def _updated(self, status: int, health: int, nis: float, m: int) -> None:
        """Act on the results of the update kernel (m: the measurement rows it used)."""
        s = self.settings
        if status == _REFUSED:
            self.health |= HEALTH_MEASUREMENT_REFUSED
            self._has_z = False     # the pseudo-observation needs this step's accelerations
            return
        self.health |= health
        if status == _NOT_POSITIVE_DEFINITE:
            # innovation covariance not positive definite: keep the prediction
            self.health |= HEALTH_COVARIANCE_REPAIRED
            return
        self.nis = nis
        a = 1.0 / s.nis_window
        self._nis_avg = (1 - a) * self._nis_avg + a * nis
        if self._nis_avg > 3.0 * m and self.steps > s.nis_window:
            self.health |= HEALTH_INNOVATION_INCONSISTENT
        if self.n_z:
            self._has_z = True      # eq. 18 / A.3, from this posterior, for the next step

    def correct(self, acc: np.ndarray, a_g: float, U: float) -> None:
        """The measurement update with the accelerations ``acc`` (floors 1..3, damper)
        measured at the current time, ``a_g`` and ``U`` the inputs held over the step
        that ended there. A non-finite measurement or input is refused: no update,
        health bit 8."""
        if self._prediction_failed:
            self._has_z = False
        elif math.isfinite(a_g) and math.isfinite(U):
            self.update(np.asarray(acc, dtype=float), a_g, U)
        else:
            self.health |= HEALTH_MEASUREMENT_REFUSED
            self._has_z = False     # the pseudo-observation needs this step's accelerations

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
        if self.masked:
            acc = self._substitute_masked(acc)
        if math.isfinite(a_g) and math.isfinite(U):
            # the common case in one kernel call: predict, then update unless the
            # prediction needs the repairs of _predicted
            self._last_inputs = (a_g, U)
            predicted, *updated = _ukf_step(self._ws, self._iw, np.asarray(acc, dtype=float),
                                            float(a_g), float(U), dt * self._h, self._has_z)
            if predicted == _OK:
                self._prediction_failed = False
                self._updated(*updated)
            else:
                self._predicted(predicted, a_g, U, dt)
                self.correct(acc, a_g, U)
        else:
            self.propagate(a_g, U, dt)
            self.correct(acc, a_g, U)
        self.steps += 1
        return self.health
