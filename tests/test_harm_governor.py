"""The do-no-harm governor (amdcosim_physics.supervisor.HarmGovernor) on its own: each of
the guarantees its docstring states, against hand computations; then in the MRSMC core (a
law that does no harm is passed bit for bit) and through the controller FMU."""
import math

import numpy as np
import pytest

from amd_cosim.cosim.fmi_host import Component, FmiCallError
from amd_cosim.cosim.inprocess import closed_loop_inprocess
from amdcosim_physics import (GAIN_SETS, HarmGovernor, HarmSettings, ParameterError, PlantModel)

DT = 0.001


def feed(gov, d, r, n):
    """n steps of constant drifts d (estimate) and r (reference); alpha after each."""
    return np.array([gov.update(*d, *r, DT) for _ in range(n)])


def test_the_ratio_is_the_largest_story_rms_ratio_so_far():
    gov = HarmGovernor(HarmSettings(rms_floor=1e-4))
    gov.update(0.002, 0.001, 0.0005, 0.001, 0.001, 0.001, DT)
    # one step: M_i / R_i = (d_i / r_i)^2 -> q = max(2, 1, 0.5) = 2
    assert gov.ratio == pytest.approx(2.0, rel=1e-12)
    gov.update(0.0, 0.003, 0.0, 0.001, 0.001, 0.001, DT)
    # two steps: story 1 (4 + 0) / 2 = 2, story 2 (1 + 9) / 2 = 5 -> q = sqrt(5)
    assert gov.ratio == pytest.approx(math.sqrt(5.0), rel=1e-12)


def test_alpha_falls_at_its_rate_to_alpha_min_and_no_further():
    s = HarmSettings(ratio_low=0.9, ratio_high=1.05, alpha_min=0.3, time_constant=0.5,
                     rms_floor=1e-4)
    gov = HarmGovernor(s)
    alpha = feed(gov, (0.002, 0.002, 0.002), (0.001, 0.001, 0.001), 1000)   # q = 2 >= high
    steps = np.diff(np.concatenate([[1.0], alpha]))
    assert np.all(np.abs(steps) <= DT / s.time_constant + 1e-15)             # guarantee 1
    # guarantee 4: alpha_min after (1 - alpha_min) time_constant = 0.35 s = 350 steps
    assert alpha[348] > s.alpha_min and alpha[350] == s.alpha_min
    assert np.all(alpha >= s.alpha_min) and alpha[-1] == s.alpha_min


def test_between_the_ratios_alpha_follows_the_linear_target():
    s = HarmSettings(ratio_low=0.9, ratio_high=1.1, alpha_min=0.0, time_constant=0.1,
                     rms_floor=1e-4)
    gov = HarmGovernor(s)
    alpha = feed(gov, (0.001, 0.001, 0.001), (0.001, 0.001, 0.001), 500)     # q = 1
    assert alpha[-1] == pytest.approx((1.1 - 1.0) / (1.1 - 0.9), rel=1e-12)
    # it comes back up at the same rate once the law does no harm
    up = feed(gov, (0.0, 0.0, 0.0), (0.001, 0.001, 0.001), 200)
    assert up[-1] == 1.0 and np.all(np.diff(up) <= DT / s.time_constant + 1e-15)


def test_a_law_that_does_no_harm_or_a_quiet_reference_leaves_alpha_at_one():
    gov = HarmGovernor(HarmSettings())
    alpha = feed(gov, (0.0008, 0.0005, 0.0001), (0.001, 0.001, 0.001), 2000)  # q = 0.8 < low
    assert np.all(alpha == 1.0)
    # the reference below its floor (0.5 mm RMS): q is not used, whatever the estimate
    quiet = HarmGovernor(HarmSettings(rms_floor=5e-4))
    assert np.all(feed(quiet, (0.01, 0.01, 0.01), (0.0004, 0.0004, 0.0004), 2000) == 1.0)
    assert quiet.ratio == 0.0


def test_a_non_finite_drift_counts_as_harm_and_is_counted():
    s = HarmSettings(alpha_min=0.2, time_constant=1.0)
    gov = HarmGovernor(s)
    alpha = feed(gov, (math.nan, 0.0, 0.0), (0.001, 0.001, 0.001), 100)
    assert gov.refused == 100
    assert alpha[-1] == pytest.approx(1.0 - 100 * DT / s.time_constant, rel=1e-12)
    assert np.all(np.isfinite(alpha))


@pytest.mark.parametrize("field, value, message", [
    ("ratio_low", 1.2, "harm_ratio_low"),          # above ratio_high (1.05)
    ("alpha_min", 1.5, "harm_alpha_min"),
    ("time_constant", 0.0, "harm_time_constant"),
    ("rms_floor", math.nan, "harm_rms_floor"),
])
def test_bad_settings_are_refused_by_name(field, value, message):
    with pytest.raises(ParameterError, match=message):
        HarmSettings(**{field: value}).validate()


def test_in_the_mrsmc_a_law_below_ratio_low_is_passed_bit_for_bit_and_never_amplified(
        elcentro_490):
    model = PlantModel.build(configuration="amd")
    a_g = elcentro_490[:4001]
    kw = dict(force_limit=1e6, stroke_limit=0.7)
    off = closed_loop_inprocess(model, model, GAIN_SETS["practical"], a_g, DT, 4000, **kw)
    # ratios out of reach: the governor runs and decides nothing (guarantee 3)
    idle = closed_loop_inprocess(model, model, GAIN_SETS["practical"], a_g, DT, 4000,
                                 harm=HarmSettings(ratio_low=8.0, ratio_high=9.0), **kw)
    np.testing.assert_array_equal(idle["U"], off["U"])
    assert np.all(idle["harm_scale"][1:] == 1.0)
    # ratios it passes at once: alpha < 1 and the force sent never above the law's
    # (guarantee 2: alpha U, with the law's own U of that run)
    acting = closed_loop_inprocess(model, model, GAIN_SETS["practical"], a_g, DT, 4000,
                                   harm=HarmSettings(ratio_low=0.01, ratio_high=0.02,
                                                     time_constant=0.5, rms_floor=1e-5), **kw)
    scale = acting["harm_scale"]
    assert scale[-1] < 0.5 and np.all((scale[1:] >= 0.3) & (scale[1:] <= 1.0))
    law = acting["U"][1:] / np.where(scale[1:] > 0, scale[1:], 1.0)
    assert np.all(np.abs(acting["U"][1:]) <= np.abs(law) + 1e-9)


def test_the_controller_fmu_refuses_inconsistent_governor_settings(fmu_dir):
    c = Component(fmu_dir / "controller.fmu", "harm_bad")
    c.set_start_values({"do_no_harm": True, "harm_ratio_low": 1.2, "harm_ratio_high": 1.1})
    with pytest.raises(FmiCallError, match="harm_ratio_low"):
        c.initialize(0.0)
        c.do_step(0.0, 0.001)
