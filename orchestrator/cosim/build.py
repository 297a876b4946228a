"""Build the self-contained FMUs with pythonfmu.

Each FMU gets, inside ``resources/``, its slave module, a private copy of the
shared FMI support (``<module>_fmi.py``) and a private copy of the physics core
(``<module>_physics/``). The private names keep FMUs apart when a host loads
several of them into one Python interpreter (the first module of a given
name imported wins).

The build runs pythonfmu in a child process: pythonfmu imports the slave
module to write the model description, and that import must not leak into
the process that will later load the FMUs.

The linux64 binary is amd-cosim's own FMI export library (fmus/bridge/amd_fmi2.c),
compiled here with the system's C compiler ($AMD_COSIM_CC, else gcc or cc) and packed
in place of pythonfmu's, with ``resources/amd_bridge.cfg`` recording where the FMU finds
Python (docs/interoperability.md). Without a compiler the build says so and keeps
pythonfmu's library. The win64 binary is the same library cross-compiled with mingw-w64
(``x86_64-w64-mingw32-gcc`` on PATH) into ``binaries/win64/<modelIdentifier>.dll``; without
the cross-compiler (or without the linux64 library, whose configuration it shares) the
FMU keeps pythonfmu's win64 binary and the build says so (docs/interoperability.md).
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import amdcosim_physics

DEFAULT_OUT = Path("build") / "fmus"


#: fmus/common/ file -> the suffix of its private name in each FMU (<module>_<suffix>):
#: the FMI slave base, the parameter port declarations, the input guard, the
#: controllers' shared ports
COMMON_MODULES = {"amd_fmi.py": "fmi", "amd_declare.py": "declare", "amd_guard.py": "guard",
                  "amd_controller_ports.py": "ports"}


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

    def common_modules(self) -> dict[str, str]:
        """Private module name -> file of fmus/common/ packed beside the slave module
        (each FMU imports them by these names: ``from amd_plant_fmi import ...``)."""
        return {f"{self.module}_{suffix}": file for file, suffix in COMMON_MODULES.items()}

    @property
    def physics_package(self) -> str:
        return f"{self.module}_physics"


def _fmus() -> dict[str, FmuSource]:
    from ..controllers import CONTROLLERS          # the controllers' FMUs come from their registry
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
    extra = []
    for name, file in src.common_modules().items():
        extra.append(staging / f"{name}.py")
        shutil.copy2(root / "common" / file, extra[-1])
    if src.physics:
        physics = staging / src.physics_package
        shutil.copytree(Path(amdcosim_physics.__file__).parent, physics,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        extra.append(physics)
    if src.records:
        from ..records import library as records
        module = staging / f"{src.module}_records.py"
        shutil.copy2(Path(records.__file__), module)
        folder = staging / "records"
        folder.mkdir()
        shutil.copy2(records.elcentro_peer().source, folder)
        extra += [module, folder]
    return script, extra


BRIDGE_SOURCE = "bridge/amd_fmi2.c"
BRIDGE_CONFIG = "resources/amd_bridge.cfg"


def c_compiler() -> str | None:
    """The C compiler: $AMD_COSIM_CC (empty or 'none': no compiler), else gcc or cc."""
    cc = os.environ.get("AMD_COSIM_CC")
    if cc is None:
        cc = shutil.which("gcc") or shutil.which("cc") or ""
    return cc if cc and shutil.which(cc) else None


def compile_shared(source: Path, lib: Path) -> str | None:
    """Compile one C file into a shared library; None on success, else why not."""
    cc = c_compiler()
    if cc is None:
        where = (f"AMD_COSIM_CC={os.environ['AMD_COSIM_CC']!r}" if "AMD_COSIM_CC" in os.environ
                 else "gcc, cc")
        return f"no C compiler found ({where})"
    cmd = [cc, "-shared", "-fPIC", "-O2", "-std=c11", "-fvisibility=hidden", "-Wl,-Bsymbolic",
           "-o", str(lib), str(source), "-ldl", "-lpthread"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        return f"{cc} failed: {(proc.stderr or proc.stdout).strip()[-500:]}"
    return None


def compile_cached(source: Path, stem: str) -> Path | None:
    """A shared library of ``source`` compiled once per content and compiler, kept in
    the temporary folder; None without a working compiler."""
    import hashlib
    cc = c_compiler()
    if cc is None:
        return None
    key = hashlib.sha256(Path(source).read_bytes() + cc.encode()).hexdigest()[:16]
    folder = Path(tempfile.gettempdir()) / f"amd-cosim-{os.getuid()}"
    lib = folder / f"{stem}-{key}.so"
    if not lib.exists():
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / f".{stem}-{key}-{os.getpid()}.so"
        if compile_shared(Path(source), tmp) is not None:
            return None
        os.replace(tmp, lib)
    return lib


def compile_bridge(folder: Path, quiet: bool = False) -> Path | None:
    """Compile the export library into ``folder``; None (and a plain message) without a
    working C compiler: the FMUs then keep pythonfmu's library."""
    lib = Path(folder) / "libamd_fmi2.so"
    why = compile_shared(fmu_sources_root() / BRIDGE_SOURCE, lib)
    if why is None:
        return lib
    if not quiet:
        print(f"amd-cosim build: {why}; the FMUs keep pythonfmu 0.7's export library, "
              "which may abort at process exit (docs/interoperability.md)", file=sys.stderr)
    return None


WIN64_CC = "x86_64-w64-mingw32-gcc"
# a self-contained DLL: libgcc (and any winpthreads) linked in, so it imports only KERNEL32
# and msvcrt; stripped, no timestamp, so the same source gives the same bytes
WIN64_FLAGS = ["-shared", "-O2", "-std=c11", "-s", "-static", "-static-libgcc",
               "-Wl,--no-insert-timestamp"]


def compile_win64_bridge(folder: Path, quiet: bool = False) -> Path | None:
    """Cross-compile the export library for win64 into ``folder``; None (and a plain
    message) without the mingw-w64 cross-compiler: the FMUs keep pythonfmu's win64 binary."""
    cc = shutil.which(WIN64_CC)
    why = f"no {WIN64_CC} on PATH"
    if cc is not None:
        lib = Path(folder) / "amd_fmi2.dll"
        proc = subprocess.run([cc, *WIN64_FLAGS, "-o", str(lib),
                               str(fmu_sources_root() / BRIDGE_SOURCE)],
                              capture_output=True, text=True)
        if proc.returncode == 0:
            return lib
        why = f"{WIN64_CC} failed: {(proc.stderr or proc.stdout).strip()[-500:]}"
    if not quiet:
        print(f"amd-cosim build: {why}; the FMUs keep pythonfmu 0.7's win64 export library "
              "(docs/interoperability.md)", file=sys.stderr)
    return None


def win64_library(fmu: Path | str) -> str:
    """Which win64 export library an FMU carries: 'amd-cosim' or 'pythonfmu'."""
    with zipfile.ZipFile(fmu) as z:
        dll = [n for n in z.namelist() if n.startswith("binaries/win64/") and n.endswith(".dll")]
        return "amd-cosim" if dll and b"AMD_COSIM_LIBPYTHON" in z.read(dll[0]) else "pythonfmu"


def runtime_config(src: FmuSource, guid: str) -> str:
    """resources/amd_bridge.cfg: the slave's modules and where Python was at build time."""
    lines = ["# amd-cosim FMI export library: where this FMU finds Python (amd-cosim build).",
             "# AMD_COSIM_LIBPYTHON overrides libpython; PYTHONHOME and PYTHONPATH work as usual.",
             f"module={src.module}", f"fmi_module={src.fmi_module}", f"guid={guid}"]
    if sysconfig.get_config_var("Py_ENABLE_SHARED"):
        lib = Path(sysconfig.get_config_var("LIBDIR")) / sysconfig.get_config_var("INSTSONAME")
        if lib.exists():
            lines.append(f"libpython={lib}")
    lines.append(f"home={sys.base_prefix}")
    for p in dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]):
        lines.append(f"path={p}")
    return "\n".join(lines) + "\n"


def install_bridge(fmu: Path, library: Path, src: FmuSource, win64: Path | None = None) -> None:
    """Replace the FMU's linux64 binary (and, given ``win64``, its win64 binary) by the
    export library and add its configuration."""
    from xml.etree import ElementTree
    with zipfile.ZipFile(fmu) as z:
        entries = [(info, z.read(info.filename)) for info in z.infolist()]
        md = ElementTree.fromstring(z.read("modelDescription.xml"))
    identifier = md.find("CoSimulation").get("modelIdentifier")
    binary = f"binaries/linux64/{identifier}.so"
    dll = f"binaries/win64/{identifier}.dll"
    replaced = (binary, BRIDGE_CONFIG) + ((dll,) if win64 is not None else ())
    tmp = fmu.with_suffix(".fmu.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for info, data in entries:
            if info.filename not in replaced:
                z.writestr(info, data)
        z.write(library, binary)
        if win64 is not None:
            z.write(win64, dll)
        z.writestr(BRIDGE_CONFIG, runtime_config(src, md.get("guid")))
    os.replace(tmp, fmu)


def export_library(fmu: Path | str) -> str:
    """Which export library an FMU carries: 'amd-cosim' or 'pythonfmu'."""
    with zipfile.ZipFile(fmu) as z:
        return "amd-cosim" if BRIDGE_CONFIG in z.namelist() else "pythonfmu"


def build_one(name: str, out: Path | str = DEFAULT_OUT, bridge: Path | None = None,
              win64: Path | None = None) -> Path:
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
    if bridge is not None:
        install_bridge(dest, Path(bridge), src, Path(win64) if win64 else None)
    return dest


def build_all(out: Path | str = DEFAULT_OUT, names=None, quiet: bool = False,
              jobs: int | None = None) -> list[Path]:
    """Build FMUs, each in a fresh child interpreter, ``jobs`` at a time (default: one
    per CPU core); returns their paths in the order of ``names``."""
    names = list(names or FMUS)
    for name in names:
        if name not in FMUS:
            raise ValueError(f"unknown FMU {name!r}; known: {', '.join(FMUS)}")
    jobs = max(1, int(jobs or os.cpu_count() or 1))
    with tempfile.TemporaryDirectory(prefix="amdcosim_bridge_") as tmp:
        bridge = compile_bridge(Path(tmp))
        # the win64 library reads the configuration installed with the linux64 one
        win64 = compile_win64_bridge(Path(tmp)) if bridge is not None else None
        running: list[tuple[str, subprocess.Popen]] = []
        failures = []
        for i, name in enumerate(names):
            running.append((name, _start_child(name, out, bridge, win64)))
            # keep at most `jobs` children; at the end, wait for every one
            while running and (len(running) >= jobs or i == len(names) - 1):
                done, proc = running.pop(0)
                stdout, stderr = proc.communicate()
                if proc.returncode != 0:
                    failures.append(f"building the {done} FMU failed:\n{stdout}{stderr}")
                elif not quiet:
                    fmu = fmu_path(done, out)
                    print(f"built {fmu} (linux64: {export_library(fmu)}, win64: "
                          f"{win64_library(fmu)} export library)", file=sys.stderr)
        if failures:
            raise RuntimeError("\n".join(failures))
    return [fmu_path(name, out) for name in names]


def _start_child(name: str, out, bridge: Path | None,
                 win64: Path | None = None) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "amd_cosim.cosim.build", "--child", name, "--out", str(out)]
    if bridge is not None:
        cmd += ["--bridge", str(bridge)]
        if win64 is not None:
            cmd += ["--win64", str(win64)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def ensure_built(out: Path | str = DEFAULT_OUT, names=None) -> dict[str, Path]:
    """Build the FMUs that are missing or older than their sources."""
    names = list(names or FMUS)
    from ..records import library as records
    newest_source = max(
        [f.stat().st_mtime
         for folder in (fmu_sources_root(), Path(amdcosim_physics.__file__).parent)
         for pattern in ("*.py", "*.c") for f in folder.rglob(pattern)] + [Path(records.__file__).stat().st_mtime])
    stale = [n for n in names
             if not fmu_path(n, out).exists() or fmu_path(n, out).stat().st_mtime < newest_source]
    if stale:
        print(f"building the {', '.join(stale)} FMU{'s' if len(stale) > 1 else ''} into {out}/ "
              "(missing or older than their sources; pythonfmu, a few seconds each)",
              file=sys.stderr)
        build_all(out, stale)
    return {n: fmu_path(n, out) for n in names}


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m amd_cosim.cosim.build")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--out", default=str(DEFAULT_OUT))
    ap.add_argument("--bridge", help=argparse.SUPPRESS)
    ap.add_argument("--win64", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        build_one(args.child, args.out, args.bridge, args.win64)
    else:
        build_all(args.out)


if __name__ == "__main__":
    main()
