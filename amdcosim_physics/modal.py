"""Linear modal properties of the frame and the optimum damper of eq. 4."""
from __future__ import annotations

import math

import numpy as np

from .parameters import (DamperParameters, ParameterError, StructureParameters,
                         check_mass_ratio)


def shear_stiffness_matrix(story_stiffness: np.ndarray) -> np.ndarray:
    """Tridiagonal stiffness matrix of a 3-story shear frame (floors 1..3)."""
    k1, k2, k3 = story_stiffness
    return np.array([[k1 + k2, -k2, 0.0],
                     [-k2, k2 + k3, -k3],
                     [0.0, -k3, k3]])


def natural_frequencies(structure: StructureParameters, extra_top_mass: float = 0.0):
    """Circular natural frequencies (rad/s) and mode shapes of the bare frame.

    Uses the initial tangent stiffness (see
    :attr:`StructureParameters.initial_stiffness`): the generalised eigenproblem
    K phi = omega^2 M phi with M = diag(m_i) (+ ``extra_top_mass`` on floor 3,
    which gives the ``locked`` configuration). Modes are mass-normalised.
    """
    masses = structure.m.copy()
    masses[2] += extra_top_mass
    K = shear_stiffness_matrix(structure.initial_stiffness)
    # symmetric form: M^-1/2 K M^-1/2
    s = 1.0 / np.sqrt(masses)
    w2, v = np.linalg.eigh(K * s[:, None] * s[None, :])
    phi = v * s[:, None]
    return np.sqrt(w2), phi


def optimum_damper_ratios(mu: float) -> tuple[float, float]:
    """Frequency ratio beta_a = omega_a/omega_0 and damping ratio zeta_a, eq. 4.

    These are the optimum TMD formulas the paper cites (its ref. [47]):

        beta_a = sqrt(1 - mu/2) / (1 + mu)
        zeta_a = sqrt( mu (1 - mu/4) / (4 (1 + mu) (1 - mu/2)) )
    """
    mu = check_mass_ratio(mu)
    beta_a = math.sqrt(1.0 - mu / 2.0) / (1.0 + mu)
    zeta_a = math.sqrt(mu * (1.0 - mu / 4.0) / (4.0 * (1.0 + mu) * (1.0 - mu / 2.0)))
    return beta_a, zeta_a


def optimum_damper(structure: StructureParameters, mu: float) -> DamperParameters:
    """Mass, spring and dashpot of the mass damper from eq. 4.

    m_a = mu * (m_1 + m_2 + m_3)  (the paper's mu = m_a / (3 m_s));
    omega_0 is the first natural frequency of the bare frame at its initial
    stiffness; omega_a = beta_a omega_0, k_a = m_a omega_a^2,
    c_a = 2 zeta_a m_a omega_a.
    """
    beta_a, zeta_a = optimum_damper_ratios(mu)
    omega0 = natural_frequencies(structure)[0][0]
    m_a = mu * float(np.sum(structure.m))
    omega_a = beta_a * omega0
    return DamperParameters(m_a=m_a, k_a=m_a * omega_a ** 2,
                            c_a=2.0 * zeta_a * m_a * omega_a).validate()


def damper_from_design(structure: StructureParameters, mu: float, design: str,
                       k_a: float | None = None, c_a: float | None = None) -> DamperParameters:
    """``design='eq4'``: :func:`optimum_damper`; ``'manual'``: the given k_a, c_a."""
    design = str(design).strip().lower()
    if design == "eq4":
        return optimum_damper(structure, mu)
    if design == "manual":
        mu = check_mass_ratio(mu)
        return DamperParameters(m_a=mu * float(np.sum(structure.m)),
                                k_a=float(k_a), c_a=float(c_a)).validate()
    raise ParameterError(f"damper_design: {design!r} is not one of eq4, manual")
