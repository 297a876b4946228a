"""Interoperability: the SSD, FMU state, module isolation, other masters and hosts."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from conftest import expect_clean_exit
from amd_cosim.cosim.fmi_host import Component, SystemStructureError
from amd_cosim.cosim.ssp import SSD_PATH, read_ssd, validate
from amd_cosim.cosim.system import system_for

FMUS = ("plant", "estimator", "controller", "ground_motion")


def fmus_of(fmu_dir):
    return {n: fmu_dir / f"{n}.fmu" for n in FMUS}


@pytest.mark.parametrize("name", FMUS + ("lqg",))
def test_every_fmu_validates_and_describes_its_ports(fmu_dir, name):
    """fmpy validate is clean; every port has a description and a start value, every
    Real a unit; no output depends directly on an input (all computed in doStep)."""
    from fmpy import read_model_description
    path = str(fmu_dir / f"{name}.fmu")
    assert validate_fmu(path) == []
    md = read_model_description(path)
    for v in md.modelVariables:
        assert v.description, v.name
        if v.causality in ("input", "output", "parameter", "calculatedParameter"):
            assert v.start is not None, v.name
        if v.type == "Real":
            assert v.unit, v.name
    assert md.outputs and all(u.dependencies == [] for u in md.outputs)
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate


#: the paper's Figure 2 written out here, independently of system.ssd: (source, destination)
EXPECTED_CONNECTIONS = (
    [(f"plant.measured_acceleration_{i}", f"estimator.measured_acceleration_{i}") for i in (1, 2, 3)]
    + [("plant.measured_damper_acceleration", "estimator.measured_damper_acceleration")]
    + [(f"estimator.{n}", f"controller.{n}") for n in (
        "est_displacement_1",                       # the do-no-harm governor's (issue 25)
        "est_displacement_2", "est_displacement_3", "est_damper_stroke", "est_velocity_2",
        "est_velocity_3", "est_damper_velocity", "est_hysteretic_state_3", "est_k_3", "est_alpha")]
    + [("controller.U", "plant.U"), ("plant.actuator_force", "estimator.U")]   # the applied U
    + [("ground_motion.a_g", f"{c}.a_g") for c in ("plant", "estimator", "controller")]
    + [("estimator.health_alarm", "controller.health_alarm"),      # the safe mode (issue 11)
       ("plant.actuator_force", "controller.actuator_force")])      # and its load cell


def test_the_ssd_is_valid_and_drives_the_wiring(fmu_dir):
    desc = read_ssd()
    validate(desc, fmus_of(fmu_dir))
    assert [c.name for c in desc.components] == ["plant", "estimator", "controller", "ground_motion"]
    assert sorted(desc.connections) == sorted(EXPECTED_CONNECTIONS)      # no more, no fewer
    amd = system_for("amd", desc, ground_motion_fmu=True)
    assert sorted(amd.connections) == sorted(EXPECTED_CONNECTIONS)
    # without the ground-motion FMU the orchestrator feeds a_g to exactly its three inputs
    fed = system_for("amd", desc)
    assert sorted(fed.connections) == sorted(c for c in EXPECTED_CONNECTIONS
                                             if not c[0].startswith("ground_motion."))
    assert fed.external == {f"{c}.a_g": "a_g" for c in ("plant", "estimator", "controller")}
    oracle = system_for("amd-oracle", desc)
    assert sorted(oracle.connections) == sorted(
        [("controller.U", "plant.U"), ("plant.actuator_force", "controller.actuator_force")]
        + [(f"plant.{n}", f"controller.est_{n}") for n in (
            "displacement_1", "displacement_2", "displacement_3", "damper_stroke", "velocity_2", "velocity_3",
            "damper_velocity", "hysteretic_state_3")])


@pytest.mark.parametrize("edit, message", [
    (('endConnector="est_k_3"', 'endConnector="est_k_9"'), "not an input connector"),
    (('<ssd:Connector name="U" kind="output"><ssc:Real unit="N"/>',
      '<ssd:Connector name="U" kind="input"><ssc:Real unit="N"/>'), "the SSD says input"),
    (('<ssd:Connection startElement="controller" startConnector="U" endElement="plant" endConnector="U"/>', ''),
     "input plant.U is not connected"),
    (('<ssv:Parameter name="observer">', '<ssv:Parameter name="observr">'), "'observr'"),
])
def test_structure_errors_are_refused_before_the_run(fmu_dir, tmp_path, edit, message):
    text = SSD_PATH.read_text()
    assert edit[0] in text
    bad = tmp_path / "system.ssd"
    bad.write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(SystemStructureError, match=message):
        validate(read_ssd(bad), fmus_of(fmu_dir))


def _gauss_seidel(comps, sysdef, k0, k1, h, record):
    """A plain Gauss-Seidel loop over named values (no buffers to restore)."""
    out = []
    by = {c.name: c for c in comps}
    for k in range(k0, k1):
        for c in comps:
            ins = [(d.split(".")[1], s) for s, d in sysdef.connections if d.startswith(c.name + ".")]
            if ins:
                c.set_reals([n for n, _ in ins],
                            [by[s.split(".")[0]].get([s.split(".")[1]])[0] for _, s in ins])
            c.do_step(k * h, h)
        out.append([by[r.split(".")[0]].get([r.split(".")[1]])[0] for r in record])
    return np.array(out)


def test_saved_state_restores_every_fmu_bit_for_bit(fmu_dir):
    sysdef = system_for("amd", read_ssd(), ground_motion_fmu=True)
    order = ["plant", "estimator", "controller", "ground_motion"]
    comps = [Component(fmu_dir / f"{n}.fmu", n) for n in order]
    desc = read_ssd()
    for c in comps:
        p = dict(desc.component(c.name).parameters)
        if c.name == "estimator":
            p["measurement_timing"] = "end"
        c.set_start_values(p)
        c.initialize(0.0)
    record = ["plant.interstory_drift_3", "plant.damper_stroke", "estimator.est_k_3",
              "estimator.std_k_3", "estimator.nis", "controller.U", "controller.reference_stroke",
              "ground_motion.a_g"]
    h = 0.001
    _gauss_seidel(comps, sysdef, 0, 1500, h, record)           # to t = 1.5 s
    states = [c.get_state() for c in comps]
    blobs = [c.serialize_state(s) for c, s in zip(comps, states)]
    first = _gauss_seidel(comps, sysdef, 1500, 3000, h, record)
    for c, s in zip(comps, states):
        c.set_state(s)
    again = _gauss_seidel(comps, sysdef, 1500, 3000, h, record)
    np.testing.assert_array_equal(first, again)
    for c, b in zip(comps, blobs):                              # serialised states, too
        c.set_state(c.deserialize_state(b))
    third = _gauss_seidel(comps, sysdef, 1500, 3000, h, record)
    np.testing.assert_array_equal(first, third)
    assert np.max(np.abs(first[:, 0])) > 0.01                  # the building really moved


def test_fmus_and_instances_keep_their_own_modules(fmu_dir):
    """Four FMUs and two plant instances in one process: each FMU imports its own slave
    module and private copy of the FMI support; the physics cores, equal by content in
    one build, are one module named by that content (amd_core_<hash>, in the kernel
    cache), which holds no instance state."""
    from amd_cosim.cosim.warm import core_hash, kernel_cache_dir
    p1 = Component(fmu_dir / "plant.fmu", "plant_a")
    p2 = Component(fmu_dir / "plant.fmu", "plant_b")
    others = [Component(fmu_dir / f"{n}.fmu", n) for n in ("estimator", "controller", "ground_motion")]
    p1.set_start_values({"k_1": 5e7})
    for c in (p1, p2, *others):
        c.initialize(0.0)
    assert p1.get(["omega_1"])[0] != p2.get(["omega_1"])[0]        # no shared instance state
    mods = sys.modules
    for name in ("amd_plant", "amd_estimator", "amd_controller", "amd_ground_motion"):
        assert name in mods, name
        assert f"{name}_fmi" in mods
    assert len({id(mods[f"{n}_fmi"]) for n in ("amd_plant", "amd_estimator", "amd_controller")}) == 3
    cores = [mods[n].core for n in ("amd_plant", "amd_estimator", "amd_controller")]
    assert len({id(m) for m in cores}) == 1
    shared = cores[0]
    assert shared.__name__ == f"amd_core_{core_hash()}"
    assert Path(shared.__file__).parent == kernel_cache_dir() / shared.__name__
    for n in ("amd_plant", "amd_estimator", "amd_controller"):
        assert f"{n}_physics" not in mods     # the private name only without a cache folder


def test_crosscheck_masters_agree_under_the_same_scheme(fmu_dir, tmp_path, monkeypatch):
    """orchestrator (Jacobi), fmpy's SSP runner and libcosim on the same .ssp."""
    import libcosimpy  # noqa: F401  (a dependency of the project: must be there)
    import amd_cosim.cosim.crosscheck as cc
    exits = {}
    real_worker = cc._run_worker

    def worker(name, *args):
        r = real_worker(name, *args)
        exits[name] = r["exit_code"]
        return r

    monkeypatch.setattr(cc, "_run_worker", worker)
    report = cc.crosscheck(duration=1.0, out_dir=tmp_path, fmu_dir=fmu_dir)
    rows = {r["master"]: r for r in report["rows"]}
    for m in ("fmpy-ssp", "libcosim"):
        assert rows[m]["worst"] < 1e-9, (m, rows[m]["max_relative_difference"])
        # libcosim's time-series observer samples the start of each step: t_0 .. t_(n-1)
        assert rows[m]["samples"] >= 1000
    # Gauss-Seidel is a different scheme (U acts one step earlier): a visible, bounded
    # difference. Measured over 1 s, relative to the peak: drifts and stroke 0.32-0.59 %,
    # the estimates 1.5-8.7 %, U 16.6 % (its peak is small in the first second). Required:
    # 2 % on the structure, 35 % on any output (2-3 times the measured values).
    gs = rows["orchestrator-gauss-seidel"]
    assert 1e-6 < gs["worst"] < 0.35, gs["max_relative_difference"]
    for k in ("plant.interstory_drift_1", "plant.interstory_drift_2", "plant.interstory_drift_3",
              "plant.damper_stroke"):
        assert 1e-6 < gs["max_relative_difference"][k] < 0.02, (k, gs["max_relative_difference"])
    assert set(exits) == set(cc.WORKERS)
    for name, code in exits.items():
        expect_clean_exit(subprocess.CompletedProcess([name], code, "", ""), f"crosscheck worker {name}")


def _python_runtime():
    import sysconfig
    lib = Path(sysconfig.get_config_var("LIBDIR")) / sysconfig.get_config_var("INSTSONAME")
    if not lib.exists():
        pytest.skip(f"no shared Python runtime at {lib}")
    return lib


def test_a_c_host_loads_the_plant_fmu(fmu_dir, tmp_path):
    """A non-Python host: gcc builds a minimal FMI 2 host; libpython is preloaded and the
    environment's site-packages are on PYTHONPATH (the README's recipe)."""
    import shutil
    import site
    import sysconfig
    import zipfile
    from fmpy import read_model_description
    if shutil.which("gcc") is None:
        pytest.skip("gcc is not installed")
    host = tmp_path / "fmi2_host"
    src = Path(__file__).with_name("c_host") / "fmi2_host.c"
    subprocess.run(["gcc", "-O2", "-o", str(host), str(src), "-ldl"], check=True)
    unzip = tmp_path / "plant"
    zipfile.ZipFile(fmu_dir / "plant.fmu").extractall(unzip)
    md = read_model_description(str(fmu_dir / "plant.fmu"))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    lib = unzip / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    env = dict(os.environ, LD_PRELOAD=str(_python_runtime()),
               PYTHONPATH=os.pathsep.join([sysconfig.get_paths()["purelib"]] + site.getsitepackages()))
    steps, h, a = 500, 0.001, 1.0
    p = subprocess.run([str(host), str(lib), (unzip / "resources").as_uri(), md.guid,
                        str(vr["a_g"]), str(a), str(vr["interstory_drift_1"]), str(steps), str(h)],
                       capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path)
    assert p.stdout.strip(), p.stderr
    got = float(p.stdout.strip().splitlines()[-1])
    from amdcosim_physics import RESPONSE, PlantModel, simulate
    want = simulate(PlantModel.build(configuration="tmd"), np.full(steps, a), h)[
        -1, RESPONSE["interstory_drift"].start]
    assert got == pytest.approx(want, rel=1e-12, abs=1e-15)
    assert abs(want) > 1e-4
    # the host never frees the instance, yet pythonfmu 0.7 may still abort at its exit
    # (seen here: "free(): corrupted unsorted chunks", SIGABRT)
    expect_clean_exit(p, "the C host")


def test_a_wrong_call_is_an_error_not_fatal(fmu_dir):
    """Setting a String into a Real port: fmi2Error naming the variable, then the instance
    is in the error state (the next step an illegal call), never fmi2Fatal."""
    from fmpy.fmi1 import FMICallException
    from amd_cosim.cosim.fmi_host import FmiCallError
    c = Component(fmu_dir / "plant.fmu", "plant")
    c.initialize(0.0)
    vr = c.variable("k_1").valueReference
    with pytest.raises(FMICallException) as err:
        c.slave.setString([vr], ["stiff"])
    assert err.value.status == 3
    assert any("[error]" in line and "fmi2SetString" in line and "k_1" in line for line in c.log)
    with pytest.raises(FmiCallError) as err:
        c.do_step(0.0, 0.001)
    assert err.value.status == "error" and "illegal call sequence" in str(err.value)


#: what the FMUs need of the host's Python (numpy, numba, and scipy, whose LAPACK numba's
#: np.linalg calls in the estimator) and the host (fmpy)
RUNTIME = ("numpy", "numba", "scipy", "fmpy")


def _requirements(names) -> dict:
    """The installed distributions ``names`` need, their dependencies included."""
    from importlib import metadata
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name
    found, todo = {}, list(names)
    while todo:
        dist = metadata.distribution(todo.pop())
        key = canonicalize_name(dist.metadata["Name"])
        if key not in found:
            found[key] = dist
            todo += [r.name for r in map(Requirement, dist.requires or [])
                     if r.marker is None or r.marker.evaluate({"extra": ""})]
    return found


def _wheel_of_installed(dist, folder: Path) -> Path:
    """A wheel of an installed distribution, from the files its RECORD lists (its scripts
    left out: pip writes them again from the entry points), with a new RECORD."""
    import base64
    import csv
    import hashlib
    import io
    import zipfile
    tags = [ln.split(":", 1)[1].strip() for ln in dist.read_text("WHEEL").splitlines()
            if ln.startswith("Tag:")]
    wheel = folder / f"{dist.metadata['Name'].replace('-', '_')}-{dist.version}-{tags[0]}.whl"
    info = next(f.parts[0] for f in dist.files if f.parts[0].endswith(".dist-info"))
    rows = []
    with zipfile.ZipFile(wheel, "w", zipfile.ZIP_STORED) as z:
        for f in dist.files:
            path = Path(dist.locate_file(f))
            if f.parts[0] == ".." or "__pycache__" in f.parts or f.as_posix() == f"{info}/RECORD" \
                    or not path.is_file():
                continue
            data = path.read_bytes()
            z.writestr(f.as_posix(), data)
            digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=")
            rows.append((f.as_posix(), f"sha256={digest.decode()}", len(data)))
        record = io.StringIO()
        csv.writer(record, lineterminator="\n").writerows(rows + [(f"{info}/RECORD", "", "")])
        z.writestr(f"{info}/RECORD", record.getvalue())
    return wheel


@pytest.fixture(scope="session")
def runtime_venv(tmp_path_factory):
    """A fresh virtual environment with only :data:`RUNTIME` and their dependencies, no
    pythonfmu and no amd-cosim; installed by pip without the network (``--no-index``), from
    wheels of the very versions the tests run with (packed here from this environment)."""
    wheels = tmp_path_factory.mktemp("runtime_wheels")
    for dist in _requirements(RUNTIME).values():
        _wheel_of_installed(dist, wheels)
    root = tmp_path_factory.mktemp("runtime_venv")
    subprocess.run([sys.executable, "-m", "venv", str(root)], check=True)
    py = root / "bin" / "python"
    p = subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-index", "--find-links",
                        str(wheels), *RUNTIME], capture_output=True, text=True, timeout=1200)
    if p.returncode != 0:
        pytest.fail(f"cannot build the runtime venv: {p.stderr[-2000:]}")
    return root


def _excitation(name: str, n: int, h: float) -> dict:
    """Input columns that make each FMU work for n steps: El Centro for the plant, the
    plant's floor accelerations for the estimator (the core's, noise free), the plant's
    true state for the controller (an oracle estimator); none for the ground motion."""
    from amd_cosim.records.library import elcentro_peer
    from amdcosim_physics import RESPONSE, PlantModel, simulate
    a_g = elcentro_peer().scaled_to(4.9).on_grid(h, n * h)[:n + 1]
    if name == "ground_motion":
        return {}
    if name == "plant":
        return {"a_g": a_g}
    r = simulate(PlantModel.build(configuration="tmd"), a_g[:n], h)
    col = lambda key, j=0: r[:, RESPONSE[key].start + j]           # noqa: E731
    if name == "estimator":
        acc = [col("abs_acceleration", j) for j in range(4)]
        return {"measured_acceleration_1": acc[0], "measured_acceleration_2": acc[1],
                "measured_acceleration_3": acc[2], "measured_damper_acceleration": acc[3],
                "a_g": a_g, "U": 0 * a_g}
    return {"est_displacement_1": col("displacement", 0),
            "est_displacement_2": col("displacement", 1),
            "est_displacement_3": col("displacement", 2),
            "est_damper_stroke": col("displacement", 3), "est_velocity_2": col("velocity", 1),
            "est_velocity_3": col("velocity", 2), "est_damper_velocity": col("velocity", 3),
            "est_hysteretic_state_3": col("hysteretic_state", 2), "est_k_3": 6.165e7 + 0 * a_g,
            "est_alpha": 0.5 + 0 * a_g, "a_g": a_g, "health_alarm": 0 * a_g,
            "safe_mode_reset": 0 * a_g, "actuator_force": 0 * a_g}


def _fmpy_simulate(fmpy: Path, fmu: str, work: Path, inputs: dict, n: int, h: float, env: dict):
    cmd = [str(fmpy), "simulate", fmu, "--stop-time", str(n * h), "--output-interval", str(h),
           "--output-file", "out.csv"]
    if inputs:
        np.savetxt(work / "in.csv", np.column_stack([np.arange(n + 1) * h, *inputs.values()]),
                   delimiter=",", header=",".join(["time", *inputs]), comments="", fmt="%.17g")
        cmd += ["--input-file", "in.csv"]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=work, env=env, timeout=900)
    out = work / "out.csv"
    assert out.exists(), p.stdout + p.stderr
    return p, np.genfromtxt(out, delimiter=",", names=True)


@pytest.mark.parametrize("name, output", [("plant", "interstory_drift_1"), ("estimator", "est_k_1"),
                                          ("controller", "U"), ("ground_motion", "a_g")])
def test_each_fmu_runs_alone_from_an_empty_folder_in_a_fresh_venv(fmu_dir, runtime_venv, tmp_path,
                                                                  name, output):
    """The FMU alone, fed its inputs from a file, in a venv that has only the runtime: every
    output equals, bit for bit, the same command in the environment of the tests (where
    pythonfmu and amd-cosim are installed), and the plant's and the ground motion's equal
    the core and the record."""
    import shutil
    py = runtime_venv / "bin" / "python"
    check = subprocess.run([str(py), "-c", "import pythonfmu"], capture_output=True)
    assert check.returncode != 0          # the FMU brings its own copy
    check = subprocess.run([str(py), "-c", "import amd_cosim"], capture_output=True)
    assert check.returncode != 0
    n, h = 200, 0.001
    inputs = _excitation(name, n, h)
    runs = {}
    for where, fmpy, env in (
            ("fresh", runtime_venv / "bin" / "fmpy",        # a first run: its own kernel cache
             dict(os.environ, AMD_COSIM_CACHE=str(tmp_path / "cache"), PYTHONPATH="")),
            ("tests", Path(sys.executable).parent / "fmpy", dict(os.environ))):
        work = tmp_path / where / "empty"
        work.mkdir(parents=True)
        shutil.copy2(fmu_dir / f"{name}.fmu", work)
        p, runs[where] = _fmpy_simulate(fmpy, f"{name}.fmu", work, inputs, n, h, env)
        expect_clean_exit(p, f"fmpy simulate {name}.fmu ({where})")   # fmpy frees the instance
    data = runs["fresh"]
    assert len(data) == n + 1 and np.all(np.isfinite(data[output]))
    assert np.ptp(data[output]) > 0, "the FMU did nothing: the comparisons below would be empty"
    assert data.dtype.names == runs["tests"].dtype.names
    for column in data.dtype.names:
        np.testing.assert_array_equal(data[column], runs["tests"][column], err_msg=column)
    if name == "ground_motion":       # the embedded record's first samples, scaled to 4.9 m/s2
        from amd_cosim.records.library import elcentro_peer
        want = elcentro_peer().scaled_to(4.9).on_grid(0.001, 0.2)
        np.testing.assert_allclose(data["a_g"], want, rtol=1e-12, atol=1e-12)
    if name == "plant":               # the core, as test_plant_fmu.py compares it
        from amdcosim_physics import RESPONSE, PlantModel, simulate
        core = simulate(PlantModel.build(configuration="tmd"), inputs["a_g"][:n], h)
        np.testing.assert_allclose(data["interstory_drift_1"],
                                   core[:, RESPONSE["interstory_drift"].start], rtol=0, atol=1e-12)
