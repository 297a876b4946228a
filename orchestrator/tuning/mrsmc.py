"""`amd-cosim tune`: search the MRSMC's gains under hard actuator limits, standing in for
the paper's "optimal parameter module in Simulink", and recommend only what holds up.

The search runs on the fast in-process cores with the true states (the oracle:
tuning the controller, not the estimator) over *cases*: each training record at
each stripe (``stripes``: Sa(T1) multiples of the risk protocol, ``--scale sa``;
None: every record at the scenario's PGA), with the plant's physical limits
(end-stops at the stroke limit, the actuator's force limit) and the controller's
hard limits. Its objective is the median and the worst case together,
J = (median_c J_c + max_c J_c) / 2 over the cases c (for one case J_c). The
command's default training set is the LQG's (:data:`.lqg.TRAINING_RECORDS`,
never a comparison record) at :data:`STRIPES`. A gain
set is rejected before it is simulated if its zero dynamics are unstable or
have a mode damped less than ``min_damping``, and after it if the run diverges,
never settles, hits the end-stops or holds a static force after the quake.

The best gains are then confirmed through the FMUs, with the UKF in the loop,
over the whole run. ``tune.json`` (the file ``--gains`` takes) is written only
if the confirmation beats the TMD on every story, peak and L2, within the
limits, settled and without static force, and the search's cases meet the risk
protocol's do-no-harm aim (with one case: it beats the TMD on every story; with
several: in at least :data:`CASE_SHARE` of them, and no story's peak or L2 drift
above :data:`CASE_BOUND` x the TMD's in any); otherwise the verdict and its reasons
go to ``tune_refused.json`` and the command exits non-zero.

The design is then *reported* on evaluation records (``evaluation``, the same
stripes and duration, true states, next to the start gains), records no search
has seen: their shares are never part of the objective or the verdict.
"""
from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from amdcosim_physics import (MRSMC, RESPONSE, Actuator, GainSet, ParameterError, PlantModel,
                              UnstableGainsError, control_authority, simulate)

from ..controllers.setup import ControllerChoice
from ..cosim.inprocess import closed_loop_inprocess
from ..records.intensity import scaled_pga
from ..evaluation.scenario import LATE_WINDOW_S, SETTLING_FRACTION, Scenario, run_scenario, settling_ratio

#: a gain set whose mean |U| over the last 20 s exceeds this share of its peak holds a static force
STATIC_FORCE_SHARE = 0.01
#: the aim (peak and L2 drift, peak floor acceleration below the TMD's on every story and floor)
#: is pursued with this margin below 1 (the confirmation with the UKF differs by a few 0.1 %)
#: and this weight on every ratio above 1 - margin
AIM_MARGIN, AIM_WEIGHT = 0.02, 10.0
#: Nelder-Mead's first simplex: steps in log a, log |b|, log C_c, w_1, w_2, log T_f, q_2
SIMPLEX_STEPS = [0.4, 0.4, 0.4, 0.2, 1.0, 0.4, 0.3]
#: the command's default stripes (Sa(T1) multiples of the protocol's reference, 8.777 m/s2):
#: the elastic range, the protocol's median and one above it (about ductility 1, 4 and 9
#: of the uncontrolled frame, protocol.STRIPE_DERIVATION)
STRIPES = (0.2, 0.7, 1.4)
#: with several cases, the verdict's do-no-harm aim (the risk protocol's): every story's
#: peak and L2 drift below the TMD's in at least this share of the cases ...
CASE_SHARE = 0.95
#: ... and at most this many times the TMD's in every case
CASE_BOUND = 1.05
_DRIFT, _ACC = RESPONSE["interstory_drift"], RESPONSE["abs_acceleration"]
_STOP = RESPONSE["actuator"].start + 1


def limited_plant(force_limit: float, stroke_limit: float) -> tuple[PlantModel, Actuator]:
    """The plant with end-stops at the stroke limit and its actuator's force limit."""
    model = PlantModel.build(configuration="amd")
    model = model._replace(damper=dataclasses.replace(model.damper, stroke_max=stroke_limit))
    return model, Actuator(force_limit=force_limit)


def _ratios(drift, acc, ref) -> dict:
    peak, l2 = np.max(np.abs(drift), axis=0), np.sqrt(np.sum(drift ** 2, axis=0))
    return {"peak_amd_over_tmd": (peak / ref["peak"]).tolist(),
            "l2_amd_over_tmd": (l2 / ref["l2"]).tolist(),
            "peak_acc_amd_over_tmd": (np.max(np.abs(acc), axis=0) / ref["acc"]).tolist()}


def violations(r: dict, force_limit: float, stroke_limit: float, min_damping: float) -> list[str]:
    """Why a run's outcome ``r`` must not be recommended (empty: admissible)."""
    out = []
    if r.get("diverged"):
        out.append("diverged")
    if not r.get("settled", True):
        out.append(f"never settles (drift oscillation in the last 20 % = "
                   f"{r['settling_ratio']:.2f} of the peak >= {SETTLING_FRACTION:g})")
    if r.get("peak_stroke_m", 0.0) > stroke_limit * (1 + 1e-9):
        out.append(f"peak stroke {r['peak_stroke_m']:.3f} m over the limit {stroke_limit:g} m")
    if r.get("peak_force_N", 0.0) > force_limit * (1 + 1e-9):
        out.append(f"peak force {r['peak_force_N'] / 1e3:.0f} kN over the limit "
                   f"{force_limit / 1e3:.0f} kN")
    if r.get("peak_endstop_force_N", 0.0) > 0:
        out.append(f"hits the end-stops (impact force {r['peak_endstop_force_N'] / 1e3:.0f} kN)")
    share = r.get("static_force_share")
    if share is not None and share >= STATIC_FORCE_SHARE:
        out.append(f"static force after the quake (mean |U| over the last {LATE_WINDOW_S:g} s = "
                   f"{100 * share:.2f} % of the peak)")
    if r.get("min_damping_ratio", 1.0) < min_damping:
        out.append(f"zero-dynamics damping ratio {r['min_damping_ratio']:.3f} < {min_damping:g}")
    for key in ("peak_amd_over_tmd", "l2_amd_over_tmd"):
        worse = [i + 1 for i, v in enumerate(r.get(key, [])) if not v < 1.0]
        if worse:
            out.append(f"{key.replace('_amd_over_tmd', '')} drift not below the TMD's on "
                       f"story {', '.join(map(str, worse))}")
    return out


def make_cases(records: list, stripes, pga: float, step: float, duration: float) -> list[dict]:
    """One case per record x stripe (``stripes`` None: each record at ``pga``), with its
    ground acceleration on the step grid, the seconds of the run after the record's end
    (``after_record_s``, negative if the run ends first) and the TMD's peak and L2 drifts
    and peak floor accelerations (the references of the ratios)."""
    n = int(round(duration / step))
    cases = []
    for rec in records:
        for stripe in (None,) if stripes is None else stripes:
            level = pga if stripe is None else scaled_pga(rec, "sa", stripe)
            a_g = rec.scaled_to(level).on_grid(step, duration)
            tmd = simulate(PlantModel.build(configuration="tmd"), a_g[:n], step)
            cases.append({"name": rec.name if stripe is None else f"{rec.name} @ {stripe:g}",
                          "a_g": a_g, "after_record_s": duration - rec.duration,
                          "ref": {"peak": np.max(np.abs(tmd[:, _DRIFT]), axis=0),
                                  "l2": np.sqrt(np.sum(tmd[:, _DRIFT] ** 2, axis=0)),
                                  "acc": np.max(np.abs(tmd[:, _ACC][:, :3]), axis=0)}})
    return cases


def run_case(g: GainSet, case: dict, force_limit: float, stroke_limit: float, step: float,
             n: int, late: int | None) -> dict:
    """One closed-loop run of gains ``g`` on ``case`` (true states, the limits in the plant and
    the controller): divergence, peak stroke, force and end-stop force, the ratios to the
    TMD's, and, where the run goes on for at least ``late`` steps after the record's end
    (the after-quake window), settling and static force."""
    plant, actuator = limited_plant(force_limit, stroke_limit)
    out = closed_loop_inprocess(plant, PlantModel.build(configuration="amd"), g, case["a_g"],
                                step, n, force_limit=force_limit, stroke_limit=stroke_limit,
                                stop_drift=1.0, actuator=actuator)
    r = out["response"][: out["steps"] + 1]
    U = r[:, RESPONSE["actuator"].start]
    res = {"record": case["name"], "diverged": out["steps"] < n,
           "peak_stroke_m": float(np.max(np.abs(r[:, 3]))),
           "peak_force_N": float(np.max(np.abs(out["U"]))),
           "peak_endstop_force_N": float(np.max(np.abs(r[:, _STOP]))),
           **_ratios(r[:, _DRIFT], r[:, _ACC][:, :3], case["ref"])}
    after = case.get("after_record_s", math.inf)
    if not res["diverged"] and late and after >= late * step:   # the after-quake part is in the run
        res["settling_ratio"] = settling_ratio(r[:, _DRIFT])
        res["settled"] = res["settling_ratio"] < SETTLING_FRACTION
        res["static_force_share"] = float(np.mean(np.abs(U[-late:]))
                                          / max(np.max(np.abs(U)), 1e-300))
    return res


_WORKER: dict = {}


def _worker_init(cases: list[dict], settings: dict) -> None:
    _WORKER["cases"], _WORKER["settings"] = cases, settings


def _worker_run(task: tuple) -> dict:
    g, i = task
    return run_case(g, _WORKER["cases"][i], **_WORKER["settings"])


class CaseRunner:
    """Runs a gain set on cases, here (``workers`` 1) or on a pool of worker processes that
    hold the cases from their start (only the gains and an index cross per run). The
    results come back in the cases' order, so the search is the same for any ``workers``."""

    def __init__(self, cases: list[dict], workers: int = 1, **settings):
        self.cases, self.settings = cases, settings
        self._pool = None
        if workers > 1:
            from concurrent.futures import ProcessPoolExecutor
            self._pool = ProcessPoolExecutor(workers, initializer=_worker_init,
                                             initargs=(cases, settings))

    def __call__(self, g: GainSet, indices) -> list[dict]:
        if self._pool is None:
            return [run_case(g, self.cases[i], **self.settings) for i in indices]
        return list(self._pool.map(_worker_run, [(g, i) for i in indices]))

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()


def harm_shares(runs: list[dict]) -> dict:
    """The protocol's do-no-harm shares over ``runs`` (each with the ratio lists of
    :func:`_ratios`): per case the largest story's peak and L2 ratio and the largest
    floor's acceleration ratio; the share of cases at most 1 and at most 1.05; the median
    and the worst of the peak ratio (with its case)."""
    if not runs:
        return {"cases": 0}
    peak = np.array([max(r["peak_amd_over_tmd"]) for r in runs])
    l2 = np.array([max(r["l2_amd_over_tmd"]) for r in runs])
    acc = np.array([max(r["peak_acc_amd_over_tmd"]) for r in runs])
    share = lambda a, lim: float(np.mean(a <= lim))
    w = int(np.argmax(peak))
    return {"cases": len(runs), "peak": share(peak, 1.0), "peak_105": share(peak, CASE_BOUND),
            "l2": share(l2, 1.0), "l2_105": share(l2, CASE_BOUND), "acc": share(acc, 1.0),
            "median_peak_ratio": float(np.median(peak)),
            "worst_peak_ratio": float(peak[w]), "worst_case": runs[w]["record"]}


def tune(scenario: Scenario, force_limit: float, stroke_limit: float, duration: float | None,
         max_evaluations: int, out_dir: Path, confirm: bool = True, fmu_dir=None,
         progress: bool = True, training: list | None = None,
         min_damping: float = 0.05, stripes=None, evaluation: list | None = None,
         workers: int = 1) -> dict:
    """Search, confirm, and write ``tune.json`` only for an admissible design (see the module).

    ``duration`` (s) of each training run, None: the scenario's whole duration;
    ``training`` a list of :class:`GroundMotion` (default: the scenario's record), each at
    every ``stripes`` Sa(T1) multiple (None: at the scenario's PGA); ``evaluation`` records
    the design is reported on (not searched on); ``workers`` processes run the cases (1:
    this one). The report has ``verdict``
    {"recommended": bool, "reasons": [...]} and ``evaluation`` (the shares of
    :func:`harm_shares` for the start and the best gains).
    """
    if not (force_limit > 0 and math.isfinite(force_limit)):
        raise ParameterError(f"--force-limit {force_limit!r}: must be a positive number (N)")
    if not (stroke_limit > 0 and math.isfinite(stroke_limit)):
        raise ParameterError(f"--stroke-limit {stroke_limit!r}: must be a positive number (m)")
    duration = scenario.duration if duration is None else duration
    if not (0 < duration <= scenario.duration):
        raise ParameterError(f"--tune-duration {duration!r}: must lie in (0, --duration]")
    if not 0 <= min_damping < 1:
        raise ParameterError(f"--min-damping {min_damping!r}: must lie in [0, 1)")
    if int(max_evaluations) < 1:
        raise ParameterError(f"--max-evaluations {max_evaluations!r}: must be >= 1")
    if int(workers) < 1:
        raise ParameterError(f"--workers {workers!r}: must be >= 1")
    if stripes is not None:
        stripes = tuple(float(s) for s in stripes)
        if not stripes or not all(math.isfinite(s) and 0 < s <= 10 for s in stripes):
            raise ParameterError(f"--stripes {','.join(map(str, stripes))}: Sa(T1) multiples "
                                 "in (0, 10]")
    step = scenario.step
    n = int(round(duration / step))
    records = training or [scenario.record]
    seen = {r.name for r in records}
    overlap = [r.name for r in evaluation or [] if r.name in seen]
    if overlap:
        raise ParameterError(f"--evaluation-records {overlap[0]}: also a training record; the "
                             "design is reported only on records the search never saw")
    cases = make_cases(records, stripes, scenario.pga, step, duration)
    checks = make_cases(evaluation or [], stripes, scenario.pga, step, duration)
    model = PlantModel.build(configuration="amd")
    start = scenario.mrsmc_gains
    history = []
    # settling and static force are judged only on runs of 40 s or more, and there only on
    # the cases whose run goes on for the 20 s window after the record ends
    late = int(round(LATE_WINDOW_S / step)) if duration >= 2 * LATE_WINDOW_S else None
    runner = CaseRunner(cases + checks, int(workers), force_limit=force_limit,
                        stroke_limit=stroke_limit, step=step, n=n, late=late)
    searched = range(len(cases))

    def gains_of(theta) -> GainSet:
        if np.array_equal(theta, theta0):
            return start                              # the start set exactly as given
        lag = start.T_f > 0                           # T_f and q2 are searched only with the lag
        return dataclasses.replace(
            start, a=math.exp(theta[0]), b=math.copysign(math.exp(theta[1]), start.b),
            C_c=math.exp(theta[2]), w1=theta[3], w2=theta[4],
            T_f=math.exp(theta[5]) if lag else 0.0, q2=theta[6] if lag else 0.0)

    def objective(theta) -> float:
        g = gains_of(theta)

        def rejected(J, why, zeta=None):
            history.append({"gains": dataclasses.asdict(g), "J": J, "admissible": False,
                            "violations": [why], "min_damping_ratio": zeta, "runs": []})
            return J
        try:
            if abs(control_authority(model, g)) < 1e-6:
                return rejected(100.0, "the control force has no effect on S")
            ctrl = MRSMC(model, g.validate(), min_damping=min_damping)
        except (UnstableGainsError, ParameterError) as exc:
            return rejected(100.0, f"refused by the controller: {exc}")
        zeta = min(m["damping_ratio"] for m in ctrl.modes)
        if zeta < min_damping:                             # the damping constraint
            return rejected(20.0 + 100.0 * (min_damping - zeta),
                            f"zero-dynamics damping ratio {zeta:.3f} < {min_damping:g}", zeta)
        runs = runner(g, searched)
        per_case = []
        for r in runs:
            r["min_damping_ratio"] = zeta
            if r["diverged"]:
                return 50.0
            pk, l2 = np.array(r["peak_amd_over_tmd"]), np.array(r["l2_amd_over_tmd"])
            acc = np.array(r["peak_acc_amd_over_tmd"])
            per_case.append(float(np.mean(0.5 * (pk + l2)) + 0.5 * np.mean(acc)
                                  + AIM_WEIGHT * np.sum(np.maximum(
                                      0.0, np.concatenate([pk, l2, acc]) - (1.0 - AIM_MARGIN)))))
        J = 0.5 * (float(np.median(per_case)) + max(per_case))
        bad = sorted({v for r in runs for v in violations(r, force_limit, stroke_limit, min_damping)
                      if "drift not below" not in v})
        J += 10.0 * len(bad)                           # hard constraints
        history.append({"gains": dataclasses.asdict(g), "J": J, "admissible": not bad,
                        "violations": bad, "min_damping_ratio": zeta, "runs": runs})
        if progress:
            print(f"\r  tune: {len(history):3d} runs, best J = {min(h['J'] for h in history):.4f}",
                  end="", file=sys.stderr, flush=True)
        return J

    theta0 = np.array([math.log(start.a), math.log(abs(start.b)), math.log(start.C_c), start.w1,
                       start.w2, math.log(start.T_f) if start.T_f > 0 else 0.0, start.q2])
    simplex = theta0 + np.vstack([np.zeros(7), np.diag(SIMPLEX_STEPS)])
    t0 = time.perf_counter()
    try:
        res = minimize(objective, theta0, method="Nelder-Mead",
                       options={"maxfev": int(max_evaluations), "xatol": 1e-3, "fatol": 1e-4,
                                "initial_simplex": simplex})
        search_wall = time.perf_counter() - t0
        admissible = [h for h in history if h["admissible"]]
        best = min(admissible or history, key=lambda h: h["J"]) if history else None
        shown = None
        if best is not None and checks:
            shown = evaluation_report(evaluation, checks, runner, range(len(cases), len(
                cases) + len(checks)), start, GainSet(**best["gains"]))
    finally:
        runner.close()
    if progress:
        print(file=sys.stderr)
    report = {"limits": {"force_limit_N": force_limit, "stroke_limit_m": stroke_limit},
              "min_damping_ratio": min_damping, "tune_duration_s": duration,
              "training_records": [r.name for r in records],
              "stripes": None if stripes is None else list(stripes),
              "training_cases": [c["name"] for c in cases],
              "start_gains": dataclasses.asdict(start), "evaluations": len(history),
              "search_wall_s": search_wall, "workers": int(workers),
              "objective": "(median + max)/2 over the cases of: mean over stories of "
                           "(peak/peak_TMD + L2/L2_TMD)/2 + mean over floors of "
                           f"peak_acc/peak_acc_TMD / 2 + {AIM_WEIGHT:g} x every such ratio's "
                           f"excess over {1 - AIM_MARGIN:g}; true states; +10 per violated "
                           "hard constraint",
              "best": best, "scipy_message": str(res.message)}
    reasons = ["no gain set could be evaluated"] if best is None else list(best["violations"])
    if best is not None and not best["admissible"]:
        reasons.insert(0, "no evaluated gain set met the hard constraints")
    if best is not None:
        reasons += harm_reasons(best["runs"], force_limit, stroke_limit, min_damping)
    if shown is not None:
        report["evaluation"] = shown
    if confirm and best is not None and not reasons:
        sc = dataclasses.replace(scenario, force_limit=force_limit, stroke_limit=stroke_limit,
                                 faults=[], controller=ControllerChoice("mrsmc", "tuned",
                                                                        GainSet(**best["gains"])))
        kw = {} if fmu_dir is None else {"fmu_dir": fmu_dir}
        try:
            m = run_scenario(sc, ["none", "tmd", "amd"], out_dir / "confirm", progress=progress,
                             **kw)
        except Exception as exc:                   # the search is kept, the design refused
            m = None
            reasons.append(f"confirmation through the FMUs failed: {exc}")
    if confirm and best is not None and not reasons:
        amd = m["runs"]["amd"]
        t3 = m.get("table3") or []
        outcome = {**amd, "min_damping_ratio": best["min_damping_ratio"],
                   "peak_amd_over_tmd": [r["peak_amd_over_tmd"] for r in t3],
                   "l2_amd_over_tmd": [r["l2_amd_over_tmd"] for r in t3]}
        if scenario.duration >= 2 * LATE_WINDOW_S:
            outcome["static_force_share"] = (amd["mean_abs_force_last_20s_N"]
                                             / max(amd["peak_applied_force_N"], 1e-300))
        else:                                      # too short to judge settling
            outcome.pop("settled", None)
        report["confirmation"] = {"table3": t3, "amd": amd, "folder": "confirm"}
        reasons += [f"confirmation through the FMUs: {v}" for v in
                    violations(outcome, force_limit, stroke_limit, min_damping)]
    report["verdict"] = {"recommended": not reasons, "confirmed": bool(confirm and not reasons),
                         "reasons": reasons}
    out_dir.mkdir(parents=True, exist_ok=True)
    good, refused = out_dir / "tune.json", out_dir / "tune_refused.json"
    for stale in (good, refused):
        stale.unlink(missing_ok=True)
    (good if not reasons else refused).write_text(json.dumps(report, indent=2))
    return report


def harm_reasons(runs: list[dict], force_limit: float, stroke_limit: float,
                 min_damping: float) -> list[str]:
    """The verdict's do-no-harm reasons on the search's cases (module doc): with one case,
    each story whose drift is not below the TMD's; with several, the cases above
    CASE_BOUND and, if fewer than CASE_SHARE beat the TMD on every story, the count and the
    first five that do not."""
    drift = {r["record"]: [v for v in violations(r, force_limit, stroke_limit, min_damping)
                           if "drift not" in v] for r in runs}
    if len(runs) == 1:
        return [f"{name} (search): {v}" for name, vs in drift.items() for v in vs]
    out = []
    for r in runs:
        worst = max(r["peak_amd_over_tmd"] + r["l2_amd_over_tmd"])
        if worst > CASE_BOUND:
            out.append(f"{r['record']} (search): a story's drift {worst:.3f} x the TMD's, "
                       f"above {CASE_BOUND:g}")
    losing = [name for name, vs in drift.items() if vs]
    if len(runs) - len(losing) < CASE_SHARE * len(runs):
        out.append(f"beats the TMD on every story (peak and L2) in {len(runs) - len(losing)} of "
                   f"{len(runs)} training cases, fewer than {100 * CASE_SHARE:g} %")
        out += [f"{name} (search): {v}" for name in losing[:5] for v in drift[name]]
    return out


def evaluation_report(records: list, cases: list[dict], runner: CaseRunner, indices,
                      start: GainSet, best: GainSet) -> dict:
    """The start and the best gains on the evaluation ``cases`` (records never searched
    on; the search's stripes and duration, true states): their :func:`harm_shares` and
    every case's ratios."""
    out = {"records": [r.name for r in records], "cases": [c["name"] for c in cases]}
    for label, g in (("start", start), ("best", best)):
        runs = runner(g, indices)
        out[label] = {"shares": harm_shares(runs), "runs": runs}
    return out


def load_tuned_gains(path: Path) -> GainSet:
    try:
        data = json.loads(Path(path).read_text())
        if not data.get("verdict", {}).get("recommended", False):
            raise ValueError("its verdict is not 'recommended'")
        return GainSet(**data["best"]["gains"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ParameterError(f"--gains {path}: not a tune.json with best.gains ({exc})") from None


def default_evaluation_records() -> tuple[str, ...]:
    """The command's default evaluation records: every 6th of the risk protocol's
    evaluation role (9 of its 54 near-field components, the fraction docs/benchmark.md
    measures), none of them a training record of any shipped design."""
    from ..evaluation.protocol import role_records
    return tuple(role_records("evaluation")[::6])


def split_ids(value: str | None, default) -> tuple[str, ...]:
    """A comma list of record ids (None: ``default``; ``none``: no records)."""
    if value is None:
        return tuple(default)
    if value.strip() == "none":
        return ()
    return tuple(r.strip() for r in value.split(",") if r.strip())


def cmd_tune_mrsmc(args, scenario: Scenario) -> int:
    """``amd-cosim tune`` (``--controller mrsmc``): search, confirm, verdict; exit 1 if refused."""
    from ..reporting.outdir import result_folder
    from ..records.library import load_record
    from .lqg import TRAINING_RECORDS
    training = [load_record(r) for r in split_ids(args.training_records, TRAINING_RECORDS)]
    evaluation = [load_record(r) for r in split_ids(args.evaluation_records,
                                                    default_evaluation_records())]
    stripes = None if args.stripes == "pga" else (
        STRIPES if args.stripes is None else tuple(float(v) for v in args.stripes.split(",")))
    with result_folder(Path(args.out) if args.out else Path("results") / f"{scenario.name}_tune",
                       args.overwrite) as (tmp, out):
        report = tune(scenario, args.force_limit, args.stroke_limit, args.tune_duration,
                      args.max_evaluations, tmp, confirm=not args.no_confirm,
                      fmu_dir=Path(args.fmus), progress=not args.quiet, training=training,
                      min_damping=args.min_damping, stripes=stripes, evaluation=evaluation,
                      workers=args.workers)
        confirmation = (json.loads((tmp / "confirm" / "metrics.json").read_text())
                        if "confirmation" in report else None)
    b = report["best"]
    if b is not None:
        g = b["gains"]
        print(f"best gains ({report['evaluations']} runs, {report['search_wall_s']:.0f} s): "
              + ", ".join(f"{k} = {g[k]:.4g}"
                          for k in ("C_c", "a", "b", "w1", "w2", "T_w", "T_f", "q2"))
              + f"; J = {b['J']:.4f} (true states, {report['tune_duration_s']:g} s of "
              f"{', '.join(report['training_records'])}"
              + ("" if report["stripes"] is None else
                 f" at Sa(T1) x {', '.join(f'{v:g}' for v in report['stripes'])}")
              + f"), zero-dynamics damping ratio >= {b['min_damping_ratio']:.3f}")
    if "evaluation" in report:
        e = report["evaluation"]
        print(f"on {len(e['records'])} evaluation records never searched on ({len(e['cases'])} "
              "cases, true states; share of cases where every story's drift is at most the "
              "TMD's):")
        for label in ("start", "best"):
            h = e[label]["shares"]
            print(f"  {label:<5}  peak {100 * h['peak']:5.1f} % (<= 1.05 x: "
                  f"{100 * h['peak_105']:5.1f} %), L2 {100 * h['l2']:5.1f} % (<= 1.05 x: "
                  f"{100 * h['l2_105']:5.1f} %), floor acc. {100 * h['acc']:5.1f} %; median "
                  f"worst-story peak {h['median_peak_ratio']:.3f}, worst "
                  f"{h['worst_peak_ratio']:.3f} ({h['worst_case']})")
    if confirmation is not None:
        from ..reporting.console import print_summary
        print(f"confirmed through the FMUs with the UKF over the whole run ({out}/confirm/):")
        print_summary(confirmation)
    v = report["verdict"]
    if not v["recommended"]:
        print(f"NOT recommended (written to {out}/tune_refused.json, no tune.json):")
        for r in v["reasons"]:
            print(f"  - {r}")
        return 1
    print(f"written to {out}/tune.json (run with --gains {out}/tune.json)"
          + ("" if v["confirmed"] else "; NOT confirmed through the FMUs (--no-confirm)"))
    return 0
