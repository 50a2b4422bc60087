"""One commander: the real plant_simulator applies valve_command only from its configured node.

(a) Closed loop (simulator, controller, trajectory as processes); a second node (the test
    process' listener, ``/test_listener``) publishes 0 V: the simulator names it at ERROR, the
    valve goes to null, no command is applied any more and the 0 V never was.
(b) Handover by ``simulator.commander_node``: refused while the old commander still publishes;
    with it stopped, setting the parameter to the new node clears the fault and its commands are
    applied.
"""

from __future__ import annotations

import time

import pytest
from ros_helpers import CONFIG, DEFAULT_PARAM_FILES, message_class

from pneumatic_cascade.bag.cdr import read_joint_state
from pneumatic_cascade.core import topics as T

NULL_V = 5.0
ERROR = b"\x02"
FOREIGN = "/test_listener"
SIM = "plant_simulator"
pytestmark = pytest.mark.ros


def _publisher(lis, volts):
    """A 100 Hz valve_command publisher on the listener node, sending ``volts[0]`` (stamp 0)."""
    JointState = message_class(T.VALVE_COMMAND)
    pub = lis.node.create_publisher(
        JointState, T.VALVE_COMMAND.name, T.qos_profile(T.VALVE_COMMAND)
    )
    lis.node.create_timer(
        0.01, lambda: pub.publish(JointState(name=["valve"], position=[volts[0]]))
    )


def _set_commander(lis, client, name):
    from rclpy.parameter import Parameter

    return lis.call(
        client.set_parameters([Parameter("simulator.commander_node", value=name)])
    ).results[0]


def test_foreign_writer_nulls_the_valve_and_is_named(rig):
    lis = rig.listener
    lis.subscribe(T.DIAGNOSTICS)
    lis.subscribe(T.VALVE_COMMAND, parse=read_joint_state)  # (stamp_ns, n, U, ...)
    files = DEFAULT_PARAM_FILES + (CONFIG / "controller_robust.yaml",)
    sim = rig.start(SIM, param_files=files)
    rig.start("cascade_controller", param_files=files)
    rig.start("trajectory_generator", param_files=files)
    lis.wait_diag(
        SIM,
        lambda v, s: (
            v["command_source"] == "accepting"
            and int(v["commands_valid"]) > 200
            and v["foreign_writers"] == "-"
        ),
        timeout=60,
    )
    _publisher(lis, [0.0])
    t0 = time.monotonic()
    vals, st = lis.wait_diag(SIM, lambda v, s: s.level == ERROR, timeout=20, since=t0)
    assert FOREIGN in st.message and "/cascade_controller" in st.message, st.message
    assert vals["command_source"] == "fault" and vals["foreign_writers"] == FOREIGN
    # the controller keeps sending; none of it (nor the 0 V) is applied: the valve stays at null
    n_valid, n_refused = int(vals["commands_valid"]), int(vals["commands_refused"])
    vals, st = lis.wait_diag(
        SIM,
        lambda v, s: int(v["commands_refused"]) > n_refused + 100,
        timeout=20,
        since=time.monotonic(),
    )
    assert st.level == ERROR and FOREIGN in st.message
    assert int(vals["commands_valid"]) == n_valid
    assert float(vals["valve_applied_v"]) == NULL_V
    # the last command applied was the controller's: an applied 0 V would have stayed the last
    # one, unless the controller itself sent exactly 0 V (saturated; its messages have a stamp)
    if float(vals["valve_command_last_v"]) == 0.0:
        assert any(m[0] != 0 and m[2] == 0.0 for m in lis.since("valve_command", 0.0))
    assert sim.alive()


def test_handover_by_the_parameter(rig):
    lis = rig.listener
    lis.subscribe(T.DIAGNOSTICS)
    rig.start(SIM, {"simulator.command_timeout_s": 2.0})
    ctrl = rig.start("cascade_controller")
    client = lis.param_client(SIM)
    assert client.wait_for_services(timeout_sec=20.0)
    lis.wait_diag(SIM, lambda v, s: v["command_source"] == "accepting", timeout=30)
    # the new commander starts first: until the handover it is a foreign writer
    _publisher(lis, [6.5])
    lis.wait_diag(
        SIM, lambda v, s: v["foreign_writers"] == FOREIGN and s.level == ERROR, timeout=20
    )
    r = _set_commander(lis, client, "test_listener")
    assert not r.successful and "/cascade_controller" in r.reason, r.reason
    r = _set_commander(lis, client, "2nd")
    assert not r.successful and "simulator.commander_node" in r.reason and "'2nd'" in r.reason
    # the old commander stops: still latched (null) until the parameter names the new one
    ctrl.stop()
    vals, st = lis.wait_diag(SIM, lambda v, s: v["valve_command_writers"] == FOREIGN, timeout=30)
    assert st.level == ERROR and float(vals["valve_applied_v"]) == NULL_V
    r = _set_commander(lis, client, "test_listener")
    assert r.successful, r.reason
    vals, st = lis.wait_diag(
        SIM,
        lambda v, s: v["command_source"] == "accepting" and float(v["valve_applied_v"]) == 6.5,
        timeout=20,
        since=time.monotonic(),
    )
    assert vals["commander"] == FOREIGN and vals["foreign_writers"] == "-"
    assert st.level != ERROR, st.message


def test_trajectory_waits_until_the_plant_applies_the_controllers_commands(rig):
    """The controller's writer may match before the plant's reader: the trajectory starts only
    once the plant says in /diagnostics that it applies that controller's commands. Here the
    simulator names another commander, so the controller is a foreign writer; naming the
    controller starts the trajectory."""
    lis = rig.listener
    lis.subscribe(T.DIAGNOSTICS)
    lis.subscribe(T.REFERENCE)
    files = DEFAULT_PARAM_FILES + (CONFIG / "controller_robust.yaml",)
    rig.start(SIM, {"simulator.commander_node": "test_listener"}, param_files=files)
    rig.start("cascade_controller", param_files=files)
    rig.start("trajectory_generator", param_files=files)
    client = lis.param_client(SIM)
    assert client.wait_for_services(timeout_sec=20.0)
    want = f"waiting for {SIM} to apply the valve_command of /cascade_controller"
    lis.wait_diag("trajectory_generator", lambda v, s: want in s.message, timeout=60)
    t0 = time.monotonic()
    lis.wait_diag(  # two more statuses: still waiting, nothing streamed
        "trajectory_generator", lambda v, s: want in s.message, timeout=20, since=t0 + 1.0
    )
    assert lis.counts["reference"] == 0
    r = _set_commander(lis, client, "cascade_controller")
    assert r.successful, r.reason
    lis.wait_count("reference", 1, timeout=30)
    vals, st = lis.wait_diag(SIM, lambda v, s: v["command_source"] == "accepting", timeout=20)
    assert vals["commander"] == "/cascade_controller"
