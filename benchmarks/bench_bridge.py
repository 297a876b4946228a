"""Benchmark (not a test): what amd-cosim's FMI export library costs per call.

    python benchmarks/bench_bridge.py [--calls 200000] [--fmus build/fmus]

For the plant, estimator and controller FMUs, a C host (benchmarks/bench_fmi_calls.c,
built here with gcc) times fmi2SetReal of every input, fmi2GetReal of the outputs the
closed loop records, and fmi2DoStep. A child Python process times the same doStep's
Python side called directly (_Bridge.do_step: inputs copied in, the model stepped,
outputs published) and the slave's do_step alone (the model's Python work). The
bridge's cost per doStep is fmi2DoStep minus the slave's work.
Figures are medians of batch means; say how loaded the machine was when quoting them.
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from amd_cosim import build
from amd_cosim.system import CONTROLLER_RECORD, ESTIMATOR_LOOP_RECORD, PLANT_LOOP_RECORD

RECORDED = {"plant": PLANT_LOOP_RECORD, "estimator": ESTIMATOR_LOOP_RECORD,
            "controller": CONTROLLER_RECORD}

_PYTHON_WORK = r'''
import ctypes, importlib, json, statistics, sys, time
resources, module, fmi_module, steps = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
sys.path.insert(0, resources)
fmi = importlib.import_module(fmi_module)
log = fmi._LOG_FUNCTION(lambda *args: None)
bridge = fmi._bridge_instantiate(module, "bench", resources, 0, 0, 0,
                                 ctypes.cast(log, ctypes.c_void_p).value)
for call in (lambda: bridge.setup_experiment(0.0, None, None), bridge.enter_initialization_mode,
             bridge.exit_initialization_mode):
    assert call() in (0, None)
batch, means, k = max(1, steps // 50), [], 0
for b in range(50):
    t0 = time.perf_counter()
    for _ in range(batch):
        assert bridge.do_step(k * 1e-3, 1e-3) == 0
        k += 1
    means.append((time.perf_counter() - t0) / batch)
slave, alone = bridge._slave, []
for b in range(50):
    t0 = time.perf_counter()
    for _ in range(batch):
        assert slave.do_step(k * 1e-3, 1e-3)
        k += 1
    alone.append((time.perf_counter() - t0) / batch)
print(json.dumps({"python_do_step_us": statistics.median(means) * 1e6,
                  "slave_do_step_us": statistics.median(alone) * 1e6}))
'''


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--calls", type=int, default=200_000)
    ap.add_argument("--fmus", default=str(build.DEFAULT_OUT))
    args = ap.parse_args()
    from fmpy import read_model_description
    fmus = build.ensure_built(args.fmus)
    with tempfile.TemporaryDirectory(prefix="amdcosim_bench_") as tmp:
        tmp = Path(tmp)
        host = tmp / "bench_fmi_calls"
        subprocess.run(["gcc", "-O2", "-o", str(host), str(Path(__file__).with_name("bench_fmi_calls.c")),
                        "-ldl"], check=True)
        rows = {}
        for name, recorded in RECORDED.items():
            fmu = fmus[name]
            if build.export_library(fmu) != "amd-cosim":
                sys.exit(f"{fmu} carries pythonfmu's library (built without a C compiler)")
            unzip = tmp / name
            zipfile.ZipFile(fmu).extractall(unzip)
            md = read_model_description(str(fmu))
            var = {v.name: v for v in md.modelVariables}
            ins = [v.valueReference for v in md.modelVariables if v.causality == "input"]
            outs = [var[n].valueReference for n in recorded if var[n].type == "Real"]
            lib = unzip / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
            p = subprocess.run([str(host), str(lib), (unzip / "resources").as_uri(), md.guid,
                                str(args.calls), ",".join(map(str, ins)), ",".join(map(str, outs))],
                               capture_output=True, text=True, check=True)
            c = json.loads(p.stdout)
            src = build.FMUS[name]
            env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
            p = subprocess.run([sys.executable, "-c", _PYTHON_WORK, str(unzip / "resources"),
                                src.module, src.fmi_module, str(c["steps"])],
                               capture_output=True, text=True, check=True, env=env)
            c.update(json.loads(p.stdout))
            c["c_side_per_do_step_us"] = c["do_step_us"] - c["python_do_step_us"]
            c["bridge_per_do_step_us"] = c["do_step_us"] - c["slave_do_step_us"]
            rows[name] = c
            print(f"{name:<11} fmi2SetReal ({c['n_in']:>2} inputs) {c['set_real_ns']:6.1f} ns, "
                  f"fmi2GetReal ({c['n_out']:>2} outputs) {c['get_real_ns']:6.1f} ns, "
                  f"fmi2DoStep {c['do_step_us']:7.2f} us, the slave's do_step alone "
                  f"{c['slave_do_step_us']:7.2f} us: bridge {c['bridge_per_do_step_us']:5.2f} us "
                  f"(C side {c['c_side_per_do_step_us']:5.2f} us, inputs in and outputs out "
                  f"{c['python_do_step_us'] - c['slave_do_step_us']:5.2f} us)")
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
