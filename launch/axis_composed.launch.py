"""One axis in one process: ``ros2 launch pneumatic_cascade axis_composed.launch.py``.

The mirror of ``pneumatic-cascade up --composed``: executable ``axis_container`` (the four nodes
of axis.launch.py on one EventsExecutor) with the same params files, topics, parameters, node
names and bag; about half the CPU of axis.launch.py, and one crash ends all four nodes.

Arguments:
    namespace   ROS namespace of the four nodes (default: none), e.g. ``namespace:=axis2``.
    bag         the recorder's ``recorder.output_path`` (default: the value in config/axis.yaml).
    hardware    ``sim`` (default) or ``modbus``: the valve driver in the simulator's place
                (``axis_container --sampling-node valve_driver``), with the register map ``map``
                and the I/O device's params file ``device`` (as axis.launch.py).
    map         the register map of ``hardware:=modbus`` (default config/io_generic16.yaml).
    device      the I/O device's params file of ``hardware:=modbus``, loaded after the map
                (default config/device_emulated.yaml).
    emulate     with ``hardware:=modbus``: ``true`` also runs the emulated I/O module on
                127.0.0.1:5020 and enables the driver on start (as axis.launch.py).
    model       the axis' identified model (``pneumatic-cascade identify --out``), loaded after
                the config files (default config/model_none.yaml: no compensation).
    realtime    ``true``: run the process under ``chrt -f CONTAINER_PRIORITY`` (as ``up
                --composed --realtime``). Needs CAP_SYS_NICE or an ``rtprio`` limit; without it
                nothing starts. Default ``false``.

Needs ``launch`` and ``launch_ros``; test/test_launch.py checks it statically.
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
EXECUTABLE = "axis_container"
#: SCHED_FIFO priority with ``realtime:=true`` (= runner.CONTAINER_PRIORITY)
CONTAINER_PRIORITY = 60
#: Default register map of ``hardware:=modbus`` (= up.DEFAULT_MAP)
DEFAULT_MAP = "io_generic16.yaml"
#: Default I/O device of ``hardware:=modbus``: the emulated module on 127.0.0.1:5020
DEFAULT_DEVICE = "device_emulated.yaml"


def generate_launch_description():
    share = get_package_share_directory(PACKAGE)
    model = LaunchConfiguration("model")
    params = [os.path.join(share, "config", name) for name in CONFIG_FILES] + [model]
    namespace = LaunchConfiguration("namespace")
    bag = LaunchConfiguration("bag")
    no_bag = PythonExpression(["'", bag, "' == ''"])
    realtime = LaunchConfiguration("realtime")
    prefix = PythonExpression(
        [f"'chrt -f {CONTAINER_PRIORITY}' if '", realtime, "'.lower() in ('true', '1') else ''"]
    )
    hardware = LaunchConfiguration("hardware")
    io_map = LaunchConfiguration("map")
    device = LaunchConfiguration("device")
    emulate = PythonExpression(
        ["'", hardware, "' == 'modbus' and '", LaunchConfiguration("emulate"), "' == 'true'"]
    )
    sampling = PythonExpression(
        [
            "'--sampling-node=' + ('valve_driver' if '",
            hardware,
            "' == 'modbus' else 'plant_simulator')",
        ]
    )
    params = params + [io_map, device, {"driver.enable_on_start": emulate}]
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                "model",
                default_value=os.path.join(share, "config", DEFAULT_MODEL),
                description="the axis' identified model (pneumatic-cascade identify --out), "
                "loaded after the config files (default: none identified, no compensation)",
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
                description="params file of the I/O device (driver.*), after the map",
            ),
            DeclareLaunchArgument(
                "emulate",
                default_value="false",
                description="hardware:=modbus: also run the emulated I/O module on 127.0.0.1:5020",
            ),
            ExecuteProcess(
                cmd=["pneumatic-cascade", "emulate", "--map", io_map, "--port", "5020"]
                + [a for f in params[:-3] for a in ("--config", f)],
                output="screen",
                condition=IfCondition(emulate),
            ),
            DeclareLaunchArgument(
                "namespace",
                default_value="",
                description="namespace of the four nodes (empty: none)",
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
                description="true: SCHED_FIFO (chrt -f) for the process",
            ),
            Node(
                package=PACKAGE,
                executable=EXECUTABLE,
                namespace=namespace,
                parameters=params,
                arguments=[sampling],
                output="screen",
                prefix=prefix,
                condition=IfCondition(no_bag),
            ),
            Node(
                package=PACKAGE,
                executable=EXECUTABLE,
                namespace=namespace,
                parameters=params + [{"recorder.output_path": bag}],
                arguments=[sampling],
                output="screen",
                prefix=prefix,
                condition=UnlessCondition(no_bag),
            ),
        ]
    )
