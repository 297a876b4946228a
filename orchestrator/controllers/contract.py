"""The contract any controller FMU meets, and its wiring against the system.

A controller is an FMI 2.0 co-simulation FMU with one output ``U`` (N) and
inputs taken by name from what the system offers (docs/controllers.md):

* the plant's measured accelerations ``measured_acceleration_1..3``,
  ``measured_damper_acceleration`` (m/s2) and the actuator's load cell
  ``actuator_force`` (N, the force applied over the last step);
* ``a_g`` (m/s2), the ground acceleration;
* the estimator's outputs ``est_*`` (their units as the estimator declares
  them), its health alarm ``health_alarm`` (Real, 0 or 1) and its failed-sensor flags
  ``sensor_failed_1..4`` (Real, 0 or 1: accelerometer i isolated, docs/safety.md).

Only Real signals are offered: the master moves Reals between the FMUs
(``fmi_host.FmuInstance.bind``). A port declared without a unit (as
pythonfmu 0.7 writes them) is taken in the contract's unit, with one warning per port
(:attr:`ControllerWiring.warnings`: the console and ``metrics.json``); a port in another
unit is refused. An input named after one of the system's
non-Real outputs (the estimator's Integer ``health`` bits) is refused by
name, with the Real signal to take instead.

:func:`resolve` reads a controller FMU's model description and wires every
input by name, or refuses, before anything runs, with one line that lists
what is missing and what is offered, and every unit mismatch. The
estimator is part of the system only when the controller takes one of its
outputs.

The shipped controllers are in :mod:`.registry`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import SystemStructureError
from .registry import CONTROLLERS, ControllerSpec

#: the plant outputs a controller may take (the estimator's are read from its FMU)
PLANT_OFFERS = ("measured_acceleration_1", "measured_acceleration_2", "measured_acceleration_3",
                "measured_damper_acceleration", "actuator_force")
ESTIMATOR_PREFIX = "est_"
ESTIMATOR_HEALTH = "health_alarm"
#: the estimator's failed-sensor flags sensor_failed_1..4 (Real, 0 or 1: its isolation bank)
ESTIMATOR_FAILED = "sensor_failed_"
#: the master's reset of the controller's safe mode: left at 0 (never reset) in a run
SAFETY_LEFT_AT_START = ("controller.safe_mode_reset",)
#: outputs of the system a controller might ask for that the master cannot connect (not Real)
NOT_CONNECTABLE = {"health": "the estimator's health bits are an Integer output; take "
                             "health_alarm (Real, 0 or 1)"}


@dataclass
class Port:
    name: str
    causality: str
    type: str
    unit: str | None

    def __str__(self):
        return f"{self.name} ({self.unit or self.type})"


@dataclass
class ControllerWiring:
    """A controller resolved against the system: where each of its inputs comes from."""

    label: str                                  # registry name or the FMU's file name
    fmu_key: str                                # key in the FMU dict of a run
    path: Path
    sources: dict[str, str]                     # controller input -> "instance.variable"
    spec: ControllerSpec | None = None          # None: a third-party FMU
    record: list[str] = field(default_factory=list)
    final: list[str] = field(default_factory=list)
    parameters: set[str] = field(default_factory=set)
    #: one line per port declared without a unit and taken in the contract's
    warnings: list[str] = field(default_factory=list)

    @property
    def needs_estimator(self) -> bool:
        return any(src.startswith("estimator.") for src in self.sources.values())


def ports(fmu: Path) -> dict[str, Port]:
    """The variables of an FMU's model description."""
    from fmpy import read_model_description
    try:
        md = read_model_description(str(fmu))
    except Exception as exc:             # noqa: BLE001 - fmpy raises many kinds
        raise SystemStructureError(f"--controller {fmu}: cannot read its model description "
                                   f"({exc})") from None
    if md.coSimulation is None:
        raise SystemStructureError(f"--controller {fmu}: not a co-simulation FMU")
    return {v.name: Port(v.name, v.causality, v.type, v.unit) for v in md.modelVariables}


def offered(fmus: dict[str, Path]) -> dict[str, tuple[str, Port]]:
    """What the system offers a controller: name -> (source "instance.variable", port)."""
    out = {}
    plant = ports(fmus["plant"])
    for name in PLANT_OFFERS:
        out[name] = (f"plant.{name}", plant[name])
    out["a_g"] = ("ground_motion.a_g", Port("a_g", "output", "Real", "m/s2"))
    for name, p in ports(fmus["estimator"]).items():
        if p.causality == "output" and p.type == "Real" and (
                name.startswith((ESTIMATOR_PREFIX, ESTIMATOR_FAILED)) or name == ESTIMATOR_HEALTH):
            out[name] = (f"estimator.{name}", p)
    return out


def lookup(choice: str) -> tuple[ControllerSpec | None, Path | None]:
    """``--controller`` value -> (registry entry, None) or (None, path of an .fmu)."""
    if choice in CONTROLLERS:
        return CONTROLLERS[choice], None
    path = Path(choice)
    if path.suffix.lower() == ".fmu":
        if not path.is_file():
            raise SystemStructureError(f"--controller {choice}: no such file")
        return None, path
    raise SystemStructureError(f"--controller {choice!r}: expected {', '.join(CONTROLLERS)} "
                               "or the path of a controller .fmu")


def resolve(choice: str, fmus: dict[str, Path]) -> ControllerWiring:
    """Wire a controller by name against the system (the contract's checks, before any step)."""
    spec, path = lookup(choice)
    if spec is not None:
        if spec.fmu not in fmus:
            raise SystemStructureError(f"--controller {choice}: FMU {spec.fmu!r} not built")
        path, key, label = Path(fmus[spec.fmu]), spec.fmu, spec.name
    else:
        key, label = "controller_fmu", path.name
    mine = ports(path)
    offers = offered(fmus)
    u = mine.get("U")
    problems, warnings = [], []
    if u is None or u.causality != "output":
        problems.append("no output U")
    elif u.type != "Real" or u.unit not in ("N", None):
        problems.append(f"output U is {u.type} in {u.unit or 'no unit'}, expected Real in N")
    elif u.unit is None:
        warnings.append(f"--controller {choice}: output U declares no unit: taken as N, the "
                        "contract's")
    sources, missing = {}, []
    for name, p in mine.items():
        if p.causality != "input" or f"controller.{name}" in SAFETY_LEFT_AT_START:
            continue                     # safe_mode_reset: the master's, left at 0 in a run
        if name not in offers:
            if name in NOT_CONNECTABLE:
                problems.append(f"input {name} ({p.type}) cannot be connected: "
                                + NOT_CONNECTABLE[name])
            else:
                missing.append(str(p))
            continue
        src, o = offers[name]
        if p.type == o.type and p.unit is None and o.unit:
            warnings.append(f"--controller {choice}: input {name} declares no unit: taken as "
                            f"{o.unit}, the unit of {src}")
        elif p.type != o.type or (p.unit or None) != (o.unit or None):
            problems.append(f"input {name} is {p.type} in {p.unit or 'no unit'}, the system "
                            f"offers {o.type} in {o.unit or 'no unit'}")
        sources[name] = src
    if missing:
        problems.insert(0, "input(s) not offered by the system: " + ", ".join(missing))
    if problems:
        offer_list = ", ".join(f"{n} ({o.unit or o.type})" for n, (_, o) in offers.items())
        raise SystemStructureError(f"--controller {choice}: " + "; ".join(problems)
                                   + f". The system offers: {offer_list}")
    outputs = [n for n, p in mine.items() if p.causality == "output"]
    if spec is not None:
        record, final = list(spec.record), list(spec.final)
    else:
        record, final = ["U"], []
    parameters = {n for n, p in mine.items() if p.causality == "parameter"}
    for n in record + final:
        if n not in outputs:
            raise SystemStructureError(f"--controller {choice}: the registry records {n!r}, "
                                       "which the FMU does not output")
    return ControllerWiring(label, key, path, sources, spec, record, final, parameters, warnings)


def gain_values(wiring: ControllerWiring, gains: str) -> dict:
    """The FMU parameters of a gain set (registry name, or a tune.json of this controller)."""
    spec = wiring.spec
    if spec is None:
        if gains not in ("default", None):
            raise SystemStructureError(f"--gains {gains}: a third-party controller takes its "
                                       "parameters with --set controller.NAME=VALUE")
        return {}
    if gains in spec.gain_sets:
        return dict(spec.gain_sets[gains])
    if str(gains).endswith(".json"):
        return load_gains(Path(gains), spec)
    raise SystemStructureError(f"--gains {gains!r}: controller {spec.name} has "
                               f"{', '.join(spec.gain_sets)} or a tune.json")


def load_gains(path: Path, spec: ControllerSpec) -> dict:
    """``best.parameters`` (or, for the MRSMC, ``best.gains``) of a tune.json."""
    import json
    try:
        data = json.loads(Path(path).read_text())
        best = data["best"]
        found = best.get("parameters", best.get("gains"))
        if data.get("controller", "mrsmc") != spec.name:
            raise ValueError(f"it was tuned for {data.get('controller', 'mrsmc')}")
        if not data.get("verdict", {}).get("recommended", True):
            raise ValueError("its verdict is not 'recommended'")
        values = {k: float(v) for k, v in dict(found).items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise SystemStructureError(f"--gains {path}: not a tune.json of {spec.name} ({exc})") from None
    for k, v in values.items():
        if not math.isfinite(v):
            raise SystemStructureError(f"--gains {path}: {k} = {v!r} is not finite")
    return values
