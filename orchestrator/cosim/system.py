"""The co-simulation systems of each strategy, wired once, by name.

Order of the components is the Gauss-Seidel order of the paper's Figure 2:
plant, estimator, controller. U computed by the controller at step k acts on
the plant (and is what the estimator is told) over step k+1.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..controllers import SAFETY_LEFT_AT_START

STATE_NAMES = ([f"displacement_{i}" for i in (1, 2, 3)] + ["damper_stroke"]
               + [f"velocity_{i}" for i in (1, 2, 3)] + ["damper_velocity"]
               + [f"hysteretic_state_{i}" for i in (1, 2, 3)])

PLANT_RECORD = (
    [f"displacement_{i}" for i in (1, 2, 3)] + ["damper_stroke"]
    + [f"velocity_{i}" for i in (1, 2, 3)] + ["damper_velocity"]
    + [f"abs_acceleration_{i}" for i in (1, 2, 3)] + ["damper_abs_acceleration"]
    + [f"interstory_drift_{i}" for i in (1, 2, 3)]
    + [f"hysteretic_state_{i}" for i in (1, 2, 3)]
    + [f"story_force_{i}" for i in (1, 2, 3)]
    + ["energy_input", "energy_actuator", "energy_kinetic", "energy_elastic",
       "energy_viscous", "energy_hysteretic", "energy_endstop"]
    + ["actuator_force", "applied_force", "endstop_force"]
)
#: recorded at every step in the closed-loop runs (metrics, Table 3, Figs. 8-12);
#: actuator_force is the load cell's reading, applied_force the force that acted (the
#: force metrics')
PLANT_LOOP_RECORD = ([f"displacement_{i}" for i in (1, 2, 3)] + ["damper_stroke"]
                     + [f"abs_acceleration_{i}" for i in (1, 2, 3)]
                     + [f"interstory_drift_{i}" for i in (1, 2, 3)]
                     + ["damper_velocity", "actuator_force", "applied_force",
                        "endstop_force"])
#: read once, at the end of a run
PLANT_FINAL = ["energy_input", "energy_actuator", "energy_kinetic", "energy_elastic",
               "energy_viscous", "energy_hysteretic", "energy_endstop"]
PARAMETER_NAMES = ("k_1", "k_2", "k_3", "alpha", "A", "beta", "gamma")
ESTIMATOR_RECORD = ([f"est_{n}" for n in STATE_NAMES] + [f"est_{p}" for p in PARAMETER_NAMES]
                    + [f"std_{p}" for p in PARAMETER_NAMES]
                    + [f"pseudo_observation_{i}" for i in (1, 2, 3)] + ["nis", "health"])
CONTROLLER_RECORD = ["U", "sliding_surface", "tracking_error", "reference_displacement_3",
                     "reference_stroke", "U_unlimited", "safe_mode"]
#: counters read once at the end of a closed-loop run
ESTIMATOR_FINAL = ["health_steps", "health_seen", "health_alarm_at", "health_alarm_reason",
                   "failed_sensors", "failed_sensor_at"]
CONTROLLER_FINAL = ["saturated_steps", "safe_mode", "safe_mode_at", "safe_mode_reason"]

#: controller inputs fed by the estimator (same names on both sides)
CONTROLLER_STATE_INPUTS = ["est_displacement_1", "est_displacement_2", "est_displacement_3",
                           "est_damper_stroke",
                           "est_velocity_2", "est_velocity_3", "est_damper_velocity",
                           "est_hysteretic_state_3"]
CONTROLLER_PARAMETER_INPUTS = ["est_k_3", "est_alpha"]
#: what the closed-loop runs record of the estimator (the identify command records all)
ESTIMATOR_LOOP_RECORD = (CONTROLLER_STATE_INPUTS
                         + [f"est_{p}" for p in PARAMETER_NAMES])


MEASUREMENTS = [(f"plant.measured_acceleration_{i}", f"estimator.measured_acceleration_{i}")
                for i in (1, 2, 3)] + [
    ("plant.measured_damper_acceleration", "estimator.measured_damper_acceleration")]

#: strategy -> plant configuration
STRATEGY_CONFIGURATION = {"none": "none", "tmd": "tmd", "amd": "amd", "amd-oracle": "amd"}
#: strategy -> its name in engineering terms (figures, reports)
STRATEGY_LABELS = {"none": "uncontrolled", "tmd": "passive TMD", "amd": "active MRSMC + UKF",
                   "amd-oracle": "active MRSMC, true states"}


def strategy_label(strategy: str, controller: str = "mrsmc") -> str:
    """With a controller other than the MRSMC, the active strategy is named after it."""
    if controller != "mrsmc" and STRATEGY_CONFIGURATION.get(strategy) == "amd":
        from ..controllers import CONTROLLERS
        spec = CONTROLLERS.get(controller)
        return f"active {spec.label if spec is not None and spec.label else controller}"
    return STRATEGY_LABELS.get(strategy, strategy)


@dataclass
class System:
    """Instances (in stepping order), connections, external feeds and what to record."""

    instances: list[tuple[str, str]]                 # (instance name, FMU name)
    connections: list[tuple[str, str]]
    external: dict[str, str] = field(default_factory=dict)     # input -> signal name
    left_at_start: set[str] = field(default_factory=set)
    record: dict[str, list[str]] = field(default_factory=dict)
    final: dict[str, list[str]] = field(default_factory=dict)   # read once, after the last step


def system_for(strategy: str, ssd=None, ground_motion_fmu: bool = False,
               controller=None) -> System:
    """The wiring of one strategy, read from ``system.ssd``.

    ``amd`` is the SSD's system. Unless ``ground_motion_fmu``, the orchestrator
    feeds a_g itself in place of the ground-motion component (bit for bit the
    same values, one FMU fewer per step). ``none`` and ``tmd`` keep the plant
    (and the ground motion); ``amd-oracle`` connects the plant's true states to
    the controller inputs of the same names without the ``est_`` prefix.

    ``controller`` (a ``controllers.ControllerWiring``) replaces the SSD's
    controller in ``amd``: its inputs are wired by name, its U drives the plant
    (and the estimator), and the estimator is left out when the controller takes
    none of its outputs.
    """
    from .ssp import read_ssd
    desc = read_ssd() if ssd is None else ssd
    gm = [c.name for c in desc.components if c.fmu == "ground_motion"]
    keep_gm = ground_motion_fmu and bool(gm)

    def wiring(names):
        inst = [(c.name, c.fmu) for c in desc.components
                if c.name in names and (keep_gm or c.name not in gm)]
        conns, ext = [], {}
        for src, dst in desc.connections:
            si, di = src.split(".")[0], dst.split(".")[0]
            if si in names and di in names:
                if si in gm and not keep_gm:
                    ext[dst] = "a_g"
                else:
                    conns.append((src, dst))
        return inst, conns, ext

    if strategy in ("none", "tmd"):
        inst, conns, ext = wiring({"plant", *gm})
        return System(inst, conns, ext, {"plant.U"}, {"plant": PLANT_RECORD})
    if strategy == "amd" and controller is not None:
        keep = {"plant", "controller", *gm} | ({"estimator"} if controller.needs_estimator else set())
        inst, conns, ext = wiring(keep)
        inst = [(n, controller.fmu_key if n == "controller" else f) for n, f in inst]
        conns = [(src, dst) for src, dst in conns if not dst.startswith("controller.")]
        ext = {dst: sig for dst, sig in ext.items() if not dst.startswith("controller.")}
        for name, src in controller.sources.items():
            if src.split(".")[0] in gm and not keep_gm:
                ext[f"controller.{name}"] = "a_g"
            else:
                conns.append((src, f"controller.{name}"))
        record = {"plant": PLANT_LOOP_RECORD, "controller": controller.record}
        final = {"plant": PLANT_FINAL + ["faults_acted"], "controller": controller.final}
        if "estimator" in keep:
            record["estimator"] = ESTIMATOR_LOOP_RECORD
            final["estimator"] = ESTIMATOR_FINAL
        return System(inst, conns, ext, set(SAFETY_LEFT_AT_START), record, final)
    if strategy == "amd-oracle" and controller is not None and not (
            controller.spec is not None and controller.spec.oracle):
        raise ValueError(f"--strategies amd-oracle: feeds the true states in place of the MRSMC's "
                         f"estimates; not defined for --controller {controller.label}")
    if strategy == "amd":
        inst, conns, ext = wiring({c.name for c in desc.components})
        return System(inst, conns, ext, set(SAFETY_LEFT_AT_START),
                      {"plant": PLANT_LOOP_RECORD, "estimator": ESTIMATOR_LOOP_RECORD,
                       "controller": CONTROLLER_RECORD},
                      {"plant": PLANT_FINAL + ["faults_acted"], "estimator": ESTIMATOR_FINAL,
                       "controller": CONTROLLER_FINAL})
    if strategy == "amd-oracle":
        inst, conns, ext = wiring({"plant", "controller", *gm})
        conns += [(f"plant.{n[4:]}", f"controller.{n}") for n in CONTROLLER_STATE_INPUTS]
        ext.update({"controller.est_k_3": "true_k_3", "controller.est_alpha": "true_alpha"})
        return System(inst, conns, ext, {*SAFETY_LEFT_AT_START, "controller.health_alarm"},
                      {"plant": PLANT_LOOP_RECORD, "controller": CONTROLLER_RECORD},
                      {"plant": PLANT_FINAL + ["faults_acted"], "controller": CONTROLLER_FINAL})
    raise ValueError(f"unknown strategy {strategy!r}; available: {', '.join(STRATEGY_CONFIGURATION)}")


def bindings(ssd=None) -> dict[str, dict]:
    """Parameter bindings of the SSD, per component: the base of every run's start values."""
    from .ssp import read_ssd
    desc = read_ssd() if ssd is None else ssd
    return {c.name: dict(c.parameters) for c in desc.components}


def signals(a_g: np.ndarray, true_parameters: dict) -> dict[str, np.ndarray]:
    """The external signals a system may use."""
    n = len(a_g)
    return {"a_g": a_g, "true_k_3": np.full(n, true_parameters["k_3"]),
            "true_alpha": np.full(n, true_parameters["alpha"])}
