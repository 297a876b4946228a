"""The paper scenario: strategies run through the FMUs, metrics and result files."""
from __future__ import annotations

import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import build
from .fmi_host import Component, FmiCallError, SystemStructureError
from .master import Master, MasterError, Results
from .records import GroundMotion

#: strategy -> plant configuration
STRATEGIES = {"none": "none", "tmd": "tmd"}

PLANT_RECORD = (
    [f"displacement_{i}" for i in (1, 2, 3)] + ["damper_stroke"]
    + [f"velocity_{i}" for i in (1, 2, 3)] + ["damper_velocity"]
    + [f"abs_acceleration_{i}" for i in (1, 2, 3)] + ["damper_abs_acceleration"]
    + [f"interstory_drift_{i}" for i in (1, 2, 3)]
    + [f"hysteretic_state_{i}" for i in (1, 2, 3)]
    + [f"story_force_{i}" for i in (1, 2, 3)]
    + ["energy_input", "energy_actuator", "energy_kinetic", "energy_elastic",
       "energy_viscous", "energy_hysteretic"]
)


@dataclass
class Scenario:
    record: GroundMotion
    pga: float = 4.9
    duration: float = 100.0
    step: float = 0.001
    sets: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return f"{self.record.name}_pga{self.pga:g}_{self.duration:g}s"

    def ground_acceleration(self) -> np.ndarray:
        """a_g at t_k = k*step for k = 0..n (m/s2), scaled and zero padded."""
        return self.record.scaled_to(self.pga).on_grid(self.step, self.duration)

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.step))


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


def strategy_metrics(res: Results, strategy: str, step: float) -> dict:
    drift = res.data["plant"][:, [res.names["plant"].index(f"interstory_drift_{i}") for i in (1, 2, 3)]]
    m = drift_metrics(drift)
    acc = res.data["plant"][:, [res.names["plant"].index(f"abs_acceleration_{i}") for i in (1, 2, 3)]]
    m["peak_abs_acc_m_s2"] = [float(v) for v in np.max(np.abs(acc), axis=0)]
    if STRATEGIES.get(strategy) in ("tmd", "amd"):
        m["peak_stroke_m"] = float(np.max(np.abs(res["plant.damper_stroke"])))
    e = {n: float(res[f"plant.energy_{n}"][-1]) for n in
         ("input", "actuator", "kinetic", "elastic", "viscous", "hysteretic")}
    supplied = e["input"] + e["actuator"]
    stored = e["kinetic"] + e["elastic"] + e["viscous"] + e["hysteretic"]
    m["energy_J"] = e
    m["energy_balance_error"] = float((supplied - stored) / max(abs(supplied), 1e-300))
    m["wall_s"] = float(res.wall_s)
    m["timing"] = {"wall_s": float(res.wall_s),
                   "real_time_factor": float(res.steps_done * step / max(res.wall_s, 1e-12))}
    m["steps"] = int(res.steps_done)
    return m


def run_plant_strategy(fmu: Path, scenario: Scenario, strategy: str, a_g: np.ndarray,
                       progress: bool = True) -> Results:
    """One strategy through the plant FMU alone (no controller yet)."""
    if strategy not in STRATEGIES:
        raise SystemStructureError(
            f"--strategies: unknown strategy {strategy!r}; available: {', '.join(STRATEGIES)}")
    plant = Component(fmu, "plant")
    master = Master([plant], connections=[], external={"plant.a_g": a_g},
                    record={"plant": PLANT_RECORD}, unconnected_ok={"plant.U"})
    start = dict(scenario.sets.get("plant", {}))
    start["configuration"] = STRATEGIES[strategy]
    unknown = set(scenario.sets) - {"plant"}
    if unknown:
        raise SystemStructureError(f"--set: no instance {sorted(unknown)[0]!r} in this run (plant)")
    return master.run({"plant": start}, scenario.step, scenario.n_steps, progress=progress,
                      label=strategy)


def write_csv(path: Path, res: Results, instance: str = "plant") -> None:
    header = ",".join(["time"] + res.names[instance])
    np.savetxt(path, np.column_stack([res.time, res.data[instance]]), delimiter=",",
               header=header, comments="", fmt="%.10g")


def modal_summary(fmu: Path, sets: dict[str, str]) -> dict:
    """Natural frequencies and damper parameters, as the plant FMU computes them."""
    plant = Component(fmu, "plant_info")
    plant.set_start_values(sets)
    plant.initialize(0.0)
    vals = plant.get(["omega_1", "omega_2", "omega_3", "m_a", "k_a", "c_a"])
    plant.terminate()
    return {"omega_rad_s": vals[0:3], "frequency_hz": [w / (2 * math.pi) for w in vals[0:3]],
            "amd": {"m_a": vals[3], "k_a": vals[4], "c_a": vals[5]}}


def run_scenario(scenario: Scenario, strategies: list[str], out_dir: Path,
                 fmu_dir: Path = build.DEFAULT_OUT, progress: bool = True) -> dict:
    """Run each strategy, write ``<strategy>.csv`` and ``metrics.json``; return the metrics."""
    fmus = build.ensure_built(fmu_dir, ["plant"])
    out_dir.mkdir(parents=True, exist_ok=True)
    a_g = scenario.ground_acceleration()
    metrics = {
        "scenario": {"record": scenario.record.name, "record_source": scenario.record.source,
                     "record_dt_s": scenario.record.dt, "record_pga_m_s2": scenario.record.pga,
                     "pga_m_s2": scenario.pga, "duration_s": scenario.duration,
                     "step_s": scenario.step, "sets": scenario.sets},
        "modal": modal_summary(fmus["plant"], scenario.sets.get("plant", {})),
        "runs": {},
    }
    for strategy in strategies:
        try:
            res = run_plant_strategy(fmus["plant"], scenario, strategy, a_g, progress)
        except MasterError as exc:
            write_csv(out_dir / f"{strategy}.csv", exc.partial)
            metrics["runs"][strategy] = {"failed": str(exc),
                                         "steps": exc.partial.steps_done}
            (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
            raise
        write_csv(out_dir / f"{strategy}.csv", res)
        metrics["runs"][strategy] = strategy_metrics(res, strategy, scenario.step)
        (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return metrics


def print_summary(metrics: dict, file=sys.stdout) -> None:
    m = metrics["modal"]
    print("natural frequencies (bare frame, initial stiffness): "
          + ", ".join(f"{w:.4f} rad/s ({f:.4f} Hz)" for w, f in zip(m["omega_rad_s"], m["frequency_hz"])),
          file=file)
    a = m["amd"]
    print(f"damper (eq. 4): m_a = {a['m_a']:.1f} kg, k_a = {a['k_a']:.6g} N/m, c_a = {a['c_a']:.6g} N*s/m",
          file=file)
    print(f"{'strategy':<10} {'peak drift 1..3 (mm)':<28} {'RMS drift 1..3 (mm)':<28} "
          f"{'stroke (mm)':>11} {'wall (s)':>9}", file=file)
    for name, r in metrics["runs"].items():
        if "failed" in r:
            print(f"{name:<10} failed after {r['steps']} steps", file=file)
            continue
        pk = " ".join(f"{1e3 * v:8.2f}" for v in r["peak_drift_m"])
        rms = " ".join(f"{1e3 * v:8.2f}" for v in r["rms_drift_m"])
        stroke = f"{1e3 * r['peak_stroke_m']:11.2f}" if "peak_stroke_m" in r else f"{'-':>11}"
        print(f"{name:<10} {pk:<28} {rms:<28} {stroke} {r['wall_s']:9.2f}", file=file)
