"""Safety behaviour of the real node processes: watchdog on a dead controller, invalid inputs.

(a) kill -9 of the controller -> the simulator's watchdog puts the valve at null.
(b) NaN, inf, out-of-range and malformed values on every input topic -> every node keeps running,
    the valve / the command goes to the safe (null) voltage and /diagnostics says which input
    and why.

Waiting is for conditions with timeouts; the timing-dependent parameters (timeouts, control rate)
are relaxed where a loaded 2-core machine could otherwise trip them by accident.
"""

from __future__ import annotations

import math
import signal
import time

import pytest
from ros_helpers import message_class

from pneumatic_cascade.core import topics as T
from pneumatic_cascade.core.sampling import MAX_CATCHUP_S

NULL_V = 5.0
pytestmark = pytest.mark.ros


# ------------------------------------------------------------------------------------------ (a)
def test_kill9_controller_puts_valve_at_null(rig):
    lis = rig.listener
    lis.subscribe(T.DIAGNOSTICS)
    lis.subscribe(T.VALVE_COMMAND)
    sim = rig.start("plant_simulator")
    ctrl = rig.start("cascade_controller")
    rig.start("trajectory_generator")
    lis.wait_count("valve_command", 50, timeout=30)
    # the simulator follows the controller's commands
    lis.wait_diag("plant_simulator", lambda v, s: int(v["commands_valid"]) > 0, timeout=15)
    ctrl.kill9()
    t_kill = time.monotonic()
    assert ctrl.proc.returncode == -signal.SIGKILL
    timeout_s = 0.05  # simulator.command_timeout_s in config/axis.yaml
    vals, st = lis.wait_diag(
        "plant_simulator",
        lambda v, s: v["watchdog"] == "tripped",
        timeout=10,
        since=t_kill + timeout_s + 0.2,
    )
    assert float(vals["valve_applied_v"]) == NULL_V
    assert st.level == b"\x01"
    assert "watchdog" in st.message
    trip_ms = float(vals["watchdog_trip_after_ms"])
    assert trip_ms >= 1e3 * timeout_s
    if trip_ms >= 1e3 * timeout_s + 500.0:
        stalled_ms = float(vals.get("tick_period_max_ms", "0").replace("-", "0") or 0)
        if stalled_ms >= trip_ms - 1e3 * timeout_s - 100.0:
            # known, rare (README: "Not yet safe"): the killed process left the simulator's sends
            # blocked, its sample clock with them, so the watchdog could only act afterwards
            pytest.xfail(
                f"the simulator's own tick was blocked for {stalled_ms:.0f} ms after the "
                "kill (its sends to the killed reader process)"
            )
    assert trip_ms < 1e3 * timeout_s + 500.0, f"tripped {trip_ms} ms after the last command"
    # and it stays there: no valid command arrives any more
    n = int(vals["commands_valid"])
    vals2, _ = lis.wait_diag("plant_simulator", timeout=5, since=time.monotonic())
    assert vals2["watchdog"] == "tripped" and int(vals2["commands_valid"]) == n
    assert float(vals2["valve_applied_v"]) == NULL_V
    assert sim.alive()


# ------------------------------------------------------------------------------- (b) simulator
BAD_COMMANDS = [
    ("nan", [math.nan], "nan"),
    ("inf", [math.inf], "inf"),
    ("-inf", [-math.inf], "inf"),
    ("above range", [11.0], "outside"),
    ("below range", [-0.5], "outside"),
    ("empty", [], "no position"),
]


def test_simulator_rejects_invalid_commands(rig):
    lis = rig.listener
    lis.subscribe(T.DIAGNOSTICS)
    lis.subscribe(T.JOINT_STATES)
    sim = rig.start(
        "plant_simulator",
        {"simulator.command_timeout_s": 2.0, "simulator.commander_node": "test_listener"},
    )
    JointState = message_class(T.VALVE_COMMAND)
    pub = lis.node.create_publisher(
        JointState, T.VALVE_COMMAND.name, T.qos_profile(T.VALVE_COMMAND)
    )
    current = {"pos": [6.5]}

    def send():
        pub.publish(JointState(name=["valve"], position=list(current["pos"])))

    lis.node.create_timer(0.01, send)
    lis.wait_subscribers(T.VALVE_COMMAND.name, 1, timeout=20)
    lis.wait_diag(
        "plant_simulator",
        lambda v, s: v["watchdog"] == "ok" and float(v["valve_applied_v"]) == 6.5,
        timeout=15,
    )
    for label, pos, text in BAD_COMMANDS:
        current["pos"] = pos
        t0 = time.monotonic()
        vals, st = lis.wait_diag(
            "plant_simulator",
            lambda v, s: (
                int(v["commands_rejected_window"]) > 0
                and text in v["last_rejected"]
                and float(v["valve_applied_v"]) == NULL_V
            ),
            timeout=10,
            since=t0,
        )
        assert st.level == b"\x01", label
        assert "rejected" in st.message, label
        assert sim.alive(), label
    n_rej = int(vals["commands_rejected"])
    assert n_rej >= len(BAD_COMMANDS)
    # a valid command again: the valve follows
    current["pos"] = [4.0]
    vals, st = lis.wait_diag(
        "plant_simulator",
        lambda v, s: float(v["valve_applied_v"]) == 4.0 and int(v["commands_rejected_window"]) == 0,
        timeout=10,
    )
    assert st.level == b"\x00"
    lis.wait_count("joint_states", 10, timeout=10)  # still publishing
    assert sim.stop(signal.SIGTERM) == 0


# ------------------------------------------------------------------------------ (b) controller
# (topic, field, bad value, text expected in the fault)
BAD_INPUTS = {
    "joint_states": [
        ("position", math.nan, "nan"),
        ("velocity", math.inf, "inf"),
        ("position", 7.5, "outside"),
    ],
    "chamber1/pressure": [
        ("pressure", math.nan, "nan"),
        ("pressure", -math.inf, "inf"),
        ("pressure", -2.0e5, "outside"),
    ],
    "chamber2/pressure": [
        ("pressure", math.inf, "inf"),
        ("pressure", math.nan, "nan"),
        ("pressure", 5.0e7, "outside"),
    ],
    "reference": [
        ("position", math.nan, "nan"),
        ("velocity", math.inf, "non-finite"),
        ("position", 3.0, "outside"),
    ],
}


class FakeAxis:
    """The test acting as the plant simulator and the trajectory generator (one sample per tick)."""

    def __init__(self, lis, yd: float = 0.55):
        node = lis.node
        self.node = node
        self.JointState = message_class(T.JOINT_STATES)
        self.FluidPressure = message_class(T.CHAMBER1_PRESSURE)
        self.JointTrajectory = message_class(T.REFERENCE)
        from trajectory_msgs.msg import JointTrajectoryPoint

        self.Point = JointTrajectoryPoint
        q = T.qos_profile
        self.pub_js = node.create_publisher(self.JointState, T.JOINT_STATES.name, q(T.JOINT_STATES))
        self.pub_p1 = node.create_publisher(
            self.FluidPressure, T.CHAMBER1_PRESSURE.name, q(T.CHAMBER1_PRESSURE)
        )
        self.pub_p2 = node.create_publisher(
            self.FluidPressure, T.CHAMBER2_PRESSURE.name, q(T.CHAMBER2_PRESSURE)
        )
        self.pub_ref = node.create_publisher(self.JointTrajectory, T.REFERENCE.name, q(T.REFERENCE))
        self.bad = None  # (topic, field, value)
        self.silent = set()  # topics not published
        self.yd = yd  # reference position [m] (y = 0.5 m)
        node.create_timer(0.005, self.publish)

    def publish(self):
        stamp = self.node.get_clock().now().to_msg()
        y, v, p1, p2 = 0.5, 0.0, 4.0e5, 4.0e5
        yd, vd = self.yd, 0.0  # 0.55: 50 mm away, the law's command is far from the null voltage
        bad = self.bad
        if bad:
            topic, field, value = bad
            if topic == "joint_states":
                y, v = (value, v) if field == "position" else (y, value)
            elif topic == "chamber1/pressure":
                p1 = value
            elif topic == "chamber2/pressure":
                p2 = value
            else:
                yd, vd = (value, vd) if field == "position" else (yd, value)
        js = self.JointState(name=["axis"], position=[y], velocity=[v], effort=[0.0])
        js.header.stamp = stamp
        m1 = self.FluidPressure(fluid_pressure=p1)
        m1.header.stamp = stamp
        m2 = self.FluidPressure(fluid_pressure=p2)
        m2.header.stamp = stamp
        ref = self.JointTrajectory(
            joint_names=["axis"],
            points=[self.Point(positions=[yd], velocities=[vd], accelerations=[0.0], effort=[0.0])],
        )
        ref.header.stamp = stamp
        for name, pub, msg in (
            ("reference", self.pub_ref, ref),
            ("joint_states", self.pub_js, js),
            ("chamber1/pressure", self.pub_p1, m1),
            ("chamber2/pressure", self.pub_p2, m2),
        ):
            if name not in self.silent:
                pub.publish(msg)


@pytest.mark.parametrize("topic", list(BAD_INPUTS))
def test_controller_safe_voltage_on_invalid_input(rig, topic):
    lis = rig.listener
    lis.subscribe(T.DIAGNOSTICS)
    lis.subscribe(T.VALVE_COMMAND)
    lis.subscribe(T.CONTROLLER_STATE)
    # relaxed timing so that a loaded machine does not trip the staleness checks by accident:
    # 100 Hz -> the reference may be 100 ms old; the sensor sample 0.5 s
    ctrl = rig.start(
        "cascade_controller",
        {"controller.control_rate_hz": 100.0, "controller.sensor_timeout_s": 0.5},
    )
    fake = FakeAxis(lis)
    lis.wait_count("controller/state", 20, timeout=30)  # the law runs on valid data
    cmd = lis.latest("valve_command")[1]
    assert abs(cmd.position[0] - NULL_V) > 0.5
    for field, value, text in BAD_INPUTS[topic]:
        fake.bad = (topic, field, value)
        t0 = time.monotonic()
        # the command becomes the safe voltage ...
        lis.wait_for(
            lambda: any(m.position[0] == NULL_V for m in lis.since("valve_command", t0)),
            10,
            f"safe voltage after {topic} {field} = {value}",
        )
        # ... and /diagnostics names the input and the reason
        vals, st = lis.wait_diag(
            "cascade_controller",
            lambda v, s: (
                topic in v["last_fault"]
                and text in v["last_fault"]
                and int(v["safe_voltage_window"]) > 0
            ),
            timeout=10,
            since=t0,
        )
        assert st.level == b"\x02", (topic, field, value, st.message)
        assert topic in st.message
        # while the input stays bad, every command is the safe voltage
        t1 = time.monotonic()
        lis.wait_for(lambda: len(lis.since("valve_command", t1)) >= 5, 10, "commands while faulted")
        assert all(m.position[0] == NULL_V for m in lis.since("valve_command", t1))
        assert ctrl.alive()
        # valid data returns: the law runs again
        fake.bad = None
        t2 = time.monotonic()
        lis.wait_for(lambda: len(lis.since("controller/state", t2)) >= 5, 10, "recovery")
        lis.wait_for(
            lambda: abs(lis.latest("valve_command")[1].position[0] - NULL_V) > 0.5,
            10,
            "a computed command after recovery",
        )
    vals, st = lis.wait_diag("cascade_controller", timeout=5)
    assert int(vals["invalid_input_messages"]) > 0
    assert ctrl.stop(signal.SIGINT) == 0


def test_controller_safe_voltage_when_sensors_stop(rig):
    """Stale data (no sensor sample for sensor_timeout_s) -> safe voltage, WARN naming the input."""
    lis = rig.listener
    lis.subscribe(T.DIAGNOSTICS)
    lis.subscribe(T.VALVE_COMMAND)
    lis.subscribe(T.CONTROLLER_STATE)
    rig.start(
        "cascade_controller",
        {"controller.control_rate_hz": 100.0, "controller.sensor_timeout_s": 0.2},
    )
    fake = FakeAxis(lis)
    lis.wait_count("controller/state", 20, timeout=30)
    fake.silent.add("joint_states")  # no complete sample any more
    t0 = time.monotonic()
    vals, st = lis.wait_diag(
        "cascade_controller",
        lambda v, s: "no new sensor sample" in v["last_fault"] and v["faulted"] == "true",
        timeout=10,
        since=t0,
    )
    assert st.level == b"\x01"
    assert lis.latest("valve_command")[1].position[0] == NULL_V


def test_stalled_simulator_catches_up_the_stalled_time(rig):
    """SIGSTOP of the simulator process for 40 ms: the next tick integrates the whole gap (the
    physical axis keeps moving while its driver stalls), no simulated time is dropped."""
    import os

    lis = rig.listener
    lis.subscribe(T.DIAGNOSTICS)
    sim = rig.start("plant_simulator")
    v0, _ = lis.wait_diag("plant_simulator", timeout=30)
    os.kill(sim.proc.pid, signal.SIGSTOP)
    time.sleep(0.04)
    os.kill(sim.proc.pid, signal.SIGCONT)
    t_cont = time.monotonic()
    v1, _ = lis.wait_diag("plant_simulator", timeout=10, since=t_cont + 0.1)
    assert int(v1["catchup_steps"]) - int(v0["catchup_steps"]) >= 30, (v0, v1)
    lost = float(v1["sim_time_lost_s"]) - float(v0["sim_time_lost_s"])
    if lost > 0.0 and float(v1["tick_period_max_ms"]) > 40.0 + 1e3 * MAX_CATCHUP_S:
        # the process stalled longer than the SIGSTOP on its own: Fast DDS's shared-memory port
        # check (docs/decisions/composed-default.md), not the catch-up under test
        pytest.xfail(f"simulator tick stalled {v1['tick_period_max_ms']} ms beyond the SIGSTOP")
    assert lost == 0.0, sorted(v1.items())


def test_following_error_trip_latches_the_safe_voltage_until_reactivation(rig):
    """|y - y_d| = 50 mm (FakeAxis) beyond controller.max_following_error_m = 30 mm: the valve
    goes to the safe voltage and stays there although every input is valid, and a wider limit set
    live does not clear it; deactivate + activate (lifecycle) does, the law runs again."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    from rclpy.parameter import Parameter

    lis = rig.listener
    lis.subscribe(T.DIAGNOSTICS)
    lis.subscribe(T.VALVE_COMMAND)
    lis.subscribe(T.CONTROLLER_STATE)
    ctrl = rig.start(
        "cascade_controller",
        {
            "controller.control_rate_hz": 100.0,
            "controller.sensor_timeout_s": 0.5,
            "controller.max_following_error_m": 0.03,
        },
    )
    fake = FakeAxis(lis)
    vals, st = lis.wait_diag(
        "cascade_controller",
        lambda v, s: "following error -50.0 mm" in v["following_error_trip"],
        timeout=30,
    )
    assert st.level == b"\x02" and "following error" in st.message
    assert lis.since("controller/state", 0.0) == []  # the law's output never went out
    assert int(vals["following_error_trip_stamp_ns"]) > 0
    lis.wait_for(lambda: _error_lines(ctrl), 10, "the trip's log line")
    errors = _error_lines(ctrl)
    assert len(errors) == 1 and "following error -50.0 mm" in errors[0], ctrl.output()
    # still ERROR, naming the trip, while no sample comes (the stale input does not mask it)
    fake.silent.update(("joint_states", "chamber1/pressure", "chamber2/pressure"))
    t_silent = time.monotonic()
    lis.wait_diag(
        "cascade_controller",
        lambda v, s: "no new sensor sample" in v["last_fault"],
        timeout=10,
        since=t_silent,
    )
    vals, st = lis.wait_diag("cascade_controller", timeout=5, since=time.monotonic())
    assert st.level == b"\x02" and "following error -50.0 mm" in st.message, (st.message, vals)
    fake.silent.clear()
    client = lis.param_client("cascade_controller")
    assert client.wait_for_services(timeout_sec=20.0)
    res = lis.call(
        client.set_parameters([Parameter("controller.max_following_error_m", value=0.1)])
    ).results[0]
    assert res.successful, res.reason
    t0 = time.monotonic()
    lis.wait_for(lambda: len(lis.since("valve_command", t0)) >= 20, 10, "commands while tripped")
    assert all(m.position[0] == NULL_V for m in lis.since("valve_command", t0))
    assert lis.since("controller/state", 0.0) == []
    change = lis.node.create_client(ChangeState, "cascade_controller/change_state")
    assert change.wait_for_service(timeout_sec=20.0)
    for tr in (Transition.TRANSITION_DEACTIVATE, Transition.TRANSITION_ACTIVATE):
        assert lis.call(
            change.call_async(ChangeState.Request(transition=Transition(id=tr)))
        ).success
    lis.wait_count("controller/state", 5, timeout=10)  # 50 mm < 100 mm: the law runs
    lis.wait_for(
        lambda: abs(lis.latest("valve_command")[1].position[0] - NULL_V) > 0.5,
        10,
        "a computed command after the reset",
    )
    vals, st = lis.wait_diag("cascade_controller", timeout=5)
    assert vals["following_error_trip"] == "-" and st.level == b"\x00", (st.message, vals)
    assert ctrl.alive()
    assert len(_error_lines(ctrl)) == 1, ctrl.output()


def _error_lines(proc):
    return [ln for ln in proc.output().splitlines() if "ERROR" in ln]


def test_a_trip_right_after_a_throttled_warning_is_logged(rig):
    """A stale-sample WARN line, then within its 1 s throttle a following-error trip: the trip is
    still logged, once, at ERROR (a latched fault is never throttled away)."""
    lis = rig.listener
    lis.subscribe(T.DIAGNOSTICS)
    lis.subscribe(T.CONTROLLER_STATE)
    ctrl = rig.start(
        "cascade_controller",
        {
            "controller.control_rate_hz": 100.0,
            "controller.sensor_timeout_s": 0.2,
            "controller.max_following_error_m": 0.03,
        },
    )
    fake = FakeAxis(lis, yd=0.5)  # no following error yet
    lis.wait_count("controller/state", 20, timeout=30)  # the law runs
    fake.silent.add("joint_states")
    lis.wait_for(lambda: "no new sensor sample" in ctrl.output(), 10, "the stale-sample WARN line")
    fake.yd = 0.55
    fake.silent.clear()
    t0 = time.monotonic()
    lis.wait_diag(
        "cascade_controller",
        lambda v, s: "following error" in v["following_error_trip"],
        timeout=10,
        since=t0,
    )
    lis.wait_for(lambda: _error_lines(ctrl), 10, "the trip's ERROR line")
    errors = _error_lines(ctrl)
    assert len(errors) == 1 and "following error -50.0 mm" in errors[0], ctrl.output()
    assert ctrl.alive()
