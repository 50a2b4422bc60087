"""PNG figures of one or several runs overlaid (matplotlib, Agg backend; imported only here).

:func:`plot_runs` draws, each run in its own colour with its label (mass · file name):

* ``position.png``        position y and reference y_d against t (paper Fig. 4)
* ``position_error.png``  ỹ = y − y_d [mm] against t, steady-state window shaded (paper Fig. 5)
* ``pressures.png``       chamber pressures p1, p2 and pΔ = p1 − p2 against pΔd [bar]
* ``valve_voltage.png``   valve command U [V]
* ``control_periods.png`` histogram of the command periods as sent (publish times) [ms]
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, List, Sequence, Tuple

import numpy as np

from ..core import topics as T
from .figures import _pressure_error, error_series, send_times, time_origin_ns
from .reading import RunData

__all__ = ["plot_runs", "FIGURES"]

#: file name -> title of every figure :func:`plot_runs` writes
FIGURES = {
    "position.png": "Position against the reference (paper Fig. 4)",
    "position_error.png": "Position error y - y_d (paper Fig. 5)",
    "pressures.png": "Chamber pressures and pressure difference",
    "valve_voltage.png": "Valve voltage command",
    "control_periods.png": "Control (command) periods",
}

_MAX_POINTS = 20000


def _dec(*arrays):
    """Every k-th sample so that a line has at most ~_MAX_POINTS points."""
    n = len(arrays[0])
    k = max(1, n // _MAX_POINTS)
    return [a[::k] for a in arrays]


def _envelope(t: np.ndarray, x: np.ndarray):
    """Min/max per bin of a long signal (keeps the chattering visible when decimating)."""
    n = len(t)
    if n <= 2 * _MAX_POINTS:
        return t, x
    k = int(np.ceil(n / _MAX_POINTS))
    m = n // k
    tb = t[: m * k].reshape(m, k)[:, 0]
    xb = x[: m * k].reshape(m, k)
    tt = np.repeat(tb, 2)
    xx = np.empty(2 * m)
    xx[0::2], xx[1::2] = xb.min(axis=1), xb.max(axis=1)
    return tt, xx


def _legend(ax, **kw) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)


def plot_runs(
    runs: Sequence[Tuple[RunData, Dict[str, Any]]], out_dir, prefix: str = "", dpi: int = 110
) -> List[Path]:
    """Write the figures of ``runs`` (pairs of :class:`RunData` and its
    :func:`~.figures.compute_metrics` dict) into ``out_dir``; returns the PNG paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key().get("color", ["C0", "C1", "C2", "C3"])
    series = []
    for i, (run, m) in enumerate(runs):
        t0 = time_origin_ns(run)
        series.append((run, m, t0, colors[i % len(colors)]))
    paths: List[Path] = []

    def save(fig, name):
        p = out / (prefix + name)
        fig.tight_layout()
        fig.savefig(p, dpi=dpi)
        plt.close(fig)
        paths.append(p)

    # Fig. 4: position vs reference
    fig, ax = plt.subplots(figsize=(9, 4.8))
    for run, m, t0, c in series:
        if t0 is None:
            continue
        ref, js = run.stream(T.REFERENCE.name), run.stream(T.JOINT_STATES.name)
        if ref is not None:
            t, yd = _dec((ref.stamp_ns - t0) * 1e-9, ref.cols["yd"])
            ax.plot(t, yd, color=c, lw=2.2, alpha=0.35, ls="--")
        if js is not None:
            t, y = _dec((js.stamp_ns - t0) * 1e-9, js.cols["y"])
            ax.plot(t, y, color=c, lw=1.0, label=run.label)
    ax.plot([], [], color="gray", lw=2.2, alpha=0.35, ls="--", label="reference $y_d$ (dashed)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("position y [m]")
    ax.set_title(FIGURES["position.png"])
    ax.grid(True, alpha=0.3)
    _legend(ax, loc="upper right", fontsize=8)
    save(fig, "position.png")

    # Fig. 5: position error
    fig, ax = plt.subplots(figsize=(9, 4.8))
    lim = 0.0
    for run, m, t0, c in series:
        if t0 is None:
            continue
        es = error_series(run, t0)
        if es["t"].size:
            t, e = _dec(es["t"], es["e"] * 1e3)
            ax.plot(t, e, color=c, lw=1.0, label=run.label)
            w = m.get("window_s")
            if w and np.isfinite(w[0]):
                inw = (es["t"] >= w[0]) & (es["t"] <= w[1])
                if inw.any():
                    lim = max(lim, float(np.max(np.abs(es["e"][inw]))) * 1e3)
    if runs and runs[0][1].get("window_s") and np.isfinite(runs[0][1]["window_s"][0]):
        w0, w1 = runs[0][1]["window_s"]
        ax.axvspan(w0, w1, color="gray", alpha=0.1, label="steady-state window")
    if lim > 0:
        ax.set_ylim(-2.5 * lim, 2.5 * lim)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("position error y - y_d [mm]")
    ax.set_title(FIGURES["position_error.png"])
    ax.grid(True, alpha=0.3)
    _legend(ax, loc="upper right", fontsize=8)
    save(fig, "position_error.png")

    # pressures
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for run, m, t0, c in series:
        if t0 is None:
            continue
        p1, p2 = run.stream(T.CHAMBER1_PRESSURE.name), run.stream(T.CHAMBER2_PRESSURE.name)
        for s, ls, name in ((p1, "-", "p1"), (p2, ":", "p2")):
            if s is not None:
                t, p = _dec((s.stamp_ns - t0) * 1e-9, s.cols["p"] * 1e-5)
                a1.plot(t, p, color=c, ls=ls, lw=1.0, label="%s %s" % (name, run.label))
        ps = _pressure_error(run, t0)
        if ps["t"].size and ps.get("pd") is not None:
            pd = ps["pd"]
            t, pdd, err = _dec(ps["t"], pd * 1e-5, ps["err"] * 1e-5)
            a2.plot(t, pdd + err, color=c, lw=1.0, label="pΔ %s" % run.label)
            a2.plot(t, pdd, color=c, lw=1.8, alpha=0.4, ls="--", label="pΔd %s" % run.label)
        elif p1 is not None and p2 is not None:
            n = min(len(p1), len(p2))
            t, dp = _dec(
                (p1.stamp_ns[:n] - t0) * 1e-9, (p1.cols["p"][:n] - p2.cols["p"][:n]) * 1e-5
            )
            a2.plot(t, dp, color=c, lw=1.0, label="pΔ %s" % run.label)
    a1.set_ylabel("chamber pressure [bar abs]")
    a1.set_title(FIGURES["pressures.png"])
    a2.set_ylabel("pΔ = p1 - p2, pΔd (dashed) [bar]")
    a2.set_xlabel("t [s]")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
        _legend(a, loc="upper right", fontsize=7)
    save(fig, "pressures.png")

    # valve voltage
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for run, m, t0, c in series:
        cmd = run.stream(T.VALVE_COMMAND.name)
        if t0 is None or cmd is None:
            continue
        t, u = _envelope((cmd.stamp_ns - t0) * 1e-9, cmd.cols["u"])
        ax.plot(t, u, color=c, lw=0.7, label=run.label)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("valve voltage U [V]")
    ax.set_title(FIGURES["valve_voltage.png"])
    ax.grid(True, alpha=0.3)
    _legend(ax, loc="upper right", fontsize=8)
    save(fig, "valve_voltage.png")

    # control periods
    fig, ax = plt.subplots(figsize=(9, 4.5))
    rates = set()
    pers = []
    for run, m, t0, c in series:
        cmd = run.stream(T.VALVE_COMMAND.name)
        if cmd is not None and len(cmd) >= 2:
            sent = send_times(cmd.log_ns, cmd.pub_ns)[0]  # the timing definition of analyze
            pers.append((run, m, c, np.diff(np.sort(sent)) * 1e-6))
    if pers:
        hi = max(
            max(float(np.percentile(p, 99.9)) * 1.5, 2.0 * float(np.median(p))) for *_, p in pers
        )
        bins = np.linspace(0.0, hi, 120)
        for run, m, c, per in pers:
            ax.hist(np.clip(per, 0.0, hi), bins=bins, color=c, alpha=0.5, label=run.label, log=True)
            r = m.get("timing", {}).get("control_rate_hz")
            if r:
                rates.add(float(r))
    for r in rates:
        ax.axvline(1e3 / r, color="black", lw=0.8, ls=":", label="nominal %.3g ms" % (1e3 / r))
    ax.set_xlabel("command period as sent [ms] (last bin: longer)")
    ax.set_ylabel("count")
    ax.set_title(FIGURES["control_periods.png"])
    ax.grid(True, alpha=0.3)
    _legend(ax, loc="upper right", fontsize=8)
    save(fig, "control_periods.png")
    return paths
