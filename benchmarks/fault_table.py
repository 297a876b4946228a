"""Every injected fault through the FMUs, per controller: detection, isolation, what the
loop did, and the response against the healthy TMD (printed, never asserted).

``python benchmarks/fault_table.py [--controllers mrsmc,lqg,mpc] [--duration 100]
[--record elcentro-s00e] [--force-limit 1e6] [--stroke-limit 0.7] [--fmus DIR]
[--out FOLDER] [--jobs 2] [--cases KEY,...] [--reuse]``

One ``amd-cosim run`` (a subprocess, ``--no-figures --quiet``) per fault and controller.
The fault-free run of each controller is ``--strategies tmd,amd``: its TMD is the
reference of that controller's rows (``--fault`` applies to the active strategies only,
so the TMD of a faulted run would be the same healthy passive damper); every faulted
run is ``--strategies amd``. Each run writes its results folder under ``--out``
(``<controller>/<case>``; ``--reuse`` reads a folder's metrics.json instead of running
again when its scenario matches). Per run, from metrics.json (``runs.amd``,
``runs.tmd``):

* detected at: the earliest of ``sensor_isolated_at_s`` (the isolation bank),
  ``health_alarm_at_s`` (the estimator's alarm) and ``safe_mode_at_s``; isolated as:
  ``sensor_isolated``; the loop: continued without the isolated sensor, the safe mode
  (time and ``safe_mode_reason``), or nothing;
* peak drift over the TMD's: per story ``peak_drift_m`` amd / tmd, and the worst story
  (the largest of the three ratios);
* peak force: ``peak_applied_force_N`` (the force that acted, plant.applied_force) and
  ``peak_force_N`` (the largest command, controller.U; they differ under an actuator
  fault);
* peak floor acceleration over the TMD's: the largest over floors of
  ``peak_abs_acc_m_s2`` amd / tmd.

Then, for each controller and each floor accelerometer stuck at 0, the share of the
fault-free benefit kept, (1 - r) / (1 - r0) with r0 and r the fault-free and faulted
worst-story ratios, against the aim r <= 1 - 0.5 (1 - r0); and the cost of the 10 ms
dropout in peak drift against the fault-free run.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

#: (key, label, --fault options); the first is the fault-free reference (with the TMD)
CASES = (
    ("free", "fault free", ()),
    ("s3-bias", "sensor3 bias 0.5 m/s2 @2 s", ("sensor3:bias=0.5@2s",)),
    ("s2-drift", "sensor2 drift 2 m/s3 @2 s", ("sensor2:drift=2@2s",)),
    ("s3-noise", "sensor3 noise 0.5 m/s2 @2 s", ("sensor3:noise=0.5@2s",)),
    ("s3-stuck", "sensor3 stuck 0 @5 s", ("sensor3:stuck=0@5s",)),
    ("s1-stuck", "sensor1 stuck 0 @2 s", ("sensor1:stuck=0@2s",)),
    ("s2-stuck", "sensor2 stuck 0 @2 s", ("sensor2:stuck=0@2s",)),
    ("s2-drop10", "sensor2 dropout 10 ms @5 s", ("sensor2:dropout@5-5.01s",)),
    ("s2-drop40", "sensor2 dropout 40 ms @5 s", ("sensor2:dropout@5-5.04s",)),
    ("s2-drop", "sensor2 dropout @5 s (to the end)", ("sensor2:dropout@5s",)),
    ("s3-reversed", "sensor3 reversed (gain -2) @5 s", ("sensor3:gain=-2@5s",)),
    ("s2-saturate", "sensor2 saturate 2 m/s2 @2 s", ("sensor2:saturate=2@2s",)),
    ("s1-spikes", "sensor1 spikes 20 m/s2, 5/s @2 s", ("sensor1:spike=20,spike_rate=5@2s",)),
    ("s4-stuck", "sensor4 stuck 0 @5 s", ("sensor4:stuck=0@5s",)),
    ("s1s2-stuck", "sensor1 + sensor2 stuck 0 @5 s", ("sensor1:stuck=0@5s", "sensor2:stuck=0@5s")),
    ("lc-bias", "loadcell bias 0.2 MN @5 s", ("loadcell:bias=2e5@5s",)),
    ("act-loss", "actuator lost @5 s", ("actuator:loss=1@5s",)),
    ("act-stuck", "actuator stuck 0.5 MN @5 s", ("actuator:stuck=5e5@5s",)),
    ("act-delay", "actuator delay 50 ms", ("actuator:delay=0.05",)),
)
#: the one-sensor-failed table: each floor accelerometer stuck at 0
STUCK_FLOORS = ("s1-stuck", "s2-stuck", "s3-stuck")
#: what ``amd-cosim run`` prints when it rebuilds FMUs older than their sources
REBUILT = "building the "


def cli_path() -> str:
    here = Path(sys.executable).with_name("amd-cosim")
    return str(here) if here.exists() else (shutil.which("amd-cosim") or "amd-cosim")


def command(args, controller: str, key: str, faults, out: Path) -> list[str]:
    cmd = [cli_path(), "run", "--controller", controller, "--record", args.record,
           "--duration", f"{args.duration:g}", "--force-limit", f"{args.force_limit:g}",
           "--stroke-limit", f"{args.stroke_limit:g}",
           "--strategies", "tmd,amd" if key == "free" else "amd",
           "--fmus", str(args.fmus), "--out", str(out), "--overwrite", "--no-figures", "--quiet"]
    for f in faults:
        cmd += ["--fault", f]
    return cmd


def matches(metrics: dict, args, controller: str, faults, key: str) -> bool:
    """A stored metrics.json is this run's (controller, record, duration, limits, faults)."""
    sc = metrics.get("scenario", {})
    return (sc.get("record") == args.record and sc.get("controller") == controller
            and math.isclose(float(sc.get("force_limit_N", -1)), args.force_limit)
            and math.isclose(float(sc.get("stroke_limit_m", -1)), args.stroke_limit)
            and math.isclose(float(sc.get("duration_s", -1)), args.duration)
            and list(sc.get("faults") or []) == list(faults)
            and "amd" in metrics.get("runs", {})
            and (key != "free" or "tmd" in metrics["runs"]))


def run_one(args, controller: str, key: str, faults) -> dict:
    out = Path(args.out) / controller / key
    mfile = out / "metrics.json"
    if args.reuse and mfile.exists():
        try:
            m = json.loads(mfile.read_text())
            if matches(m, args, controller, faults, key):
                log = out.parent / f"{key}.log"
                rebuilt = log.exists() and REBUILT in log.read_text()
                return {"metrics": m, "wall_s": 0.0, "reused": True, "error": None,
                        "rebuilt": rebuilt}
        except (ValueError, OSError):
            pass
    out.parent.mkdir(parents=True, exist_ok=True)
    cmd = command(args, controller, key, faults, out)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    (out.parent / f"{key}.log").write_text(" ".join(cmd) + "\n\n" + p.stdout + p.stderr)
    rebuilt = REBUILT in p.stdout + p.stderr
    if p.returncode != 0 or not mfile.exists():
        tail = (p.stderr or p.stdout).strip().splitlines()
        return {"metrics": None, "wall_s": wall, "reused": False, "rebuilt": rebuilt,
                "error": f"exit {p.returncode}: {tail[-1] if tail else 'no output'}"}
    return {"metrics": json.loads(mfile.read_text()), "wall_s": wall, "reused": False,
            "error": None, "rebuilt": rebuilt}


def fmt_t(t) -> str:
    return "-" if t is None else f"{t:.3f} s"


def loop_action(amd: dict) -> str:
    iso, iso_at = amd.get("sensor_isolated"), amd.get("sensor_isolated_at_s")
    safe = (f"safe mode at {fmt_t(amd.get('safe_mode_at_s'))}: {amd.get('safe_mode_reason')}"
            if amd.get("safe_mode") else None)
    if iso and safe and iso_at is not None and iso_at > amd["safe_mode_at_s"]:
        return f"{safe}; {iso} isolated later, at {fmt_t(iso_at)} (the loop already passive)"
    parts = ([f"continued without {iso} (from {fmt_t(iso_at)})"] if iso else []) + \
        ([safe] if safe else [])
    return ", then ".join(parts) if parts else "nothing"


def summarise(amd: dict, tmd: dict) -> dict:
    ratios = [a / t for a, t in zip(amd["peak_drift_m"], tmd["peak_drift_m"])]
    acc = [a / t for a, t in zip(amd["peak_abs_acc_m_s2"], tmd["peak_abs_acc_m_s2"])]
    times = [amd.get(k) for k in ("sensor_isolated_at_s", "health_alarm_at_s", "safe_mode_at_s")]
    times = [t for t in times if t is not None]
    return {"ratios": ratios, "worst": max(ratios), "worst_story": 1 + ratios.index(max(ratios)),
            "acc": max(acc), "detected": min(times) if times else None,
            "peak_drift": max(amd["peak_drift_m"]),
            "peak_drift_story": 1 + amd["peak_drift_m"].index(max(amd["peak_drift_m"]))}


def detected_by(amd: dict, det) -> str:
    if det is None:
        return ""
    by = []
    if amd.get("sensor_isolated_at_s") == det:
        by.append("isolation")
    if amd.get("health_alarm_at_s") == det:
        by.append("estimator alarm" + (f" ({amd['health_alarm_reason']})"
                                       if amd.get("health_alarm_reason") else ""))
    if amd.get("safe_mode_at_s") == det:
        by.append("safe mode")
    return " [" + ", ".join(by) + "]"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controllers", default="mrsmc,lqg,mpc", help="comma list (default %(default)s)")
    ap.add_argument("--duration", type=float, default=100.0, help="s (default %(default)g)")
    ap.add_argument("--record", default="elcentro-s00e", help="default %(default)s")
    ap.add_argument("--force-limit", type=float, default=1e6, help="N (default %(default)g)")
    ap.add_argument("--stroke-limit", type=float, default=0.7, help="m (default %(default)g)")
    ap.add_argument("--fmus", default="build/fmus", help="folder of the built FMUs (default %(default)s)")
    ap.add_argument("--out", default="results/fault_table", help="folder of the runs' results "
                    "(default %(default)s)")
    ap.add_argument("--jobs", type=int, default=2, help="runs at a time (default %(default)s)")
    ap.add_argument("--cases", default=None, help="comma list of case keys (default: all: "
                    + ",".join(k for k, _, _ in CASES) + "; 'free' is always run)")
    ap.add_argument("--reuse", action="store_true", help="read a matching metrics.json already "
                    "under --out instead of running again")
    args = ap.parse_args(argv)
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    if not controllers:
        ap.error("--controllers: empty")
    if not (args.duration > 0 and args.force_limit > 0 and args.stroke_limit > 0 and args.jobs >= 1):
        ap.error("--duration, --force-limit and --stroke-limit must be > 0, --jobs >= 1")
    keys = {k for k, _, _ in CASES}
    chosen = keys if args.cases is None else {c.strip() for c in args.cases.split(",")} | {"free"}
    if chosen - keys:
        ap.error(f"--cases: unknown {sorted(chosen - keys)}; known: {sorted(keys)}")
    cases = [c for c in CASES if c[0] in chosen]

    print(f"{args.record}, {args.duration:g} s, force limit {args.force_limit:g} N, stroke limit "
          f"{args.stroke_limit:g} m, through the FMUs of {args.fmus} (amd-cosim run, "
          f"{args.jobs} at a time); TMD reference: each controller's fault-free run")
    t_all = time.perf_counter()
    jobs = [(c, k, f) for c in controllers for k, _, f in cases]
    with ThreadPoolExecutor(max_workers=args.jobs) as pool:
        futures = {(c, k): pool.submit(run_one, args, c, k, f) for c, k, f in jobs}
        res = {ck: fut.result() for ck, fut in futures.items()}
    wall_all = time.perf_counter() - t_all

    print()
    print("| controller | fault | detected at | isolated as | what the loop did | worst story "
          "peak drift / TMD (story) | stories 1, 2, 3 | peak applied force (command) | "
          "peak floor acc. / TMD | wall s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    summary: dict = {}
    tmd_peaks = {}
    for c in controllers:
        free = res[(c, "free")]["metrics"]
        tmd = free["runs"]["tmd"] if free else None
        if tmd:
            tmd_peaks[c] = tmd["peak_drift_m"]
        for k, label, _ in cases:
            r = res[(c, k)]
            wall = ("reused" if r["reused"] else f"{r['wall_s']:.0f}") + \
                (" (FMUs rebuilt)" if r.get("rebuilt") else "")
            if r["error"] or tmd is None:
                print(f"| {c} | {label} | run failed: {r['error'] or 'no fault-free TMD'} "
                      f"| | | | | | | {wall} |")
                continue
            amd = r["metrics"]["runs"]["amd"]
            s = summarise(amd, tmd)
            summary[(c, k)] = s
            div = " (diverged)" if amd.get("diverged") else ""
            if k != "free" and not amd.get("faults_acted"):
                div += " (the fault never acted)"
            print(f"| {c} | {label} | {fmt_t(s['detected'])}{detected_by(amd, s['detected'])} | "
                  f"{amd.get('sensor_isolated') or '-'} | {loop_action(amd)}{div} | "
                  f"{s['worst']:.3f} ({s['worst_story']}) | "
                  f"{', '.join(f'{x:.3f}' for x in s['ratios'])} | "
                  f"{amd['peak_applied_force_N'] / 1e6:.3f} MN "
                  f"({amd['peak_force_N'] / 1e6:.3f} MN) | {s['acc']:.3f} | {wall} |")
    if len(set(tuple(v) for v in tmd_peaks.values())) > 1:
        print("\nnote: the TMD's peak drifts differ between the controllers' fault-free runs: "
              + "; ".join(f"{c}: {', '.join(f'{x * 1e3:.2f}' for x in v)} mm"
                          for c, v in tmd_peaks.items()))
    elif tmd_peaks:
        v = next(iter(tmd_peaks.values()))
        print(f"\nTMD peak drifts (the same in every controller's fault-free run): "
              f"{', '.join(f'{x * 1e3:.2f}' for x in v)} mm")

    stuck = [k for k in STUCK_FLOORS if k in chosen]
    if stuck:
        labels = {k: lab for k, lab, _ in CASES}
        print("\nOne floor accelerometer failed (stuck at 0): share of the fault-free benefit kept")
        print()
        print("| controller | failed sensor | r0 (fault free) | r (faulted) | (1 - r) / (1 - r0) "
              "| r <= 1 - 0.5 (1 - r0) | loop |")
        print("| --- | --- | --- | --- | --- | --- | --- |")
        for c in controllers:
            if (c, "free") not in summary:
                continue
            r0 = summary[(c, "free")]["worst"]
            for k in stuck:
                if (c, k) not in summary:
                    print(f"| {c} | {labels[k]} | {r0:.3f} | run failed | | | |")
                    continue
                r = summary[(c, k)]["worst"]
                kept = (1 - r) / (1 - r0) if r0 != 1 else math.nan
                bound = 1 - 0.5 * (1 - r0)
                amd = res[(c, k)]["metrics"]["runs"]["amd"]
                print(f"| {c} | {labels[k]} | {r0:.3f} | {r:.3f} | {kept:.1%} | "
                      f"{'yes' if r <= bound else 'no'} (bound {bound:.3f}) | {loop_action(amd)} |")

    if "s2-drop10" in chosen:
        print("\n10 ms dropout (sensor2, 5.00-5.01 s): worst-story peak drift against fault free")
        for c in controllers:
            if (c, "free") in summary and (c, "s2-drop10") in summary:
                f0, f1 = summary[(c, "free")], summary[(c, "s2-drop10")]
                a0 = res[(c, "free")]["metrics"]["runs"]["amd"]["peak_drift_m"]
                a1 = res[(c, "s2-drop10")]["metrics"]["runs"]["amd"]["peak_drift_m"]
                per = ", ".join(f"{(y / x - 1) * 100:+.2f} %" for x, y in zip(a0, a1))
                print(f"  {c}: {f0['peak_drift'] * 1e3:.2f} mm (story {f0['peak_drift_story']}) -> "
                      f"{f1['peak_drift'] * 1e3:.2f} mm (story {f1['peak_drift_story']}), "
                      f"{(f1['peak_drift'] / f0['peak_drift'] - 1) * 100:+.2f} %; stories 1, 2, 3: {per}")

    rebuilt = [f"{c}/{k}" for (c, k), r in res.items() if r.get("rebuilt")]
    if rebuilt:
        print(f"\nwarning: {len(rebuilt)} runs rebuilt FMUs in {args.fmus} (their sources changed "
              f"during the pass), so the runs do not all use the same FMUs: {', '.join(rebuilt)}")
    ran = [r for r in res.values() if not r["reused"]]
    print(f"\n{len(ran)} runs ({len(res) - len(ran)} reused) in {wall_all:.0f} s wall "
          f"({sum(r['wall_s'] for r in ran):.0f} s of runs, {args.jobs} at a time); "
          f"cpu count {os.cpu_count()}")


if __name__ == "__main__":
    main()
