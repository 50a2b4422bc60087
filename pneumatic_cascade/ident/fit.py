"""Identification fits of the axis from recorded samples (:class:`~.data.IdentData`), all with
:func:`scipy.optimize.least_squares`.

* :func:`fit_valve`: the valve map (docs/MODEL.md §3) from the chamber equations (2), (3) and the
  valve flows (4)-(5): sonic conductance C, critical ratio b, null voltage U0, dead zone u_dz
  (full opening ``valve.full_opening_v`` stays nominal), and the conductance of every metering
  edge against the voltage (a binned curve).
* :func:`fit_mechanics`: the piston (6), ``M·ÿ = A·(p1 - p2) - F_ss(ẏ) + F_0``, with the LuGre
  steady state ``F_ss(v) = sgn(v)·(F_C + (F_S - F_C)·exp(-(v/v_s)²)) + σ2·v``: M, F_C, F_S, v_s,
  σ2 and a constant force F_0 (external load, pressure offsets; not written to a config).
* :func:`fit_presliding`: the LuGre bristle stiffness σ0 (and damping σ1) from slow reversals.

Derivatives (equation-error form, no derivative taken across a segment boundary): a
Savitzky-Golay derivative is a weighted sum of sample increments, ``D·x_k = Σ_i e_i·(x_{i+1} -
x_i)``, so the model side is the same kernel applied to the modelled increments: the measured
and the modelled rate are filtered alike, and the filter introduces no bias whatever its window.
Chamber i: ``d(p_i·V_i^r)/dt = ±r·R·T·V_i^(r-1)·q_mi`` (eqs. 2, 3 rearranged), the voltage
applied over each sample interval, the flows at the interval's mid-point pressures. Piston: the
second derivative of the position against the same kernel applied to the force (6). Windows
follow the noise measured in each segment (:func:`noise_std`).

The models are the core's own (ValveModel, LuGre) built from candidate configurations and
tabulated on the data's pressure, voltage and velocity ranges: the flow law is not written twice.
Confidence intervals: ``cov = s²·(JᵀJ)⁻¹`` at the solution (pseudo-inverse; a direction of J
without information gives an infinite interval), ``s²`` the residual variance, inflated by the
residual correlation (the filtered residuals are correlated over about one window).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import savgol_coeffs, savgol_filter

from ..core.config import AxisConfig, FrictionParams
from ..core.friction import LuGre
from ..core.valve import ValveModel
from .data import IdentData, IdentError

__all__ = [
    "Estimate",
    "FitResult",
    "Identification",
    "ValveCurve",
    "fit_valve",
    "fit_mechanics",
    "fit_presliding",
    "identify",
    "check_motion",
    "to_params",
    "steady_friction",
    "noise_std",
    "savgol_window",
]

#: t-value of a two-sided 95 % interval (normal approximation: thousands of samples)
_Z95 = 1.959964
#: |U - U0| above which a sample counts as a real valve opening [V]
OPEN_V = 1.0
#: velocity below which the Stribeck curve is in its low-speed part [m/s]
STRIBECK_BAND_M_S = 0.02
#: Slowest sliding [m/s] a fit without the Stribeck hump uses: the hump of v_s = 0.05 m/s (the
#: slow end of pneumatic cylinders' 0.005-0.05 m/s) is down to e^-4 = 2 % there. Slower samples
#: carry the unmodelled hump, which a larger M would "explain" by predicting less acceleration.
HUMP_FREE_M_S = 0.1
#: minimum number of samples behind a named effect (0.2 s at 1 kHz)
MIN_SAMPLES = 200
#: largest presliding distance F_S/σ0 expected [m]: sets the quasi-steady test of sliding
PRESLIDING_MAX_M = 1.0e-4
#: Savitzky-Golay window of the pressures the valve model is evaluated at [samples]
MODEL_PRESSURE_WINDOW = 9
#: presliding fit: the direction of motion changes past ±0.2 of this speed, and the smoothed
#: path follows the motion while its velocity changes by less than twice it per window [m/s]
PRESLIDING_SLIDING_M_S = 1.0e-3
#: below this speed a sample counts as slow motion for the presliding fit [m/s]
PRESLIDING_SLOW_M_S = 5.0e-3
#: travel after which the bristle state has forgotten its start (exp(-20) for the stiffest
#: presliding distance PRESLIDING_MAX_M) [m]
PRESLIDING_FORGET_M = 20 * 1.0e-4
#: velocity noise the presliding smoothing aims at [m/s]
PRESLIDING_VELOCITY_NOISE_M_S = 5.0e-5
#: the presliding fit is consistent if its RMS residual is at most this times the force noise
PRESLIDING_CONSISTENCY = 3.0
#: force noise floor of the consistency test of the presliding fit [N]
PRESLIDING_FORCE_FLOOR_N = 0.1
#: margin to an end stop inside which samples are dropped [m]
END_MARGIN_M = 2.0e-3


# ------------------------------------------------------------------------------ results


@dataclass(frozen=True)
class Estimate:
    """One identified parameter: value with its 95 % confidence half-width (same unit)."""

    name: str
    value: float
    unit: str
    ci95: float
    #: config key this value is written to (None: reported only)
    key: Optional[str] = None
    #: the fit's own (statistical) half-width, where ``ci95`` adds the model-structure term
    #: (:data:`STRUCTURE_CI95`); NaN: ``ci95`` is the fit's own
    ci95_fit: float = float("nan")

    @property
    def interval(self) -> Tuple[float, float]:
        return (self.value - self.ci95, self.value + self.ci95)


@dataclass
class ValveCurve:
    """Conductance of each metering edge against the voltage: per bin of U (``u_v``: the mean
    voltage of its samples [V]) the fitted conductance C·|o| [m³/(s·Pa)] of ``edges`` (NaN
    where the bin has too few samples) and its 95 % half-width; ``model`` the global fit's
    C·|o(U)| averaged over the same samples."""

    u_v: np.ndarray
    edges: Tuple[str, ...]
    conductance: np.ndarray  # (bins, edges)
    ci95: np.ndarray  # (bins, edges)
    samples: np.ndarray  # (bins, edges): sample intervals behind each value
    model: np.ndarray  # (bins,)

    def format(self) -> str:
        """A table, conductance in 1e-8 m³/(s·Pa)."""
        head = "  U [V]  " + "".join("%16s" % e for e in self.edges) + "    model C|o|"
        lines = [head]
        for i, u in enumerate(self.u_v):
            if not np.isfinite(self.conductance[i]).any():
                continue
            cells = "".join(
                "%16s" % ("-" if not np.isfinite(c) else "%6.3f ± %5.3f" % (c * 1e8, h * 1e8))
                for c, h in zip(self.conductance[i], self.ci95[i])
            )
            lines.append("%7.2f  %s    %6.3f" % (u, cells, self.model[i] * 1e8))
        return "\n".join(lines)


@dataclass
class FitResult:
    """One fit: identified parameters, residual, samples used, and what could not be identified
    (each entry names the fit, the parameters and why)."""

    fit: str
    estimates: List[Estimate] = field(default_factory=list)
    rms_residual: float = float("nan")
    residual_unit: str = ""
    samples: int = 0
    not_identified: List[str] = field(default_factory=list)
    notes: List[str] = field(default_factory=list)
    #: the values the fit used for parameters it did not identify (name -> value)
    assumed: Dict[str, float] = field(default_factory=dict)
    curve: Optional[ValveCurve] = None

    def get(self, name: str) -> Optional[Estimate]:
        return next((e for e in self.estimates if e.name == name), None)

    def value(self, name: str) -> Optional[float]:
        e = self.get(name)
        return None if e is None else e.value

    @property
    def ok(self) -> bool:
        """At least one parameter identified."""
        return bool(self.estimates)


@dataclass
class Identification:
    """The three fits of :func:`identify`."""

    valve: FitResult
    mechanics: FitResult
    presliding: FitResult
    notes: List[str] = field(default_factory=list)
    #: what makes the result doubtful as a whole (:func:`one_axis_disagreements`)
    warnings: List[str] = field(default_factory=list)

    @property
    def fits(self) -> Tuple[FitResult, ...]:
        return (self.valve, self.mechanics, self.presliding)

    @property
    def not_identified(self) -> List[str]:
        """What each fit could not identify, and why (each reason once, in order)."""
        return list(dict.fromkeys(m for f in self.fits for m in f.not_identified))

    def estimates(self) -> List[Estimate]:
        return [e for f in self.fits for e in f.estimates]


# ------------------------------------------------------------------------------ filters


def noise_std(x: np.ndarray) -> float:
    """White-noise standard deviation of a sampled signal, from the median absolute second
    difference (robust to the signal's own motion): ``1.4826·MAD(Δ²x)/√6``."""
    if x.size < 5:
        return 0.0
    d2 = np.diff(x, 2)
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6.0))


def savgol_window(
    noise: float, target: float, deriv: int, period_s: float, lo: int = 7, hi: int = 301
) -> int:
    """Odd Savitzky-Golay window [samples] whose derivative ``deriv`` (1 or 2) of white noise
    ``noise`` has the standard deviation ``target``: ``σ·√(12/W³)/T`` (first derivative),
    ``σ·√(720/W⁵)/T²`` (second); clipped to [lo, hi]."""
    if noise <= 0.0 or target <= 0.0:
        return lo
    if deriv == 1:
        w = (12.0 * noise**2 / (period_s**2 * target**2)) ** (1.0 / 3.0)
    elif deriv == 2:
        w = (720.0 * noise**2 / (period_s**4 * target**2)) ** 0.2
    else:
        raise ValueError("deriv = %r: must be 1 or 2" % deriv)
    w = int(min(max(math.ceil(w), lo), hi))
    return w if w % 2 else w + 1


def increment_kernel(window: int, period_s: float) -> Tuple[np.ndarray, np.ndarray]:
    """(d, e): the Savitzky-Golay first-derivative coefficients ``d`` (window W, ``D·x_k =
    Σ_j d_j·x_{k+j}``) and the same derivative as a weighted sum of the W - 1 increments around
    the sample, ``D·x_k = Σ_i e_i·(x_{k+i+1} - x_{k+i})``, i = -h..h-1 (``Σ e·T = 1``)."""
    d = savgol_coeffs(window, 2, deriv=1, delta=period_s, use="dot")
    e = np.cumsum(d[::-1])[::-1][1:]
    return d, e


def curvature_kernel(window: int, period_s: float) -> Tuple[np.ndarray, np.ndarray]:
    """(d2, f): the Savitzky-Golay second-derivative coefficients and the same derivative as a
    weighted sum of the W - 2 second differences around the sample, ``D2·x_k = Σ_i f_i·(x_{k+i+1}
    - 2·x_{k+i} + x_{k+i-1})``, i = -h+1..h-1 (``Σ f·T² = 1``)."""
    d2 = savgol_coeffs(window, 3, deriv=2, delta=period_s, use="dot")
    f = np.cumsum(np.cumsum(d2))[: window - 2]
    return d2, f


def _valid(x: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """``Σ_l kernel_l·x_{m+l}`` for every complete window (``np.correlate`` 'valid')."""
    return np.correlate(x, kernel, mode="valid")


def _tabulate(fn: Callable[[float], float], grid: np.ndarray) -> np.ndarray:
    return np.array([fn(float(g)) for g in grid])


# ------------------------------------------------------------------------------ least squares


@dataclass
class _Param:
    """One parameter of a fit: start, bounds, scale, and the 95 % half-width beyond which it
    counts as not identified, ``max(limit, limit_rel·|value|)``."""

    name: str
    unit: str
    x0: float
    lo: float
    hi: float
    scale: float
    limit: float
    key: Optional[str] = None
    limit_rel: float = 0.0

    def resolved(self, value: float, ci95: float) -> bool:
        return ci95 <= max(self.limit, self.limit_rel * abs(value))


@dataclass
class _Solution:
    values: Dict[str, float]
    ci95: Dict[str, float]
    rms: float
    samples: int
    inflation: float
    #: covariance of the free parameters (in their units), in the order of ``free``
    cov: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    free: Tuple[str, ...] = ()

    def ci95_of(self, weights: Dict[str, float]) -> float:
        """95 % half-width of the linear combination Σ w·parameter (free parameters only)."""
        w = np.array([weights.get(n, 0.0) for n in self.free])
        return _Z95 * math.sqrt(max(float(w @ self.cov @ w), 0.0)) if w.size else 0.0


def _correlation_inflation(r: np.ndarray, max_lag: int) -> float:
    """1 + 2·Σ ρ(lag) of the residual series, summed while ρ > 0.05 (at most ``max_lag``): the
    factor by which correlated residuals widen the interval of independent ones."""
    r = r - r.mean()
    var = float(r @ r)
    if var <= 0.0 or r.size < 4:
        return 1.0
    k = 1.0
    for lag in range(1, min(max_lag, r.size // 4) + 1):
        rho = float(r[:-lag] @ r[lag:]) / var
        if rho < 0.05:
            break
        k += 2.0 * rho
    return k


def _solve(
    fun: Callable[[Dict[str, float]], np.ndarray],
    params: Sequence[_Param],
    fixed: Dict[str, float],
    corr_lag: int,
) -> _Solution:
    """``least_squares`` over the free ``params`` (``fixed`` held), intervals from the Jacobian."""
    free = [p for p in params if p.name not in fixed]

    def values(x):
        v = dict(fixed)
        v.update({p.name: xi * p.scale for p, xi in zip(free, x)})
        return v

    x0 = np.array([p.x0 / p.scale for p in free])
    lo = np.array([p.lo / p.scale for p in free])
    hi = np.array([p.hi / p.scale for p in free])
    x0 = np.clip(x0, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
    res = least_squares(lambda x: fun(values(x)), x0, bounds=(lo, hi), method="trf", x_scale=1.0)
    r = res.fun
    n, k = r.size, len(free)
    dof = max(n - k, 1)
    s2 = float(r @ r) / dof
    infl = _correlation_inflation(r, corr_lag)
    ci = {}
    cov_p = np.zeros((k, k))
    if k:
        _, sv, vt = np.linalg.svd(res.jac, full_matrices=False)
        tol = sv.max() * max(res.jac.shape) * np.finfo(float).eps * 1e3 if sv.size else 0.0
        good = sv > tol
        cov = (vt[good].T / sv[good] ** 2) @ vt[good] * s2 * infl
        sc = np.array([p.scale for p in free])
        cov_p = cov * np.outer(sc, sc)
        null = vt[~good]
        for i, p in enumerate(free):
            if null.size and np.max(np.abs(null[:, i])) > 1e-6:
                ci[p.name] = math.inf
                cov_p[i, :] = cov_p[:, i] = math.inf
            else:
                ci[p.name] = _Z95 * math.sqrt(max(cov_p[i, i], 0.0))
    return _Solution(
        values(res.x),
        ci,
        math.sqrt(float(r @ r) / max(n, 1)),
        n,
        infl,
        cov_p,
        tuple(p.name for p in free),
    )


def _fit_dropping(
    fun: Callable[[Dict[str, float]], np.ndarray],
    params: Sequence[_Param],
    fixed: Dict[str, float],
    corr_lag: int,
    unresolved: Callable[[str, _Solution], Tuple[str, Dict[str, float]]],
    nuisance: Optional[set] = None,
) -> Tuple[_Solution, Dict[str, float], List[str]]:
    """Fit; while a free parameter's interval exceeds its limit, hold the worst one (and what
    goes with it) at the values ``unresolved(name, solution)`` gives with its message, and fit
    again. An empty hold keeps the parameter free as a nuisance (added to ``nuisance``): not
    identified, but its uncertainty stays in the other intervals. Returns (solution, held
    values, messages)."""
    fixed = dict(fixed)
    msgs: List[str] = []
    while True:
        sol = _solve(fun, params, fixed, corr_lag)
        worst, ratio = None, 1.0
        for p in params:
            if p.name in fixed or (nuisance is not None and p.name in nuisance):
                continue
            v, c = sol.values[p.name], sol.ci95[p.name]
            q = c / max(p.limit, p.limit_rel * abs(v)) if math.isfinite(c) else math.inf
            if q > ratio:
                worst, ratio = p, q
        if worst is None:
            return sol, fixed, msgs
        msg, hold = unresolved(worst.name, sol)
        msgs.append(msg)
        if not hold:
            if nuisance is None:
                raise ValueError("unresolved %s: nothing to hold and no nuisance set" % worst)
            nuisance.add(worst.name)
        fixed.update(hold)


def _estimates(params: Sequence[_Param], sol: _Solution, fixed: Dict[str, float]):
    return [
        Estimate(p.name, sol.values[p.name], p.unit, sol.ci95[p.name], p.key)
        for p in params
        if p.name not in fixed
    ]


# ------------------------------------------------------------------------------ valve


def _valve_model(cfg: AxisConfig, conductance: float, critical_ratio: float) -> ValveModel:
    """The core's valve model for a candidate C and b (the rest of ``cfg.valve`` nominal)."""
    v = dataclasses.replace(
        cfg.valve,
        sonic_conductance_m3_per_s_pa=conductance,
        critical_ratio=critical_ratio,
    )
    return ValveModel(dataclasses.replace(cfg, valve=v))


def _pressure_grid(cfg: AxisConfig, p_lo: float, p_hi: float, b_values=()) -> np.ndarray:
    """Pressures for the flow tables: uniform, plus the kinks of every edge's flow function (the
    critical and laminar ratios of the supply and exhaust edges) and a refinement where the
    laminar branch starts (equal pressures)."""
    g, v = cfg.gas, cfg.valve
    ps, pa = g.supply_pressure_pa, g.atmosphere_pressure_pa
    pts = [np.linspace(p_lo, p_hi, 2000)]
    fine = 1.0 - np.geomspace(1e-6, 3e-2, 120)
    pts += [ps * fine, ps / fine, pa * fine, pa / fine, [ps, pa]]
    for b in (v.critical_ratio, v.laminar_ratio, *b_values):
        pts.append([ps * b, pa / b])
    grid = np.unique(np.concatenate([np.asarray(p, float) for p in pts]))
    return grid[(grid >= p_lo) & (grid <= p_hi)]


class _ValveProblem:
    """Equation-error form of the chamber equations (2), (3) with the valve flows (4)-(5)."""

    def __init__(self, data: IdentData, windows: Optional[Dict[str, int]] = None):
        self.data = data
        cfg = data.config
        self.cfg = cfg
        self.vm0 = ValveModel(cfg)
        T = data.sample_period_s
        r = data.heat_ratio
        self.rRT = data.rRT_j_per_kg
        meas1, meas2, s1, s2, opening_u, mids, kidx, m1, m2 = ([] for _ in range(9))
        sig_p = []
        self.windows = []
        for sl in data.segments():
            n = sl.stop - sl.start
            p1, p2, y = data.p1_pa[sl], data.p2_pa[sl], data.y_m[sl]
            sp = max(noise_std(p1), noise_std(p2))
            sig_p.append(sp)
            w = (windows or {}).get("pressure") or savgol_window(sp, 2.0e4, 1, T, lo=9, hi=101)
            h = w // 2
            if n < w + 2:
                continue
            self.windows.append(w)
            d, _ = increment_kernel(w, T)
            # the model's pressures: a short smoothing, as the flows are not linear in them and
            # the derivative window would average fast pressure changes away
            wm = (windows or {}).get("model_pressure") or MODEL_PRESSURE_WINDOW
            ys = savgol_filter(y, w, 2, mode="interp")
            p1s = savgol_filter(p1, wm, 2, mode="interp")
            p2s = savgol_filter(p2, wm, 2, mode="interp")
            v1, v2 = data.volumes_m3(y)  # raw y: measured w = p·V^r carries no smoothing
            v1s, v2s = data.volumes_m3(ys)
            q1 = _valid(p1 * v1**r, d) / (self.rRT * v1s[h:n - h] ** (r - 1))  # fmt: skip
            q2 = -_valid(p2 * v2**r, d) / (self.rRT * v2s[h:n - h] ** (r - 1))  # fmt: skip
            mid = lambda a: 0.5 * (a[:-1] + a[1:])  # noqa: E731
            v1m, v2m = data.volumes_m3(mid(ys))
            u = data.u_v[sl][:-1]
            # validity of each output sample: every voltage of its window known, inside stroke
            bad_u = ~np.isfinite(u)
            bad_y = (ys < END_MARGIN_M) | (ys > data.stroke_m - END_MARGIN_M)
            bad = _valid(bad_u.astype(float), np.ones(2 * h)) > 0
            bad |= _valid(bad_y.astype(float), np.ones(w)) > 0
            ok = ~bad
            meas1.append(q1[ok])
            meas2.append(q2[ok])
            kidx.append(np.flatnonzero(ok))
            # per interval: weight T·V^(r-1) (smoothing kernel applied later), pressures, voltage
            s1.append(T * v1m ** (r - 1))
            s2.append(T * v2m ** (r - 1))
            mids.append((mid(p1s), mid(p2s)))
            opening_u.append(np.where(bad_u, self.vm0.u0, u))
            m1.append(v1s[h:n - h][ok] ** (r - 1))  # fmt: skip
            m2.append(v2s[h:n - h][ok] ** (r - 1))  # fmt: skip
        self.sigma_p = float(np.median(sig_p)) if sig_p else 0.0
        self.meas = np.concatenate(meas1 + meas2) if meas1 else np.zeros(0)
        self.seg = list(zip(s1, s2, mids, opening_u, kidx, m1, m2, self.windows))
        self.n = int(self.meas.size)
        all_p = np.concatenate([np.concatenate(m) for m in mids]) if mids else np.zeros(1)
        g = cfg.gas
        self.p_lo = min(float(all_p.min()), g.atmosphere_pressure_pa) * 0.9
        self.p_hi = max(float(all_p.max()), g.supply_pressure_pa) * 1.1
        self.u_all = np.concatenate(opening_u) if opening_u else np.zeros(0)
        self._tables: Dict[float, tuple] = {}

    # -- the model through the core's ValveModel
    def tables(self, conductance: float, critical_ratio: float):
        """Flow per unit opening of every edge, ``ValveModel.flows(±1, p, p)`` on a pressure
        grid: (grid, q_m1 for o = +1, q_m2 for o = +1, q_m1 for o = -1, q_m2 for o = -1). The
        flows are proportional to C: tabulated once per b at C = 1."""
        t = self._tables.get(critical_ratio)
        if t is None:
            vm = _valve_model(self.cfg, 1.0, critical_ratio)
            grid = _pressure_grid(self.cfg, self.p_lo, self.p_hi, (critical_ratio,))
            pos = np.array([vm.flows(1.0, p, p) for p in grid])
            neg = np.array([vm.flows(-1.0, p, p) for p in grid])
            t = (grid, pos[:, 0], pos[:, 1], neg[:, 0], neg[:, 1])
            if len(self._tables) > 64:
                self._tables.clear()
            self._tables[critical_ratio] = t
        return (t[0], *(conductance * q for q in t[1:]))

    def opening_of(self, null_v: float, dead_zone_v: float):
        """``ValveModel.opening`` of a candidate U0, u_dz as a function of U (piecewise linear:
        exact on a grid holding its corners)."""
        v = dataclasses.replace(self.cfg.valve, null_voltage_v=null_v, dead_zone_v=dead_zone_v)
        vm = ValveModel(dataclasses.replace(self.cfg, valve=v))
        vp = self.cfg.valve
        s = vp.full_opening_v
        lo, hi = vp.voltage_min_v, vp.voltage_max_v
        corners = [null_v + k for k in (-s, -dead_zone_v, 0.0, dead_zone_v, s)]
        grid = np.unique(np.clip([lo - 1, lo, hi, hi + 1, *corners], lo - 1, hi + 1))
        ov = _tabulate(vm.opening, grid)
        return lambda u: np.interp(u, grid, ov)

    def flows(self, th: Dict[str, float]):
        """Modelled mass flows (q_m1, q_m2) [kg/s] of every kept output sample, filtered as the
        measured ones."""
        grid, a1, a2, b1, b2 = self.tables(th["C"], th["b"])
        opening = self.opening_of(th["U0"], th["u_dz"])
        out1, out2 = [], []
        for s1, s2, (p1m, p2m), u, k, m1, m2, w in self.seg:
            o = opening(u)
            pos = o > 0.0
            f1 = np.abs(o) * np.where(pos, np.interp(p1m, grid, a1), np.interp(p1m, grid, b1))
            f2 = np.abs(o) * np.where(pos, np.interp(p2m, grid, a2), np.interp(p2m, grid, b2))
            _, e = increment_kernel(w, self.data.sample_period_s)
            out1.append(_valid(s1 * f1, e)[k] / m1)
            out2.append(_valid(s2 * f2, e)[k] / m2)
        return np.concatenate(out1 + out2)

    def residual(self, th: Dict[str, float]) -> np.ndarray:
        """Measured minus modelled mass flow [g/s]."""
        return (self.meas - self.flows(th)) * 1e3

    # -- excitation
    def intervals(self, null_v: float):
        """Per interval: |U - U0| and the pressure ratio of the active edge of each chamber."""
        g = self.cfg.gas
        du, x = [], []
        for _, _, (p1m, p2m), u, _, _, _, _ in self.seg:
            c = self.cfg.valve.polarity * (u - null_v)
            x1 = np.where(c > 0, p1m / g.supply_pressure_pa, g.atmosphere_pressure_pa / p1m)
            x2 = np.where(c > 0, g.atmosphere_pressure_pa / p2m, p2m / g.supply_pressure_pa)
            du += [np.abs(c), np.abs(c)]
            x += [x1, x2]
        return np.concatenate(du), np.concatenate(x)

    def curve(self, th: Dict[str, float], step_v: float = 0.25) -> ValveCurve:
        """Per-edge conductance against U (bins of ``step_v``), a linear least-squares fit with
        b and U0 of ``th``: the flows of a bin's sample intervals are C_bin·(full-opening flow
        per unit conductance)."""
        vp = self.cfg.valve
        edges_bins = np.arange(vp.voltage_min_v, vp.voltage_max_v + step_v / 2, step_v)
        centres = 0.5 * (edges_bins[:-1] + edges_bins[1:])
        nb = centres.size
        grid, a1, a2, b1, b2 = self.tables(1.0, th["b"])
        names = ("supply->1", "1->exhaust", "supply->2", "2->exhaust")
        cond = np.full((nb, 4), np.nan)
        half = np.full((nb, 4), np.nan)
        count = np.zeros((nb, 4), int)
        T = self.data.sample_period_s
        for chamber, (ta, tb, e_pos, e_neg) in enumerate(((a1, b1, 0, 1), (a2, b2, 3, 2))):
            cols, col_ids, per_seg = [], [], []
            for s1, s2, (p1m, p2m), u, k, m1, m2, w in self.seg:
                pm, s, m = (p1m, s1, m1) if chamber == 0 else (p2m, s2, m2)
                pos = vp.polarity * (u - th["U0"]) > 0
                # signed flow per unit conductance (negative for o < 0: q_m1, q_m2 reverse)
                unit = np.where(pos, np.interp(pm, grid, ta), np.interp(pm, grid, tb))
                ib = np.clip(np.searchsorted(edges_bins, u, side="right") - 1, 0, nb - 1)
                per_seg.append((s, unit, ib, pos, k, m, w))
            for ib_ in range(nb):
                for pos_ in (True, False):
                    n_int = sum(int(((ib == ib_) & (pos == pos_)).sum())
                                for _, _, ib, pos, _, _, _ in per_seg)  # fmt: skip
                    if n_int == 0:
                        continue  # (every interval keeps a column: a missing one biases all)
                    col = []
                    for s, unit, ib, pos, k, m, w in per_seg:
                        _, e = increment_kernel(w, T)
                        sel = (ib == ib_) & (pos == pos_)
                        col.append(_valid(s * unit * sel, e)[k] / m)
                    cols.append(np.concatenate(col))
                    col_ids.append((ib_, e_pos if pos_ else e_neg, n_int))
            nk = sum(x[4].size for x in per_seg)
            start = 0 if chamber == 0 else self.n // 2
            meas = self.meas[start:start + nk]  # fmt: skip
            if not cols:
                continue
            X = np.column_stack(cols)
            sc = np.maximum(np.abs(X).max(axis=0), 1e-30)
            res = least_squares(lambda c: (X @ c - meas) / 1e-3, np.zeros(X.shape[1]),
                                jac=lambda c: X / 1e-3, method="lm")  # fmt: skip
            s2_ = float(res.fun @ res.fun) / max(res.fun.size - X.shape[1], 1)
            infl = _correlation_inflation(res.fun, 4 * max(self.windows))
            Xs = X / sc / 1e-3
            cov = np.linalg.pinv(Xs.T @ Xs) * s2_ * infl
            for j, (ib_, edge, n_int) in enumerate(col_ids):
                if n_int < MIN_SAMPLES // 4:
                    continue  # too few intervals to show
                cond[ib_, edge] = res.x[j]
                half[ib_, edge] = _Z95 * math.sqrt(max(cov[j, j], 0.0)) / sc[j]
                count[ib_, edge] = n_int
        # each bin at its samples' mean voltage, the model averaged over the same samples (the
        # opening is not linear across a bin: at its centre it misstates the bin's mean)
        opening = self.opening_of(th["U0"], th["u_dz"])
        u_all = np.concatenate([x[3] for x in self.seg]) if self.seg else np.zeros(0)
        u_all = u_all[np.isfinite(u_all)]
        ib_all = np.clip(np.searchsorted(edges_bins, u_all, side="right") - 1, 0, nb - 1)
        o_all = np.abs(opening(u_all))
        u_mean, model = centres.copy(), th["C"] * np.abs(opening(centres))
        for ib_ in np.unique(ib_all):
            sel = ib_all == ib_
            u_mean[ib_], model[ib_] = u_all[sel].mean(), th["C"] * o_all[sel].mean()
        return ValveCurve(u_mean, names, cond, half, count, model)


_VALVE_LABEL = {"C": "conductance", "b": "critical ratio", "U0": "null voltage",
                "u_dz": "dead zone"}  # fmt: skip


def fit_valve(data: IdentData, windows: Optional[Dict[str, int]] = None) -> FitResult:
    """Sonic conductance C, critical ratio b, null voltage U0 and dead zone u_dz (docs/MODEL.md
    §3.2-§3.3) from the chamber equations (2), (3); ``valve.full_opening_v``, ``laminar_ratio``
    stay nominal. Parameters without excitation are named in ``not_identified``."""
    out = FitResult("valve", residual_unit="g/s")
    vp = data.config.valve
    prob = _ValveProblem(data, windows)
    out.samples = prob.n
    if prob.n < MIN_SAMPLES:
        out.not_identified.append(
            "valve: only %d usable samples (the segments are shorter than the derivative "
            "window, or every voltage is unknown): conductance, critical ratio, null voltage "
            "and dead zone not identifiable" % prob.n
        )
        return out
    w = sorted(set(prob.windows))
    out.notes.append(
        "pressure noise %.0f Pa: derivative window %s samples"
        % (prob.sigma_p, "/".join(map(str, w)))
    )
    du, x = prob.intervals(vp.null_voltage_v)
    opened = du > OPEN_V
    nominal = {
        "C": vp.sonic_conductance_m3_per_s_pa,
        "b": vp.critical_ratio,
        "U0": vp.null_voltage_v,
        "u_dz": vp.dead_zone_v,
    }
    params = [
        _Param("C", "m^3/(s Pa)", nominal["C"], nominal["C"] * 1e-3, 1e-6, nominal["C"],
               0.0, "model.valve_sonic_conductance_m3_per_s_pa", limit_rel=0.25),
        _Param("b", "-", nominal["b"], 0.02, vp.laminar_ratio - 0.01, 0.1, 0.1,
               "model.valve_critical_ratio"),
        _Param("U0", "V", nominal["U0"], vp.voltage_min_v + 0.5, vp.voltage_max_v - 0.5, 1.0,
               0.25, "model.valve_null_voltage_v"),
        _Param("u_dz", "V", max(nominal["u_dz"], 0.05), 0.0, 0.8 * vp.full_opening_v, 0.1,
               0.25, "model.valve_dead_zone_v"),
    ]  # fmt: skip
    fixed: Dict[str, float] = {}
    if int(opened.sum()) < MIN_SAMPLES:
        out.not_identified.append(
            "valve: only %d samples with |U - U0| > %g V: conductance, critical ratio, null "
            "voltage and dead zone not identifiable" % (int(opened.sum()), OPEN_V)
        )
        return out
    b0 = vp.critical_ratio
    subsonic = opened & (x > b0 + 0.05) & (x < 0.95)
    if int(subsonic.sum()) < MIN_SAMPLES:
        out.not_identified.append(
            "valve: %d samples with |U - U0| > %g V in the subsonic range (pressure ratio "
            "%.2f-0.95): critical ratio not identifiable" % (int(subsonic.sum()), OPEN_V, b0 + 0.05)
        )
        fixed["b"] = b0
    c_side = vp.polarity * (prob.u_all - vp.null_voltage_v)
    n_pos, n_neg = int((c_side > OPEN_V).sum()), int((c_side < -OPEN_V).sum())
    if min(n_pos, n_neg) < MIN_SAMPLES:
        out.not_identified.append(
            "valve: the valve opened by more than %g V only towards %s (%d against %d samples): "
            "null voltage and dead zone not identifiable"
            % (OPEN_V, "+" if n_pos > n_neg else "-", max(n_pos, n_neg), min(n_pos, n_neg))
        )
        fixed["U0"], fixed["u_dz"] = nominal["U0"], nominal["u_dz"]

    def unresolved(n, sol):
        label = _VALVE_LABEL[n]
        msg = "valve: %s not identifiable from these data (95 %% interval ±%.3g %s)" % (
            label,
            sol.ci95[n],
            next(p.unit for p in params if p.name == n),
        )
        return msg, {n: nominal[n]}

    sol, fixed, msgs = _fit_dropping(
        prob.residual, params, fixed, 4 * max(prob.windows), unresolved
    )
    out.not_identified += msgs
    out.estimates = _estimates(params, sol, fixed)
    out.assumed = {k: v for k, v in fixed.items()}
    keys = {"C": "valve.sonic_conductance_m3_per_s_pa", "b": "valve.critical_ratio",
            "U0": "valve.null_voltage_v", "u_dz": "valve.dead_zone_v"}  # fmt: skip
    for n, val in fixed.items():
        out.notes.append(
            "%s held at its nominal value %g (%s): the identified values are conditional on it"
            % (_VALVE_LABEL[n], val, keys[n])
        )
    out.rms_residual = sol.rms
    out.notes.append(
        "u_full = %g V (valve.full_opening_v) taken as nominal; C is the conductance at that "
        "opening" % vp.full_opening_v
    )
    if out.estimates:
        try:
            out.curve = prob.curve(sol.values)
        except (np.linalg.LinAlgError, ValueError) as exc:
            out.notes.append("per-edge conductance curve not computed: %s" % exc)
    return out


# ------------------------------------------------------------------------------ mechanics


def _steady_force_table(vmax: float, vmin: float):
    """Velocities for the steady-state friction table: both signs, geometric in |v|."""
    mag = np.geomspace(max(vmin, 1e-5) * 0.5, max(vmax, 1e-3) * 1.5, 1500)
    return np.concatenate([-mag[::-1], mag])


def steady_friction(
    coulomb_n: float, static_n: float, stribeck_m_s: float, viscous_n_s_per_m: float
) -> LuGre:
    """The core's LuGre model of a candidate Stribeck curve (σ0, σ1 irrelevant to it)."""
    return LuGre(
        FrictionParams(
            coulomb_n=coulomb_n,
            static_n=static_n,
            stribeck_velocity_m_s=stribeck_m_s,
            sigma2_n_s_per_m=viscous_n_s_per_m,
        )
    )


class _MechanicsProblem:
    """Equation-error form of the piston equation (6) in steady sliding:
    ``M·D2(y) = E2[A·(p1 - p2) - F_ss(ẏ) + F_0]``, D2 the Savitzky-Golay second derivative, E2
    the same filter as a weighted sum of the accelerations it measures."""

    def __init__(
        self, data: IdentData, windows: Optional[Dict[str, int]] = None, v_floor: float = 0.0
    ):
        T = data.sample_period_s
        A = data.area_m2
        self.T = T
        acc, force_f, keep, vel_all, ks, kern = [], [], [], [], [], []
        var_a, var_f = [], []
        sig_y = []
        self.windows = []
        self.v_min = 0.0
        for sl in data.segments():
            y = data.y_m[sl]
            n = y.size
            sy = noise_std(y)
            sig_y.append(sy)
            wv = (windows or {}).get("velocity") or savgol_window(sy, 1.0e-3, 1, T, lo=7, hi=151)
            wa = (windows or {}).get("acceleration") or savgol_window(sy, 0.02, 2, T, 9, 201)
            ha, hv = wa // 2, wv // 2
            if n < wa + wv + 2:
                continue
            self.windows.append(wa)
            sv = sy * math.sqrt(12.0 / wv**3) / T
            v_min = max(2.0e-3, 3.0 * sv, v_floor)
            self.v_min = max(self.v_min, v_min)
            v = savgol_filter(y, wv, 2, deriv=1, delta=T, mode="interp")
            d2, f = curvature_kernel(wa, T)
            a = _valid(y, d2)  # at samples ha..n-ha-1
            ys = savgol_filter(y, wv, 2, mode="interp")
            # the window of every output sample: steady sliding, one sign, inside the stroke
            slow = np.abs(v) < v_min
            inside = (ys > END_MARGIN_M) & (ys < data.stroke_m - END_MARGIN_M)
            box = np.ones(wa)
            bad = _valid((slow | ~inside).astype(float), box) > 0
            sign_mix = np.abs(_valid(np.sign(v), box)) < wa - 0.5
            vk = v[ha:n - ha]  # fmt: skip
            quasi = np.abs(a) <= 0.05 * vk**2 / PRESLIDING_MAX_M
            ok = ~bad & ~sign_mix & quasi
            edge = np.zeros(ok.size, bool)
            edge[: hv] = edge[ok.size - hv:] = True  # fmt: skip
            ok &= ~edge
            k = np.flatnonzero(ok)
            if k.size == 0:
                continue
            acc.append(a[k])
            force_f.append(_valid(A * (data.p1_pa[sl] - data.p2_pa[sl])[1:-1], f)[k] * T * T)
            # noise variances of both sides of (6) after their filters (errors in variables)
            sp2 = noise_std(data.p1_pa[sl]) ** 2 + noise_std(data.p2_pa[sl]) ** 2
            var_a.append(np.full(k.size, sy**2 * float(d2 @ d2)))
            var_f.append(np.full(k.size, A**2 * sp2 * float(f @ f) * T**4))
            vel_all.append(v)
            ks.append(k)
            kern.append(f)
            keep.append(vk[k])
        self.sigma_y = float(np.median(sig_y)) if sig_y else 0.0
        self.acc = np.concatenate(acc) if acc else np.zeros(0)
        self.force = np.concatenate(force_f) if force_f else np.zeros(0)
        self.v = np.concatenate(keep) if keep else np.zeros(0)
        self.parts = list(zip(vel_all, ks, kern))
        self.n = int(self.acc.size)
        self.var_a = np.concatenate(var_a) if var_a else np.zeros(0)
        self.var_f = np.concatenate(var_f) if var_f else np.zeros(0)
        self.mass_ref_kg = 1.0
        vmax = max((float(np.abs(v).max()) for v in vel_all), default=1.0)
        self.v_grid = _steady_force_table(vmax, 1e-4)
        # E2 of sgn(v) and v (linear pieces), for start values
        self.e_sgn = self._filtered(lambda v: np.sign(v))
        self.e_v = self._filtered(lambda v: v)

    def _filtered(self, fn) -> np.ndarray:
        out = [_valid(fn(v)[1:-1], f)[k] * self.T * self.T for v, k, f in self.parts]
        return np.concatenate(out) if out else np.zeros(0)

    def residual(self, th: Dict[str, float]) -> np.ndarray:
        """Measured minus modelled acceleration (6) [m/s²], weighted as an errors-in-variables
        (Deming) fit: both the acceleration and the pressure force are noisy, so each residual
        is divided by its standard deviation ``√(σ_a² + σ_F²/M²)`` (scaled to its value at
        ``mass_ref_kg``). Plain least squares would attenuate 1/M by the force noise, and
        bias M upwards; with known noise variances this is consistent."""
        fr = steady_friction(th["F_C"], th["F_C"] + th["dF"], th["v_s"], th["sigma2"])
        table = _tabulate(fr.steady_state_force, self.v_grid)
        e_f = self._filtered(lambda v: np.interp(v, self.v_grid, table))
        r = self.acc - (self.force - e_f + th["F0"]) / th["M"]
        ref = self.var_a + self.var_f / self.mass_ref_kg**2
        now = self.var_a + self.var_f / th["M"] ** 2
        ok = now > 0.0
        return np.where(ok, r * np.sqrt(np.where(ok, ref, 1.0) / np.where(ok, now, 1.0)), r)


def fit_mechanics(data: IdentData, windows: Optional[Dict[str, int]] = None) -> FitResult:
    """Moving mass M and the LuGre steady state (F_C, F_S, v_s, σ2) from the piston equation (6)
    in steady sliding, with a constant force F_0 (external load, pressure offsets)."""
    out = FitResult("friction", residual_unit="N (M·ÿ)")
    prob = _MechanicsProblem(data, windows)
    out.samples = prob.n
    if prob.n < MIN_SAMPLES:
        out.not_identified.append(
            "friction: only %d samples of steady sliding (|v| > %.3g m/s, one direction, "
            "constant-velocity enough for the LuGre steady state): mass, Coulomb force, static "
            "force, Stribeck velocity and viscous coefficient not identifiable"
            % (prob.n, prob.v_min)
        )
        return out
    out.notes.append(
        "position noise %.3g µm: acceleration window %s samples, slowest sliding used %.3g m/s"
        % (prob.sigma_y * 1e6, "/".join(map(str, sorted(set(prob.windows)))), prob.v_min)
    )
    # start values: the linear problem without the Stribeck hump (least_squares, linear)
    X = np.column_stack([prob.acc, prob.e_sgn, prob.e_v, -np.ones(prob.n)])
    lin = least_squares(lambda c: X @ c - prob.force, np.array([1.0, 10.0, 10.0, 0.0]),
                        jac=lambda c: X, method="lm")  # fmt: skip
    m0, fc0, s20, f00 = lin.x
    m0 = m0 if m0 > 0 else data.config.estimator.mass_kg
    prob.mass_ref_kg = m0
    fc0 = max(fc0, 0.1)
    params = [
        _Param("M", "kg", m0, 1e-3, 1e4, max(m0, 0.1), 0.0, "model.mass_kg", limit_rel=0.25),
        _Param("F_C", "N", fc0, 0.0, 2e5, max(fc0, 1.0), 1.0, "model.coulomb_n", limit_rel=0.25),
        _Param("dF", "N", 0.25 * fc0, 0.0, 2e5, max(fc0, 1.0), 1.0, None, limit_rel=0.5),
        _Param("v_s", "m/s", 0.01, 1e-4, 1.0, 0.01, 0.0, "model.stribeck_velocity_m_s",
               limit_rel=0.5),
        _Param("sigma2", "N s/m", max(s20, 1.0), 0.0, 1e5, max(abs(s20), 10.0), 2.0,
               "model.viscous_n_s_per_m", limit_rel=0.25),
        _Param("F0", "N", f00, -2e5, 2e5, 10.0, math.inf, None),
    ]  # fmt: skip
    fixed: Dict[str, float] = {}
    n_low = int((np.abs(prob.v) < STRIBECK_BAND_M_S).sum())
    no_stribeck = "static force and Stribeck velocity not identifiable"
    if n_low < MIN_SAMPLES:
        out.not_identified.append(
            "friction: no constant-velocity passes below %g m/s (%d samples of steady sliding "
            "there): %s" % (STRIBECK_BAND_M_S, n_low, no_stribeck)
        )
        fixed.update(dF=0.0, v_s=0.01)
    m_fallback = data.config.estimator.mass_kg

    def unresolved(name, sol):
        if name in ("dF", "v_s"):
            return (
                "friction: the Stribeck hump is not resolved by these data (v_s = %.3g ± %.3g "
                "m/s, F_S - F_C = %.3g ± %.3g N): %s"
                % (sol.values["v_s"], sol.ci95["v_s"], sol.values["dF"], sol.ci95["dF"],
                   no_stribeck),
                {"dF": 0.0, "v_s": 0.01},
            )  # fmt: skip
        if name == "M":
            rms_a = float(np.sqrt(np.mean(prob.acc**2)))
            what = (
                "friction: accelerations in steady sliding too small (RMS %.3g m/s², mass "
                "%.3g ± %.3g kg): mass not identifiable" % (rms_a, sol.values["M"], sol.ci95["M"])
            )
            if math.isfinite(sol.ci95["M"]):  # a nuisance: its uncertainty stays in the others
                return what + "; the friction intervals include its uncertainty", {}
            return what + "; the fit assumes estimator.mass_kg = %g kg" % m_fallback, {
                "M": m_fallback
            }
        label = {"F_C": "Coulomb force", "sigma2": "viscous coefficient"}[name]
        return (
            "friction: %s not identifiable from these data (%.3g ± %.3g; held there for the "
            "other parameters)" % (label, sol.values[name], sol.ci95[name]),
            {name: sol.values[name]},
        )

    nuisance: set = set()
    sol, fixed, msgs = _fit_dropping(
        prob.residual, params, fixed, 4 * max(prob.windows), unresolved, nuisance
    )
    if "dF" in fixed:  # Coulomb + viscous: refit where the hump has decayed
        fast = _MechanicsProblem(data, windows, v_floor=HUMP_FREE_M_S)
        if fast.n >= MIN_SAMPLES:
            out.notes.append(
                "without the Stribeck hump the fit uses sliding at >= %g m/s only (%d of %d "
                "samples)" % (HUMP_FREE_M_S, fast.n, prob.n)
            )
            fast.mass_ref_kg = prob.mass_ref_kg
            hold = {k: fixed[k] for k in ("dF", "v_s")}
            msgs = [m for m in msgs if m.startswith("friction: the Stribeck hump")]
            prob = fast
            nuisance = set()
            sol, fixed, more = _fit_dropping(
                prob.residual, params, hold, 4 * max(prob.windows), unresolved, nuisance
            )
            msgs += more
            out.samples = prob.n
        else:
            out.notes.append(
                "only %d samples of sliding at >= %g m/s: the fit without the Stribeck hump "
                "uses the slower sliding too, where the hump biases it" % (fast.n, HUMP_FREE_M_S)
            )
    out.not_identified += msgs
    out.rms_residual = sol.rms * sol.values["M"]  # as a force: M·(ÿ measured - ÿ modelled)
    out.assumed = {k: v for k, v in fixed.items() if k in ("M",)}
    if "M" in fixed:
        out.notes.append(
            "mass held at estimator.mass_kg = %g kg: the friction values are conditional on it"
            % fixed["M"]
        )
    if "M" in nuisance:
        out.assumed["M"] = sol.values["M"]
        out.notes.append(
            "mass not identified (%.3g ± %.3g kg, not written): the friction values are those "
            "of this mass, their intervals include its uncertainty"
            % (sol.values["M"], sol.ci95["M"])
        )
    if "dF" in fixed:
        out.notes.append(
            "no Stribeck hump in the model (F_S = F_C): F_C and sigma2 are those of Coulomb + "
            "viscous friction"
        )
    v = sol.values
    for p in params:
        if p.name in fixed or p.name in nuisance or p.name == "dF":
            continue
        if p.name == "F0":
            out.estimates.append(Estimate("F_0", v["F0"], "N", sol.ci95["F0"], None))
            continue
        out.estimates.append(Estimate(p.name, v[p.name], p.unit, sol.ci95[p.name], p.key))
        if p.name == "F_C" and "dF" not in fixed:
            out.estimates.append(
                Estimate("F_S", v["F_C"] + v["dF"], "N", sol.ci95_of({"F_C": 1.0, "dF": 1.0}),
                         "model.static_n")
            )  # fmt: skip
    order = {"M": 0, "F_C": 1, "F_S": 2, "v_s": 3, "sigma2": 4, "F_0": 5}
    out.estimates.sort(key=lambda e: order[e.name])
    return out


# ------------------------------------------------------------------------------ presliding


def _lugre(mech: Dict[str, float], sigma0: float, sigma1: float) -> LuGre:
    """The core's LuGre model with the identified steady state and a candidate σ0, σ1."""
    return LuGre(
        FrictionParams(
            sigma0_n_per_m=sigma0,
            sigma1_n_s_per_m=sigma1,
            sigma2_n_s_per_m=mech["sigma2"],
            coulomb_n=mech["F_C"],
            static_n=mech["F_S"],
            stribeck_velocity_m_s=mech["v_s"],
        )
    )


def _direction(v: np.ndarray, band: float) -> np.ndarray:
    """Direction of motion with hysteresis: +1 or -1 once |v| exceeds ``band``, held until the
    velocity exceeds it the other way (0 before the first time)."""
    sgn = np.where(v > band, 1, np.where(v < -band, -1, 0))
    idx = np.where(sgn != 0, np.arange(v.size), 0)
    np.maximum.accumulate(idx, out=idx)
    out = sgn[idx]
    return out


class _PreslidingProblem:
    """Slow motion (dwells, slow reversals): the friction force A·(p1 - p2) + F_0 - M·ÿ against
    the LuGre model integrated along the measured (smoothed) path with the core's exact bristle
    update. Any travel contracts two bristle states towards each other by exp(-σ0·|Δy|/g), so
    each stretch of slow samples is integrated from z = 0 starting :data:`PRESLIDING_FORGET_M` of
    travel before it."""

    def __init__(self, data: IdentData, mech: Dict[str, float], window: Optional[int] = None):
        T = data.sample_period_s
        self.mech = mech
        #: per stretch: (velocity path, measured friction, compared samples, index of its free
        #: start state or None, time step [s])
        self.parts = []
        self.samples = 0
        self.free_starts = 0
        self.windows = []
        sig_f, sig_y = [], []
        self.reversals = 0
        for sl in data.segments():
            y = data.y_m[sl]
            n = y.size
            sy = noise_std(y)
            w = window or savgol_window(sy, PRESLIDING_VELOCITY_NOISE_M_S, 1, T, lo=9, hi=301)
            if n < 3 * w:
                continue
            # the smoothed path, every dec-th sample (the window smooths over many anyway)
            dec = max(1, w // 20)
            v = savgol_filter(y, w, 2, deriv=1, delta=T, mode="interp")[::dec]
            a = savgol_filter(y, w, 3, deriv=2, delta=T, mode="interp")[::dec]
            dp = savgol_filter(data.p1_pa[sl] - data.p2_pa[sl], w, 2, mode="interp")[::dec]
            f = data.area_m2 * dp + mech["F0"] - mech["M"] * a
            # slow, and slowly changing: the smoothed path follows the motion
            slow = (np.abs(v) < PRESLIDING_SLOW_M_S) & (
                np.abs(a) * w * T < 2.0 * PRESLIDING_SLIDING_M_S
            )
            travel = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(
                savgol_filter(y, w, 2, mode="interp")[::dec])))])  # fmt: skip
            n = v.size
            wd = max(w // dec, 1)
            use = slow.copy()
            use[:wd] = use[n - wd:] = False  # fmt: skip
            if use.sum() * dec < MIN_SAMPLES // 4:
                continue
            direction = _direction(v, 0.2 * PRESLIDING_SLIDING_M_S)
            n_part = 0
            # before PRESLIDING_FORGET_M of travel: one stretch from the segment start, its
            # bristle state at the start a parameter of the fit
            early = np.flatnonzero(use & (travel < PRESLIDING_FORGET_M))
            if early.size * dec >= 20:
                sel = slice(0, int(early[-1]) + 1)
                self.parts.append((v[sel], f[sel], early, self.free_starts, dec * T))
                self.samples += early.size * dec
                self.free_starts += 1
                self.reversals += int(np.count_nonzero(np.diff(direction[early]) != 0))
                n_part += 1
            # later stretches, each with its run-in of PRESLIDING_FORGET_M from z = 0
            idx = np.flatnonzero(use & (travel >= PRESLIDING_FORGET_M))
            cut = np.flatnonzero(np.diff(idx) > 1) + 1
            for run in np.split(idx, cut) if idx.size else ():
                if run.size * dec < 20:
                    continue
                i0 = int(np.searchsorted(travel, travel[run[0]] - PRESLIDING_FORGET_M)) - 1
                i0 = max(i0, 0)
                sel = slice(i0, int(run[-1]) + 1)
                self.parts.append((v[sel], f[sel], run - i0, None, dec * T))
                self.samples += run.size * dec
                self.reversals += int(np.count_nonzero(np.diff(direction[run]) != 0))
                n_part += 1
            if n_part:
                self.windows.append(w)
                raw = data.area_m2 * (data.p1_pa[sl] - data.p2_pa[sl])
                sig_f.append(noise_std(raw) * math.sqrt(1.5 / w))
                sig_y.append(sy * math.sqrt(1.5 / w))
        self.sigma_f = float(np.median(sig_f)) if sig_f else 0.0
        self.sigma_y = float(np.median(sig_y)) if sig_y else 0.0
        self.n = sum(p[2].size for p in self.parts)

    def predict(self, sigma0: float, sigma1: float, starts: Sequence[float] = ()):
        """LuGre friction [N] at the compared samples of every stretch; ``starts``: the free
        start states as fractions of the largest bristle deflection F_S/σ0."""
        fr = _lugre(self.mech, sigma0, sigma1)
        force, advance = fr.force, fr.advance_z
        out = []
        for v, _, use, j, T in self.parts:
            z = 0.0 if j is None else starts[j] * self.mech["F_S"] / sigma0
            pred = np.empty(v.size)
            for i, vi in enumerate(v.tolist()):
                pred[i] = force(vi, z)
                z = advance(z, vi, T)
            out.append(pred[use])
        return out

    def residual(self, th: Dict[str, float]) -> np.ndarray:
        """Measured minus LuGre friction [N] at every compared sample."""
        starts = [th["z%d" % j] for j in range(self.free_starts)]
        pred = self.predict(th["sigma0"], th["sigma1"], starts)
        return np.concatenate([part[1][part[2]] - p for part, p in zip(self.parts, pred)])


def _presliding_unresolved(name: str, sol: _Solution) -> Tuple[str, Dict[str, float]]:
    """What the presliding fit holds when ``name`` is the worst-determined parameter."""
    if name.startswith("z"):  # a segment's start state (a gap's): held, never sigma0
        return (
            "presliding: the bristle state where a segment starts after a gap (%s) is not "
            "determined by its samples: held at 0" % name,
            {name: 0.0},
        )
    if name == "sigma1":
        return (
            "presliding: bristle damping sigma1 not identifiable (%.3g ± %.3g N s/m): the "
            "presliding velocities are too small for sigma1·dz/dt to stand out of the "
            "force noise" % (sol.values["sigma1"], sol.ci95["sigma1"]),
            {"sigma1": 0.0},
        )
    return (
        "presliding: bristle stiffness sigma0 not identifiable (%.3g ± %.3g N/m)"
        % (sol.values["sigma0"], sol.ci95["sigma0"]),
        {"sigma0": sol.values["sigma0"]},
    )


def fit_presliding(
    data: IdentData, mechanics: FitResult, window: Optional[int] = None
) -> FitResult:
    """LuGre bristle stiffness σ0 and damping σ1 (docs/MODEL.md §4.1) from slow velocity
    reversals, with the steady state of ``mechanics`` (which must have identified M, F_C, F_S,
    v_s and σ2). Not identified (and named) when the presliding displacement F_S/σ0 is not
    resolved above the position noise, or the force does not follow the bristle model along
    the measured path (micro-motions below the sensor's resolution)."""
    out = FitResult("presliding", residual_unit="N")
    need = ("F_C", "F_S", "v_s", "sigma2")
    missing = [n for n in need if mechanics.get(n) is None]
    if mechanics.get("M") is None and "M" not in mechanics.assumed:
        missing.insert(0, "M")
    if missing:
        out.not_identified.append(
            "presliding: the steady-state friction fit did not identify %s: bristle stiffness "
            "sigma0 and damping sigma1 not identifiable" % ", ".join(missing)
        )
        return out
    mech = {n: mechanics.value(n) for n in need}
    mech["M"] = mechanics.value("M") or mechanics.assumed["M"]
    mech["F0"] = mechanics.value("F_0") or 0.0
    prob = _PreslidingProblem(data, mech, window)
    out.samples = prob.samples
    if not prob.parts or prob.reversals == 0:
        out.not_identified.append(
            "presliding: no slow motion with a reversal (below %g m/s, after %g mm of travel): "
            "bristle stiffness sigma0 and damping sigma1 not identifiable"
            % (PRESLIDING_SLOW_M_S, PRESLIDING_FORGET_M * 1e3)
        )
        return out
    w = max(prob.windows)
    sy_s = prob.sigma_y
    out.notes.append(
        "%d slow reversal(s), %d samples below %g m/s, smoothing window %d samples (position "
        "noise %.3g µm after smoothing)"
        % (prob.reversals, prob.samples, PRESLIDING_SLOW_M_S, w, sy_s * 1e6)
    )
    # start: the best of a coarse scan of presliding distances F_S/σ0 from 1 mm to 1 µm
    scan = mech["F_S"] / np.geomspace(1e-3, 1e-6, 13)
    starts = {"z%d" % j: 0.0 for j in range(prob.free_starts)}
    cost = [float(np.sum(prob.residual({"sigma0": s0, "sigma1": 0.0, **starts}) ** 2))
            for s0 in scan]  # fmt: skip
    s0_start = float(scan[int(np.argmin(cost))])
    params = [
        _Param("sigma0", "N/m", s0_start, mech["F_S"] / 1e-3, 1e9, s0_start, 0.0,
               "model.sigma0_n_per_m", limit_rel=0.25),
        _Param("sigma1", "N s/m", 100.0, 0.0, 1e5, 100.0, 0.0, "model.sigma1_n_s_per_m",
               limit_rel=0.5),
    ]  # fmt: skip
    # the bristle state where a segment starts without enough travel before its slow motion
    params += [
        _Param("z%d" % j, "-", 0.0, -1.0, 1.0, 1.0, math.inf) for j in range(prob.free_starts)
    ]

    sol, fixed, msgs = _fit_dropping(prob.residual, params, {}, 4 * w, _presliding_unresolved)
    out.notes += [m for m in msgs if "bristle state" in m]
    msgs = [m for m in msgs if "bristle state" not in m]
    out.rms_residual = sol.rms
    s0 = sol.values["sigma0"]
    disp = mech["F_S"] / s0
    reason = None
    if sol.rms > PRESLIDING_CONSISTENCY * max(prob.sigma_f, PRESLIDING_FORCE_FLOOR_N):
        reason = (
            "presliding: the friction force does not follow the LuGre bristle model along the "
            "measured path (RMS %.3g N against %.3g N of force noise): micro-motions below "
            "the position resolution or transients faster than the smoothing; bristle "
            "stiffness sigma0 not identifiable" % (sol.rms, prob.sigma_f)
        )
        msgs = [m for m in msgs if "stiffness" not in m]
    elif "sigma0" in fixed:
        reason = next(m for m in msgs if "stiffness" in m)
        msgs.remove(reason)
    elif disp < 3.0 * sy_s:
        reason = (
            "presliding: the presliding displacement F_S/sigma0 = %.3g µm is not resolved by "
            "the position noise (%.3g µm after smoothing): bristle stiffness sigma0 not "
            "identifiable" % (disp * 1e6, sy_s * 1e6)
        )
    if reason is not None:
        out.not_identified.append(reason)
        out.not_identified.append(
            "presliding: bristle damping sigma1 not identifiable without sigma0"
        )
        return out
    out.not_identified += msgs
    out.estimates.append(Estimate("sigma0", s0, "N/m", sol.ci95["sigma0"], "model.sigma0_n_per_m"))
    if "sigma1" not in fixed:
        out.estimates.append(
            Estimate("sigma1", sol.values["sigma1"], "N s/m", sol.ci95["sigma1"],
                     "model.sigma1_n_s_per_m")
        )  # fmt: skip
    return out


# ------------------------------------------------------------------------------ all fits


def check_motion(data: IdentData) -> None:
    """Raise :class:`~.data.IdentError` if nothing moved: the position spans less than 1 mm,
    both pressures less than 10 kPa and the valve never left the null by more than
    :data:`OPEN_V` (then no fit has anything to work on)."""
    if len(data) == 0:
        raise IdentError("no samples in %s" % ", ".join(data.sources))
    span_y = float(np.percentile(data.y_m, 99.5) - np.percentile(data.y_m, 0.5))
    span_p = max(
        float(np.percentile(p, 99.5) - np.percentile(p, 0.5)) for p in (data.p1_pa, data.p2_pa)
    )
    u = data.u_v[np.isfinite(data.u_v)]
    du = float(np.max(np.abs(u - data.config.valve.null_voltage_v))) if u.size else 0.0
    if span_y < 1e-3 and span_p < 1e4 and du <= OPEN_V:
        raise IdentError(
            "no motion in %s: the position spans %.3g mm, the pressures %.3g kPa and the valve "
            "voltage stays within %.2g V of the null: nothing to identify (record an "
            "identification experiment)"
            % (", ".join(data.sources), span_y * 1e3, span_p * 1e-3, du)
        )


#: 95 % half-width of the model-structure error per parameter, ("rel", share of the value) or
#: ("abs", in its unit), added in quadrature to each fit's own interval by :func:`identify`.
#: The fits assume their model's structure; a real axis departs from it (spool dynamics,
#: quantised sensors). Set to the 97th percentile, over 100 plants of ``make bench-ident``
#: (seeds 1-5), of what each parameter's own interval lacked to contain the truth; with each seed
#: left out and the term taken from the other four, the held-out coverage was >= 93 % pooled
#: and >= 88 % per seed (docs/identification.md).
STRUCTURE_CI95 = {
    "C": ("rel", 0.14),
    "b": ("rel", 0.35),
    "U0": ("abs", 0.035),
    "u_dz": ("abs", 0.12),
    "M": ("rel", 0.02),
    "F_C": ("rel", 0.15),
    "F_S": ("rel", 0.62),
    "v_s": ("rel", 0.43),
    "sigma2": ("rel", 0.09),
}


def structure_half_width(kind: str, size: float, value: float) -> float:
    """The model-structure half-width of an estimate ``value`` for a term ``(kind, size)`` of
    :data:`STRUCTURE_CI95` (``rel``: a share of the value; ``abs``: in its unit)."""
    return size * abs(value) if kind == "rel" else size


def with_structure_error(fit: FitResult) -> FitResult:
    """``fit`` with each interval widened by its :data:`STRUCTURE_CI95` term (in quadrature);
    the fit's own half-width is kept as ``ci95_fit``."""
    out = []
    for e in fit.estimates:
        extra = structure_half_width(*STRUCTURE_CI95.get(e.name, ("abs", 0.0)), e.value)
        if extra > 0.0 and math.isfinite(e.ci95):
            e = dataclasses.replace(e, ci95=math.hypot(e.ci95, extra), ci95_fit=e.ci95)
        out.append(e)
    return dataclasses.replace(fit, estimates=out)


#: Parameters :func:`one_axis_disagreements` compares bag by bag: the sliding friction, which every
#: experiment with motion identifies alone. Not M, C or U0: from one closed-loop bag alone they
#: are biased by tens of per cent (little acceleration, small openings), and so differ between
#: the bags of one axis.
ONE_AXIS_PARAMETERS = ("F_C", "sigma2")


def one_axis_disagreements(data: IdentData, windows: Optional[Dict[str, int]] = None) -> List[str]:
    """Where the bags of ``data`` disagree as bags of two axes would: each bag's friction
    fitted alone, a parameter of :data:`ONE_AXIS_PARAMETERS` that two bags identify outside
    their intervals (model-structure term included) in quadrature. A warning, not a refusal:
    an experiment that did not run as planned on one axis (a limit cycle) disagrees too."""
    if len(data.sources) < 2:
        return []
    seen: Dict[str, List[Tuple[float, float, str]]] = {}
    for i, src in enumerate(data.sources):
        try:
            result = with_structure_error(fit_mechanics(data.of_source(i), windows))
        except (IdentError, ValueError, np.linalg.LinAlgError):
            continue  # this bag alone identifies nothing
        for e in result.estimates:
            if e.name in ONE_AXIS_PARAMETERS and math.isfinite(e.ci95):
                seen.setdefault(e.name, []).append((e.value, e.ci95, src))
    out = []
    for name, rows in seen.items():
        for a, (va, ca, sa) in enumerate(rows):
            for vb, cb, sb in rows[a + 1:]:  # fmt: skip
                if abs(va - vb) > math.hypot(ca, cb):
                    out.append(
                        "%s and %s disagree as two axes would: %s = %.4g ± %.3g against %.4g ± "
                        "%.3g (95 %% intervals, model-structure error included); identify each "
                        "axis from its own bags, and check that both experiments ran as planned"
                        % (sa, sb, name, va, ca, vb, cb)
                    )
    return out


def identify(data: IdentData, windows: Optional[Dict[str, int]] = None) -> Identification:
    """The valve, friction and presliding fits of ``data`` (:func:`fit_valve`,
    :func:`fit_mechanics`, :func:`fit_presliding`), their intervals widened by the
    model-structure error (:func:`with_structure_error`); :func:`check_motion` first, and
    :func:`one_axis_disagreements` as the identification's ``warnings``."""
    check_motion(data)
    warnings = one_axis_disagreements(data, windows)
    valve = fit_valve(data, windows)
    mech = fit_mechanics(data, windows)
    pre = fit_presliding(data, mech, (windows or {}).get("presliding"))
    fits = [with_structure_error(f) for f in (valve, mech, pre)]
    return Identification(*fits, notes=list(data.notes), warnings=warnings)


#: K_D of the loop with friction compensation [N s/m], half the robust preset's: the residual
#: force is small, and the softer loop keeps its margin against the valve's spool lag
#: (docs/decisions/compensated-gain.md).
COMPENSATED_KD_N_S_PER_M = 100.0


def to_params(ident: Identification) -> Dict[str, Any]:
    """The identified ``model.*`` keys (and ``estimator.mass_kg``) as a flat config dict: only
    identified values; ``model.friction_compensation`` is ``stribeck`` when F_C and σ2 were
    identified (without F_S and v_s as Coulomb + viscous friction, ``model.static_n`` =
    F_C), ``lugre`` when σ0 was too, and then ``controller.kd_n_s_per_m`` is
    :data:`COMPENSATED_KD_N_S_PER_M`; ``model.valve_map`` is ``identified`` when the
    conductance was; ``model.mass_feedforward`` is on when the mass was identified."""
    out: Dict[str, Any] = {}
    for e in ident.estimates():
        if e.key is not None:
            out[e.key] = float(e.value)
    m = ident.mechanics
    if all(m.get(n) is not None for n in ("F_C", "sigma2")):
        hump = all(m.get(n) is not None for n in ("F_S", "v_s"))
        if not hump:
            out["model.static_n"] = float(m.value("F_C"))
        lugre = hump and ident.presliding.get("sigma0") is not None
        out["model.friction_compensation"] = "lugre" if lugre else "stribeck"
        out["controller.kd_n_s_per_m"] = COMPENSATED_KD_N_S_PER_M
    if ident.valve.get("C") is not None:
        out["model.valve_map"] = "identified"
    if m.get("M") is not None:
        out["estimator.mass_kg"] = float(m.value("M"))
        out["model.mass_feedforward"] = True
    return out
