"""Shared fixtures: the shared data folder and FMUs built once per session."""
import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def data_dir() -> Path:
    """AMD_COSIM_DATA, else ../shared/data beside the repository."""
    env = os.environ.get("AMD_COSIM_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    d = data_dir()
    if not (d / "elcentro_1940_s00e.txt").exists():
        pytest.fail(f"shared El Centro S00E record not found in {d} (set AMD_COSIM_DATA)")
    return d


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory) -> Path:
    from amd_cosim import build
    out = tmp_path_factory.mktemp("fmus")
    build.build_all(out, quiet=True)
    return out


@pytest.fixture(scope="session")
def elcentro_490():
    """Embedded El Centro (PEER RSN6 ELC180) at 490 Gal on the 1 kHz grid, 100 s."""
    from amd_cosim.records import elcentro_peer
    return elcentro_peer().scaled_to(4.9).on_grid(0.001, 100.0)


@pytest.fixture(scope="session")
def paper_model():
    from amdcosim_physics import PlantModel
    return PlantModel.build(configuration="tmd")


#: the known upstream crash (README, "Known upstream problem"): pythonfmu 0.7's export
#: library corrupts the heap when a process that freed an instance exits (SIGABRT)
PYTHONFMU_ABORT = "pythonfmu 0.7 abort at exit (issue 12)"


def expect_clean_exit(proc, what: str) -> None:
    """Call after the results of ``proc`` (a finished subprocess) have been checked.

    Exit 0 passes; the known pythonfmu 0.7 abort (SIGABRT: -6, or 134 through a shell)
    is an expected failure, never a pass; any other exit fails the test."""
    if proc.returncode == 0:
        return
    if proc.returncode in (-6, 134):
        pytest.xfail(f"{PYTHONFMU_ABORT}: {what} exited {proc.returncode}")
    pytest.fail(f"{what} exited {proc.returncode}: {(proc.stdout or '')[-1000:]}"
                f"{(proc.stderr or '')[-2000:]}")
