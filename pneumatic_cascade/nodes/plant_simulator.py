"""plant_simulator: the servo-pneumatic axis in real time, as a ROS node.

ROS glue around :class:`~pneumatic_cascade.core.sampling.CommandIntake` (valve commands, commander
gate,
watchdog) and :class:`~pneumatic_cascade.core.sampling.PlantSampler` (the plant on the sample grid
under
a causal zero-order hold, the sensor model): parameters, endpoints, the sample clock, logging and
``/diagnostics``.

The sample clock runs at ``simulator.publish_rate_hz``: its own thread on absolute steady-clock
deadlines (:class:`~.common.SteadyLoop`, as a hardware sampler;
docs/decisions/sample-clock-thread.md), or an rclpy timer in the one-process ``axis_container``.
Per tick it takes every queued ``valve_command`` with its middleware receive time, advances the
plant to now and publishes one sample: ``chamber1/pressure``, ``chamber2/pressure`` (absolute Pa,
``variance`` = noise²) and ``joint_states`` (y, ẏ, effort = A·(p1 - p2)), pressures first, all
with the sample's grid time as ``header.stamp`` (the acquisition time, not the publishing time).

Command source: only ``simulator.commander_node`` may command the valve
(:mod:`pneumatic_cascade.core.commander`); the graph check runs in the executor (matched-writer
count
polled at 10 Hz, the 1 Hz diagnostics, a parameter change), never per tick.
Parameters: sections ``cylinder gas valve friction plant simulator``, all live, applied between
two ticks under the sample clock's lock (``plant.mass_kg`` / ``plant.external_force_n`` act
directly, other model keys rebuild the model from the current state).
"""

from __future__ import annotations

import struct
import sys
import threading
import time

from rclpy.node import Node
from sensor_msgs.msg import FluidPressure, JointState

from ..bag.cdr import fluid_pressure_packer, joint_state_packer, read_joint_state
from ..core.commander import FAULT, IDENTIFYING, CommandGate, resolve_node_name
from ..core.config import AxisConfig, ConfigError
from ..core.sampling import FOLLOWS, NOTHING, REJECTED, WATCHDOG, CommandIntake, PlantSampler
from ..core.topics import (
    AXIS_JOINT,
    CHAMBER1_PRESSURE,
    CHAMBER2_PRESSURE,
    JOINT_STATES,
    VALVE_COMMAND,
    qos_profile,
)
from ..runtime.clock import make_now_ns, steady_clock
from ..runtime.diagnostics import Diagnostics, LogThrottle, fmt, stats_items
from ..runtime.params import SchemaParams
from ..runtime.process import run_node
from ..runtime.stats import RingStats
from ..runtime.steady_loop import SteadyLoop
from ..runtime.subscriptions import PolledSubscription

NODE_NAME = "plant_simulator"
SECTIONS = ("cylinder", "gas", "valve", "friction", "plant", "simulator")
#: Keys that act on the running model without rebuilding it.
_LIVE_PLANT_KEYS = frozenset({"plant.mass_kg", "plant.external_force_n"})
_MODEL_SECTIONS = ("cylinder", "gas", "valve", "friction", "plant")
#: Period of the graph re-check while the command gate asks for one [s] (executor, not the tick).
RECHECK_PERIOD_S = 0.1
_COMMANDER_KEY = "simulator.commander_node"


class PlantSimulatorNode(Node):
    """The simulator node. ``loop_thread`` (default): the sample clock is its own thread
    (:class:`~.common.SteadyLoop`); False: an rclpy timer of the executor (``axis_container``)."""

    def __init__(self, loop_thread: bool = True):
        super().__init__(NODE_NAME)
        self._loop_thread = loop_thread
        self._lock = threading.Lock()
        self.params = SchemaParams(self, SECTIONS, validate=self._validate, apply=self._apply)
        cfg = self.params.cfg
        self._steady = steady_clock()
        self._now_ns = make_now_ns(self)
        self._log = LogThrottle(self.get_logger())
        # fixed-shape CDR packers: the sensor messages are published as bytes
        self._pack_js = joint_state_packer([AXIS_JOINT], 1, 1, 1)
        self._pack_fp = fluid_pressure_packer()
        self._pub_js = self.create_publisher(
            JointState, JOINT_STATES.name, qos_profile(JOINT_STATES)
        )
        self._pub_p1 = self.create_publisher(
            FluidPressure, CHAMBER1_PRESSURE.name, qos_profile(CHAMBER1_PRESSURE)
        )
        self._pub_p2 = self.create_publisher(
            FluidPressure, CHAMBER2_PRESSURE.name, qos_profile(CHAMBER2_PRESSURE)
        )
        # polled at the tick: a command is used only from the next integration step anyway
        self._cmd_sub = PolledSubscription(
            self, JointState, VALVE_COMMAND.name, qos_profile(VALVE_COMMAND)
        )
        self._cmd_topic = self._cmd_sub.handle.get_topic_name()
        self._matched = 0  # the reader's matched writers at the last check
        gate = CommandGate(resolve_node_name(cfg.simulator.commander_node, self.get_namespace()))
        self._intake = CommandIntake(cfg, gate)
        self._sampler = PlantSampler(cfg)
        self._diag = Diagnostics(self)
        self._period = RingStats()
        self._compute = RingStats()
        self._cmd_delay = RingStats()  # sample stamp -> command received [ms]
        self._ticks = 0
        self._off = self._now_ns() - time.monotonic_ns()
        self._last_tick_ns = 0
        self._diag_t0_ns = time.monotonic_ns()
        self._diag_steps0 = 0
        self._timer = None
        self._load_settings(cfg)
        self._start_timer(cfg)
        self.create_timer(1.0, self._publish_diagnostics, clock=self._steady)
        self.create_timer(RECHECK_PERIOD_S, self._recheck_writers, clock=self._steady)
        self.get_logger().info(
            f"plant simulator at {cfg.simulator.publish_rate_hz:g} Hz, "
            f"mass {cfg.plant.mass_kg:g} kg, "
            f"y0 = {cfg.plant.initial_position_m:g} m; valve held at null until a command arrives"
        )

    @property
    def plant(self):
        return self._sampler.plant

    # ------------------------------------------------------------------ configuration
    def _load_settings(self, cfg: AxisConfig) -> None:
        self._intake.load(cfg)
        self._sampler.load(cfg)
        s = cfg.simulator
        self._var_p = s.pressure_noise_pa**2  # FluidPressure.variance [Pa^2]
        self._area = cfg.cylinder.area_m2

    def _start_timer(self, cfg: AxisConfig) -> None:
        if self._timer is not None:
            if isinstance(self._timer, SteadyLoop):
                self._timer.cancel()  # under the lock: it never calls _tick again, and ends
            else:
                self.destroy_timer(self._timer)
        rate = cfg.simulator.publish_rate_hz
        self._sampler.start(rate)
        self._last_tick_ns = time.monotonic_ns()
        if self._loop_thread:
            self._timer = SteadyLoop(1.0 / rate, self._tick, self._lock, name="plant_loop")
        else:
            self._timer = self.create_timer(1.0 / rate, self._tick, clock=self._steady)

    def _validate(self, new: AxisConfig, keys):
        """A handover (``simulator.commander_node`` set) is refused while another node writes."""
        if _COMMANDER_KEY not in keys:
            return None
        name = new.simulator.commander_node
        fq = resolve_node_name(name, self.get_namespace())
        why = self._intake.gate.refusal(fq, *self._command_writers())
        if why:
            raise ConfigError(f"config key '{_COMMANDER_KEY}' = {name!r}: {why}")
        return fq

    def _apply(self, old: AxisConfig, new: AxisConfig, keys, commander) -> None:
        with self._lock:
            if commander is not None:
                self._intake.gate.hand_over(commander)
            self._apply_locked(keys, new)
        if commander is not None:
            self._check_writers()

    def _apply_locked(self, keys, new: AxisConfig) -> None:
        model_keys = {k for k in keys if k.split(".", 1)[0] in _MODEL_SECTIONS}
        if model_keys - _LIVE_PLANT_KEYS:
            self._sampler.rebuild(new)
        else:
            if "plant.mass_kg" in keys:
                self.plant.set_mass(new.plant.mass_kg)
            if "plant.external_force_n" in keys:
                self.plant.set_external_force(new.plant.external_force_n)
        self._load_settings(new)
        if "simulator.publish_rate_hz" in keys:
            self._start_timer(new)
        self.get_logger().info(
            "parameters applied: "
            + ", ".join(f"{k} = {fmt(self.params.value(k))}" for k in sorted(keys))
        )

    # ------------------------------------------------------------------ command source
    def _command_writers(self):
        """(graph ``(node_name, node_namespace)`` of each valve_command writer, matched count)."""
        matched = self._matched = self._cmd_sub.handle.get_publisher_count()
        infos = self.get_publishers_info_by_topic(self._cmd_topic)
        return [(i.node_name, i.node_namespace) for i in infos], matched

    def _check_writers(self) -> None:
        """The gate's graph check (executor thread, never per tick)."""
        gate = self._intake.gate
        breaks = gate.breaks  # before the graph: a break meanwhile keeps it shut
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
        if self._intake.gate.recheck or self._cmd_sub.handle.get_publisher_count() != self._matched:
            self._check_writers()

    # ------------------------------------------------------------------ real-time loop
    def _on_command(self, data: bytes, received_ns: int, at_ns: int, now_ns: int, seq) -> None:
        intake = self._intake
        try:
            stamp, npos, u, _nv, _v = read_joint_state(data)
        except struct.error:
            stamp, npos, u = -1, -1, float("nan")
        r = intake.command(stamp, npos, u, at_ns, now_ns, seq)
        if r == REJECTED:
            self._log.warn(
                "reject",
                f"valve command rejected ({intake.last_rejected}): "
                f"valve at null {intake.u_null:g} V",
            )
        elif r == NOTHING or r == FOLLOWS:  # a valid command
            self._cmd_delay.add((received_ns - stamp) * 1e-6)
            if r == FOLLOWS:
                self._log.info(
                    "follow", f"valve command received ({u:.3f} V): valve follows the commands"
                )

    def _time_left(self):
        try:
            return self._timer.time_until_next_call()
        except Exception:  # noqa: BLE001 - a timer without the call (other rclpy)
            return None

    def _tick(self) -> None:
        t1 = self._now_ns()
        now = time.monotonic_ns()
        t2 = self._now_ns()
        if t2 - t1 < 20_000:  # not pre-empted between the reads
            self._off = ((t1 + t2) >> 1) - now
        off = self._off  # node clock - steady clock [ns]
        self._period.add((now - self._last_tick_ns) * 1e-6)
        self._last_tick_ns = now
        self._ticks += 1
        take = self._cmd_sub.take_sequenced
        got = take()
        while got is not None:  # oldest first: each acts from its receive time
            rx = got[1]
            at = rx - off
            self._on_command(got[0], rx, at if at < now else now, now, got[2])
            got = take()
        intake = self._intake
        if intake.tick(now) == WATCHDOG:
            self._log.warn(
                "watchdog",
                f"no valid valve command for {intake.trip_after_ms:.1f} ms "
                f"(> simulator.command_timeout_s): valve at null {intake.u_null:g} V",
            )
        sampler = self._sampler
        # the timer's schedule is read once, to put the grid on it
        n = sampler.advance(now, intake.pend, self._time_left() if sampler.plant_ns < 0 else None)
        if n == 0:
            return
        t_ns, y, v, p1, p2 = sampler.sample(off)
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
        s, c = self._sampler, self._intake
        wall = (now - self._diag_t0_ns) * 1e-9
        steps = s.steps - self._diag_steps0
        self._diag_t0_ns, self._diag_steps0 = now, s.steps
        rtf = steps * s.dt_s / wall if wall > 0 else float("nan")
        per = self._period.summary()
        comp = self._compute.summary()
        p = s.plant
        if not c.have_cmd:
            wd = "waiting"
            level, msg = Diagnostics.WARN, "no valve command yet: valve at null"
        elif c.tripped:
            wd = "tripped"
            level, msg = Diagnostics.WARN, "command watchdog tripped: valve at null"
        else:
            wd = "ok"
            level, msg = Diagnostics.OK, "running"
        if c.win_rejected:
            level = max(level, Diagnostics.WARN)
            msg = (
                f"{c.win_rejected} valve command(s) rejected ({c.last_rejected}): "
                "valve at null; " + msg
            )
        g = c.gate
        if g.state == FAULT:
            level, msg = Diagnostics.ERROR, g.message() + "; " + msg
        elif g.state == IDENTIFYING:
            level, msg = max(level, Diagnostics.WARN), g.message() + "; " + msg
        items = [
            ("watchdog", wd),
            ("watchdog_trips", c.trips),
            ("watchdog_trip_after_ms", c.trip_after_ms),
            # in force now: a queued command (or the watchdog's null) acts from its time, before
            # the plant integrates the step that contains it
            ("valve_applied_v", c.pend[-1][1] if c.pend else s.u),
            ("valve_command_last_v", c.u_last),
            ("commands_valid", c.n_valid),
            ("commands_rejected", c.n_rejected),
            ("commands_rejected_window", c.win_rejected),
            ("last_rejected", c.last_rejected or "-"),
            ("commander", g.commander),
            ("command_source", g.state),
            ("valve_command_writers", ", ".join(g.writers) or "-"),
            ("foreign_writers", ", ".join(g.foreign) or "-"),
            ("commands_refused", g.refused),
            ("command_sequence_breaks", g.breaks),
            ("mass_kg", p.mass),
            ("external_force_n", p.external_force),
            ("y_m", p.y),
            ("v_m_s", p.v),
            ("p1_pa", p.p1),
            ("p2_pa", p.p2),
            ("sim_time_s", p.t),
            ("publish_rate_hz", 1.0 / s.dt_s),
            ("real_time_factor", rtf),
            ("ticks", self._ticks),
            ("steps", s.steps),
            ("idle_ticks", s.idle_ticks),
            ("catchup_steps", s.catchup_steps),
            ("sim_time_lost_s", s.lost_ns * 1e-9),
            ("sensor_delay_steps", s.delay_steps),
            ("command_for_last_sample", s.cmd_late[0]),
            ("command_1_sample_late", s.cmd_late[1]),
            ("command_2_samples_late", s.cmd_late[2]),
            ("command_older_or_none", s.cmd_late[3]),
        ]
        items += stats_items("tick_period", per)
        items += stats_items("tick_compute", comp)
        items += stats_items("command_delay", self._cmd_delay.summary())
        c.win_rejected = 0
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
