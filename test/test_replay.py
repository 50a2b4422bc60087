"""``pneumatic-cascade replay``: the recomputed commands of a ``simulate --bag`` run equal the
recorded ones with the recorded gains (also with the stateful differentiator and the measured
acceleration), differ with other gains; a bag laid out as the ROS controller node writes it
(reference extrapolated to the sensor stamp, safe-voltage ticks and the reset after them) replays
exactly too."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from ros_helpers import REPO

from pneumatic_cascade.analysis import load_run
from pneumatic_cascade.analysis.replay import extrapolate, replay, replay_config
from pneumatic_cascade.cli import main
from pneumatic_cascade.core import topics as T


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "pneumatic_cascade.cli", *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=str(REPO),
    )


def _sim_bag(tmp_path_factory, name, *sets, duration="3"):
    d = tmp_path_factory.mktemp(name)
    bag = d / "bag"
    args = ["simulate", "--duration", duration, "--out", str(d / "out"), "--bag", str(bag), "-q"]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 0
    return bag


@pytest.fixture(scope="module")
def sim_bag(tmp_path_factory):
    return _sim_bag(tmp_path_factory, "replay_sim", "plant.mass_kg=3.0")


def test_recorded_gains_replay_with_zero_deviation(sim_bag, tmp_path):
    r = _cli("replay", str(sim_bag), "--check", "--json", str(tmp_path / "r.json"))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "max |dU| = 0 V" in r.stdout and "check: PASS" in r.stdout
    s = json.loads((tmp_path / "r.json").read_text())
    assert s["replayed"] == s["commands"] == 3000 and s["max_abs_du_v"] == 0.0
    assert s["reference_mode"] == "stamp" and s["config_changes"] == {}


def test_a_bag_with_the_sensor_model_holds_what_the_controller_saw(tmp_path_factory, tmp_path):
    """``simulate --bag`` with realistic sensors records the sensed samples (quantised, noisy,
    the estimator's velocity), as the ROS simulator publishes them, not the true state: the
    positions lie on the sensor's grid, differ from the true positions, and the commands
    replay from them exactly."""
    d = tmp_path_factory.mktemp("sensed")
    bag = d / "bag"
    files = ["config/axis.yaml", "config/controller.yaml", "config/trajectory.yaml"]
    args = ["simulate", "--duration", "2", "--out", str(d / "out"), "--bag", str(bag), "-q"]
    for f in (*files, "config/sensors_realistic.yaml"):
        args += ["--config", str(REPO / f)]
    assert main(args) == 0
    run = load_run(bag)
    js = run.stream(T.JOINT_STATES.name)
    y = js.cols["y"]
    q = run.config.simulator.position_quantum_m
    assert np.abs(y / q - np.round(y / q)).max() < 1e-6, "positions on the 16-bit grid"
    true_y = np.genfromtxt(d / "out" / "timeseries.csv", delimiter=",", names=True)["y_m"]
    n = min(len(true_y), len(y))
    assert 1e-6 < np.abs(y[:n] - true_y[:n]).mean() < 1e-4, "sensed, not the true state"
    r = _cli("replay", str(bag), "--check", "--json", str(tmp_path / "r.json"))
    assert r.returncode == 0, r.stdout + r.stderr
    assert json.loads((tmp_path / "r.json").read_text())["max_abs_du_v"] == 0.0


def test_other_gains_give_a_deviation(sim_bag, tmp_path):
    png = tmp_path / "cmp.png"
    r = _cli(
        "replay",
        str(sim_bag),
        "--set",
        "controller.kd_n_s_per_m=800",
        "--check",
        "--plot",
        str(png),
        "--json",
        str(tmp_path / "r.json"),
    )
    assert r.returncode == 1, r.stdout + r.stderr
    assert "check: FAIL" in r.stdout and "controller.kd_n_s_per_m 1500.0 -> 800.0" in r.stdout
    s = json.loads((tmp_path / "r.json").read_text())
    assert s["max_abs_du_v"] > 0.1 and s["fraction_differing"] > 0.5 and s["rms_du_v"] > 0.01
    assert png.stat().st_size > 10_000
    r = _cli(
        "replay", str(sim_bag), "--params-file", str(REPO / "config" / "controller_paper.yaml")
    )
    assert r.returncode == 0 and "max |dU| = 0 V" not in r.stdout
    r = _cli("replay", str(sim_bag), "--set", "controller.nonsense=1")
    assert r.returncode == 2 and "unknown config key" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("source", ["differentiator", "measured"])
def test_stateful_and_measured_acceleration_replay_exactly(tmp_path_factory, source):
    bag = _sim_bag(
        tmp_path_factory, "acc_" + source, f"controller.acceleration_source={source}", duration="2"
    )
    run = load_run(bag)
    cfg, changes, _ = replay_config(run)
    assert cfg.controller.acceleration_source == source and not changes
    res = replay(run, cfg)
    s = res.stats()
    assert s["replayed"] == 2000 and s["max_abs_du_v"] == 0.0, s
    if source == "differentiator":
        # the filter state is order dependent: a replay that skips one tick differs afterwards
        cmd = run.streams[T.VALVE_COMMAND.name]
        js = run.streams[T.JOINT_STATES.name]
        keep = np.ones(len(js), bool)
        keep[700] = False
        for k in ("y", "v", "f"):
            js.cols[k] = js.cols[k][keep]
        js.stamp_ns, js.log_ns = js.stamp_ns[keep], js.log_ns[keep]
        s2 = replay(run, cfg).stats()
        assert s2["skipped_no_sensor_sample"] == 1 and s2["ticks_differing"] > 10
        assert 0.7005 < s2["first_difference_s"] < 0.75  # from the tick after the gap on
        assert len(cmd) == 2000


def _ros_like_bag(path, drop_state=False, drop_samples=(), batch=None, compensate=False):
    """A bag as the 4-node run writes it, built from an offline run: the controller (run here the
    way nodes/cascade_controller.py runs it) uses the newest reference it has, stamped 0.2 ms before
    the sensor sample, sometimes one older, extrapolated to the sensor stamp; ticks 1000..1049 are
    safe-voltage commands (no controller/state), the law resets after them.

    ``batch = (K, N)``: the reference comes as the trajectory node sends it, every K samples one
    message of N points 1 ms apart (point 0 0.2 ms before the sample); the controller takes the
    newest message's last point at or before the sensor stamp (point 0 if none) and extrapolates
    it; at 30 % of the message changes it still has the previous message.

    ``compensate``: the node's loop-delay compensation with a horizon tau of 0.3-2.5 ms (whole ns,
    varying per sample as the measured sample age does), recorded as ``prediction_s``."""
    from pneumatic_cascade.bag import BagWriter
    from pneumatic_cascade.bag.cdr import (
        FluidPressure,
        JointState,
        JointTrajectory,
        JointTrajectoryPoint,
        encode_fluid_pressure,
        encode_joint_state,
        encode_joint_trajectory,
    )
    from pneumatic_cascade.core.config import default_paths, load_config
    from pneumatic_cascade.core.controller import SIGNAL_NAMES, DelayCompensator, make_controller
    from pneumatic_cascade.core.simulation import build_trajectory, simulate

    cfg = load_config(
        default_paths(),
        {
            "simulation.duration_s": 2.0,
            "controller.acceleration_source": "differentiator",
            "controller.delay_compensation": compensate,
        },
    )
    comp = DelayCompensator(max_gap_s=cfg.controller.sensor_timeout_s) if compensate else None
    prev = 0

    res = simulate(cfg)
    traj = build_trajectory(cfg, start_position_m=cfg.plant.initial_position_m)
    ctrl = make_controller(cfg)
    t0 = 1_750_000_000 * 10**9
    rng = np.random.default_rng(7)
    col = res.array
    rows = list(zip(col("t_s"), col("y_m"), col("v_m_s"), col("p1_pa"), col("p2_pa")))
    refs = []
    for t, *_ in rows:
        tr = t - 2e-4
        refs.append((t0 + int(round(t * 1e9)) - 200_000, traj.sample(max(tr, 0.0)), tr))
    msgs = []  # batch mode: (first sample index, [(point time ns, values)])
    if batch is not None:
        K, N = batch
        for k0 in range(0, len(rows), K):
            rs, _, tr = refs[k0]
            msgs.append(
                (
                    k0,
                    [
                        (
                            rs + i * 1_000_000,
                            traj.sample(max(tr + i * 1e-3, 0.0)),
                            int(round(max(tr, 0) * 1e9)) + i * 1_000_000,
                        )
                        for i in range(N)
                    ],
                )
            )

    def batch_ref(m, stamp):
        pts = msgs[m][1]
        i = 0
        while i + 1 < len(pts) and pts[i + 1][0] <= stamp:
            i += 1
        return extrapolate(*pts[i][1], (stamp - pts[i][0]) * 1e-9)

    faulted = True
    with BagWriter(path, bag_dir=True, overwrite=True) as w:
        for tpc in (
            T.JOINT_STATES,
            T.CHAMBER1_PRESSURE,
            T.CHAMBER2_PRESSURE,
            T.REFERENCE,
            T.VALVE_COMMAND,
            T.CONTROLLER_STATE,
        ):
            w.add_topic("/" + tpc.name, tpc.msg_type)
        w.write_metadata({"source": "bag_recorder", **cfg.to_flat()})
        for k, (t, y, v, p1, p2) in enumerate(rows):
            stamp = t0 + int(round(t * 1e9))
            rs, (yd, vd, ad, jd), tr = refs[k]
            if batch is None:
                w.write(
                    "/reference",
                    encode_joint_trajectory(
                        JointTrajectory(
                            rs,
                            ("axis",),
                            (
                                JointTrajectoryPoint(
                                    (yd,), (vd,), (ad,), (jd,), int(round(max(tr, 0) * 1e9))
                                ),
                            ),
                        )
                    ),
                    rs + 100_000,
                )
            elif k % batch[0] == 0:
                pts = msgs[k // batch[0]][1]
                w.write(
                    "/reference",
                    encode_joint_trajectory(
                        JointTrajectory(
                            pts[0][0],
                            ("axis",),
                            tuple(
                                JointTrajectoryPoint((a,), (b,), (c,), (d,), tfs)
                                for _t, (a, b, c, d), tfs in pts
                            ),
                        )
                    ),
                    rs + 100_000,
                )
            if (
                k not in drop_samples
            ):  # the recorder lost this sensor sample (the controller had it)
                w.write(
                    "/joint_states",
                    encode_joint_state(JointState(stamp, ("axis",), (y,), (v,), (0.0,))),
                    stamp + 50_000,
                )
            w.write(
                "/chamber1/pressure",
                encode_fluid_pressure(FluidPressure(stamp, p1)),
                stamp + 60_000,
            )
            w.write(
                "/chamber2/pressure",
                encode_fluid_pressure(FluidPressure(stamp, p2)),
                stamp + 70_000,
            )
            if 1000 <= k < 1050:
                faulted = True
                w.write(
                    "/valve_command",
                    encode_joint_state(JointState(stamp, ("valve",), (5.0,))),
                    stamp + 300_000,
                )
                continue
            if faulted:
                ctrl.reset()
                if comp is not None:
                    comp.reset()
                faulted = False
            tau = int(rng.integers(300_000, 2_500_000))
            if batch is None:
                j = k - 1 if (k > 0 and rng.random() < 0.3) else k
                rs_j, ref_j, _ = refs[j]
                yd, vd, ad, jd = extrapolate(*ref_j, (stamp - rs_j) * 1e-9)
                ahead = extrapolate(*ref_j, (stamp + tau - rs_j) * 1e-9)
            else:
                m = k // batch[0]
                if m > 0 and k % batch[0] == 0 and rng.random() < 0.3:
                    m -= 1  # the new message had not arrived yet
                yd, vd, ad, jd = batch_ref(m, stamp)
                ahead = batch_ref(m, stamp + tau)
            if comp is None:
                u = ctrl.update(y, v, p1, p2, 0.0, yd, vd, ad, jd)
            else:
                u = comp.update(
                    ctrl,
                    y,
                    v,
                    p1,
                    p2,
                    0.0,
                    (stamp - prev) * 1e-9,
                    tau * 1e-9,
                    (yd, vd, ad, jd),
                    ahead,
                )
                prev = stamp
            w.write(
                "/valve_command",
                encode_joint_state(JointState(stamp, ("valve",), (u,))),
                stamp + 300_000,
            )
            if not drop_state:
                w.write(
                    "/controller/state",
                    encode_joint_state(JointState(stamp, SIGNAL_NAMES, ctrl.signals())),
                    stamp + 310_000,
                )
    return cfg


def test_ros_layout_bag_replays_exactly(tmp_path):
    path = tmp_path / "ros_like"
    _ros_like_bag(path)
    r = _cli("replay", str(path), "--check", "--json", str(tmp_path / "r.json"))
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads((tmp_path / "r.json").read_text())
    assert s["reference_mode"] == "extrapolate"
    assert s["safe_voltage_ticks"] == 50 and s["law_ticks"] == 1950
    assert s["reference_identified"] == 1950 and s["reference_guessed"] == 0
    assert s["max_abs_du_v"] == 0.0
    # the same through the API (without the reset after the fault window the differentiator state
    # would differ: max |dU| about 8.6 V when reset() is disabled, checked by hand)
    run = load_run(path)
    cfg, _, _ = replay_config(run)
    assert replay(run, cfg).stats()["max_abs_du_v"] == 0.0


def test_delay_compensated_controller_replays_exactly_with_its_recorded_horizon(tmp_path):
    """The node's loop-delay compensation (horizon tau varying per sample, batched reference):
    the replay takes tau from controller/state prediction_s and reproduces every command; the same
    bag replayed without the compensation differs (so tau is really used)."""
    path = tmp_path / "ros_like_comp"
    _ros_like_bag(path, batch=(10, 20), compensate=True)
    run = load_run(path)
    st = run.stream(T.CONTROLLER_STATE.name)
    tau = st.cols["prediction_s"]
    assert 3e-4 <= tau.min() and tau.max() <= 2.5e-3
    cfg, _, _ = replay_config(run)
    assert cfg.controller.delay_compensation
    s = replay(run, cfg).stats()
    assert s["reference_identified"] == 1950 and s["reference_guessed"] == 0
    assert s["max_abs_du_v"] == 0.0
    off, _, _ = replay_config(run, overrides=["controller.delay_compensation=false"])
    assert replay(run, off).stats()["max_abs_du_v"] > 0.01


def test_batched_reference_replays_exactly_and_reads_as_one_time_line(tmp_path):
    """The trajectory node's batches (every 10 ms, 20 points): the replay finds the message and
    point the controller used for every tick; the analysis stream has one row per point on one
    time line (each message's points before the next message), the full table every point."""
    path = tmp_path / "ros_like_batched"
    cfg = _ros_like_bag(path, batch=(10, 20))
    r = _cli("replay", str(path), "--check", "--json", str(tmp_path / "r.json"))
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads((tmp_path / "r.json").read_text())
    assert s["reference_identified"] == 1950 and s["reference_guessed"] == 0
    assert s["max_abs_du_v"] == 0.0
    run = load_run(path)
    ref = run.stream(T.REFERENCE.name)
    assert ref.points["point"].size == 200 * 20 and (ref.points["point"] == 0).sum() == 200
    assert len(ref) == 2000 + 10  # 10 ms per message, the last one's whole preview
    assert np.all(np.diff(ref.stamp_ns) == 1_000_000)
    from pneumatic_cascade.core.simulation import build_trajectory

    traj = build_trajectory(cfg, start_position_m=cfg.plant.initial_position_m)
    yd = [traj.sample(max(t, 0.0))[0] for t in ref.cols["tfs"]]  # tfs [s]: rounded, not exact
    np.testing.assert_allclose(ref.cols["yd"], yd, rtol=0, atol=1e-9)


def test_samples_missing_from_the_bag_are_not_checked_until_a_reset(tmp_path):
    """The recorder lost sensor samples 500-502 and 1050-1052 (the first ones after the fault
    window, where the node resets the law): the differentiator state of the replay is not the
    node's from 503 to the fault window and from 1053 on; those ticks are reported, not checked."""
    path = tmp_path / "ros_like_gaps"
    _ros_like_bag(path, drop_samples={500, 501, 502, 1050, 1051, 1052})
    r = _cli("replay", str(path), "--check", "--json", str(tmp_path / "r.json"))
    s = json.loads((tmp_path / "r.json").read_text())
    assert r.returncode == 0, r.stdout
    assert s["skipped_no_sensor_sample"] == 6
    assert s["ticks_after_a_gap"] == (1000 - 503) + (2000 - 1053)
    assert s["ticks_checkable"] == 500 + 50 and s["ticks_differing_checkable"] == 0
    assert s["ticks_differing"] > 0  # the unchecked ticks do differ
    assert "not checked" in r.stdout


def test_ros_layout_without_controller_state_guesses_the_reference(tmp_path):
    path = tmp_path / "ros_like_nostate"
    _ros_like_bag(path, drop_state=True)
    run = load_run(path)
    cfg, _, _ = replay_config(run)
    s = replay(run, cfg).stats()
    assert s["reference_guessed"] == 2000 and s["reference_identified"] == 0
    assert s["law_ticks"] == 2000  # no state: every command taken as computed
    assert s["max_abs_du_v"] > 0  # the 30 % older references (and the fault window)


def test_controller_state_names_what_a_missed_tick_leaves_different():
    """Which controllers carry state from tick to tick (replay marks the ticks after a missing
    sample as not checkable for them); the full-state predictor does for any kind."""
    from pneumatic_cascade.analysis.replay import controller_state
    from pneumatic_cascade.core.config import AxisConfig

    def state(**over):
        return controller_state(AxisConfig().replace(**over))

    assert state(**{"controller.acceleration_source": "reference"}) is None
    assert state(**{"controller.acceleration_source": "differentiator"}) == "differentiator"
    assert state(**{"model.friction_compensation": "lugre", "model.coulomb_n": 30.0,
                    "model.static_n": 40.0, "model.stribeck_velocity_m_s": 0.02,
                    "model.sigma0_n_per_m": 1e6}) == "friction observer"  # fmt: skip
    assert state(**{"simulation.controller": "pid", "pid.ki_v_per_m_s": 0.0}) is None
    assert state(**{"simulation.controller": "pid", "pid.ki_v_per_m_s": 1.0}) == "integral"
    assert state(**{"simulation.controller": "excitation"}) == "programme"
    full = {"controller.delay_compensation": True,
            "controller.delay_compensation_mode": "full_state"}  # fmt: skip
    assert state(**{"simulation.controller": "pid", "pid.ki_v_per_m_s": 0.0, **full}) == (
        "full-state predictor"
    )
    assert state(**{"controller.acceleration_source": "differentiator", **full}) == (
        "differentiator, full-state predictor"
    )
