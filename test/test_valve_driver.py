"""The valve_driver node in real processes: the same contract as plant_simulator, the output
energised only after an enable, e-stop and reset, one commander; on the ``sim`` backend here, on
the emulated Modbus module in test_valve_driver_modbus.py."""

from __future__ import annotations

import signal
import time

import pytest
from ros_helpers import message_class, start_driven_axis

from pneumatic_cascade.core import topics as T

NULL_V = 5.0
DRIVER = "valve_driver"
pytestmark = pytest.mark.ros


def _call(lis, srv_type, name, **fields):
    cli = lis.node.create_client(srv_type, name)
    assert cli.wait_for_service(timeout_sec=15.0), f"no service {name}"
    req = srv_type.Request()
    for k, v in fields.items():
        setattr(req, k, v)
    res = lis.call(cli.call_async(req), timeout=10.0)
    lis.node.destroy_client(cli)
    return res


def _enable(lis, on=True):
    from std_srvs.srv import SetBool

    return _call(lis, SetBool, f"/{DRIVER}/enable", data=on)


def _trigger(lis, what):
    from std_srvs.srv import Trigger

    return _call(lis, Trigger, f"/{DRIVER}/{what}")


def test_driver_publishes_the_contract_and_holds_null_until_enabled(rig):
    lis = rig.listener
    lis.subscribe(T.DIAGNOSTICS)
    lis.subscribe(T.JOINT_STATES)
    lis.subscribe(T.CHAMBER1_PRESSURE)
    rig.start(DRIVER)
    rig.start("cascade_controller")
    rig.start("trajectory_generator")
    lis.wait_count("joint_states", 200, timeout=30)
    lis.wait_count("chamber1/pressure", 200, timeout=10)
    vals, st = lis.wait_diag(DRIVER, lambda v, s: int(v["commands_valid"]) > 100, timeout=20)
    assert st.level == b"\x01" and "output disabled" in st.message
    assert float(vals["valve_written_v"]) == NULL_V
    # the trajectory waits for the output (a reference run against a held valve would slam the
    # axis at the enable)
    _, traj = lis.wait_diag(
        "trajectory_generator", lambda v, s: s.level != b"\x01" or "output disabled" in s.message
    )
    assert traj.level == b"\x01", traj.message
    # a live trajectory change meanwhile is taken, and still waits for the gate
    from rclpy.parameter import Parameter

    client = lis.param_client("trajectory_generator")
    assert client.wait_for_services(timeout_sec=20.0)
    res = lis.call(client.set_parameters([Parameter("trajectory.amplitude_m", value=0.2)]))
    assert res.results[0].successful, res.results[0].reason
    vals, traj = lis.wait_diag("trajectory_generator", timeout=10, since=time.monotonic() + 0.1)
    assert traj.level == b"\x01" and "output disabled" in traj.message, traj.message
    assert vals["restarts"] == "0"
    y0 = lis.latest("joint_states")[1].position[0]
    res = _enable(lis)
    assert res.success, res.message
    t_on = time.monotonic()
    vals, st = lis.wait_diag(DRIVER, lambda v, s: s.level == b"\x00", timeout=10, since=t_on)
    assert vals["output"] == "enabled" and st.message == "running"
    vals, _ = lis.wait_diag("trajectory_generator", lambda v, s: s.level == b"\x00", timeout=10)
    assert "amplitude_m=0.2" in vals["trajectory"]
    lis.wait_for(
        lambda: abs(lis.latest("joint_states")[1].position[0] - y0) > 0.02, 10, "the axis moving"
    )
    js = lis.latest("joint_states")[1]
    assert js.name == [T.AXIS_JOINT] and len(js.velocity) == 1 and len(js.effort) == 1


def test_estop_latches_null_until_reset_and_a_new_enable(rig):
    from rclpy.parameter import Parameter

    lis = rig.listener
    start_driven_axis(rig)
    # a periodic status far beyond the waits below: each status after a request is its own
    client = lis.param_client(DRIVER)
    assert client.wait_for_services(timeout_sec=20.0)
    res = lis.call(client.set_parameters([Parameter("driver.diagnostics_period_s", value=600.0)]))
    assert res.results[0].successful, res.results[0].reason
    lis.wait_diag(DRIVER, timeout=5, since=time.monotonic())  # the next periodic one: now 600 s
    res = _trigger(lis, "estop")
    t_stop = time.monotonic()
    assert res.success and "latched" in res.message
    vals, st = lis.wait_diag(DRIVER, timeout=10, since=t_stop)
    assert st.level == b"\x02" and "e-stop" in st.message
    assert float(vals["valve_written_v"]) == NULL_V
    assert float(vals["estop_latency_ms"]) < 50.0 and vals["estops"] == "1"
    assert not _enable(lis).success  # latched
    t_reset = time.monotonic()
    assert _trigger(lis, "reset").success
    vals, st = lis.wait_diag(DRIVER, lambda v, s: v["fault"] == "-", timeout=10, since=t_reset)
    assert vals["output"] == "disabled" and float(vals["valve_written_v"]) == NULL_V
    t_enable = time.monotonic()
    assert _enable(lis).success
    # the bag's last status shows the enable at once (`up` judges the end state by it)
    vals, st = lis.wait_diag(
        DRIVER, lambda v, s: v["output"] == "enabled", timeout=10, since=t_enable
    )
    assert st.level == b"\x00", st.message


def test_a_second_valve_command_publisher_is_a_latched_fault(rig):
    lis = rig.listener
    lis.subscribe(T.DIAGNOSTICS)
    rig.start(DRIVER, {"driver.enable_on_start": True})
    rig.start("cascade_controller")
    lis.wait_diag(DRIVER, lambda v, s: v.get("command_source") == "accepting", timeout=30)
    pub = lis.node.create_publisher(
        message_class(T.VALVE_COMMAND), T.VALVE_COMMAND.name, T.qos_profile(T.VALVE_COMMAND)
    )
    t0 = time.monotonic()
    vals, st = lis.wait_diag(
        DRIVER, lambda v, s: v["command_source"] == "fault", timeout=15, since=t0
    )
    assert st.level == b"\x02" and "test_listener" in vals["foreign_writers"]
    assert float(vals["valve_written_v"]) == NULL_V
    lis.node.destroy_publisher(pub)


def test_deactivate_nulls_and_an_inactive_driver_refuses_to_enable(rig):
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    lis = rig.listener
    start_driven_axis(rig)

    def transition(tid):
        return _call(lis, ChangeState, f"/{DRIVER}/change_state", transition=Transition(id=tid))

    assert transition(Transition.TRANSITION_DEACTIVATE).success
    t0 = time.monotonic()
    vals, st = lis.wait_diag(DRIVER, lambda v, s: v["lifecycle"] == "inactive", since=t0)
    assert vals["output"] == "disabled" and float(vals["valve_written_v"]) == NULL_V
    assert st.level == b"\x01" and "inactive" in st.message
    res = _enable(lis)
    assert not res.success and "not active" in res.message
    # the reference ends before the re-activation: the lifecycle is under test, not a restart
    # into a reference that ran on while the valve was at null (the law then lunges at the error
    # and may drive a chamber past its sensor's range, a latched fault: the safety net's job)
    next(p for p in rig.procs if p.name == "trajectory_generator").stop(signal.SIGINT)
    assert transition(Transition.TRANSITION_ACTIVATE).success
    res = _enable(lis)
    assert res.success, res.message
    vals, st = lis.wait_diag(DRIVER, lambda v, s: v["output"] == "enabled", since=time.monotonic())
    assert vals["fault"] == "-", vals["fault"]
