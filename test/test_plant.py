"""The plant: thermodynamic invariants, directions, end stops, and accuracy against scipy Radau."""

import math

import pytest

from pneumatic_cascade.core.config import AxisConfig
from pneumatic_cascade.core.plant import PneumaticAxis
from pneumatic_cascade.core.valve import ValveModel

CFG = AxisConfig()


def _cfg(**kw):
    return AxisConfig().replace(**kw)


def test_sealed_chambers_are_adiabatic():
    """Valve at null, no friction: the piston oscillates on two gas springs and p·V^r stays
    constant."""
    cfg = _cfg(
        **{
            "friction.enabled": False,
            "plant.initial_velocity_m_s": 0.5,
            "plant.initial_pressure_1_pa": 3.0e5,
            "plant.initial_pressure_2_pa": 5.0e5,
        }
    )
    plant = PneumaticAxis(cfg)
    r = cfg.gas.heat_ratio
    v1, v2 = plant.volumes(plant.y)
    inv1, inv2 = plant.p1 * v1**r, plant.p2 * v2**r
    ys = []
    for _ in range(2000):
        plant.step(cfg.valve.null_voltage_v, 1e-3)
        v1, v2 = plant.volumes(plant.y)
        assert plant.p1 * v1**r == pytest.approx(inv1, rel=1e-6)
        assert plant.p2 * v2**r == pytest.approx(inv2, rel=1e-6)
        ys.append(plant.y)
    assert max(ys) - min(ys) > 0.05  # it really moved


def test_positive_voltage_raises_pressure_difference_and_moves_plus_y():
    plant = PneumaticAxis(CFG)
    dp0, y0 = plant.p1 - plant.p2, plant.y
    for _ in range(50):
        plant.step(CFG.valve.null_voltage_v + 2.0, 1e-3)
    assert plant.p1 - plant.p2 > dp0 + 1e4
    assert plant.y > y0
    plant = PneumaticAxis(CFG)
    for _ in range(50):
        plant.step(CFG.valve.null_voltage_v - 2.0, 1e-3)
    assert plant.p1 - plant.p2 < dp0 - 1e4 and plant.y < y0


@pytest.mark.parametrize("voltage", [0.0, 10.0])
def test_plant_stays_inside_the_stroke(voltage):
    """Full opening for 3 s slams the piston into an end stop; it stays there, volumes positive."""
    cfg = _cfg(**{"plant.mass_kg": 30.0})
    plant = PneumaticAxis(cfg)
    lo, hi = 1.0, 0.0
    for _ in range(3000):
        plant.step(voltage, 1e-3)
        lo, hi = min(lo, plant.y), max(hi, plant.y)
        v1, v2 = plant.volumes(plant.y)
        assert v1 > 0 and v2 > 0
        # the bounce off the stop compresses the filling chamber a little above supply, then it
        # vents back
        assert 0.5 * cfg.gas.atmosphere_pressure_pa < plant.p1 < 1.05 * cfg.gas.supply_pressure_pa
    L = cfg.cylinder.stroke_m
    # 1e7 N/m stop hit at ~2 m/s by 30 kg: penetration v*sqrt(M/k) of a few mm, never the dead
    # volume
    assert -5e-3 < lo and hi < L + 5e-3
    assert (plant.y > L - 1e-3) if voltage > 5 else (plant.y < 1e-3)
    assert abs(plant.v) < 1e-3  # at rest on the stop


def test_static_friction_holds_the_piston():
    """A pneumatic force below F_C only deflects the bristles (presliding, micrometres)."""
    cfg = _cfg(
        **{
            "plant.initial_pressure_1_pa": 4.0e5 + 0.5 * 40.0 / 4.19e-4,
            "plant.initial_pressure_2_pa": 4.0e5,
        }
    )
    plant = PneumaticAxis(cfg)
    y0 = plant.y
    for _ in range(250):
        plant.step(cfg.valve.null_voltage_v, 1e-3)
    y_half = plant.y
    for _ in range(250):
        plant.step(cfg.valve.null_voltage_v, 1e-3)
    assert abs(plant.y - y0) < 0.2e-3  # a lightly damped bristle transient, then stuck
    assert abs(plant.y - y_half) < 1e-8  # no creep while stuck
    assert abs(plant.v) < 1e-6
    assert plant.friction.sigma0 * plant.z == pytest.approx(
        20.0, rel=0.02
    )  # bristles carry the load


def test_inlined_flows_match_the_valve_model():
    plant = PneumaticAxis(CFG)
    valve = ValveModel(CFG)
    for o, p1, p2, y in ((0.7, 3e5, 4e5, 0.2), (-0.4, 5e5, 2e5, 0.8), (1.0, 7.2e5, 1.0e5, 0.5)):
        dp1, dp2, _, _ = plant._deriv(p1, p2, y, 0.0, 0.0, o)
        v1, v2 = plant.volumes(y)
        q1, q2 = valve.flows(o, p1, p2)
        assert dp1 == pytest.approx(plant.rRT * q1 / v1, rel=1e-12, abs=1e-9)
        assert dp2 == pytest.approx(-plant.rRT * q2 / v2, rel=1e-12, abs=1e-9)


def _profile(t):
    return 5.0 + 0.6 * math.sin(2 * math.pi * t) + (0.3 if (t % 0.5) < 0.25 else -0.3)


def _radau_reference(cfg, duration, dt=1e-3):
    from scipy.integrate import solve_ivp

    plant = PneumaticAxis(cfg)
    x = list(plant.state())
    ys = []
    for k in range(int(round(duration / dt))):
        u = _profile(k * dt)
        sol = solve_ivp(
            lambda t, s: plant.rhs(t, s, u),
            (0.0, dt),
            x,
            method="Radau",
            rtol=1e-9,
            atol=[1e-3, 1e-3, 1e-12, 1e-10, 1e-14],
        )
        x = sol.y[:, -1]
        ys.append(x[2])
    return ys


def _ours(cfg, duration, dt=1e-3):
    plant = PneumaticAxis(cfg)
    ys = []
    for k in range(int(round(duration / dt))):
        plant.step(_profile(k * dt), dt)
        ys.append(plant.y)
    return ys


@pytest.mark.slow
def test_integrator_matches_radau_over_2s_open_loop():
    """Default integrator (1 ms ZOH, adaptive Strang/RK4 sub-steps) within 0.01 mm of Radau
    rtol 1e-9."""
    cfg = _cfg(**{"plant.mass_kg": 1.0})
    ref = _radau_reference(cfg, 2.0)
    ours = _ours(cfg, 2.0)
    assert max(ref) - min(ref) > 0.1  # the profile really moves the piston
    assert max(abs(a - b) for a, b in zip(ours, ref)) < 1e-5


@pytest.mark.slow
def test_integrator_stable_and_accurate_with_stiff_bristles():
    cfg = _cfg(**{"plant.mass_kg": 0.3, "friction.sigma0_n_per_m": 1.0e7})
    ref = _radau_reference(cfg, 0.6)
    ours = _ours(cfg, 0.6)
    assert all(math.isfinite(y) for y in ours)
    assert max(abs(a - b) for a, b in zip(ours, ref)) < 1e-5


def test_spool_dynamics_lag_the_command():
    cfg = _cfg(**{"valve.spool_dynamics": True, "valve.spool_bandwidth_hz": 100.0})
    plant = PneumaticAxis(cfg)
    plant.step(7.5, 1e-3)
    assert 0.0 < plant.o < 0.5  # a 100 Hz spool has not opened after 1 ms
    for _ in range(30):
        plant.step(7.5, 1e-3)
    assert plant.o == pytest.approx(0.5, abs=0.02)


def test_runtime_mass_and_force_changes_are_validated():
    plant = PneumaticAxis(CFG)
    with pytest.raises(ValueError, match="mass_kg"):
        plant.set_mass(0.0)
    with pytest.raises(ValueError, match="external_force_n"):
        plant.set_external_force(float("nan"))
    plant.set_external_force(200.0)  # pushes along +y past static friction
    y0 = plant.y
    for _ in range(100):
        plant.step(CFG.valve.null_voltage_v, 1e-3)
    assert plant.y > y0


# ---------------------------------------------------------------- causal zero-order hold
def _held_pair():
    cfg = _cfg()
    return PneumaticAxis(cfg), PneumaticAxis(cfg)


def test_a_command_acts_from_the_moment_it_arrives_not_from_the_interval_start():
    from collections import deque

    from pneumatic_cascade.core.plant import hold_interval

    held, ref = _held_pair()
    u0, u1 = 5.0, 7.5
    pend = deque([(400_000, u1, 11)])  # arrives 0.4 ms into [0, 1 ms]
    u, stamp = hold_interval(held.step, u0, 10, 0, 1_000_000, pend)
    assert (u, stamp) == (u1, 11) and not pend
    ref.step(u0, 400_000 * 1e-9)
    ref.step(u1, 600_000 * 1e-9)
    assert (held.y, held.v, held.p1, held.p2) == (ref.y, ref.v, ref.p1, ref.p2)
    # causality, physically: the same step received later has built up less pressure difference
    early, _ = _held_pair()
    hold_interval(early.step, u0, 10, 0, 1_000_000, deque([(0, u1, 11)]))
    base, _ = _held_pair()
    base.step(u0, 1e-3)
    assert base.p1 - base.p2 < held.p1 - held.p2 < early.p1 - early.p2


def test_a_command_received_after_the_interval_waits_and_earlier_ones_act_from_its_start():
    from collections import deque

    from pneumatic_cascade.core.plant import hold_interval

    held, ref = _held_pair()
    pend = deque([(-300_000, 6.0, 1), (250_000, 6.5, 2), (700_000, 4.0, 3), (1_000_000, 9.0, 4)])
    u, stamp = hold_interval(held.step, 5.0, 0, 0, 1_000_000, pend)
    assert (u, stamp) == (4.0, 3)
    assert list(pend) == [(1_000_000, 9.0, 4)]  # received at the interval's end: next one
    ref.step(6.0, 0.25e-3)  # the late-taken one acts from a, not before
    ref.step(6.5, 0.45e-3)
    ref.step(4.0, 0.3e-3)
    assert abs(held.t - 1e-3) < 1e-12
    assert (held.y, held.p1, held.p2) == pytest.approx((ref.y, ref.p1, ref.p2), rel=1e-12)
