"""Tests of pneumatic_cascade.core.trajectory: analytic derivatives, C3 junctions, soft start,
factory, feasibility. Pure Python, fast (no timing asserts)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pneumatic_cascade.core.trajectory import (
    FilteredStep,
    PointToPoint,
    Sinusoid,
    Trajectory,
    TrajectoryError,
    check_feasible,
    make_trajectory,
    smoothstep7,
)

L = 1.0
H = 1e-5  # central-difference step [s]


def _fd_check(traj: Trajectory, times, h: float = H, rtol: float = 2e-7) -> None:
    """Each derivative equals the central difference of the one below it (error ~h^2 f'''/6)."""
    scale = [max(1.0, v) for v in (1.0, *(traj.bounds()[k] for k in ("v_max", "a_max", "j_max")))]
    for t in times:
        lo, hi, mid = traj.sample(t - h), traj.sample(t + h), traj.sample(t)
        for k in range(3):
            fd = (hi[k] - lo[k]) / (2.0 * h)
            tol = rtol * (scale[k + 1] + scale[k] / h * 1e-9)
            assert fd == pytest.approx(mid[k + 1], abs=tol), (t, k, fd, mid[k + 1])


def _times_avoiding(t0: float, t1: float, junctions, n: int = 300, seed: int = 0):
    rng = np.random.default_rng(seed)
    ts = rng.uniform(t0, t1, n)
    return [float(t) for t in ts if all(abs(t - j) > 10 * H for j in junctions)]


def _left_right(traj: Trajectory, tj: float, eps: float = 1e-7):
    return traj.sample(tj - eps), traj.sample(tj + eps)


def _assert_c3_at(traj: Trajectory, tj: float, eps: float = 1e-7) -> None:
    left, right = _left_right(traj, tj, eps)
    b = traj.bounds()
    # |f_k(t+eps) - f_k(t-eps)| <= 2 eps max|f_{k+1}|; use the next bound (snap ~ j_max/T-ish)
    # generously.
    scales = (b["v_max"], b["a_max"], b["j_max"], 1e3 * max(1.0, b["j_max"]))
    for k in range(4):
        assert abs(left[k] - right[k]) <= 2 * eps * scales[k] + 1e-12, (tj, k, left[k], right[k])


# --------------------------------------------------------------------------------------- smoothstep


def test_smoothstep7_endpoints_and_derivatives():
    assert smoothstep7(0.0) == (0.0, 0.0, 0.0, 0.0)
    assert smoothstep7(1.0) == (1.0, 0.0, 0.0, 0.0)
    assert smoothstep7(-3.0) == (0.0, 0.0, 0.0, 0.0)
    assert smoothstep7(2.0) == (1.0, 0.0, 0.0, 0.0)
    assert smoothstep7(0.5)[0] == pytest.approx(0.5, abs=1e-15)
    for x in np.linspace(0.01, 0.99, 50):
        x = float(x)
        ref = 35 * x**4 - 84 * x**5 + 70 * x**6 - 20 * x**7
        assert smoothstep7(x)[0] == pytest.approx(ref, abs=1e-13)  # ref has cancellation
        h = 1e-6
        lo, hi, mid = smoothstep7(x - h), smoothstep7(x + h), smoothstep7(x)
        for k in range(3):
            assert (hi[k] - lo[k]) / (2 * h) == pytest.approx(mid[k + 1], abs=1e-6)
    # the left limits at x -> 1 and right limits at x -> 0 are the endpoint values (C3)
    for k, v in enumerate(smoothstep7(1.0 - 1e-9)):
        assert v == pytest.approx((1.0, 0.0, 0.0, 0.0)[k], abs=1e-6)
    for v in smoothstep7(1e-9):
        assert v == pytest.approx(0.0, abs=1e-6)


# ----------------------------------------------------------------------------------------- sinusoid


def test_paper_sinusoid_without_soft_start_is_paper_formula():
    traj = Sinusoid.paper(L)
    assert traj.duration_s == math.inf
    for t in np.linspace(0.0, 10.0, 101):
        t = float(t)
        y, v, a, j = traj.sample(t)
        assert y == L / 2 + 0.45 * math.sin(2 * t)
        assert v == 0.9 * math.cos(2 * t)
        assert a == pytest.approx(-1.8 * math.sin(2 * t), abs=1e-15)
        assert j == pytest.approx(-3.6 * math.cos(2 * t), abs=1e-15)
    b = traj.bounds()
    assert b == pytest.approx(
        {"y_min": 0.05, "y_max": 0.95, "v_max": 0.9, "a_max": 1.8, "j_max": 3.6}
    )


@pytest.mark.parametrize("start", [None, 0.5, 0.2, 0.93])
def test_sinusoid_after_soft_start_equals_paper_formula_exactly(start):
    traj = Sinusoid(L / 2, 0.45, 2.0, soft_start_s=2.0, start_position_m=start)
    for t in [2.0, 2.0 + 1e-12, 2.3, 3.7, 10.0, 123.456]:
        y, v, a, j = traj.sample(t)
        assert y == L / 2 + 0.45 * math.sin(2 * t)  # exact, not approx
        assert v == 0.45 * 2.0 * math.cos(2 * t)
        assert a == -0.45 * 4.0 * math.sin(2 * t)
        assert j == -0.45 * 8.0 * math.cos(2 * t)


@pytest.mark.parametrize("start", [None, 0.5, 0.12, 0.9])
@pytest.mark.parametrize("phase", [0.0, 1.1])
def test_soft_start_begins_at_start_position_at_rest(start, phase):
    traj = Sinusoid(L / 2, 0.45, 2.0, phase_rad=phase, soft_start_s=1.5, start_position_m=start)
    y0 = L / 2 if start is None else start
    assert traj.sample(0.0) == (y0, 0.0, 0.0, 0.0)
    # right limit at t -> 0+: y - y0 = O(t^4), v = O(t^3), a = O(t^2), j = O(t)
    y, v, a, j = traj.sample(1e-6)
    assert abs(y - y0) < 1e-15 and abs(v) < 1e-12 and abs(a) < 1e-8 and abs(j) < 1e-3
    # before the start: rests there
    assert traj.sample(-0.5) == (y0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize("start", [None, 0.5, 0.2, 0.95])
@pytest.mark.parametrize("soft", [0.7, 2.0, 5.3])
def test_sinusoid_soft_start_derivatives_match_finite_differences(start, soft):
    traj = Sinusoid(L / 2, 0.45, 2.0, phase_rad=0.3, soft_start_s=soft, start_position_m=start)
    _fd_check(traj, _times_avoiding(0.0, soft + 3.0, [0.0, soft]))


def test_sinusoid_without_soft_start_derivatives_match_finite_differences():
    _fd_check(Sinusoid(0.4, 0.2, 7.0, phase_rad=-0.8), _times_avoiding(0.0, 3.0, [0.0]))


def test_soft_start_envelope_product_rule_matches_explicit_formula():
    """y = s + (c - s) e + a sin(w t) e, written out independently."""
    c, a, w, T, s0 = 0.5, 0.45, 2.0, 1.7, 0.1
    traj = Sinusoid(c, a, w, soft_start_s=T, start_position_m=s0)
    for t in np.linspace(0.05, T - 0.05, 17):
        t = float(t)
        e, e1, e2, e3 = smoothstep7(t / T)
        e1, e2, e3 = e1 / T, e2 / T**2, e3 / T**3
        m, m1, m2, m3 = (
            a * math.sin(w * t),
            a * w * math.cos(w * t),
            -a * w**2 * math.sin(w * t),
            -a * w**3 * math.cos(w * t),
        )
        ref = (
            s0 + (c - s0) * e + m * e,
            (c - s0) * e1 + m1 * e + m * e1,
            (c - s0) * e2 + m2 * e + 2 * m1 * e1 + m * e2,
            (c - s0) * e3 + m3 * e + 3 * m2 * e1 + 3 * m1 * e2 + m * e3,
        )
        assert traj.sample(t) == pytest.approx(ref, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("start", [None, 0.3])
def test_sinusoid_c3_at_end_of_soft_start(start):
    traj = Sinusoid(L / 2, 0.45, 2.0, soft_start_s=1.3, start_position_m=start)
    _assert_c3_at(traj, 1.3)
    _assert_c3_at(traj, 0.0)


def test_sinusoid_bounds_cover_dense_sampling_and_position_hull():
    traj = Sinusoid(L / 2, 0.45, 2.0, soft_start_s=1.0, start_position_m=0.02)
    b = traj.bounds()
    ts = np.linspace(0.0, 1.0 + math.pi, 20001)
    s = np.array([traj.sample(float(t)) for t in ts])
    assert b["y_min"] == pytest.approx(0.02) and b["y_max"] == pytest.approx(0.95)
    assert s[:, 0].min() >= b["y_min"] - 1e-12 and s[:, 0].max() <= b["y_max"] + 1e-12
    for k, key in enumerate(("v_max", "a_max", "j_max"), start=1):
        dense = np.abs(s[:, k]).max()
        assert dense <= b[key] * (1 + 1e-9)
        assert dense == pytest.approx(b[key], rel=1e-4)
    # a short soft start needs more than the steady 0.9 m/s, 1.8 m/s^2
    assert b["v_max"] > 0.9 and b["a_max"] > 1.8
    assert traj.bounds() is not traj.bounds()  # a copy each time


# ----------------------------------------------------------------------------------- point to point


def test_point_to_point_reaches_goal_and_stays():
    traj = PointToPoint(0.1, 0.8, 1.5)
    assert traj.duration_s == 1.5
    assert traj.sample(0.0) == (0.1, 0.0, 0.0, 0.0)
    assert traj.sample(-1.0) == (0.1, 0.0, 0.0, 0.0)
    assert traj.sample(0.75)[0] == pytest.approx(0.45, abs=1e-15)  # symmetric midpoint
    for t in (1.5, 1.6, 10.0, 1e9, math.inf):
        assert traj.sample(t) == (0.8, 0.0, 0.0, 0.0)
    b = traj.bounds()
    assert b["y_min"] == 0.1 and b["y_max"] == 0.8
    assert b["v_max"] == pytest.approx(2.1875 * 0.7 / 1.5)
    # monotone, within [start, goal]
    ys = [traj.sample(float(t))[0] for t in np.linspace(0, 1.5, 301)]
    assert all(b2 >= b1 for b1, b2 in zip(ys, ys[1:]))


def test_point_to_point_analytic_bounds_match_dense_sampling():
    traj = PointToPoint(0.9, [0.2, 0.6], [0.8, 0.5], dwell_s=[0.3, 0.0])
    b = traj.bounds()
    ts = np.linspace(0, traj.duration_s, 40001)
    s = np.array([traj.sample(float(t)) for t in ts])
    assert (b["y_min"], b["y_max"]) == (0.2, 0.9)
    for k, key in enumerate(("v_max", "a_max", "j_max"), start=1):
        assert np.abs(s[:, k]).max() == pytest.approx(b[key], rel=1e-4)
        assert np.abs(s[:, k]).max() <= b[key] * (1 + 1e-12)


def test_point_to_point_waypoints_dwells_and_c3_junctions():
    traj = PointToPoint(0.5, [0.2, 0.9, 0.4], move_time_s=[1.0, 2.0, 0.7], dwell_s=[0.5, 0.0, 0.25])
    # junctions: 1.0 (arrive 0.2), 1.5 (leave), 3.5 (arrive 0.9, no dwell, leave), 4.2 (arrive 0.4)
    assert traj.duration_s == pytest.approx(4.45)
    for tj in (0.0, 1.0, 1.5, 3.5, 4.2, 4.45):
        _assert_c3_at(traj, tj)
    assert traj.sample(1.0)[0] == 0.2 and traj.sample(1.25) == (0.2, 0.0, 0.0, 0.0)
    assert traj.sample(3.5)[0] == pytest.approx(0.9, abs=1e-15)
    assert traj.sample(4.3) == (0.4, 0.0, 0.0, 0.0)
    assert traj.sample(100.0) == (0.4, 0.0, 0.0, 0.0)
    assert traj.goal_m == 0.4
    _fd_check(traj, _times_avoiding(0.0, 5.0, [0.0, 1.0, 1.5, 3.5, 4.2]))


def test_point_to_point_derivatives_match_finite_differences():
    traj = PointToPoint(0.05, 0.95, 0.9)
    _fd_check(traj, _times_avoiding(0.0, 1.2, [0.0, 0.9]))


def test_point_to_point_zero_length_move_is_a_hold():
    traj = PointToPoint(0.3, [0.3, 0.6], 1.0)
    assert traj.sample(0.5) == (0.3, 0.0, 0.0, 0.0)
    assert traj.sample(2.5) == (0.6, 0.0, 0.0, 0.0)


# ------------------------------------------------------------------------------------ filtered step


def test_filtered_step_converges_to_goal_and_is_monotone():
    traj = FilteredStep(0.2, 0.7, time_constant_s=0.1, t_step_s=0.5)
    assert traj.sample(0.0) == (0.2, 0.0, 0.0, 0.0)
    assert traj.sample(0.5) == (0.2, 0.0, 0.0, 0.0)
    assert abs(traj.sample(traj.duration_s)[0] - 0.7) <= 0.5e-6 * 1.0001
    assert traj.sample(1e6) == (0.7, 0.0, 0.0, 0.0)
    assert traj.sample(math.inf) == (0.7, 0.0, 0.0, 0.0)
    y, v, a, j = traj.sample(3.5)  # x = 30: residual e^-30 30^3/6 ~ 4e-10 of the step
    assert y == pytest.approx(0.7, abs=1e-9) and abs(v) < 1e-7 and abs(a) < 1e-6 and abs(j) < 1e-5
    ys = [traj.sample(float(t))[0] for t in np.linspace(0, 3, 3001)]
    assert all(b2 >= b1 for b1, b2 in zip(ys, ys[1:])) and max(ys) <= 0.7  # no overshoot


def test_filtered_step_is_c3_at_the_step_and_matches_finite_differences():
    traj = FilteredStep(0.8, 0.3, time_constant_s=0.05, t_step_s=0.2)
    _assert_c3_at(traj, 0.2)
    # right limit: v ~ x^3, a ~ x^2, j ~ x
    y, v, a, j = traj.sample(0.2 + 1e-9)
    assert abs(y - 0.8) < 1e-15 and abs(v) < 1e-12 and abs(a) < 1e-9 and abs(j) < 1e-3
    _fd_check(traj, _times_avoiding(0.0, 1.5, [0.2]), h=1e-6)


def test_filtered_step_analytic_bounds_match_dense_sampling():
    traj = FilteredStep(0.1, 0.9, time_constant_s=0.2)
    b = traj.bounds()
    ts = np.linspace(0, 3, 60001)
    s = np.array([traj.sample(float(t)) for t in ts])
    assert (b["y_min"], b["y_max"]) == (0.1, 0.9)
    for k, key in enumerate(("v_max", "a_max", "j_max"), start=1):
        assert np.abs(s[:, k]).max() == pytest.approx(b[key], rel=1e-5)


# --------------------------------------------------------------------------------------- sample API


@pytest.mark.parametrize(
    "traj", [Sinusoid.paper(L, 1.0, 0.3), PointToPoint(0.1, 0.4, 1.0), FilteredStep(0.1, 0.4, 0.1)]
)
def test_sample_returns_plain_floats_and_rejects_nan(traj):
    for t in (0.3, np.float64(0.3), 2):
        out = traj.sample(t)
        assert isinstance(out, tuple) and len(out) == 4
        assert all(type(v) is float for v in out)
    assert traj(0.3) == traj.sample(0.3)
    with pytest.raises(TrajectoryError, match="nan"):
        traj.sample(math.nan)


def test_sinusoid_rejects_infinite_time():
    with pytest.raises(TrajectoryError, match="inf"):
        Sinusoid.paper().sample(math.inf)


# ------------------------------------------------------------------------------------------ factory


def test_make_trajectory_builds_each_type():
    s = make_trajectory(
        {
            "type": "sinusoid",
            "center_m": 0.5,
            "amplitude_m": 0.45,
            "omega_rad_s": 2.0,
            "soft_start_s": 2.0,
            "start_m": 0.3,
        }
    )
    assert isinstance(s, Sinusoid) and s.start_position_m == 0.3 and s.soft_start_s == 2.0
    assert s.sample(0.0) == (0.3, 0.0, 0.0, 0.0)
    s2 = make_trajectory(
        {
            "type": "sinusoid",
            "center_m": 0.5,
            "amplitude_m": 0.45,
            "omega_rad_s": 2,
            "start_m": None,
        }
    )
    assert s2.sample(1.0)[0] == 0.5 + 0.45 * math.sin(2.0)
    p = make_trajectory(
        {"type": "point_to_point", "start_m": 0.1, "goal_m": 0.9, "move_time_s": 2.0}
    )
    assert isinstance(p, PointToPoint) and p.sample(5.0)[0] == 0.9
    w = make_trajectory(
        {
            "type": "point_to_point",
            "start_m": 0.1,
            "waypoints_m": [0.9, 0.5],
            "move_time_s": [2.0, 1.0],
            "dwell_s": 0.5,
        }
    )
    assert w.waypoints_m == (0.9, 0.5) and w.duration_s == pytest.approx(4.0)
    f = make_trajectory(
        {
            "type": "filtered_step",
            "start_m": 0.1,
            "goal_m": 0.6,
            "time_constant_s": 0.05,
            "t_step_s": 0.1,
        }
    )
    assert isinstance(f, FilteredStep) and f.sample(0.05) == (0.1, 0.0, 0.0, 0.0)


def test_make_trajectory_non_strict_ignores_other_types_keys():
    params = {
        "type": "filtered_step",
        "start_m": 0.1,
        "goal_m": 0.6,
        "time_constant_s": 0.05,
        "amplitude_m": 0.45,
        "waypoints_m": [0.2],
    }
    with pytest.raises(TrajectoryError, match="amplitude_m"):
        make_trajectory(params)
    assert isinstance(make_trajectory(params, strict=False), FilteredStep)
    with pytest.raises(TrajectoryError, match="goal_mm"):
        make_trajectory({**params, "goal_mm": 3.0}, strict=False)


@pytest.mark.parametrize(
    "params, key, value",
    [
        ({"type": "spline"}, "type", "spline"),
        ({}, "type", "None"),
        (
            {"type": "sinusoid", "center_m": 0.5, "amplitude_m": -0.1, "omega_rad_s": 2.0},
            "amplitude_m",
            "-0.1",
        ),
        (
            {"type": "sinusoid", "center_m": 0.5, "amplitude_m": 0.1, "omega_rad_s": 0.0},
            "omega_rad_s",
            "0.0",
        ),
        (
            {"type": "sinusoid", "center_m": float("nan"), "amplitude_m": 0.1, "omega_rad_s": 1.0},
            "center_m",
            "nan",
        ),
        (
            {
                "type": "sinusoid",
                "center_m": 0.5,
                "amplitude_m": 0.1,
                "omega_rad_s": 1.0,
                "soft_start_s": -1.0,
            },
            "soft_start_s",
            "-1.0",
        ),
        (
            {
                "type": "sinusoid",
                "center_m": 0.5,
                "amplitude_m": 0.1,
                "omega_rad_s": 1.0,
                "phase_rad": float("inf"),
            },
            "phase_rad",
            "inf",
        ),
        (
            {
                "type": "sinusoid",
                "center_m": 0.5,
                "amplitude_m": 0.1,
                "omega_rad_s": 1.0,
                "start_m": "0.2",
            },
            "start_m",
            "'0.2'",
        ),
        (
            {"type": "sinusoid", "center_m": 0.5, "amplitude_m": True, "omega_rad_s": 1.0},
            "amplitude_m",
            "True",
        ),
        ({"type": "sinusoid", "amplitude_m": 0.1, "omega_rad_s": 1.0}, "center_m", "missing"),
        (
            {"type": "point_to_point", "start_m": 0.1, "goal_m": 0.5, "move_time_s": -2.0},
            "move_time_s",
            "-2.0",
        ),
        (
            {
                "type": "point_to_point",
                "start_m": 0.1,
                "goal_m": 0.5,
                "move_time_s": 1.0,
                "dwell_s": -0.1,
            },
            "dwell_s",
            "-0.1",
        ),
        (
            {
                "type": "point_to_point",
                "start_m": 0.1,
                "waypoints_m": [0.2, float("inf")],
                "move_time_s": 1.0,
            },
            "waypoints_m[1]",
            "inf",
        ),
        (
            {"type": "point_to_point", "start_m": 0.1, "waypoints_m": [], "move_time_s": 1.0},
            "waypoints_m",
            "[]",
        ),
        (
            {
                "type": "point_to_point",
                "start_m": 0.1,
                "waypoints_m": [0.2, 0.3],
                "move_time_s": [1.0, 2.0, 3.0],
            },
            "move_time_s",
            "[1.0, 2.0, 3.0]",
        ),
        (
            {
                "type": "point_to_point",
                "start_m": 0.1,
                "goal_m": 0.3,
                "waypoints_m": [0.2],
                "move_time_s": 1.0,
            },
            "goal_m",
            "0.3",
        ),
        ({"type": "point_to_point", "start_m": 0.1, "move_time_s": 1.0}, "waypoints_m", "None"),
        (
            {"type": "filtered_step", "start_m": 0.1, "goal_m": 0.5, "time_constant_s": 0.0},
            "time_constant_s",
            "0.0",
        ),
        (
            {"type": "filtered_step", "start_m": 0.1, "goal_m": 0.5, "time_constant_s": -0.1},
            "time_constant_s",
            "-0.1",
        ),
        (
            {
                "type": "filtered_step",
                "start_m": 0.1,
                "goal_m": 0.5,
                "time_constant_s": 0.1,
                "t_step_s": -1.0,
            },
            "t_step_s",
            "-1.0",
        ),
        (
            {
                "type": "filtered_step",
                "start_m": 0.1,
                "goal_m": 0.5,
                "time_constant_s": 0.1,
                "omega_rad_s": 2.0,
            },
            "omega_rad_s",
            "2.0",
        ),
        (
            {
                "type": "filtered_step",
                "start_m": 0.1,
                "goal_m": 0.5,
                "time_constant_s": 0.1,
                "tau_s": 2.0,
            },
            "tau_s",
            "2.0",
        ),
    ],
)
def test_make_trajectory_bad_parameters_name_key_and_value(params, key, value):
    with pytest.raises(TrajectoryError) as err:
        make_trajectory(params)
    msg = str(err.value)
    assert key in msg and value in msg, msg


def test_constructors_validate_inputs():
    with pytest.raises(TrajectoryError, match=r"omega_rad_s = -2\.0"):
        Sinusoid(0.5, 0.45, -2.0)
    with pytest.raises(TrajectoryError, match="start_position_m = nan"):
        Sinusoid(0.5, 0.45, 2.0, start_position_m=float("nan"))
    with pytest.raises(TrajectoryError, match=r"move_time_s\[1\] = 0\.0"):
        PointToPoint(0.1, [0.2, 0.3], [1.0, 0.0])
    with pytest.raises(TrajectoryError, match="start_m = inf"):
        FilteredStep(math.inf, 0.5, 0.1)
    with pytest.raises(TrajectoryError, match="stroke_m = 0"):
        Sinusoid.paper(0.0)
    assert isinstance(TrajectoryError("x"), ValueError)


# -------------------------------------------------------------------------------------- feasibility


def test_check_feasible_accepts_paper_reference_touching_the_margin():
    b = check_feasible(Sinusoid.paper(L), L, v_max_m_s=1.5, a_max_m_s2=10.0, margin_m=0.05)
    assert b["y_max"] == pytest.approx(0.95)


def test_check_feasible_refuses_leaving_the_stroke():
    traj = Sinusoid(0.5, 0.52, 2.0)
    with pytest.raises(TrajectoryError) as err:
        check_feasible(traj, L, 1.5, 10.0, margin_m=0.01)
    msg = str(err.value)
    assert "leaves the stroke" in msg
    assert "y_max = 1.02 m > L - margin = 0.99 m" in msg
    assert "y_min = -0.02 m < margin = 0.01 m" in msg
    with pytest.raises(TrajectoryError, match=r"y_max = 1\.2 m > L - margin = 1 m"):
        check_feasible(PointToPoint(0.5, 1.2, 3.0), L, 1.5, 10.0)


def test_check_feasible_refuses_too_fast():
    traj = Sinusoid(0.5, 0.45, 5.0)  # 2.25 m/s, 11.25 m/s^2
    with pytest.raises(TrajectoryError) as err:
        check_feasible(traj, L, v_max_m_s=1.5, a_max_m_s2=5.0)
    msg = str(err.value)
    assert "needs 2.25 m/s > axis limit 1.5 m/s" in msg
    assert "needs 11.25 m/s^2 > axis limit 5 m/s^2" in msg
    with pytest.raises(TrajectoryError, match=r"needs .* m/s\^3 > axis limit 1 m/s\^3"):
        check_feasible(PointToPoint(0.1, 0.9, 2.0), L, 10.0, 10.0, j_max_m_s3=1.0)
    # a 1 s soft start of the paper's reference needs more than the steady 0.9 m/s
    with pytest.raises(TrajectoryError, match=r"needs 1\.1\d* m/s > axis limit 1 m/s"):
        check_feasible(Sinusoid.paper(L, soft_start_s=1.0, start_position_m=0.5), L, 1.0, 10.0)
    check_feasible(
        Sinusoid.paper(L, soft_start_s=3.0, start_position_m=0.5), L, 1.0, 2.5, margin_m=0.05
    )
    check_feasible(traj, L, math.inf, math.inf)


@pytest.mark.parametrize(
    "kwargs, key",
    [
        ({"stroke_m": -1.0}, "stroke_m"),
        ({"v_max_m_s": 0.0}, "v_max_m_s"),
        ({"a_max_m_s2": float("nan")}, "a_max_m_s2"),
        ({"margin_m": -0.1}, "margin_m"),
        ({"margin_m": 0.5}, "margin_m"),
    ],
)
def test_check_feasible_validates_limits(kwargs, key):
    args = {"stroke_m": L, "v_max_m_s": 1.0, "a_max_m_s2": 1.0, "margin_m": 0.0, **kwargs}
    with pytest.raises(TrajectoryError, match=key):
        check_feasible(PointToPoint(0.4, 0.6, 2.0), **args)
    with pytest.raises(TrajectoryError, match="traj"):
        check_feasible("not a trajectory", L, 1.0, 1.0)
