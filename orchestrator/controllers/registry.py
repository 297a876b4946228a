"""The shipped controllers: one entry each (:class:`ControllerSpec`).

:data:`CONTROLLERS` is the one place that knows the shipped controllers:
their core, their FMU (name and source file, from which ``build.FMUS``
takes its entries) and their gain sets (FMU parameter values by name). ``--controller`` takes one of its names or the
path of any ``.fmu``.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

from amdcosim_physics import GAIN_SETS, LQGWeights, MPCWeights


def _mrsmc_gains(g) -> dict:
    return {"C_c": g.C_c, "a": g.a, "b": g.b, "w1": g.w1, "w2": g.w2, "D": g.D,
            "sharpness": g.sharpness, "T_w": g.T_w, "T_f": g.T_f, "q2": g.q2}


def _lqg_gains(w: LQGWeights) -> dict:
    d = asdict(w)
    d.pop("noise_rms")              # the scenario's sensor noise, set with the plant's
    return d


@dataclass(frozen=True)
class ControllerSpec:
    """A shipped controller: core class, FMU name and source, gain sets, what to record."""

    name: str
    core: str                                   # class in amdcosim_physics
    fmu: str                                    # FMU name: build/fmus/<fmu>.fmu
    folder: str                                 # its source: fmus/<folder>/<module>.py
    module: str
    gain_sets: dict[str, dict]
    description: str
    record: tuple[str, ...] = ("U",)            # recorded every step
    final: tuple[str, ...] = ()                 # read once at the end
    noise_parameter: str | None = None          # FMU parameter set to the scenario's noise_rms
    step_parameter: str | None = None           # FMU parameter set to the scenario's step
    oracle: bool = False                        # the amd-oracle strategy applies
    label: str = ""                             # its name in tables and figures
    estimator: bool = True                      # its FMU takes estimator outputs (tested
                                                # against the built FMU's wiring)
    tune: str | None = None                     # "module:function" of its tune (in amd_cosim)
    tune_summary: str = ""                      # what that search does, for --help


#: the controllers that ship; adding one touches this table, its core, its FMU and its tests
CONTROLLERS = {
    "mrsmc": ControllerSpec(
        "mrsmc", "MRSMC", "controller", "controller", "amd_controller",
        {name: _mrsmc_gains(g) for name, g in GAIN_SETS.items()},
        "model-reference sliding-mode control fed by the UKF (the paper's, eqs. 12-17)",
        record=("U", "sliding_surface", "tracking_error", "reference_displacement_3",
                "reference_stroke", "U_unlimited", "safe_mode"),
        final=("saturated_steps", "safe_mode", "safe_mode_at", "safe_mode_reason"), oracle=True,
        label="MRSMC", tune="tuning.mrsmc:cmd_tune_mrsmc",
        tune_summary="gains on training records at stripes, true states"),
    "lqg": ControllerSpec(
        "lqg", "LQGController", "lqg", "lqg", "amd_lqg", {"default": _lqg_gains(LQGWeights())},
        "LQG (H2) acceleration feedback: LQR on the linearised frame, steady-state Kalman filter",
        record=("U", "U_unlimited", "estimated_damper_stroke", "safe_mode"),
        final=("saturated_steps", "refused_measurements", "safe_mode", "safe_mode_at",
               "safe_mode_reason"), noise_parameter="noise_rms", step_parameter="design_step",
        label="LQG", tune="tuning.lqg:cmd_tune_lqg", tune_summary="weights on training records"),
    "mpc": ControllerSpec(
        "mpc", "MPCController", "mpc", "mpc", "amd_mpc", {"default": _lqg_gains(MPCWeights())},
        "constrained MPC: a QP over a horizon with the force and stroke limits as constraints "
        "(DAQP), on the LQG's linearised frame and Kalman filter",
        record=("U", "U_unlimited", "estimated_damper_stroke", "safe_mode", "solve_status",
                "solve_iterations", "stroke_slack"),
        final=("saturated_steps", "refused_measurements", "failed_solves", "safe_mode",
               "safe_mode_at", "safe_mode_reason"), noise_parameter="noise_rms",
        step_parameter="design_step", label="MPC", tune="tuning.mpc:cmd_tune_mpc",
        tune_summary="weights on training records at stripes, its own Kalman filter"),
}
DEFAULT_CONTROLLER = "mrsmc"
