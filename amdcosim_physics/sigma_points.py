"""Sigma-point schemes of the unscented Kalman filter (Appendix A, eq. A.2) and the
compiled kernels of the unscented transform.

As in filterpy, a scheme is an object: ``n``, ``num_sigmas``, the weights ``Wm``
(mean) and ``Wc`` (covariance), ``sigma_points(x, P)`` (numpy), and for the
kernels ``scale`` (the points are x +/- columns of the Cholesky factor of
``scale * P``) and ``center`` (a point at x itself first).

The kernels draw the points (:func:`_draw_sigmas`, with :func:`_cholesky_lower`)
and take their weighted statistics (:func:`_weighted_mean`, :func:`_deviations`,
:func:`_weighted_cov`, eqs. A.5, A.7) into preallocated arrays; the filter
(estimation.py) calls them on views of its work array.
"""
from __future__ import annotations

import math

import numpy as np

from .dynamics import njit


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


@njit(cache=True)
def _cholesky_lower(A, scale, L):
    """L lower triangular with L L^T = scale * A (Cholesky-Banachiewicz, row by row,
    reading only the lower triangle of A); False if a pivot is <= 0, the test of the
    LAPACK potrf that numba called before. For the filter's
    matrices (n <= 18) this beats a LAPACK call through numba and allocates nothing."""
    n = A.shape[0]
    for i in range(n):
        for j in range(i + 1):
            s = scale * A[i, j]
            for q in range(j):
                s -= L[i, q] * L[j, q]
            if i == j:
                if s <= 0.0:          # as potrf (a NaN passes, and x- is then refused)
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
        for j in range(i + 1, n):
            L[i, j] = 0.0
    return True


@njit(cache=True)
def _draw_sigmas(x, P, scale, center, sigmas, L):
    """Sigma points x, x +/- columns of the Cholesky factor L of scale * P (eq. A.2).
    False (sigmas untouched) if scale * P is not positive definite."""
    if not _cholesky_lower(P, scale, L):
        return False
    n = x.shape[0]
    off = 0
    if center:
        for j in range(x.shape[0]):
            sigmas[0, j] = x[j]
        off = 1
    for i in range(n):
        for j in range(n):
            sigmas[off + i, j] = x[j] + L[j, i]
            sigmas[off + n + i, j] = x[j] - L[j, i]
    return True


@njit(cache=True)
def _weighted_mean(W, A, out):
    """out[j] = sum_r W[r] A[r, j] (eqs. A.5, A.7)."""
    for j in range(A.shape[1]):
        acc = 0.0
        for r in range(A.shape[0]):
            acc += W[r] * A[r, j]
        out[j] = acc


@njit(cache=True)
def _deviations(W, A, mean, D, WD):
    """D[j, r] = A[r, j] - mean[j] and WD[j, r] = W[r] D[j, r] for the columns j of
    ``mean``: the sigma points' weighted deviations, stored transposed so that the
    covariance sums run over contiguous memory."""
    for r in range(A.shape[0]):
        w = W[r]
        for j in range(mean.shape[0]):
            d = A[r, j] - mean[j]
            D[j, r] = d
            WD[j, r] = w * d


@njit(cache=True, fastmath={"reassoc"})
def _weighted_cov(WDa, Db, add, out, symmetric):
    """out = add + sum_r W[r] (a_r - a_mean)(b_r - b_mean)^T (eqs. A.5, A.7) from the
    deviations of :func:`_deviations` (``add`` of shape (0, 0): nothing added).

    ``symmetric`` (a is b): only the upper triangle is summed, then mirrored. The sums
    may be reordered (vectorised), which changes only the rounding."""
    has_add = add.shape[0] > 0
    for a in range(out.shape[0]):
        for b in range(a if symmetric else 0, out.shape[1]):
            acc = 0.0
            for r in range(WDa.shape[1]):
                acc += WDa[a, r] * Db[b, r]
            if has_add:
                acc += add[a, b]
            out[a, b] = acc
            if symmetric:
                out[b, a] = acc
