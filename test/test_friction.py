"""LuGre friction: steady-state curve, exact bristle update, presliding."""

import math

import pytest

from pneumatic_cascade.core.config import AxisConfig, FrictionParams
from pneumatic_cascade.core.friction import LuGre

P = FrictionParams()
F = LuGre(P)


@pytest.mark.parametrize("v", [-1.0, -0.05, -0.02, -0.003, 0.001, 0.01, 0.02, 0.1, 0.9])
def test_steady_state_curve(v):
    """After the bristles settle at constant v, F = g(v) sgn(v) + σ2 v (Canudas de Wit 1995)."""
    z = 0.0
    for _ in range(2000):
        z = F.advance_z(z, v, 1e-3)
    g = P.coulomb_n + (P.static_n - P.coulomb_n) * math.exp(-((v / P.stribeck_velocity_m_s) ** 2))
    assert F.force(v, z) == pytest.approx(math.copysign(g, v) + P.sigma2_n_s_per_m * v, rel=1e-9)
    assert F.steady_state_force(v) == pytest.approx(F.force(v, z), rel=1e-9)


def test_stribeck_effect_static_above_coulomb():
    assert F.steady_state_force(1e-6) == pytest.approx(P.static_n, rel=1e-3)
    assert F.steady_state_force(0.2) == pytest.approx(
        P.coulomb_n + 0.2 * P.sigma2_n_s_per_m, rel=1e-6
    )


def test_exact_bristle_update_matches_fine_integration():
    for v in (0.9, -0.3, 1e-4):
        z0, h = 1e-6, 1e-3
        z = z0
        n = 200000
        for _ in range(n):  # explicit Euler at a step far inside its stability limit
            z += F.z_dot(v, z) * h / n
        assert F.advance_z(z0, v, h) == pytest.approx(z, rel=1e-4, abs=1e-12)


def test_exact_update_stable_with_stiff_bristles():
    stiff = LuGre(AxisConfig().replace(**{"friction.sigma0_n_per_m": 1e7}).friction)
    z = 0.0
    for _ in range(100):
        z = stiff.advance_z(z, 1.0, 1e-3)  # a·h = 3e5 s^-1 * 1 ms: explicit RK4 would explode
    assert z == pytest.approx(stiff.steady_state_z(1.0), rel=1e-12)


def test_disabled_friction_is_zero():
    off = LuGre(AxisConfig().replace(**{"friction.enabled": False}).friction)
    assert off.force(0.5, 1e-4) == 0.0 and off.steady_state_force(0.5) == 0.0
