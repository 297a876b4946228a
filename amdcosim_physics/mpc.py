"""Constrained model predictive control (MPC) of the active mass damper.

After Mei, Kareem and Kantor (Earthquake Engng Struct. Dyn. 30 (2001) 995-1019: MPC of
a frame with an AMD, feed-forward from a Kanai-Tajimi model of the ground motion) and
Mei's dissertation (Notre Dame 2001: constrained MPC with hard limits). The stroke and
force limits are constraints of the optimisation, not brakes applied to a linear law.

Prediction model
----------------
The linearised frame and damper of :mod:`.lqg` (:func:`.lqg.linear_model` at the design
stiffness ratio, and with ``ground_filter_frequency`` > 0 the Kanai-Tajimi filter's two
states appended, :func:`.lqg.design_model`: the filter's free response over the horizon
is then the feed-forward of the estimated ground motion). Sampled with the command held
over the control period T_s = ``control_period`` (zero-order hold): x_j+1 = A_s x_j +
B_s u_j. The state estimate is the LQG's steady-state Kalman filter (current form, at
the loop's step h, predicting with the force actually sent: :class:`.lqg.LQGController`,
whose filter this controller inherits); the damper's stroke in the initial state is
replaced by the damper's own stroke observer (:meth:`.lqg.LQGController.observe_stroke`),
which is exact for the damper's linear equation and free of the yielding frame's model
error (the filter's x_4 was off by up to 18 mm on ELC180, docs/controllers.md). Its rate
is not used: it carries the accelerometer noise times m_a / c_a (0.035 m/s RMS at
0.05 m/s2), which through the stroke rate's gain sent about 150 kN at rest.

Cost, over the horizon of N = ``horizon`` control periods
--------------------------------------------------------
With z = C_z x + D_z u the weighted outputs (interstory drifts y_i / Dy_i, absolute floor
accelerations a_i / g, which carry u directly, the stroke x_4 / Dy_3 and u / W, W the
building's weight) and the weights w = (q_1, q_2, q_3, q_a, q_a, q_a, q_s, r):

    J = sum_j=0..N-1 T_s (z_j' diag(w) z_j + r_d ((u_j - u_j-1) / W)^2) + x_N' P x_N

P the discrete Riccati solution of the same stage cost (``scipy.linalg.solve_discrete_are``
with the cross term of the accelerations): without active constraints the MPC is the
LQR of its stage cost at T_s (tested). u_-1 is the force applied last.

Constraints: |u_j| <= force_limit (hard bounds of the QP), and at every predicted sample
j = 1..N |x_4,j| <= stroke_limit - ``stroke_margin`` + eps, with one slack eps >= 0
common to all of them, penalised by rho (e + e^2 / 100), e = eps / s_max (an exact penalty
for rho above the constraint's multiplier, so the slack is 0 whenever the hard problem
is feasible; the quadratic part keeps the QP strictly convex); the problem is
feasible for every state. Optionally (``force_rise_time`` t_r > 0, with a finite force
limit) the force rate: |u_j - u_j-1| <= force_limit T_s / t_r. Move
blocking (``block`` > 1): u held over ``block`` control periods, fewer variables.

The QP (condensed: the inputs and the slack are the only variables, the state is
eliminated; its matrices are computed once at construction, only the linear term and
the constraint bounds change with the state) is solved by DAQP (Arnström, Bemporad and
Axehill, IEEE TAC 67 (2022) 4362-4369; a dual active-set solver for small dense QPs),
warm-started from the previous solution's active set shifted by one period (the
working set is plain data of the controller, so a saved state restores the solver's
start bit for bit), its iterations bounded by ``max_iterations``. A failed solve
(status < 1, the iteration limit included) is counted and the previous plan shifted by
one period is used instead: U is never non-finite.

Limits and safety: after the QP the force clip and the plain stroke guard of
:mod:`.actuator` (as every controller; inactive when the QP's plan holds) and, in the
FMU, the supervisor (``MPCController.safe``, applied in :meth:`MPCController.command`).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .dynamics import njit
from .lqg import (DRIFT, G, N_LINEAR, LQGController, LQGWeights, _predict, _sampled,
                  design_model, linear_model)
from .parameters import ParameterError

#: QP status codes of the controller (besides DAQP's own exit flags, 1 = optimal)
STATUS_NOT_SOLVED = 0        # a step that held the plan (between two control periods)
STATUS_OPTIMAL = 1
#: DAQP's infinity: a bound that never binds
_DAQP_INFINITY = 1e30
#: DAQP's feasibility tolerance, in the QP's variables (U / W, W about 10 MN)
PRIMAL_TOLERANCE = 1e-9
#: the slack's quadratic weight relative to its linear one (strict convexity only)
SLACK_QUADRATIC = 0.01


@dataclass(frozen=True)
class MPCWeights:
    """The MPC's cost, horizon, rate and constraints, and its Kalman filter's noise model."""

    # defaults: chosen on the nine training records of the LQG's tune (never El Centro;
    # docs/controllers.md, section 4): the best of 15 designs by the mean over the records
    # of (the largest of the six drift ratios to the TMD + the largest floor's peak
    # acceleration ratio) / 2; the other weights and the design point are the LQG's
    drift_weight_1: float = 1.0         # q_1 on (y_1 / Dy_1)^2
    drift_weight_2: float = 0.2         # q_2 on (y_2 / Dy_2)^2
    drift_weight_3: float = 0.2         # q_3 on (y_3 / Dy_3)^2
    acceleration_weight: float = 20.0   # q_a on sum_i (absolute floor acceleration_i / g)^2
    stroke_weight: float = 6.417e-4     # q_s on (x_4 / Dy_3)^2
    force_weight: float = 1.0           # r on (U / W)^2
    force_rate_weight: float = 0.0      # r_d on ((U_j - U_j-1) / W)^2 per control period
    ground_intensity: float = 0.1       # S_g, m2/s3 (Kalman filter; module doc of .lqg)
    noise_rms: float = 0.05             # m/s2: the plant's sensor noise per sample
    ground_filter_frequency: float = 0.0    # omega_g, rad/s: Kanai-Tajimi a_g; 0: white a_g
    ground_filter_damping: float = 0.6      # zeta_g of the Kanai-Tajimi filter
    design_stiffness_ratio: float = 0.8329  # design story stiffness / pre-yield stiffness
    control_period: float = 0.01        # s, T_s: the QP is solved every T_s, U held over it
    horizon: int = 50                   # N control periods predicted
    block: int = 1                      # control periods per decision variable
    stroke_margin: float = 0.01         # m, the QP's stroke bound is the limit minus this
    slack_weight: float = 1.0e3         # rho of the stroke slack (module doc)
    force_rise_time: float = 0.0        # s: |dU/dt| <= force_limit / this in the plan; 0: none
    max_iterations: int = 500           # DAQP's iteration limit per solve

    def validate(self) -> "MPCWeights":
        for name, v in asdict(self).items():
            if not math.isfinite(v):
                raise ParameterError(f"{name} = {v!r} is not a finite number")
        drift = [f"drift_weight_{i}" for i in (1, 2, 3)]
        for name in drift + ["acceleration_weight", "stroke_weight", "force_rate_weight",
                             "stroke_margin", "force_rise_time"]:
            if getattr(self, name) < 0:
                raise ParameterError(f"{name} = {getattr(self, name)!r}: must be >= 0")
        if sum(getattr(self, n) for n in drift) <= 0:
            raise ParameterError(", ".join(drift) + ": at least one must be > 0")
        for name in ("force_weight", "slack_weight", "ground_intensity", "noise_rms"):
            if not getattr(self, name) > 0:
                raise ParameterError(f"{name} = {getattr(self, name)!r}: must be > 0")
        for name, lo, hi in (("horizon", 1, 400), ("block", 1, 400), ("max_iterations", 1, 100000)):
            v = getattr(self, name)
            if not (float(v).is_integer() and lo <= v <= hi):
                raise ParameterError(f"{name} = {v!r}: must be a whole number in [{lo}, {hi}]")
        if self.horizon % self.block:
            raise ParameterError(f"block = {self.block!r}: must divide horizon = {self.horizon!r}")
        if not 0 < self.control_period <= 1.0:
            raise ParameterError(f"control_period = {self.control_period!r}: must be in (0, 1] s")
        return self

    def filter_weights(self) -> LQGWeights:
        """The LQG weights whose Kalman filter (and stroke observer) this MPC uses; its
        braking guard is off (the stroke limit is a constraint here)."""
        return LQGWeights(drift_weight_1=self.drift_weight_1, drift_weight_2=self.drift_weight_2,
                          drift_weight_3=self.drift_weight_3, velocity_weight=0.0,
                          stroke_weight=self.stroke_weight, ground_intensity=self.ground_intensity,
                          noise_rms=self.noise_rms,
                          ground_filter_frequency=self.ground_filter_frequency,
                          ground_filter_damping=self.ground_filter_damping,
                          design_stiffness_ratio=self.design_stiffness_ratio,
                          acceleration_weight=self.acceleration_weight, stroke_brake=0.0)


@dataclass(frozen=True)
class MPCDesign:
    """The condensed QP of one design (module doc), in scaled variables v = U / W.

    Cost 0.5 v' H v + (F x_0 + E v_prev)' v (+ the slack's terms); the stroke predicted at
    the N samples s = S x_0 + T v; the plan u = blocks @ v on the control periods."""

    T_s: float
    steps: int                # loop steps per control period
    A_s: np.ndarray
    B_s: np.ndarray
    P: np.ndarray             # terminal cost
    K: np.ndarray             # the LQR of the stage cost at T_s (U = -K x): the unconstrained MPC
    H: np.ndarray             # (n_v, n_v), for v only
    F: np.ndarray             # (n_v, n_x)
    E: np.ndarray             # (n_v,), the force rate's term in the previous force
    S: np.ndarray             # (N, n_x)
    T: np.ndarray             # (N, n_v)
    blocks: np.ndarray        # (N, n_v)
    W: float                  # the building's weight, N: the scale of v


def output_weights(model, weights: MPCWeights, lin, n: int):
    """(C_z, D_z, w): the weighted outputs z = C_z x + D_z U of the module doc, for the
    design state of size n (the Kanai-Tajimi states unweighted), U in N."""
    s = model.structure
    W = float(np.sum(s.m)) * G
    C_z = np.zeros((8, n))
    D_z = np.zeros(8)
    C_z[0:3, :N_LINEAR] = DRIFT / s.Dy[:, None]
    C_z[3:6, :N_LINEAR] = lin.C[:3] / G
    D_z[3:6] = lin.D_u[:3] / G
    C_z[6, 3] = 1.0 / s.Dy[2]
    D_z[7] = 1.0 / W
    qa = weights.acceleration_weight
    w = np.array([weights.drift_weight_1, weights.drift_weight_2, weights.drift_weight_3,
                  qa, qa, qa, weights.stroke_weight, weights.force_weight])
    return C_z, D_z, w


def design_mpc(model, weights: MPCWeights, h: float) -> MPCDesign:
    """The sampled prediction model, terminal cost and condensed QP (module doc)."""
    from scipy.linalg import solve_discrete_are
    weights.validate()
    if not (math.isfinite(h) and h > 0):
        raise ParameterError(f"step = {h!r}: the design step must be > 0 (s)")
    steps = round(weights.control_period / h)
    if steps < 1 or abs(steps * h - weights.control_period) > 1e-9 * weights.control_period:
        raise ParameterError(f"control_period = {weights.control_period!r}: must be a whole "
                             f"multiple of the step {h!r} s")
    lin = linear_model(model, weights.design_stiffness_ratio)
    lw = weights.filter_weights()
    A, B_u, G_w, _ = design_model(lin, lw)
    n = A.shape[0]
    T_s = steps * h
    A_s, B_s, _ = _sampled(A, B_u, G_w, lw.ground_intensity, T_s)
    C_z, D_z, w = output_weights(model, weights, lin, n)
    W = float(np.sum(model.structure.m)) * G
    # stage cost in v = U / W, per unit time (x T_s)
    Dv = D_z * W
    Q = T_s * (C_z.T * w) @ C_z
    Nc = T_s * (C_z.T * w) @ Dv
    R = T_s * float(Dv @ (w * Dv))
    Bv = B_s * W
    P = solve_discrete_are(A_s, Bv[:, None], Q, np.array([[R]]), s=Nc[:, None])
    K = W * np.linalg.solve(np.array([[R + Bv @ P @ Bv]]), (Bv @ P @ A_s + Nc)[None, :]).ravel()
    N = int(weights.horizon)
    # x_j = Phi_j x_0 + sum_i<j A^(j-1-i) B v_i
    Phi = np.zeros((N + 1, n, n))
    Phi[0] = np.eye(n)
    for j in range(N):
        Phi[j + 1] = A_s @ Phi[j]
    Gam = np.zeros((N + 1, n, N))
    for j in range(1, N + 1):
        for i in range(j):
            Gam[j, :, i] = Phi[j - 1 - i] @ Bv
    # the plan on the control periods from the decision variables (move blocking)
    nv = N // int(weights.block)
    blocks = np.kron(np.eye(nv), np.ones((int(weights.block), 1)))
    H = np.zeros((N, N))
    F = np.zeros((N, n))
    for j in range(N):
        # z_j = C_z x_j + Dv v_j: rows of x_j in (x_0, v)
        Zx = C_z @ Phi[j]
        Zv = C_z @ Gam[j]
        Zv[:, j] += Dv
        H += 2 * T_s * (Zv.T * w) @ Zv
        F += 2 * T_s * (Zv.T * w) @ Zx
    H += 2 * Gam[N].T @ P @ Gam[N]
    F += 2 * Gam[N].T @ P @ Phi[N]
    # the force rate: r_d T_s sum_j (v_j - v_j-1)^2 with v_-1 the force applied last
    D = np.eye(N) - np.eye(N, k=-1)
    H += 2 * T_s * weights.force_rate_weight * D.T @ D
    E = np.zeros(N)
    E[0] = -2 * T_s * weights.force_rate_weight
    Hb = blocks.T @ H @ blocks
    S = Phi[1:, 3, :].copy()
    T = Gam[1:, 3, :] @ blocks
    return MPCDesign(T_s, steps, A_s, B_s, P, K, 0.5 * (Hb + Hb.T), blocks.T @ F, blocks.T @ E,
                     S, T, blocks, W)


def _daqp():
    """The QP solver, or an ImportError that says what to install."""
    try:
        import daqp
    except ImportError as exc:
        raise ImportError("the MPC's QP solver DAQP is not installed in this Python "
                          "(pip install 'daqp>=0.11'; docs/interoperability.md)") from exc
    return daqp


class MPCController(LQGController):
    """The running MPC: one :meth:`step` per communication step (as the LQG's).

    The Kalman filter and the stroke observer run every step; the QP is solved every
    ``design.steps`` steps and its first move held until the next solve."""

    def __init__(self, nominal, weights: MPCWeights, step: float,
                 force_limit: float = math.inf, stroke_limit: float = math.inf):
        weights.validate()
        _daqp()                      # refused here, not at the first solve
        super().__init__(nominal, weights.filter_weights(), step, force_limit, stroke_limit)
        self.mpc_weights = weights
        self.mpc = d = design_mpc(nominal, weights, step)
        nv = d.H.shape[0]
        N = d.S.shape[0]
        scale = d.W
        self._u_max = force_limit / scale if math.isfinite(force_limit) else _DAQP_INFINITY
        self._s_max = (stroke_limit - weights.stroke_margin) if math.isfinite(stroke_limit) else math.inf
        if self._s_max <= 0:
            raise ParameterError(f"stroke_margin = {weights.stroke_margin!r}: must be below "
                                 f"the stroke limit {stroke_limit!r} m")
        rate = 0.0
        if weights.force_rise_time > 0 and math.isfinite(force_limit):
            rate = force_limit * d.T_s / (weights.force_rise_time * scale)
        self._rate = rate
        # the QP: variables (v, eps); eps in units of the stroke bound
        stroke = math.isfinite(self._s_max)
        self._n_var = nv + (1 if stroke else 0)
        H = np.zeros((self._n_var, self._n_var))
        H[:nv, :nv] = d.H
        self._f = np.zeros(self._n_var)
        rows = []
        if stroke:
            H[nv, nv] = 2.0 * weights.slack_weight * SLACK_QUADRATIC
            self._f[nv] = weights.slack_weight
            up = np.hstack([d.T, -self._s_max * np.ones((N, 1))])
            lo = np.hstack([d.T, self._s_max * np.ones((N, 1))])
            rows += [up, lo]
        if rate > 0:
            Dr = (np.eye(N) - np.eye(N, k=-1)) @ d.blocks
            rows.append(np.hstack([Dr, np.zeros((N, self._n_var - nv))]))
        self._H = np.ascontiguousarray(H)
        self._A = np.ascontiguousarray(np.vstack(rows)) if rows else np.zeros((0, self._n_var))
        m = self._n_var + self._A.shape[0]
        self._bu = np.zeros(m)
        self._bl = np.zeros(m)
        self._bu[:nv], self._bl[:nv] = self._u_max, -self._u_max
        if stroke:
            self._bu[nv], self._bl[nv] = _DAQP_INFINITY, 0.0
        self._stroke_rows = N if stroke else 0
        self._f_rest, self._bu_rest, self._bl_rest = self._f.copy(), self._bu.copy(), self._bl.copy()
        self._G = np.ascontiguousarray(np.vstack([d.F, d.S]))
        shifted = [(0, nv)] if weights.block == 1 else []
        off = self._n_var
        for n_rows in ([N, N] if stroke else []) + ([N] if rate > 0 else []):
            shifted.append((off, off + n_rows))
            off += n_rows
        self._shifted = np.array(shifted, dtype=np.int64).reshape(-1, 2)
        # the problem at rest (x_0 = 0, u_prev = 0): the data DAQP's workspace is set up with
        _pose(np.zeros(d.A_s.shape[0]), 0.0, 0.0, self._G, d.E, self._stroke_rows, self._s_max,
              rate, self._n_var, np.zeros(d.A_s.shape[0]), self._f_rest, self._bu_rest,
              self._bl_rest)
        # warm start: the working set (DAQP's sense) and the plan, plain data (state)
        self.sense = np.zeros(m, dtype=np.intc)
        self.plan = np.zeros(N)                  # U on the next N control periods, N
        self.v = np.zeros(self._n_var)
        self.x0 = np.zeros(d.A_s.shape[0])
        self.phase = 0                           # steps since the last solve
        self.solve_status = STATUS_NOT_SOLVED
        self.solve_iterations = 0
        self.failed_solves = 0
        self.solves = 0
        self.slack = 0.0                         # m, the stroke bound's slack of the last solve
        self._U_plan = 0.0
        self._workspace = QPWorkspace()

    def step(self, y: np.ndarray) -> float:
        """Update the filter with y_k+1, solve the QP if a control period begins, limit,
        predict; returns U_k+1."""
        u_prev = self.U
        self._u_held = u_prev
        self._measure(y, u_prev)           # the LQG's update (and that of a gap)
        if self.phase == 0:
            self._U_plan = self.solve(u_prev)
        else:
            self.solve_status = STATUS_NOT_SOLVED
            self.solve_iterations = 0
        self.phase = (self.phase + 1) % self.mpc.steps
        U = self.command(self._U_plan)
        self._filter_predict(U)
        return U

    #: the FMU's safe mode (an object with the ``apply`` of its ``SafeMode``), or None (the
    #: core alone); with it, the step's context the FMU sets before :meth:`step`: its end,
    #: length, the health alarm and reset inputs, the load cell's reading
    safe = None
    t_end, dt, alarm, reset, load_cell = 0.0, 0.0, 0.0, 0.0, 0.0

    def command(self, U_unlimited: float) -> float:
        """The limits (:meth:`.lqg.LQGController.command`), then the safe mode if there is
        one: the filter predicts with, and the next QP starts from, the force sent."""
        U = super().command(U_unlimited)
        if self.safe is not None:
            xf = self.x_filt
            U = self.U = self.safe.apply(self.t_end, self.dt, U, U_unlimited, self.alarm,
                                         self.reset, self.load_cell, stroke=xf[3],
                                         stroke_rate=xf[7])
        return U

    def _filter_predict(self, U) -> None:
        _predict(self.x_filt, U, self._A_d, self._B_d, self.x_pred)

    def qp(self, u_prev: float):
        """(H, f, A, bupper, blower) of the QP at the present state (DAQP's form: the first
        entries of the bounds are the variables' own)."""
        _pose(self.x_filt, self.stroke, u_prev / self.mpc.W, self._G, self.mpc.E,
              self._stroke_rows, self._s_max, self._rate, self._n_var, self.x0, self._f,
              self._bu, self._bl)
        return self._H, self._f, self._A, self._bu, self._bl

    def solve(self, u_prev: float) -> float:
        """One QP, warm-started; its first move (N), or the shifted plan if it failed."""
        H, f, A, bu, bl = self.qp(u_prev)
        self.solves += 1
        x, flag, iterations, lam = self._workspace.solve(self, f, bu, bl, self.sense)
        self.solve_status = flag
        self.solve_iterations = iterations
        d = self.mpc
        nv = d.H.shape[0]
        if flag == STATUS_OPTIMAL and np.all(np.isfinite(x)):
            self.v[:] = x
            _plan(x, int(self.mpc_weights.block), d.W, self.plan)
            self.slack = float(x[nv] * self._s_max) if self._n_var > nv else 0.0
            _next_sense(lam, self.sense, self._shifted)
            return float(self.plan[0])
        # failed (or at its iteration limit): the previous plan, shifted, cold next start
        self.failed_solves += 1
        self.plan[:-1] = self.plan[1:]
        self.sense[:] = 0
        return float(self.plan[0])


@njit(cache=True)
def _pose(x_filt, stroke, v_prev, G, E, n_stroke, s_max, rate, n_var, x0, f, bu, bl):
    """The QP's data at the state (:meth:`MPCController.qp`): x0 = the filter's state with
    the observer's stroke; f = F x0 + E v_prev on the moves; the stroke rows' bounds
    s_max -+ S x0 (G = (F; S)); the rate rows' bounds, the first about v_prev."""
    n = x0.shape[0]
    for i in range(n):
        x0[i] = x_filt[i]
    x0[3] = stroke
    nv = E.shape[0]
    for r in range(G.shape[0]):
        acc = 0.0
        for j in range(n):
            acc += G[r, j] * x0[j]
        if r < nv:
            f[r] = acc + E[r] * v_prev
        elif n_stroke:
            k = r - nv
            bu[n_var + k] = s_max - acc
            bl[n_var + k] = -_DAQP_INFINITY
            bu[n_var + n_stroke + k] = _DAQP_INFINITY
            bl[n_var + n_stroke + k] = -s_max - acc
    if rate > 0:
        off = n_var + 2 * n_stroke
        for k in range(off, bu.shape[0]):
            bu[k] = rate
            bl[k] = -rate
        bu[off] += v_prev
        bl[off] += v_prev


@njit(cache=True)
def _plan(x, block, W, plan):
    """The plan on the control periods (N) from the moves (blocked)."""
    for j in range(plan.shape[0]):
        plan[j] = x[j // block] * W


@njit(cache=True)
def _next_sense(lam, sense, shifted):
    """The next solve's working set (DAQP's sense: 1 active at the upper bound, 3 at the
    lower): this solve's active constraints, shifted by one control period on the
    segments ``shifted`` (rows [a, b): the bounds of unblocked moves, the stroke rows, the
    rate rows), which are per period; the others kept."""
    for i in range(lam.shape[0]):
        sense[i] = 0 if lam[i] == 0 else (3 if lam[i] < 0 else 1)
    for s in range(shifted.shape[0]):
        a, b = shifted[s, 0], shifted[s, 1]
        for i in range(a, b - 1):
            sense[i] = sense[i + 1]
        sense[b - 1] = 0


class QPWorkspace:
    """DAQP's workspace for one controller's QP (``daqp.Model``), set up on first use.

    The workspace is set up once with the QP's constant data (H, the rows A, the bounds of
    the problem at rest) and each solve updates f, the bounds and the working set (DAQP's
    ``sense``, which the controller keeps as plain data). A solve's result then depends on
    its QP and that working set only, not on the solves before it (tested): so the
    workspace is not part of the controller's state. A copy (fmi2GetFMUstate deep-copies
    the controller) or an unpickled controller gets a fresh workspace, set up with the
    same data on its first solve, and continues bit for bit."""

    def __init__(self):
        self._model = None
        self.last_multipliers = None

    def __deepcopy__(self, memo):
        return QPWorkspace()

    def __getstate__(self):
        return {}

    def __setstate__(self, state):
        self.__init__()

    def solve(self, ctrl: MPCController, f, bu, bl, sense):
        """(x, status, iterations, multipliers) of the QP posed by ``ctrl``."""
        if self._model is None:
            model = _daqp().Model()
            model.setup(ctrl._H, ctrl._f_rest, ctrl._A, ctrl._bu_rest, ctrl._bl_rest,
                        np.zeros_like(sense))
            # feasibility to 1e-9 of the building's weight (0.1 N): the plan holds the force
            # limit to that (the force clip after the QP holds it exactly)
            model.settings = {"iter_limit": int(ctrl.mpc_weights.max_iterations),
                              "primal_tol": PRIMAL_TOLERANCE}
            self._model = model
        self._model.update(f=f, bupper=bu, blower=bl, sense=sense.copy())
        x, _, flag, info = self._model.solve()
        self.last_multipliers = np.asarray(info["lam"], dtype=float)
        return np.asarray(x, dtype=float), int(flag), int(info["iterations"]), self.last_multipliers
