"""``pneumatic-cascade play``: a small bag republished (raw CDR) and received by a subscriber in
another process, with the recorded timing roughly preserved; ``--rate``, ``--topics``,
``--start-offset``. Both sides are real processes on a private ROS domain on loopback."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest
from ros_helpers import REPO, new_domain_id, ros_env

pytestmark = pytest.mark.ros

_SUBSCRIBER = textwrap.dedent("""
    import json, sys, time
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy, HistoryPolicy
    from sensor_msgs.msg import JointState, FluidPressure
    from trajectory_msgs.msg import JointTrajectory
    expected, out = int(sys.argv[1]), sys.argv[2]
    rclpy.init()
    node = rclpy.create_node("play_test_subscriber")
    got = []
    types = {"/joint_states": JointState, "/chamber1/pressure": FluidPressure,
             "/chamber2/pressure": FluidPressure, "/reference": JointTrajectory,
             "/valve_command": JointState}
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                     reliability=ReliabilityPolicy.RELIABLE)
    subs = []
    for name, cls in types.items():
        def cb(msg, name=name):
            st = msg.header.stamp
            got.append((name, time.monotonic(), st.sec * 10**9 + st.nanosec))
        subs.append(node.create_subscription(cls, name, cb, qos))
    print("READY", flush=True)
    deadline = time.monotonic() + 60.0
    last = time.monotonic()
    while time.monotonic() < deadline:
        n = len(got)
        rclpy.spin_once(node, timeout_sec=0.05)
        if len(got) != n:
            last = time.monotonic()
        if len(got) >= expected or (got and time.monotonic() - last > 3.0):
            break
    json.dump(got, open(out, "w"))
    node.destroy_node()
    rclpy.try_shutdown()
""")


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    from pneumatic_cascade.bench.bag import synthesize_contract_bag

    p = tmp_path_factory.mktemp("play") / "small.mcap"
    synthesize_contract_bag(p, duration_s=1.0, rate_hz=100.0)  # 5 topics x 100 messages over 0.99 s
    return p


def _env():
    """A process environment on a domain of the test's own (ros_helpers)."""
    return ros_env(new_domain_id())


def _play(bag, tmp_path, expected, *play_args):
    pytest.importorskip("rclpy")
    env = _env()
    out = tmp_path / "got.json"
    sub = subprocess.Popen(
        [sys.executable, "-c", _SUBSCRIBER, str(expected), str(out)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=str(REPO),
    )
    try:
        assert sub.stdout.readline().strip() == "READY"
        player = subprocess.run(
            [
                sys.executable,
                "-m",
                "pneumatic_cascade.cli",
                "play",
                str(bag),
                "--wait-for-subscribers",
                "30",
                *play_args,
            ],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
            cwd=str(REPO),
        )
        assert player.returncode == 0, player.stderr
        sub.wait(90)
    finally:
        if sub.poll() is None:
            sub.kill()
            sub.wait(5)
    return json.loads(out.read_text()), player


def test_play_republishes_with_the_recorded_timing(small_bag, tmp_path):
    got, player = _play(small_bag, tmp_path, 500)
    by = {}
    for name, t, stamp in got:
        by.setdefault(name, []).append((t, stamp))
    assert set(by) == {
        "/joint_states",
        "/chamber1/pressure",
        "/chamber2/pressure",
        "/reference",
        "/valve_command",
    }, player.stderr
    for name, rows in by.items():
        assert len(rows) == 100, (name, len(rows))
        stamps = [s for _, s in rows]
        assert (
            stamps == sorted(stamps) and stamps[1] - stamps[0] == 10_000_000
        )  # recorded stamps kept
    t = sorted(tr for tr, _ in by["/joint_states"])
    span = t[-1] - t[0]
    assert 0.6 < span < 2.5, span  # recorded: 0.99 s
    assert "joint_states: 100" in player.stdout


def test_play_rate_topics_and_start_offset(small_bag, tmp_path):
    got, player = _play(
        small_bag, tmp_path, 50, "--rate", "2", "--topics", "joint_states", "--start-offset", "0.5"
    )
    names = {g[0] for g in got}
    assert names == {"/joint_states"}, player.stderr
    assert 45 <= len(got) <= 51
    t = sorted(g[1] for g in got)
    assert 0.1 < t[-1] - t[0] < 1.2  # 0.49 s of bag at twice the speed: ~0.25 s
    first_stamp = min(g[2] for g in got)
    assert first_stamp >= 1_760_000_000 * 10**9 + 490_000_000


def test_play_errors_are_one_line(small_bag, tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "pneumatic_cascade.cli", "play", str(small_bag), "--topics", "nope"],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=60,
        cwd=str(REPO),
    )
    assert r.returncode == 2 and "--topics nope" in r.stderr and "Traceback" not in r.stderr
    bad = tmp_path / "bad.mcap"
    bad.write_text("not a bag")
    r = subprocess.run(
        [sys.executable, "-m", "pneumatic_cascade.cli", "play", str(bad)],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=60,
        cwd=str(REPO),
    )
    assert r.returncode == 2 and "not an MCAP bag" in r.stderr and "Traceback" not in r.stderr
