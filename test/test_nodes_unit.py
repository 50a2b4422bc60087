"""Unit tests of the node helpers that need no running node: CDR readers, reference
extrapolation, loop statistics, plausibility texts, parameter descriptors."""

from __future__ import annotations

import math
import random

import pytest

from pneumatic_cascade.bag.cdr import read_fluid_pressure, read_joint_state, read_reference_points
from pneumatic_cascade.core.config import schema
from pneumatic_cascade.core.trajectory import extrapolate
from pneumatic_cascade.runtime.clock import stamp_ns
from pneumatic_cascade.runtime.params import descriptor, schema_keys
from pneumatic_cascade.runtime.stats import RingStats


def _stamp(msg, rng):
    msg.header.stamp.sec = rng.randint(0, 2**31 - 1)
    msg.header.stamp.nanosec = rng.randint(0, 999_999_999)
    msg.header.frame_id = "f" * rng.randint(0, 9)
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _first(seq):
    return seq[0] if len(seq) else math.nan


@pytest.mark.ros
def test_cdr_readers_match_rclpy_serialisation():
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import FluidPressure, JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    rng = random.Random(7)
    vals = lambda: [rng.uniform(-1e6, 1e6) for _ in range(rng.randint(0, 3))]  # noqa: E731
    for _ in range(500):
        m = JointState(
            name=["n" * rng.randint(0, 6) for _ in range(rng.randint(0, 3))],
            position=vals(),
            velocity=vals(),
            effort=vals(),
        )
        st = _stamp(m, rng)
        got = read_joint_state(serialize_message(m))
        exp = (st, len(m.position), _first(m.position), len(m.velocity), _first(m.velocity))
        assert repr(got) == repr(exp)
        f = FluidPressure(fluid_pressure=rng.uniform(0, 1e6), variance=rng.random())
        st = _stamp(f, rng)
        assert read_fluid_pressure(serialize_message(f)) == (st, f.fluid_pressure)
        pts = [
            JointTrajectoryPoint(
                positions=vals(), velocities=vals(), accelerations=vals(), effort=vals()
            )
            for _ in range(rng.randint(0, 4))
        ]
        for p in pts:
            p.time_from_start.sec = rng.randint(0, 100)
            p.time_from_start.nanosec = rng.randint(0, 999_999_999)
        t = JointTrajectory(joint_names=["axis"] * rng.randint(0, 2), points=pts)
        st = _stamp(t, rng)
        got = read_reference_points(serialize_message(t))
        tfs = [p.time_from_start.sec * 10**9 + p.time_from_start.nanosec for p in pts]
        exp = (
            st,
            [st + x - tfs[0] for x in tfs],
            *(
                [_first(getattr(p, f)) for p in pts]
                for f in ("positions", "velocities", "accelerations", "effort")
            ),
        )
        assert repr(got) == repr(exp)


@pytest.mark.ros
def test_cdr_reader_rejects_truncated_message():
    import struct

    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    b = serialize_message(JointState(name=["axis"], position=[0.5], velocity=[0.1]))
    with pytest.raises(struct.error):
        read_joint_state(b[:30])


def test_extrapolate_is_exact_for_a_cubic():
    # y(t) = 0.3 + 0.9 t - 2 t^2 + 5 t^3 (constant jerk 30)
    y = lambda t: 0.3 + 0.9 * t - 2 * t * t + 5 * t**3  # noqa: E731
    v = lambda t: 0.9 - 4 * t + 15 * t * t  # noqa: E731
    a = lambda t: -4 + 30 * t  # noqa: E731
    for dt in (-2e-3, -5e-4, 0.0, 7e-4, 0.01):
        yd, vd, ad, jd = extrapolate(y(0), v(0), a(0), 30.0, dt)
        assert yd == pytest.approx(y(dt), abs=1e-12)
        assert vd == pytest.approx(v(dt), abs=1e-12)
        assert ad == pytest.approx(a(dt), abs=1e-12)
        assert jd == 30.0


def test_extrapolation_matters_for_the_paper_sinusoid():
    # 0.5 ms stale at 0.9 m/s is 0.45 mm; Taylor from the stale sample recovers it to < 1 um
    w, A = 2.0, 0.45
    t = 0.0
    yd, vd, ad, jd = (
        0.5 + A * math.sin(w * t),
        A * w * math.cos(w * t),
        -A * w * w * math.sin(w * t),
        -A * w**3 * math.cos(w * t),
    )
    exact = 0.5 + A * math.sin(w * 5e-4)
    assert abs(yd - exact) > 4e-4
    assert abs(extrapolate(yd, vd, ad, jd, 5e-4)[0] - exact) < 1e-6


def test_ring_stats_window_and_wrap():
    r = RingStats(size=100)
    for i in range(250):
        r.add(float(i))
    s = r.summary()
    assert s["n"] == 100 and s["max"] == 249.0 and s["p50"] == 200.0
    assert r.summary()["n"] == 0
    for x in (1.0, 2.0, 3.0):
        r.add(x)
    s = r.summary()
    assert s["n"] == 3 and s["p50"] == 2.0 and s["max"] == 3.0
    assert r.total == 253


class _FakeClock:
    """Steady clock [ns] for SteadyLoop: sleeping advances it exactly to the deadline."""

    def __init__(self, t0: int = 7_000_000_123):
        self.t = t0

    def now(self) -> int:
        return self.t

    def sleep(self, s: float) -> None:
        self.t += int(round(s * 1e9))


def _run_loop(fn_of, period_s=1e-3):
    import threading

    from pneumatic_cascade.runtime.steady_loop import SteadyLoop

    clock = _FakeClock()
    errors = []
    box = {}
    # the loop thread starts in the constructor: the first call waits until ``box`` holds it
    gate = threading.Event()

    def fn():
        gate.wait()
        fn_of(box["loop"], clock)

    box["loop"] = loop = SteadyLoop(
        period_s,
        fn,
        on_error=errors.append,
        clock_ns=clock.now,
        sleep=clock.sleep,
    )
    gate.set()
    loop._thread.join(timeout=5.0)  # the loop ends itself (cancel or exception)
    assert not loop._thread.is_alive()
    return clock, errors


def test_steady_loop_calls_on_the_deadline_grid_and_reports_the_next_one():
    t0 = 7_000_000_123
    calls, left = [], []

    def fn(loop, clock):
        calls.append(clock.now() - t0)
        left.append(loop.time_until_next_call())
        clock.t += 150_000  # 0.15 ms of work
        if len(calls) == 5:
            loop.cancel()

    _clock, errors = _run_loop(fn)
    assert not errors
    assert calls == [1_000_000, 2_000_000, 3_000_000, 4_000_000, 5_000_000]
    assert left == [1_000_000] * 5  # as an rclpy timer inside its callback


def test_steady_loop_skips_missed_deadlines_instead_of_queueing_them():
    t0 = 7_000_000_123
    calls = []

    def fn(loop, clock):
        calls.append(clock.now() - t0)
        if len(calls) == 2:
            clock.t += 3_500_000  # a 3.5-period stall
        if len(calls) == 4:
            loop.cancel()

    _run_loop(fn)
    # after the stall the next call is on the next grid point, not three catch-up calls
    assert calls == [1_000_000, 2_000_000, 6_000_000, 7_000_000]


def test_steady_loop_hands_an_exception_to_on_error_and_stops():
    n = []

    def fn(loop, clock):
        n.append(1)
        if len(n) == 3:
            raise ZeroDivisionError("in the tick")

    _clock, errors = _run_loop(fn)
    assert len(n) == 3
    assert len(errors) == 1 and isinstance(errors[0], ZeroDivisionError)


def test_steady_loop_cancel_from_fn_means_no_further_call():
    import threading

    from pneumatic_cascade.runtime.steady_loop import SteadyLoop

    calls, errors = [], []
    done, made = threading.Event(), threading.Event()
    box = {}

    def fn():
        made.wait()
        calls.append(1)
        if len(calls) == 3:
            box["loop"].cancel()  # as a restart requested at the cycle
            done.set()

    box["loop"] = loop = SteadyLoop(1e-3, fn, on_error=errors.append)
    made.set()
    assert done.wait(5.0)
    loop.join(timeout=5.0)
    assert len(calls) == 3 and not errors


@pytest.mark.ros
def test_stamps_read_as_ns():
    from builtin_interfaces.msg import Time

    assert stamp_ns(Time(sec=1_797_000_000, nanosec=123_456_789)) == 1_797_000_000_123_456_789


def test_schema_keys_and_descriptors():
    keys = schema_keys(("controller",), ("simulation.controller",))
    assert "controller.kd_n_s_per_m" in keys and keys[-1] == "simulation.controller"
    assert all(k.startswith("controller.") for k in keys[:-1])
    d = descriptor("controller.kd_n_s_per_m")
    f = schema()["controller.kd_n_s_per_m"]
    assert f.metadata["doc"] in d.description and "[N s/m]" in d.description
    assert d.additional_constraints.startswith(f.metadata["check"]) and d.dynamic_typing
    assert "one of" in descriptor("controller.acceleration_source").additional_constraints
    with pytest.raises(KeyError):
        schema_keys((), ("controller.nope",))


@pytest.mark.ros
def test_polled_subscription_takes_queued_messages_in_order():
    """The controller's pressure/reference inputs and the trajectory's position input: messages
    wait in the reader queue (keep last ``depth``) until taken, oldest first, with no callback;
    a destroyed subscription takes nothing."""
    import time

    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from ros_helpers import new_domain_id
    from sensor_msgs.msg import FluidPressure

    from pneumatic_cascade.bag import cdr
    from pneumatic_cascade.runtime.subscriptions import PolledSubscription

    ctx = Context()
    rclpy.init(context=ctx, domain_id=new_domain_id())
    try:
        node = Node("polled_test", context=ctx)
        qos = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
        sub = PolledSubscription(node, FluidPressure, "p", qos)
        assert sub.polled
        pub = node.create_publisher(FluidPressure, "p", qos)
        deadline = time.monotonic() + 20
        while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        pack = cdr.fluid_pressure_packer()
        for k in range(8):
            pub.publish(pack(k, 0, 1e5 + k, 0.0))
        got = []
        while (not got or got[-1] != 1e5 + 7) and time.monotonic() < deadline:
            data = sub.take()
            if data is None:
                time.sleep(0.01)
                continue
            got.append(read_fluid_pressure(data)[1])
        # oldest first, nothing twice, the newest last; at most ``depth`` were queued at a time
        assert got[-1] == 1e5 + 7 and got == sorted(set(got)), got
        assert sub.take() is None
        sub.destroy()
        assert sub.take() is None  # destroyed: nothing, no error
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
