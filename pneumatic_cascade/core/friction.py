"""LuGre friction (Canudas de Wit, Olsson, Åström, Lischinsky, IEEE TAC 40(3), 1995; docs/MODEL.md
§4).

::

    dz/dt = v - σ0·|v|·z/g(v)
    g(v)  = F_C + (F_S - F_C)·exp(-(v/v_s)²)
    F     = σ0·z + σ1·dz/dt + σ2·v          (opposes motion: F > 0 for v > 0 in steady sliding)

The bristle state is stiff while sliding (rate a = σ0|v|/g(v), 3e4 s⁻¹ at 0.9 m/s with σ0 = 1e6,
3e5 s⁻¹ with σ0 = 1e7), so the plant advances ``z`` with the exact solution for a frozen velocity
(:meth:`LuGre.advance_z`) instead of an explicit Runge-Kutta stage, which that rate would force to
microsecond sub-steps while sliding. Plant only: the controller knows nothing of friction, as in
the paper.
"""

from __future__ import annotations

import math

from .config import FrictionParams


class LuGre:
    """LuGre model with plain-float methods (called per integrator sub-step)."""

    __slots__ = ("sigma0", "sigma1", "sigma2", "fc", "fs_fc", "inv_vs2", "enabled")

    def __init__(self, p: FrictionParams):
        self.sigma0 = p.sigma0_n_per_m
        self.sigma1 = p.sigma1_n_s_per_m
        self.sigma2 = p.sigma2_n_s_per_m
        self.fc = p.coulomb_n
        self.fs_fc = p.static_n - p.coulomb_n
        self.inv_vs2 = 1.0 / (p.stribeck_velocity_m_s * p.stribeck_velocity_m_s)
        self.enabled = p.enabled

    def g(self, v: float) -> float:
        """Stribeck curve g(v) [N]."""
        return self.fc + self.fs_fc * math.exp(-v * v * self.inv_vs2)

    def steady_state_force(self, v: float) -> float:
        """F_ss(v) = g(v)·sgn(v) + σ2·v [N], the force in steady sliding at velocity v."""
        if not self.enabled:
            return 0.0
        if v == 0.0:
            return 0.0
        return math.copysign(self.g(v), v) + self.sigma2 * v

    def steady_state_z(self, v: float) -> float:
        """Bristle deflection in steady sliding, z_ss = sgn(v)·g(v)/σ0 [m]."""
        if v == 0.0 or not self.enabled:
            return 0.0
        return math.copysign(self.g(v), v) / self.sigma0

    def rate(self, v: float) -> float:
        """a(v) = σ0|v|/g(v) [1/s], the bristle relaxation rate."""
        g = self.g(v)
        return self.sigma0 * abs(v) / g if g > 0.0 else 0.0

    def z_dot(self, v: float, z: float) -> float:
        """dz/dt [m/s]."""
        g = self.g(v)
        if g <= 0.0:
            return v
        return v - self.sigma0 * abs(v) * z / g

    def force(self, v: float, z: float) -> float:
        """F = σ0 z + σ1 dz/dt + σ2 v [N]."""
        if not self.enabled:
            return 0.0
        return self.sigma0 * z + self.sigma1 * self.z_dot(v, z) + self.sigma2 * v

    def advance_z(self, z: float, v: float, h: float) -> float:
        """Exact z after ``h`` seconds at frozen velocity ``v``: z·e^{-ah} + v·(1 - e^{-ah})/a."""
        if not self.enabled:
            return 0.0
        g = self.g(v)
        if g <= 0.0:
            return z + v * h
        a = self.sigma0 * abs(v) / g
        ah = a * h
        if ah < 1e-9:
            return z + (v - a * z) * h
        e = math.exp(-ah)
        return z * e + v * (1.0 - e) / a
