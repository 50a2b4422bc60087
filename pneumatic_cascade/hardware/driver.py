"""The valve driver's per-cycle logic, ROS-free: the command in force, the output safety chain,
one I/O cycle through a :class:`~.interface.HardwareInterface`, the sensor checks and the
connection's life, as a servo drive has them.

Output chain (each cycle, in this order):

1. ``enabled``: the output is energised only after :meth:`DriverCore.enable` (the node's
   ``~/enable`` service, only while the lifecycle node is active) and while no fault and no
   e-stop is latched; otherwise the null voltage is written.
2. The command in force: the newest entry of the command queue (commander gate, range checks and
   the ``command_timeout`` watchdog of :class:`~pneumatic_cascade.core.sampling.CommandIntake`
   put null there themselves).
3. Soft stroke limits: at or beyond ``driver.soft_limit_max_m`` a command that drives further
   toward the stroke end (``polarity·(U - U0) > 0``) is replaced by null; likewise below
   ``soft_limit_min_m`` toward 0. Commands that drive out of the margin pass.
4. Clamp to ``[driver.clamp_min_v, driver.clamp_max_v]``, then the slew limit
   ``driver.slew_rate_v_per_s`` (never on the way to a forced null).

Faults (latched: null at once, shown until :meth:`DriverCore.reset`, which leaves the output
disabled until a new enable): ``estop``; ``driver.max_failed_cycles`` consecutive failed cycles:
``connection_lost`` (refused, reset, closed; reconnects every ``driver.reconnect_period_s``
meanwhile), ``io_timeout`` (no reply), ``io_exception`` (Modbus exception responses),
``io_garbage`` (replies that do not decode); a device that stops answering cannot be written
either, so its own output watchdog must null the valve (the emulator's does);
``sensor_out_of_range`` (a value outside the map's ``min_*``/``max_*``, or not finite);
``sensor_frozen`` (a value unchanged for N cycles, at least half of them with the valve open by
more than ``driver.open_threshold_v``: a pressure for N = ``driver.frozen_cycles`` while away from
supply and atmosphere, where a real transducer saturates legitimately; the position for N =
``driver.frozen_position_cycles`` inside the soft limits, longer, as static friction can hold a
piston while the pressures build).
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Optional, Tuple

from ..core.commander import OUTPUT_ENABLED
from ..core.config import AxisConfig
from .interface import (
    CONFIG,
    CONNECTION,
    EXCEPTION,
    GARBAGE,
    TIMEOUT,
    HardwareError,
    HardwareInterface,
)

DISABLED, ENABLED, FAULTED = "disabled", OUTPUT_ENABLED, "fault"
#: How long the configure-time :meth:`DriverCore.connect` repeats a null write that timed out
#: [s], at most CONNECT_ATTEMPTS times.
CONNECT_PATIENCE_S = 1.0
CONNECT_ATTEMPTS = 50
ESTOP = "estop"
CONNECTION_LOST = "connection_lost"
#: Fault code of ``driver.max_failed_cycles`` consecutive failed cycles, by failure kind.
CYCLE_FAULTS = {
    CONNECTION: CONNECTION_LOST,
    TIMEOUT: "io_timeout",
    EXCEPTION: "io_exception",
    GARBAGE: "io_garbage",
    CONFIG: CONNECTION_LOST,
}
OUT_OF_RANGE = "sensor_out_of_range"
FROZEN = "sensor_frozen"
_SIGNALS = ("position", "pressure 1", "pressure 2")
#: Operator requests (the node's services), applied in the order they were made.
ENABLE, DISABLE, RESET = "enable", "disable", "reset"


class OperatorView(NamedTuple):
    """What an operator request is decided on: the driver's own state, or the node's prediction
    of it with the requests still queued for the cycle applied (:func:`decide` on each)."""

    fault: str
    fault_message: str
    connected: bool
    has_sample: bool
    enabled: bool
    last_error: str


def decide(view: OperatorView, kind: str, active: bool) -> Tuple[bool, str, OperatorView]:
    """(accepted, message, the view after) of operator request ``kind`` on ``view``; ``active``:
    the lifecycle node is active. The one rule of enable, disable, reset and e-stop."""
    if kind == ENABLE:
        if not active:
            return False, "refused: the node is not active (lifecycle)", view
        if view.fault:
            return False, f"refused: fault latched ({view.fault_message}); reset first", view
        if not view.connected:
            why = view.last_error or "not opened"
            return False, f"refused: device not connected ({why})", view
        if not view.has_sample:
            return False, "refused: no sensor sample yet", view
        if view.enabled:
            return True, "already enabled", view
        return True, "enabled: the valve follows the commands", view._replace(enabled=True)
    if kind == DISABLE:
        return True, "disabled: valve at null", view._replace(enabled=False)
    if kind == ESTOP:
        after = view._replace(enabled=False)
        if not view.fault:
            after = after._replace(fault=ESTOP, fault_message="e-stop requested")
        return True, "e-stop latched: valve at null; reset, then enable", after
    if kind == RESET:
        if not view.fault:
            return True, "nothing latched", view
        if view.fault == CONNECTION_LOST and not view.connected:
            return False, f"refused: still not connected ({view.last_error})", view
        after = view._replace(fault="", fault_message="")
        return True, f"reset ({view.fault_message}); output disabled until enabled", after
    raise ValueError(f"unknown operator request {kind!r}")


class DriverCore:
    """One axis' valve side on a hardware interface ``hw``; ``now_ns``: the steady clock."""

    def __init__(self, cfg: AxisConfig, hw: HardwareInterface, now_ns: Callable[[], int]):
        self.hw = hw
        self._now_ns = now_ns
        self.connected = False
        self.enabled = False
        self.fault = ""  # latched fault code ("" = none)
        self.fault_message = ""
        self.new_fault = False  # set when a fault latches; the node logs it once and clears it
        self.u_cmd = float("nan")  # command in force (queue) [V]
        self.u_out = float("nan")  # last voltage written [V]
        self.u_stamp = -1
        self.sample: Optional[Tuple[float, float, float]] = None
        self.cycles = 0
        self.failed_total = 0
        self.consecutive_failures = 0
        self.last_error = ""
        self.last_error_kind = ""
        self.soft_limited = 0
        self.slew_limited = 0
        self.reconnects = 0
        self._first_failure: Optional[HardwareError] = None
        self._t_out = 0  # steady time of the last write (the slew limit's reference)
        self._next_connect_ns = 0
        self._frozen = [0, 0, 0]  # cycles each value has been unchanged
        self._opened = [0, 0, 0]  # ... of which with the valve open
        self._last = [float("nan")] * 3
        self.load(cfg)

    def load(self, cfg: AxisConfig) -> None:
        d, v = cfg.driver, cfg.valve
        self.null = v.null_voltage_v
        self.polarity = float(v.polarity)
        self.clamp_lo, self.clamp_hi = d.clamp_min_v, d.clamp_max_v
        self.slew_v_per_ns = d.slew_rate_v_per_s * 1e-9
        self.soft_lo, self.soft_hi = d.soft_limit_min_m, d.soft_limit_max_m
        self.frozen_cycles = (d.frozen_position_cycles, d.frozen_cycles, d.frozen_cycles)
        self.open_v = d.open_threshold_v
        self.max_failed = d.max_failed_cycles
        self.reconnect_ns = int(d.reconnect_period_s * 1e9)
        self.ranges = (
            (cfg.io_position.min_m, cfg.io_position.max_m),
            (cfg.io_pressure1.min_pa, cfg.io_pressure1.max_pa),
            (cfg.io_pressure2.min_pa, cfg.io_pressure2.max_pa),
        )
        g = cfg.gas
        band = 0.05 * (g.supply_pressure_pa - g.atmosphere_pressure_pa)
        self.p_band = (g.atmosphere_pressure_pa + band, g.supply_pressure_pa - band)
        if self.u_cmd != self.u_cmd:
            self.u_cmd = self.null

    # ------------------------------------------------------------------ connection
    def connect(self, patience_s: float = 0.0) -> bool:
        """Open the device and write null; False (and :attr:`last_error`) when it fails. A null
        write that times out is repeated for up to ``patience_s`` (at configure,
        :data:`CONNECT_PATIENCE_S`: the first request after a connect may wait on the device's or
        the machine's start-up; the cycle, reconnecting, keeps ``driver.timeout_s``)."""
        try:
            self.hw.open()
            give_up = self._now_ns() + int(patience_s * 1e9)
            for attempt in range(1, CONNECT_ATTEMPTS + 1):
                try:
                    self.hw.write(self.null)
                    break
                except HardwareError as exc:
                    late = self._now_ns() >= give_up or attempt == CONNECT_ATTEMPTS
                    if exc.kind != TIMEOUT or late:
                        raise
        except HardwareError as exc:
            self._error(exc)
            self.hw.close()
            self.connected = False
            self._next_connect_ns = self._now_ns() + self.reconnect_ns
            return False
        self.connected = True
        self.consecutive_failures = 0
        self.u_out = self.null
        self._t_out = self._now_ns()
        return True

    def shutdown(self) -> None:
        """Null written (best effort), output disabled, device closed."""
        self.enabled = False
        if self.connected:
            try:
                self.hw.write(self.null)
                self.u_out = self.null
            except HardwareError as exc:
                self._error(exc)
        self.hw.close()
        self.connected = False

    def _error(self, exc: HardwareError) -> None:
        self.last_error = str(exc)
        self.last_error_kind = exc.kind

    # ------------------------------------------------------------------ operator requests
    def view(self) -> "OperatorView":
        """The state an operator request is decided on (:func:`decide`)."""
        return OperatorView(
            self.fault,
            self.fault_message,
            self.connected,
            self.sample is not None,
            self.enabled,
            self.last_error,
        )

    def request(self, kind: str, active: bool = True) -> Tuple[bool, str]:
        """Apply the operator request ``kind`` (ENABLE, DISABLE, RESET, ESTOP) as
        :func:`decide` rules; null written at once where it asks for null."""
        ok, message, after = decide(self.view(), kind, active)
        if kind == ESTOP:
            self.latch(ESTOP, "e-stop requested")
        elif kind == DISABLE:
            self.enabled = False
            self._force_null()
        elif kind == ENABLE:
            if after.enabled and not self.enabled:
                self.enabled = True
                self._t_out = self._now_ns()
        elif kind == RESET and ok and self.fault:
            self.fault = self.fault_message = ""
            self._frozen[:] = (0, 0, 0)
            self._opened[:] = (0, 0, 0)
        return ok, message

    def enable(self, active: bool = True) -> Tuple[bool, str]:
        """Energise the output (refused while inactive, disconnected or a fault is latched)."""
        return self.request(ENABLE, active)

    def disable(self) -> str:
        return self.request(DISABLE)[1]

    def estop(self) -> str:
        """Latched emergency stop: null written now."""
        return self.request(ESTOP)[1]

    def reset(self) -> Tuple[bool, str]:
        """Clear a latched fault or e-stop (the output stays disabled)."""
        return self.request(RESET)

    def latch(self, code: str, message: str) -> None:
        """Latch fault ``code`` (the first one stays), disable, write null now."""
        self.enabled = False
        if not self.fault:
            self.fault, self.fault_message = code, message
            self.new_fault = True
        self._force_null()

    def _force_null(self) -> None:
        if not self.connected:
            return
        try:
            self.hw.write(self.null)
            self.u_out = self.null
            self._t_out = self._now_ns()
        except HardwareError as exc:
            self._error(exc)

    # ------------------------------------------------------------------ per cycle
    def take_commands(self, pend) -> None:
        """The newest queued command is the one in force; the queue is emptied."""
        if pend:
            last = pend[-1]
            self.u_cmd = last[1]
            self.u_stamp = last[2]
            pend.clear()

    def output(self, y: float, now_ns: int) -> float:
        """The voltage to write this cycle (the chain of the module doc)."""
        null = self.null
        if not self.enabled:
            return null
        u = self.u_cmd
        if u != u:  # never a NaN to the DAC (the queue holds only checked commands)
            u = null
        d = self.polarity * (u - null)
        if (d > 0.0 and y >= self.soft_hi) or (d < 0.0 and y <= self.soft_lo):
            self.soft_limited += 1
            u = null
        if u < self.clamp_lo:
            u = self.clamp_lo
        elif u > self.clamp_hi:
            u = self.clamp_hi
        if self.slew_v_per_ns > 0.0:
            prev = self.u_out if self.u_out == self.u_out else null
            step = self.slew_v_per_ns * (now_ns - self._t_out)
            if u > prev + step:
                u, self.slew_limited = prev + step, self.slew_limited + 1
            elif u < prev - step:
                u, self.slew_limited = prev - step, self.slew_limited + 1
        return u

    def cycle(self, now_ns: int) -> Optional[Tuple[float, float, float]]:
        """One I/O cycle at steady time ``now_ns``: write the output, read the sensors, check
        them. Returns (y, p1, p2), or None (no sample: disconnected or the cycle failed)."""
        if not self.connected:
            if now_ns >= self._next_connect_ns:
                if self.connect():
                    self.reconnects += 1
            return None
        y_prev = self.sample[0] if self.sample is not None else self.soft_lo
        u = self.output(y_prev, now_ns)
        try:
            got = self.hw.cycle(u)
        except HardwareError as exc:
            self._error(exc)
            self.failed_total += 1
            if self.consecutive_failures == 0:
                self._first_failure = exc  # the cause; later ones may only say "not connected"
            self.consecutive_failures += 1
            if self.consecutive_failures >= self.max_failed:
                first = self._first_failure
                code = CYCLE_FAULTS.get(first.kind, CONNECTION_LOST)
                self.latch(
                    code, f"{self.consecutive_failures} consecutive I/O cycles failed ({first})"
                )
                if code == CONNECTION_LOST:  # a device that answers stays connected
                    self.hw.close()
                    self.connected = False
                    self._next_connect_ns = now_ns + self.reconnect_ns
            return None
        self.consecutive_failures = 0
        self.u_out = u
        self._t_out = now_ns
        self.cycles += 1
        self._check(got, u)
        self.sample = got
        return got

    def _check(self, got, u: float) -> None:
        """Plausible range of each value; frozen sensors while the valve is open."""
        for i in range(3):
            x = got[i]
            lo, hi = self.ranges[i]
            if not lo <= x <= hi:  # False for nan
                self.latch(
                    OUT_OF_RANGE,
                    f"{_SIGNALS[i]} sensor out of range: {x!r} outside [{lo:g}, {hi:g}]",
                )
        open_ = abs(u - self.null) > self.open_v
        last, count, opened, limit = self._last, self._frozen, self._opened, self.frozen_cycles
        for i in range(3):
            x = got[i]
            n = limit[i]
            if i == 0:
                watch = self.soft_lo < x < self.soft_hi
            else:
                watch = self.p_band[0] < x < self.p_band[1]
            if n > 0 and watch and x == last[i]:
                count[i] += 1
                if open_:
                    opened[i] += 1
                if count[i] >= n and 2 * opened[i] >= n and not self.fault:
                    self.latch(
                        FROZEN,
                        f"{_SIGNALS[i]} sensor frozen at {x:g} for {count[i]} cycles "
                        f"with the valve open ({u:.2f} V)",
                    )
            else:
                count[i] = opened[i] = 0
            last[i] = x

    @property
    def state(self) -> str:
        return FAULTED if self.fault else ENABLED if self.enabled else DISABLED


class OperatorRequests:
    """Operator requests to a :class:`DriverCore` whose state a cycle thread owns, without a
    shared lock: :meth:`request` (executor) answers at once on the view the cycle last published
    with the requests still queued applied (:func:`decide`), and posts the accepted ones to
    ``link`` (:class:`~pneumatic_cascade.core.handoff.CycleLink`); the cycle applies them at its
    top, in order, and calls :meth:`publish_view` at its end. A request the cycle then refuses
    (the state changed in between: a fault latched, the link dropped) is logged on ``log``."""

    def __init__(self, link, log, now_ns: Callable[[], int]):
        from collections import deque

        self._link, self._log, self._now_ns = link, log, now_ns
        self._seq = 0
        self._posted = deque()  # (seq, kind) posted, not yet applied (executor side)
        self._applied = 0  # seq of the last request applied (cycle side)
        self._view: Tuple[int, Optional[OperatorView]] = (0, None)  # published by the cycle
        self.estop_latency_ms = float("nan")  # request -> null written, at the driver
        self.estops = 0  # e-stops applied (the count the latency belongs to)
        self.estop_request_ns = 0  # when the newest one was asked for (the clock given) [ns]

    def request(self, core: "DriverCore", kind: str, active: bool) -> Tuple[bool, str]:
        """Executor side: the answer to ``kind``; applied now while no cycle runs."""
        if not self._link.running:
            t0 = self._now_ns()
            ok, msg = core.request(kind, active)
            if kind == ESTOP:
                self.estop_latency_ms = (self._now_ns() - t0) * 1e-6
                self.estops, self.estop_request_ns = self.estops + 1, t0
            return ok, msg
        applied, view = self._view
        if view is None:
            view = core.view()
        posted = self._posted
        while posted and posted[0][0] <= applied:
            posted.popleft()
        for _seq, k in posted:
            view = decide(view, k, active)[2]
        ok, msg, _after = decide(view, kind, active)
        if ok:
            self._seq += 1
            seq, t0 = self._seq, self._now_ns()
            posted.append((seq, kind))
            self._link.post(lambda: self._apply(core, seq, kind, t0))
        return ok, msg

    def _apply(self, core: "DriverCore", seq: int, kind: str, t0_ns: int) -> None:
        ok, msg = core.request(kind, True)  # the cycle runs only while the node is active
        self._applied = seq
        if kind == ESTOP:
            self.estop_latency_ms = (self._now_ns() - t0_ns) * 1e-6
            self.estops, self.estop_request_ns = self.estops + 1, t0_ns
        if not ok:
            self._log.warning(f"{kind} refused at the I/O cycle: {msg}")

    def publish_view(self, core: "DriverCore") -> None:
        """Cycle side, at the end of each cycle: the view the next answers start from."""
        view = core.view()
        if view != self._view[1] or self._applied != self._view[0]:
            self._view = (self._applied, view)

    def reset(self, core: "DriverCore") -> None:
        """Before a cycle starts (or after it ended): the view is the driver's own."""
        self._posted.clear()
        self._view = (self._applied, core.view())
