"""Every command README.md and docs/usage.md show, run exactly as written.

* README.md's first ```bash block holds the two set-up commands, kept exactly: the first
  (install and the main run) is run in a fresh copy of the project (marked ``paper``: a
  fresh install and the 100 s run take minutes); the second is the CI command itself
  (.ci/run).
* Every other ```bash block of README.md and docs/usage.md is run here: the blocks of one
  document in order, each as written (only an ERR trap put before it), by bash in one
  empty folder whose ``.venv`` is this test's environment and whose ``build/fmus`` holds
  copies of the session's FMUs. Every command must exit 0: no status is tolerated
  (issue 27; the pythonfmu 0.7 abort at exit is gone with amd-cosim's export library).
  What the commands wrote is then checked against an independent source.
* The other documents' ```bash blocks hold expensive commands (100 s runs, a tune):
  each ``amd-cosim`` command there is in :data:`ELSEWHERE` with the test that runs it as
  written, checked both ways (every such command is in the table, every entry is shown,
  and the named test exists and holds the command as a string).
* The ```text synopsis of docs/usage.md: every command and option it shows exists with
  the default it shows.
"""
import ast
import os
import re
import shlex
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
RUN_HERE = ("README.md", "docs/usage.md")
#: amd-cosim commands of the other documents' bash blocks -> the test that runs each as
#: written (file::function); those tests are marked paper where the command takes minutes
ELSEWHERE = {
    "amd-cosim export-fmu --duration 10 --out build/amd_loop.fmu":
        "tests/test_export_fmu.py::test_the_interoperability_recipe_runs_as_written",
    "amd-cosim run --force-limit 1e6 --stroke-limit 0.7":
        "tests/test_practical_control.py::test_readme_practical_runs_beat_the_tmd_without_static_force",
    "amd-cosim run --record elcentro-s00e --force-limit 1e6 --stroke-limit 0.7":
        "tests/test_practical_control.py::test_readme_practical_runs_beat_the_tmd_without_static_force",
    "amd-cosim run --controller lqg --record elcentro-s00e --force-limit 1e6 --stroke-limit 0.7":
        "tests/test_controller_contract.py::test_readme_lqg_commands",
    "amd-cosim tune --controller lqg --record elcentro-s00e --force-limit 1e6 --stroke-limit 0.7":
        "tests/test_controller_contract.py::test_readme_lqg_commands",
    "amd-cosim export-ssp --controller lqg --out build/amd_system_lqg.ssp":
        "tests/test_controller_contract.py::test_readme_export_ssp_with_the_lqg",
    "amd-cosim export-ssp --controller lqg --force-limit 1e6 --stroke-limit 0.7 --out build/amd_system_lqg_1MN.ssp":
        "tests/test_controller_contract.py::test_readme_export_ssp_with_the_lqg",
}


def blocks(doc: str, lang: str) -> list[str]:
    text = (REPO / doc).read_text()
    return [body for kind, body in re.findall(r"^```(\w*)\n(.*?)^```", text, flags=re.S | re.M)
            if kind == lang]


def commands_of(block: str) -> list[str]:
    """Commands of a block, continuation lines joined, comments kept."""
    return [c.strip() for c in block.replace("\\\n", " ").splitlines() if c.strip()]


def shown(doc: str) -> list[str]:
    """The bash blocks this test runs: all of the document's, README's first aside."""
    found = blocks(doc, "bash")
    return found[1:] if doc == "README.md" else found


def test_readme_keeps_its_first_two_commands():
    first = commands_of(blocks("README.md", "bash")[0])
    assert first == [
        "python3 -m venv .venv && .venv/bin/pip install -q -e . && .venv/bin/amd-cosim run",
        "python3 -m venv .venv && .venv/bin/pip install -q -e '.[test]' && .venv/bin/python -m pytest"]
    assert first[1] in (REPO / ".ci" / "run").read_text()
    assert (REPO / "README.md").read_text().startswith("# amd-cosim\n\n```bash\n" + "\n".join(first))


def run_blocks(doc: str, folder: Path, fmu_dir: Path) -> str:
    """The document's blocks in order in ``folder``; fails on any command that fails."""
    (folder / "build" / "fmus").mkdir(parents=True)
    (folder / ".venv").symlink_to(Path(sys.prefix))
    for fmu in fmu_dir.glob("*.fmu"):
        shutil.copy2(fmu, folder / "build" / "fmus" / fmu.name)
    log = folder.parent / f"{folder.name}.errors"
    env = {k: v for k, v in os.environ.items() if k != "VIRTUAL_ENV"}
    env["PATH"] = "/usr/bin:/bin"          # amd-cosim and fmpy only through the activation
    out = []
    for block in shown(doc):
        assert block.startswith("source .venv/bin/activate\n"), block
        script = f"trap 'echo \"$? $BASH_COMMAND\" >> {shlex.quote(str(log))}' ERR\n" + block
        p = subprocess.run(["bash", "-c", script], cwd=folder, env=env, capture_output=True,
                           text=True, timeout=1500)
        failures = log.read_text().splitlines() if log.exists() else []
        assert not failures and p.returncode == 0, \
            f"{doc}: {failures}, exit {p.returncode}\n{p.stdout[-2000:]}{p.stderr[-3000:]}"
        out.append(p.stdout)
    return "\n".join(out)


def test_the_readme_tour_runs_as_written(tmp_path, fmu_dir):
    out = run_blocks("README.md", tmp_path / "work", fmu_dir)
    work = tmp_path / "work"
    import json
    import pandas as pd
    import scipy.linalg
    from amd_cosim.records.library import catalog
    from paper_reference import K, M_S, shear_matrix
    # info: the bare frame's natural frequencies, sqrt of the eigenvalues of (K, M), Table 1
    info, _ = json.JSONDecoder().raw_decode(out[out.index("{"):])
    omega = np.sqrt(scipy.linalg.eigh(shear_matrix(K), M_S * np.eye(3), eigvals_only=True))
    assert info["omega_rad_s"] == pytest.approx(list(omega), rel=1e-9)
    # run --fault: the stuck sensor seen, isolated after the fault's start, no safe mode
    m = json.loads((work / "results" / "fault_demo" / "metrics.json").read_text())
    amd = m["runs"]["amd"]
    assert amd["sensor_isolated"] == "sensor3" and 2.0 < amd["sensor_isolated_at_s"] < 2.5
    assert not amd["safe_mode"]
    assert amd["faults_acted"] == ["sensor3"]
    # records: one line per id of the suite's catalogue
    ids = [r.id for r in catalog("p695-ff")]
    assert len(ids) == 44 and all(f"\n{i} " in out for i in ids)
    # benchmark: the 2 records x 2 strategies, every case ok
    table = pd.read_csv(work / "results" / "bench_small" / "results.csv")
    assert sorted(zip(table["record"], table["strategy"])) == sorted(
        (r, s) for r in ("p695-ff:RSN953:a", "p695-ff:RSN1602:b") for s in ("none", "tmd"))
    assert (table["status"] == "ok").all()
    # export-ssp: the SSD and the four FMUs of the system
    with zipfile.ZipFile(work / "build" / "amd_system.ssp") as z:
        assert sorted(z.namelist()) == ["SystemStructure.ssd", "resources/controller.fmu",
                                        "resources/estimator.fmu", "resources/ground_motion.fmu",
                                        "resources/plant.fmu"]


def test_the_usage_recipes_run_as_written(tmp_path, fmu_dir):
    assert len(shown("docs/usage.md")) >= 3
    run_blocks("docs/usage.md", tmp_path / "work", fmu_dir)
    work = tmp_path / "work"
    # what the recipes wrote, checked against the record independently
    from amd_cosim.records.library import elcentro_peer
    a_g = elcentro_peer().scaled_to(4.9).on_grid(0.001, 100.0)
    rec = np.loadtxt(work / "elcentro.csv", delimiter=",", skiprows=1)
    assert rec.shape == (100001, 2) and np.max(np.abs(rec[:, 1])) == pytest.approx(4.9)
    gm = np.genfromtxt(work / "ground_motion.csv", delimiter=",", names=True)
    assert len(gm) == 100001
    assert np.max(np.abs(gm["a_g"] - a_g[:len(gm)])) < 1e-9 * 4.9
    plant = np.genfromtxt(work / "plant.csv", delimiter=",", names=True)
    assert np.all(np.isfinite(plant["measured_acceleration_3"])) and len(plant) == 100001
    est = np.genfromtxt(work / "estimator.csv", delimiter=",", names=True)
    assert len(est) == 100001 and np.all(np.isfinite(est["est_k_1"]))


def _string_constants(path: Path, function: str) -> set[str]:
    """The strings written in ``function``'s definition (decorators included)."""
    tree = ast.parse(path.read_text())
    (node,) = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == function]
    return {c.value for c in ast.walk(node) if isinstance(c, ast.Constant) and isinstance(c.value, str)}


def test_the_other_documents_commands_are_run_by_the_named_tests():
    shown_elsewhere = set()
    for doc in sorted((REPO / "docs").glob("*.md")):
        if doc.relative_to(REPO).as_posix() in RUN_HERE:
            continue
        for block in blocks(doc.relative_to(REPO).as_posix(), "bash"):
            shown_elsewhere |= {c for c in commands_of(block) if c.startswith("amd-cosim ")}
    assert shown_elsewhere == set(ELSEWHERE), "shown but not in ELSEWHERE, or in it but not shown"
    for command, test in ELSEWHERE.items():
        path, function = test.split("::")
        assert command in _string_constants(REPO / path, function), (command, test)


def test_the_synopsis_matches_the_parser():
    from amd_cosim.cli.main import make_parser
    ap = make_parser()
    sub = next(a for a in ap._actions if a.choices and "run" in a.choices).choices
    (synopsis,) = [b for b in blocks("docs/usage.md", "text") if "amd-cosim info" in b]
    command = None
    checked, commands = 0, set()
    for line in synopsis.splitlines():
        words = line.split()
        if words and words[0] == "amd-cosim" and words[1] in sub:
            command = words[1]
            commands.add(command)
        for opt, value in re.findall(r"\[(--[\w-]+)(?: ([^\]\s]+))?", line):
            parser = sub[command]
            action = next((a for a in parser._actions if opt in a.option_strings), None)
            assert action is not None, f"{command} has no option {opt}"
            if value and re.fullmatch(r"[-+0-9.e]+", value) and action.default is not None:
                assert float(value) == pytest.approx(float(action.default)), (command, opt)
            checked += 1
    assert checked > 40
    assert commands == set(sub), f"commands without a synopsis line: {set(sub) - commands}"


@pytest.mark.paper
def test_readme_first_command_in_a_fresh_copy(tmp_path):
    """The install and the main run, exactly as written, in a copy of the tracked files."""
    files = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True,
                           check=True).stdout.split()
    proj = tmp_path / "amd-cosim"
    for f in files:
        (proj / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / f, proj / f)
    env = dict(os.environ)
    from amd_cosim.records.library import shared_data_dir
    env["AMD_COSIM_DATA"] = str(shared_data_dir())
    cmd = commands_of(blocks("README.md", "bash")[0])[0]
    p = subprocess.run(["bash", "-c", cmd], cwd=proj, env=env, capture_output=True, text=True,
                       timeout=3600)
    assert p.returncode == 0, p.stderr[-3000:]
    out = proj / "results" / "elcentro_pga4.9_100s"
    for f in ("none.h5", "tmd.h5", "amd.h5", "metrics.json", "report.md", "report.html"):
        assert (out / f).exists(), f
