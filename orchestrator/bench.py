"""`amd-cosim bench`: the cost of the full three-FMU loop against the same loop in-process.

A benchmark, not a test: it prints figures and asserts nothing.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from amdcosim_physics import ObserverSettings, PlantModel

from . import build
from .inprocess import closed_loop_inprocess
from .records import load_record
from .scenario import Scenario, plant_summary, run_strategy


def run_bench(record: str = "elcentro", duration: float = 100.0, step: float = 0.001,
              observer: str = "modified", fmu_dir: Path = build.DEFAULT_OUT, out=sys.stdout) -> dict:
    fmus = build.ensure_built(fmu_dir)
    sc = Scenario(record=load_record(record), duration=duration, step=step, observer=observer)
    a_g = sc.ground_acceleration()
    truth = plant_summary(fmus["plant"], {})["parameters"]
    # warm-up: the first run after a build compiles the numba kernels into the cache
    warm = Scenario(record=sc.record, duration=0.05, step=step, observer=observer)
    run_strategy(fmus, warm, "amd", warm.ground_acceleration(), truth, progress=False)
    t0 = time.perf_counter()
    res = run_strategy(fmus, sc, "amd", a_g, truth, progress=False)
    fmu_wall = time.perf_counter() - t0
    model = PlantModel.build(configuration="amd")
    t0 = time.perf_counter()
    closed_loop_inprocess(model, model, sc.gain_values, a_g, step, sc.n_steps,
                          settings=ObserverSettings(observer=observer), noise_rms=sc.noise_rms)
    core_wall = time.perf_counter() - t0
    per_fmu = {k: {"median_us": float(np.median(v) * 1e6), "mean_us": float(np.mean(v) * 1e6),
                   "p99_us": float(np.percentile(v, 99) * 1e6), "total_s": float(np.sum(v))}
               for k, v in res.extra["step_time_s"].items()}
    stepping = sum(v["total_s"] for v in per_fmu.values())
    master_own_us = (res.wall_s - stepping) / sc.n_steps * 1e6
    report = {
        "duration_s": duration, "steps": sc.n_steps, "observer": observer,
        "fmu_loop": {"wall_s": fmu_wall, "master_loop_s": res.wall_s,
                     "real_time_factor": duration / res.wall_s},
        "inprocess_loop": {"wall_s": core_wall, "real_time_factor": duration / core_wall},
        "fmi_cost_ratio": res.wall_s / core_wall,
        "per_fmu_do_step": per_fmu,
        "exchange_and_recording_s": res.wall_s - stepping,
        "master_own_us_per_step": master_own_us,
        "master_loop": res.extra.get("loop"),
    }
    print(f"full loop through the FMUs ({duration:g} s at {1 / step:g} Hz, {observer} UKF): "
          f"{res.wall_s:.2f} s (real-time factor {duration / res.wall_s:.1f}); "
          f"with start-up {fmu_wall:.2f} s", file=out)
    print(f"the same loop in-process on the cores: {core_wall:.2f} s "
          f"(real-time factor {duration / core_wall:.1f})", file=out)
    print(f"cost of FMI: {res.wall_s / core_wall:.2f}x the in-process loop", file=out)
    for k, v in per_fmu.items():
        print(f"  {k:<11} doStep median {v['median_us']:7.1f} us, mean {v['mean_us']:7.1f} us, "
              f"p99 {v['p99_us']:7.1f} us, total {v['total_s']:.2f} s", file=out)
    print(f"  setting inputs, reading and recording outputs: {res.wall_s - stepping:.2f} s "
          f"({master_own_us:.2f} us per step for {len(per_fmu)} FMUs, the master's "
          f"{res.extra.get('loop')} loop)", file=out)
    return report


def main_json(path: Path, report: dict) -> None:
    path.write_text(json.dumps(report, indent=2))
