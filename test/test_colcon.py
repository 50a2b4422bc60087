"""colcon: the package builds as an ament_python package; its executables run as under ``ros2 run``.

``colcon build --symlink-install`` (colcon from the project venv) into a temporary
build/install/log base; then checks the install layout ``ros2 run`` / ``ros2 launch`` rely on, and
starts ``plant_simulator`` the way ``ros2 run pneumatic_cascade plant_simulator`` does: the package
prefix from ``ament_index_python.get_package_prefix`` (AMENT_PREFIX_PATH = the package's install
prefix + the venv prefix, PYTHONPATH from the generated ``local_setup.bash``, nothing from the
source tree's environment), then ``<prefix>/lib/pneumatic_cascade/plant_simulator``; a probe process
must receive a ``joint_states`` message from it, and SIGINT must end it with exit code 0.
"""

from __future__ import annotations

import ast
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from ros_helpers import REPO, new_domain_id

VENV = Path(sys.prefix)
COLCON = VENV / "bin" / "colcon"

pytestmark = [
    pytest.mark.ros,
    pytest.mark.slow,
    pytest.mark.skipif(not COLCON.exists(), reason="colcon is not installed in this venv"),
]

PROBE = r"""
import sys, time, rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
from rclpy.qos import QoSProfile, ReliabilityPolicy
rclpy.init()
n = Node("colcon_probe")
got = []
qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
n.create_subscription(JointState, "joint_states", lambda m: got.append(m), qos)
end = time.time() + float(sys.argv[1])
while not got and time.time() < end:
    rclpy.spin_once(n, timeout_sec=0.1)
if got:
    m = got[0]
    print("GOT", m.name[0], m.position[0], flush=True)
    sys.exit(0)
print("NOTHING", flush=True)
sys.exit(1)
"""


def console_scripts() -> list:
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "setup":
            for kw in node.keywords:
                if kw.arg == "entry_points":
                    return [
                        s.split("=", 1)[0].strip()
                        for s in ast.literal_eval(kw.value)["console_scripts"]
                    ]
    raise AssertionError("no console_scripts in setup.py")


def _source_tree_artifacts():
    return {
        p.name
        for p in REPO.iterdir()
        if p.name in ("build", "install", "log") or p.name.endswith(".egg-info")
    }


@pytest.fixture(scope="module")
def install():
    before = _source_tree_artifacts()
    base = Path(tempfile.mkdtemp(prefix="colcon_"))
    env = {
        k: v for k, v in os.environ.items() if k not in ("AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH")
    }
    cmd = [
        str(COLCON),
        "--log-base",
        str(base / "log"),
        "build",
        "--symlink-install",
        "--paths",
        str(REPO),
        "--build-base",
        str(base / "build"),
        "--install-base",
        str(base / "install"),
    ]
    p = subprocess.run(cmd, cwd=str(base), env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "1 package finished" in p.stdout, p.stdout
    assert _source_tree_artifacts() == before, "colcon build left files in the source tree"
    yield base / "install"
    subprocess.run(["rm", "-rf", str(base)], check=False)


def test_install_layout(install):
    prefix = install / "pneumatic_cascade"
    for exe in console_scripts():
        path = prefix / "lib" / "pneumatic_cascade" / exe
        assert path.is_file() and os.access(path, os.X_OK), f"{path} missing"
    share = prefix / "share" / "pneumatic_cascade"
    assert (share / "package.xml").is_file()
    assert {p.name for p in (share / "config").glob("*.yaml")} == {
        p.name for p in (REPO / "config").glob("*.yaml")
    }
    assert {p.name for p in (share / "launch").glob("*.py")} == {
        p.name for p in (REPO / "launch").glob("*.py")
    }
    assert (share / "launch" / "axis.launch.py").exists()
    assert (
        prefix / "share" / "ament_index" / "resource_index" / "packages" / "pneumatic_cascade"
    ).is_file()


def _installed_env(install: Path, domain: int) -> dict:
    """The environment after ``source install/local_setup.bash``, with AMENT_PREFIX_PATH = the
    package prefix + the venv prefix (the venv is the "underlay" holding rclpy and the messages)."""
    clean = {
        k: v
        for k, v in os.environ.items()
        if k not in ("PYTHONPATH", "AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH")
    }
    out = subprocess.run(
        ["bash", "-c", f". '{install}/local_setup.bash' && env -0"],
        env=clean,
        capture_output=True,
        timeout=60,
        check=True,
    ).stdout
    env = dict(item.split("=", 1) for item in out.decode().split("\0") if "=" in item)
    assert str(REPO) not in env.get("PYTHONPATH", "").split(os.pathsep)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(install / "pneumatic_cascade"), str(VENV)])
    env.update(
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1"
    )
    return env


def test_ros2_run_plant_simulator(install, tmp_path):
    domain = new_domain_id()
    env = _installed_env(install, domain)
    py = str(VENV / "bin" / "python")
    q = subprocess.run(
        [
            py,
            "-c",
            "from ament_index_python.packages import get_package_prefix, "
            "get_package_share_directory as s; print(get_package_prefix('pneumatic_cascade')); "
            "print(s('pneumatic_cascade'))",
        ],
        env=env,
        cwd=str(tmp_path),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert q.returncode == 0, q.stderr
    prefix, share = q.stdout.split()
    assert Path(prefix) == install / "pneumatic_cascade"
    exe = Path(prefix) / "lib" / "pneumatic_cascade" / "plant_simulator"
    params = Path(share) / "config" / "axis.yaml"
    log = tmp_path / "plant.log"
    with open(log, "w") as f:
        node = subprocess.Popen(
            [str(exe), "--ros-args", "--params-file", str(params)],
            env=env,
            cwd=str(tmp_path),
            stdout=f,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        probe = subprocess.run(
            [py, "-c", PROBE, "90"],
            env=env,
            cwd=str(tmp_path),
            capture_output=True,
            text=True,
            timeout=150,
        )
        assert probe.returncode == 0 and probe.stdout.startswith("GOT axis"), (
            probe.stdout + probe.stderr + log.read_text()
        )
        time.sleep(1.0)  # about 2 s of the node in all
        assert node.poll() is None, log.read_text()
        node.send_signal(signal.SIGINT)
        assert node.wait(30) == 0, log.read_text()
    finally:
        if node.poll() is None:
            os.killpg(node.pid, signal.SIGKILL)
            node.wait(5)
    text = log.read_text()
    assert "plant simulator at" in text and "Traceback" not in text
