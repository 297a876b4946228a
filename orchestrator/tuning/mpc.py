"""`amd-cosim tune --controller mpc`: the constrained MPC's weights over the range.

The search runs in-process on the physics core over *cases* (:mod:`.cases`): each training
record (default: the LQG's nine, :data:`.lqg.TRAINING_RECORDS`, never a comparison record)
at each stripe (default :data:`.cases.STRIPES`, Sa(T1) multiples of the risk protocol's
reference; ``pga``: each record at the scenario's PGA), over ``duration`` s (default the
scenario's whole ``--duration``). Each case is the loop the MPC FMU closes: the plant with
end-stops at the stroke limit and the actuator's force limit, the four accelerometers with
the scenario's sensor noise (the plant's seed 0), and the MPC on its own Kalman filter
(:class:`amdcosim_physics.MPCController`: the QP with the force and stroke limits as
constraints). The TMD of each case has the same end-stops.

Searched (Nelder-Mead, from the shipped ``default`` design, :class:`MPCWeights`): log10 of
the three drift weights, the acceleration weight and the stroke weight, and the design
stiffness ratio (linear, clipped to [0.5, 1]). Every other parameter (horizon, control
period, slack weight, force rate, the filter's noise model) stays the default's or what
``--set controller.NAME=VALUE`` gives (:data:`FIXED`). Objective, the MRSMC's over the
range: J = (median + max)/2 over the cases of :func:`.cases.case_criterion`, + 10 per hard
constraint broken on any case (divergence, the stroke or the force over its limit, an
end-stop impact, and, where the run goes on 20 s past the record, no settling or a static
force afterwards); a design that diverges on a case scores 50.

The verdict (``tune.json`` only if it holds, else ``tune_refused.json`` and exit 1): no hard
constraint broken; the risk protocol's do-no-harm aim on the search's cases
(:func:`.cases.harm_reasons`: every story's peak and L2 drift below the TMD's in at least
95 % of them, and at most 1.05 x in all); and, unless ``--no-confirm``, the design through
the FMUs on ``--record`` over the whole run (none, tmd, amd): every story's peak and L2
drift below the TMD's, within the stroke limit, no end-stop impact, no safe mode. The
design is *reported* on evaluation records next to the default (default: every 6th of the
protocol's evaluation records), never searched on.
"""
from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

from amdcosim_physics import Actuator, MPCController, MPCWeights, ParameterError, PlantModel

from ..controllers.setup import ControllerChoice, EstimatorOptions
from ..cosim.inprocess import measured_loop_inprocess
from ..evaluation.scenario import LATE_WINDOW_S, Scenario, run_scenario
from .cases import (OBJECTIVE_TEXT, CaseRunner, check_search_options, check_stripes,
                    default_evaluation_records, evaluation_report, hard_violations, harm_reasons, make_cases, nelder_mead,
                    parse_stripes, print_verdict, range_objective, run_outcome, split_ids,
                    training_shares)
from .lqg import COMPARISON_RECORDS, TRAINING_RECORDS, plant_model

#: the searched weights (log10), then the design stiffness ratio (linear, clipped)
TUNED = ("drift_weight_1", "drift_weight_2", "drift_weight_3", "acceleration_weight",
         "stroke_weight", "design_stiffness_ratio")
#: searched on a linear scale, clipped to [low, 1]
LINEAR = {"design_stiffness_ratio": 0.5}
#: Nelder-Mead's first simplex: a factor of about 3 on each weight, -0.1 on the ratio
SIMPLEX_STEPS = {"design_stiffness_ratio": -0.1}
LOG_STEP = 0.5
#: the design parameters a --set may fix for the search and its confirmation
FIXED = ("force_weight", "force_rate_weight", "ground_intensity", "ground_filter_frequency",
         "ground_filter_damping", "control_period", "horizon", "block", "stroke_margin",
         "slack_weight", "force_rise_time", "max_iterations")
_INTEGER = ("horizon", "block", "max_iterations")


def run_case(weights: MPCWeights, case: dict, force_limit: float, stroke_limit: float,
             step: float, n: int, late: int | None, noise_rms: float) -> dict:
    """One closed-loop run of the MPC ``weights`` on ``case``: the plant with end-stops at
    the stroke limit and the actuator's force limit, the noisy accelerometers (seed 0), the
    MPC on its Kalman filter; :func:`.cases.run_outcome` and the QP's failed solves."""
    ctrl = MPCController(PlantModel.build(configuration="amd"), weights, step, force_limit,
                         stroke_limit)
    out = measured_loop_inprocess(plant_model("amd", stroke_limit), ctrl, case["a_g"], step, n,
                                  noise_rms=noise_rms, stop_drift=1.0,
                                  actuator=Actuator(force_limit=force_limit))
    res = run_outcome(case, out, n, step, late)
    res["failed_solves"] = int(ctrl.failed_solves)
    return res


def fixed_parameters(scenario: Scenario) -> dict:
    """The fixed design parameters the scenario's ``--set controller.NAME`` gives."""
    out = {}
    for k, v in scenario.sets.get("controller", {}).items():
        if k in FIXED:
            out[k] = int(float(v)) if k in _INTEGER else float(v)
    return out


def tune_mpc(scenario: Scenario, force_limit: float, stroke_limit: float, duration: float | None,
             max_evaluations: int, out_dir: Path, confirm: bool = True, fmu_dir=None,
             progress: bool = True, training: list | None = None, stripes=None,
             evaluation: list | None = None, workers: int = 1) -> dict:
    """Search, verdict, confirmation (the module doc); ``training`` and ``evaluation`` lists of
    :class:`GroundMotion`, ``stripes`` Sa(T1) multiples (None: each record at the scenario's
    PGA). Returns the report written to ``tune.json`` or ``tune_refused.json``."""
    duration = check_search_options(scenario, force_limit, stroke_limit, duration,
                                    max_evaluations, workers)
    stripes = check_stripes(stripes)
    records = list(training or [])
    if not records:
        raise ParameterError("--training-records: give at least one record")
    bad = [r.name for r in records + list(evaluation or []) if r.name in COMPARISON_RECORDS]
    if bad:
        raise ParameterError(f"--training-records {bad[0]}: a comparison record, never used "
                             "for the search")
    seen = {r.name for r in records}
    overlap = [r.name for r in evaluation or [] if r.name in seen]
    if overlap:
        raise ParameterError(f"--evaluation-records {overlap[0]}: also a training record; the "
                             "design is reported only on records the search never saw")
    if scenario.record.name in seen:
        raise ParameterError(f"--training-records {scenario.record.name}: the record the design "
                             "is confirmed on (--record), never used for the search")
    start = dataclasses.replace(MPCWeights(noise_rms=scenario.estimator.noise_rms),
                                **fixed_parameters(scenario)).validate()
    # the start design as the controller builds it (a fixed parameter it refuses, e.g. a
    # stroke margin beyond the limit, is an error here, before any run)
    MPCController(PlantModel.build(configuration="amd"), start, scenario.step, force_limit,
                  stroke_limit)
    step = scenario.step
    n = int(round(duration / step))
    cases = make_cases(records, stripes, scenario.pga, step, duration, stroke_limit)
    checks = make_cases(evaluation or [], stripes, scenario.pga, step, duration, stroke_limit)
    late = int(round(LATE_WINDOW_S / step)) if duration >= 2 * LATE_WINDOW_S else None
    runner = CaseRunner(run_case, cases + checks, int(workers), force_limit=force_limit,
                        stroke_limit=stroke_limit, step=step, n=n, late=late,
                        noise_rms=scenario.estimator.noise_rms)
    history = []

    def weights_of(theta) -> MPCWeights:
        if np.array_equal(theta, theta0):
            return start                          # the start design exactly as given
        return dataclasses.replace(start, **{
            k: float(np.clip(t, LINEAR[k], 1.0)) if k in LINEAR else 10.0 ** float(t)
            for k, t in zip(TUNED, theta)})

    def objective(theta) -> float:
        w = weights_of(theta)
        entry = {"parameters": {k: getattr(w, k) for k in TUNED}}
        try:                                   # designed once here: refused before any run
            MPCController(PlantModel.build(configuration="amd"), w.validate(), step,
                          force_limit, stroke_limit)
        except (ParameterError, ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
            history.append({**entry, "J": 100.0, "admissible": False,
                            "violations": [f"refused by the controller: {exc}"], "runs": []})
            return 100.0
        runs = runner(w, range(len(cases)))
        bad = hard_violations(runs, force_limit, stroke_limit)
        J = (50.0 if any(r["diverged"] for r in runs) else range_objective(runs)) + 10.0 * len(bad)
        history.append({**entry, "J": J, "admissible": not bad, "violations": bad, "runs": runs})
        if progress:
            print(f"\r  tune mpc: {len(history):3d} designs, best J = "
                  f"{min(h['J'] for h in history):.4f}", end="", file=sys.stderr, flush=True)
        return J

    theta0 = np.array([getattr(start, k) if k in LINEAR else math.log10(getattr(start, k))
                       for k in TUNED])
    simplex = theta0 + np.vstack([np.zeros(len(TUNED)),
                                  np.diag([SIMPLEX_STEPS.get(k, LOG_STEP) for k in TUNED])])
    try:
        res, search_wall, best = nelder_mead(objective, theta0, simplex, max_evaluations, history)
        best_weights = dataclasses.replace(start, **best["parameters"])
        shown = None
        if checks:
            shown = evaluation_report(evaluation, checks, runner,
                                      range(len(cases), len(cases) + len(checks)), start,
                                      best_weights)
    finally:
        runner.close()
    if progress:
        print(file=sys.stderr)
    parameters = {**best["parameters"], **fixed_parameters(scenario)}
    report = {"controller": "mpc",
              "limits": {"force_limit_N": force_limit, "stroke_limit_m": stroke_limit},
              "tune_duration_s": duration, "training_records": [r.name for r in records],
              "stripes": None if stripes is None else list(stripes),
              "training_cases": [c["name"] for c in cases],
              "start_parameters": {k: getattr(start, k) for k in TUNED},
              "evaluations": len(history), "search_wall_s": search_wall, "workers": int(workers),
              "objective": OBJECTIVE_TEXT + "; the MPC on its Kalman filter and the noisy "
                           "accelerometers; +10 per violated hard constraint",
              "best": {**best, "parameters": parameters}, "scipy_message": str(res.message),
              "training_shares": training_shares(history, best)}
    reasons = list(best["violations"])
    if not best["admissible"]:
        reasons.insert(0, "no evaluated design met the hard constraints")
    reasons += harm_reasons(best["runs"], force_limit, stroke_limit, 0.0)
    if shown is not None:
        report["evaluation"] = shown
    out_dir.mkdir(parents=True, exist_ok=True)
    good, refused = out_dir / "tune.json", out_dir / "tune_refused.json"
    candidate = out_dir / "candidate.json"
    for stale in (good, refused, candidate):
        stale.unlink(missing_ok=True)
    if confirm and not reasons:
        # the FMU's parameters of the design, for --gains (no verdict in it yet)
        candidate.write_text(json.dumps({"controller": "mpc", "best": {"parameters": parameters}}))
        reasons += confirm_mpc(scenario, candidate, force_limit, stroke_limit, out_dir, fmu_dir,
                               progress, report)
        candidate.unlink()
    report["verdict"] = {"recommended": not reasons, "confirmed": bool(confirm and not reasons),
                         "reasons": reasons}
    (good if not reasons else refused).write_text(json.dumps(report, indent=2))
    return report


def confirm_mpc(scenario: Scenario, gains: Path, force_limit: float, stroke_limit: float,
                out_dir: Path, fmu_dir, progress: bool, report: dict) -> list[str]:
    """The design through the FMUs on the scenario's record over its whole run (none, tmd,
    amd with the MPC): the reasons it fails there (empty: confirmed); ``report`` gets the
    confirmation's Table 3 and demands."""
    sc = dataclasses.replace(scenario, force_limit=force_limit, stroke_limit=stroke_limit,
                             faults=[], controller=ControllerChoice("mpc", str(gains)),
                             estimator=EstimatorOptions(noise_rms=scenario.estimator.noise_rms))
    kw = {} if fmu_dir is None else {"fmu_dir": fmu_dir}
    try:
        m = run_scenario(sc, ["none", "tmd", "amd"], out_dir / "confirm", progress=progress, **kw)
    except Exception as exc:                       # the search is kept, the design refused
        return [f"confirmation through the FMUs failed: {exc}"]
    t3 = m.get("table3") or []
    amd = m["runs"]["amd"]
    out = [f"confirmation through the FMUs: story {r['story']} "
           f"{k.replace('_amd_over_tmd', '')} drift {100 * r[k]:.1f} % of the TMD's"
           for r in t3 for k in ("peak_amd_over_tmd", "l2_amd_over_tmd") if not r[k] < 1.0]
    if amd.get("peak_stroke_m", math.inf) > stroke_limit * (1 + 1e-9):
        out.append(f"confirmation through the FMUs: peak stroke {amd['peak_stroke_m']:.3f} m "
                   f"> {stroke_limit:g} m")
    if amd.get("peak_endstop_force_N", 0.0) > 0:
        out.append("confirmation through the FMUs: hits the end-stops")
    if amd.get("diverged"):
        out.append("confirmation through the FMUs: the run diverged")
    if amd.get("safe_mode"):
        out.append(f"confirmation through the FMUs: the MPC went to its safe mode at "
                   f"{amd.get('safe_mode_at_s')} s ({amd.get('safe_mode_reason')})")
    report["confirmation"] = {"record": scenario.record.name, "table3": t3,
                              "peak_force_N": amd.get("peak_force_N"),
                              "peak_stroke_m": amd.get("peak_stroke_m"), "folder": "confirm"}
    return out


def cmd_tune_mpc(args, scenario: Scenario) -> int:
    """``amd-cosim tune --controller mpc``: search, verdict, confirmation; exit 1 if refused."""
    from ..reporting.outdir import result_folder
    from ..records.library import load_record
    training = [load_record(r) for r in split_ids(args.training_records, TRAINING_RECORDS)]
    evaluation = [load_record(r) for r in split_ids(args.evaluation_records,
                                                    default_evaluation_records())]
    default_out = Path("results") / f"{scenario.name}_tune_mpc"
    with result_folder(Path(args.out) if args.out else default_out, args.overwrite) as (tmp, out):
        report = tune_mpc(scenario, args.force_limit, args.stroke_limit, args.tune_duration,
                          args.max_evaluations, tmp, confirm=not args.no_confirm,
                          fmu_dir=Path(args.fmus), progress=not args.quiet, training=training,
                          stripes=parse_stripes(args.stripes), evaluation=evaluation,
                          workers=args.workers)
        confirmation = (json.loads((tmp / "confirm" / "metrics.json").read_text())
                        if "confirmation" in report else None)
    b = report["best"]
    p = b["parameters"]
    print(f"best MPC weights ({report['evaluations']} designs, {report['search_wall_s']:.0f} s, "
          f"{len(report['training_cases'])} cases of {', '.join(report['training_records'])}"
          + ("" if report["stripes"] is None else
             f" at Sa(T1) x {', '.join(f'{v:g}' for v in report['stripes'])}")
          + "): " + ", ".join(f"{k} = {p[k]:.4g}" for k in TUNED) + f"; J = {b['J']:.4f}")
    return print_verdict(report, confirmation, out, "", "--controller mpc --gains")
