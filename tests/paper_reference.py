"""Independent references written from the paper's Table 1 and the free-body equations
of docs/model.md, without the physics core: the zero-dynamics eigenvalue of a gain set
and the right-hand side of the 3-story Bouc-Wen frame with its damper (for a second
integrator, scipy's solve_ivp)."""
import math

import numpy as np
import scipy.linalg

# Table 1 (SI): equal floor masses, story stiffnesses and dashpots, yield drifts
M_S = 345.6e3
K = (9.315e7, 7.605e7, 6.165e7)
C = (545e3, 445e3, 359e3)
DY = (0.019, 0.017, 0.015)
N_BW, ALPHA, A_BW, BETA, GAMMA = 5.0, 0.5, 1.0, 0.5, 0.5
MU = 0.05


def shear_matrix(v):
    """Stiffness (or damping) matrix of a 3-story shear frame with story values v."""
    v1, v2, v3 = v
    return np.array([[v1 + v2, -v2, 0.0], [-v2, v2 + v3, -v3], [0.0, -v3, v3]])


def zero_dynamics_growth_rate(a: float, b: float, stiffness_factor: float = 1.0) -> float:
    """Largest real part (1/s) of the linearised zero dynamics on S = 0.

    On S = 0 (e -> 0) the damper is slaved to x_4 = -(a/b) x_3 + ..., so floor 3 and
    the damper move as one body of mass m_3 + m_a (1 - a/b) (docs/controller.md);
    the frame keeps its dashpots and its initial tangent stiffness k_i (A = 1). The
    quadratic eigenproblem (lambda^2 M + lambda C + K) v = 0 is solved here as the
    generalised problem of its companion pencil (scipy.linalg.eig(A, B)).
    ``stiffness_factor`` scales K (``ALPHA``: the post-yield tangent of every story).
    """
    m_a = MU * 3 * M_S
    Mz = np.diag([M_S, M_S, M_S + m_a * (1 - a / b)])
    Kz, Cz = stiffness_factor * shear_matrix(K), shear_matrix(C)
    Z, I = np.zeros((3, 3)), np.eye(3)
    A = np.block([[Z, I], [-Kz, -Cz]])
    B = np.block([[I, Z], [Z, Mz]])
    lam = scipy.linalg.eig(A, B, right=False)
    return float(np.max(lam[np.isfinite(lam)].real))


def optimum_damper():
    """Eq. 4: m_a, k_a, c_a tuned to the bare frame's first mode at initial stiffness."""
    m_a = MU * 3 * M_S
    w2 = scipy.linalg.eigh(shear_matrix(K), np.eye(3) * M_S, eigvals_only=True)
    omega_0 = math.sqrt(w2[0])
    omega_a = omega_0 * math.sqrt(1 - MU / 2) / (1 + MU)
    zeta_a = math.sqrt(MU * (1 - MU / 4) / (4 * (1 + MU) * (1 - MU / 2)))
    return m_a, m_a * omega_a ** 2, 2 * zeta_a * m_a * omega_a


def frame_rhs(with_damper: bool):
    """dX/dt for X = [x_1, x_2, x_3, x_4, v_1, v_2, v_3, v_4, z_1, z_2, z_3] and a_g(t):
    x relative to the ground, x_4 the damper relative to floor 3, U = 0."""
    m_a, k_a, c_a = optimum_damper() if with_damper else (0.0, 0.0, 0.0)
    k, c, dy = np.array(K), np.array(C), np.array(DY)

    def rhs(t, X, a_g):
        x, v, z = X[0:3], X[4:7], X[8:11]
        y = np.array([x[0], x[1] - x[0], x[2] - x[1]])
        dy_dt = np.array([v[0], v[1] - v[0], v[2] - v[1]])
        F = c * dy_dt + ALPHA * k * y + (1 - ALPHA) * k * dy * z
        Fd = k_a * X[3] + c_a * X[7] if with_damper else 0.0
        ag = a_g(t)
        acc = np.empty(3)
        acc[0] = (-F[0] + F[1]) / M_S - ag
        acc[1] = (-F[1] + F[2]) / M_S - ag
        acc[2] = (-F[2] + Fd) / M_S - ag
        dX = np.zeros(11)
        dX[0:3] = v
        dX[4:7] = acc
        if with_damper:     # m_a (ddx_3 + ddx_4 + a_g) = -F_d
            dX[3] = X[7]
            dX[7] = -Fd / m_a - acc[2] - ag
        az = np.abs(z)
        dX[8:11] = (A_BW * dy_dt - BETA * np.abs(dy_dt) * az ** (N_BW - 1) * z
                    - GAMMA * dy_dt * az ** N_BW) / dy
        return dX

    return rhs


def reference_response(acc, dt, with_damper: bool, duration: float, h: float = 0.001):
    """The frame's states from rest under the record ``acc`` (m/s2, sample interval ``dt``,
    linear between samples, zero after the last) by scipy's DOP853 at rtol 1e-10, one record interval at a time
    (the input is smooth within each), at t_k - h/2 for k = 1 .. duration/h.

    t_k - h/2 because the co-simulation holds a_g(t_k) over [t_k, t_k + h] (zero-order
    hold): to first order that is the continuous record delayed by h/2."""
    from scipy.integrate import solve_ivp
    rhs = frame_rhs(with_damper)
    n_out = int(round(duration / h))
    times = np.arange(1, n_out + 1) * h - h / 2
    out = np.empty((n_out, 11))
    X = np.zeros(11)
    j = 0
    for s in range(int(math.ceil(duration / dt))):
        t0, t1 = s * dt, (s + 1) * dt
        # zero after the record's last sample (the co-simulation's padding)
        a0, a1 = (acc[s], acc[s + 1]) if s + 1 < len(acc) else (0.0, 0.0)
        j1 = int(np.searchsorted(times, t1, side="left"))
        t_eval = np.append(times[j:j1], t1)
        sol = solve_ivp(rhs, (t0, t1), X, method="DOP853", rtol=1e-10, atol=1e-13, t_eval=t_eval,
                        args=(lambda t, a0=a0, a1=a1, t0=t0: a0 + (a1 - a0) * (t - t0) / dt,))
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed on [{t0}, {t1}]: {sol.message}")
        out[j:j1] = sol.y[:, :-1].T
        X = sol.y[:, -1]
        j = j1
    return times, out
