"""open_bag on bags from independent writers (rosbags.rosbag2.Writer version 9 + mcap storage,
mcap_ros2 / mcap writers with records inside chunks or unchunked), options, and bad inputs."""

import numpy as np
import pytest
import yaml

from pneumatic_cascade.bag import BagError, BagWriter, cdr, open_bag, schemas
from pneumatic_cascade.core import topics

NS = 1_000_000_000
T0 = 1_765_000_000 * NS


# ------------------------------------------------------------------ bags written by rosbags


def _rosbags_store():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _qos(depth, reliable=True):
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    inf = QosTime(9223372036, 854775807)
    return Qos(
        QosHistory.KEEP_LAST,
        depth,
        QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
        QosDurability.VOLATILE,
        inf,
        inf,
        QosLiveliness.AUTOMATIC,
        inf,
        False,
    )


def write_rosbags_bag(path, n=300, compress=False):
    """A bag written by rosbags (independent of our writer); returns what was written."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

    ts = _rosbags_store()
    T = ts.types

    def header(stamp):
        sec, nsec = divmod(stamp, NS)
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="base"
        )

    written = []
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if compress:
        w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with w:
        c_js = w.add_connection(
            "/joint_states",
            "sensor_msgs/msg/JointState",
            typestore=ts,
            offered_qos_profiles=[_qos(10)],
        )
        c_p = w.add_connection(
            "/chamber1/pressure",
            "sensor_msgs/msg/FluidPressure",
            typestore=ts,
            offered_qos_profiles=[_qos(5, reliable=False)],
        )
        c_ref = w.add_connection("/reference", "trajectory_msgs/msg/JointTrajectory", typestore=ts)
        c_s = w.add_connection("/rosout_like", "std_msgs/msg/String", typestore=ts)
        for k in range(n):
            stamp = T0 + k * 1_000_000
            js = T["sensor_msgs/msg/JointState"](
                header=header(stamp),
                name=["axis"],
                position=np.array([0.001 * k]),
                velocity=np.array([0.5]),
                effort=np.array([], dtype=np.float64),
            )
            p = T["sensor_msgs/msg/FluidPressure"](
                header=header(stamp), fluid_pressure=3e5 + k, variance=1.0
            )
            ref = T["trajectory_msgs/msg/JointTrajectory"](
                header=header(stamp),
                joint_names=["axis"],
                points=[
                    T["trajectory_msgs/msg/JointTrajectoryPoint"](
                        positions=np.array([0.1]),
                        velocities=np.array([0.2]),
                        accelerations=np.array([0.3]),
                        effort=np.array([0.4]),
                        time_from_start=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=k),
                    )
                ],
            )
            for conn, msg, typ in (
                (c_js, js, "sensor_msgs/msg/JointState"),
                (c_p, p, "sensor_msgs/msg/FluidPressure"),
                (c_ref, ref, "trajectory_msgs/msg/JointTrajectory"),
            ):
                data = bytes(ts.serialize_cdr(msg, typ))
                w.write(conn, stamp + 1000, data)
                written.append((conn.topic, stamp + 1000, data))
            if k % 50 == 0:
                data = bytes(
                    ts.serialize_cdr(
                        T["std_msgs/msg/String"](data="tick %d" % k), "std_msgs/msg/String"
                    )
                )
                w.write(c_s, stamp + 2000, data)
                written.append((c_s.topic, stamp + 2000, data))
    return written


@pytest.mark.parametrize("compress", [False, True])
def test_reads_rosbags_written_bag(tmp_path, compress):
    path = tmp_path / "rb"
    written = write_rosbags_bag(path, compress=compress)
    for target in (path, next(path.glob("*.mcap"))):  # bag directory and the bare file
        bag = open_bag(target)
        assert bag.profile == "ros2" and bag.has_summary and not bag.truncated
        t = bag.topics
        assert {k: v.msg_type for k, v in t.items()} == {
            "/joint_states": "sensor_msgs/msg/JointState",
            "/chamber1/pressure": "sensor_msgs/msg/FluidPressure",
            "/reference": "trajectory_msgs/msg/JointTrajectory",
            "/rosout_like": "std_msgs/msg/String",
        }
        assert t["/joint_states"].message_count == 300 and t["/rosout_like"].message_count == 6
        assert t["/joint_states"].qos_profiles[0]["depth"] == 10
        assert t["/chamber1/pressure"].qos_profiles[0]["reliability"] == "best_effort"
        assert "MSG: std_msgs/Header" in t["/joint_states"].schema
        assert bag.message_count == len(written)
        raw = [(topic, lt, data) for topic, lt, _pt, data in bag.iter_messages()]
        assert sorted(raw) == sorted(written)
        assert bag.report.ok and bag.report.messages == len(written)
        if target == path:
            assert bag.bag_metadata["version"] == 9 and bag.warnings == []

    bag = open_bag(path)
    decoded = list(
        bag.iter_messages(topics=["/joint_states", "/reference", "/rosout_like"], decode=True)
    )
    js = [m for topic, _lt, _pt, m in decoded if topic == "/joint_states"]
    assert js[7] == cdr.JointState(T0 + 7_000_000, ("axis",), (0.007,), (0.5,), (), "base")
    ref = [m for topic, _lt, _pt, m in decoded if topic == "/reference"]
    assert ref[3].points[0] == cdr.JointTrajectoryPoint((0.1,), (0.2,), (0.3,), (0.4,), 3)
    strings = [m for topic, _lt, _pt, m in decoded if topic == "/rosout_like"]
    assert all(isinstance(m, bytes) for m in strings)  # no decoder: raw bytes
    assert {topic for topic, *_ in decoded} == {"/joint_states", "/reference", "/rosout_like"}


def test_reads_mcap_ros2_writer_bag_records_in_chunks(tmp_path):
    """mcap_ros2's writer puts Schema/Channel records inside zstd chunks (as the C++ writer may)."""
    from mcap_ros2.writer import Writer

    path = tmp_path / "m.mcap"
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=2048)
        schema = w.register_msgdef(
            "sensor_msgs/msg/FluidPressure",
            schemas.message_definition("sensor_msgs/msg/FluidPressure"),
        )
        for k in range(500):
            w.write_message(
                "chamber2/pressure",
                schema,
                {
                    "header": {"stamp": {"sec": 10, "nanosec": k}, "frame_id": ""},
                    "fluid_pressure": 1e5 + k,
                    "variance": 0.0,
                },
                log_time=T0 + k,
                publish_time=T0 + k,
            )
        w.finish()
    bag = open_bag(path)
    assert bag.topics["chamber2/pressure"].message_count == 500
    assert bag.topics["chamber2/pressure"].qos == ""
    msgs = [m for *_x, m in bag.iter_messages(decode=True)]
    assert msgs[42] == cdr.FluidPressure(10 * NS + 42, 1e5 + 42, 0.0)
    # and the same file cut in the middle: schemas/channels are found inside the chunks
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    bag = open_bag(cut)
    assert bag.truncated and 0 < bag.message_count < 500
    assert [m for *_x, m in bag.iter_messages(decode=True)] == msgs[: bag.message_count]


def test_reads_unchunked_file(tmp_path):
    from mcap.writer import CompressionType, Writer

    path = tmp_path / "u.mcap"
    with open(path, "wb") as f:
        w = Writer(f, use_chunking=False, compression=CompressionType.NONE)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(
            "sensor_msgs/msg/JointState",
            "ros2msg",
            schemas.message_definition("sensor_msgs/msg/JointState").encode(),
        )
        cid = w.register_channel("joint_states", "cdr", sid)
        msgs = [cdr.JointState(k, ("axis",), (float(k),)) for k in range(100)]
        for k, m in enumerate(msgs):
            w.add_message(cid, T0 + k, cdr.encode(m), T0 + k)
        w.finish()
    bag = open_bag(path)
    assert bag.message_count == 100
    got = list(bag.iter_messages(decode=True))
    assert [m for *_x, m in got] == msgs
    assert [lt for _t, lt, _p, _m in got] == [T0 + k for k in range(100)]
    assert bag.report.ok and bag.report.chunks == 0


def test_topics_filter_order_and_chunks(tmp_path):
    path = tmp_path / "o.mcap"
    with BagWriter(path, chunk_size=10**6) as w:
        w.add_topic("joint_states", "sensor_msgs/msg/JointState")
        w.add_topic("chamber1/pressure", "sensor_msgs/msg/FluidPressure")
        times = [5, 3, 9, 1, 7]  # out of order inside one chunk
        for t in times:
            w.write("joint_states", cdr.encode(cdr.JointState(t, ("axis",), (t * 1.0,))), t)
            w.write("chamber1/pressure", cdr.encode(cdr.FluidPressure(t, t * 1.0)), t)
    bag = open_bag(path)
    assert [lt for _t, lt, _p, _d in bag.iter_messages("joint_states")] == times
    assert [
        lt for _t, lt, _p, _d in bag.iter_messages(["joint_states"], order="log_time")
    ] == sorted(times)
    assert {t for t, *_ in bag.iter_messages(topics=["chamber1/pressure"])} == {"chamber1/pressure"}
    assert list(bag.iter_messages(topics=["nope"])) == []
    batches = list(bag.iter_chunks(decode=True))
    assert len(batches) == 1 and len(batches[0]) == 10
    assert bag.start_time == 1 and bag.end_time == 9
    with pytest.raises(BagError):
        bag.iter_messages(order="random")


def test_metadata_records_and_values(tmp_path):
    path = tmp_path / "meta"
    with BagWriter(path, bag_dir=True) as w:
        w.write_metadata({"kp": 2.0, "note": "plain string", "gains": {"a": [1, 2]}}, name="config")
        w.add_topic("joint_states", "sensor_msgs/msg/JointState")
    bag = open_bag(path)
    assert bag.metadata["config"]["note"] == "plain string"
    assert bag.metadata_values("config") == {
        "kp": 2.0,
        "note": "plain string",
        "gains": {"a": [1, 2]},
    }
    assert [n for n, _v in bag.metadata_records] == ["config", "rosbag2"]
    assert yaml.safe_load(bag.metadata["rosbag2"]["serialized_metadata"])["version"] == 9


def test_qos_mismatch_in_metadata_yaml_is_reported(tmp_path):
    """rosbags silently returns nothing when metadata.yaml QoS differs from the file's: we warn."""
    from rosbags.highlevel import AnyReader

    path = tmp_path / "mm"
    with BagWriter(path, bag_dir=True) as w:
        w.add_topic("joint_states", "sensor_msgs/msg/JointState")
        w.write("joint_states", cdr.encode(cdr.JointState(1, ("axis",), (1.0,))), 1)
    meta = path / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    doc["rosbag2_bagfile_information"]["topics_with_message_count"][0]["topic_metadata"][
        "offered_qos_profiles"
    ][0]["reliability"] = "best_effort"
    meta.write_text(yaml.safe_dump(doc, sort_keys=False))
    with AnyReader([path]) as r:
        assert list(r.messages()) == []  # the pitfall
    bag = open_bag(path)
    assert any("offered_qos_profiles" in w for w in bag.warnings)
    assert bag.message_count == 1 and len(list(bag.iter_messages())) == 1


def test_bag_dir_without_metadata_yaml(tmp_path):
    path = tmp_path / "killed"
    w = BagWriter(path, bag_dir=True, chunk_size=512)
    w.add_topic("joint_states", "sensor_msgs/msg/JointState")
    for k in range(100):
        w.write("joint_states", cdr.encode(cdr.JointState(k, ("axis",), (1.0,))), T0 + k)
    flushed = w.messages_flushed
    w._f.close()  # simulate a dead process: no close(), no metadata.yaml
    assert not (path / "metadata.yaml").exists()
    bag = open_bag(path)
    assert bag.truncated and bag.message_count == flushed > 0
    assert bag.bag_metadata is None and bag.files == [path / "killed_0.mcap"]


def test_not_an_mcap_bag(tmp_path):
    text = tmp_path / "notes.mcap"
    text.write_text("hello, this is not a bag\n")
    with pytest.raises(
        BagError, match="^%s is not an MCAP bag: " % str(text).replace("\\", "\\\\")
    ):
        open_bag(text)
    db = tmp_path / "bag.db3"
    db.write_bytes(b"SQLite format 3\x00" + bytes(100))
    with pytest.raises(BagError, match="is not an MCAP bag: .*SQLite"):
        open_bag(db)
    empty_dir = tmp_path / "empty"
    empty_dir.mkdir()
    with pytest.raises(BagError, match="^%s is not an MCAP bag: " % empty_dir):
        open_bag(empty_dir)
    sqlite_dir = tmp_path / "sq"
    sqlite_dir.mkdir()
    (sqlite_dir / "metadata.yaml").write_text(
        yaml.safe_dump(
            {
                "rosbag2_bagfile_information": {
                    "version": 9,
                    "storage_identifier": "sqlite3",
                    "relative_file_paths": ["sq_0.db3"],
                }
            }
        )
    )
    with pytest.raises(BagError, match="is not an MCAP bag: .*sqlite3"):
        open_bag(sqlite_dir)
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "metadata.yaml").write_text("{{{ not yaml")
    with pytest.raises(BagError, match="is not an MCAP bag: cannot read metadata.yaml"):
        open_bag(broken)
    with pytest.raises(BagError, match="does not exist"):
        open_bag(tmp_path / "missing.mcap")


def test_contract_bag_round_trip_all_types(tmp_path):
    path = tmp_path / "all.mcap"
    msgs = {
        topics.JOINT_STATES.name: cdr.JointState(1, ("axis",), (0.1,), (0.2,), (0.3,)),
        topics.CHAMBER1_PRESSURE.name: cdr.FluidPressure(1, 3e5, 0.0),
        topics.REFERENCE.name: cdr.JointTrajectory(
            1, ("axis",), (cdr.JointTrajectoryPoint((0.1,), (0.0,), (0.0,), (0.0,), 0),)
        ),
        topics.DIAGNOSTICS.name: cdr.DiagnosticArray(
            1, (cdr.DiagnosticStatus(2, "n", "m", "h", ()),)
        ),
    }
    with BagWriter(path, compression="zstd") as w:
        for name in msgs:
            w.add_topic(name, topics.BY_NAME[name].msg_type)
        for name, m in msgs.items():
            w.write(name, cdr.encode(m), 10)
    bag = open_bag(path)
    assert {t: m for t, _lt, _pt, m in bag.iter_messages(decode=True)} == msgs
    assert all(t.decodable for t in bag.topics.values())
