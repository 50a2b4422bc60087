"""``pneumatic-cascade simulate`` and ``pneumatic-cascade sweep``: offline closed-loop runs.

``simulate`` runs one closed loop and writes a CSV time series, a JSON summary and optionally an
MCAP bag with the same topics as a ROS run. ``sweep`` reproduces the paper's Fig. 4 (positions
against the reference) and Fig. 5 (position errors) for several payload masses, for one or more
controller *variants* (tuned default, paper-faithful preset at 1 and 10 kHz, PID baseline, ...).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Dict, List, Sequence, Tuple

from ..core.config import (
    DEFAULT_FILES,
    AxisConfig,
    ConfigError,
    config_dir,
    default_paths,
    load_config,
)

#: Built-in controller variants for ``sweep --variant``: (extra config files, overrides, label).
VARIANTS: Dict[str, Tuple[Tuple[str, ...], Dict[str, object], str]] = {
    "tuned": ((), {}, "cascade, tuned default, 1 kHz"),
    "light": (("controller_light_payload.yaml",), {}, "cascade, light-payload preset, 1 kHz"),
    "paper": (("controller_paper.yaml",), {}, "cascade, paper gains, 1 kHz"),
    "paper-10khz": (
        ("controller_paper.yaml",),
        {"controller.control_rate_hz": 10000.0},
        "cascade, paper gains, 10 kHz",
    ),
    "pid": ((), {"simulation.controller": "pid"}, "PID baseline, 1 kHz"),
}


def add_config_set_args(p: argparse.ArgumentParser, config_help: str, set_example: str) -> None:
    """``--config FILE`` (repeatable, default: the axis files) and ``--set KEY=VALUE``, as
    :func:`_config_from_args` reads them."""
    p.add_argument(
        "--config",
        "-c",
        action="append",
        metavar="FILE",
        default=None,
        help=f"{config_help} (repeatable, in order; given, the --config files replace the "
        "default files " + ", ".join(f"config/{n}" for n in DEFAULT_FILES) + ")",
    )
    p.add_argument(
        "--set",
        "-s",
        action="append",
        metavar="KEY=VALUE",
        default=[],
        help=f"override one parameter (repeatable), e.g. --set {set_example}",
    )


def add_model_arg(p: argparse.ArgumentParser) -> None:
    """``--model FILE`` (repeatable): identified model files loaded after the config files."""
    p.add_argument(
        "--model",
        action="append",
        metavar="FILE",
        help="the axis' identified model (the file `pneumatic-cascade identify --out` wrote; "
        "repeatable, e.g. the axis, then the payload): loaded after the config files, so the "
        "controller compensates friction and inertia with it (docs/MODEL.md §5.3)",
    )


def _add_config_args(p: argparse.ArgumentParser) -> None:
    add_config_set_args(
        p, "ROS params YAML file(s), loaded in order", "controller.kd_n_s_per_m=800"
    )
    add_model_arg(p)
    p.add_argument(
        "--controller", choices=("cascade", "pid"), help="controller (simulation.controller)"
    )
    p.add_argument(
        "--rate", type=float, metavar="HZ", help="control rate (controller.control_rate_hz)"
    )
    p.add_argument("--duration", type=float, metavar="S", help="simulated time [s]")


def _positive_float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (x > 0 and math.isfinite(x)):
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive number")
    return x


def _config_from_args(args, extra_files: Sequence[str] = (), extra_overrides=None) -> AxisConfig:
    files: List[Path] = [Path(f) for f in (args.config or default_paths())]
    files += [config_dir() / f for f in extra_files]
    files += [Path(f) for f in getattr(args, "model", None) or ()]  # after the gains
    overrides: Dict[str, object] = dict(extra_overrides or {})
    from ..core.config import parse_override

    for text in args.set:
        k, v = parse_override(text)
        overrides[k] = v
    if getattr(args, "controller", None):
        overrides["simulation.controller"] = args.controller
    if getattr(args, "rate", None):
        overrides["controller.control_rate_hz"] = args.rate
    if getattr(args, "duration", None):
        overrides["simulation.duration_s"] = args.duration
    if getattr(args, "mass", None):
        overrides["plant.mass_kg"] = args.mass
    return load_config(files, overrides)


class _Progress:
    """A one-line progress indicator on stderr (only when stderr is a terminal or forced)."""

    def __init__(self, label: str, enabled: bool):
        self.label, self.enabled, self.last = label, enabled, -1

    def __call__(self, frac: float) -> None:
        pct = int(frac * 100)
        if self.enabled and pct // 10 != self.last // 10:
            self.last = pct
            print(f"  {self.label}: {pct:3d} %", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------- simulate
def cmd_simulate(args) -> int:
    from ..core.simulation import simulate

    cfg = _config_from_args(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    on_tick = None
    bag = None
    if args.bag:
        from ..bag.offline import OfflineBagWriter

        bag = OfflineBagWriter(args.bag, cfg)
        on_tick = bag.on_tick
    try:
        res = simulate(cfg, progress=_Progress("simulate", not args.quiet), on_tick=on_tick)
    finally:
        if bag is not None:
            bag.close()
    m = res.metrics()
    csv = out / "timeseries.csv"
    res.to_csv(csv)
    summary = {
        "config": cfg.to_flat(),
        "metrics": m,
        "timeseries": str(csv),
        "bag": str(args.bag) if args.bag else None,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
    w0, w1 = m["window_s"]
    print(
        f"mass {cfg.plant.mass_kg:g} kg, {cfg.simulation.controller}, "
        f"{cfg.controller.control_rate_hz:g} Hz, {res.ticks} ticks, "
        f"{m['real_time_factor']:.1f}x real time"
    )
    print(
        f"steady state t in [{w0:.2f}, {w1:.2f}] s: peak |e| = {m['peak_error_m'] * 1e3:.3f} mm, "
        f"RMS = {m['rms_error_m'] * 1e3:.3f} mm, "
        f"valve saturated {m['valve_saturated_fraction'] * 100:.1f} %"
    )
    print(
        f"whole run: peak |e| = {m['peak_error_whole_run_m'] * 1e3:.3f} mm, "
        f"RMS = {m['rms_error_whole_run_m'] * 1e3:.3f} mm"
    )
    if not m["window_covered"]:
        print(
            "warning: the run ends before the steady-state window does; figures cover part of it",
            file=sys.stderr,
        )
    print(f"time series: {csv}\nsummary:     {out / 'summary.json'}")
    if args.bag:
        print(f"bag:         {args.bag}")
    return 0


# ------------------------------------------------------------------------------ sweep
def _sweep_one(job):
    """Worker: run one (variant, mass) and return metrics plus decimated traces for the plots."""
    from ..core.simulation import simulate

    variant, mass, cfg = job
    res = simulate(cfg.replace(**{"plant.mass_kg": mass}))
    m = res.metrics()
    m["variant"] = variant
    step = max(1, int(round(cfg.controller.control_rate_hz / 500.0)))  # 2 ms for plots
    t = res.array("t_s")[::step]
    y = res.array("y_m")[::step]
    yd = res.array("yd_m")[::step]
    return m, (t.tolist(), y.tolist(), yd.tolist())


def _run_jobs(jobs, workers: int, progress: bool):
    results = []
    if workers > 1 and len(jobs) > 1:
        import multiprocessing as mp

        ctx = mp.get_context("fork")
        with ctx.Pool(workers) as pool:
            for i, r in enumerate(pool.imap(_sweep_one, jobs)):
                results.append(r)
                if progress:
                    print(f"  sweep: {i + 1}/{len(jobs)} runs done", file=sys.stderr, flush=True)
    else:
        for i, job in enumerate(jobs):
            results.append(_sweep_one(job))
            if progress:
                print(f"  sweep: {i + 1}/{len(jobs)} runs done", file=sys.stderr, flush=True)
    return results


def format_table(records: List[dict]) -> str:
    head = (
        f"{'variant':<13} {'mass kg':>7} {'peak mm':>8} {'RMS mm':>7} {'sat %':>6} "
        f"{'flip %':>6} {'TV V/s':>8} {'whole-run peak mm':>17}"
    )
    lines = [head, "-" * len(head)]
    for r in records:
        lines.append(
            f"{r['variant']:<13} {r['mass_kg']:>7g} {r['peak_error_m'] * 1e3:>8.3f} "
            f"{r['rms_error_m'] * 1e3:>7.3f} {r['valve_saturated_fraction'] * 100:>6.1f} "
            f"{r['voltage_sign_flip_fraction'] * 100:>6.2f} "
            f"{r['voltage_total_variation_v_per_s']:>8.0f} "
            f"{r['peak_error_whole_run_m'] * 1e3:>17.2f}"
        )
    return "\n".join(lines)


def plot_sweep(traces: Dict[str, list], out: Path) -> List[Path]:
    """Fig. 4 (positions vs reference) and Fig. 5 (errors) per variant, masses overlaid."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def finish(fig, ax, title: str, path: Path) -> Path:
        ax.set_xlabel("t [s]")
        ax.set_title(f"{title} - {VARIANTS.get(variant, ('', '', variant))[2]}")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return path

    paths = []
    for variant, runs in traces.items():
        fig, ax = plt.subplots(figsize=(8, 4.5))
        t0, _, yd0 = runs[0][1]
        ax.plot(t0, yd0, color="black", lw=2.0, label="reference $y_d$")
        for mass, (t, y, _yd) in runs:
            ax.plot(t, y, lw=1.0, label=f"M = {mass:g} kg")
        ax.set_ylabel("position y [m]")
        paths.append(
            finish(
                fig,
                ax,
                "Positions against the reference (paper Fig. 4)",
                out / f"fig4_positions_{variant}.png",
            )
        )
        fig, ax = plt.subplots(figsize=(8, 4.5))
        worst = 0.0
        for mass, (t, y, yd) in runs:
            err_mm = [(a - b) * 1e3 for a, b in zip(y, yd)]
            worst = max(worst, max(abs(e) for e in err_mm))
            ax.plot(t, err_mm, lw=1.0, label=f"M = {mass:g} kg")
        ax.set_ylabel("position error y - y_d [mm]")
        lim = max(3.0, min(20.0, worst))
        ax.set_ylim(-lim, lim)
        paths.append(
            finish(fig, ax, "Position errors (paper Fig. 5)", out / f"fig5_errors_{variant}.png")
        )
    return paths


def _parse_masses(text: str) -> List[float]:
    try:
        masses = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ConfigError(
            f"--masses {text!r}: expected comma-separated numbers, e.g. 0.3,1,3"
        ) from None
    bad = [m for m in masses if not (m > 0 and math.isfinite(m))]
    if not masses or bad:
        raise ConfigError(f"--masses {text!r}: every mass must be a number > 0 kg")
    return masses


def cmd_sweep(args) -> int:
    from ..core.simulation import steady_window

    masses = _parse_masses(args.masses)
    variants = args.variant or ["tuned"]
    for v in variants:
        if v not in VARIANTS:
            raise ConfigError(f"--variant {v!r}: known variants are {', '.join(VARIANTS)}")
    jobs = []
    for v in variants:
        files, overrides, _ = VARIANTS[v]
        cfg = _config_from_args(args, files, overrides)
        if args.duration is None:
            w0, w1 = steady_window(cfg)
            cfg = cfg.replace(**{"simulation.duration_s": w1 + 0.05})
        jobs += [(v, m, cfg) for m in masses]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    workers = args.jobs or min(len(jobs), os.cpu_count() or 1)
    results = _run_jobs(jobs, workers, not args.quiet)
    records = [m for m, _ in results]
    traces: Dict[str, list] = {}
    for (v, mass, _), (_, tr) in zip(jobs, results):
        traces.setdefault(v, []).append((mass, tr))
    w0, w1 = records[0]["window_s"]
    print(
        f"steady-state window: t in [{w0:.2f}, {w1:.2f}] s "
        f"(two periods of the sinusoid after t = {w0:g} s)"
    )
    print(format_table(records))
    pngs = plot_sweep(traces, out)
    if args.json:
        keys = (
            "variant",
            "mass_kg",
            "peak_error_m",
            "rms_error_m",
            "valve_saturated_fraction",
            "window_s",
            "peak_error_whole_run_m",
            "rms_error_whole_run_m",
            "voltage_total_variation_v_per_s",
            "voltage_sign_flip_fraction",
            "peak_pressure_error_pa",
            "control_rate_hz",
            "controller",
            "real_time_factor",
        )
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps([{k: r[k] for k in keys} for r in records], indent=2))
        print(f"json:    {args.json}")
    for p in pngs:
        print(f"figure:  {p}")
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "simulate",
        help="one offline closed-loop run: time series + summary (+ bag)",
        description="Run one closed-loop simulation of the configured axis.",
    )
    _add_config_args(p)
    p.add_argument(
        "--mass", type=_positive_float, metavar="KG", help="payload mass (plant.mass_kg)"
    )
    p.add_argument(
        "--out", default="out/simulate", metavar="DIR", help="output folder (default out/simulate)"
    )
    p.add_argument(
        "--bag", metavar="PATH", help="also write the run as an MCAP bag (ROS topic contract)"
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser(
        "sweep",
        help="paper Fig. 4/5 over payload masses, table + PNGs + JSON",
        description="Reproduce the paper's Fig. 4 and Fig. 5 for several payload masses.",
    )
    _add_config_args(p)
    p.add_argument("--masses", default="0.3,1,3,10,30", help="comma-separated payload masses [kg]")
    p.add_argument(
        "--variant",
        action="append",
        metavar="NAME",
        help=f"controller variant, repeatable: {', '.join(VARIANTS)} (default tuned)",
    )
    p.add_argument("--out", default="out/sweep", metavar="DIR", help="folder for the PNG figures")
    p.add_argument("--json", metavar="PATH", help="write one record per run")
    p.add_argument("--jobs", "-j", type=int, help="parallel worker processes (default: cores)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_sweep)
