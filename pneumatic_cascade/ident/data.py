"""Recorded runs as plain numpy arrays for identification (ROS-free).

:func:`load_ident_data` reads one or more bags (:func:`pneumatic_cascade.analysis.load_run`) and
aligns, per sensor sample k at t_k, the measured position, velocity and chamber pressures with
the valve voltage *applied* over [t_k, t_k+1). The ``valve_command`` message carries the stamp of
the sample it was computed from; it acts ``delay`` samples later (:func:`command_delay_samples`):

* offline bags (``pneumatic-cascade simulate --bag``): from its own sample on (delay 0), or
  ``simulation.command_delay_s`` later, rounded to whole samples;
* ROS bags with ``simulator.actuation: next_sample``: one sample later (delay 1);
* ROS bags with ``simulator.actuation: on_receive``: from its arrival, so the median recorded
  latency (log time - stamp) rounded to whole samples.

Each bag, and each stretch between missing samples, is a segment of its own: the fits never
differentiate across a segment boundary. The geometry and gas constants come from the run
configuration stored in the bag (all bags must agree on them).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np

from ..analysis.figures import _match
from ..analysis.reading import AnalysisError, RunData, load_run, require_streams
from ..core import topics as T
from ..core.config import AxisConfig

__all__ = [
    "IdentError",
    "IdentData",
    "command_delay_samples",
    "concatenate",
    "ident_data_from_run",
    "load_ident_data",
    "GEOMETRY_KEYS",
]

#: Config keys the identification takes as known; every bag of one identification must agree.
GEOMETRY_KEYS = (
    "cylinder.area_m2",
    "cylinder.stroke_m",
    "cylinder.dead_volume_1_m3",
    "cylinder.dead_volume_2_m3",
    "gas.heat_ratio",
    "gas.gas_constant_j_per_kg_k",
    "gas.temperature_k",
    "gas.supply_pressure_pa",
    "gas.atmosphere_pressure_pa",
    "valve.polarity",
    "valve.full_opening_v",
    "valve.voltage_min_v",
    "valve.voltage_max_v",
    "valve.laminar_ratio",
    "valve.reference_density_kg_m3",
    "valve.reference_temperature_k",
)

_NS = 1e-9
#: a stamp step longer than this many nominal periods splits a segment (a missing sample)
_GAP_PERIODS = 1.5
#: up to this many missing samples in a row are filled on the sample grid (linear for the
#: sensors, the command in force for the valve) instead of splitting the segment: a sampling
#: side that catches up after a late tick publishes only its newest sample
FILL_MAX_SAMPLES = 5


class IdentError(AnalysisError):
    """The recorded data cannot be identified as asked (no config, no motion, ...): a user
    error, printed as one line by the CLI."""


@dataclass(frozen=True)
class IdentData:
    """Samples of one or more runs, concatenated segment after segment.

    ``t_s`` [s] is the sample time from the start of its bag; ``y_m`` [m], ``v_m_s`` [m/s] the
    published position and velocity (a sensor or an estimator), ``p1_pa``, ``p2_pa`` [Pa abs]
    the chamber pressures, ``u_v`` [V] the valve voltage applied over [t_k, t_k+1) (NaN where
    unknown), ``segment`` the segment index of each sample (:attr:`segment_labels` names them).
    The constants are those of ``config`` (:data:`GEOMETRY_KEYS`)."""

    t_s: np.ndarray
    y_m: np.ndarray
    v_m_s: np.ndarray
    p1_pa: np.ndarray
    p2_pa: np.ndarray
    u_v: np.ndarray
    segment: np.ndarray
    segment_labels: Tuple[str, ...]
    sample_period_s: float
    config: AxisConfig
    sources: Tuple[str, ...] = ()
    #: per bag: the stamp of its first sample [ns since the epoch]
    start_ns: Tuple[int, ...] = ()
    #: per bag: the command delay used [samples]
    delay_samples: Tuple[int, ...] = ()
    notes: Tuple[str, ...] = field(default=())
    #: per segment: the index in :attr:`sources` of the bag it comes from (empty: all from one)
    segment_source: Tuple[int, ...] = ()

    def of_source(self, index: int) -> "IdentData":
        """The samples of bag ``sources[index]`` alone, its segments renumbered from 0."""
        owner = self.segment_source or (0,) * len(self.segment_labels)
        mine = [k for k, o in enumerate(owner) if o == index]
        keep = np.isin(self.segment, mine)
        renumber = np.full(len(owner), -1)
        renumber[mine] = np.arange(len(mine))
        return dataclasses.replace(
            self,
            **{n: getattr(self, n)[keep] for n in ("t_s", "y_m", "v_m_s", "p1_pa", "p2_pa", "u_v")},
            segment=renumber[self.segment[keep]],
            segment_labels=tuple(self.segment_labels[k] for k in mine),
            sources=(self.sources[index],),
            start_ns=(self.start_ns[index],) if self.start_ns else (),
            delay_samples=(self.delay_samples[index],) if self.delay_samples else (),
            segment_source=(0,) * len(mine),
        )

    # geometry and gas constants of the run configuration
    @property
    def area_m2(self) -> float:
        return self.config.cylinder.area_m2

    @property
    def stroke_m(self) -> float:
        return self.config.cylinder.stroke_m

    @property
    def dead_volume_1_m3(self) -> float:
        return self.config.cylinder.dead_volume_1_m3

    @property
    def dead_volume_2_m3(self) -> float:
        return self.config.cylinder.dead_volume_2_m3

    @property
    def heat_ratio(self) -> float:
        return self.config.gas.heat_ratio

    @property
    def rRT_j_per_kg(self) -> float:
        """r·R·T [J/kg] of the chamber equations (2), (3)."""
        g = self.config.gas
        return g.heat_ratio * g.gas_constant_j_per_kg_k * g.temperature_k

    @property
    def supply_pressure_pa(self) -> float:
        return self.config.gas.supply_pressure_pa

    @property
    def atmosphere_pressure_pa(self) -> float:
        return self.config.gas.atmosphere_pressure_pa

    def __len__(self) -> int:
        return int(self.t_s.size)

    def segments(self) -> List[slice]:
        """One slice per segment, in order."""
        if self.segment.size == 0:
            return []
        cut = np.flatnonzero(np.diff(self.segment)) + 1
        edges = [0, *cut.tolist(), int(self.segment.size)]
        return [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]

    def volumes_m3(self, y_m: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """(V1, V2) [m³] at positions ``y_m``: V1 = V10 + A·y, V2 = V20 + A·(L - y) (§1.1)."""
        a = self.area_m2
        return self.dead_volume_1_m3 + a * y_m, self.dead_volume_2_m3 + a * (self.stroke_m - y_m)


def _is_offline(run: RunData) -> bool:
    """A bag written by this package's offline loop (``simulate --bag`` or a runner on it)."""
    return str(run.recording.get("source", "")).startswith("pneumatic-cascade")


def command_delay_samples(
    cfg: AxisConfig, offline: bool, sample_period_s: float, latency_s: Optional[float] = None
) -> Tuple[int, str]:
    """Whole samples between a command's sample and the first interval it is applied over.

    Offline: ``round(simulation.command_delay_s / T)``; ROS: 1 with ``simulator.actuation =
    next_sample``, else (``on_receive``) ``round(latency_s / T)``, ``latency_s`` the median
    recorded command latency. Returns ``(delay, how it was found)``."""
    if offline:
        d = cfg.simulation.command_delay_s
        n = int(round(d / sample_period_s))
        why = "offline bag, simulation.command_delay_s = %g s" % d
        if abs(n * sample_period_s - d) > 1e-9:
            why += " (not a whole number of samples: rounded)"
        return n, why
    if cfg.simulator.actuation == "next_sample":
        return 1, "ROS bag, simulator.actuation = next_sample"
    if latency_s is None or not math.isfinite(latency_s):
        return 0, "ROS bag, simulator.actuation = on_receive, no command latency recorded"
    n = int(round(max(latency_s, 0.0) / sample_period_s))
    return n, "ROS bag, simulator.actuation = on_receive, median command latency %.3g ms" % (
        latency_s * 1e3
    )


def _segments_of(stamp_ns: np.ndarray, period_s: float, ok: np.ndarray) -> np.ndarray:
    """Segment number per sample (-1 where ``ok`` is False): a new segment after every gap in
    the stamps (a missing sample) and after every unusable sample."""
    n = stamp_ns.size
    new = np.ones(n, bool)
    if n > 1:
        step = np.diff(stamp_ns) * _NS
        new[1:] = (step > _GAP_PERIODS * period_s) | (step <= 0) | ~ok[:-1]
    seg = np.cumsum(new & ok) - 1
    return np.where(ok, seg, -1)


def _fill_short_gaps(x: np.ndarray, max_run: int) -> np.ndarray:
    """``x`` with runs of at most ``max_run`` NaN between two values interpolated linearly."""
    bad = ~np.isfinite(x)
    if not bad.any():
        return x
    idx = np.arange(x.size)
    good = ~bad
    if good.sum() < 2:
        return x
    # length of the NaN run each sample belongs to
    edges = np.flatnonzero(np.diff(np.concatenate(([0], bad.view(np.int8), [0]))))
    out = x.copy()
    filled = np.interp(idx, idx[good], x[good])
    for a, b in zip(edges[0::2], edges[1::2]):
        if b - a <= max_run and a > 0 and b < x.size:
            out[a:b] = filled[a:b]
    return out


def _on_grid(stamp: np.ndarray, period_s: float, cols, u_cmd: np.ndarray):
    """The samples on the uniform grid ``stamp[0] + k·T``: short gaps (:data:`FILL_MAX_SAMPLES`)
    filled linearly, the command forward-filled (a valve holds the command in force until the
    next one). Returns ``(grid stamps, cols, u_cmd)``."""
    period_ns = period_s * 1e9
    k = np.rint((stamp - stamp[0]) / period_ns).astype(np.int64)
    keep = np.ones(k.size, bool)
    keep[:-1] = np.diff(k) > 0  # the last sample of a grid slot
    k = k[keep]
    n = int(k[-1]) + 1
    grid = stamp[0] + np.rint(np.arange(n) * period_ns).astype(np.int64)
    out = []
    for c in cols:
        g = np.full(n, np.nan)
        g[k] = c[keep]
        out.append(_fill_short_gaps(g, FILL_MAX_SAMPLES))
    uc = np.full(n, np.nan)
    uc[k] = u_cmd[keep]
    have = np.isfinite(uc)
    if have.any():
        last = np.where(have, np.arange(n), 0)
        np.maximum.accumulate(last, out=last)
        first = int(np.argmax(have))
        uc = np.where(np.arange(n) >= first, uc[last], np.nan)
    return grid, tuple(out), uc


def ident_data_from_run(
    run: RunData, delay_samples: Optional[int] = None, config: Optional[AxisConfig] = None
) -> IdentData:
    """One bag's samples (see :class:`IdentData`); ``delay_samples`` overrides the command delay
    of :func:`command_delay_samples`, ``config`` the bag's recorded configuration."""
    cfg = config if config is not None else run.config
    if cfg is None:
        why = "holds an invalid configuration" if run.config_flat else "holds no run configuration"
        raise IdentError(
            "%s: the bag %s: the cylinder and gas constants the identification needs are "
            "unknown" % (run.path, why)
        )
    js, s1, s2, cmd = require_streams(
        run,
        (T.JOINT_STATES, T.CHAMBER1_PRESSURE, T.CHAMBER2_PRESSURE, T.VALVE_COMMAND),
        "identify",
        IdentError,
    )
    stamp = js.stamp_ns
    keep = np.ones(stamp.size, bool)
    keep[1:] = np.diff(stamp) > 0  # one row per stamp
    stamp = stamp[keep]
    y, v = js.cols["y"][keep], js.cols["v"][keep]
    if stamp.size < 3:
        raise IdentError("%s: only %d sensor samples in the bag" % (run.path, stamp.size))
    period = float(np.median(np.diff(stamp))) * _NS
    n = stamp.size
    p = []
    for s in (s1, s2):
        col = np.full(n, np.nan)
        ia, ib = _match(stamp, s.stamp_ns)
        col[ia] = s.cols["p"][ib]
        p.append(col)
    # commands by the stamp of their sample (the last one published for a stamp wins)
    order = np.lexsort((cmd.log_ns, cmd.stamp_ns))
    c_stamp, c_u, c_log = cmd.stamp_ns[order], cmd.cols["u"][order], cmd.log_ns[order]
    last = np.ones(c_stamp.size, bool)
    last[:-1] = np.diff(c_stamp) > 0
    c_stamp, c_u, c_log = c_stamp[last], c_u[last], c_log[last]
    u_cmd = np.full(n, np.nan)
    ia, ib = _match(stamp, c_stamp)
    u_cmd[ia] = c_u[ib]
    stamp, (y, v, p[0], p[1]), u_cmd = _on_grid(stamp, period, (y, v, p[0], p[1]), u_cmd)
    n = stamp.size
    offline = _is_offline(run)
    latency = float(np.median((c_log - c_stamp) * _NS)) if c_stamp.size else None
    auto, why = command_delay_samples(cfg, offline, period, latency)
    d = auto if delay_samples is None else int(delay_samples)
    if d < 0:
        raise IdentError("delay_samples = %r: must be >= 0" % delay_samples)
    notes = [
        "%s: command delay %d sample(s) (%s)"
        % (run.path, d, why if delay_samples is None else "given; the config says %d" % auto)
    ]
    u = np.full(n, np.nan)
    # applied over [t_k, t_k+1): the command of sample k - d, if that sample is d periods back
    if d == 0:
        u[:] = u_cmd
    else:
        back = np.searchsorted(stamp, stamp - int(round(d * period * 1e9)))
        back = np.minimum(back, n - 1)
        exact = np.abs(stamp[back] - (stamp - d * period * 1e9)) < 0.25 * period * 1e9
        ok = exact & (np.arange(n) >= d)
        u[ok] = u_cmd[back[ok]]
    good = np.isfinite(y) & np.isfinite(p[0]) & np.isfinite(p[1])
    seg = _segments_of(stamp, period, good)
    sel = seg >= 0
    if not sel.any():
        raise IdentError("%s: no sample with position and both pressures" % run.path)
    label = Path(run.path.rstrip("/")).name or run.path
    nseg = int(seg[sel].max()) + 1
    labels = tuple(label if nseg == 1 else "%s[%d]" % (label, i) for i in range(nseg))
    if nseg > 1:
        notes.append("%s: %d segments (split at missing samples)" % (run.path, nseg))
    return IdentData(
        t_s=(stamp[sel] - stamp[0]) * _NS,
        y_m=y[sel],
        v_m_s=v[sel],
        p1_pa=p[0][sel],
        p2_pa=p[1][sel],
        u_v=u[sel],
        segment=seg[sel],
        segment_labels=labels,
        sample_period_s=period,
        config=cfg,
        sources=(run.path,),
        start_ns=(int(stamp[0]),),
        delay_samples=(d,),
        notes=tuple(notes),
    )


def concatenate(parts: Sequence[IdentData]) -> IdentData:
    """Several runs as one :class:`IdentData`, each segment kept apart. The runs must share the
    sample period (within 1 %) and the constants of :data:`GEOMETRY_KEYS`."""
    if not parts:
        raise IdentError("no bag given")
    first = parts[0]
    ref = first.config.to_flat()
    for d in parts[1:]:
        flat = d.config.to_flat()
        for key in GEOMETRY_KEYS:
            if flat[key] != ref[key]:
                raise IdentError(
                    "%s: config key '%s' = %r differs from %r in %s: one identification needs "
                    "one axis" % (d.sources[0], key, flat[key], ref[key], first.sources[0])
                )
        if abs(d.sample_period_s / first.sample_period_s - 1.0) > 0.01:
            raise IdentError(
                "%s: sample period %.4g ms differs from %.4g ms in %s"
                % (d.sources[0], d.sample_period_s * 1e3, first.sample_period_s * 1e3,
                   first.sources[0])
            )  # fmt: skip
    offset = src = 0
    segs: List[np.ndarray] = []
    owner: List[int] = []
    for d in parts:
        segs.append(d.segment + offset)
        offset += len(d.segment_labels)
        owner += [src + o for o in (d.segment_source or (0,) * len(d.segment_labels))]
        src += len(d.sources)

    def cat(name):
        return np.concatenate([getattr(d, name) for d in parts])

    return dataclasses.replace(
        first,
        t_s=cat("t_s"),
        y_m=cat("y_m"),
        v_m_s=cat("v_m_s"),
        p1_pa=cat("p1_pa"),
        p2_pa=cat("p2_pa"),
        u_v=cat("u_v"),
        segment=np.concatenate(segs),
        segment_labels=tuple(lb for d in parts for lb in d.segment_labels),
        sources=tuple(s for d in parts for s in d.sources),
        start_ns=tuple(s for d in parts for s in d.start_ns),
        delay_samples=tuple(s for d in parts for s in d.delay_samples),
        notes=tuple(n for d in parts for n in d.notes),
        segment_source=tuple(owner),
    )


def load_ident_data(
    paths: Sequence[str | Path],
    delay_samples: Optional[int] = None,
    config: Optional[AxisConfig] = None,
    *,
    namespace: Optional[str] = None,
    remaps: Sequence[Tuple[str, str]] = (),
    allow_truncated: bool = False,
) -> IdentData:
    """Read the bags at ``paths`` into one :class:`IdentData` (one segment per bag at least).

    ``delay_samples`` overrides the command delay of every bag; ``config`` replaces the recorded
    configuration (for a bag recorded without one). A missing path raises FileNotFoundError, a
    file that is not a bag a :class:`pneumatic_cascade.bag.BagError`, a cut or damaged bag an
    :class:`IdentError` unless ``allow_truncated`` (then it is read as far as it goes)."""
    parts = []
    for p in paths:
        if not Path(p).exists():
            raise FileNotFoundError(2, "no such bag", str(p))
        run = load_run(
            p,
            namespace=namespace,
            remaps=remaps,
            streams=(
                T.JOINT_STATES.name,
                T.CHAMBER1_PRESSURE.name,
                T.CHAMBER2_PRESSURE.name,
                T.VALVE_COMMAND.name,
            ),
            progress=False,
        )
        rep = run.report
        what = None  # how the bag is broken, if it is
        if rep is not None and (rep.truncated or rep.error):
            kind = "cut" if rep.truncated else "damaged"
            what = "%s: the bag is %s (%s)" % (p, kind, rep.error or "ends early")
            if not allow_truncated:
                raise IdentError(
                    what + "; repair it first (pneumatic-cascade bag repair) or identify from "
                    "the part that was read (--allow-truncated)"
                )
        part = ident_data_from_run(run, delay_samples, config)
        if what:
            part = dataclasses.replace(
                part, notes=(what + ": identified from the part that was read", *part.notes)
            )
        parts.append(part)
    return concatenate(parts)
