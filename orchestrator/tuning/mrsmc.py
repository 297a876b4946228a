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
from pathlib import Path

import numpy as np

from amdcosim_physics import (MRSMC, RESPONSE, Actuator, GainSet, ParameterError, PlantModel,
                              UnstableGainsError, control_authority)

from ..controllers.setup import ControllerChoice
from ..cosim.inprocess import closed_loop_inprocess
from ..evaluation.scenario import LATE_WINDOW_S, Scenario, run_scenario
from .cases import (AIM_MARGIN, AIM_WEIGHT, CASE_BOUND, CASE_SHARE, OBJECTIVE_TEXT,  # noqa: F401
                    STATIC_FORCE_SHARE, STRIPES, CaseRunner, case_criterion, check_search_options,
                    check_stripes,
                    default_evaluation_records, evaluation_report, hard_violations, harm_reasons,
                    harm_shares, make_cases, nelder_mead, parse_stripes, print_verdict,
                    range_objective, ratios, run_outcome, split_ids, training_shares, violations)

#: Nelder-Mead's first simplex: steps in log a, log |b|, log C_c, w_1, w_2, log T_f, q_2
SIMPLEX_STEPS = [0.4, 0.4, 0.4, 0.2, 1.0, 0.4, 0.3]


def limited_plant(force_limit: float, stroke_limit: float) -> tuple[PlantModel, Actuator]:
    """The plant with end-stops at the stroke limit and its actuator's force limit."""
    model = PlantModel.build(configuration="amd")
    model = model._replace(damper=dataclasses.replace(model.damper, stroke_max=stroke_limit))
    return model, Actuator(force_limit=force_limit)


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
    return run_outcome(case, out, n, step, late)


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
    duration = check_search_options(scenario, force_limit, stroke_limit, duration,
                                    max_evaluations, workers)
    if not 0 <= min_damping < 1:
        raise ParameterError(f"--min-damping {min_damping!r}: must lie in [0, 1)")
    stripes = check_stripes(stripes)
    step = scenario.step
    n = int(round(duration / step))
    records = training or [scenario.record]
    seen = {r.name for r in records}
    overlap = [r.name for r in evaluation or [] if r.name in seen]
    if overlap:
        raise ParameterError(f"--evaluation-records {overlap[0]}: also a training record; the "
                             "design is reported only on records the search never saw")
    cases = make_cases(records, stripes, scenario.pga, step, duration, stroke_limit)
    checks = make_cases(evaluation or [], stripes, scenario.pga, step, duration, stroke_limit)
    model = PlantModel.build(configuration="amd")
    start = scenario.mrsmc_gains
    history = []
    # settling and static force are judged only on runs of 40 s or more, and there only on
    # the cases whose run goes on for the 20 s window after the record ends
    late = int(round(LATE_WINDOW_S / step)) if duration >= 2 * LATE_WINDOW_S else None
    runner = CaseRunner(run_case, cases + checks, int(workers), force_limit=force_limit,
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
        for r in runs:
            r["min_damping_ratio"] = zeta
            if r["diverged"]:
                return 50.0
        J = range_objective(runs)
        bad = hard_violations(runs, force_limit, stroke_limit, min_damping)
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
    try:
        res, search_wall, best = nelder_mead(objective, theta0, simplex, max_evaluations, history)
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
              "objective": OBJECTIVE_TEXT + "; true states; +10 per violated hard constraint",
              "best": best, "scipy_message": str(res.message),
              "training_shares": training_shares(history, best)}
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


def load_tuned_gains(path: Path) -> GainSet:
    try:
        data = json.loads(Path(path).read_text())
        if not data.get("verdict", {}).get("recommended", False):
            raise ValueError("its verdict is not 'recommended'")
        return GainSet(**data["best"]["gains"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ParameterError(f"--gains {path}: not a tune.json with best.gains ({exc})") from None


def cmd_tune_mrsmc(args, scenario: Scenario) -> int:
    """``amd-cosim tune`` (``--controller mrsmc``): search, confirm, verdict; exit 1 if refused."""
    from ..reporting.outdir import result_folder
    from ..records.library import load_record
    from .lqg import TRAINING_RECORDS
    training = [load_record(r) for r in split_ids(args.training_records, TRAINING_RECORDS)]
    evaluation = [load_record(r) for r in split_ids(args.evaluation_records,
                                                    default_evaluation_records())]
    stripes = parse_stripes(args.stripes)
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
    return print_verdict(report, confirmation, out, " with the UKF", "--gains")
