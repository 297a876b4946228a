"""The RK4 step limit that `--step` is checked against (amdcosim_physics.stability)."""
import numpy as np
import pytest

from amdcosim_physics import PlantModel, StructureParameters, natural_frequencies, paper_structure
from amdcosim_physics.stability import RK4_IMAGINARY_LIMIT, rk4_amplification, rk4_stable_step
from amdcosim_physics import rk4_step


def test_rk4_reach_on_the_imaginary_axis_is_2_sqrt_2():
    assert rk4_amplification(1j * RK4_IMAGINARY_LIMIT) == pytest.approx(1.0, abs=1e-12)
    assert rk4_amplification(1j * RK4_IMAGINARY_LIMIT * 1.001) > 1.0
    assert rk4_amplification(1j * RK4_IMAGINARY_LIMIT * 0.999) < 1.0


def test_undamped_frame_limit_is_2_sqrt_2_over_the_highest_modal_frequency():
    """Second method: the modal eigenproblem K phi = omega^2 M phi (numpy eigh)."""
    base = paper_structure()
    s = StructureParameters(m=base.m, k=base.k, c=[0.0, 0.0, 0.0], Dy=base.Dy, n=base.n,
                            alpha=base.alpha, A=base.A, beta=base.beta, gamma=base.gamma)
    h, omega = rk4_stable_step(PlantModel.build(s, configuration="none"))
    w, _ = natural_frequencies(s)
    assert omega == pytest.approx(w[-1], rel=1e-6)
    assert h == pytest.approx(2 * np.sqrt(2) / w[-1], rel=1e-5)


@pytest.mark.parametrize("configuration", ["none", "tmd"])
def test_the_core_integrator_grows_just_above_the_limit_and_not_below(configuration):
    """Free vibration of the real (damped, Bouc-Wen) model at small amplitude, stepped by the
    core's RK4: 3 % above the limit it blows up, 3 % below it stays bounded."""
    model = PlantModel.build(configuration=configuration)
    h, _ = rk4_stable_step(model)
    p = model.parameters()
    x0 = np.zeros(11)
    x0[0:3] = [1e-6, -2e-6, 1.5e-6]           # excites every mode
    for factor, grows in ((1.03, True), (0.97, False)):
        x = x0.copy()
        for _ in range(3000):
            x = rk4_step(x, 0.0, 0.0, p, model.config, factor * h)
        amp = np.max(np.abs(x[0:3]))
        assert (not np.isfinite(amp) or amp > 1e3 * 2e-6) == grows, (factor, amp)
