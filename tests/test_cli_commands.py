"""The commands without a CLI test elsewhere (tune, bench, build) and the error paths of
`amd-cosim run` (--set, --gains, record options, interrupt). identify: test_identification.py;
export-ssp and crosscheck: test_ssp_export.py; run, info, export-record: test_cli.py."""
import json
import math
import re
import signal
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description

from conftest import run_cli, start_cli
from paper_reference import zero_dynamics_growth_rate

S00E = "elcentro_1940_s00e.txt"


def one_line_error(p, message):
    assert p.returncode == 2, p.stdout + p.stderr
    assert "Traceback" not in p.stderr
    errors = [line for line in p.stderr.splitlines()
              if re.match(r"amd-cosim( [\w-]+)?: error: ", line)]
    assert len(errors) == 1 and message in errors[0], p.stderr


def test_build_writes_every_fmu_valid(tmp_path, fmu_dir):
    out = tmp_path / "fmus"
    p = run_cli("build", "--out", str(out))
    assert p.returncode == 0, p.stderr
    printed = sorted(Path(line.strip()) for line in p.stdout.splitlines() if line.strip())
    names = ("controller", "estimator", "ground_motion", "lqg", "mpc", "plant")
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
    # one training record at its PGA, confirmed on it (measured: the best gains beat the
    # TMD through the FMUs on every story by >= 4 %), reported on one evaluation record
    p = run_cli("tune", "--record", "p695-ff:RSN1602:a", "--duration", "15", "--tune-duration",
                "15", "--training-records", "p695-ff:RSN1602:a", "--stripes", "pga",
                "--evaluation-records", "p695-nf-pulse:RSN181:a", "--max-evaluations", "6",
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
    assert rep["training_cases"] == ["p695-ff:RSN1602:a"] and rep["stripes"] is None
    assert rep["evaluation"]["cases"] == ["p695-nf-pulse:RSN181:a"]
    assert "on 1 evaluation records never searched on" in p.stdout
    # the confirmation ran the tuned gains through the FMUs, with the limits
    conf = json.loads((out / "confirm" / "metrics.json").read_text())
    assert conf["scenario"]["gains"] == "tuned" and conf["scenario"]["gain_values"] == g
    assert conf["scenario"]["force_limit_N"] == 1e6 and conf["scenario"]["stroke_limit_m"] == 0.7
    assert conf["runs"]["amd"]["peak_force_N"] <= 1e6
    # and run takes the file
    r = tmp_path / "r"
    p = run_cli("run", "--duration", "1", "--strategies", "amd-oracle", "--gains",
                str(out / "tune.json"), "--out", str(r), "--fmus", str(fmu_dir), "--quiet",
                "--no-figures")
    assert p.returncode == 0, p.stderr
    assert json.loads((r / "metrics.json").read_text())["scenario"]["gain_values"] == g


def test_bench_reports_consistent_timings(tmp_path, fmu_dir):
    js = tmp_path / "bench.json"
    t0 = time.perf_counter()
    p = run_cli("bench", "--duration", "0.5", "--fmus", str(fmu_dir), "--json", str(js))
    elapsed = time.perf_counter() - t0          # the test's own clock around the command
    assert p.returncode == 0, p.stderr
    r = json.loads(js.read_text())
    steps = round(0.5 / 0.001)                  # --duration over the default --step
    assert r["steps"] == steps and r["observer"] == "modified"
    assert set(r["per_fmu_do_step"]) == {"plant", "estimator", "controller"}
    loop = r["fmu_loop"]["master_loop_s"]
    stepping = sum(v["total_s"] for v in r["per_fmu_do_step"].values())
    # nested clocks: the doSteps inside the master's loop, the loop inside the run, and the
    # three loops bench ran one after the other inside the process the test timed
    assert 0 < stepping < loop <= r["fmu_loop"]["wall_s"]
    timed = (r["fmu_loop"]["wall_s"] + r["inprocess_loop"]["wall_s"]
             + r["inprocess_physics_only"]["wall_s"])
    assert 0 < r["inprocess_physics_only"]["wall_s"] and timed < elapsed, (timed, elapsed)
    assert r["exchange_and_recording_s"] == pytest.approx(loop - stepping, rel=1e-12)
    assert r["fmu_loop"]["real_time_factor"] == pytest.approx(0.5 / loop, rel=1e-12)
    assert r["fmi_cost_ratio"] == pytest.approx(loop / r["inprocess_loop"]["wall_s"], rel=1e-12)
    for v in r["per_fmu_do_step"].values():
        # mean * steps = total: each FMU's doStep timed once per communication step
        assert 0 < v["median_us"] <= v["p99_us"] and v["mean_us"] * steps == pytest.approx(
            v["total_s"] * 1e6, rel=1e-9)
    assert "cost of FMI" in p.stdout


def test_bench_times_two_loops_that_compute_the_same_and_reports_their_times(fmu_dir,
                                                                            monkeypatch):
    """What bench's ratio rests on: its FMU loop and its in-process loop give the same
    response bit for bit, and the figures it reports are the times of those loops (the best
    of --repeat, the warm-up and the physics-only loop left out), measured here around
    each call."""
    import io
    from amd_cosim.evaluation import speed
    from amdcosim_physics import RESPONSE
    calls = {"fmu": [], "core": []}

    def spy(kind, f):
        def timed(*args, **kw):
            t0 = time.perf_counter()
            out = f(*args, **kw)
            calls[kind].append({"s": time.perf_counter() - t0, "args": args, "kw": kw,
                                "out": out})
            return out
        return timed
    monkeypatch.setattr(speed, "run_strategy", spy("fmu", speed.run_strategy))
    monkeypatch.setattr(speed, "closed_loop_inprocess", spy("core", speed.closed_loop_inprocess))
    duration, repeat = 2.0, 2
    steps = round(duration / 0.001)
    r = speed.run_bench(duration=duration, fmu_dir=fmu_dir, out=io.StringIO(), repeat=repeat)
    fmu = [c for c in calls["fmu"] if c["args"][1].duration == duration]
    assert len(fmu) == repeat and len(calls["fmu"]) == repeat + 1       # + the warm-up
    same_work = [c for c in calls["core"] if "health" in c["kw"]]
    physics = [c for c in calls["core"] if "health" not in c["kw"]]
    assert len(same_work) == repeat + 1 and len(physics) == 1           # + its warm-up
    for c in fmu:
        assert len(c["out"]["controller.U"]) == steps + 1
        for k in ("plant", "estimator", "controller"):
            assert len(c["out"].extra["step_time_s"][k]) == steps
    for c in same_work:
        np.testing.assert_array_equal(c["out"]["U"], fmu[0]["out"]["controller.U"])
        for i in (1, 2, 3):
            np.testing.assert_array_equal(
                c["out"]["response"][:, RESPONSE["interstory_drift"].start + i - 1],
                fmu[0]["out"][f"plant.interstory_drift_{i}"])
    # the reported times against the times taken here (bench's own timer encloses the call:
    # at least the call's time, and its overhead, microseconds, well within 5 % + 2 ms)
    best = min(fmu, key=lambda c: c["out"].wall_s)
    assert r["fmu_loop"]["master_loop_s"] == best["out"].wall_s < best["s"]
    assert best["s"] <= r["fmu_loop"]["wall_s"] <= best["s"] * 1.05 + 0.002
    core = min(c["s"] for c in same_work[1:])
    assert core <= r["inprocess_loop"]["wall_s"] <= core * 1.05 + 0.002
    alone = physics[0]["s"]
    assert alone <= r["inprocess_physics_only"]["wall_s"] <= alone * 1.05 + 0.002
    assert r["steps"] == steps and r["repeat"] == repeat


def test_bench_refuses_an_unknown_record(fmu_dir):
    one_line_error(run_cli("bench", "--duration", "1", "--fmus", str(fmu_dir), "--record",
                           "nope.at2"), "--record nope.at2: neither a known record")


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
    p = run_cli("run", "--duration", "1", "--out", str(out), "--fmus", str(fmu_dir), "--quiet",
                *args)
    one_line_error(p, message)
    assert not (out / "none.h5").exists() and not (out / "metrics.json").exists()


def test_interrupt_stops_a_run_with_exit_130(tmp_path, fmu_dir):
    """Ctrl-C during a run: a one-line message and the shell's exit code for SIGINT."""
    out = tmp_path / "r"
    proc = start_cli("run", "--duration", "100", "--strategies", "none", "--out", out,
                     "--fmus", fmu_dir, "--no-figures")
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
    p = run_cli("info", "--fmus", str(fmu_dir))
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout)
    w = np.sqrt(np.linalg.eigvalsh(shear_matrix(K) / M_S))
    np.testing.assert_allclose(info["omega_rad_s"], w, rtol=1e-12)
    assert info["frequency_hz"][0] == pytest.approx(w[0] / (2 * math.pi), rel=1e-12)
