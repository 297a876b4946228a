"""`amd-cosim tune`: search a, b, C_c, w1, w2 of the MRSMC, standing in for the
paper's "optimal parameter module in Simulink".

The search runs on the fast in-process cores with the true states (the
oracle: tuning the controller, not the estimator) over the strong-motion part
of the record, with the actuator force and stroke limits given, and rejects
gains whose zero dynamics are unstable. The best gains are then confirmed
through the FMUs, with the UKF in the loop, over the whole run.
"""
from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from amdcosim_physics import (RESPONSE, GainSet, ParameterError, PlantModel,
                              control_authority, simulate, zero_dynamics_eigenvalues)

from .inprocess import closed_loop_inprocess
from .scenario import Scenario, run_scenario


def _criteria(drift: np.ndarray, ref_peak: np.ndarray, ref_l2: np.ndarray) -> tuple[float, dict]:
    peak = np.max(np.abs(drift), axis=0)
    l2 = np.sqrt(np.sum(drift ** 2, axis=0))
    return float(np.mean(0.5 * (peak / ref_peak + l2 / ref_l2))), {
        "peak_amd_over_tmd": (peak / ref_peak).tolist(), "l2_amd_over_tmd": (l2 / ref_l2).tolist()}


def tune(scenario: Scenario, force_limit: float, stroke_limit: float, duration: float,
         max_evaluations: int, out_dir: Path, confirm: bool = True, fmu_dir=None,
         progress: bool = True) -> dict:
    if not (force_limit > 0 and stroke_limit > 0):
        raise ParameterError("--force-limit and --stroke-limit must be positive (N, m)")
    if not (0 < duration <= scenario.duration):
        raise ParameterError(f"--tune-duration {duration!r}: must lie in (0, --duration]")
    step = scenario.step
    n = int(round(duration / step))
    a_g = scenario.ground_acceleration()
    model = PlantModel.build(configuration="amd")
    tmd = simulate(PlantModel.build(configuration="tmd"), a_g[:n], step)
    drift_tmd = tmd[:, RESPONSE["interstory_drift"]]
    ref_peak = np.max(np.abs(drift_tmd), axis=0)
    ref_l2 = np.sqrt(np.sum(drift_tmd ** 2, axis=0))
    start = scenario.gain_values
    history = []

    def gains_of(theta) -> GainSet:
        return GainSet(C_c=math.exp(theta[2]), a=math.exp(theta[0]), b=theta[1], w1=theta[3],
                       w2=theta[4], D=start.D, sharpness=start.sharpness)

    def objective(theta) -> float:
        g = gains_of(theta)
        if g.b == 0 or abs(control_authority(model, g)) < 1e-6:
            return 100.0
        ev = np.max(zero_dynamics_eigenvalues(model, g).real)
        if ev >= 0:
            return 10.0 + float(ev)                   # unstable zero dynamics: rejected
        out = closed_loop_inprocess(model, model, g, a_g, step, n, force_limit=force_limit,
                                    stroke_limit=stroke_limit, stop_drift=1.0)
        if out["steps"] < n:
            return 50.0                               # diverged
        r = out["response"]
        J, parts = _criteria(r[:, RESPONSE["interstory_drift"]], ref_peak, ref_l2)
        stroke = float(np.max(np.abs(r[:, 3])))
        J += 10.0 * max(0.0, stroke / stroke_limit - 1.0)   # the stroke guard is soft
        history.append({"gains": g.__dict__, "J": J, "peak_stroke_m": stroke,
                        "peak_force_N": float(np.max(np.abs(out["U"]))), **parts})
        if progress:
            print(f"\r  tune: {len(history):3d} runs, best J = {min(h['J'] for h in history):.4f}",
                  end="", file=sys.stderr, flush=True)
        return J

    theta0 = np.array([math.log(start.a), start.b, math.log(start.C_c), start.w1, start.w2])
    t0 = time.perf_counter()
    res = minimize(objective, theta0, method="Nelder-Mead",
                   options={"maxfev": max_evaluations, "xatol": 1e-3, "fatol": 1e-4,
                            "initial_simplex": theta0 + np.vstack([np.zeros(5),
                                                                  np.diag([0.5, 0.3, 0.5, 0.3, 2.0])])})
    if progress:
        print(file=sys.stderr)
    best = min(history, key=lambda h: h["J"]) if history else None
    report = {"limits": {"force_limit_N": force_limit, "stroke_limit_m": stroke_limit},
              "tune_duration_s": duration, "start_gains": start.__dict__,
              "evaluations": len(history), "search_wall_s": time.perf_counter() - t0,
              "objective": "mean over stories of (peak/peak_TMD + L2/L2_TMD)/2, true states, "
                           f"first {duration:g} s; + 10 x stroke overshoot beyond the limit",
              "best": best, "scipy_message": str(res.message)}
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "tune.json").write_text(json.dumps(report, indent=2))
    if confirm and best is not None:
        sc = Scenario(record=scenario.record, pga=scenario.pga, duration=scenario.duration,
                      step=scenario.step, sets=scenario.sets, gains="tuned",
                      observer=scenario.observer, noise_rms=scenario.noise_rms,
                      custom_gains=GainSet(**best["gains"]), force_limit=force_limit,
                      stroke_limit=stroke_limit)
        kw = {} if fmu_dir is None else {"fmu_dir": fmu_dir}
        m = run_scenario(sc, ["none", "tmd", "amd", "amd-oracle"], out_dir / "confirm",
                         progress=progress, **kw)
        report["confirmation"] = {"table3": m.get("table3"), "table3_oracle": m.get("table3_oracle"),
                                  "amd": m["runs"]["amd"], "folder": "confirm"}
        (out_dir / "tune.json").write_text(json.dumps(report, indent=2))
    return report


def load_tuned_gains(path: Path) -> GainSet:
    try:
        data = json.loads(Path(path).read_text())
        return GainSet(**data["best"]["gains"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ParameterError(f"--gains {path}: not a tune.json with best.gains ({exc})") from None
