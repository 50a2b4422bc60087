"""Parameters, start-up errors, lifecycle and signals of the real node processes.

(c) a rejected parameter update (through the set_parameters service, rclpy's parameter client)
    leaves the old value in force and the reason names the key; accepted updates apply live.
Start-up: a bad value in a params file or on the command line -> one error line naming key and
value, exit code 2, no traceback. SIGINT and SIGTERM stop every node with exit code 0.
"""

from __future__ import annotations

import signal
import time

import pytest
from ros_helpers import CONFIG, DEFAULT_PARAM_FILES, NodeProcess, message_class, new_domain_id

from pneumatic_cascade.core import topics as T

NODES = ("plant_simulator", "cascade_controller", "trajectory_generator")
pytestmark = pytest.mark.ros


def _param(name, value):
    from rclpy.parameter import Parameter

    return Parameter(name, value=value)


def _get(lis, client, *names):
    # a get is idempotent: asked once more if the first response never came (a request sent just
    # after wait_for_services can lose its response while the client's reader is still matching)
    try:
        res = lis.call(client.get_parameters(list(names)))
    except AssertionError:
        res = lis.call(client.get_parameters(list(names)))
    from rclpy.parameter import parameter_value_to_python

    return [parameter_value_to_python(v) for v in res.values]


def _set(lis, client, name, value):
    return lis.call(client.set_parameters([_param(name, value)])).results[0]


# ------------------------------------------------------------------------------------------ (c)
def test_controller_rejects_bad_gain_and_applies_good_one(rig):
    lis = rig.listener
    lis.subscribe(T.DIAGNOSTICS)
    rig.start("cascade_controller")
    client = lis.param_client("cascade_controller")
    assert client.wait_for_services(timeout_sec=20.0)
    key = "controller.kd_n_s_per_m"
    assert _get(lis, client, key) == [1500.0]
    r = _set(lis, client, key, -1.0)
    assert not r.successful
    assert key in r.reason and "-1.0" in r.reason
    assert _get(lis, client, key) == [1500.0]
    r = _set(lis, client, key, "stiff")
    assert not r.successful and key in r.reason
    assert _get(lis, client, key) == [1500.0]
    # a cross check: the safe voltage must lie inside the valve range
    r = _set(lis, client, "controller.safe_voltage_v", 12.0)
    assert not r.successful and "controller.safe_voltage_v" in r.reason
    # accepted: an integer for a float key is stored as float and applied
    r = _set(lis, client, key, 1600)
    assert r.successful, r.reason
    assert _get(lis, client, key) == [1600.0]
    # 'measured' acceleration is not available over the contract: differentiator, said so
    r = _set(lis, client, "controller.acceleration_source", "measured")
    assert r.successful, r.reason
    vals, _ = lis.wait_diag(
        "cascade_controller",
        lambda v, s: v["acceleration_source_used"] == "differentiator",
        timeout=10,
    )
    assert "not available" in vals["acceleration_source_note"]
    # read-only node parameter
    r = _set(lis, client, "autostart", False)
    assert not r.successful


def test_controller_refuses_absurd_gain_with_the_schema_bound_and_describes_it(rig):
    """controller.kd_n_s_per_m = 1e30 over the set_parameters service (another process): refused
    with the schema's bound and reason, the old gain stays; ``describe`` shows the interval and
    reason, a closed interval also as floating_point_range, which rclpy checks before our callback:
    a value beyond it still gets the schema's reason, not rclpy's "out of range"."""
    from pneumatic_cascade.core.config import schema

    lis = rig.listener
    rig.start("cascade_controller")
    client = lis.param_client("cascade_controller")
    assert client.wait_for_services(timeout_sec=20.0)
    kd, phi = "controller.kd_n_s_per_m", "controller.boundary_layer_pa"
    for key, bound in ((kd, "must be <= 1e7 N s/m"), ("controller.lambda_per_s", "must be <= 1e4")):
        r = _set(lis, client, key, 1e30)
        assert not r.successful
        assert f"'{key}' = 1e+30: {bound}" in r.reason and schema()[key].metadata["why"] in r.reason
    r = _set(lis, client, phi, 3.0e6)  # beyond a closed range [0, 2e6]
    assert not r.successful and "out of range" not in r.reason
    assert f"'{phi}' = 3000000.0: must be <= 2e6 Pa" in r.reason, r.reason
    r = _set(lis, client, kd, 40000.0)  # a cross rule with the control period
    assert not r.successful and "K_D·T_s/M̂" in r.reason, r.reason
    assert _get(lis, client, kd, phi, "controller.lambda_per_s") == [1500.0, 5000.0, 60.0]

    res = lis.call(client.describe_parameters([kd, phi]))
    d_kd, d_phi = res.descriptors
    assert d_kd.additional_constraints.startswith("(0, 1e7] N s/m: ")
    assert schema()[kd].metadata["why"] in d_kd.additional_constraints
    assert "valid: (0, 1e7]" in d_kd.description
    assert list(d_kd.floating_point_range) == []  # > 0 is no closed range (would admit 0)
    assert d_phi.additional_constraints.startswith("[0, 2e6] Pa: ")
    (rng,) = d_phi.floating_point_range
    assert (rng.from_value, rng.to_value, rng.step) == (0.0, 2.0e6, 0.0)
    r = _set(lis, client, phi, 2.0e6)  # the closed end itself: accepted
    assert r.successful, r.reason
    assert _get(lis, client, phi) == [2.0e6]


def test_trajectory_rejects_infeasible_and_restarts_on_feasible(rig):
    lis = rig.listener
    lis.subscribe(T.DIAGNOSTICS)
    lis.subscribe(T.REFERENCE)
    rig.start("trajectory_generator", {"trajectory.wait_for_controller": False})  # no controller
    JointState = message_class(T.JOINT_STATES)
    pub = lis.node.create_publisher(JointState, T.JOINT_STATES.name, T.qos_profile(T.JOINT_STATES))
    lis.node.create_timer(
        0.02,
        lambda: pub.publish(
            JointState(name=["axis"], position=[0.4], velocity=[0.0], effort=[0.0])
        ),
    )
    lis.wait_count("reference", 20, timeout=30)
    ref = lis.latest("reference")[1]
    assert abs(ref.points[0].positions[0] - 0.4) < 0.01  # starts from the axis position
    client = lis.param_client("trajectory_generator")
    assert client.wait_for_services(timeout_sec=20.0)
    r = _set(lis, client, "trajectory.amplitude_m", 0.6)  # leaves the 1 m stroke
    assert not r.successful
    assert "trajectory.amplitude_m" in r.reason and "leaves the stroke" in r.reason
    assert _get(lis, client, "trajectory.amplitude_m") == [0.45]
    r = _set(lis, client, "trajectory.omega_rad_s", -2.0)  # schema rule
    assert not r.successful and "trajectory.omega_rad_s" in r.reason
    r = _set(lis, client, "trajectory.amplitude_m", 0.2)
    assert r.successful, r.reason
    vals, _ = lis.wait_diag("trajectory_generator", lambda v, s: v["restarts"] == "1", timeout=10)
    assert "amplitude_m=0.2" in vals["trajectory"]


def test_simulator_mass_and_force_live(rig):
    lis = rig.listener
    lis.subscribe(T.DIAGNOSTICS)
    rig.start("plant_simulator")
    client = lis.param_client("plant_simulator")
    assert client.wait_for_services(timeout_sec=20.0)
    r = _set(lis, client, "plant.mass_kg", -1.0)
    assert not r.successful and "plant.mass_kg" in r.reason
    assert _get(lis, client, "plant.mass_kg") == [1.0]
    r = _set(lis, client, "plant.mass_kg", 3.0)
    assert r.successful, r.reason
    r = _set(lis, client, "plant.external_force_n", -20.0)
    assert r.successful, r.reason
    lis.wait_diag(
        "plant_simulator",
        lambda v, s: float(v["mass_kg"]) == 3.0 and float(v["external_force_n"]) == -20.0,
        timeout=10,
    )
    # a model parameter rebuilds the model and keeps running
    r = _set(lis, client, "friction.coulomb_n", 35.0)
    assert r.successful, r.reason
    lis.wait_diag(
        "plant_simulator",
        lambda v, s: float(v["mass_kg"]) == 3.0,
        timeout=10,
        since=time.monotonic(),
    )


def test_simulator_publish_rate_live(rig):
    """A new ``simulator.publish_rate_hz`` restarts the sample clock (its own thread) at once:
    the samples' stamps are then one new period apart, and the node keeps serving."""
    from pneumatic_cascade.bag.cdr import read_joint_state

    lis = rig.listener
    lis.subscribe(T.DIAGNOSTICS)
    lis.subscribe(T.JOINT_STATES, parse=read_joint_state)
    rig.start("plant_simulator")
    lis.wait_count("joint_states", 100, timeout=30)
    client = lis.param_client("plant_simulator")
    assert client.wait_for_services(timeout_sec=20.0)

    def periods_ms(since):
        st = [m[0] for m in lis.since("joint_states", since)]
        return [(b - a) * 1e-6 for a, b in zip(st, st[1:])]

    assert sorted(periods_ms(0.0))[len(periods_ms(0.0)) // 2] == pytest.approx(1.0, abs=0.01)
    r = _set(lis, client, "simulator.publish_rate_hz", 250.0)
    assert r.successful, r.reason
    t = time.monotonic()
    lis.wait_diag(
        "plant_simulator", lambda v, s: float(v["publish_rate_hz"]) == 250.0, timeout=10, since=t
    )
    t = time.monotonic()
    lis.wait_for(
        lambda: len(lis.since("joint_states", t)) >= 100, timeout=30, what="100 samples at 250 Hz"
    )
    per = periods_ms(t)
    # on the 4 ms grid: a late tick catches up whole steps and publishes the newest sample only
    assert all(abs(p / 4.0 - round(p / 4.0)) < 0.02 and p > 3.9 for p in per), per[:20]
    assert sorted(per)[len(per) // 2] == pytest.approx(4.0, abs=0.01)
    # one clock ticks: a tick of the old 1 kHz loop, had it survived, would find no whole
    # 4 ms step due on most of its ticks (idle ticks: ticks 5x the steps)
    v1, _ = lis.wait_diag("plant_simulator", timeout=10, since=time.monotonic())
    v2, _ = lis.wait_diag("plant_simulator", timeout=10, since=time.monotonic())
    ticks = int(v2["ticks"]) - int(v1["ticks"])
    steps = int(v2["steps"]) - int(v1["steps"])
    assert steps > 100 and ticks <= 1.05 * steps + 5, (ticks, steps)


def test_simulator_sensor_noise_quantisation_delay(rig):
    from pneumatic_cascade.bag.cdr import read_joint_state

    lis = rig.listener
    lis.subscribe(T.DIAGNOSTICS)
    lis.subscribe(T.JOINT_STATES, parse=read_joint_state)
    q = 5e-4
    rig.start(
        "plant_simulator",
        {
            "simulator.position_noise_m": 1e-3,
            "simulator.position_quantum_m": q,
            "simulator.sensor_delay_s": 0.005,
        },
    )
    lis.wait_count("joint_states", 200, timeout=30)
    ys = [y for _st, _n, y, _nv, _v in lis.since("joint_states", 0.0)]
    assert all(abs(y / q - round(y / q)) < 1e-6 for y in ys)  # quantised
    assert len(set(ys)) > 3  # noisy (the plant is at rest)
    vals, _ = lis.wait_diag("plant_simulator", timeout=10, since=0.0)
    assert vals["sensor_delay_steps"] == "5"


# -------------------------------------------------------------------------------- lifecycle
def test_controller_lifecycle_deactivate_publishes_safe_voltage(rig):
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState

    lis = rig.listener
    lis.subscribe(T.VALVE_COMMAND)
    lis.subscribe(T.DIAGNOSTICS)
    rig.start("cascade_controller")
    get_state = lis.node.create_client(GetState, "cascade_controller/get_state")
    change = lis.node.create_client(ChangeState, "cascade_controller/change_state")
    assert get_state.wait_for_service(timeout_sec=20.0)
    assert lis.call(get_state.call_async(GetState.Request())).current_state.label == "active"
    lis.wait_subscribers(T.VALVE_COMMAND.name, 1, timeout=20)  # our subscription matched
    lis.wait_publishers(T.VALVE_COMMAND.name, 1, timeout=20)
    t0 = time.monotonic()
    r = lis.call(
        change.call_async(
            ChangeState.Request(transition=Transition(id=Transition.TRANSITION_DEACTIVATE))
        )
    )
    assert r.success
    lis.wait_for(lambda: lis.since("valve_command", t0), 10, "the safe voltage on deactivate")
    lis.wait_diag("cascade_controller", lambda v, s: v["state"] == "inactive", timeout=10)
    t1 = time.monotonic()
    # (without sensors the active node commands the safe voltage too; inactive: nothing)
    assert all(m.position[0] == 5.0 for m in lis.since("valve_command", t0))
    lis.wait_diag("cascade_controller", timeout=10, since=t1)
    assert lis.since("valve_command", t1) == []
    r = lis.call(
        change.call_async(
            ChangeState.Request(transition=Transition(id=Transition.TRANSITION_ACTIVATE))
        )
    )
    assert r.success
    assert lis.call(get_state.call_async(GetState.Request())).current_state.label == "active"


# ------------------------------------------------------------------------- start-up errors
def _run_to_exit(name, params=None, param_files=DEFAULT_PARAM_FILES, timeout=30.0):
    p = NodeProcess(name, new_domain_id(), params=params, param_files=param_files)
    try:
        rc = p.wait(timeout)
    finally:
        p.kill9()
    return rc, p.output()


@pytest.mark.parametrize(
    "name,key,value",
    [
        ("plant_simulator", "plant.mass_kg", -3.0),
        ("cascade_controller", "controller.kd_n_s_per_m", 0.0),
        ("trajectory_generator", "trajectory.amplitude_m", 0.7),
    ],
)
def test_bad_start_value_exits_2_naming_key(name, key, value):
    rc, out = _run_to_exit(name, {key: value})
    assert rc == 2, out
    assert key in out and str(value) in out, out
    assert "Traceback" not in out, out
    assert len([line for line in out.splitlines() if "ERROR" in line]) == 1, out


def test_bad_value_in_params_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "/**:\n  ros__parameters:\n    controller:\n      lambda_per_s: -60.0\n"
        "    plant:\n      mas_kg: 2.0\n"
    )
    rc, out = _run_to_exit("cascade_controller", param_files=DEFAULT_PARAM_FILES + (bad,))
    assert rc == 2 and "Traceback" not in out, out
    assert "plant.mas_kg" in out or "controller.lambda_per_s" in out, out
    bad.write_text("/**:\n  ros__parameters:\n    controller:\n      lambda_per_s: fast\n")
    rc, out = _run_to_exit("cascade_controller", param_files=DEFAULT_PARAM_FILES + (bad,))
    assert rc == 2 and "controller.lambda_per_s" in out and "fast" in out, out
    rc, out = _run_to_exit("plant_simulator", param_files=(CONFIG / "does-not-exist.yaml",))
    assert rc == 2 and "Traceback" not in out, out


# --------------------------------------------------------------------------------- signals
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signals_stop_cleanly(rig, sig):
    lis = rig.listener
    lis.subscribe(T.DIAGNOSTICS)
    procs = [rig.start(n) for n in NODES]
    for n in ("plant_simulator", "cascade_controller", "trajectory_generator"):
        lis.wait_diag(n, timeout=30, since=0.0)
    for p in procs:
        assert p.stop(sig) == 0, p.output()
        assert "Traceback" not in p.output()


_QUIET_NODE = """
import sys
from pneumatic_cascade.runtime.process import run_node
from rclpy.node import Node

def make():
    node = Node("quiet_node")        # no timer, no subscription: no callback ever runs
    print("made", flush=True)
    return node

sys.exit(run_node(make, "quiet_node"))
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_a_process_whose_executor_never_calls_back(sig):
    """run_node's stop reaches the spin loop through the signal wakeup fd: a node whose main
    thread never runs Python again (all periodic work in a SteadyLoop thread, say) still stops
    on SIGINT/SIGTERM with exit code 0, instead of waiting for a callback that never comes."""
    import subprocess
    import sys

    from ros_helpers import ros_env

    p = subprocess.Popen(
        [sys.executable, "-c", _QUIET_NODE],
        env=ros_env(new_domain_id()),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert p.stdout.readline().strip() == "made"
        time.sleep(0.5)  # into the spin loop
        p.send_signal(sig)
        rc = p.wait(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert rc == 0, p.stdout.read()


def test_trajectory_waits_for_a_controller_that_computes_on_current_samples(rig):
    """A controller in the graph whose commands carry no sample's stamp (its sensor readers have
    not all matched yet: safe commands on its own clock) does not start the reference; commands
    on the samples' stamps do."""
    from builtin_interfaces.msg import Time

    lis = rig.listener
    lis.subscribe(T.REFERENCE)  # with the command publisher below: a controller
    lis.subscribe(T.DIAGNOSTICS)
    rig.start("trajectory_generator")
    JointState = message_class(T.JOINT_STATES)
    js = lis.node.create_publisher(JointState, T.JOINT_STATES.name, T.qos_profile(T.JOINT_STATES))
    cmd = lis.node.create_publisher(
        JointState, T.VALVE_COMMAND.name, T.qos_profile(T.VALVE_COMMAND)
    )
    current = []

    def tick():  # a sample on a 1 ms grid and a command on another stamp or on it
        ns = lis.node.get_clock().now().nanoseconds // 1_000_000 * 1_000_000
        sample = JointState(name=["axis"], position=[0.4], velocity=[0.0], effort=[0.0])
        sample.header.stamp = Time(sec=ns // 10**9, nanosec=ns % 10**9)
        js.publish(sample)
        c = JointState(name=["valve"], position=[5.0])
        off = ns if current else ns + 123_457
        c.header.stamp = Time(sec=off // 10**9, nanosec=off % 10**9)
        cmd.publish(c)

    lis.node.create_timer(0.01, tick)
    lis.wait_diag(
        "trajectory_generator",
        lambda v, s: "computed from a complete sample" in s.message,
        timeout=30,
    )
    lis.wait_diag(
        "trajectory_generator",  # a second window: still waiting
        lambda v, s: "computed from a complete sample" in s.message,
        timeout=30,
    )
    assert lis.counts["reference"] == 0
    current.append(True)
    lis.wait_count("reference", 1, timeout=20)


def test_controller_stamps_no_sample_until_its_reference_reader_matches(rig):
    """Before any reference writer is matched the controller's safe commands carry its own clock;
    with one (no message needed) they carry the sample's stamp: the trajectory's start proof then
    includes the controller's reference reader."""
    from pneumatic_cascade.bag.cdr import read_joint_state

    lis = rig.listener
    lis.subscribe(T.JOINT_STATES, parse=read_joint_state)
    lis.subscribe(T.VALVE_COMMAND, parse=read_joint_state)
    rig.start("plant_simulator")
    rig.start("cascade_controller")
    lis.wait_count("joint_states", 200, timeout=60)
    lis.wait_count("valve_command", 200, timeout=60)

    def matching(t):
        samples = {m[0] for m in lis.since("joint_states", t - 1.0)}
        return [m for m in lis.since("valve_command", t) if m[0] in samples]

    t0 = time.monotonic()
    lis.wait_count("valve_command", 500, timeout=30)
    assert matching(t0) == []
    JointTrajectory = message_class(T.REFERENCE)
    lis.node.create_publisher(JointTrajectory, T.REFERENCE.name, T.qos_profile(T.REFERENCE))
    lis.wait_for(lambda: matching(time.monotonic() - 0.5), 30, "a command on a sample's stamp")
