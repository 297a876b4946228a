"""The co-simulation loops run in-process on the cores, without FMI.

Same order and timing as the fmpy master (Gauss-Seidel, plant first): used
to prove that the FMUs add nothing but transport, and to measure what FMI
costs.
"""
from __future__ import annotations

import time

import numpy as np

from amdcosim_physics import RESPONSE, BoucWenUKF, ObserverSettings, PlantModel, PlantSimulator


def identify_inprocess(plant: PlantModel, estimator_model: PlantModel, settings: ObserverSettings,
                       a_g: np.ndarray, step: float, n_steps: int, noise_rms: float = 0.0,
                       noise_seed: int = 0, U: np.ndarray | None = None) -> dict:
    """Plant then estimator per step; returns states, estimates and step times."""
    sim = PlantSimulator(plant, noise_rms=noise_rms, noise_seed=noise_seed)
    ukf = BoucWenUKF(estimator_model, settings)
    meas_sl = RESPONSE["measured_acceleration"]
    truth = np.empty((n_steps + 1, 11))
    est = np.empty((n_steps + 1, ukf.n))
    truth[0] = sim.x
    est[0] = ukf.x
    times = np.empty(n_steps)
    clock = time.perf_counter
    for k in range(n_steps):
        u = 0.0 if U is None else U[k]
        sim.step(a_g[k], u, step)
        meas = sim.response[meas_sl]
        t0 = clock()
        ukf.step(meas, a_g[k], u, step)
        times[k] = clock() - t0
        truth[k + 1] = sim.x
        est[k + 1] = ukf.x
    return {"truth": truth, "estimate": est, "ukf": ukf, "step_time_s": times}


def closed_loop_inprocess(plant: PlantModel, controller_model: PlantModel, gains, a_g: np.ndarray,
                          step: float, n_steps: int, settings: ObserverSettings | None = None,
                          estimator_model: PlantModel | None = None, noise_rms: float = 0.0,
                          noise_seed: int = 0, force_limit: float = np.inf,
                          stroke_limit: float = np.inf, allow_unstable: bool = False,
                          stop_drift: float = np.inf, actuator=None) -> dict:
    """Plant, estimator (or the true states: ``settings=None``, the oracle), controller.

    U computed at step k acts on the plant over step k+1 (as in the fmpy master).
    Stops early when an interstory drift exceeds ``stop_drift`` (m). ``actuator``: the
    plant's :class:`Actuator` (delay, lag, force limit; default ideal).
    """
    from amdcosim_physics import MRSMC
    sim = PlantSimulator(plant, noise_rms=noise_rms, noise_seed=noise_seed, actuator=actuator)
    ctrl = MRSMC(controller_model, gains, force_limit, stroke_limit, allow_unstable)
    ukf = None if settings is None else BoucWenUKF(estimator_model or controller_model, settings)
    truth_p = plant.structure
    alpha_true, k3_true = float(truth_p.alpha[2]), float(truth_p.k[2])
    meas_sl = RESPONSE["measured_acceleration"]
    drift_sl = RESPONSE["interstory_drift"]
    out = {"response": np.full((n_steps + 1, len(sim.response)), np.nan),
           "U": np.zeros(n_steps + 1), "S": np.zeros(n_steps + 1),
           "x_m": np.zeros((n_steps + 1, 2)), "saturation": np.zeros(n_steps + 1, dtype=int)}
    out["response"][0] = sim.response
    U = 0.0
    steps = n_steps
    t0 = time.perf_counter()
    for k in range(n_steps):
        sim.step(a_g[k], U, step)
        if ukf is None:
            x_est, alpha, k3 = sim.x, alpha_true, k3_true
        else:
            ukf.step(sim.response[meas_sl], a_g[k], sim.U, step)   # the applied force
            p = ukf.parameters()
            x_est, alpha, k3 = ukf.x[:11], p["alpha"], p["k_3"]
        U = ctrl.step(x_est, alpha, k3, a_g[k], step)
        r = sim.response
        out["response"][k + 1] = r
        out["U"][k + 1] = U
        out["S"][k + 1] = ctrl.sliding_surface
        out["x_m"][k + 1] = ctrl.ref[2], ctrl.ref[3]
        out["saturation"][k + 1] = ctrl.saturation
        if not np.all(np.abs(r[drift_sl]) < stop_drift):
            steps = k + 1
            break
    out["wall_s"] = time.perf_counter() - t0
    out["steps"] = steps
    out["controller"] = ctrl
    return out


def measured_loop_inprocess(plant: PlantModel, controller, a_g: np.ndarray, step: float,
                            n_steps: int, noise_rms: float = 0.0, noise_seed: int = 0,
                            stop_drift: float = np.inf) -> dict:
    """Plant, then a controller fed the four measured accelerations only (no estimator).

    ``controller.step(y)`` takes the measured absolute accelerations at t_k+1 and
    returns U for the next step (the LQG core; same order and timing as the fmpy
    master). Stops early when an interstory drift exceeds ``stop_drift`` (m).
    """
    sim = PlantSimulator(plant, noise_rms=noise_rms, noise_seed=noise_seed)
    meas_sl = RESPONSE["measured_acceleration"]
    drift_sl = RESPONSE["interstory_drift"]
    out = {"response": np.full((n_steps + 1, len(sim.response)), np.nan),
           "U": np.zeros(n_steps + 1), "saturation": np.zeros(n_steps + 1, dtype=int)}
    out["response"][0] = sim.response
    U = 0.0
    steps = n_steps
    t0 = time.perf_counter()
    for k in range(n_steps):
        sim.step(a_g[k], U, step)
        r = sim.response
        U = controller.step(r[meas_sl])
        out["response"][k + 1] = r
        out["U"][k + 1] = U
        out["saturation"][k + 1] = controller.saturation
        if not np.all(np.abs(r[drift_sl]) < stop_drift):
            steps = k + 1
            break
    out["wall_s"] = time.perf_counter() - t0
    out["steps"] = steps
    out["controller"] = controller
    return out
