"""What every tune over the range shares: its cases, their runs on a pool, the per-case
criterion, the do-no-harm shares and the verdict's reasons.

A *case* is one training (or evaluation) record at one stripe (an Sa(T1) multiple of
the risk protocol's reference, ``--scale sa``; or, without stripes, at the scenario's
PGA), on the step grid, with the TMD's peak and L2 drifts and peak floor accelerations
as the references of its ratios. The TMD is the same mass left passive with the same
end-stops at the stroke limit as the controlled plant (U = 0 in ``amd`` is the TMD bit for
bit, docs/benchmark.md). A design is judged on every case by :func:`case_criterion`, and
the search's objective is the median and the worst case together, J = (median_c J_c +
max_c J_c) / 2. Its verdict (:func:`harm_reasons`) is the protocol's do-no-harm aim; the
evaluation records (:func:`evaluation_report`) are reported, never searched on.

The controller's own module gives the run of one design on one case (a module-level
function, so that a pool of processes can call it): :func:`.mrsmc.run_case` (true
states), :func:`.mpc.run_case` (the MPC on its own Kalman filter and the noisy
accelerometers).
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from amdcosim_physics import RESPONSE, PlantModel, simulate

from ..records.intensity import scaled_pga
from ..evaluation.scenario import LATE_WINDOW_S, SETTLING_FRACTION, settling_ratio

#: a design whose mean U over the last 20 s exceeds this share of its peak |U| holds a static force
STATIC_FORCE_SHARE = 0.01
#: the aim (peak and L2 drift, peak floor acceleration below the TMD's on every story and
#: floor) is pursued with this margin below 1 and this weight on every ratio above 1 - margin
AIM_MARGIN, AIM_WEIGHT = 0.02, 10.0
#: the default stripes (Sa(T1) multiples of the protocol's reference, 8.777 m/s2): the
#: elastic range, the protocol's median and one above it (about ductility 1, 4 and 9 of
#: the uncontrolled frame, protocol.STRIPE_DERIVATION)
STRIPES = (0.2, 0.7, 1.4)
#: with several cases, the verdict's do-no-harm aim (the risk protocol's): every story's
#: peak and L2 drift below the TMD's in at least this share of the cases ...
CASE_SHARE = 0.95
#: ... and at most this many times the TMD's in every case
CASE_BOUND = 1.05
_DRIFT, _ACC = RESPONSE["interstory_drift"], RESPONSE["abs_acceleration"]
_APPLIED = RESPONSE["actuator"].start
_STOP = _APPLIED + 1


def passive_plant(stroke_limit: float | None) -> PlantModel:
    """The TMD (U = 0) with end-stops at ``stroke_limit`` (None: without end-stops)."""
    model = PlantModel.build(configuration="tmd")
    if stroke_limit is None:
        return model
    return model._replace(damper=dataclasses.replace(model.damper, stroke_max=stroke_limit))


def make_cases(records: list, stripes, pga: float, step: float, duration: float,
               stroke_limit: float | None = None) -> list[dict]:
    """One case per record x stripe (``stripes`` None: each record at ``pga``), with its
    ground acceleration on the step grid, the seconds of the run after the record's end
    (``after_record_s``, negative if the run ends first) and the references of its ratios:
    the TMD's (end-stops at ``stroke_limit``, :func:`passive_plant`) peak and L2 drifts and
    peak floor accelerations."""
    n = int(round(duration / step))
    tmd_plant = passive_plant(stroke_limit)
    cases = []
    for rec in records:
        for stripe in (None,) if stripes is None else stripes:
            level = pga if stripe is None else scaled_pga(rec, "sa", stripe)
            a_g = rec.scaled_to(level).on_grid(step, duration)
            tmd = simulate(tmd_plant, a_g[:n], step)
            cases.append({"name": rec.name if stripe is None else f"{rec.name} @ {stripe:g}",
                          "a_g": a_g, "after_record_s": duration - rec.duration,
                          "ref": {"peak": np.max(np.abs(tmd[:, _DRIFT]), axis=0),
                                  "l2": np.sqrt(np.sum(tmd[:, _DRIFT] ** 2, axis=0)),
                                  "acc": np.max(np.abs(tmd[:, _ACC][:, :3]), axis=0)}})
    return cases


def ratios(drift, acc, ref) -> dict:
    """Per story the peak and L2 interstory drift and per floor the peak absolute
    acceleration, over the TMD's ``ref`` (:func:`make_cases`)."""
    peak, l2 = np.max(np.abs(drift), axis=0), np.sqrt(np.sum(drift ** 2, axis=0))
    return {"peak_amd_over_tmd": (peak / ref["peak"]).tolist(),
            "l2_amd_over_tmd": (l2 / ref["l2"]).tolist(),
            "peak_acc_amd_over_tmd": (np.max(np.abs(acc), axis=0) / ref["acc"]).tolist()}


def run_outcome(case: dict, out: dict, n: int, step: float, late: int | None) -> dict:
    """What a closed-loop run ``out`` (an in-process loop's result over ``n`` steps of
    ``step`` s) gives on ``case``: divergence (stopped early), peak stroke, commanded force
    and end-stop force, the :func:`ratios` to the TMD's, and, where the run goes on for at
    least ``late`` steps after the record's end (the after-quake window), settling and
    static force (|mean U| over that window over the peak |U|)."""
    r = out["response"][: out["steps"] + 1]
    U = r[:, _APPLIED]
    res = {"record": case["name"], "diverged": out["steps"] < n,
           "peak_stroke_m": float(np.max(np.abs(r[:, 3]))),
           "peak_force_N": float(np.max(np.abs(out["U"]))),
           "peak_endstop_force_N": float(np.max(np.abs(r[:, _STOP]))),
           **ratios(r[:, _DRIFT], r[:, _ACC][:, :3], case["ref"])}
    after = case.get("after_record_s", math.inf)
    if not res["diverged"] and late and after >= late * step:   # the after-quake part is in the run
        res["settling_ratio"] = settling_ratio(r[:, _DRIFT])
        res["settled"] = res["settling_ratio"] < SETTLING_FRACTION
        # a static force is the mean force held after the quake (an oscillation about
        # zero is the settling criterion's, the sensor noise's force in a filter-fed law too)
        res["static_force_share"] = float(abs(np.mean(U[-late:]))
                                          / max(np.max(np.abs(U)), 1e-300))
    return res


def case_criterion(r: dict) -> float:
    """J_c of one case (smaller is better): mean over stories of (peak + L2)/2 over the
    TMD's, plus half the mean over floors of the peak acceleration over the TMD's, plus
    AIM_WEIGHT x the sum of every such ratio's excess over 1 - AIM_MARGIN."""
    pk, l2 = np.array(r["peak_amd_over_tmd"]), np.array(r["l2_amd_over_tmd"])
    acc = np.array(r["peak_acc_amd_over_tmd"])
    excess = np.maximum(0.0, np.concatenate([pk, l2, acc]) - (1.0 - AIM_MARGIN))
    return float(np.mean(0.5 * (pk + l2)) + 0.5 * np.mean(acc) + AIM_WEIGHT * np.sum(excess))


def range_objective(runs: list[dict]) -> float:
    """J = (median + max)/2 over the cases of :func:`case_criterion`."""
    per_case = [case_criterion(r) for r in runs]
    return 0.5 * (float(np.median(per_case)) + max(per_case))


OBJECTIVE_TEXT = ("(median + max)/2 over the cases of: mean over stories of "
                  "(peak/peak_TMD + L2/L2_TMD)/2 + mean over floors of "
                  f"peak_acc/peak_acc_TMD / 2 + {AIM_WEIGHT:g} x every such ratio's "
                  f"excess over {1 - AIM_MARGIN:g}")


def nelder_mead(objective, theta0, simplex, max_evaluations: int, history: list):
    """The search both range tunes run: Nelder-Mead from ``theta0`` over ``simplex`` with
    at most ``max_evaluations`` designs, ``objective`` appending each design's entry (with
    ``J`` and ``admissible``) to ``history``. Returns (scipy's result, the search's wall
    time, the best admissible entry, or the best of all if none is, None if none ran)."""
    from scipy.optimize import minimize
    t0 = time.perf_counter()
    res = minimize(objective, theta0, method="Nelder-Mead",
                   options={"maxfev": int(max_evaluations), "xatol": 1e-3, "fatol": 1e-4,
                            "initial_simplex": simplex})
    wall = time.perf_counter() - t0
    admissible = [h for h in history if h["admissible"]]
    best = min(admissible or history, key=lambda h: h["J"]) if history else None
    return res, wall, best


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
        out.append(f"static force after the quake (mean force over the last {LATE_WINDOW_S:g} s "
                   f"= {100 * share:.2f} % of the peak)")
    if r.get("min_damping_ratio", 1.0) < min_damping:
        out.append(f"zero-dynamics damping ratio {r['min_damping_ratio']:.3f} < {min_damping:g}")
    for key in ("peak_amd_over_tmd", "l2_amd_over_tmd"):
        worse = [i + 1 for i, v in enumerate(r.get(key, [])) if not v < 1.0]
        if worse:
            out.append(f"{key.replace('_amd_over_tmd', '')} drift not below the TMD's on "
                       f"story {', '.join(map(str, worse))}")
    return out


def hard_violations(runs: list[dict], force_limit: float, stroke_limit: float,
                    min_damping: float = 0.0) -> list[str]:
    """The hard constraints a design broke on any of ``runs`` (every violation but the
    drift ratios, which the objective and the verdict weigh)."""
    return sorted({v for r in runs for v in violations(r, force_limit, stroke_limit, min_damping)
                   if "drift not below" not in v})


_WORKER: dict = {}


def _worker_init(run, cases: list[dict], settings: dict) -> None:
    _WORKER["run"], _WORKER["cases"], _WORKER["settings"] = run, cases, settings


def _worker_run(task: tuple) -> dict:
    design, i = task
    return _WORKER["run"](design, _WORKER["cases"][i], **_WORKER["settings"])


class CaseRunner:
    """Runs a design on cases with ``run(design, case, **settings)``, here (``workers`` 1)
    or on a pool of worker processes that hold the cases from their start (only the design
    and an index cross per run). The results come back in the cases' order, so a search is
    the same for any ``workers``."""

    def __init__(self, run, cases: list[dict], workers: int = 1, **settings):
        self.run, self.cases, self.settings = run, cases, settings
        self._pool = None
        if workers > 1:
            from concurrent.futures import ProcessPoolExecutor
            self._pool = ProcessPoolExecutor(workers, initializer=_worker_init,
                                             initargs=(run, cases, settings))

    def __call__(self, design, indices) -> list[dict]:
        if self._pool is None:
            return [self.run(design, self.cases[i], **self.settings) for i in indices]
        return list(self._pool.map(_worker_run, [(design, i) for i in indices]))

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()


def harm_shares(runs: list[dict]) -> dict:
    """The protocol's do-no-harm shares over ``runs`` (each with the ratio lists of
    :func:`ratios`): per case the largest story's peak and L2 ratio and the largest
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


def harm_reasons(runs: list[dict], force_limit: float, stroke_limit: float,
                 min_damping: float) -> list[str]:
    """The verdict's do-no-harm reasons on the search's cases: with one case, each story
    whose drift is not below the TMD's; with several, the cases above CASE_BOUND and, if
    fewer than CASE_SHARE beat the TMD on every story, the count and the first five that
    do not."""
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
                      start, best) -> dict:
    """The ``start`` and the ``best`` design on the evaluation ``cases`` (records never
    searched on; the search's stripes and duration): their :func:`harm_shares` and every
    case's ratios."""
    out = {"records": [r.name for r in records], "cases": [c["name"] for c in cases]}
    for label, design in (("start", start), ("best", best)):
        runs = runner(design, indices)
        out[label] = {"shares": harm_shares(runs), "runs": runs}
    return out


def default_evaluation_records() -> tuple[str, ...]:
    """The default evaluation records of a tune: every 6th of the risk protocol's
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


def parse_stripes(value: str | None):
    """``--stripes``: None (the default STRIPES), ``pga`` (None: each record at the
    scenario's PGA) or a comma list of Sa(T1) multiples (checked before any work by the
    command's checks)."""
    if value == "pga":
        return None
    return STRIPES if value is None else tuple(float(v) for v in value.split(","))


def check_search_options(scenario, force_limit: float, stroke_limit: float,
                         duration: float | None, max_evaluations: int, workers: int) -> float:
    """The options every range tune takes, checked before any work (a ParameterError naming
    the option); returns the run length, ``duration`` or the scenario's whole one."""
    from amdcosim_physics import ParameterError
    if not (force_limit > 0 and math.isfinite(force_limit)):
        raise ParameterError(f"--force-limit {force_limit!r}: must be a positive number (N)")
    if not (stroke_limit > 0 and math.isfinite(stroke_limit)):
        raise ParameterError(f"--stroke-limit {stroke_limit!r}: must be a positive number (m)")
    duration = scenario.duration if duration is None else duration
    if not (0 < duration <= scenario.duration):
        raise ParameterError(f"--tune-duration {duration!r}: must lie in (0, --duration]")
    if int(max_evaluations) < 1:
        raise ParameterError(f"--max-evaluations {max_evaluations!r}: must be >= 1")
    if int(workers) < 1:
        raise ParameterError(f"--workers {workers!r}: must be >= 1")
    return duration


def check_stripes(stripes):
    """``stripes`` as a tuple of floats in (0, 10], or a ParameterError naming them."""
    from amdcosim_physics import ParameterError
    if stripes is None:
        return None
    stripes = tuple(float(s) for s in stripes)
    if not stripes or not all(math.isfinite(s) and 0 < s <= 10 for s in stripes):
        raise ParameterError(f"--stripes {','.join(map(str, stripes))}: Sa(T1) multiples "
                             "in (0, 10]")
    return stripes


def training_shares(history: list, best: dict | None) -> dict:
    """The do-no-harm shares on the search's own cases of its first design (the start, which
    Nelder-Mead evaluates first) and of the ``best``: what the search bought where it looked
    (a design refused before it ran has no shares)."""
    start = history[0] if history else None
    return {label: {"J": h["J"], "shares": harm_shares(h["runs"])}
            for label, h in (("start", start), ("best", best)) if h is not None and h["runs"]}


def print_training(report: dict) -> None:
    """The command's lines for the start and the best design on the training cases."""
    for label, h in report.get("training_shares", {}).items():
        s = h["shares"]
        print(f"  {label:<5}  on the {s['cases']} training cases: J = {h['J']:.4f}, peak "
              f"{100 * s['peak']:5.1f} % (<= 1.05 x: {100 * s['peak_105']:5.1f} %), L2 "
              f"{100 * s['l2']:5.1f} %, floor acc. {100 * s['acc']:5.1f} %; worst "
              f"{s['worst_peak_ratio']:.3f} ({s['worst_case']})")


def print_evaluation(report: dict) -> None:
    """The command's lines for the design on its evaluation records (start and best)."""
    e = report["evaluation"]
    print(f"on {len(e['records'])} evaluation records never searched on ({len(e['cases'])} "
          "cases; share of cases where every story's drift is at most the TMD's):")
    for label in ("start", "best"):
        h = e[label]["shares"]
        print(f"  {label:<5}  peak {100 * h['peak']:5.1f} % (<= 1.05 x: "
              f"{100 * h['peak_105']:5.1f} %), L2 {100 * h['l2']:5.1f} % (<= 1.05 x: "
              f"{100 * h['l2_105']:5.1f} %), floor acc. {100 * h['acc']:5.1f} %; median "
              f"worst-story peak {h['median_peak_ratio']:.3f}, worst "
              f"{h['worst_peak_ratio']:.3f} ({h['worst_case']})")


def print_verdict(report: dict, confirmation: dict | None, out, confirmed_how: str,
                  gains_option: str) -> int:
    """The command's lines after the search's: the evaluation records, the confirmation's
    summary, the verdict with its reasons; the exit status (1: refused)."""
    print_training(report)
    if "evaluation" in report:
        print_evaluation(report)
    if confirmation is not None:
        from ..reporting.console import print_summary
        print(f"confirmed through the FMUs{confirmed_how} over the whole run ({out}/confirm/):")
        print_summary(confirmation)
    v = report["verdict"]
    if not v["recommended"]:
        print(f"NOT recommended (written to {out}/tune_refused.json, no tune.json):")
        for r in v["reasons"]:
            print(f"  - {r}")
        return 1
    print(f"written to {out}/tune.json (run with {gains_option} {out}/tune.json)"
          + ("" if v["confirmed"] else "; NOT confirmed through the FMUs (--no-confirm)"))
    return 0
