"""Do-no-harm trials: each shipped law with and without a layer that limits its force,
against the TMD, on a fraction of the risk protocol (printed, never asserted).

``python benchmarks/do_no_harm_trials.py [--role training] [--every 5]
[--stripes 0.1,0.35,0.7,1.4,2.7] [--trials NAME,...] [--jobs 2] [--json FILE]``

The fault-free closed loop in-process on the physics core at the protocol's limits (1 MN,
0.7 m, end-stops at the stroke, sensor noise 0.05 m/s2, the plant's seed 0), each record
to its end plus 5 s (every peak and RMS the protocol's 100 s runs see, without their
free-vibration tail): the practical MRSMC fed by the UKF, the LQG and the MPC on their
own Kalman filters (with the UKF beside them when a layer needs its estimates), and the
TMD (U = 0). This loop equals the FMUs' to the printed digits where no safe mode acts
(docs/controllers.md, "Do no harm"). Per trial it prints the protocol's do-no-harm shares
over the record x stripe cases (every story's peak drift, RMS drift, every floor's peak
absolute acceleration at most the TMD's, and at most 1.05 x), the median over the cases of
the worst story's peak ratio and of the mean of the three, and the worst case.

The layers (:data:`TRIALS`):

* ``off-envelope``: alpha -> 0 in 0.1 s while a story's estimated peak drift so far
  exceeds 0.97 x the passive reference's (the TMD structure, the core's simulator,
  driven by a_g), back to 1 in 2 s below 0.9 x;
* ``off-envelope-truth``: the same on the true drifts (what a perfect estimate would do);
* ``track-truth``: instead of letting go, a regulator of the error to the passive
  reference, U = -K (x - x_ref) with the LQG's K, on the true states;
* ``frame-power``: U = 0 whenever the actuator's reaction would put power into the frame
  (U v_3 < 0, v_3 the estimated roof velocity);
* ``damper-power``: U = 0 whenever the actuator would put power into the damper's
  motion (U dx_4/dt > 0): a semi-active damper;
* ``harm``: the shipped governor (:class:`amdcosim_physics.HarmGovernor`, its defaults,
  on the UKF's drift estimates and the passive reference); for the MRSMC its own
  reference model, as the controller FMU's ``do_no_harm``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from amdcosim_physics import (GAIN_SETS, MRSMC, RESPONSE, Actuator, BoucWenUKF, HarmGovernor,
                              HarmSettings, ObserverSettings, PlantModel, PlantSimulator)
from amdcosim_physics.lqg import LQGController, LQGWeights, design_lqg
from amdcosim_physics.mpc import MPCController, MPCWeights
from amd_cosim.evaluation.protocol import STRIPES, role_records
from amd_cosim.records.intensity import scaled_pga
from amd_cosim.records.library import load_record

FORCE_LIMIT, STROKE_LIMIT, NOISE, DT = 1.0e6, 0.7, 0.05, 0.001
DRIFT = RESPONSE["interstory_drift"]
MEAS = RESPONSE["measured_acceleration"]
APPLIED = RESPONSE["actuator"].start
ACC = RESPONSE["abs_acceleration"]

#: trial name -> (law, layer); "tmd" is the reference every trial is divided by
TRIALS = {
    "tmd": ("tmd", None),
    "mrsmc": ("mrsmc", None), "lqg": ("lqg", None), "mpc": ("mpc", None),
    "mrsmc+harm": ("mrsmc", "harm"), "lqg+harm": ("lqg", "harm"), "mpc+harm": ("mpc", "harm"),
    "mrsmc+off-envelope": ("mrsmc", "off-envelope"), "lqg+off-envelope": ("lqg", "off-envelope"),
    "mrsmc+off-envelope-truth": ("mrsmc", "off-envelope-truth"),
    "lqg+off-envelope-truth": ("lqg", "off-envelope-truth"),
    "lqg+track-truth": ("lqg", "track-truth"),
    "mrsmc+frame-power": ("mrsmc", "frame-power"), "lqg+frame-power": ("lqg", "frame-power"),
    "mrsmc+damper-power": ("mrsmc", "damper-power"), "lqg+damper-power": ("lqg", "damper-power"),
}
DEFAULT_TRIALS = "tmd,mrsmc,lqg,mpc,mrsmc+harm,lqg+harm,mpc+harm"


def drifts(x) -> tuple[float, float, float]:
    return float(x[0]), float(x[1] - x[0]), float(x[2] - x[1])


class EnvelopeSwitch:
    """The ``off-envelope`` layers: alpha by the peak envelopes against the reference's."""

    def __init__(self, on=0.97, off=0.90, t_down=0.1, t_up=2.0, floor=0.002):
        self.on, self.off, self.t_down, self.t_up, self.floor = on, off, t_down, t_up, floor
        self.peak = np.zeros(3)
        self.ref_peak = np.zeros(3)
        self.alpha = 1.0

    def update(self, d, r, dt) -> float:
        np.maximum(self.peak, np.abs(d), out=self.peak)
        np.maximum(self.ref_peak, np.abs(r), out=self.ref_peak)
        rho = float(np.max(self.peak / np.maximum(self.ref_peak, self.floor)))
        if rho > self.on:
            self.alpha = max(0.0, self.alpha - dt / self.t_down)
        elif rho < self.off:
            self.alpha = min(1.0, self.alpha + dt / self.t_up)
        return self.alpha


def run(record_id: str, stripe: float, trial: str) -> dict:
    law_name, layer = TRIALS[trial]
    motion = load_record(record_id)
    a_g = motion.scaled_to(scaled_pga(motion, "sa", stripe)).on_grid(DT, motion.duration + 5.0)
    model = PlantModel.build(configuration="amd")
    stops = model._replace(damper=dataclasses.replace(model.damper, stroke_max=STROKE_LIMIT))
    sim = PlantSimulator(stops, noise_rms=NOISE, noise_seed=0,
                         actuator=Actuator(force_limit=FORCE_LIMIT))
    limits = dict(force_limit=FORCE_LIMIT, stroke_limit=STROKE_LIMIT)
    ukf = None
    if law_name == "mrsmc" or layer in ("harm", "off-envelope", "frame-power", "damper-power"):
        ukf = BoucWenUKF(stops, ObserverSettings(noise_rms=NOISE))
    if law_name == "mrsmc":
        law = MRSMC(model, GAIN_SETS["practical"], harm=HarmSettings() if layer == "harm" else None,
                    **limits)
    elif law_name == "lqg":
        law = LQGController(model, LQGWeights(), DT, **limits)
    elif law_name == "mpc":
        law = MPCController(model, MPCWeights(), DT, **limits)
    # the passive reference of the layers that need one (the MRSMC's governor has its own)
    ref = None
    if layer in ("off-envelope", "off-envelope-truth", "track-truth") or (
            layer == "harm" and law_name != "mrsmc"):
        ref = PlantSimulator(stops)
    gov = HarmGovernor() if layer == "harm" and law_name != "mrsmc" else None
    switch = EnvelopeSwitch() if layer and layer.startswith("off-envelope") else None
    K = design_lqg(model, LQGWeights(), DT).K[:8] if layer == "track-truth" else None
    n = len(a_g)
    peak, sq, acc = np.zeros(3), np.zeros(3), np.zeros(3)
    stroke = force = 0.0
    U = 0.0
    for k in range(n):
        sim.step(a_g[k], U, DT)
        r = sim.response
        d = r[DRIFT]
        np.maximum(peak, np.abs(d), out=peak)
        sq += d * d
        np.maximum(acc, np.abs(r[ACC][:3]), out=acc)
        stroke = max(stroke, abs(r[3]))
        force = max(force, abs(r[APPLIED]))
        if law_name == "tmd":
            continue
        y = r[MEAS]
        if ukf is not None:
            ukf.step(y, a_g[k], r[APPLIED], DT)
        if law_name == "mrsmc":
            p = ukf.parameters()
            U = law.step(ukf.x[:11], p["alpha"], p["k_3"], a_g[k], DT)
        else:
            U = law.step(y)
        if layer is None or (layer == "harm" and law_name == "mrsmc"):
            continue
        x = ukf.x if ukf is not None else None
        if ref is not None:
            ref.step(a_g[k], 0.0, DT)
        if layer == "harm":
            U *= gov.update(*drifts(x), *ref.response[DRIFT], DT)
        elif layer == "off-envelope":
            U *= switch.update(np.array(drifts(x)), ref.response[DRIFT], DT)
        elif layer == "off-envelope-truth":
            U *= switch.update(d, ref.response[DRIFT], DT)
        elif layer == "track-truth":
            if switch is None:
                switch = EnvelopeSwitch()
            a = switch.update(d, ref.response[DRIFT], DT)
            u_track = max(-FORCE_LIMIT, min(FORCE_LIMIT, -float(K @ (sim.x[:8] - ref.x[:8]))))
            U = a * U + (1.0 - a) * u_track
        elif layer == "frame-power" and U * x[6] < 0:
            U = 0.0
        elif layer == "damper-power" and U * x[7] > 0:
            U = 0.0
    return {"record": record_id, "stripe": stripe, "trial": trial, "peak": peak.tolist(),
            "rms": np.sqrt(sq / n).tolist(), "acc": acc.tolist(), "stroke": stroke,
            "force": force}


def _run(args):
    return run(*args)


def shares(results: list[dict], tmd: dict) -> dict:
    peak, rms, acc, worst, mean = [], [], [], [], []
    for r in results:
        t = tmd[(r["record"], r["stripe"])]
        p = np.array(r["peak"]) / np.array(t["peak"])
        peak.append(p.max())
        rms.append((np.array(r["rms"]) / np.array(t["rms"])).max())
        acc.append((np.array(r["acc"]) / np.array(t["acc"])).max())
        mean.append(p.mean())
        worst.append((p.max(), r["record"], r["stripe"]))
    peak, rms, acc = map(np.array, (peak, rms, acc))
    pct = lambda a, lim: 100.0 * float(np.mean(a <= lim))
    return {"cases": len(results), "peak": pct(peak, 1.0), "peak_105": pct(peak, 1.05),
            "rms": pct(rms, 1.0), "rms_105": pct(rms, 1.05), "acc": pct(acc, 1.0),
            "acc_105": pct(acc, 1.05), "median_worst": float(np.median(peak)),
            "median_mean": float(np.median(mean)), "worst": max(worst)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", default="training", choices=("training", "evaluation", "in-sample"))
    ap.add_argument("--every", type=int, default=5, help="every N-th record of the role")
    ap.add_argument("--stripes", default="0.1,0.35,0.7,1.4,2.7",
                    help="comma list of Sa(T1) multiples, or all (the protocol's nine)")
    ap.add_argument("--trials", default=DEFAULT_TRIALS,
                    help=f"comma list of {', '.join(TRIALS)}")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", help="also write every case's demands to this file")
    args = ap.parse_args(argv)
    if args.every < 1 or args.jobs < 1:
        ap.error("--every and --jobs must be >= 1")
    trials = args.trials.split(",")
    bad = [t for t in trials if t not in TRIALS]
    if bad:
        ap.error(f"--trials: {bad[0]!r} is not one of {', '.join(TRIALS)}")
    if "tmd" not in trials:
        trials.insert(0, "tmd")
    try:
        stripes = STRIPES if args.stripes == "all" else tuple(
            float(s) for s in args.stripes.split(","))
    except ValueError:
        ap.error(f"--stripes {args.stripes!r}: a comma list of numbers, or all")
    records = role_records(args.role)[::args.every]
    tasks = [(r, s, t) for t in trials for r in records for s in stripes]
    print(f"{len(tasks)} runs: {args.role} records every {args.every} ({len(records)}), "
          f"stripes {stripes}, trials {', '.join(trials)}")
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.jobs) as pool:
        results = list(pool.map(_run, tasks))
    tmd = {(r["record"], r["stripe"]): r for r in results if r["trial"] == "tmd"}
    print(f"{'trial':<26} {'cases':>5} {'peak<=1':>8} {'<=1.05':>7} {'RMS<=1':>7} {'<=1.05':>7} "
          f"{'acc<=1':>7} {'<=1.05':>7} {'med worst':>9} {'med mean':>8}  worst")
    for t in trials:
        if t == "tmd":
            continue
        s = shares([r for r in results if r["trial"] == t], tmd)
        w = s["worst"]
        print(f"{t:<26} {s['cases']:>5} {s['peak']:>7.1f}% {s['peak_105']:>6.1f}% "
              f"{s['rms']:>6.1f}% {s['rms_105']:>6.1f}% {s['acc']:>6.1f}% {s['acc_105']:>6.1f}% "
              f"{s['median_worst']:>9.3f} {s['median_mean']:>8.3f}  {w[0]:.3f} ({w[1]}, {w[2]:g})")
    print(f"{time.perf_counter() - t0:.0f} s wall")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f)


if __name__ == "__main__":
    main()
