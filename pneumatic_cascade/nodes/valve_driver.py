"""valve_driver: the axis' real valve and sensors on an I/O device, as a ROS lifecycle node.

It publishes exactly the contract of ``plant_simulator`` (``joint_states`` with the estimated
velocity, ``chamber1/pressure``, ``chamber2/pressure``, stamped with the acquisition time) and
applies ``valve_command``, so the controller, the recorder, ``analyze`` and ``replay`` do not know
which of the two runs. ROS glue around the ROS-free parts: :class:`~..runtime.command_input.
CommandInput` (the commander gate, range checks, watchdog: the same as the simulator's), the
hardware interface (:func:`~pneumatic_cascade.hardware.interface.make_backend`: ``driver.backend``
sim | modbus_tcp | modbus_rtu), the output safety chain and sensor checks
(:class:`~pneumatic_cascade.hardware.driver.DriverCore`) and the velocity estimator
(:mod:`pneumatic_cascade.core.estimator`).

Lifecycle (ros2/demos ``lifecycle_py``): configure opens the device and writes null; activate
starts the I/O cycle (its own thread on absolute steady deadlines at
``simulator.publish_rate_hz``, one write + read per cycle); deactivate writes null, disables the
output and stops the cycle; cleanup and shutdown close the device. The node configures and
activates itself at start (``autostart``), as a lifecycle manager with autostart would.

While active the cycle owns the driver's state, as in ros2_control's async hardware components:
the executor shares no lock with it and never waits on its I/O. Services and parameters post
requests (:class:`~pneumatic_cascade.core.handoff.CycleLink`) that the cycle applies at its
top, in order; ``/diagnostics`` come from a snapshot the cycle builds when asked; the cycle's log
lines are written by the executor (docs/decisions/hardware-cycle.md).

Services, answered at once on the state the cycle last published with the requests still queued
applied (:func:`~pneumatic_cascade.hardware.driver.decide`): ``~/enable`` (std_srvs/SetBool:
true energises the output, refused while inactive, on a latched fault or without a sensor sample;
false disables it), ``~/estop`` (std_srvs/Trigger: latched, null written at the cycle's next
start), ``~/reset`` (std_srvs/Trigger: clears a latched fault or e-stop; the output stays
disabled until a new enable). A request the cycle then refuses (the state changed meanwhile) is
logged. ``driver.enable_on_start``: the node enables itself at the first sample once active
(emulated I/O). SIGINT/SIGTERM, an error in the cycle and the end of the process write null
before the device is closed.

Parameters: the model sections (the ``sim`` backend), ``simulator`` (rate, command timeout,
commander, the sim backend's sensor model), ``estimator``, ``driver``, ``io_*`` (the register
map). The device, the map and the rate are taken at configure: set while active they are refused
(deactivate and clean up first); the safety limits and the estimator act live.
"""

from __future__ import annotations

import sys
import time
from typing import Tuple

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from std_srvs.srv import SetBool, Trigger

from ..core.commander import DIAG_OUTPUT
from ..core.config import ConfigError
from ..core.estimator import VelocityEstimator
from ..core.handoff import CycleLink
from ..hardware.driver import (
    CONNECT_PATIENCE_S,
    DISABLE,
    ENABLE,
    ESTOP,
    RESET,
    DriverCore,
    OperatorRequests,
)
from ..hardware.interface import make_backend
from ..runtime.clock import TickClock, make_now_ns, steady_clock
from ..runtime.command_input import CommandInput
from ..runtime.diagnostics import CycleDiagnostics, Diagnostics, LogThrottle, fmt
from ..runtime.params import SchemaParams
from ..runtime.process import fail_process, run_node
from ..runtime.sensor_output import SensorOutput
from ..runtime.stats import RingStats
from ..runtime.steady_loop import SteadyLoop

NODE_NAME = "valve_driver"
SECTIONS = (
    "cylinder",
    "gas",
    "valve",
    "friction",
    "plant",
    "simulator",
    "estimator",
    "driver",
    "io_position",
    "io_pressure1",
    "io_pressure2",
    "io_valve",
)
#: Keys taken only at configure (the device, the map, the model of the sim backend, the rate).
_CONFIGURE_SECTIONS = ("cylinder", "gas", "friction", "plant", "io_position", "io_pressure1")
_CONFIGURE_SECTIONS += ("io_pressure2", "io_valve")
_LIVE_DRIVER_KEYS = frozenset(
    "driver." + k
    for k in (
        "clamp_min_v",
        "clamp_max_v",
        "slew_rate_v_per_s",
        "soft_limit_min_m",
        "soft_limit_max_m",
        "frozen_cycles",
        "frozen_position_cycles",
        "open_threshold_v",
        "max_failed_cycles",
        "reconnect_period_s",
        "enable_on_start",
        "diagnostics_period_s",
    )
)
_LIVE_SIMULATOR_KEYS = frozenset({"simulator.command_timeout_s", "simulator.commander_node"})
#: A gap between two samples beyond which the velocity estimator starts afresh [ns].
ESTIMATOR_GAP_NS = 100_000_000


class ValveDriverNode(LifecycleNode):
    def __init__(self, autostart: bool = True):
        super().__init__(NODE_NAME)
        self._autostart = autostart
        self._link = CycleLink()  # executor <-> I/O cycle; no lock is shared with the cycle
        self.params = SchemaParams(self, SECTIONS, validate=self._validate, apply=self._apply)
        cfg = self.params.cfg
        self._steady = steady_clock()
        self._now_ns = make_now_ns(self)
        self._log = LogThrottle(self._link.log)  # lines of the cycle, written by the executor
        self._out = SensorOutput(self, cfg.cylinder.area_m2)
        self._input = CommandInput(self, cfg, self._link, self._log, self._steady)
        self._tick_clock = TickClock(self._now_ns, RingStats())
        self._compute = RingStats()
        self._core = None
        self._loop = None
        self._active = False
        self._estimator = None
        self._published = 0
        self._was_connected = False
        self._estimator_reset = True
        self._auto_enable = False  # driver.enable_on_start: enable at the first sample
        self._sample_ns = 0  # steady time of the last published sample
        self._configure_error = ""
        self._requests = OperatorRequests(self._link, self._link.log, time.monotonic_ns)
        self.create_service(SetBool, "~/enable", self._srv_enable)
        self.create_service(Trigger, "~/estop", self._srv_estop)
        self.create_service(Trigger, "~/reset", self._srv_reset)
        self._diag = CycleDiagnostics(
            self,
            self._link,
            self._diagnostics_snapshot,
            self._input.check,
            clock=self._steady,
            period_s=cfg.driver.diagnostics_period_s,
        )

    def start(self) -> None:
        """Called by ``run_node`` once made: configure and activate (autostart)."""
        if not self._autostart:
            return
        self.trigger_configure()
        if self._core is None:
            raise ConfigError(self._configure_error or "valve_driver: configure failed")
        self.trigger_activate()

    def stop(self) -> None:
        """Called by ``run_node`` on the way out (SIGINT/SIGTERM, error): null, then close."""
        self._stop_loop()
        if self._core is not None:
            self._core.shutdown()

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state) -> TransitionCallbackReturn:
        cfg = self.params.cfg
        if cfg.estimator.velocity_source == "sensor":
            return self._refuse(
                "config key 'estimator.velocity_source' = 'sensor': a valve driver reads "
                "position only; choose an estimator (auto, kalman, difference)"
            )
        hw = make_backend(cfg, time.monotonic_ns)
        core = DriverCore(cfg, hw, time.monotonic_ns)
        if not core.connect(CONNECT_PATIENCE_S):
            return self._refuse(f"{hw.description}: cannot open the device: {core.last_error}")
        self._core = core
        self._estimator = VelocityEstimator(cfg)
        self._estimator_reset = True
        self.get_logger().info(
            f"configured: {hw.description}, {cfg.simulator.publish_rate_hz:g} Hz; "
            "valve at null, output disabled"
        )
        return TransitionCallbackReturn.SUCCESS

    def _refuse(self, why: str) -> TransitionCallbackReturn:
        """A configure that cannot succeed as set: logged once, FAILURE (unconfigured)."""
        self._configure_error = why
        self.get_logger().error(why)
        return TransitionCallbackReturn.FAILURE

    def on_activate(self, state) -> TransitionCallbackReturn:
        cfg = self.params.cfg
        rate = cfg.simulator.publish_rate_hz
        self._tick_clock.last_ns = time.monotonic_ns()
        self._active = True
        self._auto_enable = bool(cfg.driver.enable_on_start)
        self._requests.reset(self._core)
        self._link.running = True  # from here on the cycle owns the driver's state
        self._loop = SteadyLoop(
            1.0 / rate,
            self._tick,
            name="driver_loop",
            on_error=self._on_loop_error,
            run_late=True,  # an I/O cycle near the period: a late sample beats a lost one
        )
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        self._stop_loop()
        self._active = False
        self._auto_enable = False
        if self._core is not None:
            self._core.disable()
        self.get_logger().info("deactivated: valve at null, output disabled")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._close()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        self._stop_loop()
        self._close()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state) -> TransitionCallbackReturn:
        self._stop_loop()
        self._close()
        return TransitionCallbackReturn.SUCCESS

    def _stop_loop(self) -> None:
        """End the cycle (waits for the one under way); the executor then owns the state and
        applies what was still queued."""
        loop, self._loop = self._loop, None
        if loop is not None:
            loop.join()
        self._link.running = False
        self._link.drain()

    def _close(self) -> None:
        core, self._core = self._core, None
        if core is not None:
            core.shutdown()

    def _on_loop_error(self, exc: BaseException) -> None:
        """An error in the cycle (its own thread): null written (best effort), then the process
        ends with it."""
        if self._core is not None:
            self._core.shutdown()
        fail_process(exc)

    # ------------------------------------------------------------------ parameters
    def _validate(self, new, keys):
        fixed = sorted(
            k
            for k in keys
            if k.split(".", 1)[0] in _CONFIGURE_SECTIONS
            or (k.startswith("driver.") and k not in _LIVE_DRIVER_KEYS)
            or (k.startswith("simulator.") and k not in _LIVE_SIMULATOR_KEYS)
        )
        if fixed and self._core is not None:
            raise ConfigError(
                f"config key '{fixed[0]}' = {new.to_flat()[fixed[0]]!r}: taken at configure; "
                "deactivate and clean up the node first"
            )
        return self._input.validate_handover(new, keys)

    def _apply(self, old, new, keys, commander) -> None:
        estimator = None
        if any(k.startswith("estimator.") for k in keys) or self._estimator is None:
            estimator = VelocityEstimator(new)  # made here, swapped in by the cycle

        def load():
            if commander is not None:
                self._input.hand_over(commander)
            self._input.intake.load(new)
            if self._core is not None:
                self._core.load(new)
            if estimator is not None:
                self._estimator = estimator
                self._estimator_reset = True
            self._out.area_m2 = new.cylinder.area_m2

        self._link.post(load)
        self._diag.period_s = new.driver.diagnostics_period_s
        if commander is not None:
            self._input.check()
        self.get_logger().info(
            "parameters applied: "
            + ", ".join(f"{k} = {fmt(self.params.value(k))}" for k in sorted(keys))
        )

    # ------------------------------------------------------------------ services
    def _request(self, kind: str) -> Tuple[bool, str]:
        """An operator request (executor): never waits on the cycle's I/O."""
        core = self._core
        if core is None:
            return False, "refused: the node is not configured"
        out = self._requests.request(core, kind, self._active)
        if not self._link.running:
            self._log_new_fault(core)
        if out[0]:  # the operator state changed: in /diagnostics (and the bag) at once
            self._diag.now()
        return out

    def _log_new_fault(self, core) -> None:
        if core.new_fault:
            core.new_fault = False
            self._log.latched(f"fault latched: {core.fault_message}: valve at null")
            self._link.want_snapshot()  # in /diagnostics at once (built at this cycle's end)

    def _srv_enable(self, request, response):
        kind = ENABLE if request.data else DISABLE
        response.success, response.message = self._request(kind)
        self.get_logger().info(f"enable({request.data}): {response.message}")
        return response

    def _srv_estop(self, request, response):
        if self._core is None:
            response.success, response.message = False, "the node is not configured"
            return response
        response.success, response.message = self._request(ESTOP)
        return response

    def _srv_reset(self, request, response):
        response.success, response.message = self._request(RESET)
        self.get_logger().info(f"reset: {response.message}")
        return response

    # ------------------------------------------------------------------ real-time loop
    def _tick(self) -> None:
        """One I/O cycle (its own thread): requests, commands in, write + read, publish."""
        clock = self._tick_clock
        now = clock.tick()
        self._link.drain()
        off = clock.off  # node clock - steady clock [ns]
        self._input.take(now, off)
        core = self._core
        core.take_commands(self._input.intake.pend)
        got = core.cycle(now)
        self._log_new_fault(core)
        if core.connected != self._was_connected:
            self._was_connected = core.connected
            if core.connected:
                self._log.info("conn", f"{core.hw.description}: connected; output disabled")
        if got is not None:
            if self._auto_enable:
                self._auto_enable = False
                self._log.logger.info(f"enable_on_start: {core.request(ENABLE, True)[1]}")
            y, p1, p2 = got
            t_acq = core.hw.acquired_ns  # the sample's acquisition time: its stamp
            est = self._estimator
            if self._estimator_reset or t_acq - self._sample_ns > ESTIMATOR_GAP_NS:
                self._estimator_reset = False  # first sample, or after a lost connection
                est.reset(y)
            else:  # the time since the last sample (a skipped cycle: two periods)
                est.update(y, p1, p2, (t_acq - self._sample_ns) * 1e-9)
            self._sample_ns = t_acq
            self._out.publish(t_acq + off, y, est.v, p1, p2)
            self._published += 1
            self._compute.add((time.monotonic_ns() - now) * 1e-6)
        self._requests.publish_view(core)
        self._link.offer(self._diagnostics_snapshot)

    # ------------------------------------------------------------------ diagnostics
    def _diagnostics_snapshot(self):
        """(level, message, items, stats rings) of the state now: on the cycle while it runs.
        The rings are swapped for fresh ones, so the executor summarises them undisturbed."""
        core = self._core
        if core is None:
            level, msg = Diagnostics.WARN, "not configured"
        elif core.fault:
            level, msg = Diagnostics.ERROR, f"fault latched: {core.fault_message}; valve at null"
        elif not core.connected:
            level, msg = Diagnostics.ERROR, f"device not connected: {core.last_error}"
        elif not self._active:
            level, msg = Diagnostics.WARN, "inactive: valve at null"
        elif not core.enabled:
            level, msg = Diagnostics.WARN, "output disabled: valve at null (call ~/enable)"
        else:
            level, msg = Diagnostics.OK, "running"
        if core is not None and not core.fault and core.enabled:
            level, msg = self._input.status(level, msg)
        elif core is not None:
            g = self._input.intake.gate
            if g.state == "fault":
                level, msg = Diagnostics.ERROR, g.message() + "; " + msg
        items = [("lifecycle", "active" if self._active else "inactive")]
        if core is not None:
            s = core.sample or (float("nan"),) * 3
            items += [
                (DIAG_OUTPUT, core.state),
                ("fault", core.fault or "-"),
                ("fault_message", core.fault_message or "-"),
                ("connected", core.connected),
                ("valve_written_v", core.u_out),
                ("valve_command_in_force_v", core.u_cmd),
                ("y_m", s[0]),
                ("p1_pa", s[1]),
                ("p2_pa", s[2]),
                ("cycles", core.cycles),
                ("cycles_failed", core.failed_total),
                ("consecutive_failures", core.consecutive_failures),
                ("last_io_error", core.last_error or "-"),
                ("reconnects", core.reconnects),
                ("soft_limited_cycles", core.soft_limited),
                ("slew_limited_cycles", core.slew_limited),
                ("estop_latency_ms", self._requests.estop_latency_ms),
                ("estops", self._requests.estops),
                ("estop_request_monotonic_ns", self._requests.estop_request_ns),
            ]
            items += [(f"io_{k}", v) for k, v in core.hw.health().items()]
        items += self._input.items()
        items += [("ticks", self._tick_clock.ticks), ("samples_published", self._published)]
        clock, inp = self._tick_clock, self._input
        rings = [
            ("tick_period", clock.period),
            ("tick_compute", self._compute),
            ("command_delay", inp.delay),
        ]
        clock.period, self._compute, inp.delay = RingStats(), RingStats(), RingStats()
        return level, msg, items, rings

    def destroy_node(self):
        self._stop_loop()
        return super().destroy_node()


def make_node():
    return ValveDriverNode()


def main(args=None) -> int:
    return run_node(make_node, NODE_NAME, args)


if __name__ == "__main__":
    sys.exit(main())
