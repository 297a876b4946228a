"""PNG figures in the manner of the paper's Figures 3-12 (matplotlib, no display)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from amdcosim_physics import INVARIANT_NAMES, PARAMETER_NAMES, identifiable_combinations


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(plt, fig, path: Path, paths: list) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    paths.append(path)


def _thin(n: int, target: int = 5000) -> slice:
    return slice(None, None, max(1, n // target))


def identification_figures(runs: dict, out: Path) -> list[Path]:
    """Figs. 3-7 (parameter convergence, state estimates) plus the invariants."""
    plt = _plt()
    paths = []
    obs = list(runs)
    any_res = runs[obs[0]]
    t = any_res.time
    s = _thin(len(t))
    true = any_res.extra["true_parameters"]

    def parameter_figure(names, fname, title, scale=1.0, unit=""):
        fig, axes = plt.subplots(len(names), len(obs), figsize=(5.5 * len(obs), 2.0 * len(names)),
                                 sharex=True, squeeze=False)
        for j, o in enumerate(obs):
            res = runs[o]
            for i, p in enumerate(names):
                ax = axes[i][j]
                ax.plot(t[s], res[f"estimator.est_{p}"][s] / scale, lw=1, label="estimate")
                ax.axhline(true[p] / scale, color="k", ls="--", lw=0.8, label="actual")
                ax.set_ylabel(f"{p}{unit}")
                if i == 0:
                    ax.set_title(f"{o} observer")
            axes[-1][j].set_xlabel("time (s)")
        axes[0][0].legend(loc="best", fontsize=8)
        fig.suptitle(title)
        _save(plt, fig, out / fname, paths)

    parameter_figure(["alpha", "A", "beta", "gamma"], "fig3_boucwen_parameters.png",
                     "Fig. 3: Bouc-Wen parameter identification")
    parameter_figure(["k_1", "k_2", "k_3"], "fig4_stiffness.png",
                     "Fig. 4: stiffness identification", scale=1e7, unit=" (1e7 N/m)")

    # invariants: relative error against time, both observers
    fig, axes = plt.subplots(2, 3, figsize=(13, 6), sharex=True)
    n = true["n"]
    inv_true = identifiable_combinations(true, n)
    for o in obs:
        res = runs[o]
        est = {p: res[f"estimator.est_{p}"] for p in PARAMETER_NAMES}
        inv = identifiable_combinations(est, n)
        for ax, k in zip(axes.flat, INVARIANT_NAMES):
            err = np.abs(inv[k] / inv_true[k] - 1) * 100
            ax.semilogy(t[s], np.maximum(err[s], 1e-4), lw=1, label=o)
            ax.set_title(k, fontsize=9)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    axes[0][0].set_ylabel("error (%)")
    axes[1][0].set_ylabel("error (%)")
    axes[0][0].legend(fontsize=8)
    fig.suptitle("Identifiable combinations: relative error")
    _save(plt, fig, out / "fig_invariants.png", paths)

    # Figs. 5-7: states of the first observer against the truth
    o = obs[0]
    res = runs[o]
    for fname, title, names, unit, scale in (
            ("fig5_displacements.png", "Fig. 5: story displacements",
             [f"displacement_{i}" for i in (1, 2, 3)], "m", 1.0),
            ("fig7_hysteretic_states.png", "Fig. 7: dimensionless hysteretic displacement",
             [f"hysteretic_state_{i}" for i in (1, 2, 3)], "", 1.0)):
        fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
        for ax, v in zip(axes, names):
            ax.plot(t[s], res[f"plant.{v}"][s], "k", lw=1, label="actual")
            ax.plot(t[s], res[f"estimator.est_{v}"][s], "r--", lw=0.8, label=f"{o} UKF")
            ax.set_ylabel(f"{v} {unit}".strip())
        axes[0].legend(fontsize=8)
        axes[-1].set_xlabel("time (s)")
        fig.suptitle(title)
        _save(plt, fig, out / fname, paths)
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    x_true = [res[f"plant.displacement_{i}"] for i in (1, 2, 3)]
    x_est = [res[f"estimator.est_displacement_{i}"] for i in (1, 2, 3)]
    for i, ax in enumerate(axes):
        d_true = x_true[i] - (x_true[i - 1] if i else 0)
        d_est = x_est[i] - (x_est[i - 1] if i else 0)
        ax.plot(t[s], d_true[s], "k", lw=1, label="actual")
        ax.plot(t[s], d_est[s], "r--", lw=0.8, label=f"{o} UKF")
        ax.set_ylabel(f"drift {i + 1} (m)")
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("Fig. 6: interstory displacements")
    _save(plt, fig, out / "fig6_interstory_drifts.png", paths)
    return paths


_STYLE = {"none": dict(color="0.55", lw=0.9), "tmd": dict(color="tab:blue", lw=0.9),
          "amd": dict(color="tab:red", lw=0.9), "amd-oracle": dict(color="tab:green", lw=0.8, ls="--")}


def control_figures(results: dict, out: Path) -> list[Path]:
    """Figs. 8-12: story displacements and drifts per strategy, damper strokes,
    actuator force and sliding surface; and the absolute floor accelerations."""
    plt = _plt()
    paths = []

    def save(fig, name):
        _save(plt, fig, out / name, paths)

    for fname, title, names, unit in (
            ("fig8_story_displacements.png", "Fig. 8: story displacements",
             [f"displacement_{i}" for i in (1, 2, 3)], "m"),
            ("fig9_interstory_drifts.png", "Fig. 9: interstory drifts",
             [f"interstory_drift_{i}" for i in (1, 2, 3)], "m"),
            ("fig_floor_accelerations.png", "Absolute floor accelerations",
             [f"abs_acceleration_{i}" for i in (1, 2, 3)], "m/s2")):
        fig, axes = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True)
        for ax, v in zip(axes, names):
            for strategy, res in results.items():
                s = _thin(len(res.time))
                ax.plot(res.time[s], res[f"plant.{v}"][s], label=strategy,
                        **_STYLE.get(strategy, {}))
            ax.set_ylabel(f"{v} ({unit})")
        axes[0].legend(fontsize=8, ncol=4)
        axes[-1].set_xlabel("time (s)")
        fig.suptitle(title)
        save(fig, fname)

    damped = {k: r for k, r in results.items() if k in ("tmd", "amd", "amd-oracle")}
    if damped:
        fig, ax = plt.subplots(figsize=(10, 3.5))
        for strategy, res in damped.items():
            s = _thin(len(res.time))
            ax.plot(res.time[s], res["plant.damper_stroke"][s], label=strategy,
                    **_STYLE.get(strategy, {}))
        ax.set_ylabel("damper stroke x_4 (m)")
        ax.set_xlabel("time (s)")
        ax.legend(fontsize=8)
        ax.set_title("Fig. 10: responses of the AMD and TMD")
        save(fig, "fig10_damper_stroke.png")
    active = {k: r for k, r in results.items() if "controller" in r.data}
    for fname, title, var, unit, scale in (
            ("fig11_actuator_force.png", "Fig. 11: applied active force", "U", "kN", 1e-3),
            ("fig12_sliding_surface.png", "Fig. 12: sliding surface", "sliding_surface", "m/s", 1.0)):
        runs = {k: r for k, r in active.items() if var in r.names["controller"]}
        if not runs:
            continue
        fig, ax = plt.subplots(figsize=(10, 3.5))
        for strategy, res in runs.items():
            s = _thin(len(res.time))
            ax.plot(res.time[s], res[f"controller.{var}"][s] * scale, label=strategy,
                    **_STYLE.get(strategy, {}))
        ax.set_ylabel(f"{var} ({unit})")
        ax.set_xlabel("time (s)")
        ax.legend(fontsize=8)
        ax.set_title(title)
        save(fig, fname)
    return paths
