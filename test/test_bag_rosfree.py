"""The bag subpackage imports and works without ROS: rclpy and the message packages blocked,
no ament prefix with .msg files (embedded schema copies)."""

import os
import subprocess
import sys

from ros_helpers import REPO

SCRIPT = r"""
import sys
for name in ("rclpy", "sensor_msgs", "std_msgs", "trajectory_msgs", "diagnostic_msgs",
             "builtin_interfaces", "rosidl_runtime_py", "ament_index_python"):
    sys.modules[name] = None  # any import of these fails
sys.prefix = sys.argv[2]      # no share/<pkg>/msg files there
from pneumatic_cascade.bag import BagWriter, cdr, open_bag, schemas
assert schemas.find_interface_file("sensor_msgs/msg/JointState") is None
path = sys.argv[1]
with BagWriter(path, bag_dir=True, compression="zstd") as w:
    w.add_topic("joint_states", "sensor_msgs/msg/JointState")
    w.write("joint_states", cdr.encode(cdr.JointState(5, ("axis",), (1.0,))), 7)
bag = open_bag(path)
(t, lt, pt, m), = bag.iter_messages(decode=True)
assert m == cdr.JointState(5, ("axis",), (1.0,)) and lt == pt == 7
assert "MSG: std_msgs/Header" in bag.topics["joint_states"].schema
assert not [k for k, v in sys.modules.items() if v is not None and k.split(".")[0] == "rclpy"]
print("OK")
"""


def test_works_without_ros(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(REPO), AMENT_PREFIX_PATH="")
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(tmp_path / "b"), str(tmp_path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("OK")
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "b"]) as r:
        assert [c.topic for c in r.connections] == ["joint_states"]
        assert len(list(r.messages())) == 1


def test_no_rclpy_import_in_sources():
    for p in (REPO / "pneumatic_cascade" / "bag").glob("*.py"):
        text = p.read_text(encoding="utf-8")
        assert "import rclpy" not in text and "from rclpy" not in text, p
