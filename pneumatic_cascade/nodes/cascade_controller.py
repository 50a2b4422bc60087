"""cascade_controller: the 1 kHz cascade (or PID) controller of the axis, as a lifecycle node.

Inputs (topic contract, :mod:`pneumatic_cascade.topics`): ``joint_states``, ``chamber1/pressure``,
``chamber2/pressure`` and ``reference``. A *sensor sample* is complete when the three sensor
messages with the same ``header.stamp`` have arrived (only ``joint_states`` has a callback; the
pressures and the reference are :class:`~.common.PolledSubscription` queues drained in it and on
every control tick, so a sample whose pressures arrive after its motion completes at that tick,
and a sample costs one wake-up instead of four); the controller uses the newest complete sample.
The reference comes in batches of points one control period apart (topic contract; point i of a
message applies at ``header.stamp + time_from_start[i] - time_from_start[0]``); the controller
evaluates it at the sample's stamp from the newest message: the last point at or before the
stamp (point 0 if the stamp is earlier), Taylor-extrapolated by the remaining fraction of a period
(:func:`extrapolate`; exact to rounding for the C³ trajectories over one period). The law
(:func:`pneumatic_cascade.controller.make_controller`) runs once per new sample:

* ``compute_on = sample`` (default): as soon as the sample is complete, in its callback. The
  control-rate timer (``controller.control_rate_hz``, steady clock) then only supervises:
  it counts ticks without a new sample and publishes the safe voltage when no sample came for
  ``controller.sensor_timeout_s``.
* ``compute_on = timer``: on the next control-rate tick (the literal design). It adds the wait for
  the tick (0..1 period, 0.5 ms on average) to the loop delay; offline, one period of extra delay
  turns the tuned default's 0.9 mm peak error into about 40 mm (see the node report).

``controller.delay_compensation`` (on in ``controller_robust.yaml``,
:class:`~pneumatic_cascade.controller.DelayCompensator`): the law acts on the state predicted over
τ = (now - sample stamp) + ``controller.delay_compensation_extra_s`` (at most
``controller.delay_compensation_max_s``), with the reference at stamp + τ.

Following-error trip (``controller.max_following_error_m`` > 0; 0.05 m in
``controller_robust.yaml``): a sample with |y - y_d| beyond it latches the safe voltage, as a servo
drive trips, until the node is deactivated and activated again (over a starved machine the loop
otherwise drove the axis into its end stops, hundreds of mm off the reference).

Outputs per computed sample: ``valve_command`` (JointState, name ``valve``, position[0] = U [V],
header.stamp = stamp of the sensor sample used) and ``controller/state`` (JointState, name =
``SIGNAL_NAMES``, position = ``signals()``). Both are packed to CDR by fixed-shape packers and
published as bytes (no rclpy message conversion: about 20 us less per cold publish here,
``scripts/bench_publish_cost.py``).

Safe voltage (``controller.safe_voltage_v``, valve null) is published instead of the law's output
while any input is invalid: a NaN/inf or implausible value on a sensor topic or the reference (the
input stays faulted until a valid message on that topic arrives), a sensor sample older than
``controller.sensor_timeout_s`` (node clock now - stamp), a reference whose last point is older
than ``controller.reference_timeout_s`` (beyond the batch it is extrapolated from the last point),
or no reference yet. ``/diagnostics`` (about
1 Hz) names the input and the reason, with loop statistics: timer period p50/p99/p99.9/max, missed
ticks (period > 1.5x nominal), compute time per sample p50/p99 and as a fraction of the period,
sensor-stamp-to-command latency, safe-voltage count, last fault, and each fault the window
entered (``fault_<i>``, ``fault_<i>_stamp_ns`` = stamp of its first safe-voltage command).
A trip is ERROR there until the reset (with the tripping sample's stamp), published at once when it
trips, and logged once at ERROR (never throttled); repeating transient faults log at most once per
second and key.

``controller.acceleration_source = measured`` is not available over the topic contract (JointState
carries no acceleration): the node runs the ``differentiator`` source instead, says so once at
WARN and in the diagnostics key ``acceleration_source_used``.

Lifecycle: ``autostart`` (default true) configures and activates the node at start-up, so no
lifecycle client is needed. Deactivate publishes the safe voltage once and stops computing (the
simulator's watchdog then holds the valve at null); activate resets the controller state.
Parameters: schema sections ``cylinder gas valve controller pid`` and ``simulation.controller``
(cascade | pid), all live (gains through ``configure``; a change of kind builds a new controller).
"""
from __future__ import annotations

import math
import struct
import sys
import time

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from sensor_msgs.msg import FluidPressure, JointState
from trajectory_msgs.msg import JointTrajectory

from ..bag.cdr import joint_state_packer
from ..config import AxisConfig
from ..controller import SIGNAL_NAMES, DelayCompensator, make_controller
from ..topics import (CHAMBER1_PRESSURE, CHAMBER2_PRESSURE, CONTROLLER_STATE, JOINT_STATES,
                      REFERENCE, VALVE_COMMAND, qos_profile)
from ..trajectory import extrapolate
from .common import (Diagnostics, LogThrottle, PolledSubscription, RingStats, SchemaParams,
                     declare_node_param, fmt, make_now_ns, read_fluid_pressure, read_joint_state,
                     read_reference_points, run_node, stats_items, steady_clock)

NODE_NAME = "cascade_controller"
SECTIONS = ("cylinder", "gas", "valve", "controller", "pid")
EXTRA_KEYS = ("simulation.controller",)
#: A timer period longer than this many nominal periods counts as a missed tick.
MISSED_TICK_FACTOR = 1.5
#: Plausibility limits of the inputs (beyond them the value is treated as a sensor fault).
POSITION_TOLERANCE_FRACTION = 0.1      # y within [-0.1 L, 1.1 L]
VELOCITY_LIMIT_M_S = 50.0
PRESSURE_LIMIT_FACTOR = 2.0            # 0 < p <= 2 p_supply
#: Pending-sample slots (sensor messages of a few stamps may interleave).
_SLOTS = 8
_JS, _P1, _P2 = 1, 2, 4
_ALL = _JS | _P1 | _P2
_DONE = 8

_LEVEL_WARN, _LEVEL_ERROR = 1, 2
#: Transitions into a fault per diagnostics window published with their stamp and reason
#: (``fault_<i>_stamp_ns``, ``fault_<i>``): the stamp is that of the first safe-voltage command.
FAULT_ENTRIES = 8


def _out_of_range(name: str, x: float, lo: float, hi: float, unit: str) -> str:
    """Why ``x`` is not a valid ``name`` in [lo, hi] ("" if it is)."""
    if lo <= x <= hi:
        return ""
    if x != x or x in (math.inf, -math.inf):
        return f"{name} is {x!r}"
    return f"{name} {x!r} {unit} outside [{lo:g}, {hi:g}] {unit}"


class CascadeControllerNode(LifecycleNode):
    def __init__(self):
        super().__init__(NODE_NAME)
        self._autostart = declare_node_param(
            self, "autostart", True,
            "configure and activate at start-up (no lifecycle client needed)", read_only=True)
        self._compute_on = declare_node_param(
            self, "compute_on", "sample",
            "sample: run the law when a sensor sample completes; timer: on the next control tick",
            read_only=True, choices=("sample", "timer"))
        self.params = SchemaParams(self, SECTIONS, EXTRA_KEYS, apply=self._apply)
        self._steady = steady_clock()
        self._now_ns = make_now_ns(self)
        self._log = LogThrottle(self.get_logger())
        self._diag = Diagnostics(self)
        self._ctrl = None
        self._active = False
        self._timer = None
        self._pubs = []
        self._subs = []
        self._polled = []          # (PolledSubscription, handler) of the polled inputs
        self._state_label = "unconfigured"
        self._accel_note = ""
        self._tripped = ""
        self._trip_stamp_ns = -1   # stamp [ns] of the sample that tripped
        self._reset_inputs()
        self._reset_stats()
        self._load(self.params.cfg)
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
    def _effective(self, cfg: AxisConfig) -> AxisConfig:
        if cfg.controller.acceleration_source == "measured":
            self._accel_note = ("measured requested, not available over the topic contract "
                                "(JointState has no acceleration): using differentiator")
            return cfg.replace(**{"controller.acceleration_source": "differentiator"})
        self._accel_note = ""
        return cfg

    def _load(self, cfg: AxisConfig) -> None:
        had_note = self._accel_note
        eff = self._effective(cfg)
        if self._accel_note and not had_note:       # once, when it becomes true
            self.get_logger().warn(f"controller.acceleration_source: {self._accel_note}")
        self._eff = eff
        c = cfg.controller
        self._period_s = 1.0 / c.control_rate_hz
        self._period_ms = 1e3 * self._period_s
        self._sensor_timeout_ns = int(c.sensor_timeout_s * 1e9)
        self._ref_timeout_ns = int(c.reference_timeout_s * 1e9)
        self._safe_u = c.safe_voltage_v
        L = cfg.cylinder.stroke_m
        tol = POSITION_TOLERANCE_FRACTION * L
        self._y_lo, self._y_hi = -tol, L + tol
        self._ref_lo, self._ref_hi = 0.0, L
        self._p_max = PRESSURE_LIMIT_FACTOR * cfg.gas.supply_pressure_pa
        self._kind = cfg.simulation.controller
        # (re)built on every parameter change: the first sample after it has no ÿ estimate
        self._comp = DelayCompensator(max_gap_s=c.sensor_timeout_s) if c.delay_compensation else None
        self._comp_prev = 0
        self._comp_extra_ns = int(c.delay_compensation_extra_s * 1e9)
        self._fe_limit = c.max_following_error_m
        self._comp_max_ns = min(int(c.delay_compensation_max_s * 1e9), self._sensor_timeout_ns)

    def _apply(self, old: AxisConfig, new: AxisConfig, keys, _prepared) -> None:
        self._load(new)
        if self._ctrl is not None:
            if new.simulation.controller != old.simulation.controller:
                self._ctrl = make_controller(self._eff)
            else:
                self._ctrl.configure(self._eff)
            if "controller.control_rate_hz" in keys and self._timer is not None:
                self._start_timer()
        self.get_logger().info("parameters applied: " + ", ".join(
            f"{k} = {fmt(self.params.value(k))}" for k in sorted(keys)))

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state) -> TransitionCallbackReturn:
        self._ctrl = make_controller(self._eff)
        # fixed-shape CDR packers: both outputs are published as bytes (publish_raw)
        self._pack_cmd = joint_state_packer(["valve"], 1)
        self._u_out = self._safe_u        # last voltage published [V]
        self._pack_state = joint_state_packer(SIGNAL_NAMES, len(SIGNAL_NAMES))
        self._pub_cmd = self.create_publisher(JointState, VALVE_COMMAND.name,
                                              qos_profile(VALVE_COMMAND))
        self._pub_state = self.create_publisher(JointState, CONTROLLER_STATE.name,
                                                qos_profile(CONTROLLER_STATE))
        self._pubs = [self._pub_cmd, self._pub_state]
        # raw subscriptions: the CDR readers of .common take out the used fields (about 3 us
        # against 40-60 us for rclpy's deserialisation). Only joint_states wakes the node; the
        # pressures and the reference are polled subscriptions, drained when a joint_states
        # sample arrives (and on every control tick), so a sensor sample costs one callback.
        self._subs = [
            self.create_subscription(JointState, JOINT_STATES.name, self._on_joint_states,
                                     qos_profile(JOINT_STATES), raw=True),
        ]
        self._polled = [
            (PolledSubscription(self, FluidPressure, CHAMBER1_PRESSURE.name,
                                qos_profile(CHAMBER1_PRESSURE)), self._on_p1),
            (PolledSubscription(self, FluidPressure, CHAMBER2_PRESSURE.name,
                                qos_profile(CHAMBER2_PRESSURE)), self._on_p2),
            (PolledSubscription(self, JointTrajectory, REFERENCE.name,
                                qos_profile(REFERENCE)), self._on_reference),
        ]
        self._state_label = "inactive"
        self.get_logger().info(
            f"configured: {self._kind} controller at {1.0 / self._period_s:g} Hz, compute_on = "
            f"{self._compute_on}, acceleration source {self._eff.controller.acceleration_source}")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state) -> TransitionCallbackReturn:
        self._ctrl.reset()
        if self._comp is not None:
            self._comp.reset()
        self._faulted = True       # so that the first valid sample logs "running"
        self._tripped = ""         # a following-error trip is cleared by (re-)activation only
        self._trip_stamp_ns = -1
        self._win_safe = 0         # the diagnostics window restarts with the reset
        self._win_level = 0
        self._win_entries = 0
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
        self.get_logger().info(f"inactive: safe voltage {self._safe_u:g} V published once")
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
        for p in self._pubs:
            self.destroy_publisher(p)
        self._subs, self._pubs = [], []
        self._ctrl = None

    def _start_timer(self) -> None:
        self._stop_timer()
        self._last_tick_ns = time.monotonic_ns()
        self._timer = self.create_timer(self._period_s, self._tick, clock=self._steady)

    def _stop_timer(self) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None

    # ------------------------------------------------------------------ inputs
    def _reset_inputs(self) -> None:
        self._pend_stamp = [-1] * _SLOTS
        self._pend_mask = [0] * _SLOTS
        self._pend_y = [0.0] * _SLOTS
        self._pend_v = [0.0] * _SLOTS
        self._pend_p1 = [0.0] * _SLOTS
        self._pend_p2 = [0.0] * _SLOTS
        self._s_stamp = -1                 # newest complete sample
        self._js_stamp = -1                # newest valid joint_states stamp
        self._s_y = self._s_v = self._s_p1 = self._s_p2 = 0.0
        self._s_arrival_ns = 0             # steady time it completed
        self._new_sample = False
        self._bad = {"joint_states": "", "chamber1/pressure": "", "chamber2/pressure": "",
                     "reference": ""}
        self._n_bad = 0
        self._have_ref = False
        # the newest reference batch: point times [ns] and values; cursor of the last point used
        self._ref_t = [0]
        self._ref_y, self._ref_v, self._ref_a, self._ref_j = [0.0], [0.0], [0.0], [0.0]
        self._ref_i = 0
        self._ref_end = 0                  # time of its last point [ns]
        self._faulted = True

    def _input_fault(self, topic: str, why: str) -> None:
        """An invalid message on ``topic``: the input is faulted until a valid one arrives."""
        first = not self._bad[topic]
        self._bad[topic] = why
        self._n_bad += 1
        if self._active and first:
            now = self._now_ns()
            self._enter_fault((_LEVEL_ERROR, f"{topic}: {why}"), now)
            self._publish_safe(now)

    def _slot(self, stamp: int) -> int:
        st = self._pend_stamp
        for i in range(_SLOTS):
            if st[i] == stamp:
                return i
        i = st.index(min(st))
        st[i] = stamp
        self._pend_mask[i] = 0
        return i

    def _merged(self, i: int, bit: int) -> None:
        m = self._pend_mask[i] | bit
        self._pend_mask[i] = m
        if m == _ALL:
            self._pend_mask[i] = _ALL | _DONE
            stamp = self._pend_stamp[i]
            if stamp > self._s_stamp:
                self._s_stamp = stamp
                self._s_y, self._s_v = self._pend_y[i], self._pend_v[i]
                self._s_p1, self._s_p2 = self._pend_p1[i], self._pend_p2[i]
                self._s_arrival_ns = time.monotonic_ns()
                self._sample_period.add((self._s_arrival_ns - self._last_sample_ns) * 1e-6)
                self._last_sample_ns = self._s_arrival_ns
                self._n_samples += 1
                if self._compute_on == "sample":
                    if self._active:
                        self._compute()
                else:
                    self._new_sample = True

    def _drain(self) -> None:
        """Hand every queued message of the polled inputs to its handler, oldest first."""
        for sub, handler in self._polled:
            take = sub.take
            data = take()
            while data is not None:
                handler(data)
                data = take()

    def _on_joint_states(self, data: bytes) -> None:
        self._drain()          # the pressures of this sample were published before it
        try:
            stamp, npos, y, nvel, v = read_joint_state(data)
        except struct.error:
            self._input_fault("joint_states", "malformed message")
            return
        if npos < 1 or nvel < 1:
            self._input_fault("joint_states", "position[0] or velocity[0] missing")
            return
        if not (self._y_lo <= y <= self._y_hi and -VELOCITY_LIMIT_M_S <= v <= VELOCITY_LIMIT_M_S):
            self._input_fault("joint_states",
                              _out_of_range("position", y, self._y_lo, self._y_hi, "m")
                              or _out_of_range("velocity", v, -VELOCITY_LIMIT_M_S,
                                               VELOCITY_LIMIT_M_S, "m/s"))
            return
        self._bad["joint_states"] = ""
        if stamp > self._js_stamp:
            self._js_stamp = stamp
        i = self._slot(stamp)
        self._pend_y[i] = y
        self._pend_v[i] = v
        self._merged(i, _JS)

    def _pressure(self, data: bytes, topic: str, bit: int, store) -> None:
        try:
            stamp, p = read_fluid_pressure(data)
        except struct.error:
            self._input_fault(topic, "malformed message")
            return
        if not (0.0 < p <= self._p_max):
            self._input_fault(topic, _out_of_range("pressure", p, 0.0, self._p_max, "Pa")
                              or f"pressure {p!r} Pa is not above 0 Pa (absolute)")
            return
        self._bad[topic] = ""
        i = self._slot(stamp)
        store[i] = p
        self._merged(i, bit)

    def _on_p1(self, data: bytes) -> None:
        self._pressure(data, "chamber1/pressure", _P1, self._pend_p1)

    def _on_p2(self, data: bytes) -> None:
        self._pressure(data, "chamber2/pressure", _P2, self._pend_p2)

    def _on_reference(self, data: bytes) -> None:
        try:
            _stamp, t, y, v, a, j = read_reference_points(data)
        except struct.error:
            self._input_fault("reference", "malformed message")
            return
        if not t:
            self._input_fault("reference", "no trajectory point")
            return
        lo, hi = self._ref_lo, self._ref_hi
        prev = t[0]
        for i, ti in enumerate(t):
            yd, vd, ad, jd = y[i], v[i], a[i], j[i]
            if not (lo <= yd <= hi):
                self._input_fault("reference", f"point {i}: " +
                                  _out_of_range("position", yd, lo, hi, "m"))
                return
            if not (vd - vd == 0.0 and ad - ad == 0.0 and jd - jd == 0.0):
                # (a missing field reads as nan)
                self._input_fault("reference", f"point {i}: non-finite or missing derivative "
                                  f"(velocity {vd!r}, acceleration {ad!r}, jerk {jd!r})")
                return
            if ti < prev:
                self._input_fault("reference", f"point {i}: time_from_start goes back by "
                                  f"{(prev - ti) * 1e-9:g} s")
                return
            prev = ti
        self._bad["reference"] = ""
        self._ref_t, self._ref_y, self._ref_v, self._ref_a, self._ref_j = t, y, v, a, j
        self._ref_i = 0
        self._ref_end = t[-1]
        self._have_ref = True

    def _reference_at(self, stamp: int, move: bool = True):
        """(y_d, v_d, a_d, j_d) at ``stamp`` [ns]: the newest batch's last point at or before it
        (point 0 if none), extrapolated to the stamp. ``move`` False leaves the cursor where it
        is (the delay compensator's look-ahead at stamp + τ)."""
        t = self._ref_t
        i = self._ref_i
        if t[i] > stamp:
            i = 0
        last = len(t) - 1
        while i < last and t[i + 1] <= stamp:
            i += 1
        if move:
            self._ref_i = i
        return extrapolate(self._ref_y[i], self._ref_v[i], self._ref_a[i], self._ref_j[i],
                           (stamp - t[i]) * 1e-9)

    # ------------------------------------------------------------------ control
    def _fault_reason(self, now_ns: int):
        """(level, text) of the first reason not to run the law, or None."""
        if self._tripped:
            return _LEVEL_ERROR, self._tripped
        bad = self._bad
        for topic in ("joint_states", "chamber1/pressure", "chamber2/pressure", "reference"):
            why = bad[topic]
            if why:
                return _LEVEL_ERROR, f"{topic}: {why}"
        age = now_ns - self._s_stamp
        if age > self._sensor_timeout_ns:
            return _LEVEL_WARN, (f"sensor sample {age * 1e-6:.1f} ms old (> controller."
                                 f"sensor_timeout_s = {self._sensor_timeout_ns * 1e-9:g} s)")
        if not self._have_ref:
            return _LEVEL_WARN, "reference: none received yet"
        age = now_ns - self._ref_end
        if age > self._ref_timeout_ns:
            return _LEVEL_WARN, (f"reference ran out {age * 1e-6:.1f} ms ago (its last point; > "
                                 f"controller.reference_timeout_s = {self._ref_timeout_ns * 1e-9:g} s)")
        return None

    def _compute(self) -> None:
        t0 = time.perf_counter_ns()
        now = self._now_ns()
        stamp = self._s_stamp
        fault = self._fault_reason(now)
        if fault is not None:
            self._enter_fault(fault, stamp)
            self._publish_safe(stamp)
            return
        comp = self._comp
        if self._faulted:
            self._faulted = False
            self._ctrl.reset()
            if comp is not None:
                comp.reset()
            self._log.info("running", "inputs valid: controller running")
        if comp is None:
            yd, vd, ad, jd = self._reference_at(stamp)
            u = self._ctrl.update(self._s_y, self._s_v, self._s_p1, self._s_p2, 0.0, yd, vd, ad, jd)
        else:
            # the command acts tau after the sample: its age now plus the transport after this
            tau = now - stamp + self._comp_extra_ns
            if tau < 0:
                tau = 0
            elif tau > self._comp_max_ns:
                tau = self._comp_max_ns
            ref = self._reference_at(stamp)
            u = comp.update(self._ctrl, self._s_y, self._s_v, self._s_p1, self._s_p2, 0.0,
                            (stamp - self._comp_prev) * 1e-9, tau * 1e-9, ref,
                            self._reference_at(stamp + tau, False))
            self._comp_prev = stamp
        lim = self._fe_limit
        if lim > 0.0 and not -lim <= self._ctrl.y_err <= lim:
            self._trip(stamp, lim)
            return
        t_law = time.perf_counter_ns()
        sec, nsec = divmod(stamp, 1_000_000_000)
        self._pub_cmd.publish(self._pack_cmd(sec, nsec, u))
        t_cmd = time.perf_counter_ns()
        self._u_out = u
        self._latency_ms.add((self._now_ns() - stamp) * 1e-6)   # sensor stamp -> command out
        self._pub_state.publish(self._pack_state(sec, nsec, *self._ctrl.signals()))
        self._n_computed += 1
        self._law_ms.add((t_law - t0) * 1e-6)
        self._to_cmd_ms.add((t_cmd - t0) * 1e-6)
        self._compute_ms.add((time.perf_counter_ns() - t0) * 1e-6)

    def _trip(self, stamp: int, lim: float) -> None:
        """Latch the safe voltage (following-error trip): the valve first, then one ERROR line
        whatever was logged before (not throttled: it happens once until reset) and a
        /diagnostics status at once (a trip in the run's last second is in the bag too)."""
        self._tripped = (f"following error {self._ctrl.y_err * 1e3:.1f} mm beyond "
                         f"controller.max_following_error_m = {lim:g} m (latched: deactivate "
                         "and activate the controller to reset)")
        self._trip_stamp_ns = stamp
        self._faulted = True           # the trip's own line below, not the throttled fault line
        self._enter_fault((_LEVEL_ERROR, self._tripped), stamp)
        self._publish_safe(stamp)
        self._log.latched(f"safe voltage {self._safe_u:g} V: {self._tripped}")
        self._publish_diagnostics()

    def _enter_fault(self, fault, stamp: int) -> None:
        """Count a safe-voltage command (``stamp``: the one it is published with); on the
        transition into the fault, log it (throttled) and keep its stamp and reason for the
        diagnostics (the first :data:`FAULT_ENTRIES` of the window, in preallocated slots)."""
        level, text = fault
        self._n_safe += 1
        self._win_safe += 1
        if level > self._win_level:
            self._win_level = level
        self._last_fault = text
        self._last_fault_ns = time.monotonic_ns()
        if not self._faulted:
            self._faulted = True
            n = self._win_entries
            if n < FAULT_ENTRIES:
                self._win_entry_stamp[n] = stamp
                self._win_entry_text[n] = text
            self._win_entries = n + 1
            # throttled per key (a fault may flap at the control rate); an invalid input (ERROR)
            # has its own key, so a stale-sample warning just before it cannot hide it
            if level == _LEVEL_ERROR:
                self._log.error("input", f"safe voltage {self._safe_u:g} V: {text}")
            else:
                self._log.warn("fault", f"safe voltage {self._safe_u:g} V: {text}")

    def _publish_safe(self, stamp: int) -> None:
        if not self._pubs:
            return
        sec, nsec = divmod(max(stamp, 0), 1_000_000_000)
        self._pub_cmd.publish(self._pack_cmd(sec, nsec, self._safe_u))
        self._u_out = self._safe_u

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
        if self._js_stamp > self._s_stamp or self._s_arrival_ns <= self._last_seen_arrival_ns:
            # a sample whose pressures came after its joint_states, or no new sample since the
            # last tick (keeps the polled inputs' fault state current); otherwise the joint_states
            # callback has just drained the queues
            self._drain()
        if self._new_sample:
            self._new_sample = False
            self._compute()
            return
        if self._s_arrival_ns <= self._last_seen_arrival_ns:
            self._ticks_without_sample += 1
            fault = None
            bad = self._bad
            for topic in ("joint_states", "chamber1/pressure", "chamber2/pressure"):
                if bad[topic]:
                    fault = (_LEVEL_ERROR, f"{topic}: {bad[topic]}")
                    break
            if fault is None and t - self._s_arrival_ns > self._sensor_timeout_ns:
                if self._s_stamp < 0:
                    fault = (_LEVEL_WARN,
                             "no complete sensor sample yet (joint_states + both pressures)")
                else:
                    fault = (_LEVEL_WARN, "no new sensor sample for "
                             f"{(t - self._s_arrival_ns) * 1e-6:.1f} ms "
                             "(> controller.sensor_timeout_s)")
            if fault is not None:
                now = self._now_ns()
                self._enter_fault(fault, now)
                self._publish_safe(now)
        self._last_seen_arrival_ns = self._s_arrival_ns

    # ------------------------------------------------------------------ diagnostics
    def _reset_stats(self) -> None:
        self._period = RingStats()
        self._compute_ms = RingStats()    # whole computation: law + command + state publish
        self._to_cmd_ms = RingStats()     # until the command is published
        self._law_ms = RingStats()        # input checks, law, compensator (no publish)
        self._latency_ms = RingStats()
        self._sample_period = RingStats()
        self._ticks = 0
        self._missed_ticks = 0
        self._ticks_without_sample = 0
        self._last_seen_arrival_ns = 0
        self._last_sample_ns = time.monotonic_ns()
        self._last_tick_ns = time.monotonic_ns()
        self._n_samples = 0
        self._n_computed = 0
        self._n_safe = 0
        self._win_safe = 0
        self._win_level = 0
        self._win_entries = 0             # transitions into a fault in this window
        self._win_entry_stamp = [0] * FAULT_ENTRIES
        self._win_entry_text = [""] * FAULT_ENTRIES
        self._last_fault = ""
        self._last_fault_ns = 0

    def _publish_diagnostics(self) -> None:
        per = self._period.summary()
        comp = self._compute_ms.summary()
        to_cmd = self._to_cmd_ms.summary()
        law = self._law_ms.summary()
        lat = self._latency_ms.summary()
        smp = self._sample_period.summary()
        if not self._active:
            level = 0
            msg = f"{self._state_label}: not computing (valve left to the simulator watchdog)"
        elif self._tripped:        # ERROR until reset, whether samples still come or not
            level = _LEVEL_ERROR
            msg = f"tripped: {self._tripped}"
        elif self._win_safe:
            level = self._win_level
            current = "now" if self._faulted else "recovered"
            msg = f"safe voltage on {self._win_safe} sample(s) ({current}): {self._last_fault}"
        else:
            level, msg = 0, "running"
        items = [
            ("state", self._state_label),
            ("controller", self._kind),
            ("compute_on", self._compute_on),
            ("acceleration_source_used", self._eff.controller.acceleration_source),
            ("acceleration_source_note", self._accel_note or "-"),
            ("control_rate_hz", 1.0 / self._period_s),
            ("ticks", self._ticks),
            ("missed_ticks", self._missed_ticks),
            ("ticks_without_new_sample", self._ticks_without_sample),
            ("samples", self._n_samples),
            ("commands_computed", self._n_computed),
            ("delay_compensation", self._comp is not None),
            ("safe_voltage_count", self._n_safe),
            ("safe_voltage_window", self._win_safe),
            ("faulted", self._faulted),
            ("following_error_trip", self._tripped or "-"),
            ("following_error_trip_stamp_ns", self._trip_stamp_ns if self._tripped else "-"),
            ("last_fault", self._last_fault or "-"),
            ("fault_entries_window", self._win_entries),
            ("last_fault_age_s", (time.monotonic_ns() - self._last_fault_ns) * 1e-9
             if self._last_fault else float("nan")),
            ("invalid_input_messages", self._n_bad),
            ("compute_fraction_of_period_p50", comp["p50"] / self._period_ms),
            ("compute_fraction_of_period_p99", comp["p99"] / self._period_ms),
            ("compute_to_command_fraction_of_period_p99", to_cmd["p99"] / self._period_ms),
            ("compute_law_fraction_of_period_p50", law["p50"] / self._period_ms),
            ("compute_law_fraction_of_period_p99", law["p99"] / self._period_ms),
            ("valve_command_v", self._u_out if self._pubs else float("nan")),
        ]
        if self._ctrl is not None:
            items.append(("y_err_m", self._ctrl.y_err))
            items.append(("saturated", bool(self._ctrl.saturated)))
        items += stats_items("timer_period", per)
        items += stats_items("compute", comp)
        items += stats_items("latency_stamp_to_command", lat)
        items += stats_items("sample_period", smp)
        for i in range(min(self._win_entries, FAULT_ENTRIES)):
            items.append((f"fault_{i}_stamp_ns", self._win_entry_stamp[i]))
            items.append((f"fault_{i}", self._win_entry_text[i]))
        self._win_safe = 0
        self._win_level = 0
        self._win_entries = 0
        self._diag.publish(level, msg, items)


def make_node():
    return CascadeControllerNode()


def main(args=None) -> int:
    return run_node(make_node, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
