"""Valve flow map (ISO 6358) and its inversion: physics invariants and sign conventions."""

import math
import random

import pytest

from pneumatic_cascade.core.config import AxisConfig
from pneumatic_cascade.core.valve import ValveModel

CFG = AxisConfig()
VALVE = ValveModel(CFG)
PS, PATM = CFG.gas.supply_pressure_pa, CFG.gas.atmosphere_pressure_pa


def test_no_flow_at_equal_pressures():
    for p in (PATM, 3e5, PS):
        assert VALVE.edge_flow(p, p) == 0.0
    # chamber 1 at supply, chamber 2 at atmosphere: a full positive opening moves no air
    assert VALVE.flows(1.0, PS, PATM) == (0.0, 0.0)
    assert VALVE.flows(-1.0, PATM, PS) == (0.0, 0.0)


def test_choked_flow_independent_of_downstream_pressure():
    b = CFG.valve.critical_ratio
    q = [VALVE.edge_flow(PS, x * PS) for x in (0.0, 0.05, 0.15, b)]
    assert max(q) == pytest.approx(min(q), rel=1e-12)
    # and equals C rho0 p_u (T0 = T)
    assert q[0] == pytest.approx(CFG.valve.sonic_conductance_m3_per_s_pa * 1.185 * PS, rel=1e-12)
    # subsonic: falls as the downstream pressure rises
    assert VALVE.edge_flow(PS, 0.6 * PS) < q[0]


def test_flow_function_continuous_and_monotone():
    b, beta = CFG.valve.critical_ratio, CFG.valve.laminar_ratio
    for x0 in (b, beta):
        assert VALVE.phi(x0 - 1e-12) == pytest.approx(VALVE.phi(x0 + 1e-12), abs=1e-5)
    xs = [i / 2000 for i in range(2001)]
    vals = [VALVE.phi(x) for x in xs]
    assert all(a >= c for a, c in zip(vals, vals[1:]))
    assert vals[-1] == 0.0


def test_reverse_flow_is_negative_and_antisymmetric():
    assert VALVE.edge_flow(3e5, 5e5) == pytest.approx(-VALVE.edge_flow(5e5, 3e5))
    assert VALVE.edge_flow(3e5, 5e5) < 0


def test_positive_voltage_raises_pressure_difference():
    v1 = v2 = 1e-4
    for p1, p2 in ((2e5, 2e5), (4e5, 3e5), (3e5, 5e5)):
        o_pos = VALVE.opening(CFG.valve.null_voltage_v + 1.0)
        o_neg = VALVE.opening(CFG.valve.null_voltage_v - 1.0)
        assert o_pos > 0 > o_neg
        assert VALVE.u_hat(o_pos, p1, p2, v1, v2) > 0
        assert VALVE.u_hat(o_neg, p1, p2, v1, v2) < 0
        q1, q2 = VALVE.flows(o_pos, p1, p2)
        assert q1 > 0 and q2 > 0  # into chamber 1, out of chamber 2


def test_polarity_flips_the_valve():
    flipped = ValveModel(AxisConfig().replace(**{"valve.polarity": -1}))
    assert flipped.opening(6.0) == pytest.approx(-VALVE.opening(6.0))


def test_opening_voltage_round_trip_with_dead_zone():
    valve = ValveModel(AxisConfig().replace(**{"valve.dead_zone_v": 0.4}))
    assert valve.opening(5.3) == 0.0 and valve.opening(4.7) == 0.0
    for o in (-1.0, -0.5, -0.01, 0.01, 0.3, 1.0):
        volt, sat = valve.voltage(o)
        assert not sat
        assert valve.opening(volt) == pytest.approx(o, abs=1e-12)
    volt, sat = valve.voltage(1.7)
    assert sat and volt == pytest.approx(10.0)


def test_inversion_round_trips_where_not_saturated():
    rng = random.Random(4)
    checked = 0
    for _ in range(2000):
        p1 = rng.uniform(PATM * 1.01, PS * 0.99)
        p2 = rng.uniform(PATM * 1.01, PS * 0.99)
        y = rng.uniform(0.0, 1.0)
        v1 = CFG.cylinder.dead_volume_1_m3 + CFG.cylinder.area_m2 * y
        v2 = CFG.cylinder.dead_volume_2_m3 + CFG.cylinder.area_m2 * (1.0 - y)
        u_hat = rng.uniform(-2e7, 2e7)
        volt, opening, sat = VALVE.invert(u_hat, p1, p2, v1, v2, 1.0)
        if sat:
            assert abs(opening) > 1.0
            continue
        checked += 1
        back = VALVE.u_hat(VALVE.opening(volt), p1, p2, v1, v2)
        assert back == pytest.approx(u_hat, rel=1e-9, abs=1e-6)
    assert checked > 500


def test_inversion_guards_the_singularity():
    # chamber 1 at supply and chamber 2 at atmosphere: G+ = 0, the guard keeps the result finite
    volt, opening, sat = VALVE.invert(1e6, PS, PATM, 1e-4, 1e-4, 1.0)
    assert math.isfinite(volt) and sat and volt == pytest.approx(10.0)
