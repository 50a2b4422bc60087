"""Cascade controller (paper eqs. 12-21): sign conventions, the ideal-case Lyapunov function,
saturation, bad data, and the PID baseline interface."""

import math

import pytest

from pneumatic_cascade.core.config import AxisConfig
from pneumatic_cascade.core.controller import (
    SIGNAL_NAMES,
    CascadeController,
    PidController,
    make_controller,
)
from pneumatic_cascade.core.plant import PneumaticAxis
from pneumatic_cascade.core.trajectory import Sinusoid

CFG = AxisConfig()
U0 = CFG.valve.null_voltage_v


def test_position_below_reference_opens_valve_toward_plus_y():
    c = CascadeController(CFG)
    u = c.update(0.49, 0.0, 4e5, 4e5, 0.0, 0.50, 0.0, 0.0, 0.0)
    assert c.y_err == pytest.approx(-0.01)  # ỹ = y - y_d
    assert c.s < 0 and c.g_d > 0 and c.p_delta_d > 0  # wants force along +y
    assert u > U0
    c.reset()
    assert c.update(0.51, 0.0, 4e5, 4e5, 0.0, 0.50, 0.0, 0.0, 0.0) < U0


def test_equations_16_to_21_by_hand():
    cfg = AxisConfig().replace(
        **{"controller.acceleration_source": "measured", "controller.pressure_demand_limit": False}
    )
    k = cfg.controller
    c = CascadeController(cfg)
    y, v, p1, p2, a = 0.4, 0.3, 4.2e5, 3.9e5, 1.0
    yd, vd, ad, jd = 0.401, 0.31, 0.9, -2.0
    c.update(y, v, p1, p2, a, yd, vd, ad, jd)
    A, lam, kd, m = cfg.cylinder.area_m2, k.lambda_per_s, k.kd_n_s_per_m, k.mass_estimate_kg
    e, de, dde = y - yd, v - vd, a - ad
    s = de + lam * e
    g_d = m * (ad - lam * de) - kd * s
    pdd = (m * (jd - lam * dde) - kd * (dde + lam * de)) / A
    p_err = (p1 - p2) - g_d / A
    v1 = cfg.cylinder.dead_volume_1_m3 + A * y
    v2 = cfg.cylinder.dead_volume_2_m3 + A * (1.0 - y)
    h = -cfg.gas.heat_ratio * A * v * (p1 / v1 + p2 / v2)
    u_hat = pdd - h - k.k_pa_per_s * max(-1.0, min(1.0, p_err / k.boundary_layer_pa)) - A * s
    assert c.s == pytest.approx(s)
    assert c.g_d == pytest.approx(g_d)
    assert c.p_delta_dot_d == pytest.approx(pdd)
    assert c.p_delta_err == pytest.approx(p_err)
    assert c.h_hat == pytest.approx(h)
    assert c.u_hat == pytest.approx(u_hat)
    assert len(c.signals()) == len(SIGNAL_NAMES)


@pytest.mark.parametrize("p2", [1.70e5, 3.0e5, 1.0e5])  # inside the layer, beyond it either side
def test_reaching_rate_acts_only_beyond_the_boundary_layer(p2):
    """(21) with -q·dz(p̃Δ), dz(x) = x - Φ·sat(x/Φ): zero inside the layer, q·(|p̃Δ| - Φ) beyond
    it, with the sign of p̃Δ (docs/MODEL.md §5.1)."""
    args = (0.4, 0.3, 4.2e5, p2, 1.0, 0.401, 0.31, 0.9, -2.0)
    base = CascadeController(CFG)
    base.update(*args)
    q = 60.0
    c = CascadeController(CFG.replace(**{"controller.reaching_rate_per_s": q}))
    c.update(*args)
    phi, p_err = CFG.controller.boundary_layer_pa, base.p_delta_err
    dz = math.copysign(max(abs(p_err) - phi, 0.0), p_err)
    assert c.p_delta_err == base.p_delta_err
    assert c.u_hat == pytest.approx(base.u_hat - q * dz, rel=1e-12, abs=1e-9)
    if abs(p_err) <= phi:
        assert c.u_hat == base.u_hat
    else:
        assert dz != 0.0 and (c.u_hat - base.u_hat) * p_err < 0.0  # V_pneu falls faster


def test_lyapunov_function_does_not_increase_in_the_ideal_case():
    """No friction, exact mass (M = M̂), true acceleration, 10 kHz: V = V1 + V2 of eq. (27) falls
    monotonically from a perturbed start until it reaches the small residual set of the sampling."""
    cfg = AxisConfig().replace(
        **{
            "friction.enabled": False,
            "plant.mass_kg": 0.3,
            "controller.control_rate_hz": 10000.0,
            "controller.acceleration_source": "measured",
            "controller.pressure_demand_limit": False,
        }
    )
    traj = Sinusoid(0.5, 0.45, 2.0)
    plant = PneumaticAxis(cfg)
    plant.reset(y=0.502, v=0.9, p1=4.0e5, p2=4.0e5)
    ctrl = CascadeController(cfg)
    dt = 1e-4
    residual = 1.0  # V units are mixed (J + Pa²); 1.0 ~ |p̃Δ| of 1.4 Pa or |ỹ| of 3 µm
    vals = []
    for k in range(10000):
        yd, vd, ad, jd = traj.sample(k * dt)
        u = ctrl.update(plant.y, plant.v, plant.p1, plant.p2, plant.a, yd, vd, ad, jd)
        vals.append(ctrl.lyapunov(0.3))
        plant.step(u, dt)
    assert vals[0] > 1e10 and vals[-1] < residual
    for before, after in zip(vals, vals[1:]):
        if before > residual:
            assert after <= before * (1 + 1e-9)


def test_unreachable_demand_saturates_and_says_so():
    cfg = AxisConfig().replace(**{"controller.pressure_demand_limit": False})
    c = CascadeController(cfg)
    u = c.update(0.5, 0.0, 4e5, 4e5, 0.0, 0.5, 2.0, 0.0, 0.0)  # 2 m/s behind: dpΔd/dt ≈ 4e8 Pa/s
    assert abs(c.opening) > 1.0
    assert c.saturated and u == pytest.approx(CFG.valve.voltage_max_v)
    assert c.signals()[SIGNAL_NAMES.index("saturated")] == 1.0


def test_pressure_demand_clamped_to_supply_range():
    c = CascadeController(CFG)
    c.update(0.2, 0.0, 4e5, 4e5, 0.0, 0.9, 0.0, 0.0, 0.0)
    lim = CFG.gas.supply_pressure_pa - CFG.gas.atmosphere_pressure_pa
    assert c.p_delta_d == pytest.approx(lim) and c.p_delta_dot_d == 0.0


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize("kind", ["cascade", "pid"])
def test_non_finite_input_gives_safe_voltage(bad, kind):
    c = make_controller(CFG, kind)
    for i in range(8):
        args = [0.5, 0.1, 4e5, 4e5, 0.0, 0.5, 0.1, 0.0, 0.0]
        args[i if i < 4 else i + 1] = bad
        assert c.update(*args) == CFG.controller.safe_voltage_v
        assert c.fault
    c.update(0.5, 0.1, 4e5, 4e5, 0.0, 0.5, 0.1, 0.0, 0.0)
    assert not c.fault


def test_mass_estimate_does_not_follow_the_plant():
    cfg = AxisConfig().replace(**{"plant.mass_kg": 30.0})
    assert CascadeController(cfg).m_hat == pytest.approx(0.3)


def test_pid_signs_and_interface():
    c = PidController(CFG)
    assert c.update(0.49, 0.0, 4e5, 4e5, 0.0, 0.50, 0.0, 0.0, 0.0) > U0
    assert len(c.signals()) == len(SIGNAL_NAMES)
    with pytest.raises(ValueError, match="controller"):
        make_controller(CFG, "lqr")


def test_acceleration_sources():
    for src in ("measured", "model", "reference", "differentiator"):
        cfg = AxisConfig().replace(**{"controller.acceleration_source": src})
        c = CascadeController(cfg)
        c.update(0.5, 0.1, 4.1e5, 4e5, 2.0, 0.5, 0.1, 1.0, 0.0)
        expect = {
            "measured": 2.0,
            "model": cfg.cylinder.area_m2 * 1e4 / 0.3,
            "reference": 1.0,
            "differentiator": 1.0,
        }[src]
        assert c.accel_used == pytest.approx(expect)
        assert math.isfinite(c.voltage)


# ------------------------------------------------------------------ live gain change (GainRamp)
_SAMPLE = (0.49, 0.02, 4.2e5, 3.9e5, 0.0, 0.50, 0.0, 0.0, 0.0)


@pytest.mark.parametrize(
    "cls,key,attr",
    [
        (CascadeController, "controller.kd_n_s_per_m", "kd"),
        (CascadeController, "controller.lambda_per_s", "lam"),
        (PidController, "pid.kp_v_per_m", "kp"),
    ],
)
def test_configure_takes_effect_between_samples_and_ramps(cls, key, attr):
    """configure() only stages: the controller's state is untouched (so a configure that runs
    while update() runs cannot change anything that update reads); the next update takes it at
    its start and the gain moves 1/n of the way per sample, n = gain_ramp_s / T_s."""
    c = cls(CFG)
    c.update(*_SAMPLE)
    old = getattr(c, attr)
    new_cfg = CFG.replace(**{key: 2.0 * old, "controller.gain_ramp_s": 0.01})  # 10 samples
    before = {k: v for k, v in vars(c).items() if k != "_staged"}
    c.configure(new_cfg)
    assert {k: v for k, v in vars(c).items() if k != "_staged"} == before
    seen = []
    for _ in range(12):
        c.update(*_SAMPLE)
        seen.append(getattr(c, attr))
    assert seen[:10] == pytest.approx([old * (1.0 + i / 10.0) for i in range(1, 11)])
    assert seen[9:] == [2.0 * old] * 3 and c.cfg is new_cfg


def test_change_during_a_ramp_continues_from_where_it_is_and_reset_ends_it():
    c = CascadeController(CFG)
    ramp = {"controller.gain_ramp_s": 0.01}
    c.configure(CFG.replace(**{"controller.kd_n_s_per_m": 2500.0, **ramp}))
    for _ in range(5):
        c.update(*_SAMPLE)
    assert c.kd == pytest.approx(2000.0)
    c.configure(CFG.replace(**{"controller.kd_n_s_per_m": 1000.0, **ramp}))
    c.update(*_SAMPLE)
    assert c.kd == pytest.approx(2000.0 - 100.0)  # from 2000, not from 2500
    c.reset()  # the law restarts: no ramp
    assert c.kd == 1000.0 and c.ramp.left == 0


def test_gain_ramp_keeps_the_valve_from_kicking():
    """A live K_D step in the closed loop (3 kg, tuned 1 kHz gains, mid-motion): applied in one
    sample it steps pΔd by ΔK_D·s/A, far beyond Φ, and the switching term drives the valve;
    ramped over controller.gain_ramp_s the pressure error stays within a few Φ."""
    import numpy as np

    from pneumatic_cascade.core.config import default_paths, load_config
    from pneumatic_cascade.core.simulation import simulate

    base = load_config(default_paths(), {"plant.mass_kg": 3.0, "simulation.duration_s": 3.1})
    t_set = 3.0

    def worst_after_set(ramp_s):
        new = base.replace(**{"controller.kd_n_s_per_m": 800.0, "controller.gain_ramp_s": ramp_s})
        set_at = []

        def on_tick(t, _plant, ctrl, _ref):
            if not set_at and t >= t_set - 1e-9:
                set_at.append(t)
                ctrl.configure(new)

        res = simulate(base, on_tick=on_tick)
        t, pe, u = res.array("t_s"), res.array("p_delta_err_pa"), res.array("voltage_v")
        i = int(np.searchsorted(t, t_set))
        return np.abs(pe[i:]).max(), np.abs(np.diff(u[i - 1 :])).max()

    phi = base.controller.boundary_layer_pa
    p_step, du_step = worst_after_set(0.0)
    p_ramp, du_ramp = worst_after_set(base.controller.gain_ramp_s)
    assert p_step > 10.0 * phi  # the kick the ramp is for
    assert p_ramp < 0.5 * phi and du_ramp < 0.25 * du_step, (p_ramp, du_ramp, du_step)
