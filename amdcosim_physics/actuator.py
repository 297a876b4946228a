"""The actuator limits every shipped controller applies to its force U.

Two limits, in this order:

* stroke guard: once the (estimated) damper stroke |x_4| exceeds
  ``stroke_limit``, U may not push the damper further out. The damper mass
  feels U - F_d with F_d = k_a x_4 + c_a dx_4 (eq. 5), so U - F_d accelerates
  it outwards when it has the sign of x_4; U is then replaced by F_d (the
  actuator only cancels the damper's own spring and dashpot);
* force clip: |U| <= ``force_limit``.

``math.inf`` disables a limit. The result carries bit flags
:data:`SAT_FORCE` and :data:`SAT_STROKE`.
"""
from __future__ import annotations

import math

#: saturation flag bits
SAT_FORCE = 1
SAT_STROKE = 2


def check_limits(model, force_limit: float, stroke_limit: float) -> None:
    """Refuse a model without a damper or a limit that is not > 0 (inf: unlimited)."""
    from .parameters import ParameterError
    if not model.configuration.has_damper_dof:
        raise ParameterError("configuration: the controller needs a damper (tmd or amd)")
    for name, v in (("force_limit", force_limit), ("stroke_limit", stroke_limit)):
        if not (v > 0):
            raise ParameterError(f"{name} = {v!r}: must be > 0 (inf: unlimited)")


def limit_force(U: float, x4: float, dx4: float, k_a: float, c_a: float,
                force_limit: float, stroke_limit: float) -> tuple[float, int]:
    """(U after the stroke guard and the force clip, saturation flags)."""
    flag = 0
    if math.isfinite(stroke_limit) and abs(x4) > stroke_limit:
        F_d = k_a * x4 + c_a * dx4
        if (U - F_d) * x4 > 0:
            U = F_d
            flag |= SAT_STROKE
    if abs(U) > force_limit:
        U = math.copysign(force_limit, U)
        flag |= SAT_FORCE
    return U, flag
