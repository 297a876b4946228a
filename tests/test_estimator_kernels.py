"""The UKF's fast kernels against second methods: pow for the Bouc-Wen exponent,
LAPACK for the Cholesky factor, the per-row exp for the sigma points' parameters,
and the textbook UKF equations (A.2-A.8, numpy, explicit gain and inverse)."""
import numpy as np
import pytest
from numba import njit

from amdcosim_physics import (RESPONSE, BoucWenUKF, ObserverSettings, PlantModel, PlantSimulator,
                              paper_structure, state_derivative)
from amdcosim_physics import estimation as E
from amdcosim_physics.dynamics import PARAM, _abs_power


def test_whole_exponents_by_multiplication_equal_pow():
    rng = np.random.default_rng(1)
    bases = np.concatenate([[0.0, 1.0, 1e-30, 1e30], rng.uniform(0, 3, 200)])
    for e in range(9):
        for a in bases:
            want = a ** float(e)
            assert _abs_power(a, float(e)) == pytest.approx(want, rel=4e-16 * max(e, 1), abs=0)
    with np.errstate(over="ignore"):
        for e in (4.5, 0.3, -1.0, 70.0):      # not whole, or outside [0, 64]: pow itself
            for a in bases[1:]:
                assert _abs_power(a, e) == a ** e


@pytest.mark.parametrize("n", [5.0, 2.0, 1.0, 5.5])
def test_boucwen_rows_of_the_right_hand_side_equal_eq_6b_with_pow(n):
    """dz_i = (A dy - beta |dy| |z|^(n-1) z - gamma dy |z|^n) / Dy, evaluated with numpy's **."""
    st = paper_structure().with_values(n=n)
    model = PlantModel.build(st, configuration="tmd")
    p = model.parameters()
    rng = np.random.default_rng(2)
    x = rng.normal(0, 0.02, (50, 11))
    x[:, 8:] = rng.uniform(-1.2, 1.2, (50, 3))
    got = state_derivative(x, 0.3, 0.0, p, model.config)[:, 8:]
    v = x[:, 4:7]
    dy = v - np.concatenate([np.zeros((50, 1)), v[:, :2]], axis=1)
    z = x[:, 8:]
    want = (st.A * dy - st.beta * np.abs(dy) * np.abs(z) ** (n - 1) * z
            - st.gamma * dy * np.abs(z) ** n) / st.Dy
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-13 * np.abs(want).max())


def test_cholesky_equals_lapack_and_refuses_what_lapack_refuses():
    """Against numba's np.linalg.cholesky (LAPACK), which the filter used before: equal
    factors, and the same refusals (LinAlgError there)."""
    lapack = njit(lambda a: np.linalg.cholesky(a))
    rng = np.random.default_rng(3)
    M = rng.normal(size=(18, 18))
    A = M @ M.T + np.diag(np.logspace(-12, 2, 18))      # spread like the filter's P
    L = np.full((18, 18), np.nan)
    assert E._cholesky_lower(A, 18.0, L)
    ref = lapack(18.0 * A)
    np.testing.assert_allclose(L, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    assert np.all(np.triu(L, 1) == 0.0)
    nan, inf = A.copy(), A.copy()
    nan[7, 3] = nan[3, 7] = np.nan
    inf[5, 5] = np.inf
    indefinite = A - 2.0 * np.linalg.eigvalsh(A).max() * np.eye(18)
    outcomes = []
    for bad in (indefinite, nan, inf):
        try:
            lapack(bad)
            refused = False
        except np.linalg.LinAlgError:
            refused = True
        assert E._cholesky_lower(bad, 1.0, L) is not refused
        outcomes.append(refused)
    assert outcomes == [True, False, False]   # NaN and inf pass both (x- is then not
    #                                           finite, and the prediction refused)


def _filter_after(steps, settings, elcentro):
    model = PlantModel.build(configuration="tmd")
    sim = PlantSimulator(model, noise_rms=0.05, noise_seed=4)
    ukf = BoucWenUKF(model, settings)
    for k in range(steps):
        sim.step(elcentro[k], 0.0, 0.001)
        ukf.step(sim.response[RESPONSE["measured_acceleration"]], elcentro[k], 0.0, 0.001)
    return ukf, sim


@pytest.mark.parametrize("points", ["symmetric", "merwe"])
def test_sigma_point_parameters_equal_the_per_row_exp(points, elcentro_490):
    ukf, _ = _filter_after(300, ObserverSettings(observer="acceleration", sigma_points=points),
                           elcentro_490)
    x, P = ukf.x.copy(), ukf.P.copy()
    j = ukf.index["beta"]
    x[j] = 7.7                 # near the clip at 8: some points are clipped, some not
    P[j, j] = 0.02
    pts = ukf.points
    sigmas = np.empty((pts.num_sigmas, ukf.n))
    L = np.empty_like(P)
    assert E._draw_sigmas(x, P, pts.scale, pts.center, sigmas, L)
    generic = np.tile(ukf.base, (pts.num_sigmas, 1))
    E._fill_param_rows(sigmas, *ukf._map, generic)
    fast = np.tile(ukf.base, (pts.num_sigmas, 1))
    E._fill_sigma_params(x, L, pts.center, ukf._ws, ukf._iw, fast)
    np.testing.assert_allclose(fast, generic, rtol=4e-15, atol=0)
    beta = fast[:, PARAM["beta"].start]
    assert beta.max() == pytest.approx(0.5 * np.exp(8.0), rel=1e-15)   # clipped rows
    assert np.sum(beta == beta.max()) < pts.num_sigmas / 2                # not all


@pytest.mark.parametrize("observer", ["modified", "acceleration"])
def test_predict_and_update_equal_the_textbook_ukf(observer, elcentro_490):
    """Eqs. A.2-A.8 in numpy with the filter's own fx and hx: x-, P-; S, Pxy, the gain
    K = Pxy S^-1 by an explicit inverse, x+ = x- + K nu, P+ = P- - K S K^T, NIS."""
    ukf, sim = _filter_after(400, ObserverSettings(observer=observer), elcentro_490)
    k = 400
    a_g = elcentro_490[k]
    x0, P0 = ukf.x.copy(), ukf.P.copy()
    pts = ukf.points
    sig0 = pts.sigma_points(x0, P0)                 # numpy's Cholesky (LAPACK)
    prop = ukf.fx(sig0, a_g, 0.0, 0.001)
    x_minus = pts.Wm @ prop
    d = prop - x_minus
    P_minus = ukf.Q + (pts.Wc[:, None] * d).T @ d
    Y = ukf.hx(prop, a_g, 0.0)
    sim.step(a_g, 0.0, 0.001)
    acc = sim.response[RESPONSE["measured_acceleration"]].copy()
    y = acc[:3] if observer == "acceleration" else np.concatenate([acc[:3], ukf.z_pseudo])
    y_pred = pts.Wm @ Y
    dY = Y - y_pred
    S = ukf.R + (pts.Wc[:, None] * dY).T @ dY
    Pxy = (pts.Wc[:, None] * d).T @ dY
    K = Pxy @ np.linalg.inv(S)
    nu = y - y_pred
    x_plus = x_minus + K @ nu
    P_plus = P_minus - K @ S @ K.T
    nis = nu @ np.linalg.inv(S) @ nu

    ukf.predict(a_g, 0.0, 0.001)
    np.testing.assert_allclose(ukf.x, x_minus, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(ukf.P, P_minus, rtol=1e-7, atol=1e-9 * np.abs(P_minus).max())
    ukf.correct(acc, a_g, 0.0)
    assert ukf.health == 0
    np.testing.assert_allclose(ukf.x, x_plus, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(ukf.P, P_plus, rtol=1e-6, atol=1e-9 * np.abs(P_plus).max())
    assert ukf.nis == pytest.approx(nis, rel=1e-8)
    np.testing.assert_allclose(ukf.innovation[:len(nu)], nu, rtol=1e-9, atol=1e-12)
