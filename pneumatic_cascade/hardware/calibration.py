"""Calibration of a servo-pneumatic axis on any :class:`~.interface.HardwareInterface`, ROS-free
(``pneumatic-cascade calibrate``): the pressure transducers' zero, the valve's null voltage and
polarity, and the position sensor's ends, written as a ROS 2 params file.

The procedure is paced at a fixed cycle rate (sleeps to absolute deadlines; a late cycle
re-anchors the grid). Every step first checks that the axis is in a safe state (valve at null,
sensors inside the map's plausible ranges, the axis at rest) and raises
:class:`CalibrationRefused` with a one-line reason and what to do otherwise:

* ``safe-state`` (always first): the check alone, with the readings.
* ``pressure-zero``: supply off, chambers vented (both pressures within
  ``vent_tolerance_pa`` of ``gas.atmosphere_pressure_pa`` and steady): offset = mean reading -
  atmosphere per sensor; the corrected map shifts ``value_1_pa``/``value_2_pa`` by -offset.
* ``null-polarity``: supply on. Pulses ``null ± δ`` (δ doubled until the two pulses drift
  apart, at most ``probe_max_delta_v``) give the polarity and a bracket of the null, then a
  bisection on the sign of the drift finds the null voltage, the axis re-centred between
  evaluations. The *drift* is the valve's net flow from the chamber pressures and the motion,
  ``V1·dp1 - V2·dp2 + r·A·(p1 + p2)·dy`` (positive: chamber 1 fills, the piston is pushed
  towards +y): it has the sign of the valve opening whether friction holds the piston or not,
  and a piston coasting from a previous pulse does not fake it. Its sign in the ``null + δ``
  pulse is the polarity. An axis resting at an end (an off null drives it there) is first
  pulsed away from it; an excursion toward an end stops ``end_guard_frac`` of the stroke
  before it, and one that ends up there is refused.
* ``ends``: a slow move (``ends_delta_v`` from the null) to each end cap; the force
  ``A·(p1 - p2)`` in the direction of motion is kept below ``force_limit_n`` by returning to
  null whenever it is exceeded; an end is reached when the position has not moved for
  ``end_stop_s`` while driving and the force limit was reached. The corrected ``io_position``
  map puts the lower end at 0 m and the upper end at ``cylinder.stroke_m``.

The valve is at null when :func:`calibrate` returns or raises (also on Ctrl-C): the measured
null if the run found one, else ``valve.null_voltage_v``.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

from ..core.config import AxisConfig, ConfigError, io_unit
from .interface import CONFIG, CONNECTION, HardwareError, HardwareInterface
from .iomap import RegisterMap

STEPS = ("safe-state", "pressure-zero", "null-polarity", "ends")
#: Steps that need the supply pressure on (pressure-zero needs it off).
SUPPLY_ON_STEPS = ("null-polarity", "ends")


class CalibrationRefused(Exception):
    """A step refuses to run (or stops) because the axis is not in the state it needs; the
    message is one line: the reason and what to do."""

    def __init__(self, step: str, reason: str):
        super().__init__(f"{step}: {reason}")
        self.step, self.reason = step, reason


@dataclass(frozen=True)
class CalibrationSettings:
    """Limits and timing of the procedure (SI units)."""

    rate_hz: float = 250.0  # I/O cycle rate
    rest_window_s: float = 0.3  # the axis is at rest: position spread over this window ...
    rest_tolerance_m: float = 0.5e-3  # ... below this
    settle_timeout_s: float = 3.0  # longest wait for the axis to come to rest at null
    vent_tolerance_pa: float = 0.5e5  # vented: within this of the atmosphere
    steady_tolerance_pa: float = 3.0e3  # steady: pressure spread over the window below this
    zero_window_s: float = 0.5  # averaging window of pressure-zero
    probe_delta_v: float = 0.5  # first polarity probe |U - null|
    probe_max_delta_v: float = 2.0  # largest |U - nominal null| of any excursion
    probe_time_s: float = 1.0  # longest probe pulse
    probe_distance_frac: float = 0.05  # a probe pulse stops after this fraction of the stroke
    supply_rise_pa: float = 0.2e5  # supply on: a chamber rises this much in a probe pulse
    null_tolerance_v: float = 0.004  # bisection stops at this bracket width
    eval_time_s: float = 0.15  # one drift evaluation ...
    eval_settle_s: float = 0.02  # ... after this settling time
    centre_zone_frac: float = 0.2  # re-centre when |y - L/2| > this fraction of L
    end_guard_frac: float = 0.03  # no excursion closer to a nominal end than this fraction of L
    step_timeout_s: float = 30.0  # longest null-polarity / ends step
    ends_delta_v: float = 0.1  # |U - null| of the move to the ends
    force_limit_n: float = 80.0  # largest A·(p1 - p2) in the direction of the move
    end_stop_s: float = 0.3  # an end: no motion for this long while driving
    end_tolerance_m: float = 0.2e-3  # "no motion": position spread below this
    stroke_tolerance_frac: float = 0.2  # measured stroke vs cylinder.stroke_m

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"calibration setting '{f.name}' = {v!r}: must be a number > 0")
        if not 1.0 <= self.rate_hz <= 5000.0:
            raise ConfigError(
                f"calibration setting 'rate_hz' = {self.rate_hz!r}: must lie in [1, 5000] Hz"
            )


@dataclass
class StepResult:
    """One step: its measured values (display rows), the corrected config keys, its time."""

    name: str
    rows: List[Tuple[str, str]] = field(default_factory=list)
    keys: Dict[str, object] = field(default_factory=dict)
    duration_s: float = 0.0


@dataclass
class CalibrationResult:
    """Everything measured. ``keys``: the corrected config keys (``{"valve.polarity": -1,
    ...}``), ready for :meth:`AxisConfig.replace` and :func:`write_params`."""

    steps: List[StepResult] = field(default_factory=list)
    device: str = ""
    started: str = ""
    pressure1_offset_pa: Optional[float] = None
    pressure2_offset_pa: Optional[float] = None
    null_voltage_v: Optional[float] = None
    polarity: Optional[int] = None
    null_bracket_v: Optional[Tuple[float, float]] = None
    residual_drift_m_s: Optional[float] = None
    lower_end_m: Optional[float] = None  # in the input map's scale
    upper_end_m: Optional[float] = None
    stroke_m: Optional[float] = None  # measured
    rest_position_m: Optional[float] = None
    rest_pressures_pa: Optional[Tuple[float, float]] = None

    @property
    def keys(self) -> Dict[str, object]:
        out: Dict[str, object] = {}
        for s in self.steps:
            out.update(s.keys)
        return out

    def corrected(self, cfg: AxisConfig) -> AxisConfig:
        """``cfg`` with the corrected keys (validated)."""
        return cfg.replace(**self.keys)


# --------------------------------------------------------------------------- pacing
@dataclass
class Sample:
    t_s: float
    u_v: float
    y_m: float
    p1_pa: float
    p2_pa: float


class _Axis:
    """The hardware interface at a fixed cycle rate, with the map's plausibility check."""

    def __init__(self, hw, cfg: AxisConfig, s: CalibrationSettings, clock_ns, sleep):
        self.hw, self.cfg, self.s = hw, cfg, s
        self.clock_ns, self.sleep = clock_ns, sleep
        self.period_ns = int(round(1e9 / s.rate_hz))
        self.dt_s = self.period_ns * 1e-9
        self.next_ns: Optional[int] = None
        self.u_lo = max(cfg.valve.voltage_min_v, cfg.driver.clamp_min_v)
        self.u_hi = min(cfg.valve.voltage_max_v, cfg.driver.clamp_max_v)
        self.null_v = cfg.valve.null_voltage_v
        self.step = "safe-state"
        self.cycles = self.overruns = 0
        self.max_failed = cfg.driver.max_failed_cycles
        self.last: Optional[Sample] = None
        self.ranges = []
        for sec in ("io_position", "io_pressure1", "io_pressure2"):
            m, u = getattr(cfg, sec), io_unit(sec)
            self.ranges.append((sec, getattr(m, f"min_{u}"), getattr(m, f"max_{u}"), u))

    def cycle(self, u_v: float) -> Sample:
        u_v = min(max(u_v, self.u_lo), self.u_hi)
        now = self.clock_ns()
        if self.next_ns is None:
            self.next_ns = now
        elif now < self.next_ns:
            self.sleep((self.next_ns - now) * 1e-9)
        elif now - self.next_ns > self.period_ns:
            self.overruns += 1
            self.next_ns = now  # late: re-anchor the grid, never catch up
        self.next_ns += self.period_ns
        failed = 0
        while True:
            try:
                y, p1, p2 = self.hw.cycle(u_v)
                break
            except HardwareError as exc:
                failed += 1
                if exc.kind in (CONFIG,) or failed >= self.max_failed:
                    raise
                if exc.kind == CONNECTION:
                    self.sleep(self.dt_s)
        self.cycles += 1
        smp = Sample(self.clock_ns() * 1e-9, u_v, y, p1, p2)
        for (sec, lo, hi, u), val in zip(self.ranges, (y, p1, p2)):
            if not lo <= val <= hi:
                unit = {"m": "m", "pa": "Pa", "v": "V"}[u]
                raise CalibrationRefused(
                    self.step,
                    f"{sec} reads {val:.6g} {unit}, outside its plausible range [{lo:g}, {hi:g}] "
                    f"{unit} ({sec}.min_{u}/max_{u}): check the sensor, its wiring and the map",
                )
        self.last = smp
        return smp

    def hold(self, u_v: float, seconds: float) -> List[Sample]:
        n = max(1, int(round(seconds / self.dt_s)))
        return [self.cycle(u_v) for _ in range(n)]


def _spread(xs: Sequence[float]) -> float:
    return max(xs) - min(xs)


def _mean(xs: Sequence[float]) -> float:
    return sum(xs) / len(xs)


def _bar(p_pa: float) -> str:
    return f"{p_pa / 1e5:.3f} bar"


# --------------------------------------------------------------------------- the procedure
class _Procedure:
    def __init__(self, ax: _Axis, cfg: AxisConfig, s: CalibrationSettings, res):
        self.ax, self.cfg, self.s, self.res = ax, cfg, s, res
        c = cfg.cylinder
        self.L, self.A = c.stroke_m, c.area_m2
        self.V10, self.V20 = c.dead_volume_1_m3, c.dead_volume_2_m3
        self.r = cfg.gas.heat_ratio
        self.p_atm = cfg.gas.atmosphere_pressure_pa
        m = RegisterMap(cfg)
        q = [abs(k.gain) * k.quantum for k in m.inputs]  # 0 for float32 without a step
        self.q_y = max(q[0], 1e-6)  # one position count [m]
        self.q_p = max(q[1], q[2], 1.0)  # one pressure count [Pa]

    # ---------------------------------------------------------------- safe state
    def safe(self, step: str) -> Sample:
        """Valve at null, sensors plausible (every cycle), the axis at rest."""
        ax, s = self.ax, self.s
        ax.step = step
        n = max(2, int(round(s.rest_window_s / ax.dt_s)))
        win: List[Sample] = []
        t_end = None
        first = None
        while True:
            smp = ax.cycle(ax.null_v)
            first = first or smp
            t_end = t_end or smp.t_s + s.settle_timeout_s + s.rest_window_s
            win.append(smp)
            if len(win) > n:
                win.pop(0)
            if len(win) == n:
                spread = _spread([w.y_m for w in win])
                if spread <= s.rest_tolerance_m:
                    self.moved_m = smp.y_m - first.y_m
                    return smp
                if smp.t_s > t_end:
                    raise CalibrationRefused(
                        step,
                        f"the axis is not at rest with the valve at null {ax.null_v:.4g} V: "
                        f"{spread * 1e3:.2f} mm in the last {s.rest_window_s:g} s (after "
                        f"{s.settle_timeout_s:g} s; limit {s.rest_tolerance_m * 1e3:g} mm): stop "
                        "whatever moves it, or set valve.null_voltage_v nearer the real null",
                    )

    def step_safe_state(self) -> StepResult:
        smp = self.safe("safe-state")
        self.res.rest_position_m = smp.y_m
        self.res.rest_pressures_pa = (smp.p1_pa, smp.p2_pa)
        rows = [
            ("valve at null", f"{self.ax.null_v:.4f} V"),
            ("position", f"{smp.y_m * 1e3:.2f} mm"),
            ("p1, p2", f"{_bar(smp.p1_pa)}, {_bar(smp.p2_pa)} abs"),
        ]
        if abs(self.moved_m) > self.s.rest_tolerance_m:
            rows.append(("drift at null", f"{self.moved_m * 1e3:+.1f} mm before it came to rest"))
        return StepResult("safe-state", rows)

    # ---------------------------------------------------------------- pressure zero
    def step_pressure_zero(self) -> StepResult:
        step, s, ax = "pressure-zero", self.s, self.ax
        self.safe(step)
        win = ax.hold(ax.null_v, s.zero_window_s)
        p1 = [w.p1_pa for w in win]
        p2 = [w.p2_pa for w in win]
        m1, m2 = _mean(p1), _mean(p2)
        atm = self.p_atm
        if abs(m1 - atm) > s.vent_tolerance_pa or abs(m2 - atm) > s.vent_tolerance_pa:
            raise CalibrationRefused(
                step,
                f"the chambers are not vented: p1 = {_bar(m1)}, p2 = {_bar(m2)} abs, "
                f"atmosphere {_bar(atm)} (tolerance ±{_bar(s.vent_tolerance_pa)}): turn the "
                "supply off and exhaust both chambers, then run it again",
            )
        for name, ps in (("p1", p1), ("p2", p2)):
            if _spread(ps) > s.steady_tolerance_pa:
                raise CalibrationRefused(
                    step,
                    f"{name} is not steady: it spans {_spread(ps):.0f} Pa in {s.zero_window_s:g} "
                    f"s (limit {s.steady_tolerance_pa:g} Pa): wait until the chambers have "
                    "vented, then run it again",
                )
        o1, o2 = m1 - atm, m2 - atm
        self.res.pressure1_offset_pa, self.res.pressure2_offset_pa = o1, o2
        keys: Dict[str, object] = {}
        for sec, off in (("io_pressure1", o1), ("io_pressure2", o2)):
            m = getattr(self.cfg, sec)
            keys[f"{sec}.raw_1"] = m.raw_1
            keys[f"{sec}.raw_2"] = m.raw_2
            keys[f"{sec}.value_1_pa"] = round(m.value_1_pa - off, 1)
            keys[f"{sec}.value_2_pa"] = round(m.value_2_pa - off, 1)
        rows = [
            ("p1 at atmosphere", f"{m1:.0f} Pa -> offset {o1:+.0f} Pa"),
            ("p2 at atmosphere", f"{m2:.0f} Pa -> offset {o2:+.0f} Pa"),
        ]
        return StepResult(step, rows, keys)

    # ---------------------------------------------------------------- null / polarity
    def _volumes(self, y: float) -> Tuple[float, float]:
        y = min(max(y, 0.0), self.L)
        return self.V10 + self.A * y, self.V20 + self.A * (self.L - y)

    def _excursion(self, u_v: float, seconds: float, dist_m: float, settle_s: float = 0.0):
        """Hold ``u_v`` up to ``seconds`` (or until the axis moved ``dist_m``, or comes within
        the end guard moving toward that end). Returns (drift W [Pa m^3], noise floor of W,
        dy [m], largest pressure rise [Pa])."""
        ax, s = self.ax, self.s
        guard = s.end_guard_frac * self.L
        start = prev = ax.last
        wp = wy = 0.0
        rise = 0.0
        t_settle = start.t_s + settle_s
        t_end = start.t_s + seconds
        integ_start = None
        while True:
            smp = ax.cycle(u_v)
            rise = max(rise, smp.p1_pa - start.p1_pa, smp.p2_pa - start.p2_pa)
            if smp.t_s >= t_settle:
                if integ_start is None:
                    integ_start = prev
                v1, v2 = self._volumes(0.5 * (smp.y_m + prev.y_m))
                wp += v1 * (smp.p1_pa - prev.p1_pa) - v2 * (smp.p2_pa - prev.p2_pa)
                wy += (
                    self.r * self.A * 0.5 * (smp.p1_pa + prev.p1_pa + smp.p2_pa + prev.p2_pa)
                ) * (smp.y_m - prev.y_m)
            prev = smp
            dy = smp.y_m - start.y_m
            if smp.t_s >= t_end or abs(dy) >= dist_m:
                break
            dy_last = smp.y_m - (integ_start or start).y_m
            into = 3.0 * self.q_y  # moving toward an end by more than the sensor's steps
            if (smp.y_m < guard and dy_last < -into) or (
                smp.y_m > self.L - guard and dy_last > into
            ):
                break
        a = integ_start or start
        moved = abs(prev.y_m - a.y_m) >= 3 * self.q_y
        w = wp + (wy if moved else 0.0)
        v1, v2 = self._volumes(prev.y_m)
        floor = 3.0 * (2.0 * (v1 + v2) * self.q_p) + (
            3.0 * self.r * self.A * (prev.p1_pa + prev.p2_pa) * self.q_y if moved else 0.0
        )
        return w, floor, prev.y_m - start.y_m, rise

    def _recentre(self, step: str, u_up: float, u_down: float, t_stop: float) -> None:
        """Back to mid-stroke with the bracket voltages if |y - L/2| exceeds the centre zone."""
        ax, s, mid = self.ax, self.s, 0.5 * self.L
        y = ax.last.y_m
        if abs(y - mid) <= s.centre_zone_frac * self.L:
            return
        up = y < mid
        t_end = ax.last.t_s + max(2.0, 20.0 * self.L)
        while (ax.last.y_m < mid) == up:
            ax.cycle(u_up if up else u_down)
            if ax.last.t_s > min(t_end, t_stop):
                raise CalibrationRefused(
                    step,
                    f"cannot bring the axis back to mid-stroke (at {ax.last.y_m * 1e3:.1f} mm): "
                    "check the supply and that nothing blocks the piston",
                )
        ax.cycle(ax.null_v)

    def step_null_polarity(self) -> StepResult:
        step, s, ax = "null-polarity", self.s, self.ax
        self.safe(step)
        t0 = ax.last.t_s
        t_stop = t0 + s.step_timeout_s
        u_nom = self.cfg.valve.null_voltage_v
        dist = s.probe_distance_frac * self.L
        delta = min(s.probe_delta_v, s.probe_max_delta_v)
        supply = False
        polarity = 0
        tries = 0
        rows: List[Tuple[str, str]] = []
        while True:
            tries += 1
            wp, fp, dyp, rp = self._excursion(u_nom + delta, s.probe_time_s, dist, 0.01)
            wm, fm, dym, rm = self._excursion(u_nom - delta, s.probe_time_s, dist, 0.01)
            supply = supply or max(rp, rm) >= s.supply_rise_pa
            if not supply:
                last = ax.last
                raise CalibrationRefused(
                    step,
                    f"no supply pressure: with the valve at {u_nom:.3g} ± {delta:.3g} V no chamber "
                    f"pressure rose by {_bar(s.supply_rise_pa)} (p1 = {_bar(last.p1_pa)}, "
                    f"p2 = {_bar(last.p2_pa)} abs): turn the supply on",
                )
            sp = (wp > fp) - (wp < -fp)
            sm = (wm > fm) - (wm < -fm)
            if sp and sp == -sm:
                polarity = sp
                rows.append(("probe", f"±{delta:.3g} V: drift {sp:+d} / {sm:+d}"))
                rows.append(("motion at null + δ", f"{dyp * 1e3:+.1f} mm"))
                break
            if ax.last.t_s > t_stop or tries >= 8:
                raise CalibrationRefused(
                    step,
                    f"no voltage within ±{delta:.3g} V of {u_nom:.4g} V drives the axis both ways "
                    f"(drift signs {sp:+d} at +, {sm:+d} at -; motion {dyp * 1e3:+.1f} / "
                    f"{dym * 1e3:+.1f} mm): the null is further off, or the piston is blocked "
                    "or at an end",
                )
            if sp and sp == sm:  # both on one side of the null: wider
                delta = min(2.0 * delta, s.probe_max_delta_v)
        # bracket: u_up drives +y, u_down drives -y
        u_up, u_down = u_nom + polarity * delta, u_nom - polarity * delta
        lo, hi = u_down, u_up  # drift(lo) < 0 < drift(hi)
        evals = 0
        while abs(hi - lo) > s.null_tolerance_v:
            if ax.last.t_s > t_stop:
                raise CalibrationRefused(
                    step, f"no null within {s.step_timeout_s:g} s (bracket {lo:.4f}..{hi:.4f} V)"
                )
            self._recentre(step, u_up, u_down, t_stop)
            mid = 0.5 * (lo + hi)
            w, floor, _dy, _r = self._excursion(mid, s.eval_time_s, dist, s.eval_settle_s)
            evals += 1
            if w > 0:
                hi = mid
            else:
                lo = mid
        null_v = 0.5 * (lo + hi)
        self._recentre(step, u_up, u_down, t_stop)
        ax.null_v = null_v
        win = ax.hold(null_v, max(0.3, s.rest_window_s))
        drift = (win[-1].y_m - win[0].y_m) / max(win[-1].t_s - win[0].t_s, 1e-9)
        guard = s.end_guard_frac * self.L
        y = ax.last.y_m
        if not guard <= y <= self.L - guard:
            raise CalibrationRefused(
                step, f"the axis ended near an end ({y * 1e3:.1f} mm): run it again from mid-stroke"
            )
        r = self.res
        r.null_voltage_v, r.polarity = null_v, int(polarity)
        r.null_bracket_v, r.residual_drift_m_s = (min(lo, hi), max(lo, hi)), drift
        rows += [
            ("polarity", f"{polarity:+d}"),
            ("null voltage", f"{null_v:.4f} V (nominal {u_nom:.4f} V, {evals} evaluations)"),
            ("drift at the null", f"{drift * 1e3:+.2f} mm/s"),
        ]
        keys = {"valve.null_voltage_v": round(null_v, 5), "valve.polarity": int(polarity)}
        return StepResult(step, rows, keys)

    # ---------------------------------------------------------------- ends
    def _to_end(self, step: str, direction: int, t_stop: float) -> float:
        """Move toward the lower (-1) or upper (+1) end cap; the end position [m]."""
        ax, s = self.ax, self.s
        pol = self.res.polarity if self.res.polarity is not None else self.cfg.valve.polarity
        u_open = ax.null_v + pol * direction * s.ends_delta_v
        n = max(2, int(round(s.end_stop_s / ax.dt_s)))
        win: List[Tuple[float, bool]] = []
        start = ax.last.y_m
        limited = False
        limit_hit_t = -math.inf
        while True:
            smp = ax.last
            force = direction * self.A * (smp.p1_pa - smp.p2_pa)
            if force >= s.force_limit_n:
                limited = True
                limit_hit_t = smp.t_s
            elif force < 0.9 * s.force_limit_n:
                limited = False
            smp = ax.cycle(ax.null_v if limited else u_open)
            win.append((smp.y_m, smp.t_s - limit_hit_t <= s.end_stop_s))
            if len(win) > n:
                win.pop(0)
            if (
                len(win) == n
                and _spread([w[0] for w in win]) <= s.end_tolerance_m
                and any(w[1] for w in win)
            ):
                return _mean([w[0] for w in win])
            wrong = -direction * (smp.y_m - start)
            if wrong > max(0.02 * self.L, 5e-3):
                raise CalibrationRefused(
                    step,
                    f"the axis moves the wrong way ({wrong * 1e3:.1f} mm) with the valve at "
                    f"{u_open:.4f} V: the null voltage or the polarity is off; run null-polarity",
                )
            if smp.t_s > t_stop:
                raise CalibrationRefused(
                    step,
                    f"no end cap reached within {s.step_timeout_s:g} s (at {smp.y_m * 1e3:.1f} mm)"
                    ": check the supply; raise ends_delta_v for a slow axis",
                )

    def step_ends(self) -> StepResult:
        step, s, ax = "ends", self.s, self.ax
        self.safe(step)
        t_stop = ax.last.t_s + s.step_timeout_s
        y_lo = self._to_end(step, -1, t_stop)
        y_hi = self._to_end(step, +1, t_stop)
        ax.hold(ax.null_v, 0.05)
        stroke = y_hi - y_lo
        L = self.L
        if abs(stroke - L) > s.stroke_tolerance_frac * L:
            raise CalibrationRefused(
                step,
                f"measured stroke {stroke * 1e3:.1f} mm (ends at {y_lo * 1e3:.1f} and "
                f"{y_hi * 1e3:.1f} mm) differs from cylinder.stroke_m = {L:g} m by more than "
                f"{s.stroke_tolerance_frac:.0%}: something blocks the piston, or the map or "
                "cylinder.stroke_m is wrong",
            )
        m = self.cfg.io_position
        keys: Dict[str, object] = {
            "io_position.raw_1": m.raw_1,
            "io_position.raw_2": m.raw_2,
            "io_position.value_1_m": round(L * (m.value_1_m - y_lo) / stroke, 7),
            "io_position.value_2_m": round(L * (m.value_2_m - y_lo) / stroke, 7),
        }
        if not (m.min_m < 0.0 and m.max_m > L):
            keys["io_position.min_m"] = -0.01 * L
            keys["io_position.max_m"] = 1.01 * L
        r = self.res
        r.lower_end_m, r.upper_end_m, r.stroke_m = y_lo, y_hi, stroke
        rows = [
            ("lower end", f"{y_lo * 1e3:.2f} mm (input map)"),
            ("upper end", f"{y_hi * 1e3:.2f} mm (input map)"),
            ("stroke", f"{stroke * 1e3:.2f} mm (cylinder.stroke_m {L * 1e3:g} mm)"),
        ]
        return StepResult(step, rows, keys)


def parse_steps(text: str) -> Tuple[str, ...]:
    """``"pressure-zero,ends"`` -> the steps in procedure order, safe-state first."""
    names = [t.strip() for t in text.split(",") if t.strip()]
    for n in names:
        if n not in STEPS:
            raise ConfigError(f"calibrate: unknown step '{n}': one of {', '.join(STEPS)}")
    return tuple(n for n in STEPS if n in names or n == "safe-state")


def calibrate(
    hw: HardwareInterface,
    cfg: AxisConfig,
    steps: Sequence[str] = STEPS,
    settings: Optional[CalibrationSettings] = None,
    clock_ns: Callable[[], int] = time.monotonic_ns,
    sleep: Callable[[float], None] = time.sleep,
    before_step: Optional[Callable[[str], None]] = None,
    on_step: Optional[Callable[[StepResult], None]] = None,
) -> CalibrationResult:
    """Run ``steps`` (procedure order, safe-state always first) on the open interface ``hw``
    for the nominal config ``cfg``. ``before_step(name)``: called before each step (e.g. to
    ask the operator to switch the supply); ``on_step(result)``: after each. Raises
    :class:`CalibrationRefused`, :class:`~.interface.HardwareError`; the valve is at null
    afterwards in every case."""
    s = settings or CalibrationSettings()
    order = parse_steps(",".join(steps))
    res = CalibrationResult(
        device=getattr(hw, "description", "hardware"),
        started=_dt.datetime.now().astimezone().isoformat(timespec="seconds"),
    )
    ax = _Axis(hw, cfg, s, clock_ns, sleep)
    proc = _Procedure(ax, cfg, s, res)
    try:
        for name in order:
            if before_step is not None:
                before_step(name)
            t0 = clock_ns()
            out = getattr(proc, "step_" + name.replace("-", "_"))()
            out.duration_s = (clock_ns() - t0) * 1e-9
            res.steps.append(out)
            if on_step is not None:
                on_step(out)
    finally:
        try:
            hw.write(ax.null_v)
        except Exception:  # noqa: BLE001 - nothing more to do; the device's own watchdog holds
            pass
    return res


# --------------------------------------------------------------------------- params file
def params_yaml(res: CalibrationResult) -> str:
    """The corrected keys as a ROS 2 params file (``/**: ros__parameters: ...``) with a
    comment header of when and what was measured."""
    head = [
        f"# Axis calibration by pneumatic-cascade calibrate, {res.started}",
        f"# device: {res.device}",
        f"# steps: {', '.join(s.name for s in res.steps)}",
    ]
    for st in res.steps:
        for label, val in st.rows:
            head.append(f"#   {st.name}: {label}: {val}")
    head.append("# Load it after the axis files and the register map (--config ... FILE).")
    from ..core.config import params_yaml as keys_yaml

    return "\n".join(head) + "\n" + keys_yaml(res.keys)


def write_params(res: CalibrationResult, path) -> Path:
    """Write :func:`params_yaml` to ``path``; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(params_yaml(res))
    return path
