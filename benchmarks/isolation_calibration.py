"""Calibration of the sensor-fault isolation bank on fault-free runs (printed, never asserted).

``python benchmarks/isolation_calibration.py [--role training] [--every 5]
[--stripes all] [--controllers mrsmc,lqg] [--duration 100] [--jobs 1]``

The fault-free closed loop in-process on the physics core, as the FMUs compose it at
the protocol's limits (1 MN, 0.7 m, end-stops at the stroke limit, sensor noise
0.05 m/s2): the plant simulator with its actuator; the practical MRSMC fed by the UKF,
or the LQG on its own Kalman filter with the UKF running beside it (the estimator FMU
runs in every amd loop); the UKF's model has the plant's end-stops, as the
orchestrator sets them. The isolation bank (:mod:`amdcosim_physics.isolation`) runs
with its ratio threshold out of reach, so it decides nothing and the loop is the one
the FMUs run until an isolation; per run it prints

* the largest CUSUM evidence G for the reference ratios 5, 10 and 20 (an isolation
  needs G above ``isolation_evidence`` at the shipped reference ``isolation_ratio``),
  and the *held ratio*: the largest rho that one candidate kept for ``hold_steps``
  consecutive steps while the main filter was suspect;
* the largest windowed mean NIS per measurement e_main (the unexplained-inconsistency
  alarm needs it above ``alarm_level`` for ``hold_steps``);
* the bank's activations and reduced-filter steps (its cost);
* the health monitor's other alarm bits (covariance, non-finite, bounds, no data) and
  the largest |U| before limits (the MRSMC's force alarm).

The summary gives the largest held ratio and e_main per stripe and over all runs:
the design margin of ``IsolationSettings`` is stated against them in docs/safety.md.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections import deque
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from amdcosim_physics import (GAIN_SETS, MRSMC, PARAMETER_NAMES, RESPONSE, Actuator, BoucWenUKF,
                              HealthMonitor, HealthSettings, IsolationSettings, ObserverSettings,
                              PlantModel, PlantSimulator, SensorIsolation)
from amdcosim_physics.health import ALARM_NIS, describe_alarm
from amdcosim_physics.lqg import LQGController, LQGWeights
from amd_cosim.evaluation.protocol import STRIPES, role_records
from amd_cosim.records.intensity import scaled_pga
from amd_cosim.records.library import load_record

FORCE_LIMIT, STROKE_LIMIT, NOISE, DT = 1.0e6, 0.7, 0.05, 0.001


#: reference ratios rho_0 for which the largest fault-free CUSUM is reported
REFERENCES = (5.0, 10.0, 20.0)


class _Recorder:
    """Wraps the bank's decision: per step the candidate and rho while the main filter is
    suspect; from them the largest CUSUM G (module docstring of the isolation module)
    for each reference ratio of :data:`REFERENCES`, and the largest rho held by one
    candidate for ``hold_steps`` steps."""

    def __init__(self, iso: SensorIsolation):
        self.iso = iso
        self.held = 0.0
        self.evidence = dict.fromkeys(REFERENCES, 0.0)
        self._g = dict.fromkeys(REFERENCES, 0.0)
        self._candidate = -1
        self._hist = deque(maxlen=iso.settings.hold_steps)
        self._decide = iso._decide
        iso._decide = self

    def __call__(self, suspect: bool) -> None:
        iso = self.iso
        self._decide(suspect)
        e = [w.mean for w in iso._windows]
        best = int(np.argmin(e))
        rho = iso.ratio if suspect else 0.0
        for ref in REFERENCES:
            if rho <= 0:
                self._g[ref] = 0.0
                continue
            term = math.log(rho / ref)
            g = self._g[ref] + term if best == self._candidate else term
            self._g[ref] = max(0.0, g)
            self.evidence[ref] = max(self.evidence[ref], self._g[ref])
        self._candidate = best if rho > 0 else -1
        self._hist.append((best, rho))
        if len(self._hist) == self._hist.maxlen:
            candidate = self._hist[0][0]
            if all(c == candidate for c, _ in self._hist):
                self.held = max(self.held, min(r for _, r in self._hist))


def run(record_id: str, stripe: float, controller: str, duration: float, seed: int = 0) -> dict:
    t0 = time.perf_counter()
    motion = load_record(record_id)
    a_g = motion.scaled_to(scaled_pga(motion, "sa", stripe)).on_grid(DT, duration)
    model = PlantModel.build(configuration="amd")
    stops = model._replace(damper=dataclasses.replace(model.damper, stroke_max=STROKE_LIMIT))
    sim = PlantSimulator(stops, noise_rms=NOISE, noise_seed=seed,
                         actuator=Actuator(force_limit=FORCE_LIMIT))
    ukf = BoucWenUKF(stops, ObserverSettings(noise_rms=NOISE))
    iso = SensorIsolation(ukf, IsolationSettings(isolation_evidence=1e300, alarm_level=1e300))
    rec = _Recorder(iso)
    mon = HealthMonitor(HealthSettings(), nominal=[ukf.nominal[p] for p in PARAMETER_NAMES],
                        n_exponent=model.structure.n)
    if controller == "mrsmc":
        law = MRSMC(model, GAIN_SETS["practical"], force_limit=FORCE_LIMIT,
                    stroke_limit=STROKE_LIMIT)
    else:
        law = LQGController(model, LQGWeights(), DT, force_limit=FORCE_LIMIT,
                            stroke_limit=STROKE_LIMIT)
    meas = RESPONSE["measured_acceleration"]
    applied = RESPONSE["actuator"].start
    out = np.zeros(40)
    U = 0.0
    e_max = 0.0
    peak_u = 0.0
    other_bits = 0
    first_other = None
    for k in range(len(a_g)):
        sim.step(a_g[k], U, DT)
        y = sim.response[meas]
        F = sim.response[applied]
        dof = ukf.dof
        health = iso.step(y, a_g[k], F, DT)
        ukf.outputs(out)
        bits = mon.update(ukf.nis, dof, bool(health & 8), bool(health & 1), ukf.x, ukf.P,
                          out[11:18]) & ~ALARM_NIS
        if bits and first_other is None:
            first_other = (k + 1) * DT
        other_bits |= bits
        e_max = max(e_max, iso._main_window.mean if iso._main_window.full else 0.0)
        if controller == "mrsmc":
            p = ukf.parameters()
            law.step(ukf.x[:11], p["alpha"], p["k_3"], a_g[k], DT)
            U = law.U
        else:
            U = law.step(y)
        peak_u = max(peak_u, abs(law.U_unlimited))
    return {"record": record_id, "stripe": stripe, "controller": controller,
            "held_ratio": rec.held, "evidence": rec.evidence, "e_max": e_max, "activations": iso.activations,
            "bank_steps": iso.bank_steps, "other_bits": other_bits, "first_other": first_other,
            "peak_U_unlimited": peak_u, "wall": time.perf_counter() - t0}


def _run(args):
    return run(*args)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", default="training", choices=("training", "evaluation", "in-sample"))
    ap.add_argument("--every", type=int, default=5, help="every N-th record of the role")
    ap.add_argument("--stripes", default="all", help="comma list of Sa(T1) multiples or all")
    ap.add_argument("--controllers", default="mrsmc,lqg")
    ap.add_argument("--duration", type=float, default=100.0)
    ap.add_argument("--jobs", type=int, default=1)
    args = ap.parse_args(argv)
    if args.every < 1 or args.jobs < 1 or not args.duration > 0:
        ap.error("--every and --jobs must be >= 1 and --duration > 0")
    stripes = STRIPES if args.stripes == "all" else tuple(float(s) for s in args.stripes.split(","))
    controllers = args.controllers.split(",")
    bad = [c for c in controllers if c not in ("mrsmc", "lqg")]
    if bad:
        ap.error(f"--controllers: {bad[0]!r} is not mrsmc or lqg")
    records = role_records(args.role)[::args.every]
    tasks = [(r, s, c, args.duration) for c in controllers for r in records for s in stripes]
    print(f"{len(tasks)} fault-free runs: {args.role} records every {args.every} "
          f"({len(records)}), stripes {stripes}, {controllers}, {args.duration:g} s")
    print(f"{'controller':<6} {'record':<26} {'stripe':>6} {'held rho':>9} "
          + "".join(f"{'G@' + format(r, 'g'):>8}" for r in REFERENCES) + f" {'max e':>10} "
          f"{'act':>4} {'bank k':>7} {'other alarms':<28} {'max|U| MN':>9} {'wall':>6}")
    t0 = time.perf_counter()
    results = []
    with ProcessPoolExecutor(args.jobs) as pool:
        for r in pool.map(_run, tasks):
            results.append(r)
            other = describe_alarm(r["other_bits"]) if r["other_bits"] else "-"
            if r["first_other"] is not None:
                other += f" @{r['first_other']:.2f}s"
            print(f"{r['controller']:<6} {r['record']:<26} {r['stripe']:>6g} "
                  f"{r['held_ratio']:>9.2f} "
                  + "".join(f"{r['evidence'][ref]:>8.1f}" for ref in REFERENCES)
                  + f" {r['e_max']:>10.3g} {r['activations']:>4} "
                  f"{r['bank_steps'] // 1000:>7} {other:<28.28} "
                  f"{r['peak_U_unlimited'] / 1e6:>9.2f} {r['wall']:>6.1f}", flush=True)
    print("\nper stripe (all controllers): largest held rho, largest G per reference, "
          "largest e_main")
    for s in stripes:
        rs = [r for r in results if r["stripe"] == s]
        print(f"  {s:>5g}: {max(r['held_ratio'] for r in rs):8.2f} "
              + "".join(f"{max(r['evidence'][ref] for r in rs):>8.1f}" for ref in REFERENCES)
              + f" {max(r['e_max'] for r in rs):10.3g}")
    print("overall: largest G " + ", ".join(
        f"{max(r['evidence'][ref] for r in results):.1f} (rho_0 {ref:g})" for ref in REFERENCES))
    print(f"overall: largest held rho {max(r['held_ratio'] for r in results):.2f}, largest "
          f"e_main {max(r['e_max'] for r in results):.3g}, runs with other health alarms "
          f"{sum(bool(r['other_bits']) for r in results)} of {len(results)}; "
          f"{time.perf_counter() - t0:.0f} s wall")


if __name__ == "__main__":
    sys.exit(main())
