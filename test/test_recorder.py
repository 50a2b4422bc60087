"""bag_recorder node: real processes over DDS (localhost only, a private ROS_DOMAIN_ID per test).

A small rclpy publisher process of the test's own (``PUBLISHER`` below) feeds the recorder, so these
tests do not depend on the other nodes. Checked: every contract topic recorded with its type and
QoS, no message lost or reordered, log time = receive time (>= the publisher's stamp), the given
parameters in the MCAP metadata, an independent reader (``rosbags``) reads the bag, bare ``.mcap``
output, a namespace, clean close on SIGINT and SIGTERM, and ``kill -9`` losing exactly the open
chunk and nothing else.
"""

from __future__ import annotations

import signal
import sys

import pytest
from ros_helpers import DEFAULT_PARAM_FILES as PARAMS
from ros_helpers import Proc, ros_env
from ros_helpers import new_domain_id as domain_id

from pneumatic_cascade.bag import open_bag
from pneumatic_cascade.core import topics as T

pytestmark = pytest.mark.ros

# pneumatic_cascade.nodes.bag_recorder (READY_MARKER, CONFIG_RECORD, ...) is imported where used: it
# imports rclpy, which collecting the fast tier (make test-fast, this file deselected) must not.


def start_recorder(procs, domain, out, extra=()):
    from pneumatic_cascade.nodes.bag_recorder import READY_MARKER

    argv = [sys.executable, "-m", "pneumatic_cascade.nodes.bag_recorder", "--ros-args"]
    for f in PARAMS:
        argv += ["--params-file", str(f)]
    argv += ["-p", f"recorder.output_path:={out}", *extra]
    rec = Proc(argv, ros_env(domain))
    procs.append(rec)
    rec.wait_for(READY_MARKER)
    return rec


#: The test's publisher: ``all N`` publishes N messages on every contract topic (payload index i
#: in a float field, stamp = time.time_ns() at publishing); ``stream N`` publishes joint_states
#: (payload i) at a few kHz, several chunks a second, and reads the recorder's diagnostics while it
#: does; once they show at least N received and an open chunk (not all on disk) it stops and prints
#: ``READY on_disk=<n> total=<m> published=<k>``. Streaming until then means the recorder's idle
#: flush (a chunk that stayed open a whole 1 Hz period) cannot have emptied the open chunk.
PUBLISHER = r"""
import sys, time
import rclpy
from rclpy.node import Node
from rclpy.executors import SingleThreadedExecutor
from pneumatic_cascade.core import topics as T
from pneumatic_cascade.nodes.bag_recorder import message_class
from sensor_msgs.msg import JointState, FluidPressure
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

mode, n = sys.argv[1], int(sys.argv[2])
rclpy.init()
node = Node("test_publisher")
ex = SingleThreadedExecutor(); ex.add_node(node)
pubs = {t.name: node.create_publisher(message_class(t.msg_type), t.name, T.qos_profile(t))
        for t in T.ALL_TOPICS}
if mode == "stream":   # deep publisher queue: nothing dropped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {T.JOINT_STATES.name: node.create_publisher(JointState, T.JOINT_STATES.name, deep)}
end = time.time() + 60
while any(p.get_subscription_count() == 0 for p in pubs.values()) and time.time() < end:
    time.sleep(0.01)
print("matched", flush=True)
time.sleep(0.5)

def stamp(msg):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(), 10**9)

def make(name, i):
    if name in (T.JOINT_STATES.name, T.VALVE_COMMAND.name, T.CONTROLLER_STATE.name):
        m = JointState(name=["axis"], position=[float(i)], velocity=[0.0], effort=[0.0])
    elif name.startswith("chamber"):
        m = FluidPressure(fluid_pressure=float(i))
    elif name == T.REFERENCE.name:
        m = JointTrajectory(joint_names=["axis"], points=[JointTrajectoryPoint(
            positions=[float(i)], velocities=[0.0], accelerations=[0.0], effort=[0.0])])
    else:
        m = DiagnosticArray(status=[DiagnosticStatus(name="test_publisher", message=str(i),
                                                     values=[KeyValue(key="i", value=str(i))])])
    stamp(m)
    return m

if mode == "all":
    for i in range(n):
        for name, p in pubs.items():
            p.publish(make(name, i))
        time.sleep(0.001)
    print("published", n, flush=True)
    time.sleep(1.0)
else:
    seen = {}
    def on_diag(msg):
        for st in msg.status:
            if st.name.endswith("bag_recorder"):
                seen.update({kv.key: kv.value for kv in st.values})
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, T.qos_profile(T.DIAGNOSTICS))
    p = pubs[T.JOINT_STATES.name]
    i, end = 0, time.time() + 90
    while time.time() < end:
        p.publish(make(T.JOINT_STATES.name, i))
        i += 1
        time.sleep(0.0002)
        if i % 10 == 0:
            seen.clear()
            ex.spin_once(timeout_sec=0.0)
            if seen and int(seen["count:/joint_states"]) >= n and \
                    int(seen["messages_on_disk"]) < int(seen["messages"]):
                print("READY on_disk=%s total=%s joint_states=%s published=%d"
                      % (seen["messages_on_disk"], seen["messages"],
                         seen["count:/joint_states"], i),
                      flush=True)
                break
    else:
        print("never ready; last diagnostics:", seen, flush=True)
    time.sleep(20)
"""


def run_publisher(procs, domain, mode, n):
    pub = Proc([sys.executable, "-c", PUBLISHER, mode, str(n)], ros_env(domain))
    procs.append(pub)
    return pub


def test_records_every_contract_topic(procs, tmp_path):
    from pneumatic_cascade.nodes.bag_recorder import CONFIG_RECORD, PARAMETERS_RECORD

    dom = domain_id()
    out = tmp_path / "bag"
    rec = start_recorder(procs, dom, out, ["-p", "plant.mass_kg:=3.0", "-p", "test.extra:=hello"])
    n = 300
    pub = run_publisher(procs, dom, "all", n)
    pub.wait_for(r"published", timeout=90)
    assert pub.p.wait(30) == 0, pub.output()
    assert rec.stop(signal.SIGINT) == 0, rec.output()
    assert "bag closed" in rec.output()

    assert (out / "metadata.yaml").is_file()
    bag = open_bag(out)
    assert bag.has_summary and not bag.truncated and bag.report.ok
    assert not bag.warnings, bag.warnings
    topics = bag.topics
    for t in T.ALL_TOPICS:
        name = t.name if t.name.startswith("/") else "/" + t.name
        assert name in topics, f"{name} missing from {list(topics)}"
        info = topics[name]
        assert info.msg_type == t.msg_type
        q = info.qos_profiles[0]
        assert (
            q["depth"] == t.depth and q["reliability"] == "reliable" and q["history"] == "keep_last"
        )
        if t is not T.DIAGNOSTICS:
            assert info.message_count == n, (name, info.message_count)
    # the recorder's own diagnostics are recorded too
    assert topics["/diagnostics"].message_count >= n
    per_topic = {}
    for topic, log_ns, pub_ns, msg in bag.iter_messages(decode=True):
        if topic == "/diagnostics":
            st = msg.status[0]
            if st.name != "test_publisher":
                assert st.name.endswith("bag_recorder")
                continue
            value = float(st.message)
        elif topic.startswith("/chamber"):
            value = msg.fluid_pressure
        elif topic == "/reference":
            value = msg.points[0].positions[0]
        else:
            value = msg.position[0]
        per_topic.setdefault(topic, []).append(value)
        # poll mode: log time = DDS reception, publish time = the publisher's source timestamp
        assert msg.stamp <= pub_ns <= log_ns, (topic, msg.stamp, pub_ns, log_ns)
        assert log_ns - msg.stamp < 5_000_000_000, (topic, log_ns - msg.stamp)
    for topic, values in per_topic.items():
        assert values == [float(i) for i in range(n)], f"{topic}: lost or reordered messages"

    # the configuration it was given
    given = bag.metadata_values(PARAMETERS_RECORD)
    assert given["plant.mass_kg"] == 3.0 and given["test.extra"] == "hello"
    assert given["controller.kd_n_s_per_m"] == 1500.0  # from the params files
    cfg = bag.metadata_values(CONFIG_RECORD)
    assert cfg["source"] == "bag_recorder" and cfg["plant.mass_kg"] == 3.0
    assert cfg["recorder.output_path"] == str(out)
    from pneumatic_cascade.core.config import from_flat, schema

    assert from_flat({k: v for k, v in cfg.items() if k in schema()}).plant.mass_kg == 3.0

    # an independent reader
    from rosbags.highlevel import AnyReader

    with AnyReader([out]) as reader:
        count = 0
        for conn, _t, raw in reader.messages():
            if conn.topic == "/joint_states":
                reader.deserialize(raw, conn.msgtype)
            count += 1
    assert count == bag.message_count


def test_bare_mcap_namespace_callback_mode_and_sigterm(procs, tmp_path):
    dom = domain_id()
    out = tmp_path / "run.mcap"
    rec = start_recorder(
        procs,
        dom,
        out,
        ["-r", "__ns:=/axis2", "-p", "recorder.compression:=zstd", "-p", "receive_mode:=callback"],
    )
    assert "receive mode callback" in rec.output()
    pub = Proc(
        [sys.executable, "-c", PUBLISHER, "all", "50", "--ros-args", "-r", "__ns:=/axis2"],
        ros_env(dom),
    )
    procs.append(pub)
    pub.wait_for("published", timeout=90)
    assert pub.p.wait(30) == 0, pub.output()
    assert not (tmp_path / "metadata.yaml").exists()
    assert rec.stop(signal.SIGTERM) == 0, rec.output()
    bag = open_bag(out)
    assert bag.message_counts["/axis2/joint_states"] == 50
    for _t, log_ns, pub_ns, msg in bag.iter_messages(topics=["/axis2/valve_command"], decode=True):
        assert pub_ns == log_ns >= msg.stamp  # callback mode: no message info
    assert bag.has_summary and not bag.truncated
    names = set(bag.topics)
    assert "/axis2/joint_states" in names and "/axis2/controller/state" in names
    assert "/diagnostics" in names  # absolute: not namespaced
    assert all(n.startswith("/axis2/") for n in names - {"/diagnostics"})


def test_bad_recorder_parameter_is_a_clean_error(procs, tmp_path):
    dom = domain_id()
    argv = [
        sys.executable,
        "-m",
        "pneumatic_cascade.nodes.bag_recorder",
        "--ros-args",
        "-p",
        f"recorder.output_path:={tmp_path / 'b'}",
        "-p",
        "recorder.compression:=rar",
    ]
    p = Proc(argv, ros_env(dom))
    procs.append(p)
    assert p.p.wait(60) == 2, p.output()
    assert "recorder.compression" in p.output() and "Traceback" not in p.output()
    (tmp_path / "file").write_text("x")
    argv = [
        sys.executable,
        "-m",
        "pneumatic_cascade.nodes.bag_recorder",
        "--ros-args",
        "-p",
        f"recorder.output_path:={tmp_path / 'file'}",
    ]
    p = Proc(argv, ros_env(dom))
    procs.append(p)
    assert p.p.wait(60) == 2, p.output()
    assert "recorder.output_path" in p.output() and "Traceback" not in p.output()


def test_kill9_loses_only_the_open_chunk(procs, tmp_path):
    dom = domain_id()
    out = tmp_path / "bag"
    rec = start_recorder(procs, dom, out)
    pub = run_publisher(procs, dom, "stream", 1500)
    m = pub.wait_for(
        r"READY on_disk=(\d+) total=(\d+) joint_states=(\d+) published=(\d+)", timeout=150
    )
    rec.kill()  # SIGKILL, no chance to finish the file
    on_disk, total, received, published = (int(g) for g in m.groups())
    assert on_disk < total and received <= published

    assert not (out / "metadata.yaml").exists()
    bag = open_bag(out)  # a bag directory without metadata.yaml
    assert bag.truncated and not bag.has_summary
    js = [
        msg.position[0]
        for topic, _l, _p, msg in bag.iter_messages(decode=True)
        if topic == "/joint_states"
    ]
    report = bag.report
    assert report.bad_chunks == 0 and report.chunks >= 1
    # at least what the recorder had on disk when it said so, and a contiguous prefix of what it
    # received (its 1 Hz timer may write the open chunk between that report and the kill)
    assert report.messages >= on_disk, (report, on_disk)
    assert js == [float(i) for i in range(len(js))]
    # the loss is at most the open chunk: of the `total` messages (all topics) received when it
    # reported, all but less than one chunk's worth are on disk after the kill (a joint_states
    # record is the smallest, so it bounds the messages in a chunk)
    from pneumatic_cascade.bag.cdr import JointState, encode_joint_state
    from pneumatic_cascade.core.config import load_config

    chunk = load_config(PARAMS).recorder.chunk_size_bytes
    record = 31 + len(encode_joint_state(JointState(0, ("axis",), (0.0,), (0.0,), (0.0,), "")))
    assert total - report.messages <= chunk // record + 1, (total, report.messages, chunk // record)
