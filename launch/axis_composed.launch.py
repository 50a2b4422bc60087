"""One axis in one process: ``ros2 launch pneumatic_cascade axis_composed.launch.py``.

The mirror of ``pneumatic-cascade up --composed``: executable ``axis_container`` (the four nodes
of axis.launch.py on one EventsExecutor) with the same params files, topics, parameters, node
names and bag; about half the CPU of axis.launch.py, and one crash ends all four nodes.

Arguments:
    namespace   ROS namespace of the four nodes (default: none), e.g. ``namespace:=axis2``.
    bag         the recorder's ``recorder.output_path`` (default: the value in config/axis.yaml).
    realtime    ``true``: run the process under ``chrt -f CONTAINER_PRIORITY`` (as ``up
                --composed --realtime``). Needs CAP_SYS_NICE or an ``rtprio`` limit; without it
                nothing starts. Default ``false``.

Needs ``launch`` and ``launch_ros``; test/test_launch.py checks it statically.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node

from launch import LaunchDescription

PACKAGE = "pneumatic_cascade"
CONFIG_FILES = ("axis.yaml", "controller.yaml", "controller_robust.yaml", "trajectory.yaml")
EXECUTABLE = "axis_container"
#: SCHED_FIFO priority with ``realtime:=true`` (= runner.CONTAINER_PRIORITY)
CONTAINER_PRIORITY = 60


def generate_launch_description():
    share = get_package_share_directory(PACKAGE)
    params = [os.path.join(share, "config", name) for name in CONFIG_FILES]
    namespace = LaunchConfiguration("namespace")
    bag = LaunchConfiguration("bag")
    no_bag = PythonExpression(["'", bag, "' == ''"])
    realtime = LaunchConfiguration("realtime")
    prefix = PythonExpression(
        [f"'chrt -f {CONTAINER_PRIORITY}' if '", realtime, "'.lower() in ('true', '1') else ''"]
    )
    return LaunchDescription(
        [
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
                output="screen",
                prefix=prefix,
                condition=IfCondition(no_bag),
            ),
            Node(
                package=PACKAGE,
                executable=EXECUTABLE,
                namespace=namespace,
                parameters=params + [{"recorder.output_path": bag}],
                output="screen",
                prefix=prefix,
                condition=UnlessCondition(no_bag),
            ),
        ]
    )
