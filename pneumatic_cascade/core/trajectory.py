"""Reference trajectories for the pneumatic axis: y_d and its first three derivatives.

The cascade controller (docs/MODEL.md §2.5, §2.8) needs, at every control tick, the desired position
``y_d`` [m] and its derivatives ``dy_d`` [m/s], ``d2y_d`` [m/s^2] and ``d3y_d`` [m/s^3]; the third
one
enters the desired pressure-difference rate ``dp_Δd/dt``. Every trajectory here is therefore at
least
C3 (position, velocity, acceleration and jerk continuous), and its derivatives are the exact
analytic
ones, not finite differences.

Coordinates (docs/MODEL.md §1): ``y`` is the absolute piston position in ``[0, L]`` (``L`` = stroke,
1 m by default); the paper's reference is ``y_d(t) = L/2 + 0.45 sin(2 t)``. Time ``t`` [s] is
measured
from the start of the trajectory. For ``t < 0`` (not started yet) every trajectory rests at its
``t = 0`` position with zero derivatives.

Kinds:

* :class:`Sinusoid` -- ``center + amplitude sin(omega t + phase)``, optionally with a C3 soft start
  (docs/MODEL.md §5.1 "Start-up": from rest the bare paper sinusoid demands 0.9 m/s at t = 0) and
  optionally blended from the axis' current position.
* :class:`PointToPoint` -- C3 7th-order ("minimum snap"-style) moves through one or more waypoints,
  with dwell times, holding the last waypoint afterwards.
* :class:`FilteredStep` -- a step through a 4th-order critically damped low-pass ``1/(tau s +
1)^4``.
* :class:`VelocityPasses` -- constant-velocity passes in both directions at a range of speeds
  and lengths (friction identification), C3 velocity ramps.

:func:`make_trajectory` builds one from a parameter dict (ROS parameters, YAML);
:func:`check_feasible`
refuses trajectories that leave the stroke or exceed the axis' velocity / acceleration limits.

The evaluation path (:meth:`Trajectory.sample`) is pure Python on plain floats using only
:mod:`math`; it allocates nothing but the returned 4-tuple, so it can run at every 1 ms tick.
This module imports no ROS package and no numpy.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from math import cos, exp, sin, sqrt
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple, Union

__all__ = [
    "TrajectoryError",
    "Trajectory",
    "Sinusoid",
    "PointToPoint",
    "FilteredStep",
    "VelocityPasses",
    "smoothstep7",
    "make_trajectory",
    "check_feasible",
    "TRAJECTORY_TYPES",
    "PAPER_AMPLITUDE_M",
    "PAPER_OMEGA_RAD_S",
]

Sample = Tuple[float, float, float, float]

_INF = math.inf

#: Amplitude of the seed paper's reference sinusoid [m] (docs/MODEL.md §1.2).
PAPER_AMPLITUDE_M = 0.45
#: Angular frequency of the seed paper's reference sinusoid [rad/s] (docs/MODEL.md §1.2).
PAPER_OMEGA_RAD_S = 2.0


def extrapolate(yd: float, vd: float, ad: float, jd: float, dt: float):
    """Reference ``dt`` [s] after the point (y_d [m], ẏ_d [m/s], ÿ_d [m/s²], y⃛_d [m/s³]) by Taylor
    expansion with constant jerk: exact for a cubic, about 1 µm for 0.5 ms of the paper's
    sinusoid. The one formula the controller node, the offline loop's delay compensation and the
    bag replay use (so a replay reproduces the node bit for bit)."""
    return (
        yd + dt * (vd + dt * (0.5 * ad + dt * (jd / 6.0))),
        vd + dt * (ad + dt * 0.5 * jd),
        ad + dt * jd,
        jd,
    )


class TrajectoryError(ValueError):
    """Infeasible or invalid trajectory; the message names the parameter and the bad value."""


# --------------------------------------------------------------------------------------------------
# Validation helpers (construction time only, never in the evaluation path)
# --------------------------------------------------------------------------------------------------


def _real(name: str, value: Any) -> float:
    """``value`` as a finite float, else TrajectoryError naming ``name``."""
    if isinstance(value, (bool, str, bytes)) or not hasattr(value, "__float__"):
        raise TrajectoryError(f"{name} = {value!r} is not a number")
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise TrajectoryError(f"{name} = {value!r} is not a number") from exc
    if not math.isfinite(v):
        raise TrajectoryError(f"{name} = {v!r} is not finite")
    return v


def _is_seq(value: Any) -> bool:
    """A list-like of values (list, tuple, numpy array), not a string."""
    return (
        not isinstance(value, (str, bytes))
        and hasattr(value, "__len__")
        and hasattr(value, "__iter__")
    )


def _positive(name: str, value: Any) -> float:
    v = _real(name, value)
    if v <= 0.0:
        raise TrajectoryError(f"{name} = {v!r} must be > 0")
    return v


def _non_negative(name: str, value: Any) -> float:
    v = _real(name, value)
    if v < 0.0:
        raise TrajectoryError(f"{name} = {v!r} must be >= 0")
    return v


def _per_item(name: str, value: Any, n: int, check) -> Tuple[float, ...]:
    """A scalar (repeated ``n`` times) or a sequence of length ``n``, each item checked."""
    if _is_seq(value):
        if len(value) != n:
            raise TrajectoryError(
                f"{name} = {list(value)!r} has {len(value)} entries, expected 1 value or {n}"
            )
        return tuple(check(f"{name}[{i}]", v) for i, v in enumerate(value))
    return (check(name, value),) * n


def _check_time(t: float) -> None:
    """Called only on the slow path of ``sample`` (t < 0, NaN or inf)."""
    if t != t:
        raise TrajectoryError("t = nan s is not a valid time")


# --------------------------------------------------------------------------------------------------
# The 7th-order smoothstep S(x) = 35x^4 - 84x^5 + 70x^6 - 20x^7 (C3: S', S'', S''' vanish at 0 and
# 1)
# --------------------------------------------------------------------------------------------------


def smoothstep7(x: float) -> Sample:
    """7th-order 0-1 polynomial ``S(x) = 35x^4 - 84x^5 + 70x^6 - 20x^7`` and ``dS/dx .. d3S/dx3``.

    ``x`` is dimensionless and clamped to [0, 1]. With ``u = x (1 - x)``:
    ``S' = 140 u^3``, ``S'' = 420 u^2 (1 - 2x)``, ``S''' = 840 u (1 - 5u)``; all three vanish at
    x = 0 and x = 1, which is what makes a trajectory built on S C3-continuous at its junctions.
    (The evaluation paths of the classes below inline the same formulas.)
    """
    if x <= 0.0:
        return (0.0, 0.0, 0.0, 0.0)
    if x >= 1.0:
        return (1.0, 0.0, 0.0, 0.0)
    u = x * (1.0 - x)
    return (
        x * x * x * x * (35.0 + x * (-84.0 + x * (70.0 - 20.0 * x))),
        140.0 * u * u * u,
        420.0 * u * u * (1.0 - 2.0 * x),
        840.0 * u * (1.0 - 5.0 * u),
    )


#: max |S'| (at x = 1/2), max |S''| (at u = x(1-x) = 1/5), max |S'''| (at x = 1/2).
_S1_MAX = 140.0 / 64.0
_S2_MAX = 420.0 * 0.04 * sqrt(0.2)
_S3_MAX = 840.0 * 0.25 * 0.25


# --------------------------------------------------------------------------------------------------
# Base class
# --------------------------------------------------------------------------------------------------


class Trajectory:
    """A reference ``y_d(t)`` with three analytic derivatives.

    Attributes:
        duration_s: time [s] after which the trajectory is at rest at its final value for good
            (``math.inf`` for periodic trajectories).
    """

    __slots__ = ("duration_s",)

    duration_s: float

    def sample(self, t: float) -> Sample:
        """``(y_d [m], dy_d [m/s], d2y_d [m/s^2], d3y_d [m/s^3])`` at time ``t`` [s] since start.

        Analytic values. For ``t < 0`` the reference rests at its ``t = 0`` position with zero
        derivatives; ``t = nan`` raises :class:`TrajectoryError`.
        """
        raise NotImplementedError

    def bounds(self) -> Dict[str, float]:
        """Extremes over all ``t >= 0``.

        Keys: ``'y_min'``, ``'y_max'`` [m] (signed position extremes), ``'v_max'`` [m/s],
        ``'a_max'`` [m/s^2], ``'j_max'`` [m/s^3] (maxima of the absolute values). Returns a new
        dict.
        """
        raise NotImplementedError

    def __call__(self, t: float) -> Sample:
        """Same as :meth:`sample`."""
        return self.sample(t)


def _bounds_dict(y_min: float, y_max: float, v: float, a: float, j: float) -> Dict[str, float]:
    return {
        "y_min": float(y_min),
        "y_max": float(y_max),
        "v_max": float(v),
        "a_max": float(a),
        "j_max": float(j),
    }


# --------------------------------------------------------------------------------------------------
# Sinusoid with optional C3 soft start
# --------------------------------------------------------------------------------------------------


class Sinusoid(Trajectory):
    """``y_d = start + (center - start + amplitude sin(omega t + phase)) e(t)``.

    ``e(t) = S(t / soft_start_s)`` is the 7th-order smoothstep rising from 0 to 1 over the soft
    start (``e = 1`` throughout when ``soft_start_s = 0``); ``start = center`` when
    ``start_position_m`` is None, which reduces the formula to
    ``center + amplitude sin(omega t + phase) e(t)``. Derivatives are the exact Leibniz
    (product-rule) derivatives of the enveloped signal, so at ``t = 0`` the reference is at
    ``start`` with zero velocity, acceleration and jerk (when ``soft_start_s > 0``), and for
    ``t >= soft_start_s`` it *is* the bare sinusoid ``center + amplitude sin(omega t + phase)``
    (same time origin: no phase shift by the soft start).

    Since ``y_d`` is a convex combination of ``start`` and the bare sinusoid, it never leaves
    ``[min(start, center - amplitude), max(start, center + amplitude)]``. Velocity, acceleration
    and jerk during the soft start can exceed the steady ``a w``, ``a w^2``, ``a w^3`` when the soft
    start is short; :meth:`bounds` includes that. For the paper's reference blended from rest at
    ``L/2`` (phase 0), the peaks are: soft start 1 s -> 1.10 m/s, 4.87 m/s^2, 34.2 m/s^3;
    2 s -> 0.90 m/s, 2.52 m/s^2, 8.4 m/s^3; 3 s -> 0.90 m/s, 2.09 m/s^2, 5.9 m/s^3
    (steady: 0.9 m/s, 1.8 m/s^2, 3.6 m/s^3).

    Args:
        center_m: centre of the oscillation [m] (``L/2`` for the paper).
        amplitude_m: amplitude [m], >= 0 (0.45 for the paper).
        omega_rad_s: angular frequency [rad/s], > 0 (2.0 for the paper).
        phase_rad: phase at ``t = 0`` [rad].
        soft_start_s: duration of the C3 envelope [s], >= 0 (0: no soft start).
        start_position_m: current axis position [m] to blend from, or None (start at ``center``).
    """

    __slots__ = (
        "center_m",
        "amplitude_m",
        "omega_rad_s",
        "phase_rad",
        "soft_start_s",
        "start_position_m",
        "_start",
        "_off",
        "_aw",
        "_aw2",
        "_aw3",
        "_inv_T",
        "_inv_T2",
        "_inv_T3",
        "_y0",
        "_bounds",
    )

    def __init__(
        self,
        center_m: float,
        amplitude_m: float,
        omega_rad_s: float,
        phase_rad: float = 0.0,
        soft_start_s: float = 0.0,
        start_position_m: Optional[float] = None,
    ) -> None:
        self.center_m = _real("center_m", center_m)
        self.amplitude_m = _non_negative("amplitude_m", amplitude_m)
        self.omega_rad_s = _positive("omega_rad_s", omega_rad_s)
        self.phase_rad = _real("phase_rad", phase_rad)
        self.soft_start_s = _non_negative("soft_start_s", soft_start_s)
        self.start_position_m = (
            None if start_position_m is None else _real("start_position_m", start_position_m)
        )
        self.duration_s = _INF
        c, a, w = self.center_m, self.amplitude_m, self.omega_rad_s
        self._start = c if self.start_position_m is None else self.start_position_m
        self._off = c - self._start
        self._aw = a * w
        self._aw2 = a * w * w
        self._aw3 = a * w * w * w
        T = self.soft_start_s
        self._inv_T = 1.0 / T if T > 0.0 else 0.0
        self._inv_T2 = self._inv_T * self._inv_T
        self._inv_T3 = self._inv_T2 * self._inv_T
        self._bounds: Optional[Dict[str, float]] = None
        self._y0 = self._start if T > 0.0 else c + a * sin(self.phase_rad)

    @classmethod
    def paper(
        cls,
        stroke_m: float = 1.0,
        soft_start_s: float = 0.0,
        start_position_m: Optional[float] = None,
    ) -> "Sinusoid":
        """The paper's reference ``L/2 + 0.45 sin(2 t)`` (docs/MODEL.md §1.2), optionally
        soft-started."""
        L = _positive("stroke_m", stroke_m)
        return cls(
            0.5 * L, PAPER_AMPLITUDE_M, PAPER_OMEGA_RAD_S, 0.0, soft_start_s, start_position_m
        )

    def sample(self, t: float) -> Sample:
        """``(y_d [m], dy_d [m/s], d2y_d [m/s^2], d3y_d [m/s^3])`` at ``t`` [s]."""
        t = float(t)
        if self.soft_start_s <= t < _INF:
            # Steady sinusoid: exactly the paper's formula.
            arg = self.omega_rad_s * t + self.phase_rad
            s = sin(arg)
            c = cos(arg)
            return (
                self.center_m + self.amplitude_m * s,
                self._aw * c,
                -self._aw2 * s,
                -self._aw3 * c,
            )
        if not t > 0.0:
            _check_time(t)
            return (self._y0, 0.0, 0.0, 0.0)
        if t == _INF:
            raise TrajectoryError("t = inf s is not a valid time for a periodic trajectory")
        # Soft start, 0 < t < T: y = start + g e with g = (center - start) + a sin(w t + phase).
        arg = self.omega_rad_s * t + self.phase_rad
        s = sin(arg)
        c = cos(arg)
        g0 = self._off + self.amplitude_m * s
        g1 = self._aw * c
        g2 = -self._aw2 * s
        g3 = -self._aw3 * c
        x = t * self._inv_T
        u = x * (1.0 - x)
        e0 = x * x * x * x * (35.0 + x * (-84.0 + x * (70.0 - 20.0 * x)))
        e1 = 140.0 * u * u * u * self._inv_T
        e2 = 420.0 * u * u * (1.0 - 2.0 * x) * self._inv_T2
        e3 = 840.0 * u * (1.0 - 5.0 * u) * self._inv_T3
        return (
            self._start + g0 * e0,
            g1 * e0 + g0 * e1,
            g2 * e0 + 2.0 * g1 * e1 + g0 * e2,
            g3 * e0 + 3.0 * (g2 * e1 + g1 * e2) + g0 * e3,
        )

    def bounds(self) -> Dict[str, float]:
        """Extremes over all t >= 0 (see :meth:`Trajectory.bounds`).

        Position: analytic (convex-combination argument of the class doc). Derivatives: the steady
        values ``a w^k`` combined with a dense sampling of the soft-start window (>= 400 samples per
        sinusoid period and per soft-start duration, then a golden-section refinement of the largest
        sample), computed once and cached.
        """
        if self._bounds is None:
            a = self.amplitude_m
            y_min = min(self._start, self.center_m - a)
            y_max = max(self._start, self.center_m + a)
            v, acc, j = self._aw, self._aw2, self._aw3
            T = self.soft_start_s
            if T > 0.0:
                period = 2.0 * math.pi / self.omega_rad_s
                n = int(min(400_000, max(2000, math.ceil(400.0 * T / min(T, period)))))
                v = max(v, _dense_max(self.sample, 1, 0.0, T, n))
                acc = max(acc, _dense_max(self.sample, 2, 0.0, T, n))
                j = max(j, _dense_max(self.sample, 3, 0.0, T, n))
            self._bounds = _bounds_dict(y_min, y_max, v, acc, j)
        return dict(self._bounds)

    def __repr__(self) -> str:
        return (
            f"Sinusoid(center_m={self.center_m!r}, amplitude_m={self.amplitude_m!r}, "
            f"omega_rad_s={self.omega_rad_s!r}, phase_rad={self.phase_rad!r}, "
            f"soft_start_s={self.soft_start_s!r}, start_position_m={self.start_position_m!r})"
        )


def _dense_max(fn, k: int, t0: float, t1: float, n: int) -> float:
    """max over [t0, t1] of |fn(t)[k]|: n+1 uniform samples, then golden-section around the best."""
    h = (t1 - t0) / n
    best_i, best = 0, -1.0
    for i in range(n + 1):
        val = abs(fn(t0 + i * h)[k])
        if val > best:
            best_i, best = i, val
    lo = t0 + max(best_i - 1, 0) * h
    hi = t0 + min(best_i + 1, n) * h
    invphi = (sqrt(5.0) - 1.0) / 2.0
    c = hi - invphi * (hi - lo)
    d = lo + invphi * (hi - lo)
    fc, fd = abs(fn(c)[k]), abs(fn(d)[k])
    for _ in range(80):
        if fc > fd:
            hi, d, fd = d, c, fc
            c = hi - invphi * (hi - lo)
            fc = abs(fn(c)[k])
        else:
            lo, c, fc = c, d, fd
            d = lo + invphi * (hi - lo)
            fd = abs(fn(d)[k])
        if hi - lo < 1e-12 * (1.0 + abs(hi)):
            break
    return max(best, fc, fd)


# --------------------------------------------------------------------------------------------------
# Point-to-point moves through waypoints
# --------------------------------------------------------------------------------------------------


class PointToPoint(Trajectory):
    """C3 moves ``start -> waypoint[0] -> waypoint[1] -> ...`` with dwells; holds the last one.

    Each move from ``y_a`` to ``y_b`` over ``T`` is ``y_a + (y_b - y_a) S((t - t_0)/T)`` with the
    7th-order smoothstep S (:func:`smoothstep7`): velocity, acceleration and jerk are zero at both
    ends, so the junctions between moves and dwells are C3 (the snap jumps). After arriving at
    waypoint ``i`` the reference dwells ``dwell_s[i]`` before the next move (the final dwell only
    extends :attr:`duration_s`; the last waypoint is held forever anyway).

    Peak values of a move of size ``D`` over ``T`` (analytic): ``|v| = 2.1875 D/T``,
    ``|a| = 7.513 D/T^2``, ``|j| = 52.5 D/T^3``.

    Args:
        start_m: start position [m] (usually the axis' current position).
        goal_m: the goal [m], or a sequence of waypoints [m] visited in order.
        move_time_s: duration of each move [s], > 0; one value for all moves or one per waypoint.
        dwell_s: dwell at each waypoint after arrival [s], >= 0; one value or one per waypoint.
    """

    __slots__ = ("start_m", "waypoints_m", "move_times_s", "dwells_s", "_t0", "_seg", "_bounds")

    def __init__(
        self,
        start_m: float,
        goal_m: Union[float, Sequence[float]],
        move_time_s: Union[float, Sequence[float]],
        dwell_s: Union[float, Sequence[float]] = 0.0,
    ) -> None:
        self.start_m = _real("start_m", start_m)
        if _is_seq(goal_m):
            if len(goal_m) == 0:
                raise TrajectoryError("waypoints_m = [] is empty; give at least one waypoint")
            self.waypoints_m = tuple(_real(f"waypoints_m[{i}]", w) for i, w in enumerate(goal_m))
        else:
            self.waypoints_m = (_real("goal_m", goal_m),)
        n = len(self.waypoints_m)
        self.move_times_s = _per_item("move_time_s", move_time_s, n, _positive)
        self.dwells_s = _per_item("dwell_s", dwell_s, n, _non_negative)
        # Segments: (t_begin, y_a, D, D/T, D/T^2, D/T^3, 1/T); a hold has D = 0.
        t0s = []
        segs = []
        t = 0.0
        y = self.start_m
        for yb, T, dw in zip(self.waypoints_m, self.move_times_s, self.dwells_s):
            D = yb - y
            t0s.append(t)
            segs.append((t, y, D, D / T, D / (T * T), D / (T * T * T), 1.0 / T))
            t += T
            y = yb
            if dw > 0.0:
                t0s.append(t)
                segs.append((t, y, 0.0, 0.0, 0.0, 0.0, 0.0))
                t += dw
        self.duration_s = t
        t0s.append(t)
        segs.append((t, y, 0.0, 0.0, 0.0, 0.0, 0.0))  # final hold
        self._t0 = tuple(t0s)
        self._seg = tuple(segs)
        pos = (self.start_m,) + self.waypoints_m
        v = a = j = 0.0
        prev = self.start_m
        for yb, T in zip(self.waypoints_m, self.move_times_s):
            D = abs(yb - prev)
            v = max(v, _S1_MAX * D / T)
            a = max(a, _S2_MAX * D / (T * T))
            j = max(j, _S3_MAX * D / (T * T * T))
            prev = yb
        self._bounds = _bounds_dict(min(pos), max(pos), v, a, j)

    @property
    def goal_m(self) -> float:
        """Final waypoint [m]."""
        return self.waypoints_m[-1]

    def sample(self, t: float) -> Sample:
        """``(y_d [m], dy_d [m/s], d2y_d [m/s^2], d3y_d [m/s^3])`` at ``t`` [s]."""
        t = float(t)
        if not t > 0.0:
            _check_time(t)
            return (self.start_m, 0.0, 0.0, 0.0)
        tb, ya, D, d1, d2, d3, inv_T = self._seg[bisect_right(self._t0, t) - 1]
        if D == 0.0:
            return (ya, 0.0, 0.0, 0.0)
        x = (t - tb) * inv_T
        u = x * (1.0 - x)
        return (
            ya + D * x * x * x * x * (35.0 + x * (-84.0 + x * (70.0 - 20.0 * x))),
            d1 * 140.0 * u * u * u,
            d2 * 420.0 * u * u * (1.0 - 2.0 * x),
            d3 * 840.0 * u * (1.0 - 5.0 * u),
        )

    def bounds(self) -> Dict[str, float]:
        """Analytic extremes (see :meth:`Trajectory.bounds`)."""
        return dict(self._bounds)

    def __repr__(self) -> str:
        return (
            f"PointToPoint(start_m={self.start_m!r}, goal_m={list(self.waypoints_m)!r}, "
            f"move_time_s={list(self.move_times_s)!r}, dwell_s={list(self.dwells_s)!r})"
        )


# --------------------------------------------------------------------------------------------------
# Step through a 4th-order critically damped low-pass
# --------------------------------------------------------------------------------------------------


def _fstep_constants() -> Tuple[float, float, float, float]:
    """(max|v| tau/D, max|a| tau^2/D, max|j| tau^3/D, x_settle) of the 1/(tau s + 1)^4 step."""
    v = 4.5 * exp(-3.0)  # e^-x x^3/6 peaks at x = 3

    def acc(x: float) -> float:
        return exp(-x) * (x * x / 2.0 - x * x * x / 6.0)

    def jerk(x: float) -> float:
        return exp(-x) * (x - x * x + x * x * x / 6.0)

    a = max(abs(acc(3.0 - sqrt(3.0))), abs(acc(3.0 + sqrt(3.0))))  # roots of x^2 - 6x + 6
    # Extremes of the jerk: roots of x^3 - 9x^2 + 18x - 6 (Laguerre L3); x = z + 3, z^3 - 9z - 6 =
    # 0.
    r = 2.0 * sqrt(3.0)
    phi = math.acos(1.0 / sqrt(3.0)) / 3.0
    j = max(abs(jerk(3.0 + r * cos(phi - 2.0 * math.pi * k / 3.0))) for k in range(3))
    # Settling: residual e^-x (1 + x + x^2/2 + x^3/6) falls to _FSTEP_SETTLE (monotone) ->
    # bisection.
    lo, hi = 0.0, 100.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if exp(-mid) * (1.0 + mid + mid * mid / 2.0 + mid**3 / 6.0) > _FSTEP_SETTLE:
            lo = mid
        else:
            hi = mid
    return v, a, j, hi


#: Residual fraction of the step at which FilteredStep.duration_s is declared (1 ppm).
_FSTEP_SETTLE = 1e-6
_FS_V, _FS_A, _FS_J, _FS_X_SETTLE = _fstep_constants()


class FilteredStep(Trajectory):
    """A step from ``y0`` to ``y1`` at ``t_step`` through the low-pass ``1/(tau s + 1)^4``.

    With ``x = (t - t_step)/tau`` and ``D = y1 - y0``, for ``t >= t_step``:
    ``y = y1 - D e^-x (1 + x + x^2/2 + x^3/6)``, ``dy = (D/tau) e^-x x^3/6``,
    ``d2y = (D/tau^2) e^-x (x^2/2 - x^3/6)``, ``d3y = (D/tau^3) e^-x (x - x^2 + x^3/6)``;
    ``y = y0`` before. Velocity, acceleration and jerk all start at 0, so the reference is C3 for
    all
    t (the snap jumps at t_step). Monotone, no overshoot. Peaks (analytic): ``|v| = 0.2240 D/tau``
    (at x = 3), ``|a| = 0.1306 D/tau^2`` (at x = 3 - sqrt 3), ``|j| = 0.1682 D/tau^3`` (at the first
    root of the Laguerre polynomial L3, x = 0.416).

    :attr:`duration_s` is ``t_step + x_s tau`` with ``x_s = 21.35``, where the remaining fraction
    of the step has fallen to 1e-6.

    Args:
        start_m: position before the step [m].
        goal_m: position after the step [m].
        time_constant_s: tau of each of the four first-order stages [s], > 0.
        t_step_s: time of the step [s], >= 0.
    """

    __slots__ = (
        "start_m",
        "goal_m",
        "time_constant_s",
        "t_step_s",
        "_D",
        "_inv_tau",
        "_d1",
        "_d2",
        "_d3",
        "_bounds",
    )

    def __init__(
        self, start_m: float, goal_m: float, time_constant_s: float, t_step_s: float = 0.0
    ) -> None:
        self.start_m = _real("start_m", start_m)
        self.goal_m = _real("goal_m", goal_m)
        self.time_constant_s = _positive("time_constant_s", time_constant_s)
        self.t_step_s = _non_negative("t_step_s", t_step_s)
        tau = self.time_constant_s
        D = self.goal_m - self.start_m
        self._D = D
        self._inv_tau = 1.0 / tau
        self._d1 = D / tau
        self._d2 = D / (tau * tau)
        self._d3 = D / (tau * tau * tau)
        self.duration_s = self.t_step_s + _FS_X_SETTLE * tau
        aD = abs(D)
        self._bounds = _bounds_dict(
            min(self.start_m, self.goal_m),
            max(self.start_m, self.goal_m),
            _FS_V * aD / tau,
            _FS_A * aD / (tau * tau),
            _FS_J * aD / (tau * tau * tau),
        )

    def sample(self, t: float) -> Sample:
        """``(y_d [m], dy_d [m/s], d2y_d [m/s^2], d3y_d [m/s^3])`` at ``t`` [s]."""
        t = float(t)
        if not t > self.t_step_s:
            _check_time(t)
            return (self.start_m, 0.0, 0.0, 0.0)
        x = (t - self.t_step_s) * self._inv_tau
        if x > 700.0:  # exp underflow; also covers t = inf
            return (self.goal_m, 0.0, 0.0, 0.0)
        ex = exp(-x)
        x2 = x * x
        x3 = x2 * x
        return (
            self.goal_m - self._D * ex * (1.0 + x + 0.5 * x2 + x3 / 6.0),
            self._d1 * ex * x3 / 6.0,
            self._d2 * ex * (0.5 * x2 - x3 / 6.0),
            self._d3 * ex * (x - x2 + x3 / 6.0),
        )

    def bounds(self) -> Dict[str, float]:
        """Analytic extremes (see :meth:`Trajectory.bounds`)."""
        return dict(self._bounds)

    def __repr__(self) -> str:
        return (
            f"FilteredStep(start_m={self.start_m!r}, goal_m={self.goal_m!r}, "
            f"time_constant_s={self.time_constant_s!r}, t_step_s={self.t_step_s!r})"
        )


# --------------------------------------------------------------------------------------------------
# Constant-velocity passes (friction identification: Stribeck curve, presliding)
# --------------------------------------------------------------------------------------------------


#: Peak speed of the positioning move to the passes' band at least this [m/s] (else the pass
#: speed_max), so that a slow presliding set does not crawl to its band.
POSITIONING_SPEED_M_S = 0.1
#: Segment kinds of :class:`VelocityPasses`: rest, velocity ramp / cruise, rest-to-rest move.
_HOLD, _RAMP, _MOVE = 0, 1, 2


class VelocityPasses(Trajectory):
    """Passes at constant velocity in both directions, for friction identification.

    A C3 move from ``start`` to the band's low end ``lo = center - length_max/2`` (peak speed
    ``max(speed_max, 0.1 m/s)``, peak acceleration ``acceleration``), a dwell, then for each pass
    ``i = 0 .. count-1`` the speed ``v_i`` and length ``l_i``, both geometric from min to max
    (``v_i = v_min (v_max/v_min)^(i/(count-1))``; ``count = 1``: the maxima): a move
    ``lo -> lo + l_i``, a dwell, the move back, a dwell. The reference holds ``lo`` afterwards.

    A pass whose velocity ramps fit in its length is ramp - cruise - ramp: the velocity follows
    the 7th-order smoothstep ``v = v_i S(tau/T_r)``, so ``y'' = v_i S'/T_r`` and
    ``y''' = v_i S''/T_r^2`` vanish at every junction (C3, bounded jerk ``7.513 v_i/T_r^2``) and
    the position is ``y_a + v_i T_r I(tau/T_r)`` (``I = ∫S``);
    ``T_r = max(2.1875 v_i/acceleration, ramp_min_s)`` (peak acceleration at most
    ``acceleration``). The cruise at exactly ``v_i`` lasts
    ``l_i/v_i - T_r``, at most ``cruise_max_s`` (a longer pass is cut to
    ``v_i (T_r + cruise_max_s)``). A pass too short for its ramps is one smoothstep move
    ``y_a + D S(tau/T)``, ``T = max(2.1875 l_i/v_i, sqrt(7.513 l_i/acceleration))`` (peak speed
    ``v_i``, no cruise): the small reversals of a presliding set.

    :attr:`cruise_windows` lists ``(t_begin [s], t_end [s], velocity [m/s])`` of every cruise.

    Args:
        start_m: start position [m] (the axis' current position).
        center_m: centre of the band the passes run in [m].
        length_min_m, length_max_m: pass lengths [m], 0 < min <= max.
        speed_min_m_s, speed_max_m_s: pass speeds [m/s], 0 < min <= max.
        count: number of passes (each forward and back), >= 1.
        acceleration_m_s2: peak acceleration of the ramps and moves [m/s^2], > 0.
        cruise_max_s: longest cruise [s], > 0.
        dwell_s: rest after every move [s], >= 0.
        ramp_min_s: shortest velocity ramp [s], > 0 (bounds the jerk of the slow passes).
    """

    __slots__ = (
        "start_m",
        "center_m",
        "lengths_m",
        "speeds_m_s",
        "acceleration_m_s2",
        "cruise_max_s",
        "dwell_s",
        "ramp_min_s",
        "cruise_windows",
        "_t0",
        "_seg",
        "_bounds",
    )

    def __init__(
        self,
        start_m: float,
        center_m: float,
        length_min_m: float,
        length_max_m: float,
        speed_min_m_s: float,
        speed_max_m_s: float,
        count: int,
        acceleration_m_s2: float,
        cruise_max_s: float = _INF,
        dwell_s: float = 0.0,
        ramp_min_s: float = 0.2,
    ) -> None:
        self.start_m = _real("start_m", start_m)
        self.center_m = _real("pass_center_m", center_m)
        l_lo = _positive("pass_length_min_m", length_min_m)
        l_hi = _positive("pass_length_max_m", length_max_m)
        v_lo = _positive("pass_speed_min_m_s", speed_min_m_s)
        v_hi = _positive("pass_speed_max_m_s", speed_max_m_s)
        if l_lo > l_hi:
            raise TrajectoryError(
                f"pass_length_min_m = {l_lo!r} must be <= pass_length_max_m = {l_hi!r}"
            )
        if v_lo > v_hi:
            raise TrajectoryError(
                f"pass_speed_min_m_s = {v_lo!r} must be <= pass_speed_max_m_s = {v_hi!r}"
            )
        if isinstance(count, bool) or not isinstance(count, int) or count < 1:
            raise TrajectoryError(f"pass_count = {count!r} must be an integer >= 1")
        a = self.acceleration_m_s2 = _positive("pass_acceleration_m_s2", acceleration_m_s2)
        if cruise_max_s == _INF:
            self.cruise_max_s = _INF
        else:
            self.cruise_max_s = _positive("pass_cruise_max_s", cruise_max_s)
        self.dwell_s = _non_negative("pass_dwell_s", dwell_s)
        self.ramp_min_s = _positive("pass_ramp_min_s", ramp_min_s)
        n = count
        f = [i / (n - 1) for i in range(n)] if n > 1 else [1.0]
        self.speeds_m_s = tuple(v_lo * (v_hi / v_lo) ** x for x in f)
        self.lengths_m = tuple(l_lo * (l_hi / l_lo) ** x for x in f)
        lo = self.center_m - 0.5 * l_hi
        segs = []  # (t_begin, y_a, v0, c0, c1, c2, c3, inv_T, kind)
        cruises = []
        peaks = [0.0, 0.0, 0.0]  # |v|, |a|, |j|
        t, y = 0.0, self.start_m

        def move(D: float, T: float) -> None:
            nonlocal t, y
            it = 1.0 / T
            segs.append((t, y, 0.0, D, D * it, D * it * it, D * it * it * it, it, _MOVE))
            aD = abs(D)
            peaks[0] = max(peaks[0], _S1_MAX * aD * it)
            peaks[1] = max(peaks[1], _S2_MAX * aD * it * it)
            peaks[2] = max(peaks[2], _S3_MAX * aD * it * it * it)
            t += T
            y += D

        def ramp(v0: float, dv: float, T: float) -> None:
            nonlocal t, y
            it = 1.0 / T
            segs.append((t, y, v0, dv * T, dv, dv * it, dv * it * it, it, _RAMP))
            peaks[0] = max(peaks[0], abs(v0), abs(v0 + dv))
            peaks[1] = max(peaks[1], _S1_MAX * abs(dv) * it)
            peaks[2] = max(peaks[2], _S2_MAX * abs(dv) * it * it)
            t += T
            y += v0 * T + 0.5 * dv * T

        def dwell() -> None:
            nonlocal t
            if self.dwell_s > 0.0:
                segs.append((t, y, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, _HOLD))
                t += self.dwell_s

        def rest_to_rest(D: float, v_peak: float) -> None:
            aD = abs(D)
            move(D, max(_S1_MAX * aD / v_peak, sqrt(_S2_MAX * aD / a)))

        D0 = lo - self.start_m
        if D0 != 0.0:
            rest_to_rest(D0, max(v_hi, POSITIONING_SPEED_M_S))
        dwell()
        for v, length in zip(self.speeds_m_s, self.lengths_m):
            T_r = max(_S1_MAX * v / a, self.ramp_min_s)
            length = min(length, v * (T_r + self.cruise_max_s))
            for d in (1.0, -1.0):
                if length > v * T_r:
                    ramp(0.0, d * v, T_r)
                    T_c = length / v - T_r
                    cruises.append((t, t + T_c, d * v))
                    segs.append((t, y, d * v, 0.0, 0.0, 0.0, 0.0, 1.0 / T_c, _RAMP))
                    t += T_c
                    y += d * v * T_c
                    ramp(d * v, -d * v, T_r)
                else:
                    rest_to_rest(d * length, v)
                dwell()
            y = lo  # the return pass ends on lo up to rounding: no drift over the passes
        self.duration_s = t
        segs.append((t, y, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, _HOLD))
        self._t0 = tuple(s[0] for s in segs)
        self._seg = tuple(segs)
        self.cruise_windows = tuple(cruises)
        ends = [self.start_m] + [s[1] for s in segs]  # every segment is monotone
        self._bounds = _bounds_dict(min(ends), max(ends), peaks[0], peaks[1], peaks[2])

    def sample(self, t: float) -> Sample:
        """``(y_d [m], dy_d [m/s], d2y_d [m/s^2], d3y_d [m/s^3])`` at ``t`` [s]."""
        t = float(t)
        if not t > 0.0:
            _check_time(t)
            return (self.start_m, 0.0, 0.0, 0.0)
        tb, ya, v0, c0, c1, c2, c3, inv_T, kind = self._seg[bisect_right(self._t0, t) - 1]
        if kind == _HOLD:
            return (ya, 0.0, 0.0, 0.0)
        tau = t - tb
        x = tau * inv_T
        u = x * (1.0 - x)
        if kind == _RAMP:  # y = y_a + v0 tau + dv T I(x), I = 7x^5 - 14x^6 + 10x^7 - 2.5x^8
            return (
                ya + v0 * tau + c0 * x * x * x * x * x * (7.0 + x * (-14.0 + x * (10.0 - 2.5 * x))),
                v0 + c1 * x * x * x * x * (35.0 + x * (-84.0 + x * (70.0 - 20.0 * x))),
                c2 * 140.0 * u * u * u,
                c3 * 420.0 * u * u * (1.0 - 2.0 * x),
            )
        return (  # rest-to-rest move: y = y_a + D S(x)
            ya + c0 * x * x * x * x * (35.0 + x * (-84.0 + x * (70.0 - 20.0 * x))),
            c1 * 140.0 * u * u * u,
            c2 * 420.0 * u * u * (1.0 - 2.0 * x),
            c3 * 840.0 * u * (1.0 - 5.0 * u),
        )

    def bounds(self) -> Dict[str, float]:
        """Analytic extremes (see :meth:`Trajectory.bounds`)."""
        return dict(self._bounds)

    def __repr__(self) -> str:
        return (
            f"VelocityPasses(start_m={self.start_m!r}, center_m={self.center_m!r}, "
            f"{len(self.speeds_m_s)} passes at {self.speeds_m_s[0]:.4g}..{self.speeds_m_s[-1]:.4g} "
            f"m/s over {self.lengths_m[0]:.4g}..{self.lengths_m[-1]:.4g} m, "
            f"acceleration_m_s2={self.acceleration_m_s2!r}, duration {self.duration_s:.1f} s)"
        )


# --------------------------------------------------------------------------------------------------
# Factory
# --------------------------------------------------------------------------------------------------

#: For each ``type``: (required keys, optional keys with defaults).
TRAJECTORY_TYPES: Dict[str, Tuple[Tuple[str, ...], Dict[str, Any]]] = {
    "sinusoid": (
        ("center_m", "amplitude_m", "omega_rad_s"),
        {"phase_rad": 0.0, "soft_start_s": 0.0, "start_m": None},
    ),
    "point_to_point": (
        ("start_m", "move_time_s"),
        {"goal_m": None, "waypoints_m": None, "dwell_s": 0.0},
    ),
    "filtered_step": (("start_m", "goal_m", "time_constant_s"), {"t_step_s": 0.0}),
    "velocity_passes": (
        (
            "start_m",
            "pass_center_m",
            "pass_length_max_m",
            "pass_speed_min_m_s",
            "pass_speed_max_m_s",
            "pass_count",
            "pass_acceleration_m_s2",
        ),
        {
            "pass_length_min_m": None,
            "pass_cruise_max_s": _INF,
            "pass_dwell_s": 0.0,
            "pass_ramp_min_s": 0.2,
        },
    ),
}

_ALL_KEYS = {"type"} | {k for req, opt in TRAJECTORY_TYPES.values() for k in (*req, *opt)}


def make_trajectory(params: Mapping[str, Any], strict: bool = True) -> Trajectory:
    """Build a trajectory from a parameter dict (SI units, keys named with their unit).

    ``params['type']`` is one of:

    * ``'sinusoid'``: ``center_m``, ``amplitude_m``, ``omega_rad_s`` (required); ``phase_rad`` (0),
      ``soft_start_s`` (0), ``start_m`` (None: start at the centre; else the axis position to blend
      from, :class:`Sinusoid` ``start_position_m``).
    * ``'point_to_point'``: ``start_m``, ``move_time_s`` (required; scalar or one per waypoint) and
      exactly one of ``goal_m`` (scalar) or ``waypoints_m`` (list); ``dwell_s`` (0; scalar or list).
    * ``'filtered_step'``: ``start_m``, ``goal_m``, ``time_constant_s`` (required); ``t_step_s``
    (0).
    * ``'velocity_passes'``: ``start_m``, ``pass_center_m``, ``pass_length_max_m``,
      ``pass_speed_min_m_s``, ``pass_speed_max_m_s``, ``pass_count``, ``pass_acceleration_m_s2``
      (required); ``pass_length_min_m`` (= max), ``pass_cruise_max_s`` (inf), ``pass_dwell_s`` (0),
      ``pass_ramp_min_s`` (0.2); :class:`VelocityPasses`.

    A value of None counts as "not given". Keys that no trajectory type knows always raise; keys of
    another type raise when ``strict`` (default) and are ignored otherwise (useful when a node
    declares the parameters of every type). Every error is a :class:`TrajectoryError` naming the
    key and the value.
    """
    if not isinstance(params, Mapping):
        raise TrajectoryError(f"params = {params!r} is not a mapping")
    kind = params.get("type")
    if not isinstance(kind, str) or kind not in TRAJECTORY_TYPES:
        raise TrajectoryError(
            f"type = {kind!r} is not a trajectory type; expected one of {sorted(TRAJECTORY_TYPES)}"
        )
    required, optional = TRAJECTORY_TYPES[kind]
    for key in params:
        if key not in _ALL_KEYS:
            raise TrajectoryError(
                f"{key} = {params[key]!r} is not a trajectory parameter "
                f"(known for type {kind!r}: {sorted((*required, *optional))})"
            )
        if strict and key != "type" and key not in required and key not in optional:
            raise TrajectoryError(
                f"{key} = {params[key]!r} is not a parameter of type {kind!r} "
                f"(known: {sorted((*required, *optional))})"
            )
    p = dict(optional)
    p.update({k: v for k, v in params.items() if k in required or k in optional})
    for key in required:
        if p.get(key) is None:
            raise TrajectoryError(f"{key} is missing (required for type {kind!r})")
    for key, default in optional.items():
        if p[key] is None:
            p[key] = default

    if kind == "sinusoid":
        if p["start_m"] is not None:
            _real("start_m", p["start_m"])  # so that the error names the factory key
        return Sinusoid(
            p["center_m"],
            p["amplitude_m"],
            p["omega_rad_s"],
            p["phase_rad"],
            p["soft_start_s"],
            p["start_m"],
        )
    if kind == "point_to_point":
        goal, wps = p["goal_m"], p["waypoints_m"]
        if (goal is None) == (wps is None):
            raise TrajectoryError(
                "give exactly one of goal_m or waypoints_m "
                f"(goal_m = {goal!r}, waypoints_m = {wps!r})"
            )
        if wps is not None:
            if not _is_seq(wps):
                raise TrajectoryError(f"waypoints_m = {wps!r} is not a list of positions")
            goal = list(wps)
        elif _is_seq(goal):
            raise TrajectoryError(
                f"goal_m = {goal!r} must be one position; use waypoints_m for a list"
            )
        return PointToPoint(p["start_m"], goal, p["move_time_s"], p["dwell_s"])
    if kind == "velocity_passes":
        return VelocityPasses(
            p["start_m"],
            p["pass_center_m"],
            p["pass_length_max_m"] if p["pass_length_min_m"] is None else p["pass_length_min_m"],
            p["pass_length_max_m"],
            p["pass_speed_min_m_s"],
            p["pass_speed_max_m_s"],
            p["pass_count"],
            p["pass_acceleration_m_s2"],
            p["pass_cruise_max_s"],
            p["pass_dwell_s"],
            p["pass_ramp_min_s"],
        )
    return FilteredStep(p["start_m"], p["goal_m"], p["time_constant_s"], p["t_step_s"])


# --------------------------------------------------------------------------------------------------
# Feasibility
# --------------------------------------------------------------------------------------------------


def check_feasible(
    traj: Trajectory,
    stroke_m: float,
    v_max_m_s: float,
    a_max_m_s2: float,
    margin_m: float = 0.0,
    j_max_m_s3: float = _INF,
) -> Dict[str, float]:
    """Refuse a trajectory the axis cannot follow; return its :meth:`~Trajectory.bounds` otherwise.

    Checks, over all t >= 0: ``margin <= y_d <= L - margin`` (``L = stroke_m`` [m], ``margin_m``
    [m]),
    ``|dy_d| <= v_max_m_s`` [m/s], ``|d2y_d| <= a_max_m_s2`` [m/s^2] and ``|d3y_d| <= j_max_m_s3``
    [m/s^3] (pass ``math.inf`` to disable a limit). A relative tolerance of 1e-9 absorbs rounding,
    so e.g. the paper's sinusoid exactly touching ``L - 0.05 m`` passes.

    Raises:
        TrajectoryError: listing every violated limit with the offending value, e.g.
            ``"trajectory leaves the stroke: y_max = 1.02 m > L - margin = 0.99 m"`` or
            ``"trajectory needs 2.3 m/s > axis limit 1.5 m/s"``; also for invalid limits.
    """
    if not isinstance(traj, Trajectory):
        raise TrajectoryError(f"traj = {traj!r} is not a Trajectory")
    L = _positive("stroke_m", stroke_m)
    margin = _non_negative("margin_m", margin_m)
    if 2.0 * margin >= L:
        raise TrajectoryError(f"margin_m = {margin!r} leaves no room in stroke_m = {L!r}")
    limits = []
    for name, value in (
        ("v_max_m_s", v_max_m_s),
        ("a_max_m_s2", a_max_m_s2),
        ("j_max_m_s3", j_max_m_s3),
    ):
        if isinstance(value, (int, float)) and not isinstance(value, bool) and value == _INF:
            limits.append(_INF)
        else:
            limits.append(_positive(name, value))
    v_lim, a_lim, j_lim = limits
    b = traj.bounds()
    tol = 1e-9
    problems = []
    lo, hi = margin, L - margin
    if b["y_min"] < lo - tol * L:
        problems.append(
            f"trajectory leaves the stroke: y_min = {b['y_min']:.6g} m < margin = {lo:.6g} m"
        )
    if b["y_max"] > hi + tol * L:
        problems.append(
            f"trajectory leaves the stroke: y_max = {b['y_max']:.6g} m > L - margin = {hi:.6g} m"
        )
    for key, lim, unit in (
        ("v_max", v_lim, "m/s"),
        ("a_max", a_lim, "m/s^2"),
        ("j_max", j_lim, "m/s^3"),
    ):
        if b[key] > lim * (1.0 + tol):
            problems.append(
                f"trajectory needs {b[key]:.6g} {unit} > axis limit {lim:.6g} {unit} ({key})"
            )
    if problems:
        raise TrajectoryError(f"infeasible {traj!r}: " + "; ".join(problems))
    return b
