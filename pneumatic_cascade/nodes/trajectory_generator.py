"""trajectory_generator: streams the ``reference`` of the axis at the control rate.

Start (docs/decisions/start-order.md): waits for the first valid ``joint_states`` (a polled
subscription) and, with ``trajectory.wait_for_controller``, for a controller: a node in the graph
that subscribes ``reference`` and publishes ``valve_command``, every ``reference`` reader matched,
and a ``valve_command`` carrying the stamp of a ``joint_states`` sample this node saw (the
controller stamps so only once its ``reference`` reader matched too), all for
:data:`START_SETTLE_S` in a row; then every plant (a node publishing ``joint_states``) saying in
``/diagnostics`` that it applies that controller's commands (:data:`PLANT_STATUS_WAIT_S` for a
plant without a status). Then it starts the configured trajectory from the axis' current
position with the soft start (:func:`pneumatic_cascade.core.simulation.build_trajectory`).

Output: every ``trajectory.publish_every_ticks`` control periods (K) one JointTrajectory of
``trajectory.preview_points`` points (N >= K) one period apart (topic contract: ``header.stamp``
= the time point 0 applies to; ``effort[0]`` = jerk). The N - K points beyond the next message
are a preview, so a late message costs the controller nothing; one message per K periods cuts
this node's CPU (docs/performance.md). Packed to CDR by a fixed-shape packer, published as bytes.

Parameters: section ``trajectory`` plus ``cylinder.stroke_m`` and ``controller.control_rate_hz``.
A live change rebuilds the trajectory from the latest measured position and restarts it (from
rest); an infeasible one is rejected with the TrajectoryError text and the running one stays.
An infeasible configuration at start-up is a configuration error (exit code 2).
"""

from __future__ import annotations

import struct
import sys
import time
from collections import deque

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from ..bag.cdr import joint_trajectory_point_packer, read_joint_state
from ..core.commander import (
    DIAG_OUTPUT,
    OUTPUT_ENABLED,
    applies_commands_of,
    resolve_node_name,
)
from ..core.config import AxisConfig, ConfigError
from ..core.simulation import build_trajectory, trajectory_params
from ..core.topics import (
    AXIS_JOINT,
    DIAGNOSTICS,
    JOINT_STATES,
    REFERENCE,
    VALVE_COMMAND,
    qos_profile,
)
from ..core.trajectory import TrajectoryError
from ..runtime.clock import make_now_ns, steady_clock
from ..runtime.diagnostics import Diagnostics, LogThrottle, fmt, stats_items
from ..runtime.params import SchemaParams
from ..runtime.process import run_node
from ..runtime.stats import RingStats
from ..runtime.subscriptions import PolledSubscription

NODE_NAME = "trajectory_generator"
SECTIONS = ("trajectory",)
EXTRA_KEYS = ("cylinder.stroke_m", "controller.control_rate_hz")
#: Seconds between retries when the trajectory from the measured position is infeasible.
RETRY_S = 1.0
#: Period of looking for the first ``joint_states`` sample before the trajectory starts [s].
START_POLL_S = 0.01
#: How long the controller must have been matched before the trajectory starts [s]: longer than
#: the stall a joining participant causes in the nodes whose readers match its writers (130-340 ms
#: from the matching on, Fast DDS shared-memory port opening; docs/decisions/composed-default.md),
# so that
#: it is over before the motion starts.
START_SETTLE_S = 0.5
#: How long after the settle to wait for the first ``/diagnostics`` status of a plant (a node
#: publishing ``joint_states``) before starting without it [s]: statuses come at 1 Hz, discovery
#: of a late endpoint repeats every 3 s; a plant of another package may publish none.
PLANT_STATUS_WAIT_S = 10.0
#: Keys that change how the reference is streamed, not the trajectory (no restart).
STREAM_KEYS = frozenset(
    {
        "trajectory.publish_every_ticks",
        "trajectory.preview_points",
        "trajectory.wait_for_controller",
        "controller.control_rate_hz",
    }
)


def _describe(cfg: AxisConfig) -> str:
    """``trajectory.key = value`` of the parameters the configured type uses."""
    used = [k for k in trajectory_params(cfg) if k != "type"]
    return (
        ", ".join(f"trajectory.{k} = {getattr(cfg.trajectory, k)!r}" for k in used)
        + f" (trajectory.type = {cfg.trajectory.type!r})"
    )


class TrajectoryGeneratorNode(Node):
    def __init__(self):
        super().__init__(NODE_NAME)
        self.params = SchemaParams(
            self, SECTIONS, EXTRA_KEYS, validate=self._validate, apply=self._apply
        )
        cfg = self.params.cfg
        try:
            build_trajectory(cfg)  # the configuration itself must be feasible
        except TrajectoryError as exc:
            raise ConfigError(f"infeasible trajectory ({_describe(cfg)}): {exc}") from None
        self._steady = steady_clock()
        self._now_ns = make_now_ns(self)
        self._log = LogThrottle(self.get_logger(), 10.0)
        self._traj = None
        self._t0_ns = 0
        self._y = float("nan")  # latest measured position
        self._n_js = 0
        self._error = ""
        self._retry_ns = 0
        self._n_published = 0
        self._restarts = 0
        self._waiting = "waiting for the first joint_states message"
        self._ready_ns = 0
        self._last = (float("nan"), float("nan"), float("nan"), float("nan"))
        self._pub = self.create_publisher(JointTrajectory, REFERENCE.name, qos_profile(REFERENCE))
        # the position is read only to start or restart a trajectory: a polled subscription costs
        # no callback per 1 kHz sample (the start poll timer runs until the first sample)
        self._js = PolledSubscription(
            self, JointState, JOINT_STATES.name, qos_profile(JOINT_STATES)
        )
        # until the start: the controller's commands, to see that it computes on current samples
        # (graph matching alone let the reference start seconds before the controller's sensor
        # readers matched on a loaded machine, so its first sample tripped)
        self._cmd = PolledSubscription(
            self, JointState, VALVE_COMMAND.name, qos_profile(VALVE_COMMAND)
        )
        self._js_stamps = deque(maxlen=64)  # stamps of the latest samples seen [ns]
        self._commanding = False
        # until the start: the plants' statuses, to see that the plant applies the controller's
        # commands (the controller's writer can match before the plant's reader does)
        self._plant_status = {}  # status name -> its latest values
        self._plant_warned = False
        self._diag_sub = self.create_subscription(
            DiagnosticArray, DIAGNOSTICS.name, self._on_diagnostics, qos_profile(DIAGNOSTICS)
        )
        self._controllers = ()
        self._wait_timer = self.create_timer(
            START_POLL_S, self._wait_for_position, clock=self._steady
        )
        self._diag = Diagnostics(self)
        self._period = RingStats()
        self._timer = None
        self._start_timer(cfg)
        self.create_timer(1.0, self._publish_diagnostics, clock=self._steady)
        self.get_logger().info(
            f"{cfg.trajectory.type} trajectory at "
            f"{cfg.controller.control_rate_hz:g} Hz; "
            "waiting for the first joint_states message"
        )

    # ------------------------------------------------------------------ trajectory
    def _build(self, cfg: AxisConfig):
        """The trajectory of ``cfg`` from the measured position (or the configured start)."""
        self._read_position()
        y = self._y if self._n_js else None
        return build_trajectory(cfg, start_position_m=y)

    def _start(self, traj, why: str) -> None:
        self._traj = traj
        self._t0_ns = self._now_ns()
        self._error = ""
        self.get_logger().info(f"{why}: {traj!r} from y = {self._y:.4f} m")

    def _validate(self, new_cfg: AxisConfig, keys):
        if not any(
            (k.startswith("trajectory.") or k == "cylinder.stroke_m") and k not in STREAM_KEYS
            for k in keys
        ):
            return None
        try:
            return self._build(new_cfg)
        except TrajectoryError as exc:
            changed = ", ".join(f"{k} = {self._value(new_cfg, k)!r}" for k in sorted(keys))
            raise ValueError(f"{changed} rejected: {exc}") from None

    @staticmethod
    def _value(cfg: AxisConfig, key: str):
        sec, name = key.split(".", 1)
        return getattr(getattr(cfg, sec), name)

    def _apply(self, old: AxisConfig, new: AxisConfig, keys, prepared) -> None:
        if STREAM_KEYS & set(keys):
            self._start_timer(new)
        if prepared is not None and self._traj is not None:  # before: the start gate decides
            self._restarts += 1
            self._start(prepared, "trajectory restarted")
        self.get_logger().info(
            "parameters applied: "
            + ", ".join(f"{k} = {fmt(self.params.value(k))}" for k in sorted(keys))
        )

    def _read_position(self) -> bool:
        """Take every queued ``joint_states`` sample; keep the newest valid position.
        True if there was one."""
        got = False
        take = self._js.take
        while True:
            data = take()
            if data is None:
                return got
            try:
                stamp, npos, y, _nv, _v = read_joint_state(data)
            except struct.error:
                continue
            if npos < 1 or y - y != 0.0:
                continue
            if self._cmd is not None:
                self._js_stamps.append(stamp)
            self._y = y
            self._n_js += 1
            got = True

    def _controller_ready(self, now_ns: int) -> bool:
        """True once a controller has been matched for START_SETTLE_S (see the module doc);
        ``self._waiting`` says what is missing."""
        if not self.params.cfg.trajectory.wait_for_controller:
            return True
        subs = self.get_subscriptions_info_by_topic(self._pub.topic_name)
        drivers = {
            (p.node_name, p.node_namespace)
            for p in self.get_publishers_info_by_topic(self.resolve_topic_name(VALVE_COMMAND.name))
        }
        self._controllers = [
            resolve_node_name(s.node_name, s.node_namespace)
            for s in subs
            if (s.node_name, s.node_namespace) in drivers
        ]
        if not self._controllers:
            self._waiting = (
                "waiting for a controller (a node subscribing reference and "
                "publishing valve_command)"
            )
            self._ready_ns = 0
            return False
        if self._pub.get_subscription_count() < len(subs):
            self._waiting = "waiting for every reference subscription to match"
            self._ready_ns = 0
            return False
        if not self._controller_commanding():
            self._waiting = "waiting for a valve_command computed from a complete sample"
            self._ready_ns = 0
            return False
        if not self._ready_ns:
            self._ready_ns = now_ns
        self._waiting = "controller matched, settling"
        waited = now_ns - self._ready_ns - int(START_SETTLE_S * 1e9)
        return waited >= 0 and self._plant_follows(waited)

    def _on_diagnostics(self, msg) -> None:
        for st in msg.status:
            self._plant_status[st.name] = {kv.key: kv.value for kv in st.values}

    def _plant_follows(self, waited_ns: int) -> bool:
        """True when every plant (a node publishing ``joint_states``) said in its latest
        ``/diagnostics`` status that it applies the controller's commands, or publishes no command
        items; a plant without any status is given PLANT_STATUS_WAIT_S."""
        topic = self.resolve_topic_name(JOINT_STATES.name)
        for p in self.get_publishers_info_by_topic(topic):
            name = resolve_node_name(p.node_name, p.node_namespace).lstrip("/")
            if name not in self._plant_status:
                if waited_ns < int(PLANT_STATUS_WAIT_S * 1e9):
                    self._waiting = f"waiting for the first /diagnostics status of {name}"
                    return False
                if not self._plant_warned:
                    self._plant_warned = True
                    self.get_logger().warning(
                        f"no /diagnostics status of {name} within {PLANT_STATUS_WAIT_S:g} s: "
                        "starting without its word that it applies the controller's commands"
                    )
            elif applies_commands_of(self._plant_status[name], self._controllers) is False:
                output = self._plant_status[name].get(DIAG_OUTPUT, OUTPUT_ENABLED)
                self._waiting = (
                    f"waiting for {name} to apply the valve_command of "
                    f"{', '.join(self._controllers)} (its /diagnostics"
                    + ("" if output == OUTPUT_ENABLED else f": output {output}, call its ~/enable")
                    + ")"
                )
                return False
        return True

    def _controller_commanding(self) -> bool:
        """True once a ``valve_command`` carries the stamp of a sample seen here: the controller
        computes on complete samples (its safe commands without one carry its own clock's time)."""
        take = self._cmd.take if self._cmd is not None else None
        seen = set(self._js_stamps)
        while take is not None and not self._commanding:
            data = take()
            if data is None:
                break
            try:
                self._commanding = read_joint_state(data)[0] in seen
            except struct.error:
                continue
        return self._commanding

    def _wait_for_position(self) -> None:
        """Start poll (every START_POLL_S until the trajectory runs)."""
        self._read_position()
        if self._traj is not None or not self._n_js:
            return
        now = time.monotonic_ns()
        if now < self._retry_ns or not self._controller_ready(now):
            return
        try:
            self._start(self._build(self.params.cfg), "trajectory started")
        except TrajectoryError as exc:
            self._error = str(exc)
            self._retry_ns = now + int(RETRY_S * 1e9)
            self._log.error("start", f"cannot start the trajectory from y = {self._y:.4f} m: {exc}")
            return
        self.destroy_timer(self._wait_timer)
        self._wait_timer = None
        if self._cmd is not None:  # not needed any more: no delivery per command
            self._cmd.destroy()
            self._cmd = None
        if self._diag_sub is not None:
            self.destroy_subscription(self._diag_sub)
            self._diag_sub = None

    # ------------------------------------------------------------------ streaming
    def _start_timer(self, cfg: AxisConfig) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
        tr = cfg.trajectory
        n = tr.preview_points
        dt = int(round(1e9 / cfg.controller.control_rate_hz))  # point spacing [ns]
        self._offsets_ns = [i * dt for i in range(n)]
        self._offsets_s = [i * dt * 1e-9 for i in range(n)]
        # fixed-shape CDR packer of N one-joint points: published as bytes (publish_raw)
        self._pack = joint_trajectory_point_packer([AXIS_JOINT], 1, 1, 1, 1, n_points=n)
        self._args = [0.0] * (6 * n)
        self._last_tick_ns = time.monotonic_ns()
        self._timer = self.create_timer(
            tr.publish_every_ticks * dt * 1e-9, self._tick, clock=self._steady
        )

    def _tick(self) -> None:
        t = time.monotonic_ns()
        self._period.add((t - self._last_tick_ns) * 1e-6)
        self._last_tick_ns = t
        traj = self._traj
        if traj is None:
            return
        now = self._now_ns()
        elapsed = now - self._t0_ns
        if elapsed < 0:
            elapsed = 0
        sample, args = traj.sample, self._args
        t_s = elapsed * 1e-9
        k = 0
        for off_ns, off_s in zip(self._offsets_ns, self._offsets_s):
            args[k], args[k + 1], args[k + 2], args[k + 3] = sample(t_s + off_s)
            args[k + 4], args[k + 5] = divmod(elapsed + off_ns, 1_000_000_000)
            k += 6
        self._last = tuple(args[:4])
        sec, nsec = divmod(now, 1_000_000_000)
        self._pub.publish(self._pack(sec, nsec, *args))
        self._n_published += 1

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self) -> None:
        self._read_position()
        per = self._period.summary()
        cfg = self.params.cfg
        if self._traj is not None:
            level, msg = 0, "streaming"
        elif self._error:
            level, msg = 2, f"cannot start the trajectory: {self._error}"
        else:
            level, msg = (
                1,
                (self._waiting if self._n_js else "waiting for the first joint_states message"),
            )
        items = [
            ("trajectory", repr(self._traj) if self._traj is not None else cfg.trajectory.type),
            (
                "time_from_start_s",
                (self._now_ns() - self._t0_ns) * 1e-9 if self._traj is not None else float("nan"),
            ),
            ("y_d_m", self._last[0]),
            ("v_d_m_s", self._last[1]),
            ("published", self._n_published),
            ("restarts", self._restarts),
            ("y_measured_m", self._y),
        ]
        items += stats_items("timer_period", per)
        self._diag.publish(level, msg, items)


def make_node():
    return TrajectoryGeneratorNode()


def main(args=None) -> int:
    return run_node(make_node, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
