"""The sampling side of the loop, ROS-free: what a node that owns the valve and the sensors does
per sample-clock tick. The plant simulator drives both classes; a valve driver drives
:class:`CommandIntake` and the grid with real I/O in place of :class:`PlantSampler`.

* :class:`CommandIntake`: ``valve_command`` messages with their receive times, the commander gate
  (:mod:`pneumatic_cascade.core.commander`), range checks (a bad command puts the valve at null from
  that moment, never clipped; so does a command computed from a sample older than the watchdog's
  timeout), and the watchdog (no valid command for ``simulator.command_timeout_s`` -> null). It
  keeps the queue of ``(t_ns, U, stamp)`` commands, each acting from the moment it was received
  (causal zero-order hold).
* :class:`PlantSampler`: the plant advanced on the sample clock's grid in whole steps of the sample
  period, under that hold (:func:`~pneumatic_cascade.core.plant.hold_interval`), with catch-up
  after a
  late tick (up to :data:`MAX_CATCHUP_S`; beyond it the time is dropped and counted), and the
  sensor model (:class:`~pneumatic_cascade.core.sensors.SensorModel`: a transport delay of whole
  steps, white noise, bias and quantisation). With ``simulator.actuation = next_sample`` a
  command acts from the first sample instant after it arrived
  (:func:`~pneumatic_cascade.core.plant.latch`), as a synchronous I/O's output latch.

Times are steady-clock ns; per-tick methods use plain floats and preallocated state.
"""

from __future__ import annotations

from collections import deque
from typing import Optional

from .config import AxisConfig
from .plant import PneumaticAxis, hold_interval, latch
from .sensors import SensorModel

#: Most simulated time one tick may catch up with the steady clock [s].
MAX_CATCHUP_S = 0.1
#: :meth:`CommandIntake.command` / :meth:`CommandIntake.tick` results.
NOTHING, FOLLOWS, REJECTED, REFUSED, WATCHDOG = 0, 1, 2, 3, 4


def grid_start(now_ns: int, left_ns: Optional[int], dt_ns: int) -> int:
    """Steady time [ns] one step before the tick's *scheduled* time (``left_ns`` until the
    timer's next call, None if unknown): the sample times then lie on the timer's grid, and a tick
    that runs late within a period still advances exactly one step."""
    if left_ns is None or not 0 <= left_ns <= dt_ns:
        return now_ns - dt_ns
    return now_ns + left_ns - 2 * dt_ns


class CommandIntake:
    """Valve commands -> the queue the valve holds from (see the module doc)."""

    def __init__(self, cfg: AxisConfig, gate):
        self.gate = gate
        self.pend = deque(maxlen=64)  # (steady receive time [ns], U [V], sample stamp)
        self.u_null = cfg.valve.null_voltage_v
        self.refusing = False  # the valve is at null for a closed gate
        self.u_last = float("nan")  # last valid command [V]
        self.cmd_ns = 0  # steady time of the last valid command
        self.have_cmd = False
        self.tripped = True  # watchdog: no command yet = valve held at null
        self.trips = 0
        self.trip_after_ms = float("nan")
        self.n_valid = 0
        self.n_rejected = 0
        self.win_rejected = 0
        self.last_rejected = ""
        self.load(cfg)

    def load(self, cfg: AxisConfig) -> None:
        v = cfg.valve
        self.u_min, self.u_max = v.voltage_min_v, v.voltage_max_v
        self.u_null = v.null_voltage_v
        self.timeout_ns = int(cfg.simulator.command_timeout_s * 1e9)

    def command(
        self, stamp: int, npos: int, u: float, at_ns: int, now_ns: int, seq, age_ns: int = 0
    ) -> int:
        """A decoded ``valve_command`` (stamp, position count, position[0] = U; ``npos`` < 0: it
        did not decode) received at steady time ``at_ns``, taken at the tick of ``now_ns``,
        publication sequence number ``seq``, ``age_ns`` after its stamp (the sample it was
        computed from); the gate sees every message, decoded or not. FOLLOWS: the first valid one
        after the watchdog or the start; REJECTED (:attr:`last_rejected`; also a stamped command
        older than the watchdog's timeout: a controller stopped between its sample and its
        publish); REFUSED by the gate; else NOTHING."""
        if not self.gate.admit(seq):
            if not self.refusing:
                self.refusing = True
                self.pend.append((at_ns, self.u_null, -1))
            return REFUSED
        self.refusing = False
        if npos < 1:
            return self.reject("malformed message" if npos < 0 else "no position[0]", at_ns)
        if stamp > 0 and age_ns > self.timeout_ns:  # stamp 0: unstamped (a hand-made command)
            return self.reject(
                f"computed from a sample {age_ns * 1e-6:.1f} ms old (> "
                f"simulator.command_timeout_s = {self.timeout_ns * 1e-9:g} s)",
                at_ns,
            )
        if self.u_min <= u <= self.u_max:  # False for nan
            self.pend.append((at_ns, u, stamp))
            self.u_last = u
            self.cmd_ns = now_ns
            self.n_valid += 1
            self.have_cmd = True
            if self.tripped:
                self.tripped = False
                return FOLLOWS
            return NOTHING
        return self.reject(
            f"{u!r} V outside [{self.u_min:g}, {self.u_max:g}] V"
            if u == u and abs(u) != float("inf")
            else f"{u!r}",
            at_ns,
        )

    def reject(self, why: str, at_ns: int) -> int:
        """An invalid command: the valve at null from ``at_ns``."""
        self.pend.append((at_ns, self.u_null, -1))
        self.n_rejected += 1
        self.win_rejected += 1
        self.last_rejected = why
        return REJECTED

    def tick(self, now_ns: int) -> int:
        """After the tick's commands: a gate closed off the tick, or the watchdog (WATCHDOG,
        :attr:`trip_after_ms`), puts the valve at null from now."""
        if not self.refusing and not self.gate.open:
            self.refusing = True
            self.pend.append((now_ns, self.u_null, -1))
        if not self.tripped and now_ns - self.cmd_ns > self.timeout_ns:
            self.tripped = True
            self.trips += 1
            self.pend.clear()
            self.pend.append((now_ns, self.u_null, -1))
            self.trip_after_ms = (now_ns - self.cmd_ns) * 1e-6
            return WATCHDOG
        return NOTHING


class PlantSampler:
    """A simulated axis on the sample grid (see the module doc). ``plant``: the model integrated;
    :meth:`advance` per tick, then :meth:`sample` for the sensor values to publish."""

    def __init__(self, cfg: AxisConfig):
        self.plant = PneumaticAxis(cfg)
        self.u = self._u_null = cfg.valve.null_voltage_v  # voltage applied to the plant (ZOH)
        self.u_stamp = -1  # sensor stamp that voltage was computed from
        self.pub_stamps = [-2, -3, -4]  # stamps of the last three samples
        self.cmd_late = [0, 0, 0, 0]  # command 0, 1, 2, >= 3 (or none) samples late
        self.steps = 0
        self.idle_ticks = 0
        self.catchup_steps = 0
        self.lost_ns = 0
        self.sensors = None
        self.load(cfg)
        self.start(cfg.simulator.publish_rate_hz)

    def load(self, cfg: AxisConfig) -> None:
        """The sensor model of ``cfg.simulator`` (the noise generator and the delay ring are
        rebuilt only when their setting changes)."""
        s, v = cfg.simulator, cfg.valve
        self.next_sample = s.actuation == "next_sample"
        if self.u == self._u_null or not (v.voltage_min_v <= self.u <= v.voltage_max_v):
            self.u = v.null_voltage_v
        self._u_null = v.null_voltage_v
        p = self.plant
        if self.sensors is None:
            self.sensors = SensorModel(s, s.publish_rate_hz, p.y, p.v, p.p1, p.p2)
        else:
            self.sensors.load(s, s.publish_rate_hz, p.y, p.v, p.p1, p.p2)

    @property
    def delay_steps(self) -> int:
        return self.sensors.delay_steps

    def rebuild(self, cfg: AxisConfig) -> None:
        """A new model of ``cfg`` continuing from the current state (no jump in y, v, p)."""
        old = self.plant
        new = PneumaticAxis(cfg)
        new.reset(y=old.y, v=old.v, p1=old.p1, p2=old.p2, z=old.z)
        new.t = old.t
        self.plant = new

    def start(self, rate_hz: float) -> None:
        """(Re)start the grid at ``rate_hz``: the next :meth:`advance` aligns it to its tick."""
        self.dt_s = 1.0 / rate_hz
        self.dt_ns = int(round(1e9 / rate_hz))
        self.max_steps = max(1, int(MAX_CATCHUP_S * rate_hz))
        self.plant_ns = -1  # steady time the plant state belongs to (set at 1st tick)

    def advance(self, now_ns: int, pend, left_ns: Optional[int] = None) -> int:
        """Integrate in whole steps up to ``now_ns`` under the hold of the queue ``pend``
        (:attr:`CommandIntake.pend`); ``left_ns``: the timer's time to its next call, for the
        grid. Returns the steps taken (0: an idle tick, nothing to publish)."""
        dt_ns = self.dt_ns
        if self.plant_ns < 0:
            self.plant_ns = grid_start(now_ns, left_ns, dt_ns)
        n = (now_ns - self.plant_ns) // dt_ns  # a sample is never ahead of now
        if n <= 0:
            self.idle_ticks += 1
            return 0
        if n > self.max_steps:
            lost = (n - self.max_steps) * dt_ns
            self.lost_ns += lost
            self.plant_ns += lost
            n = self.max_steps
        elif n > 1:
            self.catchup_steps += n - 1
        plant = self.plant
        step, u, dt = plant.step, self.u, self.dt_s
        st = self.u_stamp
        push = self.sensors.push
        a = self.plant_ns
        latched = self.next_sample
        for _ in range(n):
            b = a + dt_ns
            if latched:  # from the first sample instant after its receive time
                if pend and pend[0][0] <= a:
                    u, st = latch(u, st, a, pend)
                step(u, dt)
            elif pend and pend[0][0] < b:
                u, st = hold_interval(step, u, st, a, b, pend)  # from its receive time
            else:
                step(u, dt)
            a = b
            push(plant.y, plant.v, plant.p1, plant.p2)
        self.u, self.u_stamp = u, st
        ps = self.pub_stamps
        self.cmd_late[0 if st == ps[0] else 1 if st == ps[1] else 2 if st == ps[2] else 3] += 1
        self.plant_ns = a
        self.steps += n
        return n

    def advance_to(self, now_ns: int, pend) -> None:
        """Integrate exactly to ``now_ns`` under the hold of ``pend`` and take one sensor sample
        there: an I/O device that converts when it is read (command-response acquisition)
        rather than on a grid. Catch-up bounded as :meth:`advance`."""
        a = self.plant_ns
        if a < 0:
            self.plant_ns = now_ns
            return
        if now_ns <= a:
            return
        lost = now_ns - a - self.max_steps * self.dt_ns
        if lost > 0:
            self.lost_ns += lost
            a += lost
        plant = self.plant
        self.u, self.u_stamp = hold_interval(plant.step, self.u, self.u_stamp, a, now_ns, pend)
        self.sensors.push(plant.y, plant.v, plant.p1, plant.p2)
        self.plant_ns = now_ns
        self.steps += 1

    def sample(self, off_ns: int):
        """(t_ns, y, ẏ, p1, p2) of the newest sample as the sensors give it
        (:meth:`SensorModel.read <pneumatic_cascade.core.sensors.SensorModel.read>`:
        :attr:`delay_steps` steps old, with noise, bias and quantisation); ``t_ns`` its grid time
        on the node clock (steady + ``off_ns``), the stamp to publish it with."""
        y, v, p1, p2 = self.sensors.read()
        t_ns = self.plant_ns + off_ns
        ps = self.pub_stamps
        ps[2] = ps[1]
        ps[1] = ps[0]
        ps[0] = t_ns
        return t_ns, y, v, p1, p2
