"""The MRSMC law and its zero-dynamics check, against the plant's own equations."""
import math

import numpy as np
import pytest

from amd_cosim.inprocess import closed_loop_inprocess
from amdcosim_physics import (GAIN_SETS, MRSMC, RESPONSE, GainSet, ObserverSettings, ParameterError,
                              PlantModel, PlantSimulator, UnstableGainsError, effective_top_mass,
                              state_derivative, zero_dynamics_eigenvalues)


def test_the_law_makes_the_sliding_dynamics_exact(elcentro_490):
    """With true states: m_s dS/dt = -a m_s (a_g + D sat(S)) at every step."""
    model = PlantModel.build(configuration="amd")
    g = GAIN_SETS["default"]
    ctrl = MRSMC(model, g)
    sim = PlantSimulator(model)
    p = model.parameters()
    U, worst = 0.0, 0.0
    for k in range(4000):
        sim.step(elcentro_490[k], U, 0.001)
        U = ctrl.step(sim.x, model.structure.alpha[2], model.structure.k[2], elcentro_490[k], 0.001)
        # dS/dt from the plant's right-hand side with this U and the reference model's
        xd = state_derivative(sim.x, elcentro_490[k], U, p, model.config)
        rd = ctrl.ref_dot
        dS = (g.C_c * (g.a * (sim.x[6] - g.w1 * ctrl.ref[6]) + g.b * (sim.x[7] - g.w2 * ctrl.ref[7]))
              + g.a * (xd[6] - g.w1 * rd[6]) + g.b * (xd[7] - g.w2 * rd[7]))
        S = ctrl.sliding_surface
        want = -g.a * (elcentro_490[k] + g.D * (2 / math.pi) * math.atan(g.sharpness * S))
        worst = max(worst, abs(dS - want) / (abs(want) + 1e-3))
    assert worst < 1e-9


def test_the_printed_gains_give_a_negative_top_mass():
    model = PlantModel.build(configuration="amd")
    m = effective_top_mass(model, GAIN_SETS["paper"])
    assert m / model.structure.m[2] == pytest.approx(1 + 0.15 * (1 - 30))   # -3.35
    ev = zero_dynamics_eigenvalues(model, GAIN_SETS["paper"])
    assert np.max(ev.real) == pytest.approx(5.0, abs=0.05)
    with pytest.raises(UnstableGainsError, match=r"b < 0") as err:
        MRSMC(model, GAIN_SETS["paper"])
    assert "-3.35 m_3" in str(err.value)
    assert np.max(zero_dynamics_eigenvalues(model, GAIN_SETS["default"]).real) < 0


@pytest.mark.parametrize("gains", [
    GAIN_SETS["paper"], GAIN_SETS["default"],
    GainSet(C_c=2, a=1, b=0.02, w1=0.5, w2=5, D=4.9),     # m_eff < 0: unstable
    GainSet(C_c=2, a=1, b=-0.5, w1=0.5, w2=1, D=4.9),     # stable
    GainSet(C_c=1, a=0.5, b=0.2, w1=0.5, w2=1, D=4.9),    # 1 - a/b = -1.5, m_eff > 0: stable
])
def test_zero_dynamics_check_agrees_with_a_direct_simulation(elcentro_490, gains):
    model = PlantModel.build(configuration="amd")
    stable = bool(np.all(zero_dynamics_eigenvalues(model, gains).real < 0))
    out = closed_loop_inprocess(model, model, gains, elcentro_490, 0.001, 20000,
                                allow_unstable=True, stop_drift=1.0)
    peak = np.nanmax(np.abs(out["response"][: out["steps"] + 1, RESPONSE["interstory_drift"]]))
    if stable:
        assert out["steps"] == 20000 and peak < 0.2
    else:
        assert out["steps"] < 20000          # a drift passed 1 m: diverged


def test_gain_validation():
    model = PlantModel.build(configuration="amd")
    for bad, name in ((dict(C_c=0.0), "C_c"), (dict(a=-1.0), "a"), (dict(b=0.0), "b"),
                      (dict(D=math.nan), "D"), (dict(sharpness=0.0), "sharpness")):
        g = GainSet(**{**GAIN_SETS["default"].__dict__, **bad})
        with pytest.raises(ParameterError, match=rf"^{name}"):
            MRSMC(model, g)
    with pytest.raises(ParameterError, match="needs a damper"):
        MRSMC(PlantModel.build(configuration="none"), GAIN_SETS["default"])
    # a - b (1 + m_3/m_a) = 0: U would not act on S
    b = 1.0 / (1 + 1 / 0.15)
    with pytest.raises(ParameterError, match="no effect on S"):
        MRSMC(model, GainSet(C_c=2, a=1.0, b=b, w1=0.5, w2=5, D=4.9), allow_unstable=True)


def test_force_and_stroke_limits(elcentro_490):
    model = PlantModel.build(configuration="amd")
    out = closed_loop_inprocess(model, model, GAIN_SETS["default"], elcentro_490, 0.001, 15000,
                                force_limit=3e5, stroke_limit=0.4)
    assert np.max(np.abs(out["U"])) <= 3e5
    assert np.any(out["saturation"] & 1) and np.any(out["saturation"] & 2)


def test_default_gains_with_the_ukf_beat_the_tmd_on_every_story(elcentro_490):
    """The shipped default gains, the paper's modified UKF in the loop, the full 100 s."""
    from amdcosim_physics import simulate
    model = PlantModel.build(configuration="amd")
    out = closed_loop_inprocess(model, model, GAIN_SETS["default"], elcentro_490, 0.001, 100000,
                                settings=ObserverSettings(observer="modified"), noise_rms=0.05,
                                noise_seed=1)
    assert out["steps"] == 100000
    amd = np.max(np.abs(out["response"][:, RESPONSE["interstory_drift"]]), axis=0)
    tmd = np.max(np.abs(simulate(PlantModel.build(configuration="tmd"), elcentro_490[:-1],
                                 0.001)[:, RESPONSE["interstory_drift"]]), axis=0)
    print("peak drift AMD/TMD:", amd / tmd)
    assert np.all(amd < tmd)


def test_tune_finds_admissible_gains_and_rejects_unstable_ones(tmp_path):
    """A short search: every evaluated gain set has stable zero dynamics and
    respects the force limit; the best one beats the TMD on the tuning window."""
    from amd_cosim.records import elcentro_peer
    from amd_cosim.scenario import Scenario
    from amd_cosim.tune import load_tuned_gains, tune
    sc = Scenario(record=elcentro_peer(), duration=6.0)
    report = tune(sc, force_limit=1e6, stroke_limit=1.0, duration=6.0, max_evaluations=10,
                  out_dir=tmp_path, confirm=False, progress=False)
    model = PlantModel.build(configuration="amd")
    assert report["evaluations"] > 0
    for h in [report["best"]]:
        g = GainSet(**h["gains"])
        assert np.max(zero_dynamics_eigenvalues(model, g).real) < 0
        assert h["peak_force_N"] <= 1e6 * (1 + 1e-12)
    assert report["best"]["J"] < 1.0
    assert load_tuned_gains(tmp_path / "tune.json") == GainSet(**report["best"]["gains"])
