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
