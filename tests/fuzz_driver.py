"""Fuzz one FMU: ``python fuzz_driver.py FMU SEED CASES TIMEOUT_S`` prints one JSON line.

The driver loads the FMU's library once, then forks one child process per case
(so a crash, an abort or a hang of one case is seen as such and never takes the
others down). A case sets random parameters (admissible, extreme, non-finite,
misspelt enumerations), initialises, and steps 20 times with random inputs,
checking every FMI status and every Real output. The child reports through a
pipe; the parent kills a child that exceeds the timeout.

Outcomes per case: ``ok`` (every step OK), ``refused`` (initialisation refused
or a step discarded, each time with a log line naming a variable that was set
wrong), and the failures ``fatal``, ``crash``, ``hang``, ``non_finite_ok`` (a
non-finite output read with status OK), ``unlogged`` (a refusal whose log names
none of the variables set wrong).
"""
from __future__ import annotations

import json
import math
import os
import random
import select
import signal
import sys
import time

from fmpy import extract, read_model_description
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2Real,
                       fmi2ValueReference, defaultCallbacks, fmi2Integer, fmi2Boolean, fmi2String)

N_STEPS = 20
EXTREME_REALS = [0.0, -0.0, -1.0, 1e-300, -1e-300, 1e30, -1e30, 1.7e308, -1.7e308,
                 math.nan, math.inf, -math.inf, 2.0 ** 31, 1e6, 1e-6]
EXTREME_INTS = [0, -1, 1, 2, 10_000, 10_001, 2 ** 31 - 1, -(2 ** 31)]
STRINGS = ["", " amd ", "AMD", "amd", "tmd", "none", "locked", "manual", "eq4", "modified",
           "acceleration", "end", "start", "replay", "symmetric", "merwe", "A", "k,alpha",
           "bogus", "\u00e9\u00e8", "x" * 300]


def _value(var, rng: random.Random):
    r = rng.random()
    if var.type == "Real":
        start = float(var.start) if var.start is not None else 0.0
        if r < 0.35:
            return start * rng.uniform(0.5, 1.5)
        if r < 0.7:
            return rng.choice(EXTREME_REALS)
        return rng.uniform(-1, 1) * 10 ** rng.uniform(-3, 12)
    if var.type == "Integer":
        start = int(var.start) if var.start is not None else 0
        return start + rng.randint(-2, 2) if r < 0.4 else rng.choice(EXTREME_INTS)
    if var.type == "Boolean":
        return rng.random() < 0.5
    if var.type == "String":
        return str(var.start) if r < 0.4 else rng.choice(STRINGS)
    raise TypeError(var.type)


def _input(rng: random.Random, name: str, p_bad: float) -> float:
    r = rng.random()
    if r >= p_bad:                     # plausible
        scale = {"U": 1e6, "est_k_3": 6e7}.get(name, 1.0)
        v = rng.gauss(0.0, 1.0) * scale
        return abs(v) if name == "est_k_3" else (min(max(v, 0.0), 1.0)
                                                   if name in ("est_alpha", "health_alarm",
                                                               "safe_mode_reset") else v)
    return rng.choice(EXTREME_REALS)


def run_case(unzip: str, md, seed: int, write_fd: int) -> None:
    """In the child: one case; writes its JSON report to ``write_fd``."""
    rng = random.Random(seed)
    log: list[str] = []

    def logger(env, instance, status, category, message):
        log.append(message.decode("utf-8", "replace") if message else "")
    cb = fmi2CallbackFunctions()
    logger_ref = fmi2CallbackLoggerTYPE(logger)
    cb.logger = logger_ref
    cb.allocateMemory = defaultCallbacks.allocateMemory
    cb.freeMemory = defaultCallbacks.freeMemory
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName=f"fuzz{seed}")
    slave.instantiate(callbacks=cb, loggingOn=True)
    f = slave._functions
    c = slave.component
    params = [v for v in md.modelVariables if v.causality == "parameter"]
    inputs = [v for v in md.modelVariables if v.causality == "input"]
    reals_out = [v for v in md.modelVariables
                 if v.type == "Real" and v.causality in ("output", "calculatedParameter")]
    report = {"seed": seed, "statuses": [], "set": {}, "non_finite_ok": None}

    def status(name, code):
        report["statuses"].append([name, int(code)])
        return int(code)

    chosen = rng.sample(params, k=min(len(params), rng.choice([0, 1, 1, 2, 3, 6])))
    for v in chosen:
        value = _value(v, rng)
        report["set"][v.name] = repr(value)
        vr = (fmi2ValueReference * 1)(v.valueReference)
        if v.type == "Real":
            status("fmi2SetReal", f["fmi2SetReal"](c, vr, 1, (fmi2Real * 1)(value)))
        elif v.type == "Integer":
            status("fmi2SetInteger", f["fmi2SetInteger"](c, vr, 1, (fmi2Integer * 1)(value)))
        elif v.type == "Boolean":
            status("fmi2SetBoolean", f["fmi2SetBoolean"](c, vr, 1, (fmi2Boolean * 1)(value)))
        else:
            status("fmi2SetString", f["fmi2SetString"](
                c, vr, 1, (fmi2String * 1)(value.encode("utf-8"))))
    status("fmi2SetupExperiment", f["fmi2SetupExperiment"](c, 0, 0.0, 0.0, 0, 0.0))
    status("fmi2EnterInitializationMode", f["fmi2EnterInitializationMode"](c))
    status("fmi2ExitInitializationMode", f["fmi2ExitInitializationMode"](c))
    init_log = len(log)
    report["init_error"] = any("initialisation refused" in m for m in log)
    out_vr = (fmi2ValueReference * len(reals_out))(*[v.valueReference for v in reals_out])
    out_val = (fmi2Real * len(reals_out))()
    in_vr = (fmi2ValueReference * max(1, len(inputs)))(*[v.valueReference for v in inputs])
    in_val = (fmi2Real * max(1, len(inputs)))()
    report["bad_inputs"] = []
    p_bad = rng.choice([0.0, 0.0, 0.02, 0.1, 0.5])
    # an injected dropout (plant) is NaN by design: the one documented exception
    sensor_out = {1: "measured_acceleration_1", 2: "measured_acceleration_2",
                  3: "measured_acceleration_3", 4: "measured_damper_acceleration"}
    dropout_outputs = {sensor_out[i] for i in sensor_out
                       if report["set"].get(f"sensor{i}_dropout") == "True"}
    if report["set"].get("loadcell_dropout") == "True":      # the load cell's reading
        dropout_outputs.add("actuator_force")
    for k in range(N_STEPS):
        bad_this = []
        for j, v in enumerate(inputs):
            in_val[j] = _input(rng, v.name, p_bad)
            if not math.isfinite(in_val[j]):
                bad_this.append(v.name)
        if inputs:
            status("fmi2SetReal", f["fmi2SetReal"](c, in_vr, len(inputs), in_val))
        before = len(log)
        s = status("fmi2DoStep", f["fmi2DoStep"](c, k * 1e-3, 1e-3, 1))
        if s >= 2:
            report["bad_inputs"].append([k, bad_this, log[before:]])
        g = status("fmi2GetReal", f["fmi2GetReal"](c, out_vr, len(reals_out), out_val))
        if g <= 1 and s <= 1:
            for v, val in zip(reals_out, out_val):
                if not math.isfinite(val) and v.name not in dropout_outputs:
                    report["non_finite_ok"] = f"{v.name} = {val!r} at step {k}"
                    break
        if report["non_finite_ok"]:
            break
    report["log_init"] = log[:init_log][-5:]
    report["log_tail"] = log[-5:]
    os.write(write_fd, json.dumps(report).encode())


def classify(report: dict) -> str:
    codes = [code for _, code in report["statuses"]]
    if any(code >= 4 for code in codes):
        return "fatal"
    if report["non_finite_ok"]:
        return "non_finite_ok"
    refused = any(code >= 2 for code in codes)
    if not refused and not report["init_error"]:
        return "ok"
    names = list(report["set"])
    text = " ".join(report["log_init"] + report["log_tail"]
                    + [m for _, _, msgs in report["bad_inputs"] for m in msgs])
    if report["init_error"] and not any(n in text for n in names):
        return "unlogged"
    for _, bad, msgs in report["bad_inputs"]:
        joined = " ".join(msgs)
        if not report["init_error"] and not any(n in joined for n in bad + names) \
                and "input " not in joined and "non-finite" not in joined:
            return "unlogged"
    return "refused"


def main(fmu: str, seed: int, cases: int, timeout: float) -> dict:
    md = read_model_description(fmu)
    unzip = extract(fmu)
    # load the library and the slave's modules once, so that forked children start warm
    warm_r, warm_w = os.pipe()
    run_case(unzip, md, -1, warm_w)
    os.close(warm_w)
    os.read(warm_r, 1 << 20)
    counts: dict[str, int] = {}
    failures = []
    for i in range(cases):
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:                                  # the child
            os.close(r)
            try:
                run_case(unzip, md, seed * 100_000 + i, w)
            finally:
                os._exit(0)                           # no interpreter teardown (pythonfmu 0.7)
        os.close(w)
        chunks, t0, outcome = [], time.monotonic(), None
        while True:
            left = timeout - (time.monotonic() - t0)
            if left <= 0:
                os.kill(pid, signal.SIGKILL)
                outcome = "hang"
                break
            ready, _, _ = select.select([r], [], [], left)
            if ready:
                data = os.read(r, 1 << 20)
                if not data:
                    break
                chunks.append(data)
        os.close(r)
        _, code = os.waitpid(pid, 0)
        if outcome is None:
            if not chunks or os.WIFSIGNALED(code):
                outcome = "crash"
            else:
                report = json.loads(b"".join(chunks))
                outcome = classify(report)
                if outcome not in ("ok", "refused"):
                    failures.append({"case": i, "outcome": outcome, "report": report})
        if outcome in ("hang", "crash"):
            failures.append({"case": i, "outcome": outcome})
        counts[outcome] = counts.get(outcome, 0) + 1
    return {"fmu": os.path.basename(fmu), "cases": cases, "counts": counts,
            "failures": failures[:5]}


if __name__ == "__main__":
    fmu, seed, cases, timeout = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
    print(json.dumps(main(fmu, seed, cases, timeout)))
    sys.stdout.flush()
    os._exit(0)
