"""plant_simulator: the servo-pneumatic axis in real time, as a ROS node.

A sample clock at ``simulator.publish_rate_hz`` (its own thread on absolute steady-clock
deadlines, :class:`~.common.SteadyLoop`, as a hardware sampler; an rclpy timer in the one-process
``axis_container``) advances
:class:`~pneumatic_cascade.plant.PneumaticAxis` by the elapsed steady time in whole steps of
``1/publish_rate_hz`` on the timer's grid (the first tick aligns the plant's time to the timer's
schedule, so a tick that runs late within a period still advances one step; a late tick catches up
the whole elapsed time, up to :data:`MAX_CATCHUP_S`; only time beyond that, e.g. a process stopped
in a debugger, is dropped and counted as ``sim_time_lost_s``: a real axis keeps moving under the
held valve command while its driver stalls, and a simulator that dropped the time let the
reference run ahead of the axis, 24 mm after a 23 ms stall of this process in one run here), and
publishes one sensor sample: ``joint_states`` (position y, velocity, effort = A·(p1 - p2)),
``chamber1/pressure``, ``chamber2/pressure`` (absolute Pa, ``variance`` = the configured pressure
noise squared), all three with the same ``header.stamp``, pressures first. The stamp is the
sample's time (the grid time the state belongs to, on the node clock), as a sampling driver stamps
the acquisition, not the publishing time: the publishing time runs 0.1-0.5 ms behind it with the
tick's jitter, and stamping with it put that jitter into the reference time at which the controller
evaluates y_d (0.9 m/s x 0.3 ms = 0.27 mm of apparent error in the paper scenario).
The messages are packed to CDR by fixed-shape packers and published as bytes (no rclpy message
conversion). Optional sensor imperfections (``simulator.*``): white noise, quantisation and a
transport delay of whole steps (ring buffer; the stamp stays that of the newest sample, so the
delay is one the controller does not know about).

Valve: a causal zero-order hold. ``valve_command`` (position[0] = U [V]) is a polled subscription
taken at every tick with each message's middleware receive time; a command acts on the plant from
the moment it was received (the step is split there), so the loop delay the controller sees is the
real one, as on a valve (a command received after the integrated interval waits for the next one).
A command that is NaN/inf, missing or outside ``[valve.voltage_min_v, valve.voltage_max_v]`` is
rejected: the valve goes to ``valve.null_voltage_v`` from that moment, the rejection is counted and
shown in ``/diagnostics`` (never clipped silently). Watchdog (checked every tick, steady clock; a
command counts from the tick it is taken at): no valid command for ``simulator.command_timeout_s``
-> valve at null from that tick, WARN in diagnostics, one log line per transition.
Diagnostics ``command_delay_*``: sample stamp -> command received [ms], the loop delay.

Command source: only the node ``simulator.commander_node`` may command the valve
(:mod:`pneumatic_cascade.commander`: the decision, its states and why a foreign writer latches).
The graph check runs in the executor, never per tick: when the reader's matched-writer count
changes or the gate wants one (polled at 10 Hz), at the 1 Hz diagnostics and on a change of the
parameter; the tick reads only the gate's flag and each message's publication sequence number. A refused message or a
closed gate puts the valve at null from that moment; a foreign writer is ERROR in diagnostics
(``foreign_writers``: fully qualified node names). Setting the parameter hands over / resets.

Parameters: the schema sections ``cylinder gas valve friction plant simulator``, all settable at
run time, applied between two ticks (under the sample clock's lock): ``plant.mass_kg`` /
``plant.external_force_n`` act directly, other plant-model keys rebuild the model with the
current state carried over, ``simulator.*`` take effect at once.
Diagnostics (~1 Hz): tick period and step compute-time statistics, watchdog state,
``valve_applied_v`` (the voltage in force now: the newest command or null taken, also while the
plant has not yet integrated past its time), rejected commands, mass, state.
"""
from __future__ import annotations

import random
import struct
import sys
import threading
import time
from collections import deque

from rclpy.node import Node
from sensor_msgs.msg import FluidPressure, JointState

from ..bag.cdr import fluid_pressure_packer, joint_state_packer
from ..commander import FAULT, IDENTIFYING, CommandGate, resolve_node_name
from ..config import AxisConfig, ConfigError
from ..plant import PneumaticAxis, hold_interval
from ..topics import (CHAMBER1_PRESSURE, CHAMBER2_PRESSURE, JOINT_STATES, VALVE_COMMAND, AXIS_JOINT,
                      qos_profile)
from .common import (Diagnostics, LogThrottle, PolledSubscription, RingStats, SchemaParams,
                     SteadyLoop, fmt, make_now_ns, read_joint_state, run_node, stats_items,
                     steady_clock)

NODE_NAME = "plant_simulator"
SECTIONS = ("cylinder", "gas", "valve", "friction", "plant", "simulator")
#: Most simulated time one tick may catch up with the steady clock [s] (about 2 ms of compute).
MAX_CATCHUP_S = 0.1
#: Keys that act on the running model without rebuilding it.
_LIVE_PLANT_KEYS = frozenset({"plant.mass_kg", "plant.external_force_n"})
_MODEL_SECTIONS = ("cylinder", "gas", "valve", "friction", "plant")
#: Period of the graph re-check while the command gate asks for one [s] (executor, not the tick).
RECHECK_PERIOD_S = 0.1
_COMMANDER_KEY = "simulator.commander_node"


class PlantSimulatorNode(Node):
    """The simulator node. ``loop_thread`` (default): the sample clock is its own thread on
    absolute steady-clock deadlines (:class:`~.common.SteadyLoop`), as a hardware sampler; False:
    an rclpy timer of the executor (the one-process ``axis_container``, where a second Python
    thread contends for the GIL with the other nodes' callbacks and measured worse)."""

    def __init__(self, loop_thread: bool = True):
        super().__init__(NODE_NAME)
        self._loop_thread = loop_thread
        self._lock = threading.Lock()
        self.params = SchemaParams(self, SECTIONS, validate=self._validate, apply=self._apply)
        cfg = self.params.cfg
        self.plant = PneumaticAxis(cfg)
        self._steady = steady_clock()
        self._now_ns = make_now_ns(self)
        self._log = LogThrottle(self.get_logger())
        # fixed-shape CDR packers: the sensor messages are published as bytes (publish_raw)
        self._pack_js = joint_state_packer([AXIS_JOINT], 1, 1, 1)
        self._pack_fp = fluid_pressure_packer()
        self._pub_js = self.create_publisher(JointState, JOINT_STATES.name,
                                             qos_profile(JOINT_STATES))
        self._pub_p1 = self.create_publisher(FluidPressure, CHAMBER1_PRESSURE.name,
                                             qos_profile(CHAMBER1_PRESSURE))
        self._pub_p2 = self.create_publisher(FluidPressure, CHAMBER2_PRESSURE.name,
                                             qos_profile(CHAMBER2_PRESSURE))
        # polled, not a callback: the command is used only at the next integration step (ZOH
        # from that tick), so taking it at the tick changes nothing (CDR reader of .common)
        self._cmd_sub = PolledSubscription(self, JointState, VALVE_COMMAND.name,
                                           qos_profile(VALVE_COMMAND))
        # who may command (pneumatic_cascade.commander); the tick reads only self._gate.open
        self._gate = CommandGate(resolve_node_name(cfg.simulator.commander_node,
                                                   self.get_namespace()))
        self._cmd_topic = self._cmd_sub.handle.get_topic_name()
        self._refusing = False            # the valve is at null for a closed gate
        self._matched = 0                 # the reader's matched writers at the last check
        self._diag = Diagnostics(self)
        # valve command state
        self._u_null = cfg.valve.null_voltage_v
        self._u = self._u_null            # voltage applied to the plant (ZOH)
        self._u_cmd_last = float("nan")   # last valid command received
        self._cmd_ns = 0                  # steady time of the last valid command
        self._have_cmd = False
        self._watchdog_tripped = True     # no command yet = valve held at null
        self._watchdog_trips = 0
        self._trip_after_ms = float("nan")  # last valid command -> watchdog trip [ms]
        self._n_cmd = 0
        self._n_rejected = 0
        self._win_rejected = 0
        self._last_rejected = ""
        # loop statistics
        self._period = RingStats()
        self._compute = RingStats()
        self._ticks = 0
        self._steps = 0
        self._idle_ticks = 0
        self._catchup_steps = 0
        # loop delay seen by the plant: the command in force at the end of the step [t_k, t_k+1]
        # was computed from sample k (0 steps late), k-1 (1 step late), ... (its stamp)
        self._u_stamp = -1
        self._off = self._now_ns() - time.monotonic_ns()
        self._pend = deque(maxlen=64)     # (steady receive time [ns], U [V], sample stamp)
        self._cmd_delay = RingStats()     # sample stamp -> command received [ms]
        self._pub_stamps = [-2, -3, -4]   # stamps of the last three published samples
        self._cmd_late = [0, 0, 0, 0]     # 0, 1, 2, >= 3 (or no command yet / other) samples late
        self._lost_ns = 0
        self._last_tick_ns = 0
        self._diag_t0_ns = time.monotonic_ns()
        self._diag_steps0 = 0
        self._timer = None
        self._load_simulator_settings(cfg)
        self._start_timer(cfg)
        self.create_timer(1.0, self._publish_diagnostics, clock=self._steady)
        self.create_timer(RECHECK_PERIOD_S, self._recheck_writers, clock=self._steady)
        self.get_logger().info(
            f"plant simulator at {cfg.simulator.publish_rate_hz:g} Hz, "
            f"mass {cfg.plant.mass_kg:g} kg, "
            f"y0 = {cfg.plant.initial_position_m:g} m; valve held at null until a command arrives")

    # ------------------------------------------------------------------ configuration
    def _load_simulator_settings(self, cfg: AxisConfig) -> None:
        s, v = cfg.simulator, cfg.valve
        self._u_min, self._u_max = v.voltage_min_v, v.voltage_max_v
        if self._u == self._u_null or not (self._u_min <= self._u <= self._u_max):
            self._u = v.null_voltage_v
        self._u_null = v.null_voltage_v
        self._timeout_ns = int(s.command_timeout_s * 1e9)
        self._area = cfg.cylinder.area_m2
        self._sig_y, self._sig_v, self._sig_p = (s.position_noise_m, s.velocity_noise_m_s,
                                                 s.pressure_noise_pa)
        self._var_p = self._sig_p * self._sig_p   # FluidPressure.variance [Pa^2]
        self._noisy = self._sig_y > 0.0 or self._sig_v > 0.0 or self._sig_p > 0.0
        self._q_y, self._q_p = s.position_quantum_m, s.pressure_quantum_pa
        if s.noise_seed != getattr(self, "_seed", None):
            self._seed = s.noise_seed
            self._rng = random.Random(s.noise_seed)
            self._gauss = self._rng.gauss
        delay = int(round(s.sensor_delay_s * s.publish_rate_hz))
        if delay != getattr(self, "_delay", None):
            self._delay = delay
            p = self.plant
            self._ring = [[p.y, p.v, p.p1, p.p2] for _ in range(delay + 1)]
            self._ring_i = 0

    def _start_timer(self, cfg: AxisConfig) -> None:
        if self._timer is not None:
            if isinstance(self._timer, SteadyLoop):
                self._timer.cancel()      # under the lock: it never calls _tick again, and ends
            else:
                self.destroy_timer(self._timer)
        rate = cfg.simulator.publish_rate_hz
        self._dt = 1.0 / rate
        self._dt_ns = int(round(1e9 / rate))
        self._max_steps = max(1, int(MAX_CATCHUP_S * rate))
        now = time.monotonic_ns()
        self._plant_ns = -1         # steady time the plant state corresponds to (set at 1st tick)
        self._last_tick_ns = now
        if self._loop_thread:
            self._timer = SteadyLoop(self._dt, self._tick, self._lock, name="plant_loop")
        else:
            self._timer = self.create_timer(self._dt, self._tick, clock=self._steady)

    def _validate(self, new: AxisConfig, keys):
        """A handover (``simulator.commander_node`` set) is refused while another node writes."""
        if _COMMANDER_KEY not in keys:
            return None
        name = new.simulator.commander_node
        fq = resolve_node_name(name, self.get_namespace())
        why = self._gate.refusal(fq, *self._command_writers())
        if why:
            raise ConfigError(f"config key '{_COMMANDER_KEY}' = {name!r}: {why}")
        return fq

    def _apply(self, old: AxisConfig, new: AxisConfig, keys, commander) -> None:
        with self._lock:
            if commander is not None:
                self._gate.hand_over(commander)
            self._apply_locked(keys, new)
        if commander is not None:
            self._check_writers()

    def _apply_locked(self, keys, new: AxisConfig) -> None:
        model_keys = {k for k in keys if k.split(".", 1)[0] in _MODEL_SECTIONS}
        if model_keys - _LIVE_PLANT_KEYS:
            self._rebuild_plant(new)
        else:
            if "plant.mass_kg" in keys:
                self.plant.set_mass(new.plant.mass_kg)
            if "plant.external_force_n" in keys:
                self.plant.set_external_force(new.plant.external_force_n)
        self._load_simulator_settings(new)
        if "simulator.publish_rate_hz" in keys:
            self._start_timer(new)
        self.get_logger().info("parameters applied: " + ", ".join(
            f"{k} = {fmt(self.params.value(k))}" for k in sorted(keys)))

    def _rebuild_plant(self, cfg: AxisConfig) -> None:
        """A new model of ``cfg`` continuing from the current state (no jump in y, v, p)."""
        old = self.plant
        new = PneumaticAxis(cfg)
        new.reset(y=old.y, v=old.v, p1=old.p1, p2=old.p2, z=old.z)
        new.t = old.t
        self.plant = new

    # ------------------------------------------------------------------ command source
    def _command_writers(self):
        """(graph ``(node_name, node_namespace)`` of each valve_command writer, matched count)."""
        matched = self._matched = self._cmd_sub.handle.get_publisher_count()
        infos = self.get_publishers_info_by_topic(self._cmd_topic)
        return [(i.node_name, i.node_namespace) for i in infos], matched

    def _check_writers(self) -> None:
        """The gate's graph check (executor thread, never per tick)."""
        gate = self._gate
        breaks = gate.breaks              # before the graph: a break meanwhile keeps it shut
        writers, matched = self._command_writers()
        with self._lock:
            event = gate.assess(writers, matched, time.monotonic(), breaks)
        if event is not None:
            if event[0] == FAULT:
                self.get_logger().error(event[1])
            else:
                self.get_logger().info(event[1])

    def _recheck_writers(self) -> None:
        # polled, not a matched-event waitable: on the EventsExecutor that stalled the whole
        # executor now and then (docs/decisions/composed-default.md)
        if self._gate.recheck or self._cmd_sub.handle.get_publisher_count() != self._matched:
            self._check_writers()

    # ------------------------------------------------------------------ valve command
    def _on_command(self, data: bytes, received_ns: int, at_ns: int, now_ns: int, seq) -> None:
        """One ``valve_command`` message, received at steady time ``at_ns`` and taken at the tick
        of steady time ``now_ns``; ``received_ns`` is its receive time on the node clock, ``seq``
        its publication sequence number. It acts on the plant from ``at_ns`` (queued in
        ``self._pend``); a message the gate refuses puts the valve at null from then."""
        if not self._gate.admit(seq):
            if not self._refusing:
                self._refusing = True
                self._pend.append((at_ns, self._u_null, -1))
            return
        self._refusing = False
        try:
            stamp, npos, u, _nv, _v = read_joint_state(data)
        except struct.error:
            self._reject("malformed message", at_ns)
            return
        if npos < 1:
            self._reject("no position[0]", at_ns)
            return
        if self._u_min <= u <= self._u_max:        # False for nan
            self._pend.append((at_ns, u, stamp))
            self._u_cmd_last = u
            self._cmd_ns = now_ns
            self._n_cmd += 1
            self._have_cmd = True
            self._cmd_delay.add((received_ns - stamp) * 1e-6)
            if self._watchdog_tripped:
                self._watchdog_tripped = False
                self._log.info("follow",
                               f"valve command received ({u:.3f} V): valve follows the commands")
            return
        self._reject(f"{u!r} V outside [{self._u_min:g}, {self._u_max:g}] V" if u == u and
                     abs(u) != float("inf") else f"{u!r}", at_ns)

    def _reject(self, why: str, at_ns: int) -> None:
        self._pend.append((at_ns, self._u_null, -1))
        self._n_rejected += 1
        self._win_rejected += 1
        self._last_rejected = why
        self._log.warn("reject",
                       f"valve command rejected ({why}): valve at null {self._u_null:g} V")

    # ------------------------------------------------------------------ real-time loop
    def _grid_start(self, now: int) -> int:
        """Steady time [ns] one step before this tick's *scheduled* time: the plant's sample times
        then lie on the timer's grid (a real sampler's clock), and a tick that runs late but
        within a period still advances exactly one step (the timer skips, never queues, missed
        periods)."""
        dt_ns = self._dt_ns
        try:
            left = self._timer.time_until_next_call()
        except Exception:  # noqa: BLE001 - a timer without the call (other rclpy)
            left = None
        if left is None or not 0 <= left <= dt_ns:
            return now - dt_ns
        return now + left - 2 * dt_ns

    def _tick(self) -> None:
        t1 = self._now_ns()
        now = time.monotonic_ns()
        t2 = self._now_ns()
        if t2 - t1 < 20_000:              # not pre-empted between the reads
            self._off = ((t1 + t2) >> 1) - now
        off = self._off                   # node clock - steady clock [ns]
        self._period.add((now - self._last_tick_ns) * 1e-6)
        self._last_tick_ns = now
        self._ticks += 1
        take = self._cmd_sub.take_sequenced
        got = take()
        while got is not None:            # oldest first: each acts from its receive time
            rx = got[1]
            at = rx - off
            self._on_command(got[0], rx, at if at < now else now, now, got[2])
            got = take()
        if not self._refusing and not self._gate.open:   # closed off the tick: null from now
            self._refusing = True
            self._pend.append((now, self._u_null, -1))
        if not self._watchdog_tripped and now - self._cmd_ns > self._timeout_ns:
            self._watchdog_tripped = True
            self._watchdog_trips += 1
            self._pend.clear()
            self._pend.append((now, self._u_null, -1))
            self._trip_after_ms = (now - self._cmd_ns) * 1e-6
            self._log.warn("watchdog", f"no valid valve command for {self._trip_after_ms:.1f} ms "
                      f"(> simulator.command_timeout_s): valve at null {self._u_null:g} V")
        dt_ns = self._dt_ns
        if self._plant_ns < 0:
            self._plant_ns = self._grid_start(now)
        n = (now - self._plant_ns) // dt_ns   # whole steps: a sample is never ahead of now
        if n <= 0:
            self._idle_ticks += 1
            return
        if n > self._max_steps:
            lost = (n - self._max_steps) * dt_ns
            self._lost_ns += lost
            self._plant_ns += lost
            n = self._max_steps
        elif n > 1:
            self._catchup_steps += n - 1
        plant = self.plant
        step, u, dt = plant.step, self._u, self._dt
        st = self._u_stamp
        pend = self._pend
        ring = self._ring
        size = len(ring)
        i = self._ring_i
        a = self._plant_ns
        for _ in range(n):
            b = a + dt_ns
            if pend and pend[0][0] < b:
                # causal ZOH: a command acts from the moment it was received
                u, st = hold_interval(step, u, st, a, b, pend)
            else:
                step(u, dt)
            a = b
            i += 1
            if i == size:
                i = 0
            r = ring[i]
            r[0] = plant.y
            r[1] = plant.v
            r[2] = plant.p1
            r[3] = plant.p2
        self._u, self._u_stamp = u, st
        ps = self._pub_stamps
        self._cmd_late[0 if st == ps[0] else 1 if st == ps[1] else 2 if st == ps[2] else 3] += 1
        self._ring_i = i
        self._plant_ns = a
        self._steps += n
        # the delayed sample: self._delay steps behind the newest (ring of delay + 1)
        j = i + 1
        y, v, p1, p2 = ring[j if j < size else 0]
        if self._noisy:
            g = self._gauss
            if self._sig_y > 0.0:
                y += g(0.0, self._sig_y)
            if self._sig_v > 0.0:
                v += g(0.0, self._sig_v)
            if self._sig_p > 0.0:
                p1 += g(0.0, self._sig_p)
                p2 += g(0.0, self._sig_p)
        q = self._q_y
        if q > 0.0:
            y = round(y / q) * q
        q = self._q_p
        if q > 0.0:
            p1 = round(p1 / q) * q
            p2 = round(p2 / q) * q
        t_ns = a + off                      # the sample's time on the node clock
        ps[2] = ps[1]
        ps[1] = ps[0]
        ps[0] = t_ns
        sec, nsec = divmod(t_ns, 1_000_000_000)
        # pressures first, motion last: a controller that completes the sample on joint_states
        # finds the pressures of the same stamp already there
        pack_fp, var = self._pack_fp, self._var_p
        self._pub_p1.publish(pack_fp(sec, nsec, p1, var))
        self._pub_p2.publish(pack_fp(sec, nsec, p2, var))
        self._pub_js.publish(self._pack_js(sec, nsec, y, v, self._area * (p1 - p2)))
        self._compute.add((time.monotonic_ns() - now) * 1e-6)

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self) -> None:
        self._check_writers()
        # the snapshot under the loop lock, the message built and published outside it
        with self._lock:
            snapshot = self._diagnostics_snapshot()
        self._diag.publish(*snapshot)

    def _diagnostics_snapshot(self):
        now = time.monotonic_ns()
        wall = (now - self._diag_t0_ns) * 1e-9
        steps = self._steps - self._diag_steps0
        self._diag_t0_ns, self._diag_steps0 = now, self._steps
        rtf = steps * self._dt / wall if wall > 0 else float("nan")
        per = self._period.summary()
        comp = self._compute.summary()
        p = self.plant
        if not self._have_cmd:
            wd = "waiting"
            level, msg = Diagnostics.WARN, "no valve command yet: valve at null"
        elif self._watchdog_tripped:
            wd = "tripped"
            level, msg = Diagnostics.WARN, "command watchdog tripped: valve at null"
        else:
            wd = "ok"
            level, msg = Diagnostics.OK, "running"
        if self._win_rejected:
            level = max(level, Diagnostics.WARN)
            msg = (f"{self._win_rejected} valve command(s) rejected ({self._last_rejected}): "
                   "valve at null; " + msg)
        g = self._gate
        if g.state == FAULT:
            level, msg = Diagnostics.ERROR, g.message() + "; " + msg
        elif g.state == IDENTIFYING:
            level, msg = max(level, Diagnostics.WARN), g.message() + "; " + msg
        items = [
            ("watchdog", wd),
            ("watchdog_trips", self._watchdog_trips),
            ("watchdog_trip_after_ms", self._trip_after_ms),
            # in force now: a queued command (or the watchdog's null) acts from its time, before
            # the plant integrates the step that contains it
            ("valve_applied_v", self._pend[-1][1] if self._pend else self._u),
            ("valve_command_last_v", self._u_cmd_last),
            ("commands_valid", self._n_cmd),
            ("commands_rejected", self._n_rejected),
            ("commands_rejected_window", self._win_rejected),
            ("last_rejected", self._last_rejected or "-"),
            ("commander", g.commander),
            ("command_source", g.state),
            ("valve_command_writers", ", ".join(g.writers) or "-"),
            ("foreign_writers", ", ".join(g.foreign) or "-"),
            ("commands_refused", g.refused),
            ("command_sequence_breaks", g.breaks),
            ("mass_kg", p.mass),
            ("external_force_n", p.external_force),
            ("y_m", p.y), ("v_m_s", p.v), ("p1_pa", p.p1), ("p2_pa", p.p2),
            ("sim_time_s", p.t),
            ("publish_rate_hz", 1.0 / self._dt),
            ("real_time_factor", rtf),
            ("ticks", self._ticks), ("steps", self._steps),
            ("idle_ticks", self._idle_ticks), ("catchup_steps", self._catchup_steps),
            ("sim_time_lost_s", self._lost_ns * 1e-9),
            ("sensor_delay_steps", self._delay),
            ("command_for_last_sample", self._cmd_late[0]),
            ("command_1_sample_late", self._cmd_late[1]),
            ("command_2_samples_late", self._cmd_late[2]),
            ("command_older_or_none", self._cmd_late[3]),
        ]
        items += stats_items("tick_period", per)
        items += stats_items("tick_compute", comp)
        items += stats_items("command_delay", self._cmd_delay.summary())
        self._win_rejected = 0
        return level, msg, items

    def destroy_node(self):
        """Stops the sample clock thread (and waits for it) before the node's entities go."""
        if isinstance(self._timer, SteadyLoop):
            self._timer.join()
        return super().destroy_node()


def make_node():
    return PlantSimulatorNode()


def main(args=None) -> int:
    return run_node(make_node, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
