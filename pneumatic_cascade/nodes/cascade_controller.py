"""cascade_controller: the 1 kHz cascade (or PID) controller of the axis, as a lifecycle node.

ROS glue around :class:`pneumatic_cascade.core.control_loop.ControlLoop` (sample assembly, input
checks,
reference rule, fault policy, delay compensation, following-error trip): parameters, endpoints,
the control-rate timer, lifecycle, logging and ``/diagnostics``.

Inputs (:mod:`pneumatic_cascade.core.topics`): ``joint_states`` (the only callback),
``chamber1/pressure``,
``chamber2/pressure`` and ``reference`` (polled queues drained in that callback and on the tick, so
a sample costs one wake-up). ``compute_on = sample`` (default) runs the law when a sample completes;
``timer`` on the next control tick (adds 0..1 period of delay). The tick supervises: no new sample
for ``controller.sensor_timeout_s`` or an invalid sensor input -> the safe voltage.

Outputs per computed sample: ``valve_command`` (name ``valve``, position[0] = U [V], stamp of the
sensor sample used) and ``controller/state`` (names ``SIGNAL_NAMES``), packed to CDR by fixed-shape
packers and published as bytes (docs/decisions/raw-cdr-publishing.md).

A trip is ERROR in ``/diagnostics`` until the reset (deactivate + activate), published at once and
logged once at ERROR; transient faults log at most once per second and key. Lifecycle:
``autostart`` configures and activates at start-up; deactivate publishes the safe voltage once.
Parameters: schema sections ``cylinder gas valve controller pid`` and ``simulation.controller``,
all live.
"""

from __future__ import annotations

import struct
import sys
import time

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from sensor_msgs.msg import FluidPressure, JointState
from trajectory_msgs.msg import JointTrajectory

from ..bag.cdr import (
    joint_state_packer,
    read_fluid_pressure,
    read_joint_state,
    read_reference_points,
)
from ..core.config import AxisConfig
from ..core.control_loop import (
    ERROR,
    EV_FAULT,
    EV_RECOVERED,
    EV_TRIPPED,
    FAULT_ENTRIES,
    NEW_FAULT,
    NEW_SAMPLE,
    ControlLoop,
)
from ..core.controller import SIGNAL_NAMES
from ..core.topics import (
    CHAMBER1_PRESSURE,
    CHAMBER2_PRESSURE,
    CONTROLLER_STATE,
    JOINT_STATES,
    REFERENCE,
    VALVE_COMMAND,
    qos_profile,
)
from ..runtime.clock import make_now_ns, steady_clock
from ..runtime.diagnostics import Diagnostics, LogThrottle, fmt, stats_items
from ..runtime.params import SchemaParams, declare_node_param
from ..runtime.process import run_node
from ..runtime.stats import RingStats
from ..runtime.subscriptions import PolledSubscription

NODE_NAME = "cascade_controller"
SECTIONS = ("cylinder", "gas", "valve", "model", "controller", "pid")
EXTRA_KEYS = ("simulation.controller",)
#: A timer period longer than this many nominal periods counts as a missed tick.
MISSED_TICK_FACTOR = 1.5


class CascadeControllerNode(LifecycleNode):
    def __init__(self):
        super().__init__(NODE_NAME)
        self._autostart = declare_node_param(
            self,
            "autostart",
            True,
            "configure and activate at start-up (no lifecycle client needed)",
            read_only=True,
        )
        self._compute_on = declare_node_param(
            self,
            "compute_on",
            "sample",
            "sample: run the law when a sensor sample completes; timer: on the next control tick",
            read_only=True,
            choices=("sample", "timer"),
        )
        self.params = SchemaParams(self, SECTIONS, EXTRA_KEYS, apply=self._apply)
        self._steady = steady_clock()
        self._now_ns = make_now_ns(self)
        self._log = LogThrottle(self.get_logger())
        self._diag = Diagnostics(self)
        self._loop = ControlLoop(self.params.cfg)
        self._configured = False
        self._active = False
        self._timer = None
        self._pubs = []
        self._subs = []
        self._polled = []  # (PolledSubscription, handler) of the polled inputs
        self._ref_sub = None
        self._state_label = "unconfigured"
        self._new_sample = False
        self._reset_stats()
        self._take_config(self.params.cfg)
        self.create_timer(1.0, self._publish_diagnostics, clock=self._steady)

    # ------------------------------------------------------------------ start / stop hooks
    def start(self) -> None:
        """Called by ``main()`` before spinning: autostart = configure + activate."""
        if self._autostart:
            self.trigger_configure()
            self.trigger_activate()

    def stop(self) -> None:
        """Called by ``main()`` on SIGINT/SIGTERM: leave the valve at the safe voltage."""
        if self._active:
            self._publish_safe(self._now_ns())

    # ------------------------------------------------------------------ configuration
    def _take_config(self, cfg: AxisConfig) -> None:
        had_note = self._loop.note
        self._loop.load(cfg)
        if self._loop.note and not had_note:  # once, when it becomes true
            self.get_logger().warn(f"controller.acceleration_source: {self._loop.note}")
        self._period_s = 1.0 / cfg.controller.control_rate_hz
        self._period_ms = 1e3 * self._period_s

    def _apply(self, old: AxisConfig, new: AxisConfig, keys, _prepared) -> None:
        self._take_config(new)
        if "controller.control_rate_hz" in keys and self._timer is not None:
            self._start_timer()
        self.get_logger().info(
            "parameters applied: "
            + ", ".join(f"{k} = {fmt(self.params.value(k))}" for k in sorted(keys))
        )

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state) -> TransitionCallbackReturn:
        # fixed-shape CDR packers: both outputs are published as bytes
        self._pack_cmd = joint_state_packer(["valve"], 1)
        self._u_out = self._loop.safe_u  # last voltage published [V]
        self._pack_state = joint_state_packer(SIGNAL_NAMES, len(SIGNAL_NAMES))
        self._pub_cmd = self.create_publisher(
            JointState, VALVE_COMMAND.name, qos_profile(VALVE_COMMAND)
        )
        self._pub_state = self.create_publisher(
            JointState, CONTROLLER_STATE.name, qos_profile(CONTROLLER_STATE)
        )
        self._pubs = [self._pub_cmd, self._pub_state]
        # raw subscriptions decoded by the CDR readers; only joint_states wakes the node
        self._subs = [
            self.create_subscription(
                JointState,
                JOINT_STATES.name,
                self._on_joint_states,
                qos_profile(JOINT_STATES),
                raw=True,
            ),
        ]
        self._polled = [
            (
                PolledSubscription(
                    self, FluidPressure, CHAMBER1_PRESSURE.name, qos_profile(CHAMBER1_PRESSURE)
                ),
                self._on_p1,
            ),
            (
                PolledSubscription(
                    self, FluidPressure, CHAMBER2_PRESSURE.name, qos_profile(CHAMBER2_PRESSURE)
                ),
                self._on_p2,
            ),
            (
                PolledSubscription(self, JointTrajectory, REFERENCE.name, qos_profile(REFERENCE)),
                self._on_reference,
            ),
        ]
        self._ref_sub = self._polled[2][0]
        self._configured = True
        self._state_label = "inactive"
        self.get_logger().info(
            f"configured: {self._loop.kind} controller at {1.0 / self._period_s:g} Hz, "
            f"compute_on = {self._compute_on}, acceleration source "
            f"{self._loop.cfg.controller.acceleration_source}"
        )
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        self._loop.activate()
        self._active = True
        self._start_timer()
        self._state_label = "active"
        self.get_logger().info("active")
        return super().on_activate(state)

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self._active = False
        self._stop_timer()
        self._publish_safe(self._now_ns())
        self._state_label = "inactive"
        self.get_logger().info(f"inactive: safe voltage {self._loop.safe_u:g} V published once")
        return super().on_deactivate(state)

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._teardown()
        self._state_label = "unconfigured"
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        if self._active:
            self._active = False
            self._publish_safe(self._now_ns())
        self._teardown()
        self._state_label = "finalized"
        return TransitionCallbackReturn.SUCCESS

    def _teardown(self) -> None:
        self._stop_timer()
        for s in self._subs:
            self.destroy_subscription(s)
        for sub, _handler in self._polled:
            sub.destroy()
        self._polled = []
        self._ref_sub = None
        for p in self._pubs:
            self.destroy_publisher(p)
        self._subs, self._pubs = [], []
        self._configured = False

    def _start_timer(self) -> None:
        self._stop_timer()
        self._last_tick_ns = time.monotonic_ns()
        self._timer = self.create_timer(self._period_s, self._tick, clock=self._steady)

    def _stop_timer(self) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None

    # ------------------------------------------------------------------ inputs
    def _input_result(self, r: int) -> None:
        if r == NEW_SAMPLE:
            a = self._loop.s_arrival_ns
            self._sample_period.add((a - self._last_sample_ns) * 1e-6)
            self._last_sample_ns = a
            if self._compute_on == "sample":
                if self._active:
                    self._compute()
            else:
                self._new_sample = True
        elif r == NEW_FAULT and self._active:
            topic = self._loop.invalid_topic
            now = self._now_ns()
            self._enter_fault((ERROR, f"{topic}: {self._loop.bad[topic]}"), now)
            self._publish_safe(now)

    def _invalid(self, topic: str, why: str) -> None:
        self._input_result(self._loop.invalid(topic, why))

    def _drain(self) -> None:
        """Hand every queued message of the polled inputs to its handler, oldest first."""
        for sub, handler in self._polled:
            take = sub.take
            data = take()
            while data is not None:
                handler(data)
                data = take()

    def _on_joint_states(self, data: bytes) -> None:
        self._drain()  # the pressures of this sample were published before it
        try:
            stamp, npos, y, nvel, v = read_joint_state(data)
        except struct.error:
            return self._invalid("joint_states", "malformed message")
        self._input_result(self._loop.joint_state(stamp, npos, y, nvel, v))

    def _pressure(self, data: bytes, chamber: int) -> None:
        try:
            stamp, p = read_fluid_pressure(data)
        except struct.error:
            return self._invalid(f"chamber{chamber}/pressure", "malformed message")
        self._input_result(self._loop.pressure(chamber, stamp, p))

    def _on_p1(self, data: bytes) -> None:
        self._pressure(data, 1)

    def _on_p2(self, data: bytes) -> None:
        self._pressure(data, 2)

    def _on_reference(self, data: bytes) -> None:
        try:
            _stamp, t, y, v, a, j = read_reference_points(data)
        except struct.error:
            return self._invalid("reference", "malformed message")
        self._input_result(self._loop.reference(t, y, v, a, j))

    # ------------------------------------------------------------------ control
    def _compute(self) -> None:
        t0 = time.perf_counter_ns()
        loop = self._loop
        u = loop.compute(self._now_ns())
        stamp = loop.s_stamp
        ev = loop.event
        if not loop.law_ran:
            if not loop.ref.have and not self._reference_matched():
                stamp = self._now_ns()  # no sample's stamp: see _reference_matched
            self._publish_safe(stamp)
            if ev == EV_TRIPPED:
                # once until reset, whatever was logged before; in the bag at once
                self._log.latched(f"safe voltage {loop.safe_u:g} V: {loop.tripped}")
                self._publish_diagnostics()
            elif ev == EV_FAULT:
                self._log_fault(loop.last_fault_level, loop.last_fault)
            return
        if ev == EV_RECOVERED:
            self._log.info("running", "inputs valid: controller running")
        t_law = time.perf_counter_ns()
        sec, nsec = divmod(stamp, 1_000_000_000)
        self._pub_cmd.publish(self._pack_cmd(sec, nsec, u))
        t_cmd = time.perf_counter_ns()
        self._u_out = u
        self._latency_ms.add((self._now_ns() - stamp) * 1e-6)  # sensor stamp -> command out
        self._pub_state.publish(self._pack_state(sec, nsec, *loop.ctrl.signals()))
        self._law_ms.add((t_law - t0) * 1e-6)
        self._to_cmd_ms.add((t_cmd - t0) * 1e-6)
        self._compute_ms.add((time.perf_counter_ns() - t0) * 1e-6)

    def _log_fault(self, level: int, text: str) -> None:
        # throttled per key (a fault may flap at the control rate); an invalid input (ERROR) has
        # its own key, so a stale-sample warning just before it cannot hide it
        if level == ERROR:
            self._log.error("input", f"safe voltage {self._loop.safe_u:g} V: {text}")
        else:
            self._log.warn("fault", f"safe voltage {self._loop.safe_u:g} V: {text}")

    def _enter_fault(self, fault, stamp: int) -> None:
        if self._loop.enter_fault(fault, stamp):
            self._log_fault(*fault)

    def _reference_matched(self) -> bool:
        """True when the ``reference`` subscription is matched to a writer. Until then a safe
        command carries this node's clock, not the sample's stamp: the trajectory starts only on a
        command with a sample's stamp (docs/decisions/start-order.md), so a reference reader that
        matches late cannot meet a motion already under way."""
        sub = self._ref_sub
        return sub is not None and sub.handle.get_publisher_count() > 0

    def _publish_safe(self, stamp: int) -> None:
        if not self._pubs:
            return
        sec, nsec = divmod(max(stamp, 0), 1_000_000_000)
        self._pub_cmd.publish(self._pack_cmd(sec, nsec, self._loop.safe_u))
        self._u_out = self._loop.safe_u

    def _tick(self) -> None:
        t = time.monotonic_ns()
        dt_ms = (t - self._last_tick_ns) * 1e-6
        self._last_tick_ns = t
        self._period.add(dt_ms)
        self._ticks += 1
        if dt_ms > MISSED_TICK_FACTOR * self._period_ms:
            self._missed_ticks += 1
        if not self._active:
            return
        loop = self._loop
        if loop.needs_drain():
            self._drain()
        if self._new_sample:
            self._new_sample = False
            self._compute()
        fault = loop.supervise(t)
        if fault is not None:
            now = self._now_ns()
            self._enter_fault(fault, now)
            self._publish_safe(now)

    # ------------------------------------------------------------------ diagnostics
    def _reset_stats(self) -> None:
        self._period = RingStats()
        self._compute_ms = RingStats()  # whole computation: law + command + state publish
        self._to_cmd_ms = RingStats()  # until the command is published
        self._law_ms = RingStats()  # input checks, law, compensator (no publish)
        self._latency_ms = RingStats()
        self._sample_period = RingStats()
        self._ticks = 0
        self._missed_ticks = 0
        self._last_sample_ns = time.monotonic_ns()
        self._last_tick_ns = time.monotonic_ns()

    def _publish_diagnostics(self) -> None:
        loop = self._loop
        per = self._period.summary()
        comp = self._compute_ms.summary()
        to_cmd = self._to_cmd_ms.summary()
        law = self._law_ms.summary()
        lat = self._latency_ms.summary()
        smp = self._sample_period.summary()
        if not self._active:
            level = 0
            msg = f"{self._state_label}: not computing (valve left to the simulator watchdog)"
        elif loop.tripped:  # ERROR until reset, whether samples still come or not
            level = ERROR
            msg = f"tripped: {loop.tripped}"
        elif loop.win_safe:
            level = loop.win_level
            current = "now" if loop.faulted else "recovered"
            msg = f"safe voltage on {loop.win_safe} sample(s) ({current}): {loop.last_fault}"
        else:
            level, msg = 0, "running"
        items = [
            ("state", self._state_label),
            ("controller", loop.kind),
            ("compute_on", self._compute_on),
            ("acceleration_source_used", loop.cfg.controller.acceleration_source),
            ("acceleration_source_note", loop.note or "-"),
            ("control_rate_hz", 1.0 / self._period_s),
            ("ticks", self._ticks),
            ("missed_ticks", self._missed_ticks),
            ("ticks_without_new_sample", loop.ticks_without_sample),
            ("samples", loop.n_samples),
            ("commands_computed", loop.n_computed),
            ("delay_compensation", loop.comp is not None),
            ("safe_voltage_count", loop.n_safe),
            ("safe_voltage_window", loop.win_safe),
            ("faulted", loop.faulted),
            ("following_error_trip", loop.tripped or "-"),
            ("following_error_trip_stamp_ns", loop.trip_stamp_ns if loop.tripped else "-"),
            ("last_fault", loop.last_fault or "-"),
            ("fault_entries_window", loop.win_entries),
            (
                "last_fault_age_s",
                (time.monotonic_ns() - loop.last_fault_ns) * 1e-9
                if loop.last_fault
                else float("nan"),
            ),
            ("invalid_input_messages", loop.n_bad),
            ("compute_fraction_of_period_p50", comp["p50"] / self._period_ms),
            ("compute_fraction_of_period_p99", comp["p99"] / self._period_ms),
            ("compute_to_command_fraction_of_period_p99", to_cmd["p99"] / self._period_ms),
            ("compute_law_fraction_of_period_p50", law["p50"] / self._period_ms),
            ("compute_law_fraction_of_period_p99", law["p99"] / self._period_ms),
            ("valve_command_v", self._u_out if self._pubs else float("nan")),
        ]
        if self._configured:
            items.append(("y_err_m", loop.ctrl.y_err))
            items.append(("saturated", bool(loop.ctrl.saturated)))
        items += stats_items("timer_period", per)
        items += stats_items("compute", comp)
        items += stats_items("latency_stamp_to_command", lat)
        items += stats_items("sample_period", smp)
        for i in range(min(loop.win_entries, FAULT_ENTRIES)):
            items.append((f"fault_{i}_stamp_ns", loop.win_entry_stamp[i]))
            items.append((f"fault_{i}", loop.win_entry_text[i]))
        loop.take_window()
        self._diag.publish(level, msg, items)


def make_node():
    return CascadeControllerNode()


def main(args=None) -> int:
    return run_node(make_node, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
