"""Core numerics in the linear limit against independent solutions.

With alpha = 1 the hysteretic term (1 - alpha) k Dy z vanishes and the frame
is linear: natural frequencies must be the eigenvalues of M^-1 K, and the
RK4 response to a record must match the exact zero-order-hold discretisation
of the state-space model assembled here, independently of the core.
"""
import numpy as np
import pytest
from scipy.signal import cont2discrete

from linear_reference import mck
from amdcosim_physics import (PlantModel, RESPONSE, natural_frequencies, paper_structure,
                              simulate)


def linear_structure():
    return paper_structure().with_values(alpha=1.0)


def test_natural_frequencies_are_eigenvalues_of_MinvK():
    s = paper_structure()
    M, _, K = mck(s)
    expected = np.sort(np.sqrt(np.linalg.eigvals(np.linalg.solve(M, K)).real))
    omega, _ = natural_frequencies(s)
    np.testing.assert_allclose(omega, expected, rtol=1e-12)
    # and in the paper's linear case the frequencies do not depend on alpha (A = 1)
    np.testing.assert_allclose(natural_frequencies(linear_structure())[0], expected, rtol=1e-12)


@pytest.mark.parametrize("configuration", ["none", "tmd"])
def test_linear_response_matches_exact_zoh_solution(configuration, elcentro_490):
    structure = linear_structure()
    model = PlantModel.build(structure, configuration=configuration)
    dt, n = 0.001, 8000
    a_g = elcentro_490[:n]
    out = simulate(model, a_g, dt)

    damper = model.damper if configuration == "tmd" else None
    M, C, K = mck(structure, damper)
    ndof = M.shape[0]
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((ndof, ndof)), np.eye(ndof)], [-Minv @ K, -Minv @ C]])
    B = np.concatenate([np.zeros(ndof), -np.ones(ndof)])[:, None]   # relative coordinates
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(2 * ndof), np.zeros((2 * ndof, 1))), dt, "zoh")
    x = np.zeros(2 * ndof)
    disp = np.empty((n + 1, ndof)); disp[0] = 0
    for i in range(n):
        x = Ad @ x + Bd[:, 0] * a_g[i]
        disp[i + 1] = x[:ndof]
    got = out[:, RESPONSE["displacement"]]
    # the core's x_4 is relative to floor 3; here DOF 4 is relative to the ground
    if configuration == "tmd":
        got = got.copy(); got[:, 3] += got[:, 2]
    else:
        got = got[:, :3]
    scale = np.max(np.abs(disp))
    assert scale > 0.01
    assert np.max(np.abs(got - disp)) < 1e-7 * scale


def test_optimum_damper_formulas():
    """eq. 4 against a direct evaluation, and k_a, c_a from omega_0 of the bare frame."""
    from amdcosim_physics import optimum_damper, optimum_damper_ratios
    mu = 0.05
    beta_a, zeta_a = optimum_damper_ratios(mu)
    assert beta_a == pytest.approx(np.sqrt(1 - mu / 2) / (1 + mu), rel=1e-15)
    assert zeta_a == pytest.approx(np.sqrt(mu * (1 - mu / 4) / (4 * (1 + mu) * (1 - mu / 2))), rel=1e-15)
    s = paper_structure()
    d = optimum_damper(s, mu)
    w0 = natural_frequencies(s)[0][0]
    assert d.m_a == pytest.approx(0.05 * 3 * 345.6e3)
    assert np.sqrt(d.k_a / d.m_a) == pytest.approx(beta_a * w0, rel=1e-12)
    assert d.c_a / (2 * np.sqrt(d.k_a * d.m_a)) == pytest.approx(zeta_a, rel=1e-12)
