"""Shared fixtures and helpers: the shared data folder, the FMUs built once per session, and
the one way the tests run the ``amd-cosim`` command."""
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: the installed command of the venv running the tests
AMD_COSIM = str(Path(sys.executable).parent / "amd-cosim")


def data_dir() -> Path:
    """Where the package finds it: AMD_COSIM_DATA, else shared/data above the repository."""
    from amd_cosim.records.library import shared_data_dir
    return shared_data_dir()


def cli_env(env: dict | None = None) -> dict:
    """The test process's environment with ``env``'s changes (a value None removes it)."""
    out = dict(os.environ)
    for k, v in (env or {}).items():
        if v is None:
            out.pop(k, None)
        else:
            out[k] = str(v)
    return out


def run_cli(*args, cwd=None, env: dict | None = None,
            timeout: float = 1800) -> subprocess.CompletedProcess:
    """``amd-cosim ARGS...`` in a child process: its exit status and its output as text."""
    return subprocess.run([AMD_COSIM, *map(str, args)], capture_output=True, text=True, cwd=cwd,
                          env=cli_env(env), timeout=timeout)


def run_cli_line(line: str, **kw) -> subprocess.CompletedProcess:
    """A command line as the README writes it (``amd-cosim ...``), through :func:`run_cli`."""
    argv = shlex.split(line)
    assert argv[0] == "amd-cosim", line
    return run_cli(*argv[1:], **kw)


def start_cli(*args, cwd=None, env: dict | None = None, **popen) -> subprocess.Popen:
    """``amd-cosim ARGS...`` started, not waited for (to interrupt or kill it); text pipes
    for stdout and stderr unless ``popen`` says otherwise."""
    popen.setdefault("stdout", subprocess.PIPE)
    popen.setdefault("stderr", subprocess.PIPE)
    return subprocess.Popen([AMD_COSIM, *map(str, args)], cwd=cwd, env=cli_env(env), text=True,
                            **popen)


def in_folder_with_fmus(work: Path, fmu_dir: Path) -> Path:
    """``work`` made a working folder whose build/fmus is the session's FMUs (as after
    `amd-cosim build`), for the README's commands that rely on the default --fmus."""
    (work / "build").mkdir(parents=True)
    (work / "build" / "fmus").symlink_to(fmu_dir, target_is_directory=True)
    return work


def build_fmus(out: Path, names=None, quiet: bool = True) -> dict:
    """Build FMUs into ``out`` (each in a fresh interpreter, as `amd-cosim build` does);
    ``{name: path}``. The one place a test builds FMUs."""
    from amd_cosim.cosim import build
    names = list(names or build.FMUS)
    build.build_all(out, names, quiet=quiet)
    return {n: build.fmu_path(n, out) for n in names}


@pytest.fixture(scope="session")
def shared_data() -> Path:
    d = data_dir()
    if not (d / "elcentro_1940_s00e.txt").exists():
        pytest.fail(f"shared El Centro S00E record not found in {d} (set AMD_COSIM_DATA)")
    return d


@pytest.fixture(scope="session")
def fmus(tmp_path_factory) -> dict:
    """Every FMU built once for the session: ``{name: path}``."""
    return build_fmus(tmp_path_factory.mktemp("fmus"))


@pytest.fixture(scope="session")
def fmu_dir(fmus) -> Path:
    """The folder of the session's FMUs (``--fmus`` of the commands)."""
    (folder,) = {p.parent for p in fmus.values()}
    return folder


@pytest.fixture(scope="session")
def elcentro_490():
    """Embedded El Centro (PEER RSN6 ELC180) at 490 Gal on the 1 kHz grid, 100 s."""
    from amd_cosim.records.library import elcentro_peer
    return elcentro_peer().scaled_to(4.9).on_grid(0.001, 100.0)


@pytest.fixture(scope="session")
def paper_model():
    from amdcosim_physics import PlantModel
    return PlantModel.build(configuration="tmd")


def expect_clean_exit(proc, what: str) -> None:
    """Call after the results of ``proc`` (a finished subprocess) have been checked.

    Exit 0 passes; anything else fails the test, an abort at exit included (amd-cosim's
    export library survives freeing and exit: the pythonfmu 0.7 abort of issue 12 is gone)."""
    if proc.returncode == 0:
        return
    pytest.fail(f"{what} exited {proc.returncode}: {(proc.stdout or '')[-1000:]}"
                f"{(proc.stderr or '')[-2000:]}")


def range_case_criterion(r: dict) -> float:
    """A range tune's per-case criterion written out by hand (tuning/cases.py's
    case_criterion): mean over stories of (peak + L2)/2 over the TMD's, half the mean
    floor acceleration ratio, 10 x every ratio's excess over 0.98."""
    import numpy as np
    pk, l2 = np.array(r["peak_amd_over_tmd"]), np.array(r["l2_amd_over_tmd"])
    acc = np.array(r["peak_acc_amd_over_tmd"])
    ex = np.maximum(0.0, np.concatenate([pk, l2, acc]) - 0.98)
    return float(np.mean((pk + l2) / 2) + 0.5 * np.mean(acc) + 10 * np.sum(ex))
