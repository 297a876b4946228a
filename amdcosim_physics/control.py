"""Model-reference sliding-mode control of the active mass damper (Sec. 4, eqs. 12-17).

Derivation (with the core's equations of motion, m_3 = m_s)
------------------------------------------------------------
Let G = -F_3 = -(c_3 dy_3 + alpha_3 k_3 y_3 + (1 - alpha_3) k_3 Dy_3 z_3) (the bracket
of eqs. 7, 8) and F_d = k_a x_4 + c_a dx_4. The floor-3 and damper free bodies give

    m_s ddx_3 = G + F_d - U - m_s a_g
    ddx_4     = -G / m_s + (U - F_d) (1/m_a + 1/m_s)            (eq. 8; a_g cancels)

With the tracking error (eq. 12 and Sec. 4)

    e = a (x_3 - w_1 x_m3) + b (x_4 - w_2 x_m4),   S = C_c e + de/dt

one finds

    m_s dS/dt = m_s C_c de/dt - a w_1 m_s ddx_m3 - b w_2 m_s ddx_m4 + (a - b) G
                - a m_s a_g - (a - b (1 + m_s/m_a)) (U - F_d)                  (eq. 13)

and the control

    U = F_d + [m_s C_c de/dt - a w_1 m_s ddx_m3 - b w_2 m_s ddx_m4 + (a - b) G
               + a m_s D sat(S)] / (a - b (1 + m_s/m_a))                      (eq. 14)

makes m_s dS/dt = -a m_s (a_g + D sat(S)) exactly, so V = m_s S^2 / 2 decreases
whenever a > 0 and |a_g| < D (eq. 15, where the print's "a_g S + D sign(S)"
should read S (a_g + D sign(S))). The print of eq. 14 writes a w_1 m_s ddx_d3,
but x_d3 = w_1 x_m3 already holds w_1: the term is a w_1 m_s ddx_m3 (and
likewise b w_2 m_s ddx_m4). m_s/m_a = 1/(3 mu) for equal floor masses.
``sat(S) = (2/pi) arctan(kappa S)`` replaces sign(S) (Sec. 5.2), ``kappa`` the
sharpness in s/m.

Zero dynamics (the design check the paper lacks)
------------------------------------------------
On S = 0 the error decays (de/dt = -C_c e), so e -> 0 and
x_4 = -(a/b) x_3 + (a w_1 x_m3 + b w_2 x_m4)/b. Adding the floor-3 and damper
equations eliminates U: the top floor and the damper move as one body of mass

    m_eff = m_3 + m_a (1 - a/b)

driven by the reference terms. With the printed a = 3, b = 0.1 and
mu = 0.05, m_eff = -3.35 m_s: a negative mass on positive springs, so the
internal dynamics diverge exponentially whatever the estimator does. With
b < 0 (x_4 counted the other way in e) m_eff > m_3 and the zero dynamics are
those of a heavier, damped frame: stable. :func:`zero_dynamics_eigenvalues`
computes the eigenvalues of the linearised zero dynamics (initial tangent
stiffness), and :class:`MRSMC` refuses unstable gains unless told otherwise.

The practical surface (issue 10; docs/controller.md)
----------------------------------------------------
With the washout T_w > 0 the floor-3 error is tracked relative to the
building's slowly varying equilibrium (h = q - qbar, dqbar/dt = (q - qbar)/T_w,
q = x_3 - w_1 x_m3), so a residual plastic drift demands no static force; with
the lag T_f > 0, e = a f + b (x_4 - w_2 x_m4) with df/dt = (h - f)/T_f, whose
second derivative holds no acceleration: U then reaches dS/dt only through
ddx_4 (the factor c_q = 0 in eq. 14) and the zero dynamics gain damping
(:func:`zero_dynamics_matrix`, :func:`modes`). With the lag, floor 2 may enter the
tracked displacement, q = x_3 - w_1 x_m3 + q_2 (x_2 - w_1 x_m2): f'' still holds
velocities only, so U needs no floor-2 acceleration; it keeps the floor accelerations
below the TMD's. The stroke limit is a hard braking-curve constraint
(:meth:`MRSMC._stroke_constraint`).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .actuator import SAT_FORCE, SAT_STROKE, check_limits
from .dynamics import (N_PARAM, N_STATE, PARAM, PlantModel, RK4Integrator, _KA, _CA, _M, _MA,
                       _derivative_row, _rk4_rows, njit)
from .modal import shear_stiffness_matrix
from .parameters import Configuration, ParameterError


#: the shortest washout or lag time constant (s): below it 1/T^2 in the zero dynamics overflows
#: long before it could mean anything at a 1 ms step
MIN_FILTER_TIME = 1e-6


class UnstableGainsError(ParameterError):
    """The gains make the closed loop's zero dynamics unstable."""


@dataclass(frozen=True)
class GainSet:
    """MRSMC gains: surface C_c (1/s), error weights a, b, reference weights w_1, w_2,
    switching gain D (m/s2) and the arctan sharpness kappa (s/m)."""

    C_c: float
    a: float
    b: float
    w1: float
    w2: float
    D: float
    sharpness: float = 10.0
    #: washout time constant T_w (s) of the floor-3 error (0: none, the paper's surface)
    T_w: float = 0.0
    #: lag (first-order filter) time constant T_f (s) of the floor-3 error (0: none)
    T_f: float = 0.0
    #: weight q_2 of floor 2 in the tracked displacement q = x_3 - w_1 x_m3 + q_2 (x_2 - w_1 x_m2)
    #: (0: floor 3 alone, the paper's; nonzero needs the lag T_f > 0)
    q2: float = 0.0

    def validate(self) -> "GainSet":
        for name, v in asdict(self).items():
            if not math.isfinite(v):
                raise ParameterError(f"{name} = {v!r} is not a finite number")
        if self.C_c <= 0:
            raise ParameterError(f"C_c = {self.C_c!r}: the sliding surface needs C_c > 0 (eq. 12)")
        if self.a <= 0:
            raise ParameterError(f"a = {self.a!r}: the reaching law m_s dS/dt = -a m_s (a_g + D sat S) "
                                 "needs a > 0 (eq. 15)")
        if self.b == 0:
            raise ParameterError("b = 0: the error must weigh the damper stroke x_4")
        if self.D < 0:
            raise ParameterError(f"D = {self.D!r}: the switching gain must be >= 0")
        if self.sharpness <= 0:
            raise ParameterError(f"sharpness = {self.sharpness!r}: must be > 0 (s/m)")
        for name in ("T_w", "T_f"):
            v = getattr(self, name)
            if v < 0 or 0 < v < MIN_FILTER_TIME:
                raise ParameterError(f"{name} = {v!r}: a filter time constant must be 0 (no "
                                     f"filter) or at least {MIN_FILTER_TIME:g} s")
        if self.q2 and not self.T_f > 0:
            raise ParameterError(f"q2 = {self.q2!r}: a floor-2 weight in the tracked displacement "
                                 "needs the lag T_f > 0 (without it U would need floor 2's "
                                 "acceleration)")
        return self


#: the paper's printed gains (Sec. 5), and the stable default (docs/controller.md)
GAIN_SETS = {
    "paper": GainSet(C_c=2.0, a=3.0, b=0.1, w1=0.5, w2=5.0, D=4.9, sharpness=1.0),
    "default": GainSet(C_c=2.0, a=3.0, b=-0.1, w1=0.5, w2=5.0, D=4.9, sharpness=10.0),
    # washout and lag of the tracked displacement (no static force, damped zero dynamics) and
    # floor 2 in it (floor accelerations): `amd-cosim tune` on the whole of both El Centro
    # records for |U| <= 1 MN and |x_4| <= 0.7 m (DESIGN_LIMITS; docs/controller.md)
    "practical": GainSet(C_c=3.11512, a=3.6488, b=-0.0517502, w1=0.447198, w2=-0.640772,
                         D=4.73, sharpness=8.9, T_w=2.3116, T_f=0.119799, q2=-1.22705),
}


#: gain sets designed for actuator limits: name -> (force limit N, stroke limit m)
DESIGN_LIMITS = {"practical": (1.0e6, 0.7)}


def gains_for_limits(force_limit: float = math.inf, stroke_limit: float = math.inf) -> str:
    """The name of the :data:`GAIN_SETS` entry for an actuator with these limits (inf: none).

    Unlimited: ``default`` (the paper's case). Otherwise the set designed for
    the largest limits that the given ones allow (its design force and stroke
    both within them); if the limits are below every design, the most modest
    design (the controller's hard limits and the plant's then still hold, but
    the gains were not designed for them: ``amd-cosim tune`` is the remedy).
    """
    for name, v in (("force_limit", force_limit), ("stroke_limit", stroke_limit)):
        if not v > 0:
            raise ParameterError(f"{name} = {v!r}: must be > 0 (inf: unlimited)")
    if math.isinf(force_limit) and math.isinf(stroke_limit):
        return "default"
    fitting = [(f, x, n) for n, (f, x) in DESIGN_LIMITS.items()
               if f <= force_limit * (1 + 1e-9) and x <= stroke_limit * (1 + 1e-9)]
    if fitting:
        return max(fitting)[2]
    return min((f, x, n) for n, (f, x) in DESIGN_LIMITS.items())[2]


def effective_top_mass(model: PlantModel, gains: GainSet) -> float:
    """m_3 + m_a (1 - a/b): the mass of floor 3 plus damper on the surface S = 0
    (m_3 + m_a with the lag T_f > 0, see :func:`zero_dynamics_matrix`)."""
    if gains.T_f > 0:
        return float(model.structure.m[2] + model.damper.m_a)
    return float(model.structure.m[2] + model.damper.m_a * (1.0 - gains.a / gains.b))


def control_authority(model: PlantModel, gains: GainSet) -> float:
    """a - b (1 + m_3/m_a): the factor of (U - F_d) in m_s dS/dt (eq. 13); must not vanish.
    With the lag T_f > 0 the floor-3 error carries no acceleration: -b (1 + m_3/m_a)."""
    c_q = 0.0 if gains.T_f > 0 else 1.0
    return float(c_q * gains.a - gains.b * (1.0 + model.structure.m[2] / model.damper.m_a))


def zero_dynamics_matrix(model: PlantModel, gains: GainSet) -> np.ndarray:
    """State matrix of the linearised zero dynamics on S = 0 (reference and a_g at rest).

    Adding the floor-3 and damper equations cancels the damper force and U:
    m_3 ddx_3 + m_a (ddx_3 + ddx_4) = -F_3 - (m_3 + m_a) a_g. On S = 0 the error
    decays (de/dt = -C_c e), so the damper is slaved to x_4 = -r f (r = a/b,
    f the floor-3 error: f = h = x_3 - qbar, qbar the washout state with
    dqbar/dt = (x_3 - qbar)/T_w (qbar = 0 without washout), or with the lag
    T_f > 0 the state f with df/dt = (h - f)/T_f). Hence

        (m_3 + m_a) ddx_3 = -F_3 + r m_a ddf.

    Without the lag ddf = ddx_3 - ddqbar, and floor 3 moves with the mass
    m_eff = m_3 + m_a (1 - r) plus a dashpot r m_a / T_w and a weak spring
    -r m_a / T_w^2 towards qbar (from ddqbar = (dx_3 - dqbar)/T_w). With the
    lag, ddf = (dh - df)/T_f holds no acceleration: floor 3 keeps its mass
    m_3 + m_a and r m_a ddf acts as a frequency-dependent spring and dashpot
    (damping r m_a T_f omega^2 at low frequency when r < 0).
    States: x_1..x_3, dx_1..dx_3, then qbar (T_w > 0), then f (T_f > 0).
    """
    s = model.structure
    m_a, r, T_w, T_f = model.damper.m_a, gains.a / gains.b, gains.T_w, gains.T_f
    n = 6 + (T_w > 0) + (T_f > 0)
    iq, jf = 6, 6 + (T_w > 0)
    K = shear_stiffness_matrix(s.initial_stiffness)
    C = shear_stiffness_matrix(s.c)
    A = np.zeros((n, n))
    A[0:3, 3:6] = np.eye(3)
    force = np.zeros((3, n))                  # story forces on floors 1..3 as rows over the state
    force[:, 0:3], force[:, 3:6] = -K, -C
    # h, dh and the known part of ddh as rows over the state
    h, dh, ddh = np.zeros(n), np.zeros(n), np.zeros(n)
    weights = np.array([0.0, gains.q2, 1.0])      # q = weights . (x_1..x_3 - w_1 x_m)
    h[0:3], dh[3:6] = weights, weights
    if T_w > 0:
        dqbar = np.zeros(n)
        dqbar[0:3], dqbar[iq] = weights / T_w, -1.0 / T_w
        h[iq] = -1.0
        dh = dh - dqbar
        ddh = -(dh) / T_w
        A[iq] = dqbar
    top = s.m[2] + m_a
    if T_f > 0:
        f = np.zeros(n)
        f[jf] = 1.0
        df = (h - f) / T_f
        A[jf] = df
        force[2] += r * m_a * (dh - df) / T_f
    else:
        top -= r * m_a                        # m_eff: the r m_a ddx_3 term moves to the left
        force[2] += r * m_a * ddh
    masses = np.array([s.m[0], s.m[1], top])
    A[3:6] = force / masses[:, None]
    return A


def zero_dynamics_eigenvalues(model: PlantModel, gains: GainSet) -> np.ndarray:
    """Eigenvalues (1/s) of the linearised zero dynamics on S = 0
    (:func:`zero_dynamics_matrix`), and the error's own -C_c."""
    return np.concatenate([np.linalg.eigvals(zero_dynamics_matrix(model, gains)), [-gains.C_c]])


def modes(eigenvalues: np.ndarray) -> list[dict]:
    """Frequency (Hz) and damping ratio of every mode: one entry per complex pair
    (zeta = -Re/|lambda|) and per real eigenvalue (frequency 0, zeta 1 if it decays,
    -1 if it grows), sorted by frequency."""
    out = []
    for lam in eigenvalues:
        if lam.imag < -1e-9 * max(1.0, abs(lam)):
            continue                          # the conjugate of a pair already listed
        mag = abs(lam)
        if abs(lam.imag) <= 1e-9 * max(1.0, mag):
            out.append({"eigenvalue": [float(lam.real), 0.0], "frequency_hz": 0.0,
                        "damping_ratio": 1.0 if lam.real < 0 else -1.0})
        else:
            out.append({"eigenvalue": [float(lam.real), float(lam.imag)],
                        "frequency_hz": float(mag / (2 * math.pi)),
                        "damping_ratio": float(-lam.real / mag)})
    return sorted(out, key=lambda m: m["frequency_hz"])


#: below this damping ratio of a zero-dynamics mode the controller warns
MIN_ZERO_DYNAMICS_DAMPING = 0.05


@njit(cache=True)
def _sat(S, kappa):
    return (2.0 / math.pi) * math.atan(kappa * S)


@njit(cache=True)
def _tracked(x, ref, w1, q2, i):
    """q = x_3 - w_1 x_m3 + q_2 (x_2 - w_1 x_m2) (i = 0), or its rate (i = 4)."""
    return (x[i + 2] - w1 * ref[i + 2]) + q2 * (x[i + 1] - w1 * ref[i + 1])


@njit(cache=True)
def _control_law(x, p3, ref, ref_dot, a_g, C_c, a, b, w1, w2, D, kappa, m_s, m_a, k_a, c_a,
                 qbar, T_w, f_lag, T_f, q2, out):
    """Eq. 14 (typos corrected; washout and lag of the floor-3 error added) for one
    estimated state ``x`` (11).

    ``p3`` = (c_3, alpha k_3, (1 - alpha) k_3 Dy_3) of story 3 from the estimates;
    ``ref``/``ref_dot`` the reference model's state and derivative (11).
    q = x_3 - w_1 x_m3; h = q - qbar its washout (dqbar/dt = (q - qbar)/T_w; h = q
    when T_w = 0); f the floor-3 error in e: f = h, or with T_f > 0 the lagged
    f_lag (df/dt = (h - f)/T_f). Writes out = [U, S, e, de/dt, G] (U before limits).
    """
    q = _tracked(x, ref, w1, q2, 0)
    dq = _tracked(x, ref, w1, q2, 4)
    h, dh, ddh_known = q, dq, 0.0          # ddh = ddq + ddh_known
    if T_w > 0.0:
        dqbar = (q - qbar) / T_w
        h = q - qbar
        dh = dq - dqbar
        ddh_known = -(dq - dqbar) / T_w
    if T_f > 0.0:                          # f'' = (dh - df)/T_f: no ddq, hence no U, no a_g
        f, df = f_lag, (h - f_lag) / T_f
        c_q, ddf_known = 0.0, (dh - (h - f_lag) / T_f) / T_f
    else:
        f, df = h, dh
        c_q, ddf_known = 1.0, ddh_known
    e = a * f + b * (x[3] - w2 * ref[3])
    de = a * df + b * (x[7] - w2 * ref[7])
    S = C_c * e + de
    G = -(p3[0] * (x[6] - x[5]) + p3[1] * (x[2] - x[1]) + p3[2] * x[10])
    F_d = k_a * x[3] + c_a * x[7]
    authority = c_q * a - b * (1.0 + m_s / m_a)
    U = F_d + (m_s * C_c * de + a * m_s * ddf_known - c_q * a * w1 * m_s * ref_dot[6]
               - b * w2 * m_s * ref_dot[7] + (c_q * a - b) * G
               + a * m_s * D * _sat(S, kappa)) / authority
    out[0] = U
    out[1] = S
    out[2] = e
    out[3] = de
    out[4] = G


#: the stroke constraint stops the damper before this share of stroke_limit
STROKE_MARGIN = 0.95
#: share of the force limit's deceleration the braking curve plans with
BRAKING_SHARE = 0.5
#: braking deceleration (m/s2) planned with when the force is unlimited
UNLIMITED_BRAKING = 10.0
#: gain (1/s) pulling the outward speed onto the braking curve
STROKE_PULL = 30.0



@njit(cache=True)
def _stroke_bound(x4, v4, G, k_a, c_a, m_s, stroke_limit, braking, kappa_u):
    """Kernel of :meth:`MRSMC._stroke_constraint` (the braking curve)."""
    s = 1.0 if x4 >= 0 else -1.0
    room = STROKE_MARGIN * stroke_limit - s * x4
    v_max = math.sqrt(2.0 * braking * room) if room > 0 else 0.0
    v = s * v4
    a_max = STROKE_PULL * (v_max - v)
    if v > 0:
        a_max -= braking * min(1.0, v / v_max) if v_max > 0 else braking
    if room < 0:
        a_max += STROKE_PULL ** 2 * room
    F_d = k_a * x4 + c_a * v4
    return F_d + s * (a_max + s * G / m_s) / kappa_u


# the MRSMC's constants in one vector (MRSMC._law_constants), read by the kernels below
(_LC_CC, _LC_A, _LC_B, _LC_W1, _LC_W2, _LC_D, _LC_KAPPA, _LC_MS, _LC_MA, _LC_KA, _LC_CA,
 _LC_TW, _LC_TF, _LC_Q2, _LC_C3, _LC_DY3, _LC_DECAY, _LC_DECAY_F, _LC_FORCE, _LC_STROKE,
 _LC_BRAKING, _LC_KAPPA_U) = range(22)
N_LAW_CONSTANTS = 22
# the law's results (MRSMC._out): U before limits, S, e, de/dt, G, U after limits, the flags
_LAW_U, _LAW_S, _LAW_E, _LAW_DE, _LAW_G, _LAW_U_LIMITED, _LAW_FLAGS = range(7)


@njit(cache=True)
def _law_and_limits(x, alpha, k_3, a_g, ref, ref_dot, p_ref, config, lc, filters, p3, out):
    """Kernel of :meth:`MRSMC.compute`: the reference model's derivative, eq. 14 and the
    stroke and force limits; out as :data:`_LAW_U` ... :data:`_LAW_FLAGS`."""
    _derivative_row(ref, a_g, 0.0, p_ref, config, ref_dot)
    p3[0] = lc[_LC_C3]
    p3[1] = alpha * k_3
    p3[2] = (1.0 - alpha) * k_3 * lc[_LC_DY3]
    m_s, k_a, c_a = lc[_LC_MS], lc[_LC_KA], lc[_LC_CA]
    _control_law(x, p3, ref, ref_dot, a_g, lc[_LC_CC], lc[_LC_A], lc[_LC_B], lc[_LC_W1],
                 lc[_LC_W2], lc[_LC_D], lc[_LC_KAPPA], m_s, lc[_LC_MA], k_a, c_a, filters[0],
                 lc[_LC_TW], filters[1], lc[_LC_TF], lc[_LC_Q2], out)
    U = out[_LAW_U]
    flag = 0
    stroke_limit = lc[_LC_STROKE]
    if math.isfinite(stroke_limit):
        U_max = _stroke_bound(x[3], x[7], out[_LAW_G], k_a, c_a, m_s, stroke_limit,
                              lc[_LC_BRAKING], lc[_LC_KAPPA_U])
        if (U - U_max) * (1.0 if x[3] >= 0 else -1.0) > 0:
            U = U_max
            flag |= SAT_STROKE
    force_limit = lc[_LC_FORCE]
    if abs(U) > force_limit:
        U = math.copysign(force_limit, U)
        flag |= SAT_FORCE
    out[_LAW_U_LIMITED] = U
    out[_LAW_FLAGS] = flag


@njit(cache=True)
def _mrsmc_step(x, alpha, k_3, a_g, dt, ref, ref_dot, p_ref, config, substeps, work, ework,
                no_energy, lc, filters, p3, out):
    """Kernel of :meth:`MRSMC.step`: the reference model's RK4 over dt (U = 0), the washout
    and lag filters (exact for their inputs held over dt), then :func:`_law_and_limits`."""
    _rk4_rows(ref.reshape(1, N_STATE), a_g, 0.0, p_ref.reshape(1, N_PARAM), config,
              dt / substeps, substeps, False, no_energy, work, ework)
    h = _tracked(x, ref, lc[_LC_W1], lc[_LC_Q2], 0)
    if lc[_LC_TW] > 0:
        filters[0] = h + lc[_LC_DECAY] * (filters[0] - h)
        h -= filters[0]
    if lc[_LC_TF] > 0:
        filters[1] = h + lc[_LC_DECAY_F] * (filters[1] - h)
    _law_and_limits(x, alpha, k_3, a_g, ref, ref_dot, p_ref, config, lc, filters, p3, out)


@njit(cache=True)
def admit_inputs(values, lo, hi, valid, x, dest):
    """The controller FMUs' input check in one compiled call: True if every
    ``values[j]`` (j < len(lo)) lies in [lo[j], hi[j]] (NaN never does); then each is
    copied into ``valid[j]`` and, where ``dest[j] >= 0``, into ``x[dest[j]]``. False (and
    nothing written) if one does not: the FMU's input guard then names it and holds the
    last valid values (amd_guard.InputGuard)."""
    n = lo.shape[0]
    for j in range(n):
        v = values[j]
        if not (v >= lo[j] and v <= hi[j]):
            return False
    for j in range(n):
        valid[j] = values[j]
        if dest[j] >= 0:
            x[dest[j]] = values[j]
    return True


class MRSMC:
    """The controller: reference model (the TMD structure, eq. 11) plus the law of eq. 14.

    ``nominal`` is the controller's model of the structure (the reference model
    uses it with U = 0 and its own hysteretic states; the law uses the damper
    and m_3 from it, and c_3, k_3, alpha, Dy_3 from the estimates passed to
    :meth:`step`). ``force_limit`` (N) clips U; ``stroke_limit`` (m) is a hard
    constraint (:meth:`_stroke_constraint`): U never drives the damper faster
    outwards than it can be stopped before ``STROKE_MARGIN`` x stroke_limit.
    Zero-dynamics modes with a damping ratio below ``min_damping`` are listed in
    :attr:`warnings`; unstable ones are refused unless ``allow_unstable``.
    ``harm`` (:class:`~amdcosim_physics.supervisor.HarmSettings`): the do-no-harm governor
    scales the limited U by its alpha, the reference model being its passive reference
    (x_est[0] is then the estimate of floor 1's displacement); None: off.
    """

    def __init__(self, nominal: PlantModel, gains: GainSet, force_limit: float = math.inf,
                 stroke_limit: float = math.inf, allow_unstable: bool = False,
                 substeps: int = 1, min_damping: float = MIN_ZERO_DYNAMICS_DAMPING,
                 harm: "HarmSettings | None" = None):
        from .supervisor import HarmGovernor
        self.gains = gains.validate()
        #: the do-no-harm governor on the reference model's drifts (None: off)
        self.harm = None if harm is None else HarmGovernor(harm)
        check_limits(nominal, force_limit, stroke_limit)
        self.model = nominal
        self.force_limit = float(force_limit)
        self.stroke_limit = float(stroke_limit)
        self.authority = control_authority(nominal, gains)
        if abs(self.authority) < 1e-9 * max(abs(gains.a), abs(gains.b)):
            raise ParameterError(
                f"a - b (1 + m_3/m_a) = {self.authority:.3g}: the control force has no effect on S "
                "(eq. 13); change a or b")
        self.eigenvalues = zero_dynamics_eigenvalues(nominal, gains)
        self.m_eff = effective_top_mass(nominal, gains)
        self.stable = bool(np.all(self.eigenvalues.real < 0))
        if not self.stable and not allow_unstable:
            raise UnstableGainsError(self.instability_message())
        self.modes = modes(self.eigenvalues)
        self.warnings = [
            f"zero-dynamics mode at {m['frequency_hz']:.3g} Hz has damping ratio "
            f"{m['damping_ratio']:.3g} < {min_damping:g}: after the strong motion it rings"
            for m in self.modes if self.stable and m["damping_ratio"] < min_damping]
        # washout state qbar and lag state f_lag (:attr:`qbar`, :attr:`f_lag`), and the
        # stroke constraint's braking deceleration (m/s2)
        self._filters = np.zeros(2)
        self._dt = None
        kappa_u = 1.0 / nominal.damper.m_a + 1.0 / nominal.structure.m[2]
        self.braking = (BRAKING_SHARE * self.force_limit * kappa_u
                        if math.isfinite(self.force_limit) else UNLIMITED_BRAKING)
        self._kappa_u = kappa_u
        # reference model: the TMD structure with U = 0, nominal parameters
        ref_model = nominal._replace(configuration=Configuration.TMD)
        self._p_ref = ref_model.parameters()
        self._ref_config = ref_model.config
        self._ref_integrator = RK4Integrator(self._ref_config, substeps)
        self.ref = np.zeros(N_STATE)
        self.ref_dot = np.zeros(N_STATE)
        self.a_g = 0.0
        p = nominal.parameters()
        self._consts = (p[_M + 2], p[_MA], p[_KA], p[_CA])
        self._Dy3 = p[PARAM["Dy"].start + 2]
        self._c3 = p[PARAM["c"].start + 2]
        self._p3 = np.zeros(3)
        self._out = np.zeros(7)         # _LAW_U ... _LAW_FLAGS
        self._lc = np.zeros(N_LAW_CONSTANTS)
        self._lc_gains = None           # the gains self._lc holds
        self.U = 0.0
        self.U_unlimited = 0.0
        self.saturation = 0

    @property
    def qbar(self) -> float:
        """The washout state: dqbar/dt = (q - qbar)/T_w."""
        return float(self._filters[0])

    @qbar.setter
    def qbar(self, value: float) -> None:
        self._filters[0] = value

    @property
    def f_lag(self) -> float:
        """The lag state of the floor-3 error: df/dt = (h - f)/T_f."""
        return float(self._filters[1])

    @f_lag.setter
    def f_lag(self, value: float) -> None:
        self._filters[1] = value

    def _law_constants(self, dt) -> np.ndarray:
        """The kernels' constants (:data:`_LC_CC` ...) for these gains and step dt: the
        filters' decay factors exp(-dt/T) are computed here, once per step size (dt None:
        no step yet, :meth:`compute` alone needs no decay)."""
        g, lc = self.gains, self._lc
        if dt != self._dt or g is not self._lc_gains:
            self._dt, self._lc_gains = dt, g
            m_s, m_a, k_a, c_a = self._consts
            lc[:] = (g.C_c, g.a, g.b, g.w1, g.w2, g.D, g.sharpness, m_s, m_a, k_a, c_a, g.T_w,
                     g.T_f, g.q2, self._c3, self._Dy3,
                     math.exp(-dt / g.T_w) if g.T_w > 0 and dt is not None else 0.0,
                     math.exp(-dt / g.T_f) if g.T_f > 0 and dt is not None else 0.0,
                     self.force_limit, self.stroke_limit, self.braking, self._kappa_u)
        return lc

    def instability_message(self) -> str:
        g, m = self.gains, self.model
        worst = self.eigenvalues[np.argmax(self.eigenvalues.real)]
        growth = (f"the eigenvalue {worst.real:.4g} {worst.imag:+.4g}j 1/s (growth time "
                  f"{1 / worst.real:.3g} s)")
        if g.T_f == 0 and self.m_eff <= 0:           # the paper's surface: a negative top mass
            return (f"gains a = {g.a:g}, b = {g.b:g} make the zero dynamics on S = 0 unstable: "
                    f"floor 3 and the damper move as one mass m_3 + m_a (1 - a/b) = "
                    f"{self.m_eff:.4g} kg ({self.m_eff / m.structure.m[2]:.3g} m_3), and the "
                    f"linearised zero dynamics have {growth}. Remedy: make 1 - a/b > -m_3/m_a, "
                    "e.g. count x_4 the other way (b < 0, as in the 'default' gain set), or "
                    "allow_unstable to run anyway.")
        s = m.structure
        model = ", ".join(f"{name}_{i + 1} = {getattr(s, name)[i]:.4g}"
                          for name in ("m", "k", "c") for i in range(3))
        return (f"gains a = {g.a:g}, b = {g.b:g}, T_w = {g.T_w:g} s, T_f = {g.T_f:g} s, "
                f"q2 = {g.q2:g} make the zero dynamics on S = 0 unstable with the controller's "
                f"model ({model}, m_a = {m.damper.m_a:.4g} kg from mu): {growth}. Remedy: with "
                "b < 0 a washout T_w needs the lag T_f > 0 (its dashpot r m_a / T_w is negative, "
                "docs/controller.md), check the model parameters, or allow_unstable to run "
                "anyway.")

    def step(self, x_est: np.ndarray, alpha: float, k_3: float, a_g: float, dt: float) -> float:
        """Advance the reference model over [t, t + dt] with a_g, then compute U at t + dt
        from the estimated state ``x_est`` (11) and the estimates alpha, k_3.

        One compiled call (:func:`_mrsmc_step`): RK4 of the reference model, the washout
        and lag filters (exact for their inputs held over dt), :meth:`compute`'s law and
        limits."""
        integrator = self._ref_integrator
        _mrsmc_step(x_est, alpha, k_3, a_g, dt, self.ref, self.ref_dot, self._p_ref,
                    self._ref_config, integrator.substeps, integrator._work, integrator._ework,
                    integrator._no_energy, self._law_constants(dt), self._filters, self._p3,
                    self._out)
        self.a_g = a_g
        U = self._limited()
        if self.harm is not None:
            x, r = x_est, self.ref
            U *= self.harm.update(x[0], x[1] - x[0], x[2] - x[1], r[0], r[1] - r[0],
                                  r[2] - r[1], dt)
            self.U = U
        return U

    def compute(self, x_est: np.ndarray, alpha: float, k_3: float, a_g: float) -> float:
        """U (N) from eq. 14 at the current reference state; applies the limits."""
        _law_and_limits(x_est, alpha, k_3, a_g, self.ref, self.ref_dot, self._p_ref,
                        self._ref_config, self._law_constants(self._dt), self._filters,
                        self._p3, self._out)
        return self._limited()

    def _limited(self) -> float:
        out = self._out
        self.U_unlimited = out[_LAW_U]
        self.U = U = out[_LAW_U_LIMITED]
        self.saturation = int(out[_LAW_FLAGS])
        return U

    def _stroke_constraint(self, x4: float, v4: float, G: float, k_a: float, c_a: float,
                           m_s: float) -> float:
        """The most outward U (N) the stroke allows: a braking curve.

        With s = sign(x_4) and the outward speed v = s dx_4, the damper can still
        stop before x_lim = STROKE_MARGIN stroke_limit with the deceleration
        a_b = BRAKING_SHARE force_limit (1/m_a + 1/m_3) if v <= v_max(x) =
        sqrt(2 a_b (x_lim - |x_4|)). The outward acceleration is capped at
        a_max = -a_b v / v_max + k_v (v_max - v) (the braking curve's own
        slope plus a pull onto it); from eq. 8, s ddx_4 = -s G/m_3 + s (U - F_d)
        (1/m_a + 1/m_3), so U <= F_d + s (a_max + s G/m_3) / (1/m_a + 1/m_3) in
        the outward sense. Beyond x_lim, v_max = 0: the constraint pushes back.
        """
        return _stroke_bound(x4, v4, G, k_a, c_a, m_s, self.stroke_limit, self.braking,
                             self._kappa_u)

    @property
    def sliding_surface(self) -> float:
        """S = C_c e + de/dt (eq. 12) at the last computation."""
        return float(self._out[1])

    @property
    def tracking_error(self) -> float:
        """e = a (x_3 - w_1 x_m3) + b (x_4 - w_2 x_m4)."""
        return float(self._out[2])
