"""The in-process loop does the FMU loop's work (issue 12, item 4): with the estimator's
health monitor and the controller's supervisor it equals the three-FMU loop bit for bit,
also when the health alarm or the supervisor's stroke alarm sends the loop to its safe
mode (so the safe-mode paths are compared, not only the quiet one)."""
import numpy as np
import pytest

from amd_cosim.cosim.inprocess import closed_loop_inprocess, fmu_loop_equivalents
from amd_cosim.records.library import elcentro_peer
from amd_cosim.controllers.setup import EstimatorOptions
from amd_cosim.evaluation.scenario import Scenario, run_strategy, start_values
from amdcosim_physics import GAIN_SETS, RESPONSE, ObserverSettings, PlantModel

N = 2500


@pytest.mark.parametrize("sets", [
    {},
    {"controller": {"stroke_alarm": "0.004", "hold_time": "0.01", "ramp_time": "0.2"}},
    {"estimator": {"health_nis_inflation": "1", "health_false_alarm_probability": "0.4",
                   "health_window": "20", "isolation": "false"}},
    # with the isolation bank the NIS bit gives way to its unexplained-inconsistency level
    {"estimator": {"isolation_alarm_level": "0.9", "isolation_detect_level": "0.5"}},
    # the do-no-harm governor, with ratios the run passes so that it acts within 2.5 s
    {"controller": {"do_no_harm": "true", "harm_ratio_low": "0.01", "harm_ratio_high": "0.02",
                    "harm_time_constant": "0.5", "harm_rms_floor": "1e-5"}},
], ids=["quiet", "stroke-alarm", "health-alarm", "unexplained-alarm", "do-no-harm"])
def test_inprocess_loop_with_monitor_and_supervisor_equals_the_fmu_loop(fmus, elcentro_490,
                                                                         sets):
    sc = Scenario(record=elcentro_peer(), duration=N * 0.001, sets=sets,
                  estimator=EstimatorOptions(noise_rms=0.05))
    a_g = elcentro_490[: N + 1]
    res = run_strategy(fmus, sc, "amd", a_g, {"k_3": 6.165e7, "alpha": 0.5}, progress=False,
                       record_extra={"controller": ["safe_mode", "harm_scale"]})
    model = PlantModel.build(configuration="amd")
    values = start_values(sc, "amd", False)
    kw = fmu_loop_equivalents(fmus["controller"], fmus["estimator"], values["controller"],
                              values["estimator"], model)
    core = closed_loop_inprocess(model, model, GAIN_SETS["default"], a_g, 0.001, N,
                                 settings=ObserverSettings(observer="modified"), noise_rms=0.05,
                                 **kw)
    np.testing.assert_array_equal(res["controller.U"], core["U"])
    np.testing.assert_array_equal(res["controller.safe_mode"], core["safe_mode"])
    for i in (1, 2, 3):
        np.testing.assert_array_equal(res[f"plant.interstory_drift_{i}"],
                                      core["response"][:, RESPONSE["interstory_drift"].start + i - 1])
    switched = bool(np.any(core["safe_mode"] > 0))
    harm = "do_no_harm" in sets.get("controller", {})
    assert switched == (bool(sets) and not harm), "the alarm variants must reach the safe mode"
    if harm:
        np.testing.assert_array_equal(res["controller.harm_scale"][1:], core["harm_scale"][1:])
        assert core["harm_scale"][-1] < 0.5
    else:
        assert np.all(res["controller.harm_scale"] == 1.0)
    if "estimator" in sets:
        assert core["health_alarm"].any() and core["supervisor"].reason & 1   # estimator bit
