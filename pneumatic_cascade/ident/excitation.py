"""Open-loop valve excitation for identifying the valve map: a controller kind
(``simulation.controller = excitation``) with the interface of
:class:`~pneumatic_cascade.core.controller.CascadeController`, so it runs as the one commander of
``valve_command`` in the controller node, offline and in ``replay``.

The voltage is ``U = U0 + polarity·d·m·U_full`` (``U0`` = ``valve.null_voltage_v``, ``U_full`` =
``valve.full_opening_v``): the programme (:func:`valve_program`) gives the opening fraction ``m``
and the drive direction ``d`` (+1: towards +y, it fills chamber 1) as a function of the number of
samples the controller computed since it was built (:meth:`ExcitationController.restart`; a
fault of the loop pauses it, :meth:`~ExcitationController.reset` keeps the position); two guards
act on the measured state:

* stroke: the predicted position ``y + τ ẏ`` (τ = :data:`GUARD_HORIZON_S`) must stay in the band
  ``y_d ± BAND_FRACTION·L`` (kept :data:`EDGE_FRACTION`·L off the ends);
* pressure: ``d·(p1 - p2)`` must stay below a limit (``HOLD_PRESSURE_FRACTION`` resp.
  ``MOVE_PRESSURE_FRACTION`` of ``p_s - p_atm``).

Phases: ``NULL`` (valve at U0); ``STEP``, a small step of fixed direction with the piston held by
static friction (blocked chambers: pure fill and exhaust, for the dead zone and the null offset), a
guard nulls it; ``DRIVE``, a larger opening that moves the piston, reversed by either guard (the
stroke guard wins: beyond the band at the pressure limit the valve holds U0). Same samples, same
state: same voltages, so ``replay --check`` reproduces a run. Per sample: plain floats.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Tuple

from ..core.config import AxisConfig
from ..core.controller import _LiveConfig
from ..core.valve import ValveModel

__all__ = [
    "ExcitationController",
    "ProgramSegment",
    "valve_program",
    "program_duration_s",
    "NULL",
    "STEP",
    "DRIVE",
]

#: Phase kinds of a programme segment.
NULL, STEP, DRIVE = 0, 1, 2
PHASE_NAMES = ("null", "step", "drive")

#: Half-width of the stroke guard's band around y_d, fraction of the stroke.
BAND_FRACTION = 0.1
#: The band keeps this fraction of the stroke off either end.
EDGE_FRACTION = 0.1
#: Horizon of the stroke guard's prediction y + τ ẏ [s] (the piston's stopping time, roughly).
GUARD_HORIZON_S = 0.05
#: STEP: |p1 - p2| limit, fraction of p_s - p_atm (5 %: 0.3 bar, 12.6 N on the paper's
#: 4.19 cm², below the break-away force of a cylinder's seals).
HOLD_PRESSURE_FRACTION = 0.05
#: DRIVE: |p1 - p2| limit, fraction of p_s - p_atm (the force the load sees at most).
MOVE_PRESSURE_FRACTION = 0.5
#: STEP openings, fractions of valve.full_opening_v: each + then -, around the null.
SMALL_STEPS = (0.01, 0.02, 0.03, 0.05, 0.07, 0.1, 0.14, 0.2)
SMALL_STEP_S = 0.3
SMALL_REST_S = 0.2
#: DRIVE openings, fractions of valve.full_opening_v, LARGE_STEP_S each.
LARGE_STEPS = (0.1, 0.2, 0.3, 0.45, 0.6)
LARGE_STEP_S = 2.0
#: Null before the first step, between the phases, after the last step [s].
LEAD_S = 0.5
GAP_S = 0.5
TAIL_S = 1.0


class ProgramSegment(NamedTuple):
    """One segment of the excitation programme: time since reset [s], phase kind, opening fraction
    of ``valve.full_opening_v`` and direction (+1 towards +y, -1, 0 for DRIVE: set by the
    guards)."""

    t0_s: float
    t1_s: float
    kind: int
    fraction: float
    direction: float


def valve_program(cfg: AxisConfig) -> Tuple[ProgramSegment, ...]:
    """The excitation programme (times from the module constants; rounded to whole samples of
    ``controller.control_rate_hz``)."""
    dt = 1.0 / cfg.controller.control_rate_hz
    parts = [(LEAD_S, NULL, 0.0, 0.0)]
    for m in SMALL_STEPS:
        for d in (1.0, -1.0):
            parts += [(SMALL_STEP_S, STEP, m, d), (SMALL_REST_S, NULL, 0.0, 0.0)]
    parts.append((GAP_S, NULL, 0.0, 0.0))
    parts += [(LARGE_STEP_S, DRIVE, m, 0.0) for m in LARGE_STEPS]
    parts.append((TAIL_S, NULL, 0.0, 0.0))
    out, k = [], 0
    for length_s, kind, m, d in parts:
        n = int(round(length_s / dt))
        out.append(ProgramSegment(k * dt, (k + n) * dt, kind, m, d))
        k += n
    return tuple(out)


def program_duration_s(cfg: AxisConfig) -> float:
    """Length of the programme [s]; the valve holds the null afterwards."""
    return valve_program(cfg)[-1].t1_s


class ExcitationController(_LiveConfig):
    """The excitation programme with its guards behind the controller interface.

    :meth:`update` returns the valve voltage [V]; ``y_err``/``v_err`` are ``y - y_d`` and
    ``ẏ - ẏ_d`` (the following-error trip of the loop is the backstop of the stroke guard);
    ``opening`` is the signed opening fraction after the guards; ``stroke_guard`` /
    ``pressure_guard`` say whether a guard acted this sample, ``n_stroke_guard`` /
    ``n_pressure_guard`` count the samples since reset; ``phase`` is the segment kind.
    """

    GAINS = ()

    def __init__(self, cfg: AxisConfig):
        self._init_config(cfg)
        self.restart()

    def _gains(self, cfg: AxisConfig) -> tuple:
        return ()

    def _load(self, cfg: AxisConfig) -> None:
        v, g, c, k = cfg.valve, cfg.gas, cfg.cylinder, cfg.controller
        self.valve = ValveModel(cfg)  # the delay compensator's prediction uses it
        self.program = valve_program(cfg)
        rate = k.control_rate_hz
        self._ends = tuple(int(round(s.t1_s * rate)) for s in self.program)
        self._kinds = tuple(s.kind for s in self.program)
        self._fracs = tuple(s.fraction for s in self.program)
        self._dirs = tuple(s.direction for s in self.program)
        self._n_seg = len(self.program)
        self.u0 = v.null_voltage_v
        self.u_full = v.full_opening_v
        self.polarity = float(v.polarity)
        self.u_min, self.u_max = v.voltage_min_v, v.voltage_max_v
        L = c.stroke_m
        self.band = BAND_FRACTION * L
        self.edge_lo, self.edge_hi = EDGE_FRACTION * L, (1.0 - EDGE_FRACTION) * L
        span = g.supply_pressure_pa - g.atmosphere_pressure_pa
        self.dp_hold = HOLD_PRESSURE_FRACTION * span
        self.dp_move = MOVE_PRESSURE_FRACTION * span
        self.safe_voltage = k.safe_voltage_v

    def restart(self) -> None:
        """Start the programme from its beginning (construction does; :meth:`reset` does not)."""
        self.k = 0  # samples computed
        self._i = 0  # programme segment
        self.reset()

    def reset(self) -> None:
        """Clear the state of the last sample, keep the programme position: the control loop
        resets its law on every recovery from a fault (a sample late on a loaded machine), and
        the programme pauses through the fault instead of starting again."""
        self._sync_reset()
        self.direction = 0.0
        self.phase = NULL
        self.y_err = self.v_err = 0.0
        self.opening = 0.0
        self.voltage = self.safe_voltage
        self.saturated = False
        self.fault = False
        self.prediction_s = 0.0
        self.stroke_guard = self.pressure_guard = False
        self.n_stroke_guard = self.n_pressure_guard = 0

    def update(self, y, v, p1, p2, a_meas, yd, vd, ad, jd) -> float:
        """One sample: y [m], ẏ [m/s], p1, p2 [Pa abs], (ÿ unused), reference y_d [m] (the band
        centre), ẏ_d, ÿ_d, y⃛_d. Returns U [V]; NaN/inf input: the safe voltage, :attr:`fault`."""
        if self.ramp.left or self._staged is not self._taken:
            self._sync()
        if not math.isfinite(y + v + p1 + p2 + yd + vd + ad + jd):
            self.fault, self.saturated, self.voltage = True, False, self.safe_voltage
            return self.safe_voltage
        self.fault = False
        k = self.k
        self.k = k + 1
        i = self._i
        while i < self._n_seg and k >= self._ends[i]:
            i += 1
        self._i = i
        kind = self._kinds[i] if i < self._n_seg else NULL
        y_pred = y + GUARD_HORIZON_S * v
        hi = yd + self.band
        if hi > self.edge_hi:
            hi = self.edge_hi
        lo = yd - self.band
        if lo < self.edge_lo:
            lo = self.edge_lo
        dp = p1 - p2
        stroke = pressure = False
        d = 0.0
        if kind == STEP:
            d = self._dirs[i]
            if (d > 0.0 and y_pred > hi) or (d < 0.0 and y_pred < lo):
                d, stroke = 0.0, True
            elif d * dp > self.dp_hold:
                d, pressure = 0.0, True
        elif kind == DRIVE:
            d = self.direction
            if d == 0.0:  # the first DRIVE sample: towards the side with more room
                d = 1.0 if y_pred <= yd else -1.0
            if y_pred > hi:
                stroke, d = d > 0.0, -1.0
            elif y_pred < lo:
                stroke, d = d < 0.0, 1.0
            if d * dp > self.dp_move:
                pressure = True
                if y_pred > hi or y_pred < lo:
                    self.direction = d
                    d = 0.0  # beyond the band: hold the force that brings it back
                else:
                    d = -d
            if d != 0.0:
                self.direction = d
        self.phase = kind
        self.stroke_guard, self.pressure_guard = stroke, pressure
        if stroke:
            self.n_stroke_guard += 1
        if pressure:
            self.n_pressure_guard += 1
        opening = d * self._fracs[i] if i < self._n_seg else 0.0
        u = self.u0 + self.polarity * opening * self.u_full
        sat = False
        if u > self.u_max:
            u, sat = self.u_max, True
        elif u < self.u_min:
            u, sat = self.u_min, True
        self.y_err, self.v_err = y - yd, v - vd
        self.opening, self.voltage, self.saturated = opening, u, sat
        return u

    def signals(self):
        """Signals in :data:`~pneumatic_cascade.core.controller.SIGNAL_NAMES` order; those of
        the cascade law that do not exist here are 0."""
        return (
            self.y_err,
            self.v_err,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            self.opening,
            self.voltage,
            1.0 if self.saturated else 0.0,
            self.prediction_s,
        )
