"""Independent linear reference models for the tests (assembled here, not from the core)."""
import numpy as np


def mck(structure, damper=None):
    """Mass, damping, stiffness of floors 1..3 (+ damper DOF, coordinates relative to the ground)."""
    m, k, c = structure.m, structure.k, structure.c
    n = 3 if damper is None else 4
    M = np.zeros((n, n)); K = np.zeros((n, n)); C = np.zeros((n, n))
    M[:3, :3] = np.diag(m)
    springs = [(0, None, k[0], c[0]), (1, 0, k[1], c[1]), (2, 1, k[2], c[2])]
    if damper is not None:
        M[3, 3] = damper.m_a
        springs.append((3, 2, damper.k_a, damper.c_a))
    for i, j, kk, cc in springs:   # element between DOF i and DOF j (None: ground)
        for A, val in ((K, kk), (C, cc)):
            A[i, i] += val
            if j is not None:
                A[j, j] += val; A[i, j] -= val; A[j, i] -= val
    return M, C, K


def state_space(structure, damper=None):
    """dx/dt = A x + B a_g for x = [displacements, velocities] (relative to the ground)."""
    M, C, K = mck(structure, damper)
    n = M.shape[0]
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ C]])
    B = np.concatenate([np.zeros(n), -np.ones(n)])
    return A, B


def rk4_transition(A, B, h):
    """One classical RK4 step of dx/dt = A x + B u with u held: x' = Phi x + Gamma u."""
    I = np.eye(len(A))
    hA = h * A
    Phi = I + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24
    Gamma = h * (I + hA / 2 + hA @ hA / 6 + hA @ hA @ hA / 24) @ B
    return Phi, Gamma
