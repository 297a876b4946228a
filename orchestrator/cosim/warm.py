"""The FMUs' compiled kernels, filled before a run: the first run's compile wait, halved.

Every FMU of a build carries the same copy of the physics core. On first use on a
machine its numba kernels are compiled (about 30 s of one core for the paper's loop,
most of it the estimator's UKF) and cached on disk, where every FMU of that build finds
them (``fmus/common/amd_fmi.py``, ``import_core``: the core is imported from
``<cache>/amd_core_<hash>/`` under that name). Inside a co-simulation the FMUs compile
one after the other, in the host's one interpreter. :func:`ensure_warm` instead steps
the FMUs a run needs, each for a few steps, in child processes, one per CPU core: the
estimator alone (the longest) and the others beside it; the run that follows loads the
compiled kernels from the cache.

A marker per FMU in the cache folder (``.warm-<fmu file name>``) records that its
kernels are there; a cleared cache has no marker, so the next run warms it again. A
warm-up that fails says so and the run goes on: the FMUs then compile on first use,
as they would without it, and a real fault shows in the run itself.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
import time
from pathlib import Path

import amdcosim_physics

#: communication steps each FMU takes in its warm-up (the kernels of a doStep compile on
#: the first; the rest run the paths that follow it, e.g. the sigma points' redraw)
WARM_STEPS = 20
#: the FMU whose kernels take longest to compile: warmed in a child of its own
LONGEST = "estimator"


def core_hash(folder: Path | None = None) -> str:
    """The content hash of the physics core (every ``*.py`` file, by its path relative to
    the package and its bytes; sha256, 16 hex digits): the one ``import_core`` computes
    over an FMU's copy, so the two name the same cache folder."""
    folder = Path(amdcosim_physics.__file__).parent if folder is None else Path(folder)
    h = hashlib.sha256()
    for f in sorted(folder.rglob("*.py")):
        h.update(str(f.relative_to(folder)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def kernel_cache_dir() -> Path:
    """Where the FMUs of a build from these sources keep their compiled kernels:
    ``$AMD_COSIM_CACHE``, else ``$XDG_CACHE_HOME/amd-cosim`` or ``~/.cache/amd-cosim``,
    then ``amd_core_<hash>`` (the rule of the FMUs' ``cache_root`` and ``import_core``)."""
    env = os.environ.get("AMD_COSIM_CACHE")
    if env:
        root = Path(env)
    else:
        xdg = os.environ.get("XDG_CACHE_HOME")
        root = (Path(xdg) if xdg else Path.home() / ".cache") / "amd-cosim"
    return root / f"amd_core_{core_hash()}"


def marker(fmu: Path) -> Path:
    """The file that says the kernels ``fmu`` uses are compiled and cached."""
    return kernel_cache_dir() / f".warm-{Path(fmu).name}"


def cold(fmus) -> list[Path]:
    """The FMUs (paths) whose kernels are not yet in the cache."""
    return [Path(f) for f in dict.fromkeys(map(str, fmus)) if not marker(Path(f)).exists()]


def groups(fmus: list[Path], jobs: int) -> list[list[Path]]:
    """The children's shares: the estimator alone, the others spread over the rest
    (one child if ``jobs`` is 1)."""
    if jobs <= 1 or len(fmus) <= 1:
        return [list(fmus)]
    longest = [f for f in fmus if f.stem == LONGEST]
    rest = [f for f in fmus if f.stem != LONGEST]
    shares = [longest] if longest else []
    n = max(1, jobs - len(shares))
    shares += [rest[i::n] for i in range(n) if rest[i::n]]
    return shares


def ensure_warm(fmus, jobs: int | None = None, out=sys.stderr) -> float:
    """Compile and cache the kernels of the FMUs ``fmus`` (paths) that are cold, in up
    to ``jobs`` child processes at once (default: one per CPU core); returns the wall
    time it took (0 when all were warm). Never raises for a failed warm-up: it says so
    on ``out`` and the run compiles on first use."""
    todo = cold(fmus)
    if not todo:
        return 0.0
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    shares = groups(todo, jobs)
    print(f"compiling the numba kernels of the {', '.join(f.stem for f in todo)} FMU"
          f"{'s' if len(todo) > 1 else ''} (first use of this build on this machine, "
          f"{len(shares)} process{'es' if len(shares) > 1 else ''} in parallel; cached in "
          f"{kernel_cache_dir()}, later runs start at once)", file=out, flush=True)
    t0 = time.perf_counter()
    procs = [(share, subprocess.Popen(
        [sys.executable, "-m", "amd_cosim.cosim.warm", *map(str, share)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)) for share in shares]
    for share, proc in procs:
        text, _ = proc.communicate()
        if proc.returncode != 0:
            last = (text.strip().splitlines() or ["(no output)"])[-1]
            print(f"warning: compiling the kernels of {', '.join(f.stem for f in share)} "
                  f"ahead of the run failed ({last}); they compile on first use instead",
                  file=out)
    wall = time.perf_counter() - t0
    print(f"kernels compiled and cached in {wall:.1f} s", file=out)
    return wall


def warm_one(fmu: Path, steps: int = WARM_STEPS, step: float = 0.001) -> None:
    """Step ``fmu`` alone for ``steps`` steps at its start values (inputs at their
    starts), then write its marker: the kernels its doStep runs are then cached."""
    from fmpy import simulate_fmu
    simulate_fmu(str(fmu), stop_time=steps * step, step_size=step, output_interval=step,
                 fmi_type="CoSimulation")
    m = marker(fmu)
    m.parent.mkdir(parents=True, exist_ok=True)
    m.write_text(f"{fmu}\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m amd_cosim.cosim.warm",
                                 description="compile and cache the kernels of FMUs")
    ap.add_argument("fmus", nargs="+", type=Path)
    args = ap.parse_args(argv)
    for fmu in args.fmus:
        warm_one(fmu)
    return 0


if __name__ == "__main__":
    sys.exit(main())
