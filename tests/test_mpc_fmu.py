"""The MPC controller FMU: equal to its core in the loop, its state restored bit for bit, its
solve outputs and warnings, its refusals, the contract's wiring and the fuzz."""
import dataclasses
import math

import numpy as np
import pytest

from amd_cosim.controllers import CONTROLLERS, resolve
from amd_cosim.controllers.setup import ControllerChoice
from amd_cosim.cosim.fmi_host import Component, FmiCallError
from amd_cosim.cosim.inprocess import measured_loop_inprocess
from amd_cosim.evaluation.scenario import Scenario, run_strategy
from amd_cosim.records.library import elcentro_peer
from amdcosim_physics import RESPONSE, MPCController, MPCWeights, PlantModel
from test_fuzz import _check, fuzz

MEASUREMENTS = ["measured_acceleration_1", "measured_acceleration_2", "measured_acceleration_3",
                "measured_damper_acceleration"]


def fmus_of(fmu_dir):
    return {k: fmu_dir / f"{k}.fmu" for k in ("plant", "estimator", "controller", "lqg", "mpc",
                                               "ground_motion")}


def test_the_mpc_loop_through_fmus_equals_the_loop_on_the_cores(fmu_dir, elcentro_490):
    """Plant and MPC FMUs under the master = plant and MPC cores in-process, bit for bit, with
    the noisy accelerometers and both limits acting (0.3 MN, 5 cm: the QP's bounds bind)."""
    n = 3000
    # the UKF beside it does not model the end-stops a 5 cm budget makes the damper touch
    # (its health alarm, as in the LQG's test): the safe mode acts on its own checks here
    sc = Scenario(record=elcentro_peer(), duration=n * 0.001, controller=ControllerChoice("mpc"),
                  force_limit=3e5, stroke_limit=0.05, sets={"controller": {"use_health": "false"}})
    a_g = elcentro_490[: n + 1]
    fmus = fmus_of(fmu_dir)
    res = run_strategy(fmus, sc, "amd", a_g, {"k_3": 6.165e7, "alpha": 0.5}, progress=False,
                       wiring=resolve("mpc", fmus))
    assert "estimator" in res.data and np.all(res["controller.safe_mode"] == 0)
    model = PlantModel.build(configuration="amd")
    plant = model._replace(damper=dataclasses.replace(model.damper, stroke_max=0.05))
    ctrl = MPCController(model, MPCWeights(noise_rms=0.05), 0.001, 3e5, 0.05)
    core = measured_loop_inprocess(plant, ctrl, a_g, 0.001, n, noise_rms=0.05)
    np.testing.assert_array_equal(res["controller.U"], core["U"])
    for i in (1, 2, 3):
        np.testing.assert_array_equal(res[f"plant.interstory_drift_{i}"],
                                      core["response"][:, RESPONSE["interstory_drift"].start + i - 1])
    assert np.max(np.abs(core["U"])) == 3e5                       # the force bound binds
    status = res["controller.solve_status"]
    solving = np.zeros(len(status), bool)
    solving[1::10] = True                                          # solved each period, held between
    assert np.all(status[~solving] == 0) and np.all(status[solving] != 0)
    # at 5 cm the stroke bound is active over most of the horizon (50 constraints): a solve
    # may reach the iteration limit, counted as the core counts it
    assert np.sum(status[solving] < 0) == ctrl.failed_solves <= 3
    assert np.mean(status[solving] == 1) > 0.95
    assert np.max(res["controller.solve_iterations"]) >= 1
    assert np.max(res["controller.stroke_slack"]) >= 0.0


def go(c, rows, t0):
    out = []
    for k, row in enumerate(rows):
        c.set_reals(MEASUREMENTS, row)
        c.do_step((t0 + k) * 0.001, 0.001)
        out.append(c.get(["U", "solve_status", "solve_iterations"]))
    return np.array(out)


def test_the_fmu_keeps_its_state_bit_for_bit(fmu_dir):
    """fmi2GetFMUstate / SetFMUstate and the serialised state: the warm start (working set,
    plan) is part of the state; the commands after a restore equal those before."""
    c = Component(fmu_dir / "mpc.fmu", "mpc")
    c.set_start_values({"force_limit": 1e6, "stroke_limit": 0.1, "actuator_force_limit": 1e6,
                        "use_health": False, "supervise": False})
    c.initialize(0.0)
    rng = np.random.default_rng(0)
    y = rng.standard_normal((400, 4)) * 2.0
    go(c, y[:200], 0)
    state = c.get_state()
    data = c.serialize_state(state)
    first = go(c, y[200:], 200)
    assert np.any(first[:, 1] == 1) and np.any(first[:, 0] != 0)
    c.set_state(state)
    np.testing.assert_array_equal(go(c, y[200:], 200), first)
    c.set_state(c.deserialize_state(data))
    np.testing.assert_array_equal(go(c, y[200:], 200), first)


def test_the_fmu_reports_its_rate_and_design(fmu_dir):
    c = Component(fmu_dir / "mpc.fmu", "mpc_design")
    c.set_start_values({"control_period": 0.005, "horizon": 80, "block": 2})
    c.initialize(0.0)
    rate, reg, est = c.get(["control_rate", "regulator_spectral_radius",
                            "estimator_spectral_radius"])
    ctrl = MPCController(PlantModel.build(configuration="amd"),
                         MPCWeights(control_period=0.005, horizon=80, block=2), 0.001)
    d = ctrl.mpc
    assert rate == pytest.approx(200.0)
    assert reg == pytest.approx(np.max(np.abs(np.linalg.eigvals(d.A_s - np.outer(d.B_s, d.K)))),
                                rel=1e-12) and reg < 1
    assert est == pytest.approx(np.max(np.abs(ctrl.design.estimator_poles)), rel=1e-12)
    out = go(c, np.zeros((10, 4)), 0)
    assert list(out[:, 1]) == [1, 0, 0, 0, 0, 1, 0, 0, 0, 0]     # a solve every 5 steps


def test_a_failed_solve_is_a_warning_and_the_shifted_plan(fmu_dir):
    """An iteration limit of 1 with a damper far out: the solve fails, the step ends with
    fmi2Warning and a log line naming the status, U stays finite within the limit."""
    c = Component(fmu_dir / "mpc.fmu", "mpc_fail")
    c.set_start_values({"force_limit": 1e6, "stroke_limit": 0.05, "max_iterations": 1,
                        "supervise": False})
    c.initialize(0.0)
    rng = np.random.default_rng(1)
    statuses, warned = [], False
    for k in range(300):
        c.set_reals(MEASUREMENTS, rng.standard_normal(4) * 3.0)
        warned |= c.do_step(k * 0.001, 0.001) == 1
        U, failed = c.get(["U", "failed_solves"])
        assert math.isfinite(U) and abs(U) <= 1e6
    assert failed > 0 and warned
    text = "\n".join(c.log)
    assert "the QP failed (DAQP status" in text and "the previous plan, shifted" in text


def test_the_fmu_refuses_a_step_it_was_not_designed_for_and_bad_parameters(fmu_dir):
    c = Component(fmu_dir / "mpc.fmu", "mpc_step")
    c.initialize(0.0)
    with pytest.raises(FmiCallError, match="design_step"):
        c.do_step(0.0, 0.002)
    for name, value in (("horizon", 0), ("block", 7), ("control_period", 0.0015),
                        ("slack_weight", -1.0)):
        bad = Component(fmu_dir / "mpc.fmu", f"mpc_bad_{name}")
        bad.set_start_values({name: value})
        with pytest.raises(FmiCallError, match=name):
            bad.initialize(0.0)
            bad.do_step(0.0, 0.001)


def test_the_registry_entry_wires_the_mpc_as_the_lqg(fmu_dir):
    """The contract: the MPC takes the four accelerometers, the load cell, the estimator's
    health alarm and its failed-sensor flags (so the estimator joins), every port with a
    unit; its gain set is its core's defaults but the noise, which the scenario sets."""
    spec = CONTROLLERS["mpc"]
    wiring = resolve("mpc", fmus_of(fmu_dir))
    assert wiring.needs_estimator == spec.estimator
    assert set(wiring.sources) == set(MEASUREMENTS) | {"actuator_force", "health_alarm"} | {
        f"sensor_failed_{i}" for i in (1, 2, 3, 4)}
    defaults = dataclasses.asdict(MPCWeights())
    defaults.pop("noise_rms")
    assert spec.gain_sets["default"] == defaults
    assert spec.noise_parameter == "noise_rms" and spec.step_parameter == "design_step"


def test_fuzz_mpc(fmu_dir):
    _check(fuzz(fmu_dir, "mpc", seed=26, cases=60), 60)
