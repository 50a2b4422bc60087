"""ros2msg schema texts: rosbag2's layout, embedded fallback, parsed by mcap_ros2 and rosbags."""

import sys
from pathlib import Path

import pytest

from pneumatic_cascade.bag import _embedded_msgs, cdr, schemas
from pneumatic_cascade.core import topics

SEP = "=" * 80


def _file(msg_type):
    path = schemas.find_interface_file(msg_type)
    if path is None:
        pytest.skip("no installed .msg files (ROS-free environment)")
    return path.read_text(encoding="utf-8")


def _clear_caches():
    schemas.msg_text.cache_clear()
    schemas.message_definition.cache_clear()
    schemas.type_hash.cache_clear()


def test_contract_types():
    assert set(schemas.CONTRACT_TYPES) == {t.msg_type for t in topics.ALL_TOPICS}
    assert set(schemas.CONTRACT_TYPES) == set(cdr.DECODERS)


def test_joint_state_layout_as_rosbag2():
    expected = (
        _file("sensor_msgs/msg/JointState")
        + "\n"
        + SEP
        + "\nMSG: std_msgs/Header\n"
        + _file("std_msgs/msg/Header")
        + "\n"
        + SEP
        + "\nMSG: builtin_interfaces/Time\n"
        + _file("builtin_interfaces/msg/Time")
    )
    assert schemas.message_definition("sensor_msgs/msg/JointState") == expected


def test_dependency_order_sorted_depth_first_each_once():
    text = schemas.message_definition("trajectory_msgs/msg/JointTrajectory")
    names = [line[5:] for line in text.splitlines() if line.startswith("MSG: ")]
    assert names == [
        "std_msgs/Header",
        "builtin_interfaces/Time",
        "trajectory_msgs/JointTrajectoryPoint",
        "builtin_interfaces/Duration",
    ]
    text = schemas.message_definition("diagnostic_msgs/msg/DiagnosticArray")
    names = [line[5:] for line in text.splitlines() if line.startswith("MSG: ")]
    assert names == [
        "diagnostic_msgs/DiagnosticStatus",
        "diagnostic_msgs/KeyValue",
        "std_msgs/Header",
        "builtin_interfaces/Time",
    ]
    assert text.count(SEP) == 4


def test_embedded_copies_match_installed_files():
    for name, text in _embedded_msgs.MSG_TEXTS.items():
        assert text == _file(name), "regenerate: python -m pneumatic_cascade.bag.schemas --generate"
    src = schemas.generate_embedded_module()
    assert src == Path(_embedded_msgs.__file__).read_text(encoding="utf-8")


def test_works_without_ros_install(monkeypatch, tmp_path):
    expected = {t: schemas.message_definition(t) for t in schemas.CONTRACT_TYPES}
    hashes = {t: schemas.type_hash(t) for t in schemas.CONTRACT_TYPES}
    monkeypatch.setenv("AMENT_PREFIX_PATH", "")
    monkeypatch.setattr(sys, "prefix", str(tmp_path))
    _clear_caches()
    try:
        assert schemas.find_interface_file("sensor_msgs/msg/JointState") is None
        for t in schemas.CONTRACT_TYPES:
            assert schemas.message_definition(t) == expected[t]
            assert schemas.type_hash(t) == hashes[t]
            assert schemas.type_hash(t).startswith("RIHS01_")
        with pytest.raises(schemas.SchemaError):
            schemas.message_definition("geometry_msgs/msg/Twist")
    finally:
        _clear_caches()


def test_ament_prefix_path_is_searched_first(monkeypatch, tmp_path):
    d = tmp_path / "share" / "std_msgs" / "msg"
    d.mkdir(parents=True)
    (d / "Header.msg").write_text("builtin_interfaces/Time stamp\nstring frame_id  # custom\n")
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path))
    _clear_caches()
    try:
        assert "# custom" in schemas.message_definition("sensor_msgs/msg/FluidPressure")
    finally:
        _clear_caches()


def test_type_hash_from_json():
    assert schemas.type_hash("sensor_msgs/msg/JointState") == (
        "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
    )


def test_type_hashes_equal_the_installed_json_and_rosbags_jazzy():
    """The hashes rosbags computes from our schema texts are those of the installed ``<Type>.json``
    (rosidl) and of rosbags' own Jazzy type store, for every type of the contract's closure."""
    import json

    from rosbags.typesys import Stores, get_typestore

    jazzy = get_typestore(Stores.ROS2_JAZZY)
    for name in schemas._dependency_closure(schemas.CONTRACT_TYPES):
        assert schemas.type_hash(name) == jazzy.hash_rihs01(name), name
        path = schemas.find_interface_file(name, ".json")
        if path is None:
            continue
        entries = json.loads(path.read_text(encoding="utf-8"))["type_hashes"]
        assert schemas.type_hash(name) == next(
            e["hash_string"] for e in entries if e["type_name"] == name
        ), name
    assert schemas.type_hash("no_such_pkg/msg/Nothing") == ""


def test_rosbags_definitions_differ_from_rosbag2s():
    """Why the .msg texts are kept: rosbags' ``generate_msgdef`` rebuilds a definition from the
    parsed fields (no comments, no blank lines), not the file text rosbag2 stores."""
    from rosbags.typesys import Stores, get_typestore

    jazzy = get_typestore(Stores.ROS2_JAZZY)
    for t in schemas.CONTRACT_TYPES:
        text, _md5 = jazzy.generate_msgdef(t, ros_version=2)
        assert text != schemas.message_definition(t)
        assert "#" in schemas.message_definition(t) and "#" not in text


def _samples():
    return {
        "sensor_msgs/msg/JointState": cdr.JointState(12, ("axis",), (0.1,), (0.2,), (0.3,)),
        "sensor_msgs/msg/FluidPressure": cdr.FluidPressure(13, 3e5, 1.0, "f"),
        "trajectory_msgs/msg/JointTrajectory": cdr.JointTrajectory(
            14, ("axis",), (cdr.JointTrajectoryPoint((1.0,), (2.0,), (3.0,), (4.0,), 5),)
        ),
        "diagnostic_msgs/msg/DiagnosticArray": cdr.DiagnosticArray(
            15, (cdr.DiagnosticStatus(1, "n", "m", "hw", (cdr.KeyValue("k", "v"),)),)
        ),
    }


def test_mcap_ros2_parses_schemas():
    from mcap_ros2._dynamic import generate_dynamic

    for msg_type, m in _samples().items():
        decoders = generate_dynamic(msg_type, schemas.message_definition(msg_type))
        d = decoders[msg_type](cdr.encode(m))
        assert d.header.stamp.nanosec == m.stamp
        if msg_type == "sensor_msgs/msg/JointState":
            assert list(d.position) == [0.1] and d.name == ["axis"]
        if msg_type == "diagnostic_msgs/msg/DiagnosticArray":
            assert d.status[0].values[0].value == "v"


def test_rosbags_parses_schemas():
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    for msg_type, m in _samples().items():
        store = get_typestore(Stores.EMPTY)
        store.register(get_types_from_msg(schemas.message_definition(msg_type), msg_type))
        d = store.deserialize_cdr(cdr.encode(m), msg_type)
        assert d.header.stamp.nanosec == m.stamp
        if msg_type == "trajectory_msgs/msg/JointTrajectory":
            assert list(d.points[0].effort) == [4.0]
