"""Closed-loop tracking on the paper's trajectory (offline, 1 kHz control): the promised figures."""

import math

import pytest

from pneumatic_cascade.core.config import config_dir, default_paths, load_config
from pneumatic_cascade.core.simulation import simulate, steady_window

BASE = load_config(default_paths())
W0, W1 = steady_window(BASE)
DURATION = W1 + 0.02


def _run(cfg, mass):
    return simulate(
        cfg.replace(**{"plant.mass_kg": mass, "simulation.duration_s": DURATION})
    ).metrics()


def test_window_is_two_periods_after_2s():
    assert W0 == 2.0 and W1 == pytest.approx(2.0 + 2 * math.pi)


@pytest.mark.parametrize("mass", [1.0, 3.0, 10.0, 30.0])
def test_tuned_default_tracks_within_1p5mm(mass):
    m = _run(BASE, mass)
    assert m["window_covered"]
    assert m["peak_error_m"] <= 1.5e-3, m
    assert m["rms_error_m"] <= 1.0e-3, m
    assert m["valve_saturated_fraction"] < 0.02
    assert m["voltage_sign_flip_fraction"] == 0.0  # no bang-bang chatter of the valve


def test_tuned_default_light_payload_within_3mm():
    m = _run(BASE, 0.3)
    assert m["peak_error_m"] <= 3.0e-3, m


def test_light_payload_preset_removes_the_chatter_at_0p3kg():
    cfg = load_config([*default_paths(), config_dir() / "controller_light_payload.yaml"])
    m = _run(cfg, 0.3)
    assert m["peak_error_m"] <= 1.5e-3 and m["voltage_sign_flip_fraction"] == 0.0, m


def test_paper_gains_at_10khz_reproduce_the_paper():
    cfg = load_config(
        [*default_paths(), config_dir() / "controller_paper.yaml"],
        {"controller.control_rate_hz": 10000.0},
    )
    m = _run(cfg, 1.0)
    assert m["peak_error_m"] <= 1.5e-3, m


def test_error_is_the_unmodelled_friction_bound():
    """docs/MODEL.md §2.7: |ỹ| ≈ D/(λ K_D); without friction the error nearly vanishes."""
    m_fric = _run(BASE, 3.0)
    m_free = _run(BASE.replace(**{"friction.enabled": False}), 3.0)
    assert m_free["peak_error_m"] < 0.25 * m_fric["peak_error_m"]
    bound = (30.0 + 60.0 * 0.9 + 2.7 * 1.8) / (
        BASE.controller.lambda_per_s * BASE.controller.kd_n_s_per_m
    )
    assert m_fric["peak_error_m"] <= 1.25 * bound


def test_cascade_beats_the_tuned_pid_baseline():
    """The PID gains were grid-searched (config/controller.yaml); it is a fair, not a straw-man,
    baseline."""
    cfg = BASE.replace(**{"simulation.controller": "pid"})
    pid, cascade = _run(cfg, 10.0), _run(BASE, 10.0)
    assert pid["peak_error_m"] > 1.5 * cascade["peak_error_m"]
    assert pid["peak_error_m"] < 5e-3  # ... and the baseline itself works


def test_start_on_reference():
    cfg = BASE.replace(**{"simulation.start_on_reference": True, "trajectory.soft_start_s": 0.0})
    m = _run(cfg, 3.0)
    assert m["peak_error_m"] <= 1.5e-3


@pytest.mark.parametrize("mass,delay", [(0.3, 1.0e-3), (1.0, 1.5e-3)])
def test_delay_compensation_keeps_the_ros_preset_stable_with_a_late_valve(mass, delay):
    """The ROS preset (controller_robust.yaml) with 1-1.5 ms of sensor-to-valve delay: without the
    compensation its mechanical loop oscillates (tens of mm); with it (the preset's default) the
    error stays at the zero-delay figure; the recorded y_err stays the error at the sample."""
    from pneumatic_cascade.core.config import ros_default_paths

    ros = load_config(ros_default_paths())
    assert ros.controller.delay_compensation
    zero = _run(ros, mass)["peak_error_m"]
    late = ros.replace(**{"simulation.command_delay_s": delay})
    off = _run(late.replace(**{"controller.delay_compensation": False}), mass)["peak_error_m"]
    res = simulate(late.replace(**{"plant.mass_kg": mass, "simulation.duration_s": DURATION}))
    on = res.metrics()["peak_error_m"]
    assert off > 2 * zero, off
    assert on <= 1.25 * zero, (on, zero)
    e = res.array("y_m") - res.array("yd_m")
    assert abs(e - res.array("y_err_m")).max() < 1e-12
    assert abs(res.array("prediction_s")[100:] - delay).max() == 0.0
