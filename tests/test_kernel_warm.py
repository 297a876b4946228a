"""The kernels compiled ahead of a run (amd_cosim.cosim.warm) and the FMUs' shared kernel
cache (fmus/common/amd_fmi.py, import_core): the folder the orchestrator expects is the
one the FMUs use, a warm cache is not warmed again, and a failed warm-up never stops a
run."""
from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from amd_cosim.cosim import warm


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    """One kernel cache for this module's tests, cold for the first (the run), which
    fills it: the later tests need no second full compile."""
    return tmp_path_factory.mktemp("kernel_cache")


def test_first_run_says_it_compiles_then_runs_without(fmu_dir, tmp_path, cache):
    """`amd-cosim run` on a cold cache: the compile step is announced with where the
    kernels go; the same run again says nothing of it, and gives the same numbers."""
    from conftest import run_cli
    env = dict(os.environ, AMD_COSIM_CACHE=str(cache))
    assert not list(cache.iterdir()), "the cache must start cold"
    runs = []
    for k in range(2):
        out = tmp_path / f"r{k}"
        p = run_cli("run", "--duration", "0.5", "--strategies", "none,amd", "--fmus",
                    str(fmu_dir), "--out", str(out), "--no-figures", env=env)
        assert p.returncode == 0, p.stderr
        runs.append((p.stderr, out))
    assert "compiling the numba kernels of the plant, estimator, controller FMUs" in runs[0][0]
    assert "kernels compiled and cached in" in runs[0][0]
    assert "compiling the numba kernels" not in runs[1][0]
    import h5py
    for name in ("none.h5", "amd.h5"):
        with h5py.File(runs[0][1] / name) as a, h5py.File(runs[1][1] / name) as b:
            for key in a:
                if isinstance(a[key], h5py.Dataset) and a[key].dtype.kind == "f":
                    np.testing.assert_array_equal(a[key][()], b[key][()], err_msg=key)


def test_the_cache_folder_is_the_one_the_fmus_use(fmus, cache, monkeypatch):
    """An FMU stepped by fmpy in a child process (its own interpreter, as a host)
    imports its core from exactly kernel_cache_dir(), and leaves numba's cache there."""
    monkeypatch.setenv("AMD_COSIM_CACHE", str(cache))
    want = warm.kernel_cache_dir()
    assert [p.name for p in cache.iterdir() if p.is_dir()] == [want.name]
    code = ("import sys; from fmpy import simulate_fmu; "
            "simulate_fmu(sys.argv[1], stop_time=0.005, step_size=0.001, output_interval=0.001); "
            "print([m for m in sys.modules if m.startswith('amd_core_') and '.' not in m])")
    p = subprocess.run([sys.executable, "-c", code, str(fmus["plant"])], capture_output=True,
                       text=True, env=dict(os.environ))
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == repr([want.name]), p.stdout      # one module, named by the hash
    assert (want / want.name / "__init__.py").exists()
    assert list((want / want.name).rglob("*.nbi")), "no numba index in the folder"


def test_fmus_of_one_build_share_one_core_module(fmus, cache):
    """Plant, estimator and controller loaded by one host (fmpy, this process): one core
    module, so a kernel they share is compiled once."""
    code = ("import sys; from fmpy import simulate_fmu\n"
            "for f in sys.argv[1:]:\n"
            "    simulate_fmu(f, stop_time=0.003, step_size=0.001, output_interval=0.001)\n"
            "print(sorted(m for m in sys.modules if m.startswith('amd_core_') and '.' not in m))")
    p = subprocess.run([sys.executable, "-c", code,
                        *(str(fmus[n]) for n in ("plant", "estimator", "controller"))],
                       capture_output=True, text=True,
                       env=dict(os.environ, AMD_COSIM_CACHE=str(cache)))
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == repr([f"amd_core_{warm.core_hash()}"])


def test_core_hash_follows_the_content(tmp_path):
    """The hash changes with a file's bytes and with its name, not with the folder's."""
    a = tmp_path / "a" / "pkg"
    a.mkdir(parents=True)
    (a / "x.py").write_text("y = 1\n")
    h1 = warm.core_hash(a)
    b = tmp_path / "elsewhere" / "other_name"
    b.mkdir(parents=True)
    (b / "x.py").write_text("y = 1\n")
    assert warm.core_hash(b) == h1
    (b / "x.py").write_text("y = 2\n")
    assert warm.core_hash(b) != h1
    (b / "x.py").rename(b / "z.py")
    assert warm.core_hash(b) not in (h1,)
    assert len(h1) == 16 and int(h1, 16) >= 0


def test_groups_put_the_estimator_alone():
    paths = [Path(f"/b/{n}.fmu") for n in ("plant", "estimator", "controller", "lqg")]
    assert warm.groups(paths, 2) == [[paths[1]], [paths[0], paths[2], paths[3]]]
    assert warm.groups(paths, 3) == [[paths[1]], [paths[0], paths[3]], [paths[2]]]
    assert warm.groups(paths, 1) == [paths]
    assert warm.groups(paths[:1], 2) == [paths[:1]]
    assert warm.groups([paths[0], paths[2]], 2) == [[paths[0]], [paths[2]]]


def test_warm_then_nothing_to_do(fmus, cache, monkeypatch):
    """An FMU without its marker is warmed (the marker written, its kernels then load
    without a compile); the second call finds it warm, prints nothing and takes no time."""
    monkeypatch.setenv("AMD_COSIM_CACHE", str(cache))
    warm.marker(fmus["plant"]).unlink(missing_ok=True)
    out = io.StringIO()
    assert warm.cold([fmus["plant"], fmus["plant"]]) == [Path(fmus["plant"])]
    wall = warm.ensure_warm([fmus["plant"]], out=out)
    assert wall > 0
    assert "compiling the numba kernels of the plant FMU" in out.getvalue()
    assert "warning" not in out.getvalue(), out.getvalue()
    assert warm.marker(fmus["plant"]).exists()
    assert warm.cold([fmus["plant"]]) == []
    again = io.StringIO()
    assert warm.ensure_warm([fmus["plant"]], out=again) == 0.0
    assert again.getvalue() == ""
    # the kernels are in the cache: a host that steps the plant compiles nothing
    code = ("import sys; from numba.core import event as ev\n"
            "rec = ev.RecordingListener(); ev.register('numba:compile', rec)\n"
            "from fmpy import simulate_fmu\n"
            "r = simulate_fmu(sys.argv[1], stop_time=0.02, step_size=0.001, output_interval=0.001)\n"
            "print(len(rec.buffer), len(r))")
    p = subprocess.run([sys.executable, "-c", code, str(fmus["plant"])], capture_output=True,
                       text=True, env=dict(os.environ))
    assert p.returncode == 0, p.stderr
    compiles, rows = map(int, p.stdout.strip().splitlines()[-1].split())
    assert rows == 21
    assert compiles == 0, "the warm cache was not used"


def test_a_failed_warm_up_warns_and_returns(tmp_path, monkeypatch):
    """An FMU the child cannot step (not an FMU at all): a warning naming it, no
    exception, no marker; the run would compile on first use."""
    monkeypatch.setenv("AMD_COSIM_CACHE", str(tmp_path / "cache"))
    bogus = tmp_path / "estimator.fmu"
    bogus.write_bytes(b"not a zip file")
    out = io.StringIO()
    warm.ensure_warm([bogus], out=out)
    text = out.getvalue()
    assert "warning: compiling the kernels of estimator ahead of the run failed" in text, text
    assert not warm.marker(bogus).exists()
    assert warm.cold([bogus]) == [bogus]


def test_an_unwritable_cache_falls_back_to_the_fmus_own_copy(fmus, tmp_path):
    """AMD_COSIM_CACHE names a file, so no cache folder can be made: the FMU imports the
    copy inside itself under its private name and still steps (compiling afresh)."""
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    code = ("import sys; from fmpy import simulate_fmu\n"
            "r = simulate_fmu(sys.argv[1], stop_time=0.003, step_size=0.001, output_interval=0.001)\n"
            "print(len(r), sorted(m for m in sys.modules if m.endswith('_physics') or "
            "m.startswith('amd_core_')))")
    p = subprocess.run([sys.executable, "-c", code, str(fmus["plant"])], capture_output=True,
                       text=True, env=dict(os.environ, AMD_COSIM_CACHE=str(blocker)))
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == "4 ['amd_plant_physics']", p.stdout
