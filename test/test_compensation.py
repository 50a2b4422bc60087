"""Friction, inertia and loop-delay compensation of the cascade law (ROS-free): the identified
model section, the friction feedforward, the full-state predictor, their offline effect."""

import math

import pytest

from pneumatic_cascade.core.config import AxisConfig, ConfigError, default_paths, load_config
from pneumatic_cascade.core.controller import (
    CascadeController,
    DelayCompensator,
    FrictionFeedforward,
    model_config,
)
from pneumatic_cascade.core.friction import LuGre
from pneumatic_cascade.core.plant import PneumaticAxis
from pneumatic_cascade.core.simulation import simulate

#: The plant's friction of the default axis, as an identified model would give it.
TRUE_FRICTION = {
    "model.coulomb_n": 30.0,
    "model.static_n": 40.0,
    "model.stribeck_velocity_m_s": 0.02,
    "model.viscous_n_s_per_m": 60.0,
    "model.sigma0_n_per_m": 1.0e6,
    "model.sigma1_n_s_per_m": 150.0,
}
ROBUST = str(default_paths()[0].parent / "controller_robust.yaml")


def cfg_with(**over):
    return AxisConfig().replace(**over)


def friction_cfg(kind, **over):
    return cfg_with(**TRUE_FRICTION, **{"model.friction_compensation": kind}, **over)


def test_stribeck_feedforward_is_the_plant_steady_state_beyond_the_band():
    ff = FrictionFeedforward(friction_cfg("stribeck", **{"model.friction_velocity_band_m_s": 1e-3}))
    lugre = LuGre(AxisConfig().friction)
    for v in (-0.5, -0.05, -0.02, -0.003, 0.0011, 0.01, 0.02, 0.3):
        assert ff.force(v, 0.0)[0] == pytest.approx(lugre.steady_state_force(v), rel=1e-12)


def test_stribeck_feedforward_fades_continuously_and_its_rate_is_the_chain_rule():
    cfg = friction_cfg("stribeck", **{"model.friction_velocity_band_m_s": 0.002})
    ff = FrictionFeedforward(cfg)
    band = 0.002
    # continuous at the band edge and through zero
    assert ff.force(band * (1 - 1e-9), 0.0)[0] == pytest.approx(ff.force(band, 0.0)[0], rel=1e-6)
    assert abs(ff.force(1e-7, 0.0)[0]) < 0.01
    # rate: dF/dv * a (numerical derivative), inside and outside the band
    for v in (0.0005, 0.0015, 0.01, -0.03):
        a, h = 2.0, 1e-8
        num = (ff.force(v + h, 0.0)[0] - ff.force(v - h, 0.0)[0]) / (2 * h) * a
        assert ff.force(v, a)[1] == pytest.approx(num, rel=1e-5)


def test_lugre_observer_converges_to_the_steady_state_and_turns_over_in_presliding():
    cfg = friction_cfg("lugre")
    ff = FrictionFeedforward(cfg)
    ff.reset(0.0)
    for _ in range(200):  # 0.2 s at 0.05 m/s
        f, _ = ff.force(0.05, 0.0)
    assert f == pytest.approx(LuGre(AxisConfig().friction).steady_state_force(0.05), rel=1e-3)
    # reversal with a constant deceleration: the force changes sign over a few 10 µm of travel,
    # as the plant's bristles do (F_C/σ0 = 30 µm), not in one step
    dt, a, v, x = 1e-3, -2.0, 0.01, 0.0
    forces = []
    for _ in range(12):
        forces.append(ff.force(v, a)[0])
        x += v * dt
        v += a * dt
    steps = [abs(forces[i + 1] - forces[i]) for i in range(len(forces) - 1)]
    assert forces[0] > 0 > forces[-1]
    assert max(steps) < 40.0  # no jump across 2·F_S


def test_model_config_swaps_in_the_identified_valve_map_only_when_asked():
    cfg = cfg_with(
        **{
            "model.valve_sonic_conductance_m3_per_s_pa": 2.5e-8,
            "model.valve_null_voltage_v": 5.1,
        }
    )
    assert model_config(cfg) is cfg
    ident = cfg.replace(**{"model.valve_map": "identified"})
    mc = model_config(ident)
    assert mc.valve.sonic_conductance_m3_per_s_pa == 2.5e-8 and mc.valve.null_voltage_v == 5.1
    assert CascadeController(ident).valve.u0 == 5.1
    assert CascadeController(cfg).valve.u0 == 5.0


@pytest.mark.parametrize(
    "over, key",
    [
        ({"model.friction_compensation": "stribeck"}, "model.friction_compensation"),
        ({"model.coulomb_n": 30.0, "model.static_n": 20.0}, "model.static_n"),
        ({"model.mass_feedforward": True}, "model.mass_feedforward"),
        (
            {"model.valve_map": "identified", "model.valve_null_voltage_v": 10.0},
            "model.valve_null_voltage_v",
        ),
    ],
)
def test_a_compensation_without_its_identified_values_is_refused_by_name(over, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        cfg_with(**over)


def test_compensation_off_leaves_the_law_unchanged():
    a = CascadeController(AxisConfig())
    b = CascadeController(cfg_with(**TRUE_FRICTION, **{"model.mass_kg": 3.0}))
    args = (0.51, 0.2, 4.1e5, 3.9e5, 0.0, 0.5, 0.25, 1.0, -2.0)
    assert a.update(*args) == b.update(*args)
    assert b.friction_n == 0.0


def test_full_state_prediction_matches_the_plant_over_one_period():
    """Frictionless axis of known mass: the predicted (y, ẏ, p1, p2) one period on under the
    command in force equals the plant's own integration closely."""
    cfg = cfg_with(
        **{
            "friction.enabled": False,
            "model.mass_kg": 1.0,
            "controller.delay_compensation": True,
            "controller.delay_compensation_mode": "full_state",
        }
    )
    plant = PneumaticAxis(cfg)
    plant.reset(y=0.4, v=0.3, p1=4.5e5, p2=3.0e5)
    comp = DelayCompensator(cfg=cfg)
    h, u = 1e-3, 6.5
    v_prev = plant.v
    plant.step(u, h)  # one period to get the acceleration estimate's history
    comp._v, comp._dp, comp._have = v_prev, 4.5e5 - 3.0e5, True
    comp.accel = (plant.v - v_prev) / h + 0.5 * comp.A_m * ((plant.p1 - plant.p2) - 1.5e5)
    y0, v0, p10, p20 = plant.y, plant.v, plant.p1, plant.p2
    pred = comp.predict(u, y0, v0, p10, p20, h)
    plant.step(u, h)
    assert pred[2] == pytest.approx(plant.p1, rel=2e-4)
    assert pred[3] == pytest.approx(plant.p2, rel=2e-4)
    assert pred[0] == pytest.approx(plant.y, abs=2e-7)
    assert pred[1] == pytest.approx(plant.v, abs=2e-4)


def run(paths, mass, **over):
    cfg = load_config(paths, {"plant.mass_kg": mass, **over})
    return simulate(cfg).metrics()


def test_friction_compensation_with_the_true_friction_cuts_the_offline_error():
    base = run(default_paths(), 1.0)["peak_error_m"]
    comp = run(default_paths(), 1.0, **TRUE_FRICTION, **{"model.friction_compensation": "lugre"})[
        "peak_error_m"
    ]
    assert base > 0.8e-3  # the friction-limited tuned law
    assert comp < 0.35 * base


def test_inertia_feedforward_removes_the_mass_mismatch_at_30_kg():
    paths = (*default_paths(), ROBUST)
    over = {**TRUE_FRICTION, "model.friction_compensation": "lugre"}
    without = run(paths, 30.0, **over)["peak_error_m"]
    with_ = run(paths, 30.0, **over, **{"model.mass_kg": 30.0, "model.mass_feedforward": True})
    assert without > 0.8e-3  # (M - M̂)·ÿ_d over λ·K_D
    assert with_["peak_error_m"] < 0.1 * without


@pytest.mark.parametrize("mass", [0.3, 1.0])
def test_full_state_prediction_beats_the_kinematic_one_on_a_one_period_delay(mass):
    paths = (*default_paths(), ROBUST)
    over = {
        **TRUE_FRICTION,
        "model.friction_compensation": "lugre",
        "model.mass_kg": mass,
        "model.mass_feedforward": True,
        "simulation.command_delay_s": 1e-3,
    }
    kin = run(paths, mass, **over, **{"controller.delay_compensation_mode": "kinematic"})
    full = run(paths, mass, **over, **{"controller.delay_compensation_mode": "full_state"})
    assert full["peak_error_m"] < 0.7 * kin["peak_error_m"]
    assert full["peak_error_m"] < 0.2e-3
    assert full["valve_saturated_fraction"] < 0.01
    assert full["voltage_sign_flip_fraction"] < 0.01
    assert math.isfinite(full["rms_error_m"])


def test_up_refuses_a_missing_or_invalid_model_in_one_line(capsys, tmp_path):
    from pneumatic_cascade.cli import main

    assert main(["up", "--model", str(tmp_path / "none.yaml"), "--duration", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"pneumatic-cascade: error: config file '{tmp_path / 'none.yaml'}' not found"]
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    model: {friction_compensation: lugre}\n")
    assert main(["up", "--model", str(bad), "--duration", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "model.friction_compensation" in err[0], err


def test_the_launch_default_model_is_no_compensation():
    cfg = load_config([*default_paths(), default_paths()[0].parent / "model_none.yaml"])
    assert cfg.model == AxisConfig().model


def test_the_analysis_label_names_the_compensation():
    from pneumatic_cascade.analysis.reading import compensation_label

    assert compensation_label(AxisConfig()) == "no compensation"
    cfg = friction_cfg("stribeck", **{"model.mass_kg": 3.0, "model.mass_feedforward": True})
    assert compensation_label(cfg) == "friction stribeck + inertia"


def test_the_default_model_file_holds_only_model_keys():
    from pneumatic_cascade.core.config import read_params_file

    keys = read_params_file(default_paths()[0].parent / "model_none.yaml")
    assert keys and all(k.startswith("model.") for k in keys)


def test_full_state_predicts_to_the_next_latch_instant_after_the_command_arrives():
    """τ = one period for a command computed in time, whole periods more when it is late."""
    from pneumatic_cascade.core.control_loop import ControlLoop

    cfg = load_config((*default_paths(), ROBUST))
    assert cfg.controller.delay_compensation_mode == "full_state"
    MS = 1_000_000
    now = [0]
    loop = ControlLoop(cfg, steady_ns=lambda: now[0])
    t = [k * MS for k in range(40)]
    loop.reference(t, [0.5] * 40, [0.0] * 40, [0.0] * 40, [0.0] * 40)
    taus = []
    for k, age_us in ((1, 300), (2, 1500), (3, 2200)):
        stamp = k * MS
        loop.joint_state(stamp, 1, 0.5, 1, 0.0)
        loop.pressure(1, stamp, 4e5)
        loop.pressure(2, stamp, 4e5)
        now[0] = stamp + age_us * 1000
        loop.compute(now[0])
        taus.append(round(loop.ctrl.prediction_s * 1e3, 6))
    assert taus == [1.0, 2.0, 3.0]
