"""The controller side of the loop, ROS-free: one object the controller node, the offline
simulation and the bag replay all drive, so that they run the same control step.

:class:`ControlLoop` holds

* sample assembly: a sensor sample is complete when ``joint_states`` and both pressures of one
  ``header.stamp`` have arrived; the newest complete sample is the one used;
* input checks: NaN/inf or implausible values fault their input until a valid message arrives;
* the reference buffer (:class:`ReferenceBuffer`): the newest batch of points, evaluated at a
  stamp by the point rule of the topic contract and Taylor extrapolation;
* the fault policy (:meth:`ControlLoop.fault_reason`): invalid input, stale sample, no or expired
  reference, a latched trip -> the safe voltage; the law restarts from a reset state on the first
  sample after a fault;
* delay compensation (:class:`~pneumatic_cascade.core.controller.DelayCompensator`) over
  τ = (now - stamp) + extra, clamped;
* the following-error trip (latched until :meth:`ControlLoop.activate`).

Per-sample methods use plain floats and preallocated slots; texts are built only on faults.
"""

from __future__ import annotations

import math
import time
from typing import Callable, Optional, Tuple

from .config import AxisConfig
from .controller import DelayCompensator, make_controller
from .trajectory import extrapolate

#: Plausibility limits of the inputs (beyond them the value is treated as a sensor fault).
POSITION_TOLERANCE_FRACTION = 0.1  # y within [-0.1 L, 1.1 L]
VELOCITY_LIMIT_M_S = 50.0
PRESSURE_LIMIT_FACTOR = 2.0  # 0 < p <= 2 p_supply
#: Fault levels (those of diagnostic_msgs/DiagnosticStatus).
OK, WARN, ERROR = 0, 1, 2
#: Transitions into a fault kept per diagnostics window, with stamp and reason.
FAULT_ENTRIES = 8
#: Input names, in the order faults are reported.
INPUTS = ("joint_states", "chamber1/pressure", "chamber2/pressure", "reference")
SENSOR_INPUTS = INPUTS[:3]
#: Results of the input methods.
NOTHING, NEW_SAMPLE, NEW_FAULT = 0, 1, 2
#: :attr:`ControlLoop.event` after :meth:`ControlLoop.compute`.
EV_NONE, EV_FAULT, EV_RECOVERED, EV_TRIPPED = 0, 1, 2, 3

_SLOTS = 8  # pending samples (messages of a few stamps may interleave)
_JS, _P1, _P2 = 1, 2, 4
_ALL = _JS | _P1 | _P2
_DONE = 8


def out_of_range(name: str, x: float, lo: float, hi: float, unit: str) -> str:
    """Why ``x`` is not a valid ``name`` in [lo, hi] ("" if it is)."""
    if lo <= x <= hi:
        return ""
    if x != x or x in (math.inf, -math.inf):
        return f"{name} is {x!r}"
    return f"{name} {x!r} {unit} outside [{lo:g}, {hi:g}] {unit}"


def effective_config(cfg: AxisConfig) -> Tuple[AxisConfig, str]:
    """The config a controller fed over the topic contract runs, and why it differs ("" if not):
    ``acceleration_source = measured`` needs ÿ, which JointState does not carry."""
    if cfg.controller.acceleration_source == "measured":
        return (
            cfg.replace(**{"controller.acceleration_source": "differentiator"}),
            "measured requested, not available over the topic contract "
            "(JointState has no acceleration): using differentiator",
        )
    return cfg, ""


def point_index(t, i: int, stamp: int, lo: int = 0, hi: Optional[int] = None) -> int:
    """The reference point rule: index of the last point of times ``t[lo:hi]`` [ns] at or before
    ``stamp`` (``lo`` if none), searching forward from cursor ``i`` (from ``lo`` if the cursor is
    already past the stamp)."""
    if t[i] > stamp:
        i = lo
    last = (len(t) if hi is None else hi) - 1
    while i < last and t[i + 1] <= stamp:
        i += 1
    return i


class ReferenceBuffer:
    """The newest reference batch (point times [ns] on the node clock and y_d, ẏ_d, ÿ_d, y⃛_d),
    evaluated at a stamp: its last point at or before the stamp (point 0 if none), extrapolated
    to the stamp (:func:`~pneumatic_cascade.core.trajectory.extrapolate`)."""

    def __init__(self, lo_m: float = -math.inf, hi_m: float = math.inf):
        self.lo_m, self.hi_m = lo_m, hi_m
        self.clear()

    def clear(self) -> None:
        self.t, self.y, self.v, self.a, self.j = [0], [0.0], [0.0], [0.0], [0.0]
        self.i = 0
        self.end_ns = 0  # time of the last point
        self.have = False

    def check(self, t, y, v, a, j) -> str:
        """Why the batch is invalid ("" if it is valid)."""
        if not t:
            return "no trajectory point"
        lo, hi = self.lo_m, self.hi_m
        prev = t[0]
        for i, ti in enumerate(t):
            yd, vd, ad, jd = y[i], v[i], a[i], j[i]
            if not (lo <= yd <= hi):
                return f"point {i}: " + out_of_range("position", yd, lo, hi, "m")
            if not (vd - vd == 0.0 and ad - ad == 0.0 and jd - jd == 0.0):  # nan: missing
                return (
                    f"point {i}: non-finite or missing derivative "
                    f"(velocity {vd!r}, acceleration {ad!r}, jerk {jd!r})"
                )
            if ti < prev:
                return f"point {i}: time_from_start goes back by {(prev - ti) * 1e-9:g} s"
            prev = ti
        return ""

    def take(self, t, y, v, a, j) -> None:
        """Make a checked batch the newest."""
        self.t, self.y, self.v, self.a, self.j = t, y, v, a, j
        self.i = 0
        self.end_ns = t[-1]
        self.have = True

    def at(self, stamp: int, move: bool = True):
        """(y_d, ẏ_d, ÿ_d, y⃛_d) at ``stamp`` [ns]; ``move`` False keeps the cursor (look-ahead)."""
        i = point_index(self.t, self.i, stamp)
        if move:
            self.i = i
        return extrapolate(self.y[i], self.v[i], self.a[i], self.j[i], (stamp - self.t[i]) * 1e-9)


class ControlLoop:
    """The control step of the axis controller (see the module doc).

    ``steady_ns``: the steady clock [ns] (arrival times, fault ages); ``now_ns`` arguments are the
    node clock the stamps are on. ``topic_contract``: the inputs come over the topic contract
    (:func:`effective_config` applies); False offline, where the plant's true ÿ exists. Drive it
    with :meth:`joint_state`, :meth:`pressure` and
    :meth:`reference` per message, :meth:`compute` per sample and :meth:`supervise` per control
    tick; the offline callers use :meth:`law` directly.
    """

    def __init__(
        self,
        cfg: AxisConfig,
        steady_ns: Callable[[], int] = time.monotonic_ns,
        topic_contract: bool = True,
    ):
        self._steady_ns = steady_ns
        self._topic_contract = topic_contract
        self.ref = ReferenceBuffer()
        self.ctrl = None
        self.load(cfg)
        self.ctrl = make_controller(self.cfg)
        self.clear_inputs()
        self.reset_counters()
        self.activate()

    # ------------------------------------------------------------------ configuration
    def load(self, cfg: AxisConfig) -> None:
        """Take a (changed) config: limits, timeouts, compensator; gains through the law's
        ``configure`` (ramped), a new law if the kind changed."""
        self.cfg, self.note = effective_config(cfg) if self._topic_contract else (cfg, "")
        c = cfg.controller
        self.safe_u = c.safe_voltage_v
        self.sensor_timeout_ns = int(c.sensor_timeout_s * 1e9)
        self.ref_timeout_ns = int(c.reference_timeout_s * 1e9)
        L = cfg.cylinder.stroke_m
        tol = POSITION_TOLERANCE_FRACTION * L
        self.y_lo, self.y_hi = -tol, L + tol
        self.ref.lo_m, self.ref.hi_m = 0.0, L
        self.p_max = PRESSURE_LIMIT_FACTOR * cfg.gas.supply_pressure_pa
        # (re)built on every change: the first sample after it has no ÿ estimate
        self.comp = (
            DelayCompensator(max_gap_s=c.sensor_timeout_s, cfg=self.cfg)
            if c.delay_compensation
            else None
        )
        # full_state: the valve side latches a command at its next sample instant: one period
        # on, or more when the command is computed that late
        self.comp_full_ns = (
            int(round(1e9 / c.control_rate_hz))
            if c.delay_compensation and c.delay_compensation_mode == "full_state"
            else 0
        )
        self._comp_prev = 0
        self.comp_extra_ns = int(c.delay_compensation_extra_s * 1e9)
        self.comp_max_ns = min(int(c.delay_compensation_max_s * 1e9), self.sensor_timeout_ns)
        self.fe_limit_m = c.max_following_error_m
        if self.ctrl is not None:
            if cfg.simulation.controller != self.kind:
                self.ctrl = make_controller(self.cfg)
            else:
                self.ctrl.configure(self.cfg)
        self.kind = cfg.simulation.controller

    def activate(self) -> None:
        """Start (again) from a reset law; clears a latched trip."""
        self.ctrl.reset()
        if self.comp is not None:
            self.comp.reset()
        self.faulted = True  # the first valid sample is a recovery
        self.tripped = ""
        self.trip_stamp_ns = -1
        self.event = EV_NONE
        self.take_window()

    def clear_inputs(self) -> None:
        self._pend_stamp = [-1] * _SLOTS
        self._pend_mask = [0] * _SLOTS
        self._pend_y = [0.0] * _SLOTS
        self._pend_v = [0.0] * _SLOTS
        self._pend_p = ([0.0] * _SLOTS, [0.0] * _SLOTS)
        self.s_stamp = -1  # newest complete sample
        self.js_stamp = -1  # newest valid joint_states stamp
        self.s_y = self.s_v = self.s_p1 = self.s_p2 = 0.0
        self.s_arrival_ns = 0  # steady time it completed
        self.bad = dict.fromkeys(INPUTS, "")
        self.invalid_topic = ""  # the input of the newest invalid message
        self.ref.clear()
        self.faulted = True

    def reset_counters(self) -> None:
        self.n_samples = 0
        self.n_computed = 0
        self.n_safe = 0
        self.n_bad = 0
        self.ticks_without_sample = 0
        self._seen_arrival_ns = 0
        self.last_fault = ""
        self.last_fault_level = OK
        self.last_fault_ns = 0
        self.win_entry_stamp = [0] * FAULT_ENTRIES
        self.win_entry_text = [""] * FAULT_ENTRIES
        self.take_window()

    def take_window(self) -> None:
        """Start a new diagnostics window (safe-voltage count, worst level, fault entries)."""
        self.win_safe = 0
        self.win_level = OK
        self.win_entries = 0

    # ------------------------------------------------------------------ inputs
    def invalid(self, topic: str, why: str) -> int:
        """An invalid message on ``topic``: faulted until a valid one arrives; NEW_FAULT the first
        time (the caller then publishes the safe voltage at once)."""
        first = not self.bad[topic]
        self.bad[topic] = why
        self.invalid_topic = topic
        self.n_bad += 1
        return NEW_FAULT if first else NOTHING

    def _slot(self, stamp: int) -> int:
        st = self._pend_stamp
        for i in range(_SLOTS):
            if st[i] == stamp:
                return i
        i = st.index(min(st))
        st[i] = stamp
        self._pend_mask[i] = 0
        return i

    def _merged(self, i: int, bit: int) -> int:
        m = self._pend_mask[i] | bit
        self._pend_mask[i] = m
        if m != _ALL:
            return NOTHING
        self._pend_mask[i] = _ALL | _DONE
        stamp = self._pend_stamp[i]
        if stamp <= self.s_stamp:
            return NOTHING
        self.s_stamp = stamp
        self.s_y, self.s_v = self._pend_y[i], self._pend_v[i]
        self.s_p1, self.s_p2 = self._pend_p[0][i], self._pend_p[1][i]
        self.s_arrival_ns = self._steady_ns()
        self.n_samples += 1
        return NEW_SAMPLE

    def joint_state(self, stamp: int, npos: int, y: float, nvel: int, v: float) -> int:
        """A decoded ``joint_states`` message (position[0], velocity[0] and their counts)."""
        if npos < 1 or nvel < 1:
            return self.invalid("joint_states", "position[0] or velocity[0] missing")
        if not (self.y_lo <= y <= self.y_hi and -VELOCITY_LIMIT_M_S <= v <= VELOCITY_LIMIT_M_S):
            return self.invalid(
                "joint_states",
                out_of_range("position", y, self.y_lo, self.y_hi, "m")
                or out_of_range("velocity", v, -VELOCITY_LIMIT_M_S, VELOCITY_LIMIT_M_S, "m/s"),
            )
        self.bad["joint_states"] = ""
        if stamp > self.js_stamp:
            self.js_stamp = stamp
        i = self._slot(stamp)
        self._pend_y[i] = y
        self._pend_v[i] = v
        return self._merged(i, _JS)

    def pressure(self, chamber: int, stamp: int, p: float) -> int:
        """A decoded ``chamber<1|2>/pressure`` message (absolute Pa)."""
        topic = SENSOR_INPUTS[chamber]
        if not (0.0 < p <= self.p_max):
            return self.invalid(
                topic,
                out_of_range("pressure", p, 0.0, self.p_max, "Pa")
                or f"pressure {p!r} Pa is not above 0 Pa (absolute)",
            )
        self.bad[topic] = ""
        i = self._slot(stamp)
        self._pend_p[chamber - 1][i] = p
        return self._merged(i, _P1 if chamber == 1 else _P2)

    def reference(self, t, y, v, a, j) -> int:
        """A decoded ``reference`` batch: point times [ns] and values."""
        why = self.ref.check(t, y, v, a, j)
        if why:
            return self.invalid("reference", why)
        self.bad["reference"] = ""
        self.ref.take(t, y, v, a, j)
        return NOTHING

    # ------------------------------------------------------------------ control
    def fault_reason(self, now_ns: int) -> Optional[Tuple[int, str]]:
        """(level, text) of the first reason not to run the law on the newest sample, or None."""
        if self.tripped:
            return ERROR, self.tripped
        bad = self.bad
        for topic in INPUTS:
            if bad[topic]:
                return ERROR, f"{topic}: {bad[topic]}"
        age = now_ns - self.s_stamp
        if age > self.sensor_timeout_ns:
            return WARN, (
                f"sensor sample {age * 1e-6:.1f} ms old (> controller."
                f"sensor_timeout_s = {self.sensor_timeout_ns * 1e-9:g} s)"
            )
        if not self.ref.have:
            return WARN, "reference: none received yet"
        age = now_ns - self.ref.end_ns
        if age > self.ref_timeout_ns:
            return WARN, (
                f"reference ran out {age * 1e-6:.1f} ms ago (its last point; > "
                f"controller.reference_timeout_s = {self.ref_timeout_ns * 1e-9:g} s)"
            )
        return None

    def law(
        self,
        stamp: int,
        y: float,
        v: float,
        p1: float,
        p2: float,
        a: float,
        ref,
        ahead,
        tau_s: float,
        gap_s: Optional[float] = None,
    ) -> float:
        """The law's voltage [V] for one sample (stamp [ns], y, ẏ, p1, p2, measured ÿ) with the
        reference ``ref`` at the stamp and ``ahead`` at stamp + τ (used with delay compensation,
        ``gap_s`` to the previous sample from the stamps unless given). The first sample after a
        fault starts from a reset law (:attr:`event` = EV_RECOVERED)."""
        if self.faulted:
            self.recover()
        comp = self.comp
        if comp is None:
            return self.ctrl.update(y, v, p1, p2, a, ref[0], ref[1], ref[2], ref[3])
        if gap_s is None:
            gap_s = (stamp - self._comp_prev) * 1e-9
        self._comp_prev = stamp
        return comp.update(self.ctrl, y, v, p1, p2, a, gap_s, tau_s, ref, ahead)

    def recover(self) -> None:
        """Leave the fault state: the law and the compensator start from a reset state."""
        self.faulted = False
        self.ctrl.reset()
        if self.comp is not None:
            self.comp.reset()
        self.event = EV_RECOVERED

    def compute(self, now_ns: int) -> float:
        """The command for the newest complete sample at node time ``now_ns``: the law's voltage
        (:attr:`law_ran` True) or the safe voltage. :attr:`event` says what changed: EV_FAULT
        (entered a fault; :attr:`last_fault`), EV_RECOVERED, EV_TRIPPED."""
        self.event = EV_NONE
        stamp = self.s_stamp
        fault = self.fault_reason(now_ns)
        if fault is not None:
            self.law_ran = False
            self.enter_fault(fault, stamp)
            return self.safe_u
        ref = self.ref.at(stamp)
        if self.comp is None:
            u = self.law(stamp, self.s_y, self.s_v, self.s_p1, self.s_p2, 0.0, ref, ref, 0.0)
        else:
            # the command acts tau after the sample: its age now plus the transport after this
            tau = now_ns - stamp + self.comp_extra_ns
            full = self.comp_full_ns
            if full:  # latched at the first sample instant after the command arrives
                tau = full * max(1, -(-tau // full))
            if tau < 0:
                tau = 0
            elif tau > self.comp_max_ns:
                tau = self.comp_max_ns
            u = self.law(
                stamp,
                self.s_y,
                self.s_v,
                self.s_p1,
                self.s_p2,
                0.0,
                ref,
                self.ref.at(stamp + tau, False),
                tau * 1e-9,
            )
        lim = self.fe_limit_m
        if lim > 0.0 and not -lim <= self.ctrl.y_err <= lim:
            self.trip(stamp, lim)
            self.law_ran = False
            return self.safe_u
        self.law_ran = True
        self.n_computed += 1
        return u

    def trip(self, stamp: int, lim: float) -> None:
        """Latch the safe voltage for a following error beyond ``lim`` [m]."""
        self.tripped = (
            f"following error {self.ctrl.y_err * 1e3:.1f} mm beyond "
            f"controller.max_following_error_m = {lim:g} m (latched: deactivate "
            "and activate the controller to reset)"
        )
        self.trip_stamp_ns = stamp
        self.faulted = True  # its own event, not a fault entry's log line
        self.enter_fault((ERROR, self.tripped), stamp)
        self.event = EV_TRIPPED

    def enter_fault(self, fault, stamp: int) -> bool:
        """Count a safe-voltage command (``stamp``: the one it is published with); True on the
        transition into the fault (kept with its stamp for the diagnostics window)."""
        level, text = fault
        self.n_safe += 1
        self.win_safe += 1
        if level > self.win_level:
            self.win_level = level
        self.last_fault = text
        self.last_fault_level = level
        self.last_fault_ns = self._steady_ns()
        if self.faulted:
            return False
        self.faulted = True
        n = self.win_entries
        if n < FAULT_ENTRIES:
            self.win_entry_stamp[n] = stamp
            self.win_entry_text[n] = text
        self.win_entries = n + 1
        self.event = EV_FAULT
        return True

    # ------------------------------------------------------------------ control tick
    def needs_drain(self) -> bool:
        """Polled inputs to take at the tick: a sample whose pressures came after its
        joint_states, or no new sample since the last tick (keeps their fault state current)."""
        return self.js_stamp > self.s_stamp or self.s_arrival_ns <= self._seen_arrival_ns

    def supervise(self, steady_ns: int) -> Optional[Tuple[int, str]]:
        """The control tick without a new sample: the fault to publish the safe voltage for
        (an invalid sensor input, or no new sample for ``controller.sensor_timeout_s``), or None.
        Call once per tick, after any compute of that tick."""
        fault = None
        if self.s_arrival_ns <= self._seen_arrival_ns:
            self.ticks_without_sample += 1
            bad = self.bad
            for topic in SENSOR_INPUTS:
                if bad[topic]:
                    fault = (ERROR, f"{topic}: {bad[topic]}")
                    break
            if fault is None and steady_ns - self.s_arrival_ns > self.sensor_timeout_ns:
                if self.s_stamp < 0:
                    fault = (WARN, "no complete sensor sample yet (joint_states + both pressures)")
                else:
                    fault = (
                        WARN,
                        "no new sensor sample for "
                        f"{(steady_ns - self.s_arrival_ns) * 1e-6:.1f} ms "
                        "(> controller.sensor_timeout_s)",
                    )
        self._seen_arrival_ns = self.s_arrival_ns
        return fault
