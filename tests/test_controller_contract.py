"""The controller contract: third-party controller FMUs (plain pythonfmu, built here, outside
the package) run in the loop through ``--controller PATH.fmu``; wiring by name; the
errors before the first step; the SSP export with the chosen controller."""
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from conftest import in_folder_with_fmus, run_cli, run_cli_line
from amd_cosim.controllers import CONTROLLERS, resolve
from amd_cosim.cosim.ssp import read_ssd
from amd_cosim.cosim.system import system_for


#: a controller FMU as a third party writes it with pythonfmu 0.7 alone, no units declared
#: (the contract takes each port in its unit, with a warning): U = gain * (sum of the inputs).
#: docs/controllers.md shows this file.
TEMPLATE = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

INPUTS = {inputs!r}
GAIN = {gain!r}


class {cls}(Fmi2Slave):
    author = "a third party"
    description = "velocity feedback U = gain * (sum of the inputs)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.gain = GAIN
        self.U = 0.0
        self.register_variable(Real("gain", causality=Fmi2Causality.parameter,
                                    variability=Fmi2Variability.tunable))
        for name in INPUTS:
            setattr(self, name, 0.0)
            self.register_variable(Real(name, causality=Fmi2Causality.input))
        self.register_variable(Real("U", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.U = self.gain * sum(getattr(self, n) for n in INPUTS)
        return True
'''
#: appended for a controller that declares units (INPUTS then maps name -> unit)
WITH_UNITS = '''
    def to_xml(self, model_options=dict()):
        from xml.etree.ElementTree import SubElement
        root = super().to_xml(model_options)       # pythonfmu 0.7 writes no units: add them
        units = dict(INPUTS, U="N", gain="N.s/m")
        for sv in root.find("ModelVariables"):
            sv.find("Real").set("unit", units[sv.get("name")])
        defs = SubElement(root, "UnitDefinitions")
        for u in sorted(set(units.values())):
            SubElement(defs, "Unit", name=u)
        root.remove(defs)
        pos = [c.tag for c in root].index("CoSimulation") + 1
        root.insert(pos, defs)
        return root
'''


def build_controller(folder: Path, cls: str, inputs, gain: float) -> Path:
    """``inputs``: a list of names (the plain way, no units) or a dict name -> unit."""
    folder.mkdir(parents=True, exist_ok=True)
    script = folder / f"{cls.lower()}.py"
    source = TEMPLATE.format(inputs=inputs, gain=gain, cls=cls)
    script.write_text(source + (WITH_UNITS if isinstance(inputs, dict) else ""))
    p = subprocess.run([sys.executable, "-m", "pythonfmu", "build", "-f", str(script), "-d",
                        str(folder)], capture_output=True, text=True, cwd=folder)
    assert p.returncode == 0, p.stdout + p.stderr
    return folder / f"{cls}.fmu"


@pytest.fixture(scope="module")
def third_party(tmp_path_factory):
    d = tmp_path_factory.mktemp("third_party")
    return {
        "velocity": build_controller(d / "v", "VelocityFeedback", ["est_velocity_3"], 2e6),
        "acceleration": build_controller(d / "a", "AccelerationFeedback",
                                         {"measured_acceleration_3": "m/s2"}, -2e4),
        "bad": build_controller(d / "b", "BadController",
                                {"est_velocity_3": "m/s2", "roof_drift": "m"}, 1.0),
    }


def test_a_third_party_velocity_feedback_fmu_runs_in_the_loop(tmp_path, fmu_dir, third_party):
    out = tmp_path / "r"
    p = run_cli("run", "--controller", str(third_party["velocity"]), "--strategies", "none,tmd,amd",
                "--duration", "3", "--fmus", str(fmu_dir), "--out", str(out), "--quiet",
                "--no-figures", "--csv")
    assert p.returncode == 0, p.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["scenario"]["controller"] == "VelocityFeedback.fmu"
    # written the plain pythonfmu way: no units, each port taken in the contract's, said once
    fmu = third_party["velocity"]
    assert m["scenario"]["controller_warnings"] == [
        f"--controller {fmu}: output U declares no unit: taken as N, the contract's",
        f"--controller {fmu}: input est_velocity_3 declares no unit: taken as m/s, the unit "
        "of estimator.est_velocity_3"]
    assert p.stderr.count("declares no unit") == 2
    assert m["scenario"]["controller_inputs"] == {"est_velocity_3": "estimator.est_velocity_3"}
    with open(out / "amd.csv") as f:
        header = f.readline().strip().split(",")
    data = np.loadtxt(out / "amd.csv", delimiter=",", skiprows=1)
    col = {h: data[:, i] for i, h in enumerate(header)}
    # the FMU's law, evaluated here on the recorded estimator output of the same step
    np.testing.assert_allclose(col["controller.U"][1:], 2e6 * col["estimator.est_velocity_3"][1:],
                               rtol=1e-9, atol=1e-6)
    assert np.max(np.abs(col["controller.U"])) > 1e4              # it did act
    assert m["runs"]["amd"]["peak_force_N"] == pytest.approx(np.max(np.abs(col["controller.U"])),
                                                              rel=1e-9)


def test_the_estimator_is_left_out_when_the_controller_takes_none_of_its_outputs(
        tmp_path, fmu_dir, third_party):
    out = tmp_path / "r"
    p = run_cli("run", "--controller", str(third_party["acceleration"]), "--strategies", "amd",
                "--duration", "1", "--fmus", str(fmu_dir), "--out", str(out), "--quiet",
                "--no-figures", "--csv")
    assert p.returncode == 0, p.stderr
    with open(out / "amd.csv") as f:
        header = f.readline().strip().split(",")
    assert not any(h.startswith("estimator.") for h in header)
    data = np.loadtxt(out / "amd.csv", delimiter=",", skiprows=1)
    col = {h: data[:, i] for i, h in enumerate(header)}
    acc3 = col["plant.abs_acceleration_3"]
    # U = -2e4 * measured acceleration: the noise-free part is within 2e4 * 5 sigma of it
    assert np.max(np.abs(col["controller.U"][1:] + 2e4 * acc3[1:])) < 2e4 * 0.05 * 6


def test_missing_inputs_and_unit_mismatches_are_one_error_before_the_first_step(
        tmp_path, fmu_dir, third_party):
    out = tmp_path / "r"
    p = run_cli("run", "--controller", str(third_party["bad"]), "--duration", "1",
                "--fmus", str(fmu_dir), "--out", str(out), "--quiet")
    assert p.returncode == 2 and "Traceback" not in p.stderr
    err = p.stderr.strip().splitlines()[-1]
    assert "input(s) not offered by the system: roof_drift (m)" in err
    assert "input est_velocity_3 is Real in m/s2, the system offers Real in m/s" in err
    assert "The system offers: measured_acceleration_1 (m/s2)" in err and "est_k_3 (N/m)" in err
    assert "health_alarm (1)" in err and "(Integer)" not in err     # only Real signals offered
    assert not out.exists()                              # nothing ran, nothing was written
    for args, text in ((["--controller", "pid"], "--controller pid: expected mrsmc, lqg"),
                       (["--controller", str(tmp_path / "no.fmu")], "no such file"),
                       (["--controller", "lqg", "--strategies", "amd-oracle"],
                        "not defined for --controller lqg"),
                       (["--controller", "lqg", "--gains", "paper"], "controller lqg has default")):
        p = run_cli("run", *args, "--duration", "1", "--fmus", str(fmu_dir), "--out", str(out))
        assert p.returncode == 2 and text in p.stderr, p.stderr
        assert not out.exists()


def description_only_fmu(path: Path, variables: list[tuple]) -> Path:
    """An FMU archive holding a model description alone (the contract and the --set checks
    read nothing else, so nothing is ever loaded from it): ``variables`` are
    (name, causality, type, unit or None, start); the first is the output ``U`` if given."""
    rows = []
    for vr, (name, causality, kind, unit, start) in enumerate(variables):
        variability = {"parameter": "fixed"}.get(causality, "continuous" if kind == "Real"
                                                  else "discrete")
        unit_attr = f' unit="{unit}"' if unit else ""
        initial = ' initial="exact"' if causality == "output" else ""
        rows.append(f'<ScalarVariable name="{name}" valueReference="{vr}" causality="{causality}" '
                    f'variability="{variability}"{initial}><{kind}{unit_attr} start="{start}"/>'
                    '</ScalarVariable>')
    outputs = [i + 1 for i, v in enumerate(variables) if v[1] == "output"]
    xml = ('<?xml version="1.0" encoding="UTF-8"?>\n'
           f'<fmiModelDescription fmiVersion="2.0" modelName="{path.stem}" '
           'guid="{0d9c3c1e-9c1b-4a53-9a61-1d2f3e4a5b6c}" variableNamingConvention="flat" '
           f'numberOfEventIndicators="0"><CoSimulation modelIdentifier="{path.stem}"/>'
           '<UnitDefinitions><Unit name="N"/><Unit name="m/s2"/></UnitDefinitions>'
           '<ModelVariables>' + "".join(rows) + '</ModelVariables><ModelStructure><Outputs>'
           + "".join(f'<Unknown index="{i}"/>' for i in outputs)
           + '</Outputs></ModelStructure></fmiModelDescription>\n')
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("modelDescription.xml", xml)
    return path




@pytest.mark.parametrize("name, text", [
    ("U", "no output U"),           # U declared as an Integer input instead of the Real output
    ("health", "input health (Integer) cannot be connected: the estimator's health bits are an "
               "Integer output; take health_alarm (Real, 0 or 1)"),
    ("measured_acceleration_1", "input measured_acceleration_1 is Integer in no unit, the system "
                                "offers Real in m/s2"),
])
def test_an_input_the_master_cannot_connect_is_refused_by_name_before_the_first_step(
        tmp_path, fmu_dir, name, text):
    """The master moves Real signals only: an Integer input is one error naming it (with the
    signal to take instead), not a failure once the FMUs are instantiated. The FMU here is a
    model description alone: the contract is checked before any binary is loaded."""
    out_name = "force" if name == "U" else "U"      # with an Integer input U: no output U
    fmu = description_only_fmu(tmp_path / "HealthBits.fmu", [
        (out_name, "output", "Real", "N", 0), (name, "input", "Integer", None, 0)])
    out = tmp_path / "r"
    p = run_cli("run", "--controller", str(fmu), "--duration", "1", "--fmus", str(fmu_dir),
                "--out", str(out), "--quiet")
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert text in p.stderr.strip().splitlines()[-1], p.stderr
    assert not out.exists()


def test_wiring_by_name_reproduces_the_ssd_for_the_mrsmc(fmus):
    ssd = system_for("amd", ground_motion_fmu=True)
    by_name = system_for("amd", ground_motion_fmu=True, controller=resolve("mrsmc", fmus))
    assert set(by_name.connections) == set(ssd.connections)
    assert [i for i, _ in by_name.instances] == [i for i, _ in ssd.instances]
    lqg = system_for("amd", controller=resolve("lqg", fmus))
    # the LQG takes the estimator's health alarm (its safe mode, issue 11) and its failed-
    # sensor flags (its filter's reconfiguration, issue 23): the estimator joins
    assert [i for i, _ in lqg.instances] == ["plant", "estimator", "controller"]
    assert sorted(c for c in lqg.connections if c[1].startswith("controller.")) == sorted(
        [("estimator.health_alarm", "controller.health_alarm")]
        + [(f"estimator.sensor_failed_{i}", f"controller.sensor_failed_{i}") for i in (1, 2, 3, 4)]
        + [(f"plant.{n}", f"controller.{n}") for n in (
            "measured_acceleration_1", "measured_acceleration_2", "measured_acceleration_3",
            "measured_damper_acceleration", "actuator_force")])
    assert ("controller.U", "plant.U") in lqg.connections
    assert set(CONTROLLERS) >= {"mrsmc", "lqg"}


def test_export_ssp_writes_the_system_with_the_chosen_controller(tmp_path, fmu_dir, third_party):
    units = {}
    for choice, fmu_file, estimator in (("lqg", "lqg.fmu", True),
                                        (str(third_party["acceleration"]), "AccelerationFeedback.fmu",
                                         False),     # takes no estimator output: left out
                                        (str(third_party["velocity"]), "VelocityFeedback.fmu", True)):
        out = tmp_path / f"{Path(fmu_file).stem}.ssp"
        p = run_cli("export-ssp", "--controller", choice, "--out", str(out), "--fmus", str(fmu_dir))
        assert p.returncode == 0, p.stderr
        with zipfile.ZipFile(out) as z:
            names = set(z.namelist())
            z.extract("SystemStructure.ssd", tmp_path / Path(fmu_file).stem)
        desc = read_ssd(tmp_path / Path(fmu_file).stem / "SystemStructure.ssd")
        ctrl = desc.component("controller")
        assert ctrl.source == f"resources/{fmu_file}" and f"resources/{fmu_file}" in names
        assert ("resources/estimator.fmu" in names) == estimator
        assert ("controller.U", "plant.U") in desc.connections
        fed = {dst for _, dst in desc.connections if dst.startswith("controller.")}
        assert fed == {f"controller.{n}" for n, c in ctrl.connectors.items() if c.kind == "input"}
        units[fmu_file] = {n: c.unit for n, c in ctrl.connectors.items()}
    # each connector declares its FMU's unit: the plain controller none (the contract takes
    # m/s and N for it), the one that declares its units those
    assert units["VelocityFeedback.fmu"] == {"est_velocity_3": None, "U": None}
    assert units["AccelerationFeedback.fmu"] == {"measured_acceleration_3": "m/s2", "U": "N"}
    assert units["lqg.fmu"]["U"] == "N"


def test_tune_lqg_refuses_a_design_that_breaks_its_limits_on_the_confirmation(tmp_path, fmu_dir):
    """A 1 mm stroke budget cannot be met: the confirmation through the FMUs shows it,
    the command exits 1 and writes no tune.json (the candidate is kept)."""
    out = tmp_path / "t"
    p = run_cli("tune", "--controller", "lqg", "--force-limit", "1e6", "--stroke-limit", "0.001",
                "--tune-duration", "2", "--max-evaluations", "2", "--duration", "3",
                "--fmus", str(fmu_dir), "--out", str(out), "--quiet")
    assert p.returncode == 1, p.stdout + p.stderr
    assert "refused" in p.stdout and "peak stroke" in p.stdout
    assert not (out / "tune.json").exists()
    cand = json.loads((out / "candidate.json").read_text())
    assert cand["recommended"] is False and cand["evaluations"] == 2
    assert not any("elcentro" in r for r in cand["training_records"])
    assert cand["best"]["parameters"]["ground_filter_frequency"] == 0.0    # self-contained
    assert cand["confirmation"]["peak_stroke_m"] > 0.001


@pytest.mark.parametrize("command, archive, limits", [
    ("amd-cosim export-ssp --controller lqg --out build/amd_system_lqg.ssp",
     "amd_system_lqg.ssp", False),
    ("amd-cosim export-ssp --controller lqg --force-limit 1e6 --stroke-limit 0.7 --out build/amd_system_lqg_1MN.ssp",
     "amd_system_lqg_1MN.ssp", True)])
def test_readme_export_ssp_with_the_lqg(tmp_path, fmu_dir, command, archive, limits):
    work = in_folder_with_fmus(tmp_path / "work", fmu_dir)
    p = run_cli_line(command, cwd=work, timeout=600)
    assert p.returncode == 0, p.stderr
    with zipfile.ZipFile(work / "build" / archive) as z:
        assert sorted(z.namelist()) == ["SystemStructure.ssd", "resources/estimator.fmu",
                                        "resources/ground_motion.fmu", "resources/lqg.fmu",
                                        "resources/plant.fmu"]
        ssd = z.read("SystemStructure.ssd").decode()
    assert ('<ssv:Parameter name="stroke_max"><ssv:Real value="0.7"' in ssd) == limits


@pytest.mark.paper
@pytest.mark.parametrize("command", [
    "amd-cosim run --controller lqg --record elcentro-s00e --force-limit 1e6 --stroke-limit 0.7",
    "amd-cosim tune --controller lqg --record elcentro-s00e --force-limit 1e6 --stroke-limit 0.7"])
def test_readme_lqg_commands(tmp_path, fmu_dir, shared_data, command):
    """The README's LQG commands, as written: 100 s on El Centro S00E through the FMUs."""
    work = in_folder_with_fmus(tmp_path / "work", fmu_dir)
    p = run_cli_line(command, cwd=work, env={"AMD_COSIM_DATA": shared_data}, timeout=7200)
    print(p.stdout)
    folder = work / "results" / "elcentro-s00e_pga4.9_100s"
    if " run " in command:
        assert p.returncode == 0, p.stderr
        m = json.loads((folder / "metrics.json").read_text())
        assert m["scenario"]["controller"] == "lqg"
        for r in m["table3"]:
            assert r["peak_amd_over_tmd"] < 1 and r["l2_amd_over_tmd"] < 1
        assert m["runs"]["amd"]["peak_force_N"] <= 1e6
    else:
        tuned = folder / "tune_lqg"
        report = json.loads((tuned / "candidate.json").read_text())
        ok = all(r["peak_amd_over_tmd"] < 1 and r["l2_amd_over_tmd"] < 1
                 for r in report["confirmation"]["table3"]) and \
            report["confirmation"]["peak_stroke_m"] <= 0.7 * 1.0001
        # the README's tune is confirmed on S00E and written (docs/controllers.md, "Measured:
        # the tune"; this command measured: 80 designs, J = 0.6067, confirmed at peak/TMD
        # 66.2 / 54.0 / 71.5 %, L2/TMD 65.3 / 54.8 / 68.8 %): exit 0 and tune.json; a
        # refusal (exit 1) fails this test
        assert ok, report["confirmation"]
        assert p.returncode == 0, p.stdout + p.stderr
        assert (tuned / "tune.json").exists()


def test_the_lqg_is_designed_for_the_loops_step(tmp_path, fmu_dir):
    """``--step`` reaches the LQG's ``design_step`` (its design is for the step it runs at; a
    doStep of another size is refused inside the FMU), and a ``--set`` that contradicts
    ``--step`` is one error before anything runs."""
    out = tmp_path / "r"
    p = run_cli("run", "--controller", "lqg", "--step", "0.0005", "--duration", "0.2",
                "--strategies", "amd", "--fmus", str(fmu_dir), "--out", str(out), "--quiet",
                "--no-figures")
    assert p.returncode == 0, p.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["scenario"]["step_s"] == 0.0005 and m["runs"]["amd"]["peak_force_N"] > 0
    assert m["scenario"]["gain_values"]["design_step"] == 0.0005
    bad = tmp_path / "bad"
    p = run_cli("run", "--controller", "lqg", "--set", "controller.design_step=0.002",
                "--duration", "0.2", "--fmus", str(fmu_dir), "--out", str(bad), "--quiet")
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert ("--set controller.design_step=0.002: controller lqg refuses a step other than its "
            "design_step, and the loop's step is 0.001 s") in p.stderr
    assert not bad.exists()


def test_the_benchmark_runs_a_third_party_controller_and_names_it(tmp_path, fmu_dir, third_party):
    """``benchmark --controller PATH.fmu``: the amd strategy runs the third party's FMU, and
    benchmark.md says which FMU ran, with the sha256 of its file."""
    import hashlib
    out = tmp_path / "b"
    fmu = third_party["acceleration"]
    p = run_cli("benchmark", "--records", "p695-ff:RSN953:a", "--strategies", "tmd,amd",
                "--duration", "1", "--controller", str(fmu), "--workers", "1", "--fmus", str(fmu_dir),
                "--out", str(out), "--quiet", "--no-figures")
    assert p.returncode == 0, p.stderr
    import pandas as pd
    table = pd.read_csv(out / "results.csv").set_index("strategy")
    assert (table["status"] == "ok").all() and table.loc["amd", "peak_force_N"] > 0
    md = (out / "benchmark.md").read_text()
    digest = hashlib.sha256(fmu.read_bytes()).hexdigest()
    assert (f"- controller of the amd strategy: `AccelerationFeedback.fmu` (third-party FMU, "
            f"sha256 {digest}), no force or stroke limit") in md


def test_every_registry_entry_names_what_exists(fmus):
    """The registry is the one place that knows the shipped controllers: its core class is in
    amdcosim_physics, its FMU source file is in fmus/, its tune command (if any) is a function
    of the orchestrator, and its gain sets are parameters of its core's design."""
    import importlib
    import amdcosim_physics
    root = Path(__file__).resolve().parents[1]
    for name, spec in CONTROLLERS.items():
        assert isinstance(getattr(amdcosim_physics, spec.core), type), name
        assert (root / "fmus" / spec.folder / f"{spec.module}.py").is_file(), name
        assert spec.label and spec.gain_sets and "default" in spec.gain_sets, name
        if spec.tune:
            module, function = spec.tune.split(":")
            assert callable(getattr(importlib.import_module(f"amd_cosim.{module}"), function))
    assert {n for n, s in CONTROLLERS.items() if s.tune} == {"mrsmc", "lqg", "mpc"}
    # ``estimator`` (checked before any FMU is built) is what the built FMU's wiring says
    for name, spec in CONTROLLERS.items():
        assert resolve(name, fmus).needs_estimator == spec.estimator, name


@pytest.mark.parametrize("controller, item, text", [
    ("lqg", "controller.nope=1", "the controller FMU has no parameter 'nope'"),
    ("lqg", "controller.drift_weight_1=-1", "refused by the controller FMU: drift_weight_1 = -1.0"),
    ("velocity", "controller.gian=1", "VelocityFeedback.fmu has no parameter 'gian' (did you mean gain?)"),
    ("velocity", "controller.gain=abc", "controller.gain takes a finite number"),
])
def test_a_bad_set_of_any_controller_is_refused_before_any_strategy_runs(
        tmp_path, fmu_dir, third_party, controller, item, text):
    """Before, another controller's --set was checked only when its FMU was instantiated, after
    the none and tmd strategies had run."""
    choice = str(third_party[controller]) if controller in third_party else controller
    out = tmp_path / "r"
    p = run_cli("run", "--controller", choice, "--set", item, "--duration", "1",
                "--fmus", str(fmu_dir), "--out", str(out), "--quiet")
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert p.stderr.strip().splitlines()[-1].startswith(f"amd-cosim run: error: --set {item}: ")
    assert text in p.stderr
    assert not list(tmp_path.iterdir())                  # nothing ran, nothing was written


def test_export_ssp_binds_what_run_would_start_the_system_with(tmp_path, fmu_dir):
    """``export-ssp --controller lqg --force-limit 1e6 --stroke-limit 0.7 --set ...`` binds the
    limits (plant end-stops and actuator, the controller's clip and guard and load cell) and
    the --set, typed as the FMUs declare them; libcosim, which applies the SSD's bindings
    itself, then runs the LQG within 1 MN, where the unlimited export's LQG goes far beyond."""
    import xml.etree.ElementTree as ET
    ssv = "{http://ssp-standard.org/SSP1/SystemStructureParameterValues}"
    paths = {}
    for name, extra in (("limited", ["--force-limit", "1e6", "--stroke-limit", "0.7", "--set",
                                     "controller.stroke_brake=0.5"]), ("unlimited", [])):
        paths[name] = tmp_path / f"{name}.ssp"
        p = run_cli("export-ssp", "--controller", "lqg", *extra, "--out", str(paths[name]),
                    "--fmus", str(fmu_dir))
        assert p.returncode == 0, p.stderr
    with zipfile.ZipFile(paths["limited"]) as z:
        root = ET.fromstring(z.read("SystemStructure.ssd"))
    bound = {}
    for comp in root.iter("{http://ssp-standard.org/SSP1/SystemStructureDescription}Component"):
        for par in comp.iter(f"{ssv}Parameter"):
            (typ,) = list(par)
            bound[f"{comp.get('name')}.{par.get('name')}"] = (typ.tag[len(ssv):], typ.get("value"))
    assert bound["plant.stroke_max"] == ("Real", "0.7")
    assert bound["plant.actuator_force_limit"] == ("Real", "1000000.0")
    assert bound["controller.force_limit"] == ("Real", "1000000.0")
    assert bound["controller.stroke_limit"] == ("Real", "0.7")
    assert bound["controller.actuator_force_limit"] == ("Real", "1000000.0")   # its load cell
    assert bound["controller.stroke_brake"] == ("Real", "0.5")                 # the --set
    assert bound["controller.noise_rms"] == ("Real", "0.05")
    script = (
        "import sys, json\n"
        "from libcosimpy.CosimExecution import CosimExecution\n"
        "from libcosimpy.CosimObserver import CosimObserver\n"
        "from libcosimpy.CosimLogging import CosimLogLevel, log_output_level\n"
        "log_output_level(CosimLogLevel.ERROR)\n"
        "ex = CosimExecution.from_ssp_file(sys.argv[1], step_size=1_000_000)\n"
        "obs = CosimObserver.create_last_value(); ex.add_observer(obs)\n"
        "idx = ex.slave_index_from_instance_name('controller')\n"
        "vr = [v.reference for v in ex.slave_variables(idx) if v.name.decode() == 'U'][0]\n"
        "peak = 0.0\n"
        "for k in range(1, 601):\n"                       # 6 s, U read every 10 ms
        "    ex.simulate_until(target_time=k * 10_000_000)\n"
        "    peak = max(peak, abs(obs.last_real_values(idx, [vr])[0]))\n"
        "print('PEAK', json.dumps(peak), flush=True)\n")
    peaks = {}
    for name, path in paths.items():
        p = subprocess.run([sys.executable, "-c", script, str(path)], capture_output=True,
                           text=True, timeout=900)
        assert p.returncode == 0, p.stderr[-2000:]
        (line,) = [ln for ln in p.stdout.splitlines() if ln.startswith("PEAK ")]
        peaks[name] = json.loads(line.split()[1])
    # measured: 0.86 MN and 1.59 MN
    assert 5e5 < peaks["limited"] <= 1e6 * (1 + 1e-12)
    assert peaks["unlimited"] > 1.2e6




@pytest.mark.parametrize("args, text", [
    (["--set", "controller.enabled=maybe"], "controller.enabled takes true or false"),
    (["--set", "controller.count=1e12"], "controller.count takes a whole number in [-2^31, 2^31)"),
    (["--set", "controller.count=2.5"], "controller.count takes a whole number"),
    (["--observer", "acceleration"], "--observer acceleration: controller Switched.fmu takes none "
                                     "of the estimator's outputs, so no estimator runs"),
    (["--set", "estimator.initial_factor=0.8"], "--set estimator.initial_factor: controller "
                                                "Switched.fmu takes none of the estimator's outputs"),
])
def test_options_a_third_party_controller_cannot_use_are_refused_before_any_work(
        tmp_path, fmu_dir, args, text):
    """Booleans and Integers of a third party's parameters are checked as the FMI types allow;
    the estimator's options with a controller that leaves the estimator out are refused (they
    were dropped without a word). A model description alone: nothing is loaded."""
    fmu = description_only_fmu(tmp_path / "Switched.fmu", [
        ("U", "output", "Real", "N", 0), ("measured_acceleration_3", "input", "Real", "m/s2", 0),
        ("enabled", "parameter", "Boolean", None, "true"), ("count", "parameter", "Integer", None, 1)])
    out = tmp_path / "r"
    p = run_cli("run", "--controller", str(fmu), *args, "--duration", "1", "--fmus", str(fmu_dir),
                "--out", str(out), "--quiet")
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert text in p.stderr, p.stderr
    assert not out.exists()


def test_a_noise_the_estimator_cannot_assume_is_refused_before_any_work(tmp_path, fmu_dir,
                                                                        third_party):
    out = tmp_path / "r"
    empty = tmp_path / "no_fmus"                  # refused before any FMU is built, too
    p = run_cli("run", "--noise", "0", "--duration", "0.2", "--fmus", str(empty), "--out", str(out),
                "--quiet")
    assert p.returncode == 2 and "--noise 0.0: the estimator of strategy amd assumes" in p.stderr
    assert not list(tmp_path.iterdir())
    # amd-oracle (true states) and the passive strategies run no estimator: noise 0 is fine
    p = run_cli("run", "--noise", "0", "--strategies", "none,amd-oracle", "--duration", "0.2",
                "--fmus", str(fmu_dir), "--out", str(out), "--quiet", "--no-figures")
    assert p.returncode == 0, p.stderr
    out = tmp_path / "r2"
    # a controller without the estimator runs on noise-free accelerometers
    p = run_cli("run", "--noise", "0", "--controller", str(third_party["acceleration"]),
                "--strategies", "amd", "--duration", "0.2", "--fmus", str(fmu_dir), "--out", str(out),
                "--quiet", "--no-figures")
    assert p.returncode == 0, p.stderr


def test_a_sweep_with_an_estimator_in_one_strategy_takes_its_options(tmp_path, fmu_dir,
                                                                     third_party):
    """``--controller ACC.fmu,mrsmc``: the third party leaves the estimator out, the MRSMC's
    strategy runs it, so the estimator's options are the sweep's (refused only if no strategy
    runs an estimator)."""
    from amd_cosim.evaluation.benchmark import BenchmarkError, Settings, run_benchmark
    from amd_cosim.cosim.fmi_host import SystemStructureError
    acc = str(third_party["acceleration"])
    run_benchmark(["p695-ff:RSN953:a"], [1.0], ["none", "amd"],
                  Settings(duration=0.2, controller=f"{acc},mrsmc", observer="acceleration"),
                  tmp_path / "b", fmu_dir, workers=1, progress=False, figures=False)
    with pytest.raises(SystemStructureError, match="takes none of the estimator's outputs"):
        run_benchmark(["p695-ff:RSN953:a"], [1.0], ["none", "amd"],
                      Settings(duration=0.2, controller=acc, observer="acceleration"),
                      tmp_path / "c", fmu_dir, workers=1, progress=False, figures=False)


def test_benchmark_checks_its_set_as_run_does(tmp_path, fmu_dir):
    out = tmp_path / "b"
    p = run_cli("benchmark", "--records", "p695-ff:RSN953:a", "--strategies", "none,amd",
                "--controller", "lqg", "--set", "controller.drift_weight_1=-1", "--duration", "1",
                "--workers", "1", "--fmus", str(fmu_dir), "--out", str(out), "--quiet")
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    assert "--set controller.drift_weight_1=-1: refused by the controller FMU" in p.stderr
    assert not out.exists()


def test_export_ssp_of_the_printed_gains_runs_them_as_run_does(tmp_path, fmu_dir):
    """``--gains paper``: the controller FMU refuses the printed gains unless allow_unstable;
    run sets it (and no safe mode) to show the divergence, so the export binds the same."""
    out = tmp_path / "p.ssp"
    p = run_cli("export-ssp", "--gains", "paper", "--out", str(out), "--fmus", str(fmu_dir))
    assert p.returncode == 0, p.stderr
    with zipfile.ZipFile(out) as z:
        ssd = z.read("SystemStructure.ssd").decode()
    assert '<ssv:Parameter name="allow_unstable"><ssv:Boolean value="true"' in ssd
    assert '<ssv:Parameter name="supervise"><ssv:Boolean value="false"' in ssd
    # a --set equal to the start value binds nothing: system.ssd byte for byte
    same = tmp_path / "s.ssp"
    p = run_cli("export-ssp", "--set", "plant.noise_rms=0.05", "--out", str(same), "--fmus",
                str(fmu_dir))
    assert p.returncode == 0, p.stderr
    from amd_cosim.cosim.ssp import SSD_PATH
    with zipfile.ZipFile(same) as z:
        assert z.read("SystemStructure.ssd") == SSD_PATH.read_bytes()


def test_a_resumed_sweep_refuses_a_third_party_fmu_that_changed(tmp_path, fmu_dir, third_party):
    import shutil
    from amd_cosim.evaluation.benchmark import BenchmarkError, Settings, run_benchmark
    fmu = tmp_path / "Mine.fmu"
    shutil.copy(third_party["acceleration"], fmu)
    settings = Settings(duration=0.2, controller=str(fmu))
    run_benchmark(["p695-ff:RSN953:a"], [1.0], ["none", "amd"], settings, tmp_path / "b",
                  fmu_dir, workers=1, progress=False, figures=False)
    shutil.copy(third_party["velocity"], fmu)           # another FMU under the same path
    with pytest.raises(BenchmarkError, match="the file changed since the cases stored"):
        run_benchmark(["p695-ff:RSN953:a"], [1.0], ["none", "amd"], settings, tmp_path / "b",
                      fmu_dir, workers=1, progress=False, figures=False)


def test_the_docs_walk_through_is_the_plain_controller_the_tests_build():
    """docs/controllers.md shows the plain pythonfmu controller as a whole file: it is the
    TEMPLATE the tests build and run, word for word."""
    doc = (Path(__file__).resolve().parents[1] / "docs" / "controllers.md").read_text()
    block = doc.split("**A third-party controller, the plain pythonfmu way.**", 1)[1]
    shown = block.split("```python\n", 1)[1].split("```", 1)[0]
    built = TEMPLATE.format(inputs=["est_velocity_3"], gain=2e6, cls="VelocityFeedback")
    assert shown.strip() == built.strip()
