"""The ROS system is safe by default: every default config set of ``up`` and of each launch file
turns on the controller's following-error trip and the simulator's command watchdog (ROS-free).

The launch files are read with ``ast`` (no ``launch`` package needed): the params files they load
are their module-level ``CONFIG_FILES``, resolved in the package's config folder as on a ROS
install.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from ros_helpers import REPO

from pneumatic_cascade.core.config import config_dir, load_config, ros_default_paths

LAUNCH_FILES = sorted((REPO / "launch").glob("*.launch.py"))


def launch_config_files(path: Path) -> tuple:
    """The params files a launch file loads: its ``CONFIG_FILES`` tuple, every element a name
    in the package's config folder (what ``generate_launch_description`` joins with it)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in tree.body:
        if (
            isinstance(node, ast.Assign)
            and len(node.targets) == 1
            and isinstance(node.targets[0], ast.Name)
            and node.targets[0].id == "CONFIG_FILES"
        ):
            names = ast.literal_eval(node.value)
            break
    else:
        raise AssertionError(f"{path.name} has no module-level CONFIG_FILES")
    # every params file the launch file names is in CONFIG_FILES (no other literal .yaml)
    literals = {
        n.value
        for n in ast.walk(tree)
        if isinstance(n, ast.Constant) and isinstance(n.value, str) and n.value.endswith(".yaml")
    }
    # ... but the register map and the device of hardware:=modbus (io_* / driver.* keys only: no
    # trip, watchdog or gain), and the default model (model.* keys only: no compensation)
    maps = {n for n in literals if n.startswith(("io_", "device_", "model_"))}
    assert literals - maps <= set(names), (
        f"{path.name} names params files outside CONFIG_FILES: {literals}"
    )
    return tuple(config_dir() / n for n in names)


def default_config_sets():
    sets = [pytest.param(tuple(ros_default_paths()), id="up")]
    sets += [pytest.param(launch_config_files(p), id=p.name) for p in LAUNCH_FILES]
    return sets


def test_there_is_a_launch_file_per_process_layout():
    assert {p.name for p in LAUNCH_FILES} >= {"axis.launch.py", "axis_composed.launch.py"}


@pytest.mark.parametrize("files", default_config_sets())
def test_trip_and_watchdog_are_on(files):
    cfg = load_config(files)
    assert cfg.controller.max_following_error_m > 0.0, (
        f"controller.max_following_error_m is 0 (off) with {[f.name for f in files]}"
    )
    # the watchdog is always armed (schema: (0, 60] s); on means short enough to matter: within
    # it, the axis at the reference's peak speed travels less than the trip limit
    traj = cfg.trajectory
    assert traj.type == "sinusoid"
    v_peak_m_s = traj.amplitude_m * traj.omega_rad_s
    assert cfg.simulator.command_timeout_s * v_peak_m_s < cfg.controller.max_following_error_m, (
        f"simulator.command_timeout_s = {cfg.simulator.command_timeout_s} s: at "
        f"{v_peak_m_s} m/s the axis passes the trip limit before the valve is nulled"
    )
