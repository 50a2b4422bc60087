#!/usr/bin/env python3
"""Benchmark of the ROS system: the four nodes as separate processes over DDS (localhost only).

Runs ``up``'s machinery (:class:`pneumatic_cascade.cli.up.Runner`, default config, ``--duration``
s) and prints ``name: value`` lines over the interval from ``--warmup`` s after the controller
runs to the stop: control period and missed ticks as sent (the bag's ``publish_time``) and as
received (:func:`pneumatic_cascade.analysis.figures.command_timing`), the controller's own
diagnostics (worst ~1 s window), command ticks, sensor-to-command latency, CPU per node from
``schedstat`` (``top`` misreports 1 kHz loads), steal, idle and the Python speed index
(:mod:`pneumatic_cascade.bench.machine_speed`; compare CPU figures only at a similar index).

``--composed``: one ``axis_container`` process (as ``up``). Scheduling as ``up`` (SCHED_FIFO
where permitted, ``--no-realtime`` off; the ``scheduling`` line says which; docs/performance.md).
``--load N``: N busy-loop processes from the warm-up on (a starved machine at will).
``--late-reader T``: ``scripts/late_reader.py`` subscribes to every stream T s into the interval
for 4 s (``late_reader_max_command_gap_ms`` vs ``other_max_command_gap_ms``); ``--late-writers``:
it creates publishers instead, a join that can stop the commands (runner.NODES).

Goals (``ok``/``FAIL``): period p99 <= 1.25 ms, >= 99.9 % ticks, latency p99 <= 1 ms, controller
compute p99 <= 10 % of the period, every node < 60 % of one core. Exit code 0 unless the run failed.

    .venv/bin/python scripts/bench_ros.py [--duration 20] [--warmup 2] [--domain-id N] [--keep]
                                          [--composed] [--load N] [--set KEY=VALUE ...]
                                          [--late-reader T [--late-writers]]
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pneumatic_cascade.analysis.summary import summarize_run  # noqa: E402
from pneumatic_cascade.bench.load import start_load, stop_load  # noqa: E402
from pneumatic_cascade.bench.machine_speed import SpeedSampler  # noqa: E402
from pneumatic_cascade.cli.up import (  # noqa: E402
    RECORDER_NICE,
    Runner,
    default_domain_id,
    process_schedstat,
    signal_name,
)
from pneumatic_cascade.core.config import ros_default_paths  # noqa: E402


def _proc_stat():
    with open("/proc/stat") as f:
        vals = [int(x) for x in f.readline().split()[1:]]
    return vals  # user nice system idle iowait irq softirq steal ...


def _num(x, default=float("nan")):
    try:
        return float(x)
    except (TypeError, ValueError):
        return default


def _overrides(items) -> dict:
    """``--set KEY=VALUE`` items as ``up`` takes them (checked against the schema: a bad key or
    value ends the benchmark with the schema's one-line reason)."""
    from pneumatic_cascade.core.config import ConfigError, coerce, load_config, parse_override

    try:
        out = dict(parse_override(text) for text in items)
        load_config(ros_default_paths(), out)
    except ConfigError as exc:
        raise SystemExit(f"--set: {exc}") from None
    return {k: coerce(k, v) for k, v in out.items()}


def _late_reader_figures(bag, reader_text: str, w0: int, w1: int):
    """(name, value) lines for ``--late-reader``: the longest ``valve_command`` gap at the recorder
    [ms] from the reader's start until 1 s after it left, and elsewhere in [w0, w1] (log times)."""
    import re

    from pneumatic_cascade.analysis.reading import resolve_topics
    from pneumatic_cascade.bag import open_bag
    from pneumatic_cascade.core.topics import VALVE_COMMAND

    m = re.search(r"join_ns (\d+) left_ns (\d+) received (.*)", reader_text)
    if not m:
        return [("late_reader", "did not report: " + (reader_text.strip()[-300:] or "no output"))]
    j0, j1 = int(m.group(1)), int(m.group(2)) + 1_000_000_000
    b = open_bag(bag)
    found, _notes = resolve_topics(b.topics)
    topics = [found[VALVE_COMMAND.name]] if VALVE_COMMAND.name in found else []
    t = [log for _n, log, _p, _d in b.iter_messages(topics=topics) if w0 <= log <= w1]
    near = [(y - x) * 1e-6 for x, y in zip(t, t[1:]) if j0 <= y and x <= j1]
    other = [(y - x) * 1e-6 for x, y in zip(t, t[1:]) if y < j0 or x > j1]
    return [
        ("late_reader_received", m.group(3).strip()),
        ("late_reader_max_command_gap_ms", max(near) if near else float("nan")),
        ("other_max_command_gap_ms", max(other) if other else float("nan")),
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=20.0, help="seconds of control (default 20)")
    ap.add_argument(
        "--warmup", type=float, default=2.0, help="seconds excluded from the CPU figures"
    )
    ap.add_argument("--domain-id", type=int, default=None)
    ap.add_argument("--bag", default=None, help="bag path (default: a temporary directory)")
    ap.add_argument("--keep", action="store_true", help="keep the bag")
    ap.add_argument("--verbose", action="store_true", help="forward the nodes' output")
    ap.add_argument(
        "--recorder-nice",
        type=int,
        default=None,
        help="niceness added to the recorder (default: the runner's, %d)" % RECORDER_NICE,
    )
    ap.add_argument(
        "--realtime",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="SCHED_FIFO for the control-loop nodes where permitted, as `up` (default "
        "on; --no-realtime: normal scheduling)",
    )
    ap.add_argument(
        "--composed",
        action="store_true",
        help="the four nodes in one process (axis_container), as `up` (its default)",
    )
    ap.add_argument(
        "--load",
        type=int,
        default=0,
        help="busy-loop processes to run during the measured interval (default 0)",
    )
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="configuration override for every node, as `up --set`",
    )
    ap.add_argument(
        "--late-reader",
        type=float,
        default=None,
        metavar="T",
        help="start scripts/late_reader.py T s into the measured interval",
    )
    ap.add_argument(
        "--late-writers",
        action="store_true",
        help="with --late-reader: it creates publishers instead (late_reader.py --writers)",
    )
    a = ap.parse_args(argv)
    if a.late_reader is not None and not 0 <= a.late_reader < a.duration:
        raise SystemExit(f"--late-reader {a.late_reader:g}: must be in [0, --duration)")
    if a.load < 0:
        raise SystemExit(f"--load {a.load}: expected 0 or more processes")

    tmp = None
    if a.bag:
        bag = Path(a.bag)
    else:
        tmp = tempfile.mkdtemp(prefix="bench_ros_")
        bag = Path(tmp) / "bag"
    domain = a.domain_id if a.domain_id is not None else 101 + default_domain_id()
    overrides = _overrides(a.set)
    runner = Runner(
        ros_default_paths(),
        overrides,
        bag,
        domain,
        output=sys.stderr if a.verbose else None,
        log=(lambda m: print(f"# {m}", file=sys.stderr, flush=True)),
        recorder_nice=RECORDER_NICE if a.recorder_nice is None else a.recorder_nice,
        realtime=a.realtime,
        composed=a.composed,
    )
    stop = threading.Event()
    cpu0 = {}
    cpu1 = {}
    runs0 = {}
    runs1 = {}
    from pneumatic_cascade.core.config import load_config

    rate_hz = load_config(ros_default_paths(), overrides).controller.control_rate_hz
    stat = {}
    load = []
    reader = []
    speed = []
    ok = False
    try:
        if not runner.start(stop):
            print("# the system did not start", file=sys.stderr)
            return 1

        def on_poll(elapsed):
            if not cpu0 and elapsed >= a.warmup:
                stat["t0"], stat["s0"], stat["w0"] = time.monotonic(), _proc_stat(), time.time_ns()
                speed.append(SpeedSampler().start())
                for p in runner.procs:
                    cpu0[p.name] = p.cpu_seconds()
                    runs0[p.name] = (process_schedstat(p.pid) or (0.0, 0))[1]
                if a.load:
                    load.extend(start_load(a.load, a.duration + 5.0))
            if (
                a.late_reader is not None
                and not reader
                and cpu0
                and elapsed >= a.warmup + a.late_reader
            ):
                reader.append(
                    subprocess.Popen(
                        [sys.executable, str(Path(__file__).resolve().parent / "late_reader.py")]
                        + (["--writers"] if a.late_writers else []),
                        env=runner.env(),
                        stdout=subprocess.PIPE,
                        stderr=subprocess.STDOUT,
                        text=True,
                    )
                )

        ok = runner.run(a.duration + a.warmup, stop, on_poll=on_poll)
        stat["t1"], stat["s1"], stat["w1"] = time.monotonic(), _proc_stat(), time.time_ns()
        if speed:
            stat["speed"] = speed[0].stop()
        for p in runner.procs:
            cpu1[p.name] = p.cpu_seconds()
            runs1[p.name] = (process_schedstat(p.pid) or (0.0, 0))[1]
    finally:
        stop_load(load)
        reader_text = ""
        for p in reader:
            try:
                reader_text = p.communicate(timeout=30)[0]
            except subprocess.TimeoutExpired:
                p.kill()
                reader_text = p.communicate()[0]
        codes = runner.stop()
    for name, rc in codes.items():
        if rc != 0:
            print(f"# {name}: {signal_name(rc)}", file=sys.stderr)
    if not ok or not cpu0:
        print("# a node exited during the run", file=sys.stderr)
        return 1

    s = summarize_run(bag, log_window=(stat["w0"], stat["w1"]))
    dt = stat["t1"] - stat["t0"]
    d = [b - a_ for a_, b in zip(stat["s0"], stat["s1"])]
    total_ticks = sum(d[:8]) or 1
    lines = []

    def out(name, value, fmt="{:.3f}", goal=None):
        text = (
            fmt.format(value)
            if isinstance(value, (int, float)) and math.isfinite(value)
            else str(value)
        )
        if goal is not None:
            text += "  (goal %s: %s)" % (goal[0], "ok" if goal[1] else "FAIL")
        lines.append(f"{name}: {text}")

    out(
        "processes",
        "one (axis_container, --composed)"
        if a.composed
        else "four (" + ", ".join(runner.node_names) + ")",
        "{}",
    )
    rt = runner.realtime_applied
    out(
        "scheduling",
        ("SCHED_FIFO " + ", ".join(f"{n} {p}" for n, p in rt.items()))
        if rt
        else "normal (SCHED_OTHER)",
        "{}",
    )
    out("load_processes", len(load), "{:d}")
    out("overrides", ", ".join(a.set) or "-", "{}")
    # the goals on the commands as the controller sent them (source timestamps); the same at the
    # recorder's reception as information (None: the bag has no source timestamps)
    cp, cr = s["command_period_sent_ms"] or s["command_period_ms"], s["command_period_ms"]
    out("bag_command_period_p50_ms", cp["p50"])
    out("bag_command_period_p99_ms", cp["p99"], goal=("<= 1.25", cp["p99"] <= 1.25))
    out("bag_command_period_p99.9_ms", cp["p99.9"])
    out("bag_command_period_max_ms", cp["max"])
    out("bag_command_period_received_p99_ms", cr["p99"])
    out("bag_command_missed_ticks", s["missed_ticks"], "{:d}")
    out(
        "bag_command_ticks_percent",
        100 * s["ticks_fraction"],
        "{:.2f}",
        goal=(">= 99.9", s["ticks_fraction"] >= 0.999),
    )
    # the controller's own figures: its ~1 s diagnostics windows inside the measured interval
    wins = [
        v
        for t, v in s["diagnostics_series"].get("cascade_controller", [])
        if stat["w0"] + 1_000_000_000 <= t <= stat["w1"]
    ]

    def worst(key):
        vals = [_num(v.get(key)) for v in wins]
        vals = [x for x in vals if math.isfinite(x)]
        return max(vals) if vals else float("nan")

    def delta(key):
        vals = [_num(v.get(key)) for v in wins]
        return vals[-1] - vals[0] if len(vals) > 1 else float("nan")

    out("controller_diag_windows", len(wins), "{:d}")
    out("controller_timer_period_p50_ms", worst("timer_period_p50_ms"))
    out(
        "controller_timer_period_p99_ms",
        worst("timer_period_p99_ms"),
        goal=("<= 1.25", worst("timer_period_p99_ms") <= 1.25),
    )
    out("controller_timer_period_p99.9_ms", worst("timer_period_p99.9_ms"))
    out("controller_timer_period_max_ms", worst("timer_period_max_ms"))
    ticks, missed = delta("ticks"), delta("missed_ticks")
    out("controller_ticks", ticks, "{:.0f}")
    out("controller_missed_ticks", missed, "{:.0f}")
    out("controller_computed", delta("commands_computed"), "{:.0f}")
    frac = worst("compute_fraction_of_period_p99")
    out("controller_compute_p99_fraction_of_period", frac, goal=("<= 0.10", frac <= 0.10))
    # where the computation's time goes (no goal): until the command is out, and the law alone
    out(
        "controller_compute_to_command_p99_fraction_of_period",
        worst("compute_to_command_fraction_of_period_p99"),
    )
    out(
        "controller_compute_law_p50_fraction_of_period", worst("compute_law_fraction_of_period_p50")
    )
    out(
        "controller_compute_law_p99_fraction_of_period", worst("compute_law_fraction_of_period_p99")
    )
    lat, lr = s["latency_sent_ms"] or s["latency_ms"], s["latency_ms"]
    out("latency_p50_ms", lat["p50"])
    out("latency_p99_ms", lat["p99"], goal=("<= 1.0", lat["p99"] <= 1.0))
    out("latency_p99.9_ms", lat["p99.9"])
    out("latency_max_ms", lat["max"])
    out("latency_received_p50_ms", lr["p50"])
    out("latency_received_p99_ms", lr["p99"])
    out("period_latency_source", s["period_latency_basis"], "{}")
    total = 0.0
    all4 = 0.0
    for name in runner.node_names:
        c0, c1 = cpu0.get(name), cpu1.get(name)
        if c0 is None or c1 is None:
            out(f"cpu_{name}_percent", "n/a", "{}")
            all4 = float("nan")
            continue
        pct = 100.0 * (c1 - c0) / dt
        if name != "bag_recorder":
            total += pct
        all4 += pct
        out(f"cpu_{name}_percent", pct, "{:.1f}")
        if name in runs0 and name in runs1:
            # threads scheduled in per control period: the wake-ups the tick costs
            out(f"wakeups_{name}_per_tick", (runs1[name] - runs0[name]) / (dt * rate_hz), "{:.2f}")
    if not a.composed:
        out("cpu_control_nodes_total_percent", total, "{:.1f}")
    out(
        "cpu_all_four_nodes_total_percent", all4, "{:.1f}", goal=("< 60 (of one core)", all4 < 60.0)
    )
    out("machine_steal_percent", 100.0 * d[7] / total_ticks, "{:.1f}")
    out("machine_idle_percent", 100.0 * (d[3] + d[4]) / total_ticks, "{:.1f}")
    sp = stat.get("speed") or {"p10": float("nan"), "p50": float("nan"), "p90": float("nan")}
    out(
        "machine_python_mops_p10_p50_p90",
        f"{sp['p10']:.1f} / {sp['p50']:.1f} / {sp['p90']:.1f}",
        "{}",
    )
    out("cpu_interval_s", dt, "{:.2f}")
    out("peak_error_mm", 1e3 * s["peak_error_m"])
    out("bag_messages", sum(s["message_counts"].values()), "{:d}")
    if a.late_reader is not None:
        for name, value in _late_reader_figures(bag, reader_text, stat["w0"], stat["w1"]):
            out(name, value, "{}" if isinstance(value, str) else "{:.1f}")
    print("\n".join(lines), flush=True)
    if a.keep or a.bag:
        print(f"# bag: {bag}", file=sys.stderr)
    elif tmp:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
