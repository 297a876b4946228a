"""`amd-cosim run --fault`: the README's command exactly as written, its records in
metrics.json and report.md, and one-line errors for bad faults before any work."""
import json
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def readme_fault_command() -> str:
    """The one README command that uses --fault (in the safety section)."""
    lines = [l.strip() for l in (REPO / "README.md").read_text().splitlines()
             if l.strip().startswith("amd-cosim run") and "--fault" in l and "[" not in l]
    assert len(lines) == 1, lines
    return lines[0]


def test_readme_fault_command(tmp_path):
    cmd = readme_fault_command()
    argv = shlex.split(cmd)
    p = subprocess.run([str(BIN / argv[0]), *argv[1:]], cwd=tmp_path, capture_output=True,
                       text=True, timeout=1800)
    assert p.returncode == 0, p.stderr[-3000:]
    out = tmp_path / argv[argv.index("--out") + 1]
    m = json.loads((out / "metrics.json").read_text())
    spec = argv[argv.index("--fault") + 1]
    assert m["scenario"]["faults"] == [spec]
    r = m["runs"]["amd"]
    assert r["faults_acted"] == [spec.split(":")[0]]
    assert r["safe_mode"] is True and r["safe_mode_at_s"] >= 2.0
    assert r["safe_mode_reason"]
    assert "faults_acted" not in m["runs"]["tmd"]           # faults act on active runs only
    report = (out / "report.md").read_text()
    assert "## Faults and safe mode" in report and spec in report


@pytest.mark.parametrize("spec, text", [
    ("sensor9:bias=1", "unknown target 'sensor9'"),
    ("sensor3:bias=1@late", "window 'late'"),
])
def test_bad_fault_refused_before_any_work(tmp_path, spec, text):
    p = subprocess.run([str(BIN / "amd-cosim"), "run", "--fault", spec, "--out",
                        str(tmp_path / "r"), "--fmus", str(tmp_path / "no_fmus")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and text in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists() and not (tmp_path / "no_fmus").exists()
