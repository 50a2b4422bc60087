"""plant_simulator: the servo-pneumatic axis in real time, as a ROS node.

ROS glue around :class:`~pneumatic_cascade.core.sampling.CommandIntake` (valve commands,
commander gate, watchdog) and :class:`~pneumatic_cascade.core.sampling.PlantSampler` (the plant
on the sample grid under a causal zero-order hold, the sensor model): parameters, endpoints, the
sample clock, logging and ``/diagnostics``.

The sample clock runs at ``simulator.publish_rate_hz``: its own thread on absolute steady-clock
deadlines (:class:`~..runtime.steady_loop.SteadyLoop`, as a hardware sampler;
docs/decisions/sample-clock-thread.md), or an rclpy timer in the one-process ``axis_container``.
Per tick it takes every queued ``valve_command`` with its middleware receive time, advances the
plant to now and publishes one sample: ``chamber1/pressure``, ``chamber2/pressure`` (absolute Pa,
``variance`` = noise²) and ``joint_states`` (y, ẏ, effort = A·(p1 - p2)), pressures first, all
with the sample's grid time as ``header.stamp`` (the acquisition time, not the publishing time).
ẏ is the sensor model's velocity signal, or with ``estimator.velocity_source`` != ``sensor`` the
:class:`~pneumatic_cascade.core.estimator.VelocityEstimator` on the published y, p1, p2 (as a rig
without a velocity sensor would see it).

The sample clock owns the simulator's state and shares no lock with the executor: parameter
changes and the commander gate's graph result are posted to it and applied at the top of its
next tick, ``/diagnostics`` come from a snapshot it builds when asked, its log lines are written
by the executor (:class:`~pneumatic_cascade.core.handoff.CycleLink`).

Command source: only ``simulator.commander_node`` may command the valve
(:mod:`pneumatic_cascade.core.commander`); the graph check runs in the executor (matched-writer
count polled at 10 Hz, the 1 Hz diagnostics, a parameter change), never per tick.
Parameters: sections ``cylinder gas valve friction plant simulator estimator``, all live, applied
at the top of the next tick (``plant.mass_kg`` / ``plant.external_force_n`` act directly, other
model keys rebuild the model from the current state; a new ``simulator.publish_rate_hz``
restarts the clock).
"""

from __future__ import annotations

import sys
import time

from rclpy.node import Node

from ..core.config import AxisConfig
from ..core.estimator import VelocityEstimator
from ..core.handoff import CycleLink
from ..core.sampling import PlantSampler
from ..runtime.clock import TickClock, make_now_ns, steady_clock
from ..runtime.command_input import CommandInput
from ..runtime.diagnostics import CycleDiagnostics, Diagnostics, LogThrottle, fmt
from ..runtime.params import SchemaParams
from ..runtime.process import run_node
from ..runtime.sensor_output import SensorOutput
from ..runtime.stats import RingStats
from ..runtime.steady_loop import SteadyLoop

NODE_NAME = "plant_simulator"
SECTIONS = ("cylinder", "gas", "valve", "friction", "plant", "simulator", "estimator")
#: Keys that act on the running model without rebuilding it.
_LIVE_PLANT_KEYS = frozenset({"plant.mass_kg", "plant.external_force_n"})
_MODEL_SECTIONS = ("cylinder", "gas", "valve", "friction", "plant")


class PlantSimulatorNode(Node):
    """The simulator node. ``loop_thread`` (default): the sample clock is its own thread
    (:class:`~..runtime.steady_loop.SteadyLoop`); False: an rclpy timer of the executor
    (``axis_container``)."""

    def __init__(self, loop_thread: bool = True):
        super().__init__(NODE_NAME)
        self._loop_thread = loop_thread
        self._link = CycleLink()  # executor -> sample clock: parameters, the gate's graph
        self.params = SchemaParams(self, SECTIONS, validate=self._validate, apply=self._apply)
        cfg = self.params.cfg
        self._steady = steady_clock()
        self._now_ns = make_now_ns(self)
        self._log = LogThrottle(self._link.log)  # lines of the tick, written by the executor
        self._out = SensorOutput(self, cfg.cylinder.area_m2)
        # polled at the tick: a command is used only from the next integration step anyway
        self._input = CommandInput(self, cfg, self._link, self._log, self._steady)
        self._intake = self._input.intake
        self._sampler = PlantSampler(cfg)
        self._tick_clock = TickClock(self._now_ns, RingStats())
        self._compute = RingStats()
        self._diag_t0_ns = time.monotonic_ns()
        self._diag_steps0 = 0
        self._timer = None
        self._est = self._est_key = None  # velocity estimator, its settings
        self._est_fresh = False  # reset it at the next sample
        self._load_settings(cfg)
        self._start_timer(cfg)
        self._diag = CycleDiagnostics(
            self, self._link, self._diagnostics_snapshot, self._input.check, clock=self._steady
        )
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
        self._out.variance_pa2 = s.pressure_noise_pa**2  # FluidPressure.variance [Pa^2]
        self._out.area_m2 = cfg.cylinder.area_m2
        e = cfg.estimator
        key = (e, cfg.cylinder.area_m2)
        if e.velocity_source in ("sensor", "auto"):  # auto: the simulator has a velocity signal
            self._est = self._est_key = None
        elif key != self._est_key:  # rebuilt (and reset) only when its own settings change
            self._est, self._est_key, self._est_fresh = VelocityEstimator(cfg), key, True

    def _stop_timer(self) -> None:
        """End the sample clock (waits for a tick under way); the executor then owns the
        state and applies what was still queued."""
        timer, self._timer = self._timer, None
        if isinstance(timer, SteadyLoop):
            timer.join()
        elif timer is not None:
            self.destroy_timer(timer)
        self._link.running = False
        self._link.drain()

    def _start_timer(self, cfg: AxisConfig) -> None:
        self._stop_timer()
        rate = cfg.simulator.publish_rate_hz
        self._sampler.start(rate)
        self._tick_clock.last_ns = time.monotonic_ns()
        if self._loop_thread:
            self._link.running = True  # the thread owns the state from here on
            self._timer = SteadyLoop(1.0 / rate, self._tick, name="plant_loop")
        else:  # the tick runs on the executor: requests apply at once
            self._timer = self.create_timer(1.0 / rate, self._tick, clock=self._steady)

    def _validate(self, new: AxisConfig, keys):
        """A handover (``simulator.commander_node`` set) is refused while another node writes."""
        return self._input.validate_handover(new, keys)

    def _apply(self, old: AxisConfig, new: AxisConfig, keys, commander) -> None:
        def load():
            if commander is not None:
                self._input.hand_over(commander)
            self._load_model(keys, new)

        if "simulator.publish_rate_hz" in keys:
            self._stop_timer()  # a new grid: the old clock ends first
            load()
            self._start_timer(new)
        else:
            self._link.post(load)  # at the top of the next tick
        if commander is not None:
            self._input.check()
        self.get_logger().info(
            "parameters applied: "
            + ", ".join(f"{k} = {fmt(self.params.value(k))}" for k in sorted(keys))
        )

    def _load_model(self, keys, new: AxisConfig) -> None:
        model_keys = {k for k in keys if k.split(".", 1)[0] in _MODEL_SECTIONS}
        if model_keys - _LIVE_PLANT_KEYS:
            self._sampler.rebuild(new)
        else:
            if "plant.mass_kg" in keys:
                self.plant.set_mass(new.plant.mass_kg)
            if "plant.external_force_n" in keys:
                self.plant.set_external_force(new.plant.external_force_n)
        self._load_settings(new)

    # ------------------------------------------------------------------ real-time loop
    def _time_left(self):
        try:
            return self._timer.time_until_next_call()
        except Exception:  # noqa: BLE001 - a timer without the call (other rclpy)
            return None

    def _tick(self) -> None:
        clock = self._tick_clock
        now = clock.tick()
        self._link.drain()
        off = clock.off  # node clock - steady clock [ns]
        self._input.take(now, off)  # oldest first: each acts from its receive time
        intake = self._intake
        sampler = self._sampler
        # the timer's schedule is read once, to put the grid on it
        n = sampler.advance(now, intake.pend, self._time_left() if sampler.plant_ns < 0 else None)
        if n:
            self._publish_sample(n, off, now)
        self._link.offer(self._diagnostics_snapshot)

    def _publish_sample(self, n: int, off: int, now: int) -> None:
        sampler = self._sampler
        t_ns, y, v, p1, p2 = sampler.sample(off)
        est = self._est
        if est is not None:
            if self._est_fresh:
                est.reset(y)
                self._est_fresh = False
            v = est.update(y, p1, p2, n * sampler.dt_s)
        self._out.publish(t_ns, y, v, p1, p2)
        self._compute.add((time.monotonic_ns() - now) * 1e-6)

    # ------------------------------------------------------------------ diagnostics
    def _diagnostics_snapshot(self):
        now = time.monotonic_ns()
        s, c = self._sampler, self._intake
        wall = (now - self._diag_t0_ns) * 1e-9
        steps = s.steps - self._diag_steps0
        self._diag_t0_ns, self._diag_steps0 = now, s.steps
        rtf = steps * s.dt_s / wall if wall > 0 else float("nan")
        p = s.plant
        level, msg = self._input.status(Diagnostics.OK, "running")
        items = [
            # in force now: a queued command (or the watchdog's null) acts from its time, before
            # the plant integrates the step that contains it
            ("valve_applied_v", c.pend[-1][1] if c.pend else s.u),
            ("mass_kg", p.mass),
            ("external_force_n", p.external_force),
            ("y_m", p.y),
            ("v_m_s", p.v),
            ("p1_pa", p.p1),
            ("p2_pa", p.p2),
            ("sim_time_s", p.t),
            ("publish_rate_hz", 1.0 / s.dt_s),
            ("real_time_factor", rtf),
            ("ticks", self._tick_clock.ticks),
            ("steps", s.steps),
            ("idle_ticks", s.idle_ticks),
            ("catchup_steps", s.catchup_steps),
            ("sim_time_lost_s", s.lost_ns * 1e-9),
            ("sensor_delay_steps", s.delay_steps),
            ("velocity_source", self.params.cfg.estimator.velocity_source),
            ("command_for_last_sample", s.cmd_late[0]),
            ("command_1_sample_late", s.cmd_late[1]),
            ("command_2_samples_late", s.cmd_late[2]),
            ("command_older_or_none", s.cmd_late[3]),
        ]
        items = self._input.items() + items
        clock, inp = self._tick_clock, self._input
        rings = [
            ("tick_period", clock.period),
            ("tick_compute", self._compute),
            ("command_delay", inp.delay),
        ]  # summarised by the executor; the tick goes on in fresh ones
        clock.period, self._compute, inp.delay = RingStats(), RingStats(), RingStats()
        return level, msg, items, rings

    def destroy_node(self):
        """Stops the sample clock thread (and waits for it) before the node's entities go."""
        if isinstance(self._timer, SteadyLoop):
            self._timer.join()
            self._link.running = False
        return super().destroy_node()


def make_node():
    return PlantSimulatorNode()


def main(args=None) -> int:
    return run_node(make_node, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
