"""The commands without a CLI test elsewhere (tune, bench, build) and the error paths of
`amd-cosim run` (--set, --gains, record options, interrupt). identify: test_identification.py;
export-ssp and crosscheck: test_ssp_export.py; run, info, export-record: test_cli.py."""
import json
import math
import re
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

from paper_reference import zero_dynamics_growth_rate

EXE = str(Path(sys.executable).parent / "amd-cosim")
S00E = "elcentro_1940_s00e.txt"


def run(*args, cwd=None, timeout=1800):
    return subprocess.run([EXE, *args], capture_output=True, text=True, cwd=cwd, timeout=timeout)


def one_line_error(p, message):
    assert p.returncode == 2, p.stdout + p.stderr
    assert "Traceback" not in p.stderr
    errors = [line for line in p.stderr.splitlines()
              if re.match(r"amd-cosim( [\w-]+)?: error: ", line)]
    assert len(errors) == 1 and message in errors[0], p.stderr


def test_build_writes_five_valid_fmus(tmp_path, fmu_dir):
    out = tmp_path / "fmus"
    p = run("build", "--out", str(out))
    assert p.returncode == 0, p.stderr
    printed = sorted(Path(line.strip()) for line in p.stdout.splitlines() if line.strip())
    names = ("controller", "estimator", "ground_motion", "lqg", "plant")
    assert printed == [out / f"{n}.fmu" for n in names]
    for n in names:
        with zipfile.ZipFile(out / f"{n}.fmu") as z:
            assert z.testzip() is None
            assert any(f.startswith("binaries/linux64/") for f in z.namelist())
        # the same sources give the same ports as the session's build (guid and date differ)
        md, ref = (read_model_description(str(d / f"{n}.fmu")) for d in (out, fmu_dir))
        assert md.fmiVersion == "2.0" and md.coSimulation is not None
        assert ([(v.name, v.causality, v.type, v.unit, v.start) for v in md.modelVariables]
                == [(v.name, v.causality, v.type, v.unit, v.start) for v in ref.modelVariables])


def test_tune_command_writes_gains_that_run_uses(tmp_path, fmu_dir):
    out = tmp_path / "t"
    p = run("tune", "--duration", "3", "--tune-duration", "3", "--max-evaluations", "6",
            "--out", str(out), "--fmus", str(fmu_dir), "--quiet")
    assert p.returncode == 0, p.stderr
    rep = json.loads((out / "tune.json").read_text())
    g = rep["best"]["gains"]
    # at most 6 proposals; those with unstable zero dynamics are rejected unsimulated
    assert 1 <= rep["evaluations"] <= 6
    assert rep["limits"] == {"force_limit_N": 1e6, "stroke_limit_m": 0.7}
    assert zero_dynamics_growth_rate(g["a"], g["b"]) < 0
    assert f"best gains ({rep['evaluations']} runs" in p.stdout and f"C_c = {g['C_c']:.4g}" in p.stdout
    assert "confirmed through the FMUs" in p.stdout
    # the confirmation ran the tuned gains through the FMUs, with the limits
    conf = json.loads((out / "confirm" / "metrics.json").read_text())
    assert conf["scenario"]["gains"] == "tuned" and conf["scenario"]["gain_values"] == g
    assert conf["scenario"]["force_limit_N"] == 1e6 and conf["scenario"]["stroke_limit_m"] == 0.7
    assert conf["runs"]["amd"]["peak_force_N"] <= 1e6
    # and run takes the file
    r = tmp_path / "r"
    p = run("run", "--duration", "1", "--strategies", "amd-oracle", "--gains", str(out / "tune.json"),
            "--out", str(r), "--fmus", str(fmu_dir), "--quiet", "--no-figures")
    assert p.returncode == 0, p.stderr
    assert json.loads((r / "metrics.json").read_text())["scenario"]["gain_values"] == g


def test_bench_reports_consistent_timings(tmp_path, fmu_dir):
    js = tmp_path / "bench.json"
    p = run("bench", "--duration", "0.5", "--fmus", str(fmu_dir), "--json", str(js))
    assert p.returncode == 0, p.stderr
    r = json.loads(js.read_text())
    assert r["steps"] == 500 and r["observer"] == "modified"
    assert set(r["per_fmu_do_step"]) == {"plant", "estimator", "controller"}
    loop = r["fmu_loop"]["master_loop_s"]
    stepping = sum(v["total_s"] for v in r["per_fmu_do_step"].values())
    assert 0 < stepping < loop <= r["fmu_loop"]["wall_s"]
    assert r["exchange_and_recording_s"] == pytest.approx(loop - stepping, rel=1e-12)
    assert r["fmu_loop"]["real_time_factor"] == pytest.approx(0.5 / loop, rel=1e-12)
    assert r["fmi_cost_ratio"] == pytest.approx(loop / r["inprocess_loop"]["wall_s"], rel=1e-12)
    for v in r["per_fmu_do_step"].values():
        assert 0 < v["median_us"] <= v["p99_us"] and v["mean_us"] * 500 == pytest.approx(
            v["total_s"] * 1e6, rel=1e-9)
    assert "cost of FMI" in p.stdout


def test_bench_refuses_an_unknown_record(fmu_dir):
    one_line_error(run("bench", "--duration", "1", "--fmus", str(fmu_dir), "--record", "nope.at2"),
                   "--record nope.at2: neither a known record")


@pytest.mark.parametrize("args, message", [
    (("--set", "k_1"), "--set k_1: expected NAME=VALUE"),
    (("--set", "plantx.k_1=3"),
     "--set plantx.k_1=3: no instance 'plantx'; allowed: plant, estimator, controller"),
    (("--gains", "fancy"), "--gains fancy: allowed: paper, default, practical or a tune.json file"),
    (("--gains", "{tmp}/missing.json"), "missing.json: no such file"),
    (("--gains", "{tmp}/empty.json"), "empty.json: not a tune.json with best.gains"),
    (("--gains", "{tmp}/garbled.json"), "garbled.json: not a tune.json with best.gains"),
    (("--record", "{data}", "--record-units", "cm/s2", "--record-layout", "values"),
     "--record-dt is needed for a file of values"),
    (("--record", "{data}", "--record-dt", "0.02"), "give the units with --record-units"),
    (("--record", "{data}", "--record-dt", "0.02", "--record-units", "furlong"), "furlong"),
])
def test_run_error_paths(tmp_path, fmu_dir, shared_data, args, message):
    (tmp_path / "empty.json").write_text('{"best": {}}')
    (tmp_path / "garbled.json").write_text("not json")
    args = [a.replace("{tmp}", str(tmp_path)).replace("{data}", str(shared_data / S00E))
            for a in args]
    out = tmp_path / "r"
    p = run("run", "--duration", "1", "--out", str(out), "--fmus", str(fmu_dir), "--quiet", *args)
    one_line_error(p, message)
    assert not (out / "none.h5").exists() and not (out / "metrics.json").exists()


def test_interrupt_stops_a_run_with_exit_130(tmp_path, fmu_dir):
    """Ctrl-C during a run: a one-line message and the shell's exit code for SIGINT."""
    out = tmp_path / "r"
    proc = subprocess.Popen([EXE, "run", "--duration", "100", "--strategies", "none", "--out",
                             str(out), "--fmus", str(fmu_dir), "--no-figures"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # wait until the master loop runs (its progress display), then interrupt
    t0 = time.monotonic()
    seen = ""
    while time.monotonic() - t0 < 300:
        ch = proc.stderr.read(1)
        if not ch:
            break
        seen += ch
        if " %  t = " in seen:
            break
    assert " %  t = " in seen, seen
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    stderr = seen + stderr
    assert proc.returncode == 130, stderr
    assert "amd-cosim: interrupted" in stderr and "Traceback" not in stderr
    assert not (out / "metrics.json").exists()       # the run did not complete


def test_info_frequencies_match_the_tests_own_eigenproblem(fmu_dir):
    """`info`: the bare frame's natural frequencies at initial stiffness, against
    Table 1's K and M solved here (tests/paper_reference.py)."""
    from paper_reference import K, M_S, shear_matrix
    p = run("info", "--fmus", str(fmu_dir))
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout)
    w = np.sqrt(np.linalg.eigvalsh(shear_matrix(K) / M_S))
    np.testing.assert_allclose(info["omega_rad_s"], w, rtol=1e-12)
    assert info["frequency_hz"][0] == pytest.approx(w[0] / (2 * math.pi), rel=1e-12)
