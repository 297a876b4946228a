"""Fuzz every FMU (issue 11, section 4): seeded random parameters and inputs, each case in a
child process (tests/fuzz_driver.py). No case may end in fmi2Fatal, a crash, a hang, a
non-finite output read with status OK, or a refusal whose log does not name the variable.
CI runs 60-300 cases per FMU (the LQG's 60: each of its cases designs its filter for all 16
sensor subsets, 1.3 s a case in a loaded CI run, 155 s for 120); ``pytest -m fuzz`` runs 3000
per FMU."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

DRIVER = Path(__file__).with_name("fuzz_driver.py")
FMUS = ("plant", "estimator", "controller", "lqg", "ground_motion")
FAILURES = ("fatal", "crash", "hang", "non_finite_ok", "unlogged")


def fuzz(fmu_dir: Path, name: str, seed: int, cases: int, timeout_s: float = 30.0) -> dict:
    proc = subprocess.run([sys.executable, str(DRIVER), str(fmu_dir / f"{name}.fmu"), str(seed),
                           str(cases), str(timeout_s)], capture_output=True, text=True,
                          timeout=cases * timeout_s + 120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _check(result: dict, cases: int) -> None:
    counts = result["counts"]
    print(f"fuzz {result['fmu']}: {counts}")
    assert sum(counts.values()) == cases
    assert not any(counts.get(f) for f in FAILURES), json.dumps(result["failures"], indent=1)[:4000]
    # the generator reaches both sides: accepted cases and refused ones
    assert counts.get("ok", 0) > 0 and counts.get("refused", 0) > 0


@pytest.mark.parametrize("name, cases", [("plant", 300), ("estimator", 200), ("controller", 300),
                                         ("lqg", 60), ("ground_motion", 200)])
def test_fuzz_fmu(fmu_dir, name, cases):
    _check(fuzz(fmu_dir, name, seed=11, cases=cases), cases)


@pytest.mark.fuzz
@pytest.mark.parametrize("name", FMUS)
def test_fuzz_fmu_large(fmu_dir, name):
    _check(fuzz(fmu_dir, name, seed=1011, cases=3000), 3000)
