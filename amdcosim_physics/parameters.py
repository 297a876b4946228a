"""Structural parameters of the 3-story Bouc-Wen shear frame with a mass damper.

All quantities are SI (kg, N/m, N*s/m, m). The defaults are those of the
paper: Table 1 for masses, stiffnesses, damping and yield displacements,
Table 2 ("actual") for the Bouc-Wen shape parameters, mu = 0.05 (Sec. 5).

Conversions from the paper's units (t, 10^4 kN/m, kN*s/m, cm) happen here,
once, in :func:`paper_structure`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np

N_STORIES = 3


class ParameterError(ValueError):
    """A structural or damper parameter is out of its physical range.

    The message always names the parameter (for example ``k_2`` or ``mu``).
    """


class Configuration(str, Enum):
    """How the mass damper on floor 3 is present in the model.

    ``none``   the damper is removed: the bare 3-story frame.
    ``locked`` the damper mass is rigidly fixed to floor 3 (x4 = 0).
    ``tmd``    passive tuned mass damper: U = 0 whatever the input says.
    ``amd``    active mass damper: U from the input acts on the damper mass
               and, reversed, on floor 3.
    """

    NONE = "none"
    LOCKED = "locked"
    TMD = "tmd"
    AMD = "amd"

    @classmethod
    def parse(cls, value: "str | Configuration") -> "Configuration":
        if isinstance(value, Configuration):
            return value
        try:
            return cls(str(value).strip().lower())
        except ValueError:
            choices = ", ".join(c.value for c in cls)
            raise ParameterError(
                f"configuration: {value!r} is not one of {choices}") from None

    @property
    def code(self) -> int:
        """Integer code used inside the vectorised right-hand side."""
        return _CONFIG_CODES[self]

    @property
    def has_damper_dof(self) -> bool:
        """True when x4 is a free degree of freedom (tmd, amd)."""
        return self in (Configuration.TMD, Configuration.AMD)


_CONFIG_CODES = {Configuration.NONE: 0, Configuration.LOCKED: 1,
                 Configuration.TMD: 2, Configuration.AMD: 3}


def _story_array(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(N_STORIES, float(arr))
    if arr.shape != (N_STORIES,):
        raise ParameterError(
            f"{name}: expected one value or {N_STORIES} values (one per story), "
            f"got shape {arr.shape}")
    return arr


@dataclass(frozen=True)
class StructureParameters:
    """The shear frame and its Bouc-Wen story springs (Table 1, Table 2).

    Arrays hold one value per story i = 1..3 (floor i sits above story i).
    The story force of story i is (eq. 6a, written per story)

        F_i = c_i * dy_i/dt + alpha_i k_i y_i + (1 - alpha_i) k_i Dy_i z_i

    with y_i the interstory drift and z_i the dimensionless hysteretic state
    of eq. 6b.
    """

    m: np.ndarray = field(default_factory=lambda: np.full(3, 345.6e3))
    k: np.ndarray = field(default_factory=lambda: np.array([9.315e7, 7.605e7, 6.165e7]))
    c: np.ndarray = field(default_factory=lambda: np.array([545e3, 445e3, 359e3]))
    Dy: np.ndarray = field(default_factory=lambda: np.array([0.019, 0.017, 0.015]))
    n: np.ndarray = field(default_factory=lambda: np.full(3, 5.0))
    alpha: np.ndarray = field(default_factory=lambda: np.full(3, 0.5))
    A: np.ndarray = field(default_factory=lambda: np.full(3, 1.0))
    beta: np.ndarray = field(default_factory=lambda: np.full(3, 0.5))
    gamma: np.ndarray = field(default_factory=lambda: np.full(3, 0.5))

    def __post_init__(self):
        for name in ("m", "k", "c", "Dy", "n", "alpha", "A", "beta", "gamma"):
            object.__setattr__(self, name, _story_array(name, getattr(self, name)))

    def with_values(self, **changes) -> "StructureParameters":
        """A copy with some fields replaced (scalars broadcast to all stories)."""
        return replace(self, **changes)

    def validate(self) -> "StructureParameters":
        """Raise :class:`ParameterError` naming the first bad parameter."""
        def check(name, arr, ok, what):
            for i, v in enumerate(arr):
                if not math.isfinite(v):
                    raise ParameterError(f"{name}_{i + 1} = {float(v)!r} is not a finite number")
                if not ok(v):
                    raise ParameterError(f"{name}_{i + 1} = {float(v)!r}: {what}")
        check("m", self.m, lambda v: v > 0, "floor mass must be positive (kg)")
        check("k", self.k, lambda v: v > 0, "story stiffness must be positive (N/m)")
        check("c", self.c, lambda v: v >= 0, "story damping must not be negative (N*s/m)")
        check("Dy", self.Dy, lambda v: v > 0, "yield displacement must be positive (m)")
        check("n", self.n, lambda v: v >= 1, "Bouc-Wen exponent n must be at least 1")
        check("alpha", self.alpha, lambda v: 0 <= v <= 1,
              "post- to pre-yield stiffness ratio must lie in [0, 1]")
        check("A", self.A, lambda v: v > 0, "Bouc-Wen A must be positive")
        check("beta", self.beta, lambda v: True, "")
        check("gamma", self.gamma, lambda v: True, "")
        for i in range(N_STORIES):
            if self.beta[i] + self.gamma[i] <= 0:
                raise ParameterError(
                    f"beta_{i + 1} + gamma_{i + 1} = {float(self.beta[i] + self.gamma[i])!r}: "
                    "must be positive for a bounded hysteresis loop "
                    "(|z| <= (A/(beta+gamma))^(1/n))")
        return self

    @property
    def initial_stiffness(self) -> np.ndarray:
        """Initial tangent story stiffness k_i (alpha_i + (1 - alpha_i) A_i).

        At z = 0 the hysteretic rate is dz/dy = A/Dy (eq. 6b), so the tangent of
        F_i is alpha k + (1 - alpha) k Dy A / Dy. With A = 1 this is k_i.
        """
        return self.k * (self.alpha + (1.0 - self.alpha) * self.A)

    @property
    def z_bound(self) -> np.ndarray:
        """Ultimate hysteretic state (A/(beta+gamma))^(1/n) per story."""
        return (self.A / (self.beta + self.gamma)) ** (1.0 / self.n)


@dataclass(frozen=True)
class DamperParameters:
    """The mass damper on floor 3: mass, spring and dashpot (eq. 5), and its end-stops.

    The end-stops are a stiff spring ``k_stop`` and dashpot ``c_stop`` that act
    only beyond ``|x_4| > stroke_max`` and only push the damper back (they never
    pull): ``f_stop = -sign(x_4) max(0, k_stop (|x_4| - stroke_max) + c_stop dx_4 sign(x_4))``
    on the damper mass, reversed on floor 3. ``stroke_max = 0`` (the default,
    and always in the estimator's model): no end-stops.
    """

    m_a: float
    k_a: float
    c_a: float
    stroke_max: float = 0.0
    k_stop: float = 5e8
    c_stop: float = 3e6

    def validate(self) -> "DamperParameters":
        for name, v, ok, what in (
            ("m_a", self.m_a, self.m_a > 0, "damper mass must be positive (kg)"),
            ("k_a", self.k_a, self.k_a >= 0, "damper stiffness must not be negative (N/m)"),
            ("c_a", self.c_a, self.c_a >= 0, "damper damping must not be negative (N*s/m)"),
            ("stroke_max", self.stroke_max, self.stroke_max >= 0,
             "end-stop position must not be negative (m; 0: no end-stops)"),
            ("k_stop", self.k_stop, self.k_stop >= 0, "end-stop stiffness must not be negative (N/m)"),
            ("c_stop", self.c_stop, self.c_stop >= 0, "end-stop damping must not be negative (N*s/m)"),
        ):
            if not math.isfinite(v):
                raise ParameterError(f"{name} = {float(v)!r} is not a finite number")
            if not ok:
                raise ParameterError(f"{name} = {float(v)!r}: {what}")
        return self


def check_mass_ratio(mu: float) -> float:
    mu = float(mu)
    if not math.isfinite(mu):
        raise ParameterError(f"mu = {mu!r} is not a finite number")
    if not 0 < mu < 2:
        raise ParameterError(
            f"mu = {mu!r}: the mass ratio m_a/(3 m_s) must lie in (0, 2) "
            "for the optimum formulas of eq. 4 (1 - mu/2 > 0)")
    return mu


def paper_structure() -> StructureParameters:
    """Table 1 and the 'actual' column of Table 2, converted to SI."""
    t, kN = 1e3, 1e3
    return StructureParameters(
        m=np.full(3, 345.6 * t),
        k=np.array([9.315, 7.605, 6.165]) * 1e4 * kN,   # 10^4 kN/m -> N/m
        c=np.array([545.0, 445.0, 359.0]) * kN,          # kN*s/m -> N*s/m
        Dy=np.array([1.9, 1.7, 1.5]) * 1e-2,             # cm -> m
        n=np.full(3, 5.0),
        alpha=np.full(3, 0.5), A=np.full(3, 1.0),
        beta=np.full(3, 0.5), gamma=np.full(3, 0.5),
    )


PAPER_MU = 0.05
