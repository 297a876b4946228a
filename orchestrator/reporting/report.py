"""The run report, built once as blocks and written as ``report.md`` and ``report.html``.

``report.html`` is self-contained: the figures are embedded as base64 PNG
data URIs and the style sheet is inline, so the one file can be mailed or
opened anywhere. Both files come from the same blocks (:func:`report_blocks`).

Rounding is one rule per unit: drifts, displacements and strokes in mm with
2 decimals, L2 drift in m with 3, accelerations in m/s2 with 2, forces in kN
with 1, ratios in % with 2, gains with 4 significant digits.

The per-strategy table is a list of columns (:data:`RUN_COLUMNS`), so a new
metric adds a column in one place.
"""
from __future__ import annotations

import base64
import html
from pathlib import Path


def mm(v):
    return "-" if v is None else f"{1e3 * v:.2f}"


def pct(v):
    return "-" if v is None else f"{100 * v:.2f} %"


def triple(values, fmt):
    return " / ".join(fmt(v) for v in values)


def _limit(v, scale, unit):
    return "unlimited" if not v else f"{v * scale:g} {unit}"


def _gain(v):
    return f"{float(v):.4g}"


#: the quantities the report shows: name -> definition (printed under "Definitions")
DEFINITIONS = {
    "interstory drift y_i": "y_1 = x_1, y_i = x_i - x_(i-1): the relative displacement of "
                            "the floors above and below story i (m)",
    "peak drift": "max over the run of |y_i(t)|, per story (mm)",
    "RMS drift": "sqrt(mean over the samples of y_i(t_k)^2), per story (mm)",
    "L2 drift": "sqrt(sum over all samples t_k = k h of y_i(t_k)^2), the paper's L2 norm, per "
                "story (m); it grows with the number of samples, so only ratios at one step "
                "are comparable",
    "peak floor acceleration": "max over the run of the absolute acceleration |a_g + d2x_i/dt2| "
                               "of floor i (m/s2): what occupants and contents feel",
    "peak stroke": "max |x_4|, the damper displacement relative to floor 3 (mm)",
    "peak force": "max |U| of the actuator force (kN), and as % of the building's weight "
                  "g (m_1 + m_2 + m_3)",
    "U (sign)": "U > 0 pushes the damper mass in the +x direction (that of the displacements "
                "x_i); its reaction -U acts on floor 3",
    "Table 3 ratios": "AMD value / TMD value and AMD value / uncontrolled value of the peak and "
                      "the L2 drift, per story (%): below 100 % the active control does better",
    "RMS floor acceleration": "sqrt(mean over the samples of the absolute floor acceleration "
                              "squared), per floor (m/s2)",
    "peak, mean power": "max and mean over the run of |U v_4|, the actuator force times the "
                        "damper velocity relative to floor 3 (kW)",
    "mean abs U, last 20 s": "mean |U| over the last 20 s of the run: a force still held after "
                             "the quake (a static force) shows here, also as % of the peak",
    "settled": "the largest drift oscillation about its mean in the last 20 % of the run, over "
               "the story's peak drift (in brackets), is below 0.2; a run that never settles "
               "says no",
    "floor acc. AMD/TMD": "AMD value / TMD value of the peak and the RMS absolute floor "
                          "acceleration, per floor (%)",
    "safe mode": "the controller's latched fail-safe: on an estimator alarm or a failed check "
                 "of its own, U ramps to 0 over 1 s (braking the damper) and the AMD acts as "
                 "the passive TMD until the master resets it (docs/safety.md)",
    "energy balance residual": "(input + actuator work - kinetic - elastic - viscous - "
                               "hysteretic) / (input + actuator work) at the end of the run",
    "real-time factor": "simulated seconds per wall-clock second (above 1: faster than real "
                        "time)",
}


def _stroke(r, runs, weight):
    s = r.get("peak_stroke_m")
    tmd = runs.get("tmd", {}).get("peak_stroke_m")
    if s is None:
        return "-"
    return mm(s) + (f" ({s / tmd:.2f} x TMD)" if tmd and "tmd" in runs and r is not runs["tmd"]
                    else "")


def _force(r, runs, weight):
    f = r.get("peak_force_N")
    return "-" if f is None else f"{f / 1e3:.1f} ({100 * f / weight:.2f} % of weight)"


def _diverged(r, runs, weight):
    if "diverged" not in r:
        return "-"
    return f"at {r['diverged_at_s']:.3f} s" if r["diverged"] else "no"


#: (header, cell(run metrics, all runs, building weight in N)) of the per-strategy table
RUN_COLUMNS = [
    ("peak drift 1 / 2 / 3 (mm)", lambda r, runs, w: triple(r["peak_drift_m"], mm)),
    ("RMS drift 1 / 2 / 3 (mm)", lambda r, runs, w: triple(r["rms_drift_m"], mm)),
    ("L2 drift 1 / 2 / 3 (m)", lambda r, runs, w: triple(r["l2_drift_m"], lambda v: f"{v:.3f}")),
    ("peak floor acceleration 1 / 2 / 3 (m/s2)",
     lambda r, runs, w: triple(r["peak_abs_acc_m_s2"], lambda v: f"{v:.2f}")),
    ("peak stroke (mm)", _stroke),
    ("peak force (kN)", _force),
    ("diverged", _diverged),
    ("energy balance residual", lambda r, runs, w: f"{r['energy_balance_error']:.1e}"),
    ("wall time (s)", lambda r, runs, w: f"{r['wall_s']:.1f}"),
    ("real-time factor", lambda r, runs, w: f"{r['timing']['real_time_factor']:.1f}"),
]

GAIN_MEANING = {"C_c": "sliding-surface slope (1/s), eq. 12",
                "a": "weight of the top-floor error", "b": "weight of the damper-stroke error",
                "w1": "reference weight of x_m3", "w2": "reference weight of x_m4",
                "D": "switching gain (m/s2), eq. 15", "sharpness": "arctan sharpness of sat(S) (s/m)"}

TABLE3_KEYS = ("peak_amd_over_tmd", "peak_amd_over_none", "l2_amd_over_tmd", "l2_amd_over_none")


def report_blocks(metrics: dict) -> list[tuple]:
    """The report as blocks: ("h", level, text), ("p", text), ("ul", items),
    ("table", header, rows), ("dl", [(term, definition)]), ("fig", file name)."""
    from ..cosim.system import STRATEGY_CONFIGURATION as STRATEGIES, strategy_label
    sc = metrics["scenario"]
    controller = sc.get("controller", "mrsmc")

    def label(strategy):
        return strategy_label(strategy, controller)
    runs = metrics["runs"]
    weight = metrics["building_weight_N"]
    b = [("h", 1, f"amd-cosim run: {sc['record']} at {sc['pga_m_s2']:g} m/s2")]
    gm = sc.get("ground_motion_notes", [])
    b.append(("h", 2, "Scenario"))
    b.append(("table", ["item", "value"], [
        ["record", f"{sc['record_source']}"],
        ["record sampling and peak", f"dt {sc['record_dt_s']:g} s, peak {sc['record_pga_m_s2']:.2f} m/s2"],
        ["scaled to", f"{sc['pga_m_s2']:g} m/s2 peak ground acceleration"],
        ["run", f"{sc['duration_s']:g} s at a {sc['step_s']:g} s step ({1 / sc['step_s']:g} Hz)"],
        *[["ground motion", n] for n in gm],
        ["controller (amd)", controller],
        ["estimator", f"{sc['observer']} UKF, sensor noise {sc['noise_rms_m_s2']:g} m/s2 RMS"],
        ["actuator limits", f"force {_limit(sc['force_limit_N'], 1e-3, 'kN')}, "
                            f"stroke {_limit(sc['stroke_limit_m'], 1.0, 'm')}"],
        ["loop timing", sc["one_step_delay"]],
        ["--set", ", ".join(f"{i}.{k}={v}" for i, kv in sc["sets"].items() for k, v in kv.items())
         or "none"],
    ]))
    m = metrics["modal"]
    b.append(("p", "Natural frequencies of the bare frame (initial stiffness): "
              + ", ".join(f"{f:.3f} Hz ({w:.2f} rad/s)" for w, f in zip(m["omega_rad_s"],
                                                                       m["frequency_hz"]))
              + f"; damper (eq. 4): m_a = {m['amd']['m_a'] / 1e3:.2f} t, "
                f"k_a = {m['amd']['k_a'] / 1e3:.1f} kN/m, c_a = {m['amd']['c_a'] / 1e3:.2f} kN s/m."))
    if any(STRATEGIES.get(s) == "amd" for s in runs):
        g = sc["gain_values"]
        name = "MRSMC" if controller == "mrsmc" else controller
        b.append(("h", 2, f"{name} gains ({sc['gains']})"))
        b.append(("table", ["gain", "value", "meaning"],
                  [[k, _gain(v) if isinstance(v, (int, float)) else str(v), GAIN_MEANING.get(k, "")]
                   for k, v in g.items()]))
        if "gains" in metrics and not metrics["gains"]["stable"]:
            b.append(("h", 3, "Why these gains fail"))
            b.append(("p", metrics["gains"]["refusal"]))
    b.append(("h", 2, "Results per strategy"))
    rows = []
    for name, r in runs.items():
        if "failed" in r:
            rows.append([label(name), f"failed after {r['steps']} steps"]
                        + [""] * (len(RUN_COLUMNS) - 1))
            continue
        rows.append([label(name)] + [cell(r, runs, weight) for _, cell in RUN_COLUMNS])
    b.append(("table", ["strategy"] + [h for h, _ in RUN_COLUMNS], rows))
    for key, title in (("table3", f"Table 3: {label('amd')} beside the paper"),
                       ("table3_oracle", f"Table 3 with the true states ({label('amd-oracle')})")):
        t = metrics.get(key)
        if not t:
            continue
        b.append(("h", 2, title))
        head = ["story"]
        for k in ("peak AMD/TMD", "peak AMD/uncontrolled", "L2 AMD/TMD", "L2 AMD/uncontrolled"):
            head += [k, "(paper)"]
        head += ["floor peak acc. AMD/TMD", "floor RMS acc. AMD/TMD"]
        b.append(("table", head, [[str(r["story"])] + [c for k in TABLE3_KEYS
                                                       for c in (pct(r[k]), pct(r["paper"][k]))]
                                  + [pct(r.get("peak_acc_amd_over_tmd")),
                                     pct(r.get("rms_acc_amd_over_tmd"))]
                                  for r in t]))
        if metrics.get(key + "_note"):
            b.append(("p", metrics[key + "_note"]))
    safety = [(n, r) for n, r in runs.items() if "safe_mode" in r]
    if safety:
        b.append(("h", 2, "Faults and safe mode"))
        b.append(("p", "Injected (active strategies only): "
                  + (", ".join(sc.get("faults") or []) or "none") + "."))
        b.append(("table", ["strategy", "faults that acted", "sensor isolated", "estimator alarm at",
                            "safe mode", "at", "reason"],
                  [[label(n), ", ".join(r.get("faults_acted") or []) or "none",
                    "-" if r.get("sensor_isolated_at_s") is None
                    else f"{r['sensor_isolated']} at {r['sensor_isolated_at_s']:.3f} s",
                    "-" if r.get("health_alarm_at_s") is None else f"{r['health_alarm_at_s']:.3f} s",
                    "yes" if r["safe_mode"] else "no",
                    "-" if r["safe_mode_at_s"] is None else f"{r['safe_mode_at_s']:.3f} s",
                    r["safe_mode_reason"] or "-"] for n, r in safety]))
    from .console import cost_table
    header, rows = cost_table(metrics)
    if rows:
        b.append(("h", 2, "Accelerations and cost"))
        b.append(("table", header, [[label(r[0])] + r[1:] for r in rows]))
    b.append(("h", 2, "Definitions"))
    b.append(("dl", list(DEFINITIONS.items())))
    if metrics.get("figures"):
        b.append(("h", 2, "Figures"))
        b.append(("p", "Each figure shows the ground acceleration on top, the whole run on the "
                       "left and the strong motion (from 5 % of the Arias intensity, 10 s at "
                       "most) on the right, shaded on the left."))
        b += [("fig", f) for f in metrics["figures"]]
    return b


def _md_cell(text: str) -> str:
    return str(text).replace("|", "\\|")


def to_markdown(blocks) -> str:
    out = []
    for blk in blocks:
        kind = blk[0]
        if kind == "h":
            out += ["#" * blk[1] + " " + blk[2], ""]
        elif kind == "p":
            out += [blk[1], ""]
        elif kind == "table":
            out.append("| " + " | ".join(_md_cell(h) for h in blk[1]) + " |")
            out.append("|" + " --- |" * len(blk[1]))
            out += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in blk[2]]
            out.append("")
        elif kind == "dl":
            out += [f"- **{t}**: {d}" for t, d in blk[1]] + [""]
        elif kind == "fig":
            out += [f"![{blk[1]}]({blk[1]})", ""]
    return "\n".join(out)


_CSS = """body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;
color:#222;background:#fff}table{border-collapse:collapse;margin:0.6em 0 1.2em}
th,td{border:1px solid #bbb;padding:3px 8px;text-align:left;vertical-align:top}
th{background:#eef}td:not(:first-child){font-variant-numeric:tabular-nums}
img{max-width:100%;border:1px solid #ddd;margin:0.5em 0}dt{font-weight:bold}
dd{margin:0 0 0.4em 1.5em}"""


def to_html(blocks, folder: Path) -> str:
    """Self-contained HTML: figures read from ``folder`` and embedded as data URIs."""
    e = html.escape
    title = next((blk[2] for blk in blocks if blk[0] == "h"), "amd-cosim report")
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           f"<title>{e(title)}</title><style>{_CSS}</style></head><body>"]
    for blk in blocks:
        kind = blk[0]
        if kind == "h":
            out.append(f"<h{blk[1]}>{e(blk[2])}</h{blk[1]}>")
        elif kind == "p":
            out.append(f"<p>{e(blk[1])}</p>")
        elif kind == "table":
            out.append("<table><thead><tr>" + "".join(f"<th>{e(h)}</th>" for h in blk[1])
                       + "</tr></thead><tbody>")
            out += ["<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in row) + "</tr>"
                    for row in blk[2]]
            out.append("</tbody></table>")
        elif kind == "dl":
            out.append("<dl>" + "".join(f"<dt>{e(t)}</dt><dd>{e(d)}</dd>" for t, d in blk[1])
                       + "</dl>")
        elif kind == "fig":
            data = base64.b64encode((Path(folder) / blk[1]).read_bytes()).decode("ascii")
            out.append(f'<figure><img alt="{e(blk[1])}" src="data:image/png;base64,{data}">'
                       f"<figcaption>{e(blk[1])}</figcaption></figure>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def write_reports(metrics: dict, folder: Path) -> tuple[Path, Path]:
    """``report.md`` and ``report.html`` in ``folder`` (where the figures are)."""
    blocks = report_blocks(metrics)
    md = Path(folder) / "report.md"
    md.write_text(to_markdown(blocks))
    page = Path(folder) / "report.html"
    page.write_text(to_html(blocks, folder))
    return md, page
