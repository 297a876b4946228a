"""Every command-line argument checked before any FMU is built or any folder is made.

One check per option (argparse ``dest``), registered with :func:`check`; the
CLI calls :func:`check_arguments` first, so a bad value ends in one line

    amd-cosim run: error: --pga -1.0: the target peak ground acceleration must be > 0 m/s2

and exit status 2, with nothing written. A new option plugs in by
registering its check::

    @check("scale")
    def _scale(value, args, ctx):
        positive("--scale", value, "a positive factor")

``ctx`` (:class:`Context`) carries what several checks share: the loaded
record, the parsed ``--set`` values and the strategies.

``--set`` values are checked against the FMUs' own ports and their own
parameter validation: a child interpreter imports each FMU's slave class from
the sources (the code the FMU carries), sets the run's start values and the
``--set`` values, and runs its initialisation. No FMU is built for this and
the host process never imports an FMU's modules (the child keeps them apart).
"""
from __future__ import annotations

import argparse
import difflib
import json
import math
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from ..controllers.setup import ControllerChoice, EstimatorOptions
from .fmu_parameters import parse_as


def controller_choice(args) -> ControllerChoice:
    """``--controller`` and ``--gains`` as the run's controller (a tune.json of the MRSMC is
    read here, once)."""
    name = getattr(args, "controller", None) or "mrsmc"
    gains = getattr(args, "gains", None) or "auto"
    if name == "mrsmc" and str(gains).endswith(".json"):
        from ..tuning.mrsmc import load_tuned_gains
        return ControllerChoice(name, "tuned", load_tuned_gains(Path(gains)))
    return ControllerChoice(name, gains)


def estimator_options(args) -> EstimatorOptions:
    """``--observer`` and ``--noise`` as the estimator's options (the defaults where absent)."""
    kw = {}
    if getattr(args, "observer", None):
        kw["observer"] = args.observer
    if getattr(args, "noise", None) is not None:
        kw["noise_rms"] = args.noise
    return EstimatorOptions(**kw)




#: benchmark options a protocol fixes, and their values without one
BENCHMARK_DEFAULTS = {"scale": "pga", "intensities": "1.0", "duration": 100.0, "step": 0.001,
                      "strategies": "none,tmd,amd", "controller": "mrsmc", "noise": 0.05,
                      "force_limit": 0.0, "stroke_limit": 0.0}


def benchmark_options(args) -> None:
    """Fill the benchmark's options: from ``--protocol`` (refusing any it fixes that is also
    given), else from their defaults. With a protocol the records are its ``--role``'s
    (``--records`` a subset of them, ``--suite`` refused)."""
    from ..evaluation.protocol import PROTOCOLS, role_records
    name = getattr(args, "protocol", None)
    if name is None:
        if args.role is not None:
            raise UsageError("--role", args.role, "takes a --protocol")
        for k, v in BENCHMARK_DEFAULTS.items():
            if getattr(args, k) is None:
                setattr(args, k, v)
        return
    protocol = PROTOCOLS[name]
    fixed = {"scale": protocol.scale, "intensities": ",".join(f"{s:g}" for s in protocol.stripes),
             "duration": protocol.duration, "step": protocol.step,
             "strategies": protocol.strategies, "controller": protocol.controllers,
             "noise": protocol.noise_rms, "force_limit": protocol.force_limit,
             "stroke_limit": protocol.stroke_limit}
    for k, v in fixed.items():
        given = getattr(args, k)
        if given is not None:
            raise UsageError("--" + k.replace("_", "-"), given, f"fixed by --protocol {name} "
                             f"(it is {v}); leave it out")
        setattr(args, k, v)
    if args.suite is not None:
        raise UsageError("--suite", args.suite, f"--protocol {name} takes its records from "
                         "--role (evaluation, training, in-sample, all)")
    role = args.role or "evaluation"
    ids = role_records(role)
    if args.records:
        chosen = [r.strip() for r in args.records.split(",") if r.strip()]
        outside = [r for r in chosen if r not in ids]
        if outside:
            raise UsageError("--records", outside[0], f"not among the {role} records of --protocol {name}")
    else:
        args.records = ",".join(ids)

class UsageError(ValueError):
    """A bad command-line value: one line naming the option, the value and what is allowed."""

    def __init__(self, option: str, value, allowed: str):
        self.option, self.value, self.allowed = option, value, allowed
        shown = value if isinstance(value, str) and value and " " not in value else repr(value)
        super().__init__(f"{option} {shown}: {allowed}")


@dataclass
class Context:
    command: str
    record: object = None                       # records.GroundMotion, once loaded
    sets: dict = field(default_factory=dict)    # {instance: {name: value}}
    set_items: dict = field(default_factory=dict)  # (instance, name) -> the --set text given
    strategies: list = field(default_factory=list)
    warnings: list = field(default_factory=list)


#: dest -> check(value, args, ctx); run in registration order
CHECKS: dict[str, callable] = {}


def check(dest: str):
    def register(fn):
        CHECKS[dest] = fn
        return fn
    return register


def check_arguments(args: argparse.Namespace) -> Context:
    """Run every registered check whose option the command has; raise UsageError."""
    ctx = Context(getattr(args, "command", ""))
    for dest, fn in CHECKS.items():
        if hasattr(args, dest):
            fn(getattr(args, dest), args, ctx)
    return ctx


# -- helpers ------------------------------------------------------------------
def finite(option: str, value, allowed: str, low: float | None = None, strict: bool = True,
           high: float | None = None) -> None:
    if value is None:
        return
    ok = isinstance(value, (int, float)) and math.isfinite(value)
    if ok and low is not None:
        ok = value > low if strict else value >= low
    if ok and high is not None:
        ok = value <= high
    if not ok:
        raise UsageError(option, value, allowed)


def comma_list(option: str, text: str, allowed, what: str) -> list[str]:
    items = [s.strip() for s in str(text).split(",") if s.strip()]
    if not items:
        raise UsageError(option, text, f"give at least one {what}: {', '.join(allowed)}")
    for s in items:
        if s not in allowed:
            raise UsageError(option, text, f"unknown {what} {s!r}; allowed: {', '.join(allowed)}")
    dup = sorted({s for s in items if items.count(s) > 1})
    if dup:
        raise UsageError(option, text, f"{what} {dup[0]!r} is listed twice")
    return items


def writable_location(option: str, path: Path, kind: str) -> None:
    """``path`` can become a folder (kind 'folder') or a file (kind 'file'), without making it."""
    path = Path(path)
    if path.exists():
        if kind == "folder" and not path.is_dir():
            raise UsageError(option, str(path), "exists and is a file, not a folder")
        if kind == "file" and path.is_dir():
            raise UsageError(option, str(path), "is a folder; give a file name")
    parent = path if kind == "folder" and path.exists() else path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(option, str(path), f"cannot be made: {parent} is a file, not a folder")
    try:        # the real test (root passes every permission check): make and remove a folder
        with tempfile.TemporaryDirectory(dir=parent, prefix=".amd-cosim-probe-"):
            pass
    except OSError as exc:
        raise UsageError(option, str(path), f"cannot be written in {parent}: {exc.strerror}") from None


# -- the checks, in the order they run ----------------------------------------------
@check("record_units")
def _record_units(value, args, ctx):
    from ..records.library import UNITS
    if value is not None and str(value).strip().lower().replace(" ", "") not in UNITS:
        raise UsageError("--record-units", value, "allowed: g, m/s2, cm/s2")


@check("record_dt")
def _record_dt(value, args, ctx):
    finite("--record-dt", value, "the record's sample interval must be a number of seconds > 0", 0)


@check("pga")
def _pga(value, args, ctx):
    finite("--pga", value, "the target peak ground acceleration must be > 0 m/s2", 0)


@check("duration")
def _duration(value, args, ctx):
    finite("--duration", value, "the run length must be a number of seconds > 0", 0)


@check("step")
def _step(value, args, ctx):
    finite("--step", value, "the communication step must be a number of seconds > 0", 0)
    duration = getattr(args, "duration", None)
    if duration is not None and value > duration:
        raise UsageError("--step", value, f"longer than --duration {duration:g} s")


@check("record")
def _record(value, args, ctx):
    from ..records.library import NAMED_RECORDS, RecordError, is_record_id, load_record
    if value not in NAMED_RECORDS and not is_record_id(value) and not Path(value).is_file():
        raise UsageError("--record", value, f"neither a known record ({', '.join(NAMED_RECORDS)}, "
                                            "or an id such as p695-ff:RSN953:a: see amd-cosim "
                                            "records) nor an existing file")
    try:
        ctx.record = load_record(value, dt=getattr(args, "record_dt", None),
                                 units=getattr(args, "record_units", None),
                                 layout=getattr(args, "record_layout", "auto"))
    except RecordError as exc:
        raise UsageError("--record", value, str(exc)) from None


@check("strategies")
def _strategies(value, args, ctx):
    from ..evaluation.scenario import STRATEGIES
    ctx.strategies = comma_list("--strategies", value, list(STRATEGIES), "strategy")


@check("observers")
def _observers(value, args, ctx):
    from amdcosim_physics import OBSERVERS
    comma_list("--observers", value, list(OBSERVERS), "observer")


@check("masters")
def _masters(value, args, ctx):
    if value is None:
        return
    from ..cosim.crosscheck import WORKERS
    comma_list("--masters", value, list(WORKERS), "master")


@check("controller")
def _controller(value, args, ctx):
    from ..controllers import lookup
    from ..cosim.fmi_host import SystemStructureError
    try:
        spec, _ = lookup(value)
    except SystemStructureError as exc:
        raise UsageError("--controller", value, str(exc).split(": ", 1)[-1]) from None
    if "amd-oracle" in ctx.strategies and (spec is None or not spec.oracle):
        raise UsageError("--strategies", args.strategies,
                         f"amd-oracle is not defined for --controller {value} (the true states "
                         "feed the MRSMC only)")


@check("gains")
def _gains(value, args, ctx):
    from amdcosim_physics import GAIN_SETS
    if value is None:              # the set designed for the limits (gains_for_limits)
        return
    controller = getattr(args, "controller", "mrsmc")
    if controller != "mrsmc":
        from ..controllers import lookup, load_gains
        from ..cosim.fmi_host import SystemStructureError
        spec, _ = lookup(controller)
        if spec is None:
            if value != "default":
                raise UsageError("--gains", value, "a controller .fmu takes its parameters with "
                                                   "--set controller.NAME=VALUE")
            return
        if value in spec.gain_sets:
            return
        if str(value).endswith(".json") and Path(value).is_file():
            try:
                load_gains(Path(value), spec)
            except SystemStructureError as exc:
                raise UsageError("--gains", value, str(exc).split(": ", 1)[-1]) from None
            return
        raise UsageError("--gains", value, f"controller {spec.name} has "
                                           f"{', '.join(spec.gain_sets)} or a tune.json file")
    if value in GAIN_SETS:
        return
    if str(value).endswith(".json"):
        if not Path(value).is_file():
            raise UsageError("--gains", value, "no such file (a tune.json written by amd-cosim tune)")
        from ..tuning.mrsmc import load_tuned_gains
        try:
            load_tuned_gains(Path(value))
        except ValueError as exc:
            raise UsageError("--gains", value, str(exc).split(": ", 1)[-1]) from None
        return
    raise UsageError("--gains", value, f"allowed: {', '.join(GAIN_SETS)} or a tune.json file")


def _record_list(option: str, value, refuse) -> None:
    """A comma list of loadable record ids; ``refuse(id)`` returns why one is not allowed
    (None: allowed)."""
    from ..records.library import RecordError, load_record
    items = [r.strip() for r in str(value).split(",") if r.strip()]
    if not items:
        raise UsageError(option, value, "give at least one record")
    for r in items:
        why = refuse(r)
        if why:
            raise UsageError(option, r, why)
        try:
            load_record(r)
        except (RecordError, ValueError, OSError) as exc:
            raise UsageError(option, r, str(exc)) from None


#: the controllers whose tune runs over training records x stripes (tuning/cases.py)
RANGE_TUNES = ("mrsmc", "mpc")


@check("training_records")
def _training_records(value, args, ctx):
    if value is None:
        return
    from ..tuning.lqg import COMPARISON_RECORDS
    _record_list("--training-records", value, lambda r: (
        "a comparison record, never used for the search" if r in COMPARISON_RECORDS else None))


@check("stripes")
def _stripes(value, args, ctx):
    if value is None or value == "pga":
        return
    if args.controller not in RANGE_TUNES:
        raise UsageError("--stripes", value, "only the MRSMC's and the MPC's searches take "
                         "stripes")
    for v in str(value).split(","):
        try:
            x = float(v)
        except ValueError:
            x = math.nan
        if not (math.isfinite(x) and 0 < x <= 10):
            raise UsageError("--stripes", value, "a comma list of Sa(T1) multiples in (0, 10], "
                             "or pga")


@check("evaluation_records")
def _evaluation_records(value, args, ctx):
    if value is None:
        return
    if args.controller not in RANGE_TUNES:
        raise UsageError("--evaluation-records", value, "only the MRSMC's and the MPC's "
                         "searches report on evaluation records")
    if value.strip() == "none":
        return
    from ..tuning.lqg import TRAINING_RECORDS
    training = ([r.strip() for r in args.training_records.split(",")]
                if args.training_records else TRAINING_RECORDS)
    _record_list("--evaluation-records", value, lambda r: (
        "also a training record; the design is reported only on records the search never saw"
        if r in training else None))


@check("workers")
def _workers(value, args, ctx):
    if value is not None and value < 1:
        raise UsageError("--workers", value, "at least 1 process")


@check("min_damping")
def _min_damping(value, args, ctx):
    finite("--min-damping", value, "a damping ratio >= 0 and < 1", 0, strict=False, high=0.999)


@check("fault")
def _fault(value, args, ctx):
    if not value:
        return
    from amdcosim_physics import parse_faults
    step = getattr(args, "step", None)
    for spec in value:
        try:
            parsed = parse_faults([spec])
        except ValueError as exc:
            raise UsageError("--fault", spec, str(exc).split(": ", 1)[-1]) from None
        for name, rate in parsed.items():       # a spike is drawn per step: at most one
            if name.endswith("_spike_rate") and step and rate * step > 1:
                raise UsageError("--fault", spec, f"spike_rate={rate:g} Hz is more than one "
                                                  f"spike a step at --step {step:g} s "
                                                  f"(at most {1 / step:g} Hz)")
    try:
        parse_faults(value)
    except ValueError as exc:
        raise UsageError("--fault", ",".join(value), str(exc).split(": ", 1)[-1]) from None


@check("noise")
def _noise(value, args, ctx):
    if args.command == "tune":           # its search and confirmation run an estimator on it
        finite("--noise", value, "tune's runs assume this sensor noise in their filters: "
                                 "it must be a number of m/s2 > 0", 0)
    if args.command in ("run", "export-ssp", "export-fmu") and value is not None and not value > 0:
        from ..evaluation.scenario import estimator_strategies, noise_refusal
        runs = estimator_strategies(getattr(args, "controller", None) or "mrsmc",
                                    ctx.strategies or ["amd"])
        if runs:                          # a shipped controller's estimator: known before any build
            raise UsageError("--noise", value, noise_refusal(value, runs[0]).split(": ", 1)[1])
    finite("--noise", value, "the sensor-noise RMS must be a number of m/s2 >= 0", 0, strict=False)


#: tune searches under the limits, so it needs them finite and > 0
TUNE_LIMITS = "tune searches under limits: --force-limit and --stroke-limit must be positive"


@check("force_limit")
def _force_limit(value, args, ctx):
    if args.command == "tune":
        finite("--force-limit", value, TUNE_LIMITS + " (N)", 0)
    finite("--force-limit", value, "the actuator force limit must be a number of N >= 0 "
                                   "(0: unlimited)", 0, strict=False)


@check("stroke_limit")
def _stroke_limit(value, args, ctx):
    if args.command == "tune":
        finite("--stroke-limit", value, TUNE_LIMITS + " (m)", 0)
    finite("--stroke-limit", value, "the damper stroke limit must be a number of m >= 0 "
                                    "(0: unlimited)", 0, strict=False)


@check("tune_duration")
def _tune_duration(value, args, ctx):
    finite("--tune-duration", value, "the search's run length must be a number of seconds > 0", 0)
    if value is not None and value > args.duration:
        raise UsageError("--tune-duration", value,
                         f"longer than --duration {args.duration:g} s (the confirmation run)")


@check("max_evaluations")
def _max_evaluations(value, args, ctx):
    if value < 1:
        raise UsageError("--max-evaluations", value, "at least 1 run")


@check("known")
def _known(value, args, ctx):
    if value is None:
        return
    from amdcosim_physics import ParameterError, parse_known
    try:
        parse_known(value)
    except ParameterError as exc:
        raise UsageError("--known", value, str(exc).split(": ", 1)[-1]) from None


@check("fmus")
def _fmus(value, args, ctx):
    writable_location("--fmus", Path(value), "folder")


@check("out")
def _out(value, args, ctx):
    if value is None:
        return
    kind = "folder" if args.command in RESULT_COMMANDS + ("build", "benchmark") else "file"
    writable_location("--out", Path(value), kind)


@check("json")
def _json(value, args, ctx):
    if value is not None:
        writable_location("--json", Path(value), "file")


@check("set")
def _set(value, args, ctx):
    instances = SET_INSTANCES.get(args.command, ("plant",))
    for item in value or []:
        if "=" not in item:
            raise UsageError("--set", item, "expected NAME=VALUE or INSTANCE.NAME=VALUE")
        key, val = (s.strip() for s in item.split("=", 1))
        inst, name = key.split(".", 1) if "." in key else ("plant", key)
        if inst not in instances:
            raise UsageError("--set", item, f"no instance {inst!r}; allowed: {', '.join(instances)}")
        if not name or not val:
            raise UsageError("--set", item, "expected NAME=VALUE with a name and a value")
        if name in SCENARIO_OWNED.get(inst, {}):
            raise UsageError("--set", item, f"{inst}.{name} is set by {SCENARIO_OWNED[inst][name]}")
        ctx.sets.setdefault(inst, {})[name] = val
        ctx.set_items[(inst, name)] = item
    if args.command == "tune":
        check_tune_sets(args, ctx)
    if ctx.strategies:
        from ..cosim.system import system_for
        used = {inst for s in ctx.strategies for inst, _ in system_for(s).instances}
        for inst in ctx.sets:
            if inst not in used:
                raise UsageError("--set", ctx.set_items[(inst, next(iter(ctx.sets[inst])))],
                                 f"no strategy of --strategies {args.strategies} has the {inst} "
                                 "(it runs in amd and amd-oracle)")
    if ctx.sets:
        check_set_values(args, ctx)
    check_step_stability(args, ctx)


def check_tune_sets(args, ctx) -> None:
    """tune searches in-process on the nominal plant and estimator, so a --set of either (or
    of a searched weight) would reach only its confirmation: refused. The LQG's design
    parameters that the search keeps fixed (``tune_lqg._FIXED``) may be set: the search and
    the confirmation use them."""
    settable = ()
    if getattr(args, "controller", None) == "lqg":
        from ..tuning.lqg import _FIXED
        settable = _FIXED
    elif getattr(args, "controller", None) == "mpc":
        from ..tuning.mpc import FIXED
        settable = FIXED
    for (inst, name), item in ctx.set_items.items():
        if inst == "controller" and name in settable:
            continue
        raise UsageError("--set", item, "tune searches in-process on the nominal plant and "
                         "estimator, so this would reach only its confirmation; "
                         + ("settable in tune: " + ", ".join(f"controller.{n}" for n in settable)
                            if settable else "tune takes no --set"))


#: commands whose --out is a results folder (written through outdir.result_folder)
RESULT_COMMANDS = ("run", "identify", "tune", "crosscheck")
#: instances each command accepts in --set
SET_INSTANCES = {"run": ("plant", "estimator", "controller"),
                 "benchmark": ("plant", "estimator", "controller"),
                 "tune": ("plant", "estimator", "controller"),
                 "export-ssp": ("plant", "estimator", "controller"),
                 "export-fmu": ("plant", "estimator", "controller"),
                 "identify": ("plant", "estimator"), "info": ("plant",)}
#: parameters the command line sets itself (a --set of them would be overridden)
SCENARIO_OWNED = {"plant": {"configuration": "--strategies"},
                  "estimator": {"configuration": "--strategies", "observer": "--observer"},
                  "controller": {"allow_unstable": "--gains (paper runs with allow_unstable)"}}


# -- the step against the structure's highest frequency --------------------------------
def check_step_stability(args, ctx) -> None:
    """Refuse a step beyond RK4's stability limit (amdcosim_physics.stability); warn when it
    resolves the shortest natural period with fewer than 20 steps."""
    step = getattr(args, "step", None)
    if step is None:
        return
    from amdcosim_physics import (PAPER_MU, ParameterError, PlantModel, StructureParameters,
                                  paper_structure)
    from amdcosim_physics.stability import rk4_stable_step
    from ..cosim.system import STRATEGY_CONFIGURATION
    plant = ctx.sets.get("plant", {})
    try:
        base = paper_structure()
        fields = {n: list(getattr(base, n)) for n in ("m", "k", "c", "Dy", "n", "alpha", "A",
                                                      "beta", "gamma")}
        for key, v in plant.items():
            n, _, i = key.rpartition("_")
            if n in fields and i in ("1", "2", "3"):
                fields[n][int(i) - 1] = float(v)
        manual = {k: float(plant.get(f"{k}_manual", 0.0)) for k in ("k_a", "c_a")}
        model = PlantModel.build(StructureParameters(**fields),
                                 mu=float(plant.get("mu", PAPER_MU)), configuration="tmd",
                                 damper_design=plant.get("damper_design", "eq4"), **manual)
    except (ParameterError, ValueError, TypeError):
        return          # reported by the --set check
    h_max, omega = rk4_stable_step(model)
    # every model that runs integrates with RK4 at step / its substeps: the fewest count
    running = {"plant"} | ({"estimator", "controller"} if any(
        STRATEGY_CONFIGURATION.get(s) == "amd" for s in ctx.strategies) else set())
    running |= {"estimator"} if args.command == "identify" else set()
    substeps = min(int(float(ctx.sets.get(i, {}).get("substeps", 1))) for i in sorted(running))
    period = 2 * math.pi / omega
    if step / substeps > h_max:
        raise UsageError("--step", step,
                         f"too large for the structure: its highest mode ({omega:.1f} rad/s, "
                         f"period {period:.3f} s, damper mode included) makes RK4 unstable above "
                         f"{h_max:.3g} s per integration step; use --step {h_max * substeps:.3g} "
                         "or less (or more substeps in each of " + ", ".join(sorted(running)) + ")")
    if step > period / 20:
        ctx.warnings.append(f"--step {step:g}: the shortest natural period ({period:.3f} s) gets "
                            f"{period / step:.1f} communication steps (RK4 is stable up to "
                            f"{h_max * substeps:.3g} s here, but the results are accurate only "
                            "with 20 or more steps per period)")


# -- --set values against the FMUs' own ports and validation ---------------------------
def check_set_values(args, ctx) -> None:
    from ..evaluation.scenario import STRATEGIES, Scenario, start_values
    strategies = ctx.strategies or {"identify": [getattr(args, "configuration", "tmd")],
                                    "tune": ["amd"]}.get(args.command, ["tmd"])
    strategies = [s if s in STRATEGIES else "tmd" for s in strategies]
    base = Scenario(record=ctx.record, estimator=estimator_options(args))
    request = {}
    for inst, values in ctx.sets.items():
        choice = getattr(args, "controller", None) or "mrsmc"
        if inst == "controller" and choice != "mrsmc":
            from ..controllers import CONTROLLERS
            spec = CONTROLLERS.get(choice)
            if spec is None:                 # a third-party FMU: its model description
                _check_third_party_sets(choice, values, ctx)
                continue
            limits = {k: getattr(args, k) for k in ("force_limit", "stroke_limit")
                      if getattr(args, k, None)}
            if spec.noise_parameter and (getattr(args, "noise", None) or 0) > 0:
                limits[spec.noise_parameter] = args.noise     # (0 is --noise's own error)
            if spec.step_parameter and getattr(args, "step", None):
                limits[spec.step_parameter] = args.step
            request[inst] = {"fmu": spec.fmu, "sets": values,
                             "base": {k: _jsonable(v) for k, v in
                                      {**spec.gain_sets["default"], **limits}.items()}}
            continue
        strategy = next((s for s in strategies if _has(s, inst)), strategies[0])
        sv = start_values(base, strategy, allow_unstable=True).get(inst, {})
        request[inst] = {"base": {k: _jsonable(v) for k, v in sv.items()}, "sets": values}
    if not request:
        return
    proc = subprocess.run([sys.executable, "-m", "amd_cosim.cli.fmu_parameters", "--check-sets"],
                          input=json.dumps(request), capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"checking --set failed in the child interpreter:\n{proc.stderr[-3000:]}")
    problems = json.loads(proc.stdout.strip().splitlines()[-1])
    if problems:
        inst, name, allowed = problems[0]
        raise UsageError("--set", ctx.set_items[(inst, name)], allowed)


def _check_third_party_sets(path: str, values: dict, ctx) -> None:
    """A third-party controller's --set: names and types from its model description."""
    from ..controllers import ports
    mine = ports(Path(path))
    params = sorted(n for n, p in mine.items() if p.causality == "parameter")
    for name, text in values.items():
        item = ctx.set_items[("controller", name)]
        if name not in params:
            close = difflib.get_close_matches(name, params, n=3)
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            raise UsageError("--set", item, f"{Path(path).name} has no parameter {name!r}{hint}; "
                                            f"its parameters: {', '.join(params) or 'none'}")
        kind = mine[name].type
        wants = {"Real": "a finite number", "Integer": "a whole number in [-2^31, 2^31)",
                 "Boolean": "true or false (1, 0, yes, no)"}.get(kind)
        try:
            parse_as(kind, text)
        except ValueError:
            raise UsageError("--set", item, f"controller.{name} takes {wants}") from None


def _has(strategy: str, inst: str) -> bool:
    from ..cosim.system import system_for
    return inst in {i for i, _ in system_for(strategy).instances}


def _jsonable(v):
    return v if isinstance(v, (bool, int, float, str)) else str(v)
