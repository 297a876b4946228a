"""The paper scenario: strategies co-simulated through the FMUs, metrics, Table 3, files."""
from __future__ import annotations

import io
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from amdcosim_physics import GainSet
from amdcosim_physics.supervisor import LOAD_CELL_PARAMETERS

from ..controllers.setup import (ControllerChoice, EstimatorOptions, controller_start_values,
                                 gain_diagnosis, mrsmc_start_values, uses_mrsmc)
from ..cosim import build, warm
from ..reporting import interrupt
from ..cosim.fmi_host import Component, SystemStructureError
from ..cosim.master import Master, MasterError, Results
from ..records.library import GroundMotion
from ..reporting.report import write_reports
from ..reporting.results_io import write_results
from ..cosim.system import (STRATEGY_CONFIGURATION, bindings, signals,
                     system_for)

STRATEGIES = STRATEGY_CONFIGURATION
#: Table 3 of the paper: story -> (peak AMD/TMD, peak AMD/none, L2 AMD/TMD, L2 AMD/none);
#: story 1's fourth value is not legible in the print (the row has three numbers)
PAPER_TABLE3 = {1: (0.7805, 0.6878, 0.7507, None), 2: (0.6167, 0.5013, 0.5371, 0.4436),
                3: (1.0267, 0.8328, 0.8495, 0.7038)}
#: an interstory drift beyond this (m) stops a run as diverged (about 50 yield drifts)
DIVERGENCE_DRIFT = 1.0
G = 9.80665


@dataclass
class Scenario:
    """One run's record, its scaling and length, the actuator's limits, ``--set`` and
    ``--fault``; the controller and the estimator come as their own option values
    (controllers/setup.py), so a new controller adds nothing here."""

    record: GroundMotion
    pga: float = 4.9
    duration: float = 100.0
    step: float = 0.001
    sets: dict[str, dict[str, str]] = field(default_factory=dict)
    force_limit: float = 0.0                 # N, 0: unlimited (the paper's case)
    stroke_limit: float = 0.0                # m, 0: unlimited
    faults: list[str] = field(default_factory=list)   # --fault specs (active strategies only)
    controller: ControllerChoice = field(default_factory=ControllerChoice)
    estimator: EstimatorOptions = field(default_factory=EstimatorOptions)

    @property
    def fault_parameters(self) -> dict[str, object]:
        """The plant parameters of the ``--fault`` options (one parser: the core's)."""
        from amdcosim_physics import parse_faults
        return parse_faults(self.faults)

    @property
    def gain_name(self) -> str:
        """The controller's gain set for this scenario's limits (``auto`` resolved)."""
        return self.controller.gain_name(self.force_limit, self.stroke_limit)

    @property
    def mrsmc_gains(self) -> GainSet:
        return self.controller.mrsmc_gains(self.force_limit, self.stroke_limit)

    @property
    def name(self) -> str:
        return f"{self.record.name}_pga{self.pga:g}_{self.duration:g}s"

    def ground_acceleration(self) -> np.ndarray:
        """a_g at t_k = k*step for k = 0..n (m/s2), scaled and zero padded."""
        return self.record.scaled_to(self.pga).on_grid(self.step, self.duration)

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.step))


def ground_motion_notes(scenario: Scenario) -> list[str]:
    """What happens to the record on its way to the FMUs: resampling and zero padding."""
    rec, step = scenario.record, scenario.step
    notes = []
    ratio = rec.dt / step
    if abs(ratio - 1) < 1e-9:
        notes.append(f"record sampled at {rec.dt:g} s = the step: used as is")
    elif abs(ratio - round(ratio)) < 1e-6 and ratio > 1:
        notes.append(f"resampled from the record's {rec.dt:g} s to the {step:g} s step by linear "
                     "interpolation (every original sample kept, so is the peak)")
    else:
        notes.append(f"resampled from the record's {rec.dt:g} s to the {step:g} s step by linear "
                     "interpolation (the step does not divide the record's interval: original "
                     "samples, the peak among them, may fall between grid points)")
    if scenario.duration > rec.duration + 1e-9:
        notes.append(f"the record ends at {rec.duration:.2f} s: the last "
                     f"{scenario.duration - rec.duration:.2f} s of the {scenario.duration:g} s run "
                     "are zero padding (ground at rest, free vibration)")
    elif scenario.duration < rec.duration - 1e-9:
        notes.append(f"the run stops at {scenario.duration:g} s, before the record's end at "
                     f"{rec.duration:.2f} s")
    return notes


def parse_sets(items: list[str] | None, default_instance: str = "plant") -> dict[str, dict[str, str]]:
    """``--set NAME=VALUE`` or ``--set INSTANCE.NAME=VALUE`` -> {instance: {name: value}}."""
    out: dict[str, dict[str, str]] = {}
    for item in items or []:
        if "=" not in item:
            raise SystemStructureError(f"--set {item!r}: expected NAME=VALUE")
        key, value = item.split("=", 1)
        key = key.strip()
        inst, name = key.split(".", 1) if "." in key else (default_instance, key)
        out.setdefault(inst, {})[name] = value.strip()
    return out


def drift_metrics(drift: np.ndarray) -> dict:
    """Peak, Euclidean norm over all samples, and RMS of each story's drift (m)."""
    return {
        "peak_drift_m": [float(v) for v in np.max(np.abs(drift), axis=0)],
        "l2_drift_m": [float(v) for v in np.sqrt(np.sum(drift ** 2, axis=0))],
        "rms_drift_m": [float(v) for v in np.sqrt(np.mean(drift ** 2, axis=0))],
    }


def _cols(res: Results, names):
    return res.data["plant"][:, [res.names["plant"].index(n) for n in names]]


def growth_rate(t: np.ndarray, x: np.ndarray) -> float | None:
    """Exponential growth rate (1/s) of |x| over its last three decades before the end."""
    a = np.abs(x)
    peak = np.maximum.accumulate(a)
    top = peak[-1]
    if not (top > 0 and np.isfinite(top)):
        return None
    sel = (peak > top * 1e-3) & (peak < top * 0.5)
    if np.count_nonzero(sel) < 20:
        return None
    return float(np.polyfit(t[sel], np.log(peak[sel]), 1)[0])


#: the "after the quake" window of the static-force and settling criteria (s)
LATE_WINDOW_S = 20.0
#: a run whose drift oscillation in its last 20 % exceeds this share of the peak never settles
SETTLING_FRACTION = 0.2


def settling_ratio(drift: np.ndarray) -> float:
    """Largest over stories of the drift's oscillation about its mean in the last 20 % of
    the run, over the story's peak drift (a residual plastic drift does not count)."""
    tail = drift[int(0.8 * len(drift)):]
    osc = np.max(np.abs(tail - tail.mean(axis=0)), axis=0)
    return float(np.max(osc / np.maximum(np.max(np.abs(drift), axis=0), 1e-300)))


def strategy_metrics(res: Results, strategy: str, step: float, weight_N: float | None = None) -> dict:
    drift = _cols(res, [f"interstory_drift_{i}" for i in (1, 2, 3)])
    m = drift_metrics(drift)
    acc = _cols(res, [f"abs_acceleration_{i}" for i in (1, 2, 3)])
    m["peak_abs_acc_m_s2"] = [float(v) for v in np.max(np.abs(acc), axis=0)]
    m["rms_abs_acc_m_s2"] = [float(v) for v in np.sqrt(np.mean(acc ** 2, axis=0))]
    m["settling_ratio"] = settling_ratio(drift)
    m["settled"] = m["settling_ratio"] < SETTLING_FRACTION
    late = max(1, min(len(res.time), int(round(LATE_WINDOW_S / step))))
    if STRATEGIES.get(strategy) in ("tmd", "amd"):
        stroke = res["plant.damper_stroke"]
        m["peak_stroke_m"] = float(np.max(np.abs(stroke)))
        m["final_stroke_m"] = float(np.max(np.abs(stroke[-max(1, int(round(1.0 / step))):])))
        m["peak_endstop_force_N"] = float(np.max(np.abs(res["plant.endstop_force"])))
    if STRATEGIES.get(strategy) == "amd":
        # the force that acted (not the load cell's reading, actuator_force, which a
        # load-cell fault corrupts and a dropout makes NaN)
        U_applied = res["plant.applied_force"]
        power = U_applied * res["plant.damper_velocity"]
        m["peak_applied_force_N"] = float(np.max(np.abs(U_applied)))
        m["peak_power_W"] = float(np.max(np.abs(power)))
        m["mean_power_W"] = float(np.mean(np.abs(power)))
        m["mean_abs_force_last_20s_N"] = float(np.mean(np.abs(U_applied[-late:])))
        if weight_N:
            m["peak_force_over_weight"] = m["peak_applied_force_N"] / weight_N
    final = res.extra.get("final", {})
    e = {n: float(final[f"plant.energy_{n}"] if f"plant.energy_{n}" in final
                  else res[f"plant.energy_{n}"][-1])
         for n in ("input", "actuator", "kinetic", "elastic", "viscous", "hysteretic", "endstop")}
    supplied = e["input"] + e["actuator"]
    stored = e["kinetic"] + e["elastic"] + e["viscous"] + e["hysteretic"] + e["endstop"]
    m["energy_J"] = e
    m["energy_balance_error"] = float((supplied - stored) / max(abs(supplied), 1e-300))
    m["wall_s"] = float(res.wall_s)
    simulated = res.steps_done * step
    m["timing"] = {"wall_s": float(res.wall_s), "simulated_s": simulated,
                   "real_time_factor": float(simulated / max(res.wall_s, 1e-12)),
                   "per_fmu_step_us": {k: {"median": float(np.median(v) * 1e6) if len(v) else None,
                                           "mean": float(np.mean(v) * 1e6) if len(v) else None}
                                       for k, v in res.extra["step_time_s"].items()}}
    m["steps"] = int(res.steps_done)
    if "controller" in res.data:
        U = res["controller.U"]
        m["peak_force_N"] = float(np.max(np.abs(U)))
        if "controller.saturated_steps" in final:
            m["saturated_fraction"] = float(final["controller.saturated_steps"]) / max(res.steps_done, 1)
        if "estimator.health_steps" in final:
            m["estimator_health"] = {"steps_flagged": int(final["estimator.health_steps"]),
                                     "flags_seen": int(final["estimator.health_seen"])}
        if "sliding_surface" in res.names["controller"]:
            m["peak_sliding_surface_m_s"] = float(np.max(np.abs(res["controller.sliding_surface"])))
        m.update(safety_metrics(final))
        stopped = res.extra.get("stopped")
        m["diverged"] = stopped is not None
        m["diverged_at_s"] = None if stopped is None else round(stopped["time_s"], 9)
        if stopped is not None:
            m["divergence"] = stopped["reason"]
            m["growth_rate_measured_1_s"] = growth_rate(res.time, res["plant.damper_stroke"])
    return m


def safety_metrics(final: dict) -> dict:
    """safe_mode, safe_mode_at_s, safe_mode_reason, the faults that acted, the health alarm
    (its time and the estimator's tests that failed then)."""
    from amdcosim_physics import faults, health, supervisor
    out = {}
    if "controller.safe_mode" in final:
        at = float(final["controller.safe_mode_at"])
        out["safe_mode"] = at >= 0
        out["safe_mode_at_s"] = round(at, 9) if at >= 0 else None
        out["safe_mode_reason"] = (supervisor.describe_reason(int(final["controller.safe_mode_reason"]))
                                   if at >= 0 else None)
    if "estimator.health_alarm_at" in final:
        at = float(final["estimator.health_alarm_at"])
        out["health_alarm_at_s"] = round(at, 9) if at >= 0 else None
        if "estimator.health_alarm_reason" in final:       # which of its tests failed first
            bits = int(final["estimator.health_alarm_reason"])
            out["health_alarm_reason"] = health.describe_alarm(bits) if at >= 0 else None
    if "estimator.failed_sensor_at" in final:         # the isolation bank's verdict
        at = float(final["estimator.failed_sensor_at"])
        out["sensor_isolated_at_s"] = round(at, 9) if at >= 0 else None
        mask = int(final["estimator.failed_sensors"])
        out["sensor_isolated"] = (", ".join(f"sensor{j + 1}" for j in range(4) if mask >> j & 1)
                                  if at >= 0 else None)
    if "plant.faults_acted" in final:
        out["faults_acted"] = faults.describe_flags(int(final["plant.faults_acted"]))
    return out


def divergence_monitor(names: list[str], limit: float = DIVERGENCE_DRIFT):
    """Stop a run once an interstory drift exceeds ``limit`` or the plant goes non-finite."""
    cols = [names.index(f"interstory_drift_{i}") for i in (1, 2, 3)]
    # an injected sensor or load-cell dropout makes a measured value (measured_*, the load
    # cell's actuator_force) NaN by design: not a divergence
    response = [j for j, n in enumerate(names)
                if not n.startswith("measured_") and n != "actuator_force"]

    def monitor(k, data):
        row = data["plant"][k]
        if not np.all(np.isfinite(row[response])):
            return "non-finite plant response"
        d = row[cols]
        if np.any(np.abs(d) > limit):
            return f"an interstory drift exceeded {limit:g} m"
        return None
    return monitor


def plant_summary(fmu: Path, sets: dict[str, str]) -> dict:
    """Natural frequencies, damper and true parameters, as the plant FMU computes them."""
    plant = Component(fmu, "plant_info")
    plant.set_start_values(sets)
    plant.initialize(0.0)
    vals = plant.get(["omega_1", "omega_2", "omega_3", "m_a", "k_a", "c_a"])
    p = plant.get(["k_1", "k_2", "k_3", "alpha_3", "A_3", "beta_3", "gamma_3", "m_1", "m_2", "m_3"])
    plant.terminate()
    return {"omega_rad_s": vals[0:3], "frequency_hz": [w / (2 * math.pi) for w in vals[0:3]],
            "amd": {"m_a": vals[3], "k_a": vals[4], "c_a": vals[5]},
            "parameters": dict(zip(["k_1", "k_2", "k_3", "alpha", "A", "beta", "gamma"], p[:7])),
            "weight_N": float(sum(p[7:10]) * G)}




def controller_start_values_for(scenario: Scenario, wiring) -> dict:
    """:func:`~amd_cosim.controllers.setup.controller_start_values` for this scenario."""
    return controller_start_values(scenario.controller, wiring, scenario.force_limit,
                                   scenario.stroke_limit, scenario.estimator.noise_rms,
                                   scenario.step, scenario.sets.get("controller", {}))


def estimator_strategies(controller: str, strategies) -> list[str] | None:
    """Of ``strategies``, those whose system runs the estimator with a shipped controller
    (known before any FMU is built: ``ControllerSpec.estimator``); None for a third-party
    FMU, whose model description decides (:func:`check_estimator_options`)."""
    from ..controllers import CONTROLLERS
    spec = CONTROLLERS.get(controller)
    if spec is None:
        return None
    if spec.name != "mrsmc":               # its only active strategy is amd (no oracle)
        return [s for s in strategies if s == "amd"] if spec.estimator else []
    return [s for s in strategies if STRATEGIES.get(s) == "amd"
            and "estimator" in {i for i, _ in system_for(s).instances}]


def noise_refusal(noise: float, strategy: str) -> str:
    """Why --noise is refused where an estimator runs (one wording for every check)."""
    return (f"--noise {noise:g}: the estimator of strategy {strategy} assumes this sensor "
            "noise and needs it > 0 (m/s2)")


def check_estimator_options(scenario: Scenario, cases) -> None:
    """Before any work: the estimator's options only if an estimator runs in one of ``cases``
    ((strategy, wiring) pairs; a controller that takes none of its outputs leaves it out),
    and a sensor noise it can assume (> 0) if one does."""
    active = [(s, w) for s, w in cases if STRATEGIES.get(s) == "amd"]
    if not active:
        return
    runs = [s for s, w in active
            if "estimator" in {i for i, _ in system_for(s, controller=w).instances}]
    if not runs:
        why = (f"controller {active[0][1].label} takes none of the estimator's outputs"
               if active[0][1] is not None else f"strategy {active[0][0]} has none")
        if scenario.sets.get("estimator"):
            name = next(iter(scenario.sets["estimator"]))
            raise SystemStructureError(f"--set estimator.{name}: {why}, so no estimator runs")
        if scenario.estimator.observer != "modified":
            raise SystemStructureError(f"--observer {scenario.estimator.observer}: {why}, so no "
                                       "estimator runs")
    elif not scenario.estimator.noise_rms > 0:
        raise SystemStructureError(noise_refusal(scenario.estimator.noise_rms, runs[0]))


def start_values(scenario: Scenario, strategy: str, allow_unstable: bool,
                 scheme: str = "gauss-seidel", wiring=None) -> dict[str, dict]:
    """The SSD's parameter bindings, then the scenario's choices, then ``--set``."""
    config = STRATEGIES[strategy]
    base = bindings()
    # the limits are physical: end-stops at the stroke limit, the actuator's force limit
    physical = {k: v for k, v in (("stroke_max", scenario.stroke_limit),
                                  ("actuator_force_limit", scenario.force_limit)) if v}
    faults = scenario.fault_parameters if config == "amd" else {}
    out = {"plant": {**base.get("plant", {}), "noise_rms": scenario.estimator.noise_rms, **physical,
                     **scenario.sets.get("plant", {}), **faults, "configuration": config},
           "estimator": {**base.get("estimator", {}), **scenario.estimator.start_values(),
                         "configuration": config,
                         "measurement_timing": "end" if scheme == "gauss-seidel" else "start",
                         **scenario.sets.get("estimator", {})},
           "ground_motion": {**base.get("ground_motion", {}), "pga": scenario.pga,
                             **scenario.sets.get("ground_motion", {})},
           }
    # the estimator's model has the plant's end-stops: an impact is part of the structure,
    # not an inconsistency of the sensors (docs/safety.md, isolation)
    stops = {k: out["plant"][k] for k in ("stroke_max", "k_stop", "c_stop") if k in out["plant"]}
    out["estimator"] = {**stops, **out["estimator"]}
    if wiring is not None and "sensor_failed_4" in wiring.sources:
        # the controller reads the damper mass's accelerometer too: the estimator watches it
        # (its isolation bank covers every sensor the controller uses); --set overrides
        out["estimator"] = {"use_damper_acceleration": True, **out["estimator"]}
    # the load-cell check assumes the plant's actuator (delay, lag, force limit)
    load_cell = {k: out["plant"][k] for k in LOAD_CELL_PARAMETERS if k in out["plant"]}
    sets = scenario.sets.get("controller", {})
    if uses_mrsmc(wiring):
        out["controller"] = {**mrsmc_start_values(scenario.controller, scenario.force_limit,
                                                  scenario.stroke_limit, load_cell, allow_unstable),
                             **sets}
    else:
        out["controller"] = {**{k: v for k, v in load_cell.items() if k in wiring.parameters},
                             **controller_start_values_for(scenario, wiring)}
    return out


def run_strategy(fmus: dict, scenario: Scenario, strategy: str, a_g: np.ndarray, truth: dict,
                 progress: bool = True, allow_unstable: bool = False, wiring=None,
                 component=Component, record_extra: dict[str, list[str]] | None = None) -> Results:
    """One strategy through the FMUs; ``wiring`` (controllers.resolve) is the chosen controller;
    ``component(fmu, instance)`` makes (or lends) the instances, ``record_extra`` adds
    outputs to record (the benchmark's criteria)."""
    if strategy not in STRATEGIES:
        raise SystemStructureError(
            f"--strategies: unknown strategy {strategy!r}; available: {', '.join(STRATEGIES)}")
    sysdef = system_for(strategy, controller=wiring)
    if wiring is not None:
        fmus = {**fmus, wiring.fmu_key: wiring.path}
    names = {inst for inst, _ in sysdef.instances}
    unknown = set(scenario.sets) - {"plant", "estimator", "controller"}
    if unknown:
        raise SystemStructureError(f"--set: no instance {sorted(unknown)[0]!r} "
                                   "(plant, estimator, controller)")
    comps = [component(fmus[fmu], inst) for inst, fmu in sysdef.instances]
    sig = signals(a_g, truth)
    record = {k: list(v) for k, v in sysdef.record.items()}
    for inst, extra in (record_extra or {}).items():
        record[inst] = record.get(inst, []) + [n for n in extra if n not in record.get(inst, [])]
    master = Master(comps, sysdef.connections,
                    external={dst: sig[src] for dst, src in sysdef.external.items()},
                    record=record, unconnected_ok=sysdef.left_at_start)
    sv = {k: v for k, v in start_values(scenario, strategy, allow_unstable, wiring=wiring).items()
          if k in names}
    return master.run(sv, scenario.step, scenario.n_steps, progress=progress, label=strategy,
                      monitor=divergence_monitor(master.record["plant"]), final=sysdef.final)


def table3(runs: dict, amd: str = "amd") -> list[dict] | None:
    if not all(s in runs and "peak_drift_m" in runs[s] for s in ("none", "tmd", amd)):
        return None
    rows = []
    for i in range(3):
        r = {"story": i + 1,
             "peak_amd_over_tmd": runs[amd]["peak_drift_m"][i] / runs["tmd"]["peak_drift_m"][i],
             "peak_amd_over_none": runs[amd]["peak_drift_m"][i] / runs["none"]["peak_drift_m"][i],
             "l2_amd_over_tmd": runs[amd]["l2_drift_m"][i] / runs["tmd"]["l2_drift_m"][i],
             "l2_amd_over_none": runs[amd]["l2_drift_m"][i] / runs["none"]["l2_drift_m"][i],
             "peak_acc_amd_over_tmd": (runs[amd]["peak_abs_acc_m_s2"][i]
                                       / runs["tmd"]["peak_abs_acc_m_s2"][i]),
             "rms_acc_amd_over_tmd": (runs[amd]["rms_abs_acc_m_s2"][i]
                                      / runs["tmd"]["rms_abs_acc_m_s2"][i])}
        p = PAPER_TABLE3[i + 1]
        r["paper"] = dict(zip(["peak_amd_over_tmd", "peak_amd_over_none", "l2_amd_over_tmd",
                               "l2_amd_over_none"], p))
        rows.append(r)
    return rows


def run_scenario(scenario: Scenario, strategies: list[str], out_dir: Path,
                 fmu_dir: Path = build.DEFAULT_OUT, progress: bool = True,
                 figures: bool = True, csv: bool = False) -> dict:
    """Run each strategy, write ``<strategy>.h5`` (and ``.csv`` if ``csv``), ``metrics.json``,
    figures, ``report.md``."""
    for s in strategies:
        if s not in STRATEGIES:
            raise SystemStructureError(
                f"--strategies: unknown strategy {s!r}; available: {', '.join(STRATEGIES)}")
    from ..controllers import lookup, resolve
    spec, _ = lookup(scenario.controller.name)   # refuses an unknown name or a missing file
    if spec is not None and spec.name == "mrsmc":
        scenario.mrsmc_gains    # validates the gain-set name
    fault_parameters = scenario.fault_parameters     # validates --fault before any work
    fmus = build.ensure_built(fmu_dir)
    from ..cosim.ssp import read_ssd, validate
    validate(read_ssd(), fmus)          # the wiring, checked before anything runs
    wiring = resolve(scenario.controller.name, fmus)
    for w in wiring.warnings:
        print(f"warning: {w}", file=sys.stderr)
    mrsmc = uses_mrsmc(wiring)
    if not mrsmc:
        for s in strategies:
            system_for(s, controller=wiring)           # refuses amd-oracle before any run
        controller_start_values_for(scenario, wiring)  # refuses bad gains and limits
    check_estimator_options(scenario, [(s, wiring) for s in strategies])
    out_dir.mkdir(parents=True, exist_ok=True)
    a_g = scenario.ground_acceleration()
    summary = plant_summary(fmus["plant"], scenario.sets.get("plant", {}))
    metrics = {
        "scenario": {"record": scenario.record.name, "record_source": scenario.record.source,
                     "record_dt_s": scenario.record.dt, "record_pga_m_s2": scenario.record.pga,
                     "pga_m_s2": scenario.pga, "duration_s": scenario.duration,
                     "step_s": scenario.step, "sets": scenario.sets,
                     "gains": scenario.gain_name,
                     "controller": wiring.label,
                     "controller_inputs": wiring.sources,
                     "controller_warnings": wiring.warnings,
                     "gain_values": (scenario.mrsmc_gains.__dict__ if mrsmc
                                     else controller_start_values_for(scenario, wiring)),
                     "force_limit_N": scenario.force_limit or None,
                     "stroke_limit_m": scenario.stroke_limit or None,
                     "observer": scenario.estimator.observer,
                     "noise_rms_m_s2": scenario.estimator.noise_rms,
                     "ground_motion_notes": ground_motion_notes(scenario),
                     "faults": scenario.faults, "fault_parameters": fault_parameters,
                     "one_step_delay": "U computed at step k acts on the plant over step k+1"},
        "modal": {k: summary[k] for k in ("omega_rad_s", "frequency_hz", "amd")},
        "building_weight_N": summary["weight_N"],
        "runs": {},
    }
    results = {}
    active = [s for s in strategies if STRATEGIES[s] == "amd"]
    allow = False
    if active and mrsmc:
        metrics["gains"] = gain_diagnosis(scenario.mrsmc_gains, scenario.sets.get("controller", {}))
        allow = not metrics["gains"]["stable"]
        if allow and progress:
            print(f"gains {scenario.gain_name!r}: {metrics['gains']['refusal']}\n"
                  "running with allow_unstable to show the divergence", file=sys.stderr)
    needed = {**fmus, wiring.fmu_key: wiring.path} if wiring is not None else fmus
    warm.ensure_warm([needed[fmu] for s in strategies
                      for _, fmu in system_for(s, controller=wiring).instances],
                     out=sys.stderr if progress else io.StringIO())
    for strategy in strategies:
        interrupt.check()               # a Ctrl-C swallowed during the previous strategy
        try:
            res = run_strategy(fmus, scenario, strategy, a_g, summary["parameters"], progress,
                               allow_unstable=allow, wiring=wiring)
        except MasterError as exc:
            write_results(out_dir, strategy, exc.partial, csv)
            metrics["runs"][strategy] = {"failed": str(exc), "steps": exc.partial.steps_done}
            (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
            raise
        results[strategy] = res
        write_results(out_dir, strategy, res, csv)
        metrics["runs"][strategy] = strategy_metrics(res, strategy, scenario.step,
                                                     summary["weight_N"])
        (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
    for amd, key in (("amd", "table3"), ("amd-oracle", "table3_oracle")):
        t = table3(metrics["runs"], amd)
        if t is not None:
            metrics[key] = t
            if metrics["runs"][amd].get("diverged"):
                metrics[key + "_note"] = (f"{amd} diverged at {metrics['runs'][amd]['diverged_at_s']:g} s: "
                                          "its ratios cover the run up to the divergence only")
    if "gains" in metrics and not metrics["gains"]["stable"]:
        for s in active:
            r = metrics["runs"].get(s, {})
            r["growth_rate_predicted_1_s"] = metrics["gains"]["zero_dynamics_max_real_1_s"]
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
    if figures and results:
        from ..reporting.figures import control_figures
        metrics["figures"] = [p.name for p in control_figures(results, out_dir, a_g, scenario.step,
                                                                wiring.label)]
        (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
    write_reports(metrics, out_dir)
    return metrics
