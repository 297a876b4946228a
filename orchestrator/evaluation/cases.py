"""The benchmark sweep's definition: its settings, its cases, the options that plan it
and the versions that pin it (evaluation/benchmark.py runs it)."""
from __future__ import annotations

import hashlib
import json
import math
import os
import re
import subprocess
from dataclasses import asdict, dataclass, field
from importlib import metadata
from pathlib import Path

from ..records.library import GroundMotion, record_ids
from ..records.intensity import SCALES

#: the controller's safe mode per case (scenario.safety_metrics), columns of the table
SAFETY_COLUMNS = ("safe_mode", "safe_mode_at_s", "safe_mode_reason", "health_alarm_at_s",
                  "health_alarm_reason", "sensor_isolated", "sensor_isolated_at_s")
#: plant outputs the criteria need beyond what every run records
CRITERIA_RECORD = {"plant": ([f"interstory_drift_{i}" for i in (1, 2, 3)]
                             + [f"abs_acceleration_{i}" for i in (1, 2, 3)]
                             + ["story_force_1", "displacement_3", "velocity_3", "damper_stroke",
                                "damper_velocity"]
                             + [f"hysteretic_state_{i}" for i in (1, 2, 3)])}
PLANT_PARAMETERS = ([f"{p}_{i}" for p in ("m", "k", "Dy", "alpha", "A", "beta", "gamma")
                     for i in (1, 2, 3)])
G = 9.80665


class BenchmarkError(ValueError):
    """A benchmark option is not usable (named in the message)."""


@dataclass(frozen=True)
class Settings:
    """Everything besides the case that decides a case's result."""

    duration: float = 100.0
    step: float = 0.001
    scale: str = "pga"
    gains: str = "auto"                # auto: each controller's set for the limits, as run
    observer: str = "modified"
    noise_rms: float = 0.05
    force_limit: float = 0.0
    stroke_limit: float = 0.0
    sets: dict = field(default_factory=dict)
    controller: str = "mrsmc"          # of the amd strategy: controllers.py name or a .fmu path,
                                       # or a comma list: each its own strategy amd[NAME]

    def key(self) -> dict:
        return json.loads(json.dumps(asdict(self), sort_keys=True))

    @property
    def controllers(self) -> list[str]:
        return [c.strip() for c in self.controller.split(",") if c.strip()]

    def scenario(self, motion: GroundMotion | None, pga: float = 4.9,
                 controller: str = "mrsmc"):
        """The :class:`~amd_cosim.evaluation.scenario.Scenario` of one case of this sweep."""
        from ..controllers.setup import ControllerChoice, EstimatorOptions
        from .scenario import Scenario
        return Scenario(record=motion, pga=pga, duration=self.duration, step=self.step,
                        sets={k: dict(v) for k, v in self.sets.items()},
                        force_limit=self.force_limit, stroke_limit=self.stroke_limit,
                        controller=ControllerChoice(controller, self.gains),
                        estimator=EstimatorOptions(self.observer, self.noise_rms))


#: the amd strategy of one controller of several: amd[lqg], amd[mrsmc], amd[Path.fmu]
_PER_CONTROLLER = re.compile(r"amd\[(.+)\]")


def expand_strategies(strategies: list[str], settings: Settings) -> list[str]:
    """With several ``--controller`` values, ``amd`` becomes one strategy per controller,
    ``amd[NAME]`` (a .fmu by its file name); ``amd-oracle`` stays the MRSMC's."""
    names = settings.controllers
    if len(names) < 2:
        return list(strategies)
    out = []
    for s in strategies:
        out += [f"amd[{_short(c)}]" for c in names] if s == "amd" else [s]
    return out


def _short(controller: str) -> str:
    return controller if not controller.lower().endswith(".fmu") else Path(controller).name


def strategy_controller(strategy: str, settings: Settings) -> tuple[str, str]:
    """A case's strategy of ``run`` and the controller it runs (``strategy_controller``
    inverts :func:`expand_strategies`)."""
    m = _PER_CONTROLLER.fullmatch(strategy)
    names = settings.controllers
    if m:
        return "amd", next(c for c in names if _short(c) == m.group(1))
    if len(names) > 1:                      # none, tmd, amd-oracle: the MRSMC's system
        return strategy, "mrsmc"
    return strategy, names[0]


@dataclass(frozen=True)
class Case:
    record: str
    intensity: float
    strategy: str

    @property
    def key(self) -> str:
        safe = self.record.replace(":", "_").replace("/", "_").replace(os.sep, "_")
        return f"{safe}__{self.intensity:g}__{self.strategy}"


# ------------------------------------------------------------------ options
def parse_list(text: str, option: str) -> list[str]:
    items = [s.strip() for s in str(text).split(",") if s.strip()]
    if not items:
        raise BenchmarkError(f"{option} {text!r}: give at least one value")
    return items


def parse_intensities(text: str) -> list[float]:
    out = []
    for s in parse_list(text, "--intensities"):
        try:
            v = float(s)
        except ValueError:
            raise BenchmarkError(f"--intensities: {s!r} is not a number") from None
        if not (math.isfinite(v) and v > 0):
            raise BenchmarkError(f"--intensities: {s!r} must be > 0")
        out.append(v)
    return out


def strategy_names() -> list[str]:
    """The strategies ``run`` knows (the orchestrator's one registry)."""
    from .scenario import STRATEGIES
    return list(STRATEGIES)


def plan(suite: str | None, records: str | None, intensities: str, strategies: str,
         scale: str) -> tuple[list[str], list[float], list[str]]:
    """Check the options (before any work) and return records, intensities, strategies."""
    if scale not in SCALES:
        raise BenchmarkError(f"--scale {scale!r}: expected pga or sa")
    known = strategy_names()
    strat = parse_list(strategies, "--strategies")
    for s in strat:
        if s not in known:
            raise BenchmarkError(f"--strategies: unknown strategy {s!r}; available: {', '.join(known)}")
    if "none" not in strat:
        strat = ["none"] + strat            # every criterion is normalised by it
    suite_ids = None
    if suite:
        suite_ids = []
        for name in parse_list(suite, "--suite"):
            suite_ids += [r for r in record_ids(name) if r not in suite_ids]
    if records:
        ids = parse_list(records, "--records")
        if suite_ids is not None:
            in_suite = set(suite_ids)
            bad = [r for r in ids if r not in in_suite]
            if bad:
                raise BenchmarkError(f"--records: {bad[0]!r} is not in suite {suite!r}")
    elif suite_ids is not None:
        ids = suite_ids
    else:
        raise BenchmarkError("give --suite NAME or --records ID,...")
    if len(set(ids)) != len(ids):
        raise BenchmarkError("--records: an id is listed twice")
    return ids, parse_intensities(intensities), list(dict.fromkeys(strat))


# ------------------------------------------------------------------ versions
def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def code_version() -> str:
    """The package version and, in a git checkout, the commit (``+dirty`` if modified)."""
    version = metadata.version("amd-cosim")
    root = Path(__file__).resolve().parents[2]          # the checkout: orchestrator/../
    try:
        rev = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"],
                             capture_output=True, text=True, timeout=10)
        if rev.returncode == 0:
            dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--",
                                    "orchestrator", "fmus", "amdcosim_physics"],
                                   capture_output=True, text=True, timeout=10).stdout.strip()
            return f"{version}+g{rev.stdout.strip()}" + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return version


