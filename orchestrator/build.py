"""Build the self-contained FMUs with pythonfmu.

Each FMU gets, inside ``resources/``, its slave module, a private copy of the
shared FMI support (``<module>_fmi.py``) and a private copy of the physics core
(``<module>_physics/``). The private names keep FMUs apart when a host loads
several of them into one Python interpreter (the first module of a given
name imported wins).

The build runs pythonfmu in a child process: pythonfmu imports the slave
module to write the model description, and that import must not leak into
the process that will later load the FMUs.
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import amdcosim_physics

DEFAULT_OUT = Path("build") / "fmus"


@dataclass(frozen=True)
class FmuSource:
    """One FMU: its file name, source folder and slave-module name."""

    name: str          # FMU file stem: build/fmus/<name>.fmu
    folder: str        # folder under fmus/
    module: str        # slave module (file fmus/<folder>/<module>.py)
    physics: bool = True       # carries a private copy of the physics core
    records: bool = False      # carries the record readers and the embedded record

    @property
    def fmi_module(self) -> str:
        return f"{self.module}_fmi"

    @property
    def physics_package(self) -> str:
        return f"{self.module}_physics"


def _fmus() -> dict[str, FmuSource]:
    from .controllers import CONTROLLERS          # the controllers' FMUs come from their registry
    return {
        "plant": FmuSource("plant", "plant", "amd_plant"),
        "estimator": FmuSource("estimator", "estimator", "amd_estimator"),
        **{c.fmu: FmuSource(c.fmu, c.folder, c.module) for c in CONTROLLERS.values()},
        "ground_motion": FmuSource("ground_motion", "ground_motion", "amd_ground_motion",
                                   physics=False, records=True),
    }


FMUS = _fmus()


def fmu_sources_root() -> Path:
    return Path(str(resources.files("amd_cosim_fmus")))


def fmu_path(name: str, out: Path | str = DEFAULT_OUT) -> Path:
    return Path(out) / f"{name}.fmu"


def _stage(src: FmuSource, staging: Path) -> tuple[Path, list[Path]]:
    root = fmu_sources_root()
    script = staging / f"{src.module}.py"
    shutil.copy2(root / src.folder / f"{src.module}.py", script)
    fmi = staging / f"{src.fmi_module}.py"
    shutil.copy2(root / "common" / "amd_fmi.py", fmi)
    extra = [fmi]
    if src.physics:
        physics = staging / src.physics_package
        shutil.copytree(Path(amdcosim_physics.__file__).parent, physics,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        extra.append(physics)
    if src.records:
        from . import records
        module = staging / f"{src.module}_records.py"
        shutil.copy2(Path(records.__file__), module)
        folder = staging / "records"
        folder.mkdir()
        shutil.copy2(records.elcentro_peer().source, folder)
        extra += [module, folder]
    return script, extra


def build_one(name: str, out: Path | str = DEFAULT_OUT) -> Path:
    """Build one FMU in this process (used by the child process)."""
    from pythonfmu.builder import FmuBuilder

    src = FMUS[name]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"amdcosim_{name}_") as tmp:
        script, project_files = _stage(src, Path(tmp))
        dest = fmu_path(name, out)
        FmuBuilder.build_FMU(script, dest=dest, project_files=project_files,
                             canGetAndSetFMUstate=True, canSerializeFMUstate=True)
    return dest


def build_all(out: Path | str = DEFAULT_OUT, names=None, quiet: bool = False) -> list[Path]:
    """Build FMUs, each in a fresh child interpreter; returns their paths."""
    names = list(names or FMUS)
    paths = []
    for name in names:
        if name not in FMUS:
            raise ValueError(f"unknown FMU {name!r}; known: {', '.join(FMUS)}")
        cmd = [sys.executable, "-m", "amd_cosim.build", "--child", name, "--out", str(out)]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"building the {name} FMU failed:\n{proc.stdout}{proc.stderr}")
        paths.append(fmu_path(name, out))
        if not quiet:
            print(f"built {fmu_path(name, out)}", file=sys.stderr)
    return paths


def ensure_built(out: Path | str = DEFAULT_OUT, names=None) -> dict[str, Path]:
    """Build the FMUs that are missing or older than their sources."""
    names = list(names or FMUS)
    from . import records
    newest_source = max(
        [f.stat().st_mtime
         for folder in (fmu_sources_root(), Path(amdcosim_physics.__file__).parent)
         for f in folder.rglob("*.py")] + [Path(records.__file__).stat().st_mtime])
    stale = [n for n in names
             if not fmu_path(n, out).exists() or fmu_path(n, out).stat().st_mtime < newest_source]
    if stale:
        build_all(out, stale)
    return {n: fmu_path(n, out) for n in names}


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m amd_cosim.build")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--out", default=str(DEFAULT_OUT))
    args = ap.parse_args(argv)
    if args.child:
        build_one(args.child, args.out)
    else:
        build_all(args.out)


if __name__ == "__main__":
    main()
