"""The topic contract: every topic name, message type, QoS and unit of the axis, in one place.

Nodes, the recorder, the offline bag writer, the bag analyser and the replay all import from here;
README.md documents the same table. Names are *relative* (no leading slash) so that a namespace
(``--ros-args -r __ns:=/axis2``) or a remapping runs several axes side by side; only
``/diagnostics`` is absolute, as the diagnostic aggregator expects.

All values are SI: m, m/s, m/s^2, m/s^3, Pa (absolute), N, V. Stamps are the *sample time* of the
data (``header.stamp``); the valve command carries the stamp of the sensor sample it was computed
from, so ``receive_time(command) - stamp(command)`` in a bag is the sensor-to-command latency.

This module imports no ROS package, so the ROS-free core (offline simulation, bag analysis) can use
the names; :func:`qos_profile` builds the rclpy QoS object on demand.

QoS choices:

* Sensor, reference and command streams are RELIABLE, KEEP_LAST(10), VOLATILE: best effort lost
  messages between processes at 1 kHz; the controller always uses the newest complete sample, so
  a short queue costs no latency, and a reliable stream lets a bag prove no command was lost.
* Controller internal signals: RELIABLE, KEEP_LAST(100): for analysis only, never read by a
  control loop, so a deeper queue absorbs recorder hiccups.
* ``/diagnostics``: RELIABLE, KEEP_LAST(10) at about 1 Hz, as diagnostic_updater does.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Tuple

#: Joint name carried by the motion stream.
AXIS_JOINT = "axis"


@dataclass(frozen=True)
class Topic:
    """One stream of the contract.

    ``name`` is relative to the node's namespace; ``msg_type`` is ``pkg/msg/Type``;
    ``fields`` documents the meaning and unit of every used field.
    """

    name: str
    msg_type: str
    depth: int
    reliable: bool
    fields: Tuple[Tuple[str, str], ...]
    description: str

    @property
    def package(self) -> str:
        return self.msg_type.split("/")[0]

    @property
    def type_name(self) -> str:
        return self.msg_type.split("/")[-1]


JOINT_STATES = Topic(
    name="joint_states",
    msg_type="sensor_msgs/msg/JointState",
    depth=10,
    reliable=True,
    fields=(
        ("header.stamp", "sample time of this sensor sample"),
        ("name[0]", f"'{AXIS_JOINT}'"),
        ("position[0]", "piston position y [m], 0 at the chamber-1 end cap, 0 <= y <= L"),
        ("velocity[0]", "piston velocity dy/dt [m/s], positive enlarges chamber 1"),
        ("effort[0]", "pneumatic force A*(p1 - p2) [N]"),
    ),
    description="Piston motion, one message per sensor sample (plant simulator or valve driver), "
    "published after the sample's two pressures: the controller completes the sample "
    "on it (pressures that come later complete it at the next control tick).",
)

CHAMBER1_PRESSURE = Topic(
    name="chamber1/pressure",
    msg_type="sensor_msgs/msg/FluidPressure",
    depth=10,
    reliable=True,
    fields=(
        ("header.stamp", "same sample time as joint_states"),
        ("fluid_pressure", "chamber-1 absolute pressure p1 [Pa]"),
        ("variance", "sensor variance [Pa^2], 0 if unknown"),
    ),
    description="Chamber 1 pressure (absolute), same stamp as the motion sample.",
)

CHAMBER2_PRESSURE = Topic(
    name="chamber2/pressure",
    msg_type="sensor_msgs/msg/FluidPressure",
    depth=10,
    reliable=True,
    fields=(
        ("header.stamp", "same sample time as joint_states"),
        ("fluid_pressure", "chamber-2 absolute pressure p2 [Pa]"),
        ("variance", "sensor variance [Pa^2], 0 if unknown"),
    ),
    description="Chamber 2 pressure (absolute), same stamp as the motion sample.",
)

REFERENCE = Topic(
    name="reference",
    msg_type="trajectory_msgs/msg/JointTrajectory",
    depth=10,
    reliable=True,
    fields=(
        ("header.stamp", "time at which points[0] applies"),
        ("joint_names[0]", f"'{AXIS_JOINT}'"),
        (
            "points[i]",
            "CONVENTION: a batch of points one control period apart; point i applies at "
            "header.stamp + time_from_start[i] - time_from_start[0]",
        ),
        ("points[i].positions[0]", "y_d [m]"),
        ("points[i].velocities[0]", "dy_d/dt [m/s]"),
        ("points[i].accelerations[0]", "d2y_d/dt2 [m/s^2]"),
        (
            "points[i].effort[0]",
            "CONVENTION: d3y_d/dt3, the jerk [m/s^3] (no standard field holds it)",
        ),
        ("points[i].time_from_start", "time since the trajectory started"),
    ),
    description="Desired trajectory and its first three derivatives: every "
    "trajectory.publish_every_ticks control periods (10) one message of "
    "trajectory.preview_points points (20), so the points beyond the next message are a "
    "preview that bridges a late message. A consumer evaluates it at time t from the newest "
    "message: its last point at or before t, extrapolated with its derivatives. A "
    "one-point message per period is a valid batch of one.",
)

VALVE_COMMAND = Topic(
    name="valve_command",
    msg_type="sensor_msgs/msg/JointState",
    depth=10,
    reliable=True,
    fields=(
        ("header.stamp", "stamp of the sensor sample this command was computed from (latency!)"),
        ("name[0]", "'valve'"),
        ("position[0]", "valve input voltage U [V], absolute (0..10 V, null about 5 V)"),
    ),
    description="Valve voltage command; the plant simulator or the valve driver applies it (ZOH).",
)

CONTROLLER_STATE = Topic(
    name="controller/state",
    msg_type="sensor_msgs/msg/JointState",
    depth=100,
    reliable=True,
    fields=(
        ("header.stamp", "stamp of the sensor sample used, as on valve_command"),
        ("name[i]", "signal names, see pneumatic_cascade.core.controller.SIGNAL_NAMES"),
        (
            "position[i]",
            "signal values in SI units (m, m/s, N, Pa, Pa/s, V, s, 0/1 flags); "
            "y_err_m and v_err_m_s are the errors at the sample, prediction_s the "
            "delay-compensation horizon",
        ),
    ),
    description="Controller internal signals per tick (tracking error, s, g_d, pΔd, p̃Δ, û, "
    "saturation, prediction horizon τ).",
)

DIAGNOSTICS = Topic(
    name="/diagnostics",
    msg_type="diagnostic_msgs/msg/DiagnosticArray",
    depth=10,
    reliable=True,
    fields=(("status[]", "one DiagnosticStatus per node: level, message, key/value statistics"),),
    description="Health of every node: loop timing, watchdog, rejected input (about 1 Hz).",
)

#: Every stream a run records, in a stable order.
ALL_TOPICS = (
    JOINT_STATES,
    CHAMBER1_PRESSURE,
    CHAMBER2_PRESSURE,
    REFERENCE,
    VALVE_COMMAND,
    CONTROLLER_STATE,
    DIAGNOSTICS,
)

#: Topics the controller needs to run (its inputs).
CONTROLLER_INPUTS = (JOINT_STATES, CHAMBER1_PRESSURE, CHAMBER2_PRESSURE, REFERENCE)

BY_NAME = {t.name: t for t in ALL_TOPICS}


def qos_profile(topic: Topic):
    """The rclpy ``QoSProfile`` of ``topic`` (imports rclpy lazily)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=topic.depth,
        reliability=ReliabilityPolicy.RELIABLE if topic.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


def offered_qos_yaml(topic: Topic) -> str:
    """The rosbag2 ``offered_qos_profiles`` YAML string for ``topic``, in the form rosbag2 Jazzy
    (metadata version 9) writes it: policies by name (``keep_last``, ``reliable``/``best_effort``,
    ``volatile``, ``automatic``) and "infinite" durations as sec 9223372036, nsec 854775807.
    The same text goes into the MCAP channel metadata and metadata.yaml (rosbags returns no messages
    when the two differ)."""
    inf = "    sec: 9223372036\n    nsec: 854775807\n"
    return (
        "- history: keep_last\n"
        f"  depth: {topic.depth}\n"
        f"  reliability: {'reliable' if topic.reliable else 'best_effort'}\n"
        "  durability: volatile\n"
        "  deadline:\n" + inf + "  lifespan:\n" + inf + "  liveliness: automatic\n"
        "  liveliness_lease_duration:\n" + inf + "  avoid_ros_namespace_conventions: false\n"
    )


def markdown_table() -> str:
    """The contract as a Markdown table (README.md embeds the same)."""
    rows = ["| topic | type | QoS | fields and units |", "|---|---|---|---|"]
    for t in ALL_TOPICS:
        qos = f"{'reliable' if t.reliable else 'best effort'}, keep last {t.depth}"
        fields = "<br>".join(f"`{f}`: {d}" for f, d in t.fields)
        rows.append(f"| `{t.name}` | `{t.msg_type}` | {qos} | {fields} |")
    return "\n".join(rows)
