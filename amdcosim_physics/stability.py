"""The largest stable RK4 step for the structure (the frame, its damper, Bouc-Wen at rest).

Classical RK4 applied to dx/dt = lambda x multiplies x by the stability
polynomial R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24 per step, z = lambda h. A
step h is stable when |R(lambda h)| <= 1 for every eigenvalue lambda of the
linearised system; on the imaginary axis (an undamped mode of circular
frequency omega) that is h <= 2 sqrt(2) / omega.

The linearisation is taken at rest (x = 0, z = 0), where the Bouc-Wen story
force has its initial tangent stiffness k_i; it includes the damper mode in
the tmd and amd configurations. The Jacobian is formed by central
differences of :func:`state_derivative` (the same right-hand side the
integrator steps), so the limit is that of the code that runs.
"""
from __future__ import annotations

import numpy as np

from .dynamics import N_STATE, PlantModel, state_derivative

#: |R(i y)| <= 1 for |y| <= 2 sqrt(2): RK4's reach on the imaginary axis
RK4_IMAGINARY_LIMIT = 2.0 * np.sqrt(2.0)


def rk4_amplification(z: np.ndarray) -> np.ndarray:
    """|R(z)| of classical RK4 (R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24)."""
    z = np.asarray(z, dtype=complex)
    return np.abs(1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24)


def linearised_eigenvalues(model: PlantModel, eps: float = 1e-7) -> np.ndarray:
    """Eigenvalues (1/s) of d(dx/dt)/dx at rest, by central differences."""
    p = model.parameters()
    J = np.empty((N_STATE, N_STATE))
    for j in range(N_STATE):
        dx = np.zeros(N_STATE)
        dx[j] = eps
        J[:, j] = (state_derivative(dx, 0.0, 0.0, p, model.config)
                   - state_derivative(-dx, 0.0, 0.0, p, model.config)) / (2 * eps)
    return np.linalg.eigvals(J)


def rk4_stable_step(model: PlantModel) -> tuple[float, float]:
    """(largest stable RK4 step h_max in s, highest modal circular frequency in rad/s).

    h_max is found by bisection on max |R(lambda h)| <= 1 over the eigenvalues.
    """
    lam = linearised_eigenvalues(model)
    lam = lam[np.abs(lam) > 1e-9 * max(np.max(np.abs(lam)), 1.0)]
    omega_max = float(np.max(np.abs(lam)))
    lo, hi = 0.0, 4.0 * RK4_IMAGINARY_LIMIT / omega_max
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if np.max(rk4_amplification(lam * mid)) <= 1.0 + 1e-12:
            lo = mid
        else:
            hi = mid
    return lo, omega_max
