"""BagWriter output read by independent readers: rosbags AnyReader (bag dir and bare file),
mcap_ros2, and the mcap library (CRCs, summary, metadata)."""

import time
import warnings
from pathlib import Path

import pytest
import yaml

from pneumatic_cascade.bag import BagError, BagWriter, cdr, open_bag, schemas
from pneumatic_cascade.bag.qos import to_v9_yaml
from pneumatic_cascade.core import topics

NS = 1_000_000_000
T0 = 1_765_000_000 * NS


def contract_messages(n_ticks=400):
    """(topic, log_time, publish_time, msg_type, decoded message) for every contract topic."""
    out = []
    for k in range(n_ticks):
        stamp = T0 + k * 1_000_000
        recv = stamp + 50_000
        y = 0.1 + 1e-4 * k
        out += [
            (
                topics.JOINT_STATES.name,
                recv,
                stamp,
                topics.JOINT_STATES.msg_type,
                cdr.JointState(stamp, ("axis",), (y,), (0.01 * k,), (12.5,)),
            ),
            (
                topics.CHAMBER1_PRESSURE.name,
                recv + 1,
                stamp,
                topics.CHAMBER1_PRESSURE.msg_type,
                cdr.FluidPressure(stamp, 3e5 + k, 0.0),
            ),
            (
                topics.CHAMBER2_PRESSURE.name,
                recv + 2,
                stamp,
                topics.CHAMBER2_PRESSURE.msg_type,
                cdr.FluidPressure(stamp, 2e5 - k, 4.0),
            ),
            (
                topics.REFERENCE.name,
                recv + 3,
                stamp,
                topics.REFERENCE.msg_type,
                cdr.JointTrajectory(
                    stamp,
                    ("axis",),
                    (cdr.JointTrajectoryPoint((y,), (0.1,), (0.2,), (0.3,), k * 1_000_000),),
                ),
            ),
            (
                topics.VALVE_COMMAND.name,
                recv + 4,
                stamp,
                topics.VALVE_COMMAND.msg_type,
                cdr.JointState(stamp, ("valve",), (5.0 + 1e-3 * k,)),
            ),
            (
                topics.CONTROLLER_STATE.name,
                recv + 5,
                stamp,
                topics.CONTROLLER_STATE.msg_type,
                cdr.JointState(stamp, ("e", "s", "g_d", "u_hat"), (1e-4, 2e-3, -1.5, 5.1)),
            ),
        ]
        if k % 100 == 0:
            out.append(
                (
                    topics.DIAGNOSTICS.name,
                    recv + 6,
                    stamp,
                    topics.DIAGNOSTICS.msg_type,
                    cdr.DiagnosticArray(
                        stamp,
                        (
                            cdr.DiagnosticStatus(
                                0, "controller", "ok", "axis", (cdr.KeyValue("tick_p99_ms", "1.1"),)
                            ),
                        ),
                    ),
                )
            )
    return out


def write_bag(path, messages, **kw):
    with BagWriter(path, **kw) as w:
        for t in topics.ALL_TOPICS:
            w.add_topic(t.name, t.msg_type)
        w.write_metadata(
            {"gains": {"kp": 1.5, "lambda": 20.0}, "run": "test", "ticks": 400}, name="run"
        )
        for topic, lt, pt, _mt, m in messages:
            w.write(topic, cdr.encode(m), lt, pt)
    return w


def as_tuple(msg_type, o):
    """A rosbags / mcap_ros2 decoded object -> our namedtuple."""
    stamp = o.header.stamp.sec * NS + o.header.stamp.nanosec
    frame = o.header.frame_id
    f = lambda a: tuple(float(x) for x in a)  # noqa: E731
    if msg_type == "sensor_msgs/msg/JointState":
        return cdr.JointState(
            stamp, tuple(o.name), f(o.position), f(o.velocity), f(o.effort), frame
        )
    if msg_type == "sensor_msgs/msg/FluidPressure":
        return cdr.FluidPressure(stamp, o.fluid_pressure, o.variance, frame)
    if msg_type == "trajectory_msgs/msg/JointTrajectory":
        return cdr.JointTrajectory(
            stamp,
            tuple(o.joint_names),
            tuple(
                cdr.JointTrajectoryPoint(
                    f(p.positions),
                    f(p.velocities),
                    f(p.accelerations),
                    f(p.effort),
                    p.time_from_start.sec * NS + p.time_from_start.nanosec,
                )
                for p in o.points
            ),
            frame,
        )
    status = []
    for s in o.status:
        level = s.level[0] if isinstance(s.level, (bytes, bytearray)) else int(s.level)
        status.append(
            cdr.DiagnosticStatus(
                level,
                s.name,
                s.message,
                s.hardware_id,
                tuple(cdr.KeyValue(v.key, v.value) for v in s.values),
            )
        )
    return cdr.DiagnosticArray(stamp, tuple(status), frame)


def by_topic(items):
    out = {}
    for topic, lt, msg in items:
        out.setdefault(topic, []).append((lt, msg))
    return out


@pytest.fixture(scope="module")
def messages():
    return contract_messages()


@pytest.mark.parametrize("bag_dir", [True, False])
@pytest.mark.parametrize("compression", ["none", "zstd", "lz4"])
def test_rosbags_anyreader_reads_our_bag(tmp_path, messages, bag_dir, compression):
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import QosDurability, QosHistory, QosReliability

    path = tmp_path / ("bag" if bag_dir else "bag.mcap")
    w = write_bag(path, messages, bag_dir=bag_dir, compression=compression, chunk_size=4096)
    assert w.chunk_count > 5
    target = path if bag_dir else w.file_path
    expected = by_topic((t, lt, m) for t, lt, _pt, _mt, m in messages)
    # default_typestore=None: rosbags builds the types from our schema texts
    with AnyReader([Path(target)]) as r:
        conns = {c.topic: c for c in r.connections}
        assert set(conns) == {t.name for t in topics.ALL_TOPICS}
        for t in topics.ALL_TOPICS:
            c = conns[t.name]
            assert c.msgtype == t.msg_type
            assert c.msgcount == len(expected[t.name])
            (q,) = c.ext.offered_qos_profiles
            assert q.depth == t.depth and q.history == QosHistory.KEEP_LAST
            assert (
                q.reliability == QosReliability.RELIABLE and q.durability == QosDurability.VOLATILE
            )
        got = by_topic(
            (c.topic, ts, as_tuple(c.msgtype, r.deserialize(raw, c.msgtype)))
            for c, ts, raw in r.messages()
        )
    assert got == expected


def test_mcap_ros2_reads_our_bag(tmp_path, messages):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        from mcap_ros2.reader import read_ros2_messages
    path = tmp_path / "b.mcap"
    write_bag(path, messages, compression="zstd", chunk_size=8192)
    got = by_topic(
        (m.channel.topic, m.log_time_ns, as_tuple(m.schema.name, m.ros_msg))
        for m in read_ros2_messages(str(path))
    )
    assert got == by_topic((t, lt, m) for t, lt, _pt, _mt, m in messages)
    pub = {
        (m.channel.topic, m.log_time_ns): m.publish_time_ns for m in read_ros2_messages(str(path))
    }
    assert all(pub[(t, lt)] == pt for t, lt, pt, _mt, _m in messages)


def test_mcap_library_validates_file(tmp_path, messages):
    from mcap.reader import make_reader
    from mcap.stream_reader import StreamReader

    path = tmp_path / "b.mcap"
    write_bag(path, messages, compression="lz4", chunk_size=4096)
    with open(path, "rb") as f:
        kinds = [type(rec).__name__ for rec in StreamReader(f, validate_crcs=True).records]
    assert kinds[0] == "Header" and kinds[-1] == "Footer" and "DataEnd" in kinds
    with open(path, "rb") as f:
        r = make_reader(f)
        header = r.get_header()
        assert header.profile == "ros2" and header.library.startswith("pneumatic_cascade.bag/")
        s = r.get_summary()
        assert s.statistics.message_count == len(messages)
        assert {s.channels[c].topic: n for c, n in s.statistics.channel_message_counts.items()} == {
            t.name: sum(1 for m in messages if m[0] == t.name) for t in topics.ALL_TOPICS
        }
        assert all(ci.compression == "lz4" for ci in s.chunk_indexes)
        assert all(
            sc.encoding == "ros2msg" and sc.data.decode() == schemas.message_definition(sc.name)
            for sc in s.schemas.values()
        )
        for ch in s.channels.values():
            assert ch.message_encoding == "cdr"
            assert ch.metadata["topic_type_hash"] == schemas.type_hash(s.schemas[ch.schema_id].name)
            assert ch.metadata["offered_qos_profiles"] == to_v9_yaml(
                topics.offered_qos_yaml(topics.BY_NAME[ch.topic])
            )
        meta = {m.name: m.metadata for m in r.iter_metadata()}
    assert set(meta) == {"run", "rosbag2"}
    assert meta["run"] == {"gains": '{"kp": 1.5, "lambda": 20.0}', "run": "test", "ticks": "400"}
    info = yaml.safe_load(meta["rosbag2"]["serialized_metadata"])
    assert info["version"] == 9 and info["message_count"] == len(messages)


def test_metadata_yaml(tmp_path, messages):
    path = tmp_path / "run1"
    w = write_bag(path, messages, bag_dir=True)
    assert w.file_path == path / "run1_0.mcap"
    doc = yaml.safe_load((path / "metadata.yaml").read_text())
    info = doc["rosbag2_bagfile_information"]
    assert info["version"] == 9
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["run1_0.mcap"]
    log_times = [m[1] for m in messages]
    assert info["message_count"] == len(messages)
    assert info["starting_time"]["nanoseconds_since_epoch"] == min(log_times)
    assert info["duration"]["nanoseconds"] == max(log_times) - min(log_times)
    assert info["files"][0]["message_count"] == len(messages)
    bag = open_bag(path)
    assert bag.warnings == []
    for entry in info["topics_with_message_count"]:
        tm = entry["topic_metadata"]
        t = bag.topics[tm["name"]]
        # exactly the file's profiles (rosbags returns nothing on a mismatch)
        assert tm["offered_qos_profiles"] == yaml.safe_load(t.qos)
        assert tm["offered_qos_profiles"][0]["reliability"] == "reliable"
        assert tm["type"] == t.msg_type and tm["type_description_hash"] == t.type_hash
        assert entry["message_count"] == t.message_count


def test_qos_handling(tmp_path):
    path = tmp_path / "q.mcap"
    with BagWriter(path) as w:
        w.add_topic("/axis2/joint_states", "sensor_msgs/JointState")  # namespaced contract topic
        w.add_topic("controller/state", "sensor_msgs/msg/JointState")  # depth 100
        w.add_topic("other", "sensor_msgs/msg/FluidPressure")  # not in the contract
        w.add_topic(
            "ints",
            "sensor_msgs/msg/FluidPressure",
            qos_yaml=topics.offered_qos_yaml(topics.DIAGNOSTICS),
        )  # integer (v8) form given
    t = open_bag(path).topics
    assert t["/axis2/joint_states"].msg_type == "sensor_msgs/msg/JointState"
    assert t["/axis2/joint_states"].qos_profiles[0]["depth"] == 10
    assert t["controller/state"].qos_profiles[0]["depth"] == 100
    assert t["other"].qos == ""
    q = t["ints"].qos_profiles[0]
    assert (q["history"], q["reliability"], q["durability"], q["liveliness"]) == (
        "keep_last",
        "reliable",
        "volatile",
        "automatic",
    )


def test_writer_api_errors(tmp_path):
    path = tmp_path / "e.mcap"
    w = BagWriter(path)
    assert w.add_topic("joint_states", "sensor_msgs/msg/JointState") == 1
    assert w.add_topic("joint_states", "sensor_msgs/msg/JointState") == 1
    with pytest.raises(BagError):
        w.add_topic("joint_states", "sensor_msgs/msg/FluidPressure")
    with pytest.raises(BagError):
        w.write("nope", b"\x00\x01\x00\x00", 1)
    with pytest.raises(BagError):
        w.write("joint_states", b"\x00\x01\x00\x00", -1)
    with pytest.raises(BagError):
        w.add_topic("x", "geometry_msgs/msg/NoSuchType")
    w.write("joint_states", bytearray(cdr.encode(cdr.JointState(1, ("axis",), (1.0,)))), 5)
    assert w.message_count == 1 and w.messages_flushed == 0
    w.close()
    w.close()  # idempotent
    assert w.messages_flushed == 1
    with pytest.raises(BagError):
        w.write("joint_states", b"\x00\x01\x00\x00", 1)
    with pytest.raises(BagError):
        BagWriter(path)  # exists
    BagWriter(path, overwrite=True).close()
    assert open_bag(path).message_count == 0
    with pytest.raises(BagError):
        BagWriter(path, compression="gzip")
    d = tmp_path / "dir"
    BagWriter(d, bag_dir=True).close()
    with pytest.raises(BagError):
        BagWriter(d, bag_dir=True)
    BagWriter(d, bag_dir=True, overwrite=True).close()


def test_context_manager_finishes_on_exception(tmp_path):
    path = tmp_path / "x.mcap"
    with pytest.raises(RuntimeError):
        with BagWriter(path) as w:
            w.add_topic("joint_states", "sensor_msgs/msg/JointState")
            w.write("joint_states", cdr.encode(cdr.JointState(1, ("axis",), (1.0,))), 10)
            raise RuntimeError("boom")
    bag = open_bag(path)
    assert bag.has_summary and bag.message_count == 1 and not bag.truncated


def test_write_cost(tmp_path, capsys):
    """write() with raw CDR: about 5 us per message is the budget (printed, loosely checked)."""
    data = cdr.encode(cdr.JointState(1, ("axis",), (0.1,), (0.2,), (0.3,)))
    best = float("inf")
    with BagWriter(tmp_path / "speed.mcap") as w:
        w.add_topic("joint_states", "sensor_msgs/msg/JointState")
        write = w.write
        for rep in range(5):
            c0 = time.process_time()
            for k in range(20000):
                write("joint_states", data, T0 + rep * 20000 + k)
            best = min(best, (time.process_time() - c0) / 20000)
    with capsys.disabled():
        print("\nBagWriter.write: %.2f us per message (CPU)" % (best * 1e6))
    assert best < 100e-6
