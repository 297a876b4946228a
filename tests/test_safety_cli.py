"""`amd-cosim run --fault`: the README's command exactly as written, its records in
metrics.json and report.md, and one-line errors for bad faults before any work."""
import json
import shlex

import pytest

from conftest import REPO, run_cli, run_cli_line


def readme_fault_command() -> str:
    """The one README command that uses --fault (in the safety section)."""
    lines = [l.strip() for l in (REPO / "README.md").read_text().splitlines()
             if l.strip().startswith("amd-cosim run") and "--fault" in l and "[" not in l]
    assert len(lines) == 1, lines
    return lines[0]


def test_readme_fault_command(tmp_path):
    cmd = readme_fault_command()
    argv = shlex.split(cmd)
    p = run_cli_line(cmd, cwd=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    out = tmp_path / argv[argv.index("--out") + 1]
    m = json.loads((out / "metrics.json").read_text())
    spec = argv[argv.index("--fault") + 1]
    assert m["scenario"]["faults"] == [spec]
    r = m["runs"]["amd"]
    assert r["faults_acted"] == [spec.split(":")[0]]
    # the fault starts at 2 s (the spec's @2s); the estimator's isolation bank names the
    # sensor (2.062 s measured, README) and the loop continues without it: no health alarm,
    # no safe mode (without the bank: the alarm at 2.004 s and the switch in that step,
    # tests/test_safety_fmu.py)
    start = float(spec.split("@")[1].rstrip("s"))
    assert start == 2.0
    assert r["sensor_isolated"] == spec.split(":")[0]
    assert start < r["sensor_isolated_at_s"] <= start + 0.5, r
    assert r["safe_mode"] is False and r["health_alarm_at_s"] is None, r
    assert "faults_acted" not in m["runs"]["tmd"]           # faults act on active runs only
    report = (out / "report.md").read_text()
    assert "## Faults and safe mode" in report and spec in report
    assert f"{r['sensor_isolated']} at {r['sensor_isolated_at_s']:.3f} s" in report


@pytest.mark.parametrize("spec, text", [
    ("sensor9:bias=1", "unknown target 'sensor9'"),
    ("sensor3:bias=1@late", "window 'late'"),
])
def test_bad_fault_refused_before_any_work(tmp_path, spec, text):
    p = run_cli("run", "--fault", spec, "--out", tmp_path / "r", "--fmus", tmp_path / "no_fmus",
                timeout=120)
    assert p.returncode == 2 and text in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists() and not (tmp_path / "no_fmus").exists()
