"""One servo-pneumatic axis on a ROS 2 install: ``ros2 launch pneumatic_cascade axis.launch.py``.

A plain mirror of ``pneumatic-cascade up`` (pneumatic_cascade/cli/up.py): the four executables
bag_recorder, plant_simulator, trajectory_generator, cascade_controller, each with the params files
config/axis.yaml, controller.yaml, controller_robust.yaml, trajectory.yaml, in one namespace.

Arguments:
    namespace   ROS namespace of the four nodes (default: none), e.g. ``namespace:=axis2``;
                the contract's topic names are relative, so a second axis runs beside the first.
    bag         the recorder's ``recorder.output_path`` (default: the value in config/axis.yaml).
    hardware    ``sim`` (default): plant_simulator; ``modbus``: valve_driver in its place, with the
                register map ``map`` and then ``device`` added to its params.
    map         the register map of ``hardware:=modbus`` (default config/io_generic16.yaml).
    device      the I/O device's params file of ``hardware:=modbus``, loaded after the map
                (default config/device_emulated.yaml: driver.* of the I/O device, and where a
                calibration goes).
    emulate     with ``hardware:=modbus``: ``true`` also runs ``pneumatic-cascade emulate`` (the
                emulated I/O module on 127.0.0.1, driver.port 5020) and enables the driver on
                start; default ``false``: the device of the config, enabled by ``~/enable``.
    model       the axis' identified model (``pneumatic-cascade identify --out``), loaded after
                the config files (default config/model_none.yaml: no compensation).
    realtime    ``true``: plant simulator, controller and trajectory under ``chrt -f`` with the
                priorities of ``up --realtime``; needs CAP_SYS_NICE or an ``rtprio`` limit, else the
                node does not start. Default ``false``, as ``chrt`` fails hard where not permitted.

The recorder runs under ``nice -n RECORDER_NICE``, so the control loop gets the CPU first. Unlike
``up``, launch starts the nodes together and keeps DDS discovery as configured
(docs/decisions/start-order.md). Needs ``launch`` and ``launch_ros``; test/test_launch.py checks
it statically.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, ExecuteProcess
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node

from launch import LaunchDescription

PACKAGE = "pneumatic_cascade"
CONFIG_FILES = ("axis.yaml", "controller.yaml", "controller_robust.yaml", "trajectory.yaml")
#: The controller's model when none is given (``model:=``): no compensation
DEFAULT_MODEL = "model_none.yaml"
EXECUTABLES = ("bag_recorder", "plant_simulator", "trajectory_generator", "cascade_controller")
#: SCHED_FIFO priority per control-loop node with ``realtime:=true`` (= runner.REALTIME_PRIORITIES)
REALTIME_PRIORITIES = {
    "plant_simulator": 55,
    "valve_driver": 55,
    "cascade_controller": 60,
    "trajectory_generator": 50,
    "emulator": 70,
}
#: niceness of the recorder (= runner.RECORDER_NICE)
RECORDER_NICE = 10
#: The node that takes plant_simulator's place with ``hardware:=modbus`` (= up.HARDWARE_NODES)
DRIVER = "valve_driver"
#: Default register map of ``hardware:=modbus`` (= up.DEFAULT_MAP)
DEFAULT_MAP = "io_generic16.yaml"
#: Default I/O device of ``hardware:=modbus``: the emulated module on 127.0.0.1:5020
DEFAULT_DEVICE = "device_emulated.yaml"


def _rt_prefix(name, realtime):
    """``chrt -f <priority of name>`` with ``realtime:=true``, else nothing."""
    return PythonExpression(
        [
            f"'chrt -f {REALTIME_PRIORITIES[name]}' if '",
            realtime,
            "'.lower() in ('true', '1') else ''",
        ]
    )


def generate_launch_description():
    share = get_package_share_directory(PACKAGE)
    model = LaunchConfiguration("model")
    params = [os.path.join(share, "config", name) for name in CONFIG_FILES] + [model]
    namespace = LaunchConfiguration("namespace")
    bag = LaunchConfiguration("bag")
    no_bag = PythonExpression(["'", bag, "' == ''"])
    realtime = LaunchConfiguration("realtime")
    recorder_prefix = f"nice -n {RECORDER_NICE}"
    hardware = LaunchConfiguration("hardware")
    modbus = PythonExpression(["'", hardware, "' == 'modbus'"])
    emulate = PythonExpression(
        ["'", hardware, "' == 'modbus' and '", LaunchConfiguration("emulate"), "' == 'true'"]
    )
    io_map = LaunchConfiguration("map")
    device = LaunchConfiguration("device")
    actions = [
        DeclareLaunchArgument(
            "model",
            default_value=os.path.join(share, "config", DEFAULT_MODEL),
            description="the axis' identified model (pneumatic-cascade identify --out), loaded "
            "after the config files (default: none identified, no compensation)",
        ),
        DeclareLaunchArgument(
            "hardware", default_value="sim", description="sim (plant_simulator) or modbus"
        ),
        DeclareLaunchArgument(
            "map",
            default_value=os.path.join(share, "config", DEFAULT_MAP),
            description="register map of the I/O device (hardware:=modbus)",
        ),
        DeclareLaunchArgument(
            "device",
            default_value=os.path.join(share, "config", DEFAULT_DEVICE),
            description="params file of the I/O device (driver.*) and the calibration, loaded "
            "after the map (hardware:=modbus)",
        ),
        DeclareLaunchArgument(
            "emulate",
            default_value="false",
            description="hardware:=modbus: also run the emulated I/O module on 127.0.0.1:5020",
        ),
        ExecuteProcess(
            cmd=["pneumatic-cascade", "emulate", "--map", io_map, "--port", "5020"]
            + [a for f in params for a in ("--config", f)],
            output="screen",
            prefix=_rt_prefix("emulator", realtime),
            condition=IfCondition(emulate),
        ),
        DeclareLaunchArgument(
            "namespace", default_value="", description="namespace of the four nodes (empty: none)"
        ),
        DeclareLaunchArgument(
            "bag",
            default_value="",
            description="bag path of the recorder (empty: recorder.output_path "
            "of config/axis.yaml)",
        ),
        DeclareLaunchArgument(
            "realtime",
            default_value="false",
            description="true: SCHED_FIFO (chrt -f) for the control-loop nodes",
        ),
        Node(
            package=PACKAGE,
            executable="bag_recorder",
            name="bag_recorder",
            namespace=namespace,
            parameters=params,
            output="screen",
            prefix=recorder_prefix,
            condition=IfCondition(no_bag),
        ),
        Node(
            package=PACKAGE,
            executable="bag_recorder",
            name="bag_recorder",
            namespace=namespace,
            parameters=params + [{"recorder.output_path": bag}],
            output="screen",
            prefix=recorder_prefix,
            condition=UnlessCondition(no_bag),
        ),
    ]
    for exe in EXECUTABLES[1:]:
        prefix = _rt_prefix(exe, realtime)
        actions.append(
            Node(
                package=PACKAGE,
                executable=exe,
                name=exe,
                namespace=namespace,
                parameters=params,
                output="screen",
                prefix=prefix,
                condition=UnlessCondition(modbus) if exe == "plant_simulator" else None,
            )
        )
        if exe == "plant_simulator":
            actions.append(
                Node(
                    package=PACKAGE,
                    executable="valve_driver",
                    name=DRIVER,
                    namespace=namespace,
                    parameters=params
                    + [io_map, device, {"driver.enable_on_start": PythonExpression([emulate])}],
                    output="screen",
                    prefix=_rt_prefix(DRIVER, realtime),
                    condition=IfCondition(modbus),
                )
            )
    return LaunchDescription(actions)
