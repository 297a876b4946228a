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
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .actuator import SAT_FORCE, SAT_STROKE, check_limits, limit_force
from .dynamics import (N_STATE, PARAM, PlantModel, RK4Integrator, _KA, _CA, _M, _MA,
                       _derivative_row, njit)
from .modal import shear_stiffness_matrix
from .parameters import Configuration, ParameterError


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
        return self


#: the paper's printed gains (Sec. 5), and the stable default (docs/controller.md)
GAIN_SETS = {
    "paper": GainSet(C_c=2.0, a=3.0, b=0.1, w1=0.5, w2=5.0, D=4.9, sharpness=1.0),
    "default": GainSet(C_c=2.0, a=3.0, b=-0.1, w1=0.5, w2=5.0, D=4.9, sharpness=10.0),
}


def effective_top_mass(model: PlantModel, gains: GainSet) -> float:
    """m_3 + m_a (1 - a/b): the mass of floor 3 plus damper on the surface S = 0."""
    return float(model.structure.m[2] + model.damper.m_a * (1.0 - gains.a / gains.b))


def control_authority(model: PlantModel, gains: GainSet) -> float:
    """a - b (1 + m_3/m_a): the factor of (U - F_d) in m_s dS/dt (eq. 13); must not vanish."""
    return float(gains.a - gains.b * (1.0 + model.structure.m[2] / model.damper.m_a))


def zero_dynamics_eigenvalues(model: PlantModel, gains: GainSet) -> np.ndarray:
    """Eigenvalues (1/s) of the linearised zero dynamics on S = 0.

    Adding the floor-3 and damper equations cancels the damper force and U:
    m_3 ddx_3 + m_a (ddx_3 + ddx_4) = -F_3 - (m_3 + m_a) a_g. With the damper
    slaved to x_4 = -(a/b) x_3 + (reference terms), floors 1..3 move with the
    mass matrix diag(m_1, m_2, m_eff) on the frame's dashpots and initial
    tangent stiffness; the error itself decays as de/dt = -C_c e.
    """
    s = model.structure
    m = np.array([s.m[0], s.m[1], effective_top_mass(model, gains)])
    K = shear_stiffness_matrix(s.initial_stiffness)
    C = shear_stiffness_matrix(s.c)
    Minv = np.diag(1.0 / m)
    A = np.block([[np.zeros((3, 3)), np.eye(3)], [-Minv @ K, -Minv @ C]])
    return np.concatenate([np.linalg.eigvals(A), [-gains.C_c]])


@njit(cache=True)
def _sat(S, kappa):
    return (2.0 / math.pi) * math.atan(kappa * S)


@njit(cache=True)
def _control_law(x, p3, ref, ref_dot, a_g, C_c, a, b, w1, w2, D, kappa, m_s, m_a, k_a, c_a,
                 out):
    """Eq. 14 (typos corrected) for one estimated state ``x`` (11).

    ``p3`` = (c_3, alpha k_3, (1 - alpha) k_3 Dy_3) of story 3 from the estimates;
    ``ref``/``ref_dot`` the reference model's state and derivative (11).
    Writes out = [U, S, e, de/dt, G] (U before limits).
    """
    e = a * (x[2] - w1 * ref[2]) + b * (x[3] - w2 * ref[3])
    de = a * (x[6] - w1 * ref[6]) + b * (x[7] - w2 * ref[7])
    S = C_c * e + de
    G = -(p3[0] * (x[6] - x[5]) + p3[1] * (x[2] - x[1]) + p3[2] * x[10])
    F_d = k_a * x[3] + c_a * x[7]
    authority = a - b * (1.0 + m_s / m_a)
    U = F_d + (m_s * C_c * de - a * w1 * m_s * ref_dot[6] - b * w2 * m_s * ref_dot[7]
               + (a - b) * G + a * m_s * D * _sat(S, kappa)) / authority
    out[0] = U
    out[1] = S
    out[2] = e
    out[3] = de
    out[4] = G


class MRSMC:
    """The controller: reference model (the TMD structure, eq. 11) plus the law of eq. 14.

    ``nominal`` is the controller's model of the structure (the reference model
    uses it with U = 0 and its own hysteretic states; the law uses the damper
    and m_3 from it, and c_3, k_3, alpha, Dy_3 from the estimates passed to
    :meth:`step`). ``force_limit`` (N) clips U; ``stroke_limit`` (m) stops U
    from pushing the damper further out once |x_4| exceeds it.
    """

    def __init__(self, nominal: PlantModel, gains: GainSet, force_limit: float = math.inf,
                 stroke_limit: float = math.inf, allow_unstable: bool = False,
                 substeps: int = 1):
        self.gains = gains.validate()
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
        self._out = np.zeros(5)
        self.U = 0.0
        self.U_unlimited = 0.0
        self.saturation = 0

    def instability_message(self) -> str:
        g, m = self.gains, self.model
        worst = self.eigenvalues[np.argmax(self.eigenvalues.real)]
        return (f"gains a = {g.a:g}, b = {g.b:g} make the zero dynamics on S = 0 unstable: "
                f"floor 3 and the damper move as one mass m_3 + m_a (1 - a/b) = {self.m_eff:.4g} kg "
                f"({self.m_eff / m.structure.m[2]:.3g} m_3), and the linearised zero dynamics have "
                f"the eigenvalue {worst.real:.4g} {worst.imag:+.4g}j 1/s (growth time "
                f"{1 / worst.real:.3g} s). Remedy: make 1 - a/b > -m_3/m_a, e.g. count x_4 the "
                f"other way (b < 0, as in the 'default' gain set), or allow_unstable to run anyway.")

    def step(self, x_est: np.ndarray, alpha: float, k_3: float, a_g: float, dt: float) -> float:
        """Advance the reference model over [t, t + dt] with a_g, then compute U at t + dt
        from the estimated state ``x_est`` (11) and the estimates alpha, k_3."""
        self._ref_integrator.step(self.ref, a_g, 0.0, self._p_ref, dt)
        self.a_g = a_g
        return self.compute(x_est, alpha, k_3, a_g)

    def compute(self, x_est: np.ndarray, alpha: float, k_3: float, a_g: float) -> float:
        """U (N) from eq. 14 at the current reference state; applies the limits."""
        _derivative_row(self.ref, a_g, 0.0, self._p_ref, self._ref_config, self.ref_dot)
        g = self.gains
        self._p3[0] = self._c3
        self._p3[1] = alpha * k_3
        self._p3[2] = (1.0 - alpha) * k_3 * self._Dy3
        m_s, m_a, k_a, c_a = self._consts
        _control_law(x_est, self._p3, self.ref, self.ref_dot, a_g, g.C_c, g.a, g.b, g.w1, g.w2,
                     g.D, g.sharpness, m_s, m_a, k_a, c_a, self._out)
        U = self._out[0]
        self.U_unlimited = U
        U, flag = limit_force(U, x_est[3], x_est[7], k_a, c_a, self.force_limit,
                              self.stroke_limit)
        self.U = U
        self.saturation = flag
        return U

    @property
    def sliding_surface(self) -> float:
        """S = C_c e + de/dt (eq. 12) at the last computation."""
        return float(self._out[1])

    @property
    def tracking_error(self) -> float:
        """e = a (x_3 - w_1 x_m3) + b (x_4 - w_2 x_m4)."""
        return float(self._out[2])
