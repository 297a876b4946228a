"""The co-simulation loops run in-process on the cores, without FMI.

Same order and timing as the fmpy master (Gauss-Seidel, plant first): used
to prove that the FMUs add nothing but transport, and to measure what FMI
costs. What the loops do and do not do of the FMUs' work (the health monitor,
the supervisor, the input guards): :func:`closed_loop_inprocess` and
docs/interoperability.md.
"""
from __future__ import annotations

import math
import time

import numpy as np

from amdcosim_physics import (HEALTH_COVARIANCE_REPAIRED, HEALTH_MEASUREMENT_REFUSED,
                              PARAMETER_NAMES, RESPONSE, BoucWenUKF, HarmSettings, HealthMonitor,
                              HealthSettings,
                              IsolationSettings, ObserverSettings, PlantModel, PlantSimulator,
                              SafetySupervisor, SensorIsolation, SupervisorSettings)
from amdcosim_physics.isolation import health_bits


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


def _plant_loop(sim: PlantSimulator, a_g: np.ndarray, step: float, n_steps: int,
                stop_drift: float, control, fields: dict) -> dict:
    """The loop both closed loops share: the plant steps with U, then ``control(k, r,
    out)`` returns the next U from the plant's response r at t_k+1 (and records its own
    ``fields``, name -> (shape, dtype), into row k + 1 of ``out``). U computed at step k
    acts on the plant over step k + 1 (as in the fmpy master). Stops early when an
    interstory drift exceeds ``stop_drift`` (m)."""
    drift_sl = RESPONSE["interstory_drift"]
    out = {"response": np.full((n_steps + 1, len(sim.response)), np.nan),
           "U": np.zeros(n_steps + 1)}
    for name, (shape, dtype) in fields.items():
        out[name] = np.zeros((n_steps + 1, *shape), dtype=dtype)
    out["response"][0] = sim.response
    response, U_rec = out["response"], out["U"]
    U = 0.0
    steps = n_steps
    t0 = time.perf_counter()
    for k in range(n_steps):
        sim.step(a_g[k], U, step)
        r = sim.response
        U = control(k, r, out)
        response[k + 1] = r
        U_rec[k + 1] = U
        if not np.all(np.abs(r[drift_sl]) < stop_drift):
            steps = k + 1
            break
    out["wall_s"] = time.perf_counter() - t0
    out["steps"] = steps
    return out


def supervisor_settings(values: dict, model: PlantModel) -> SupervisorSettings:
    """The controller FMU's safe-mode supervisor for its parameter values ``values``
    (ramp_time, hold_time, safe_damping_ratio, force_limit, force_alarm, stroke_alarm,
    surface_alarm; 0: off or unlimited), as its initialisation builds it."""
    limit = lambda v: math.inf if float(v) == 0 else float(v)
    d = model.damper
    return SupervisorSettings(
        ramp_time=float(values["ramp_time"]), hold_time=float(values["hold_time"]),
        safe_damping=2.0 * float(values["safe_damping_ratio"]) * math.sqrt(d.k_a * d.m_a),
        force_limit=limit(values["force_limit"]), force_alarm=limit(values["force_alarm"]),
        stroke_alarm=limit(values["stroke_alarm"]), surface_alarm=limit(values["surface_alarm"]))


def closed_loop_inprocess(plant: PlantModel, controller_model: PlantModel, gains, a_g: np.ndarray,
                          step: float, n_steps: int, settings: ObserverSettings | None = None,
                          estimator_model: PlantModel | None = None, noise_rms: float = 0.0,
                          noise_seed: int = 0, force_limit: float = np.inf,
                          stroke_limit: float = np.inf, allow_unstable: bool = False,
                          stop_drift: float = np.inf, actuator=None,
                          health: HealthSettings | None = None,
                          supervisor: SupervisorSettings | None = None,
                          use_health: bool = True,
                          isolation: IsolationSettings | None = None,
                          harm: HarmSettings | None = None) -> dict:
    """Plant, estimator (or the true states: ``settings=None``, the oracle), controller.

    U computed at step k acts on the plant over step k+1 (as in the fmpy master).
    Stops early when an interstory drift exceeds ``stop_drift`` (m). ``actuator``: the
    plant's :class:`Actuator` (delay, lag, force limit; default ideal).

    By default the loop is the physics alone. With ``health`` the estimator's health
    monitor runs each step on its outputs (as in the estimator FMU: ``out["health_alarm"]``),
    and with ``supervisor`` the controller's safe-mode supervisor acts on U (as in the
    controller FMU, on the health alarm too if ``use_health``): the work of the FMU loop
    but for the FMI transport and the input guards. With ``isolation`` the estimator's
    sensor-isolation bank wraps the filter and its alarm bits are the estimator FMU's
    (``amdcosim_physics.isolation.health_bits``). With ``harm`` the MRSMC's do-no-harm
    governor acts (``out["harm_scale"]``), as the controller FMU's ``do_no_harm``.
    """
    from amdcosim_physics import MRSMC
    sim = PlantSimulator(plant, noise_rms=noise_rms, noise_seed=noise_seed, actuator=actuator)
    ctrl = MRSMC(controller_model, gains, force_limit, stroke_limit, allow_unstable, harm=harm)
    ukf = None if settings is None else BoucWenUKF(estimator_model or controller_model, settings)
    bank = None if ukf is None or isolation is None else SensorIsolation(ukf, isolation)
    monitor = None
    if ukf is not None and health is not None:
        n = (estimator_model or controller_model).structure.n
        monitor = HealthMonitor(health, nominal=[ukf.nominal[p] for p in PARAMETER_NAMES],
                                n_exponent=n)
    sup = None if supervisor is None else SafetySupervisor(supervisor)
    truth_p = plant.structure
    alpha_true, k3_true = float(truth_p.alpha[2]), float(truth_p.k[2])
    meas_sl = RESPONSE["measured_acceleration"]
    est = np.zeros(40)             # the estimator FMU's output vector
    fields = {"S": ((), float), "x_m": ((2,), float), "saturation": ((), int)}
    if monitor is not None:
        fields["health_alarm"] = ((), int)
    if sup is not None:
        fields["safe_mode"] = ((), int)
    if harm is not None:
        fields["harm_scale"] = ((), float)

    def control(k, r, out):
        alarm = False
        if ukf is None:
            x_est, alpha, k3 = sim.x, alpha_true, k3_true
        else:
            dof = ukf.dof
            if bank is None:
                ukf.step(r[meas_sl], a_g[k], sim.U, step)   # the applied force
            else:
                bank.step(r[meas_sl], a_g[k], sim.U, step)
            if monitor is not None:
                health = ukf.health
                _, bits = ukf.outputs_and_health(
                    est, monitor, dof, bool(health & HEALTH_MEASUREMENT_REFUSED),
                    bool(health & HEALTH_COVARIANCE_REPAIRED))
                if bank is not None:
                    bits = health_bits(bits, bank)
                alarm = bits != 0
                out["health_alarm"][k + 1] = alarm
                x_est, alpha, k3 = est[:11], est[14], est[13]
            else:
                p = ukf.parameters()
                x_est, alpha, k3 = ukf.x[:11], p["alpha"], p["k_3"]
        U = ctrl.step(x_est, alpha, k3, a_g[k], step)
        if sup is not None:
            # t_k + h as the controller FMU computes it (the ramp then agrees to the bit)
            U = sup.apply(k * step + step, step, U, health_alarm=use_health and alarm,
                          stroke=x_est[3], surface=ctrl.sliding_surface,
                          force=ctrl.U_unlimited, stroke_rate=x_est[7])
            out["safe_mode"][k + 1] = sup.mode
        out["S"][k + 1] = ctrl.sliding_surface
        out["x_m"][k + 1] = ctrl.ref[2], ctrl.ref[3]
        out["saturation"][k + 1] = ctrl.saturation
        if harm is not None:
            out["harm_scale"][k + 1] = ctrl.harm.alpha
        return U

    out = _plant_loop(sim, a_g, step, n_steps, stop_drift, control, fields)
    out["controller"] = ctrl
    out["monitor"], out["supervisor"] = monitor, sup
    return out


def measured_loop_inprocess(plant: PlantModel, controller, a_g: np.ndarray, step: float,
                            n_steps: int, noise_rms: float = 0.0, noise_seed: int = 0,
                            stop_drift: float = np.inf, actuator=None) -> dict:
    """Plant, then a controller fed the four measured accelerations only (no estimator).

    ``controller.step(y)`` takes the measured absolute accelerations at t_k+1 and
    returns U for the next step (the LQG and MPC cores; same order and timing as the fmpy
    master). Stops early when an interstory drift exceeds ``stop_drift`` (m).
    ``actuator``: the plant's :class:`Actuator` (default ideal).
    """
    sim = PlantSimulator(plant, noise_rms=noise_rms, noise_seed=noise_seed, actuator=actuator)
    meas_sl = RESPONSE["measured_acceleration"]

    def control(k, r, out):
        U = controller.step(r[meas_sl])
        out["saturation"][k + 1] = controller.saturation
        return U

    out = _plant_loop(sim, a_g, step, n_steps, stop_drift, control,
                      {"saturation": ((), int)})
    out["controller"] = controller
    return out


def fmu_loop_equivalents(controller_fmu, estimator_fmu, values: dict, estimator_values: dict,
                         model: PlantModel) -> dict:
    """The keyword arguments that give :func:`closed_loop_inprocess` the FMU loop's health
    monitor and supervisor: each FMU's parameter defaults (its model description) with the
    run's ``values`` (controller) and ``estimator_values`` over them."""
    from fmpy import read_model_description

    def parameters(fmu, over):
        md = read_model_description(str(fmu))
        out = {v.name: v.start for v in md.modelVariables if v.causality == "parameter"}
        out.update({k: str(v) for k, v in over.items()})
        return out

    truth = lambda text: str(text).strip().lower() in ("true", "1")
    c = parameters(controller_fmu, values)
    e = parameters(estimator_fmu, estimator_values)
    health = HealthSettings(window_steps=int(e["health_window"]),
                            false_alarm_probability=float(e["health_false_alarm_probability"]),
                            nis_inflation=float(e["health_nis_inflation"]),
                            max_refused=int(e["health_max_refused"]))
    isolation = IsolationSettings(
        enabled=truth(e["isolation"]) and e["measurement_timing"] != "start",
        window_steps=int(e["health_window"]), detect_level=float(e["isolation_detect_level"]),
        isolation_ratio=float(e["isolation_ratio"]),
        hold_steps=int(e["isolation_hold_steps"]),
        alarm_level=float(e["isolation_alarm_level"]),
        max_missing_steps=int(e["health_max_refused"]) - 1)
    harm = None
    if truth(c.get("do_no_harm", "false")):
        harm = HarmSettings(**{f: float(c[f"harm_{f}"]) for f in (
            "ratio_low", "ratio_high", "alpha_min", "time_constant", "rms_floor")})
    return {"health": health,
            "supervisor": supervisor_settings(c, model) if truth(c["supervise"]) else None,
            "use_health": truth(c["use_health"]), "isolation": isolation, "harm": harm}
