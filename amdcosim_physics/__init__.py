"""amdcosim_physics: the one physics core of amd-cosim (pure numpy, no FMI import).

The 3-story Bouc-Wen shear frame with a mass damper on floor 3 serves three
roles: the plant FMU simulates it, the estimator propagates sigma points
through it, and the controller integrates its reference model with it.
Each FMU carries a private copy of this package under its own name.
"""
from .parameters import (N_STORIES, PAPER_MU, Configuration, DamperParameters,
                         ParameterError, StructureParameters, check_mass_ratio,
                         paper_structure)
from .modal import (damper_from_design, natural_frequencies, optimum_damper,
                    optimum_damper_ratios, shear_stiffness_matrix)
from .dynamics import (DISPLACEMENT, HAVE_NUMBA, HYSTERETIC, N_PARAM, N_STATE, PARAM,
                       STROKE, STROKE_RATE, VELOCITY, PlantModel, RK4Integrator,
                       endstop_force, energy_rates, hysteretic_state_from_equilibrium, interstory_drift,
                       parameter_vector, rk4_step,
                       state_derivative)
from .simulation import ENERGY_NAMES, N_RESPONSE, RESPONSE, Actuator, PlantSimulator, simulate

from .estimation import (HEALTH_COVARIANCE_REPAIRED, HEALTH_INNOVATION_INCONSISTENT,
                         HEALTH_MEASUREMENT_REFUSED, HEALTH_OK, HEALTH_OUT_OF_BOUNDS,
                         OBSERVERS, PARAMETER_NAMES, BoucWenUKF, ObserverSettings, parse_known)
from .sigma_points import MerweScaledSigmaPoints, SymmetricSigmaPoints
from .identifiability import INVARIANT_NAMES, equivalent_parameters, identifiable_combinations

from .control import (DESIGN_LIMITS, GAIN_SETS, MIN_ZERO_DYNAMICS_DAMPING, MRSMC, SAT_FORCE,
                      SAT_STROKE, GainSet, UnstableGainsError, control_authority,
                      effective_top_mass, gains_for_limits, modes, zero_dynamics_eigenvalues,
                      zero_dynamics_matrix)
from .actuator import limit_force
from .lqg import (LQGController, LQGDesign, LQGWeights, LinearModel, design_lqg, discretise,
                  kanai_tajimi, linear_model)
from .mpc import MPCController, MPCDesign, MPCWeights, design_mpc

from . import faults, health, isolation, mpc, supervisor
from .faults import FaultInjector, parse_fault, parse_faults
from .health import HealthMonitor, HealthSettings
from .isolation import IsolationSettings, SensorIsolation
from .supervisor import (GapBridge, HarmGovernor, HarmSettings, SafetySupervisor,
                         SupervisorSettings)

__all__ = [n for n in dir() if not n.startswith("_")]
