"""Identification experiments (pneumatic_cascade/ident/experiments.py, ident/excitation.py,
cli/experiment.py) and the trajectory they add (core/trajectory.py ``velocity_passes``).

The trajectory: C3 (y, ẏ, ÿ, y⃛ continuous across every junction), the cruises at exactly their
speeds, inside the stroke margins, refused when infeasible. The excitation controller: its guards
(stroke band, pressure) and its determinism. Each experiment offline: the bag holds what the
experiment promises (speeds held, presliding reversals, both flow directions inside the band).
The CLI: --list, user mistakes (exit 2, one line), the ``up`` command line. One real ROS run of
the ``valve`` experiment through ``pneumatic-cascade up``.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
import time

import numpy as np
import pytest
from ros_helpers import REPO, new_domain_id, ros_env

from pneumatic_cascade import cli
from pneumatic_cascade.analysis.reading import load_run
from pneumatic_cascade.core.config import config_dir, load_config, ros_default_paths
from pneumatic_cascade.core.controller import SIGNAL_NAMES, make_controller
from pneumatic_cascade.core.simulation import build_trajectory, trajectory_params
from pneumatic_cascade.core.trajectory import (
    TrajectoryError,
    VelocityPasses,
    check_feasible,
    make_trajectory,
)
from pneumatic_cascade.ident import excitation as ex
from pneumatic_cascade.ident.experiments import (
    EXPERIMENTS,
    ExperimentError,
    duration_s,
    experiment_config,
    offline_bag,
    ros_up_argv,
)

STRIBECK = {
    "type": "velocity_passes",
    "start_m": 0.7,
    "pass_center_m": 0.5,
    "pass_length_min_m": 0.6,
    "pass_length_max_m": 0.6,
    "pass_speed_min_m_s": 0.003,
    "pass_speed_max_m_s": 0.3,
    "pass_count": 8,
    "pass_cruise_max_s": 3.0,
    "pass_acceleration_m_s2": 2.0,
    "pass_dwell_s": 0.5,
}


# ------------------------------------------------------------------ trajectory velocity_passes
def _junctions(traj: VelocityPasses):
    return [s[0] for s in traj._seg[1:]]


@pytest.mark.parametrize(
    "params",
    [
        STRIBECK,
        {
            **STRIBECK,
            "start_m": 0.5,
            "pass_length_min_m": 2e-5,
            "pass_length_max_m": 2e-3,
            "pass_speed_min_m_s": 5e-4,
            "pass_speed_max_m_s": 5e-4,
            "pass_count": 6,
            "pass_acceleration_m_s2": 0.05,
        },
    ],
    ids=["stribeck", "presliding"],
)
def test_velocity_passes_are_c3_and_their_derivatives_are_exact(params):
    """Left and right of every junction y, ẏ, ÿ, y⃛ agree; between them each derivative is the
    difference quotient of the one above it (so the analytic values are the true derivatives)."""
    traj = make_trajectory(params)
    assert isinstance(traj, VelocityPasses)
    b = traj.bounds()
    scale = (1.0, b["v_max"], b["a_max"], b["j_max"])
    eps = 1e-9  # a jump would be O(scale); the snap moves the jerk by ~1e-7 scale over 2 eps
    for tj in _junctions(traj):
        left, right = traj.sample(tj - eps), traj.sample(tj + eps)
        for k in range(4):
            assert abs(left[k] - right[k]) <= 1e-6 * scale[k] + 1e-12, (tj, k, left, right)
    h = 1e-5
    for t in np.linspace(0.0, traj.duration_s, 3001)[1:-1]:
        lo, mid, hi = traj.sample(t - h), traj.sample(t), traj.sample(t + h)
        for k in range(3):
            d = (hi[k] - lo[k]) / (2 * h)
            assert abs(d - mid[k + 1]) <= 1e-3 * scale[k + 1] + 1e-9, (t, k, d, mid)
    assert all(type(x) is float for x in traj.sample(1.234))
    assert traj.sample(-1.0) == (0.7 if params is STRIBECK else 0.5, 0.0, 0.0, 0.0)
    assert traj.sample(math.inf)[1:] == (0.0, 0.0, 0.0)
    with pytest.raises(TrajectoryError):
        traj.sample(math.nan)


def test_the_cruises_hold_their_speeds_both_ways_in_log_spaced_order():
    traj = make_trajectory(STRIBECK)
    speeds = np.geomspace(0.003, 0.3, 8)
    cw = traj.cruise_windows
    assert [w[2] for w in cw] == pytest.approx([s * d for s in speeds for d in (1, -1)])
    for t0, t1, v in cw:
        assert t1 - t0 == pytest.approx(3.0 if abs(v) < 0.2 else 0.6 / 0.3 - 2.1875 * 0.3 / 2.0)
        for t in np.linspace(t0, t1, 50)[1:-1]:
            _, vd, ad, jd = traj.sample(t)
            assert vd == pytest.approx(v, rel=1e-12) and ad == 0.0 and jd == 0.0
    # the passes start at the band's low end and return to it; the reference rests there at the end
    assert traj.sample(traj.duration_s + 1.0)[0] == pytest.approx(0.2, abs=1e-12)


def test_velocity_passes_stay_inside_the_stroke_margins_and_the_bounds_are_tight():
    traj = make_trajectory(STRIBECK)
    b = check_feasible(traj, 1.0, 2.0, 50.0, margin_m=0.01)
    t = np.linspace(0.0, traj.duration_s, 200001)
    s = np.array([traj.sample(x) for x in t])
    assert 0.01 <= s[:, 0].min() and s[:, 0].max() <= 0.99
    assert s[:, 0].min() == pytest.approx(b["y_min"], abs=1e-9)
    assert s[:, 0].max() == pytest.approx(b["y_max"], abs=1e-9)
    for k, key in ((1, "v_max"), (2, "a_max"), (3, "j_max")):
        peak = np.abs(s[:, k]).max()
        assert peak <= b[key] * (1 + 1e-9) and peak >= 0.99 * b[key], key
    assert b["v_max"] == pytest.approx(0.3) and b["a_max"] == pytest.approx(2.0)


def test_an_infeasible_or_invalid_velocity_passes_trajectory_is_refused():
    traj = make_trajectory({**STRIBECK, "pass_center_m": 0.75})
    with pytest.raises(TrajectoryError, match=r"leaves the stroke: y_max = 1.05 m"):
        check_feasible(traj, 1.0, 2.0, 50.0, margin_m=0.01)
    with pytest.raises(TrajectoryError, match=r"needs 0.3 m/s > axis limit 0.2 m/s"):
        check_feasible(make_trajectory(STRIBECK), 1.0, 0.2, 50.0)
    bad = (
        ({"pass_speed_min_m_s": 0.5}, "pass_speed_min_m_s = 0.5 must be <= pass_speed_max"),
        ({"pass_length_min_m": 0.7}, "pass_length_min_m = 0.7 must be <= pass_length_max"),
        ({"pass_count": 0}, "pass_count = 0 must be an integer >= 1"),
        ({"pass_acceleration_m_s2": -1.0}, "pass_acceleration_m_s2 = -1.0 must be > 0"),
        ({"pass_cruise_max_s": 0.0}, "pass_cruise_max_s = 0.0 must be > 0"),
    )
    for change, words in bad:
        with pytest.raises(TrajectoryError, match=re.escape(words)):
            make_trajectory({**STRIBECK, **change})
    with pytest.raises(TrajectoryError, match="pass_center_m is missing"):
        make_trajectory({k: v for k, v in STRIBECK.items() if k != "pass_center_m"})


def test_the_config_builds_velocity_passes_with_the_keys_the_trajectory_node_reads():
    """``trajectory_params`` maps the new TrajectoryParams fields; every key it gives is a
    field of the section (the trajectory node describes its trajectory by them)."""
    cfg = load_config(ros_default_paths(), {"trajectory.type": "velocity_passes"})
    params = trajectory_params(cfg, start_position_m=0.45)
    for key in params:
        if key != "type":
            assert hasattr(cfg.trajectory, key), key
    traj = build_trajectory(cfg, start_position_m=0.45)
    assert isinstance(traj, VelocityPasses) and traj.start_m == 0.45
    assert traj.speeds_m_s[0] == cfg.trajectory.pass_speed_min_m_s
    assert traj.speeds_m_s[-1] == pytest.approx(cfg.trajectory.pass_speed_max_m_s)


# ------------------------------------------------------------------ excitation controller
def _exc_cfg(**over):
    return load_config(ros_default_paths(), {"simulation.controller": "excitation", **over})


def _segment(ctrl, kind, direction=None):
    return next(
        s
        for s in ctrl.program
        if s.kind == kind and (direction is None or s.direction == direction)
    )


def _run_to(ctrl, t_s, y=0.5, v=0.0, p1=4e5, p2=4e5, yd=0.5):
    """Feed a constant state until just past ``t_s``; returns the last voltage."""
    n = int(round(t_s * 1000.0)) + 1
    u = None
    for _ in range(n - ctrl.k):
        u = ctrl.update(y, v, p1, p2, 0.0, yd, 0.0, 0.0, 0.0)
    return u


def test_excitation_is_a_controller_kind_with_the_cascade_interface():
    cfg = _exc_cfg()
    ctrl = make_controller(cfg)
    assert isinstance(ctrl, ex.ExcitationController)
    for name in ("y_err", "v_err", "prediction_s", "fault", "saturated", "voltage", "valve"):
        assert hasattr(ctrl, name)
    assert len(ctrl.signals()) == len(SIGNAL_NAMES)
    assert ctrl.voltage == cfg.controller.safe_voltage_v
    assert ctrl.update(0.5, 0, 4e5, 4e5, 0, math.nan, 0, 0, 0) == cfg.controller.safe_voltage_v
    assert ctrl.fault and ctrl.k == 0, "a fault neither commands nor advances the programme"


def test_excitation_voltages_follow_the_programme_and_repeat_after_restart():
    cfg = _exc_cfg()
    a, b = make_controller(cfg), make_controller(cfg)
    rng = np.random.default_rng(3)
    states = [
        (0.5 + 0.02 * rng.standard_normal(), 0.1 * rng.standard_normal(), 4e5, 4e5)
        for _ in range(3000)
    ]
    ua = [a.update(y, v, p1, p2, 0, 0.5, 0, 0, 0) for y, v, p1, p2 in states]
    ub = [b.update(y, v, p1, p2, 0, 0.5, 0, 0, 0) for y, v, p1, p2 in states]
    assert ua == ub
    a.restart()
    assert [a.update(y, v, p1, p2, 0, 0.5, 0, 0, 0) for y, v, p1, p2 in states] == ua
    # a reset (the loop's recovery from a fault) pauses the programme, it does not restart it
    from pneumatic_cascade.core.control_loop import ControlLoop

    loop = ControlLoop(cfg, topic_contract=False)
    ref = (0.5, 0.0, 0.0, 0.0)
    for k in range(500):
        loop.law(k, 0.5, 0.0, 4e5, 4e5, 0.0, ref, ref, 0.0)
    loop.recover()
    loop.law(500, 0.5, 0.0, 4e5, 4e5, 0.0, ref, ref, 0.0)
    assert loop.ctrl.k == 501
    b.reset()
    assert b.k == len(states)
    assert b.update(0.5, 0, 4e5, 4e5, 0, 0.5, 0, 0, 0) == a.update(
        0.5, 0, 4e5, 4e5, 0, 0.5, 0, 0, 0
    )
    # unguarded STEPs: U = U0 + polarity·d·m·U_full at every sample of the step
    u0, uf = cfg.valve.null_voltage_v, cfg.valve.full_opening_v
    for pol in (1, -1):
        c = make_controller(_exc_cfg(**{"valve.polarity": pol}))
        for seg in c.program:
            if seg.kind == ex.STEP and seg.fraction == ex.SMALL_STEPS[3]:
                u = _run_to(c, 0.5 * (seg.t0_s + seg.t1_s))
                assert u == pytest.approx(u0 + pol * seg.direction * seg.fraction * uf)
                assert not (c.stroke_guard or c.pressure_guard)
    assert ex.program_duration_s(cfg) == pytest.approx(c.program[-1].t1_s)
    assert _run_to(c, ex.program_duration_s(cfg) + 0.5) == u0, "null after the programme"


def test_excitation_stroke_guard():
    cfg = _exc_cfg()
    band = ex.BAND_FRACTION * cfg.cylinder.stroke_m
    u0 = cfg.valve.null_voltage_v
    c = make_controller(cfg)
    up_step = _segment(c, ex.STEP, 1.0)
    # a step towards +y beyond the band's top is nulled; one towards the band is not
    assert _run_to(c, up_step.t0_s + 0.1, y=0.5 + band + 0.001) == u0 and c.stroke_guard
    assert _run_to(c, up_step.t0_s + 0.15, y=0.5 - band - 0.001) > u0 and not c.stroke_guard
    # the prediction y + τ ẏ counts: inside the band but running out of it fast
    v = (band + 0.001) / ex.GUARD_HORIZON_S
    assert _run_to(c, up_step.t0_s + 0.2, y=0.5, v=v) == u0 and c.stroke_guard
    # the band stays EDGE_FRACTION off the ends although y_d is near one
    c.restart()
    edge = (1 - ex.EDGE_FRACTION) * cfg.cylinder.stroke_m
    assert _run_to(c, up_step.t0_s + 0.1, y=edge + 0.001, yd=0.95) == u0 and c.stroke_guard
    # DRIVE: the direction points into the band on either side
    c.restart()
    drive = _segment(c, ex.DRIVE)
    assert _run_to(c, drive.t0_s + 0.01, y=0.5 + band + 0.01) < u0
    assert _run_to(c, drive.t0_s + 0.02, y=0.5 - band - 0.01) > u0
    assert c.direction == 1.0 and c.n_stroke_guard > 0


def test_excitation_pressure_guard():
    cfg = _exc_cfg()
    span = cfg.gas.supply_pressure_pa - cfg.gas.atmosphere_pressure_pa
    u0 = cfg.valve.null_voltage_v
    c = make_controller(cfg)
    up_step = _segment(c, ex.STEP, 1.0)
    dp = ex.HOLD_PRESSURE_FRACTION * span + 1.0
    # blocked chambers: a step that raises p1 - p2 beyond the hold limit is nulled ...
    assert _run_to(c, up_step.t0_s + 0.1, p1=4e5 + dp, p2=4e5) == u0 and c.pressure_guard
    # ... one that lowers it is not
    assert _run_to(c, up_step.t0_s + 0.15, p1=4e5, p2=4e5 + dp) > u0 and not c.pressure_guard
    # DRIVE inside the band: the limit reverses the drive
    c.restart()
    drive = _segment(c, ex.DRIVE)
    dp = ex.MOVE_PRESSURE_FRACTION * span + 1.0
    assert _run_to(c, drive.t0_s + 0.01, y=0.45) > u0 and c.direction == 1.0
    n = c.n_pressure_guard
    assert _run_to(c, drive.t0_s + 0.02, y=0.45, p1=4e5 + dp, p2=4e5) < u0
    assert c.direction == -1.0 and c.n_pressure_guard == n + 1, "reversed once, then it lowers"
    # beyond the band at the limit: the valve holds U0 (the force that brings it back)
    band = ex.BAND_FRACTION * cfg.cylinder.stroke_m
    assert _run_to(c, drive.t0_s + 0.03, y=0.5 + band + 0.01, p1=4e5, p2=4e5 + dp) == u0
    assert c.stroke_guard is False and c.pressure_guard and c.n_pressure_guard >= 2


# ------------------------------------------------------------------ experiments offline
def _stream(run, key, col):
    s = run.stream(key)
    return (s.stamp_ns - run.stream("joint_states").stamp_ns[0]) * 1e-9, s.cols[col]


@pytest.fixture(scope="module")
def stribeck_bag(tmp_path_factory):
    t0 = time.perf_counter()
    path = offline_bag("stribeck", tmp_path_factory.mktemp("exp") / "stribeck")
    wall = time.perf_counter() - t0
    print(f"stribeck offline: {wall:.1f} s wall")
    return path


def test_stribeck_bag_holds_every_pass_speed(stribeck_bag):
    """The reference's cruises (ÿ_d = 0, ẏ_d = ±v) are the 16 passes; over each the measured
    velocity stays within 3 % of its speed for at least 300 ms in a row, and the following error
    stays far below the trip."""
    run = load_run(stribeck_bag, progress=False)
    assert run.config.trajectory.type == "velocity_passes"
    tr, vd = _stream(run, "reference", "vd")
    _, ad = _stream(run, "reference", "ad")
    t, v = _stream(run, "joint_states", "v")
    cruise = (ad == 0.0) & (vd != 0.0)
    idx = np.nonzero(cruise)[0]
    runs = [g for g in np.split(idx, np.nonzero(np.diff(idx) > 1)[0] + 1) if len(g) > 100]
    speeds = [vd[g[0]] for g in runs]
    want = [s * d for s in np.geomspace(0.003, 0.3, 8) for d in (1, -1)]
    assert speeds == pytest.approx(want)
    held = []
    for g in runs:
        a, b, vel = tr[g[0]], tr[g[-1]], vd[g[0]]
        m = (t >= a) & (t <= b)
        ok = np.abs(v[m] - vel) <= 0.03 * abs(vel)
        edges = np.diff(np.concatenate(([0], ok.astype(int), [0])))
        longest = (np.nonzero(edges == -1)[0] - np.nonzero(edges == 1)[0]).max() * 1e-3
        held.append(longest)
        assert longest >= 0.3, (vel, longest)
        assert np.mean(v[m][ok]) == pytest.approx(vel, rel=0.01)
    print("stribeck: speeds held for", ", ".join(f"{x:.2f}" for x in held), "s")
    _, e = _stream(run, "controller/state", "y_err_m")
    assert np.abs(e).max() < 0.1 * run.config.controller.max_following_error_m
    from pneumatic_cascade.bag import open_bag

    rec = open_bag(stribeck_bag).metadata_values("pneumatic_cascade.experiment")
    assert rec["name"] == "stribeck" and rec["duration_s"] == pytest.approx(t[-1], abs=0.01)


def test_presliding_bag_reverses_from_presliding_to_sliding(tmp_path):
    """12 reversals of 20 µm ... 2 mm of the reference: at the smallest the force changes by
    newtons while the piston moves micrometres (the bristles: a stiffness above 1e5 N/m); at the
    largest the force swings from one break-away force to the other and the piston slides
    (by less than 2 mm: the robust preset's following error at the break-away force is 0.8 mm)."""
    path = offline_bag("presliding", tmp_path / "presliding")
    run = load_run(path)
    t, yd = _stream(run, "reference", "yd")
    _, vd = _stream(run, "reference", "vd")
    tj, y = _stream(run, "joint_states", "y")
    _, f = _stream(run, "joint_states", "f")
    moving = np.nonzero(vd != 0.0)[0]
    passes = np.split(moving, np.nonzero(np.diff(moving) > 1)[0] + 1)[1:]  # [0]: positioning
    assert len(passes) == 12
    amp = [abs(yd[g[-1] + 1] - yd[g[0] - 1]) for g in passes]
    assert amp[::2] == pytest.approx(np.geomspace(2e-5, 2e-3, 6), rel=1e-6)
    assert amp[1::2] == pytest.approx(amp[::2], rel=1e-6)
    out = []
    for k, g in enumerate(passes):
        end = passes[k + 1][0] if k + 1 < len(passes) else len(t) - 1
        m = (tj >= t[g[0]]) & (tj < t[end])
        out.append((np.ptp(y[m]), np.ptp(f[m])))
    dy, df = out[0]
    assert dy < 5e-6 and df > 0.5 and df / dy > 1e5, out[0]
    dy, df = out[-1]  # the force swings between the two break-away forces, the piston slides
    assert df > 60.0 and dy > 1e-4, out[-1]
    print(
        "presliding: (dy um, dF N) per reversal",
        [(round(float(a) * 1e6, 1), round(float(b), 1)) for a, b in out],
    )


@pytest.fixture(scope="module")
def valve_bag(tmp_path_factory):
    return offline_bag("valve", tmp_path_factory.mktemp("exp") / "valve")


def _flow_signs(run):
    """Per sample k (same stamp on both pressures and the command): t_k [s], dp1/dt and dp2/dt
    [Pa/s] over [t_k, t_k+1] and the voltage computed from sample k."""
    s1, s2, c = (run.stream(k) for k in ("chamber1/pressure", "chamber2/pressure", "valve_command"))
    stamps, i1, i2 = np.intersect1d(s1.stamp_ns, s2.stamp_ns, return_indices=True)
    stamps, j, ic = np.intersect1d(stamps, c.stamp_ns, return_indices=True)
    p1, p2, u = s1.cols["p"][i1][j], s2.cols["p"][i2][j], c.cols["u"][ic]
    t = (stamps - run.stream("joint_states").stamp_ns[0]) * 1e-9
    dt = np.diff(t)
    return t[:-1], np.diff(p1) / dt, np.diff(p2) / dt, u[:-1]


def test_valve_bag_stays_in_the_band_and_has_both_flow_directions(valve_bag):
    run = load_run(valve_bag)
    cfg = run.config
    assert cfg.simulation.controller == "excitation"
    band = ex.BAND_FRACTION * cfg.cylinder.stroke_m
    t, y = _stream(run, "joint_states", "y")
    _, v = _stream(run, "joint_states", "v")
    _, yd = _stream(run, "reference", "yd")
    assert np.abs(y - yd).max() <= band
    u0 = cfg.valve.null_voltage_v
    tt, d1, d2, u = _flow_signs(run)
    drive_t0 = next(s.t0_s for s in ex.valve_program(cfg) if s.kind == ex.DRIVE)
    held = tt < drive_t0
    assert np.ptp(y[t < drive_t0]) < 1e-4, "the small steps leave the piston held"
    fill1 = held & (u > u0) & (d1 > 1e3) & (d2 < -1e3)  # supply -> 1, 2 -> exhaust
    fill2 = held & (u < u0) & (d1 < -1e3) & (d2 > 1e3)  # 1 -> exhaust, supply -> 2
    assert fill1.sum() > 100 and fill2.sum() > 100
    assert v.max() > 0.2 and v.min() < -0.2, "the large steps move it both ways"
    _, o = _stream(run, "controller/state", "opening")
    assert o.max() == pytest.approx(max(ex.LARGE_STEPS)) and o.min() == -max(ex.LARGE_STEPS)


def test_valve_bag_replays_bit_for_bit(valve_bag, capsys):
    assert cli.main(["replay", str(valve_bag), "--check", "--quiet"]) == 0, capsys.readouterr()


def test_valve_steps_inside_the_dead_zone_move_no_air(tmp_path):
    """A plant with a 0.3 V spool overlap: steps of |U - U0| <= 0.25 V leave the pressures
    constant, steps of 0.35 V and more fill and exhaust."""
    path = offline_bag("valve", tmp_path / "dz", overrides=["valve.dead_zone_v=0.3"])
    run = load_run(path)
    cfg = run.config
    tt, d1, _d2, u = _flow_signs(run)
    du = np.abs(u - cfg.valve.null_voltage_v)
    for seg in ex.valve_program(cfg):
        if seg.kind != ex.STEP:
            continue
        m = (tt >= seg.t0_s + 0.002) & (tt < seg.t1_s - 0.002) & (du > 0)
        if not m.any():  # guarded for the whole step
            continue
        flow = np.abs(d1[m]).max()
        if seg.fraction * cfg.valve.full_opening_v < 0.3 - 1e-9:
            assert flow < 1.0, (seg, flow)
        else:
            assert flow > 1e3, (seg, flow)


def test_offline_bag_with_realistic_sensors_records_what_the_controller_saw(tmp_path):
    """config/sensors_realistic.yaml: the bag's position is the sensed one (not the plant's),
    exactly the one the controller computed y_err from, and on the 30.5 µm grid plus noise."""
    path = offline_bag(
        "valve", tmp_path / "real", cfg_paths=[config_dir() / "sensors_realistic.yaml"]
    )
    run = load_run(path)
    assert run.config.simulation.sensor_model
    _, y = _stream(run, "joint_states", "y")
    _, e = _stream(run, "controller/state", "y_err_m")
    _, yd = _stream(run, "reference", "yd")
    assert np.abs((e + yd) - y).max() < 1e-12
    assert np.std(np.diff(y[:400])) > 1e-6, "noise on the held piston"


# ------------------------------------------------------------------ needs, durations, CLI
def test_every_experiment_states_duration_and_needs(capsys):
    assert cli.main(["experiment", "--list"]) == 0
    out = capsys.readouterr().out
    for name, exp in EXPERIMENTS.items():
        assert re.search(rf"^{name} +{re.escape(exp.purpose)}$", out, re.M), out
        cfg, own = experiment_config(name)
        t = duration_s(cfg, start_m=cfg.plant.initial_position_m)
        assert f"duration {t:.0f} s offline" in out
        assert 5.0 < t < 120.0 and duration_s(cfg) >= t
        for key, value in own.items():
            assert cfg.to_flat()[key] == value
    assert "cylinder.stroke_m >= 0.42 m" in out and "plant.mass_kg) 1-10 kg" in out


@pytest.mark.parametrize(
    "args, words",
    [
        (["nosuch"], "unknown experiment 'nosuch'; known: stribeck, presliding, valve"),
        (["stribeck", "--mass", "0.1"], "plant.mass_kg = 0.1 kg outside the tested"),
        (
            [
                "stribeck",
                "--set",
                "cylinder.stroke_m=0.3",
                "--set",
                "plant.initial_position_m=0.15",
                "--set",
                "driver.soft_limit_max_m=0.29",
            ],
            "cylinder.stroke_m = 0.3 m is too short (needs >= 0.42 m",
        ),
        (["valve", "--set", "gas.supply_pressure_pa=3e5"], "gas.supply_pressure_pa = 300000 Pa"),
        (
            ["stribeck", "--set", "trajectory.pass_speed_max_m_s=3"],
            "the 1.12 m/s pass never reaches its speed",
        ),
        (["stribeck", "--set", "trajectory.pass_count=0"], "trajectory.pass_count' = 0"),
        ([], "name an experiment"),
    ],
)
def test_user_mistakes_are_one_line_exit_2(args, words, capsys, monkeypatch, tmp_path):
    from pneumatic_cascade.cli import up

    monkeypatch.setattr(up, "cmd_up", lambda a: pytest.fail("up must not start"))
    for offline in ([], ["--offline"]):
        rc = cli.main(["experiment", *args, *offline, "--bag", str(tmp_path / "b")])
        err = capsys.readouterr().err
        assert rc == 2 and words in err and len(err.strip().splitlines()) == 1, err
        assert "Traceback" not in err
    assert not (tmp_path / "b").exists()


def test_the_ros_run_is_up_with_the_experiment_config(monkeypatch, tmp_path, capsys):
    """``experiment NAME`` calls ``up`` with the ROS default files, the experiment's keys as
    --set, its duration, the bag and the --hardware options; ``up``'s exit code is returned."""
    from pneumatic_cascade.cli import up

    got = {}

    def fake_up(args):
        got["args"] = args
        return up.EXIT_TRIPPED

    monkeypatch.setattr(up, "cmd_up", fake_up)
    rc = cli.main(
        ["experiment", "stribeck", "--bag", str(tmp_path / "b"), "--hardware", "modbus"]
        + ["--no-composed", "--set", "trajectory.pass_count=4", "--mass", "2"]
    )
    assert rc == up.EXIT_TRIPPED
    a = got["args"]
    assert a.config == [str(p) for p in ros_default_paths()]
    sets = dict(s.split("=", 1) for s in a.set)
    assert sets["trajectory.type"] == "'velocity_passes'" and sets["trajectory.pass_count"] == "4"
    assert sets["plant.mass_kg"] == "2.0" and sets["controller.kd_n_s_per_m"] == "300.0"
    cfg, _ = experiment_config("stribeck", overrides=["trajectory.pass_count=4", "plant.mass_kg=2"])
    assert a.duration == pytest.approx(duration_s(cfg), abs=1e-3)
    assert a.bag == str(tmp_path / "b") and a.hardware == "modbus" and a.composed is False
    assert ros_up_argv("stribeck", overrides=["trajectory.pass_count=4", "plant.mass_kg=2"])[
        :8
    ] == [x for p in ros_default_paths() for x in ("--config", str(p))]
    # the argv the user sees is printed
    assert "pneumatic-cascade up --config" in capsys.readouterr().err


def test_cli_offline_writes_the_bag(tmp_path, capsys):
    bag = tmp_path / "valve"
    assert cli.main(["experiment", "valve", "--offline", "--bag", str(bag)]) == 0
    out = capsys.readouterr().out
    assert f"bag: {bag}" in out and "experiment valve (offline): 21000 ticks, 21.0 s" in out
    assert load_run(bag).stream("valve_command") is not None
    assert cli.main(["experiment", "valve", "--offline", "--bag", str(bag)]) == 2
    assert "exists already" in capsys.readouterr().err


def test_experiment_error_is_a_config_error():
    from pneumatic_cascade.cli.errors import user_errors

    assert issubclass(ExperimentError, user_errors())


# ------------------------------------------------------------------ one real ROS run
@pytest.mark.ros
@pytest.mark.slow
def test_valve_experiment_runs_on_the_ros_system(tmp_path):
    """``pneumatic-cascade experiment valve`` through ``up``: exit 0, a closed bag whose commands
    come from the one controller node running the excitation, the piston inside the band, both
    flow directions, and ``replay --check`` reproduces every command."""
    bag = tmp_path / "bag"
    t0 = time.monotonic()
    p = subprocess.run(
        [sys.executable, "-m", "pneumatic_cascade.cli", "experiment", "valve", "--bag", str(bag)]
        + ["--quiet"],
        cwd=str(REPO),
        env=ros_env(new_domain_id()),
        capture_output=True,
        text=True,
        timeout=180,
    )
    wall = time.monotonic() - t0
    out = p.stdout + p.stderr
    assert p.returncode == 0, out
    assert f"bag: {bag.resolve()}" in out
    print(f"valve experiment on ROS: {wall:.1f} s wall")
    run = load_run(bag)
    assert run.has_summary and run.config.simulation.controller == "excitation"
    cfg = run.config
    _, o = _stream(run, "controller/state", "opening")
    assert o.max() == pytest.approx(max(ex.LARGE_STEPS)) and o.min() == -max(ex.LARGE_STEPS)
    t, y = _stream(run, "joint_states", "y")
    assert np.abs(y - 0.5 * cfg.cylinder.stroke_m).max() <= ex.BAND_FRACTION * cfg.cylinder.stroke_m
    _, d1, d2, u = _flow_signs(run)
    u0 = cfg.valve.null_voltage_v
    assert ((u > u0) & (d1 > 1e3) & (d2 < -1e3)).sum() > 100
    assert ((u < u0) & (d1 < -1e3) & (d2 > 1e3)).sum() > 100
    r = subprocess.run(
        [sys.executable, "-m", "pneumatic_cascade.cli", "replay", str(bag), "--check", "--quiet"],
        cwd=str(REPO),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stdout + r.stderr
