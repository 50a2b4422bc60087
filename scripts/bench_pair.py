#!/usr/bin/env python3
"""The real system against its hollow floor, side by side in one invocation (``make bench``).

Each repeat runs ``bench_floor.py`` (the same message pattern with the work taken out) and then
``bench_ros.py`` (the real nodes), in the same process layout (default: one process, as ``up``;
``--no-composed``: four), each with ``--load N`` busy processes beside it. A machine whose speed
drifts within a minute makes single figures meaningless; the ratios of one repeat are measured a
few seconds apart. Prints each repeat, then the medians over the repeats and their ratios: command
period p99 real/floor, CPU real/floor, ticks, latency as sent p50/p99, CPU and wake-ups per
process, and the machine speed index.

    .venv/bin/python scripts/bench_pair.py [--repeats 3] [--duration 10] [--load N] [--no-composed]
                                           [--no-realtime]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Dict, List

ROOT = Path(__file__).resolve().parents[1]

#: Figures taken from each run (name in the script's output -> short name).
FLOOR_KEYS = {
    "command_period_p99_ms": "period_p99_ms",
    "latency_p50_ms": "latency_p50_ms",
    "latency_p99_ms": "latency_p99_ms",
    "cpu_total_percent": "cpu_percent",
}
REAL_KEYS = {
    "bag_command_period_p99_ms": "period_p99_ms",
    "bag_command_ticks_percent": "ticks_percent",
    "latency_p50_ms": "latency_p50_ms",
    "latency_p99_ms": "latency_p99_ms",
    "cpu_all_four_nodes_total_percent": "cpu_percent",
    "peak_error_mm": "peak_error_mm",
}


def parse(text: str) -> Dict[str, str]:
    """``name: value`` lines (goal annotations dropped)."""
    out = {}
    for line in text.splitlines():
        if ": " in line and not line.startswith("#"):
            k, v = line.split(": ", 1)
            out[k.strip()] = v.split("  (")[0].strip()
    return out


def number(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def run(script: str, args: List[str]) -> Dict[str, str]:
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    p = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / script), *args],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    if p.returncode != 0:
        sys.stderr.write(p.stdout[-2000:] + p.stderr[-2000:])
        raise SystemExit(f"{script} {' '.join(args)}: exit code {p.returncode}")
    return parse(p.stdout)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3, help="paired repeats (default 3)")
    ap.add_argument("--duration", type=float, default=10.0, help="measured seconds per run")
    ap.add_argument("--load", type=int, default=0, help="busy-loop processes beside each run")
    ap.add_argument(
        "--composed",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="one process (default, as `up`) or four",
    )
    ap.add_argument(
        "--realtime",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="SCHED_FIFO as `up` where permitted (default) or normal scheduling",
    )
    a = ap.parse_args(argv)
    if a.repeats < 1:
        raise SystemExit(f"--repeats {a.repeats}: expected 1 or more")
    common = ["--duration", f"{a.duration:g}", "--load", str(a.load)]
    common.append("--realtime" if a.realtime else "--no-realtime")
    floor_args = common + (["--one-process"] if a.composed else [])
    real_args = common + (["--composed"] if a.composed else [])
    rows = []
    print(
        f"layout: {'one process' if a.composed else 'four processes'}; load_processes: {a.load}; "
        f"scheduling: {'SCHED_FIFO where permitted' if a.realtime else 'normal'}"
    )
    for i in range(a.repeats):
        f = run("bench_floor.py", floor_args)
        r = run("bench_ros.py", real_args)
        row = {f"floor_{v}": number(f.get(k)) for k, v in FLOOR_KEYS.items()}
        row.update({f"real_{v}": number(r.get(k)) for k, v in REAL_KEYS.items()})
        row["period_p99_ratio"] = row["real_period_p99_ms"] / row["floor_period_p99_ms"]
        row["cpu_ratio"] = row["real_cpu_percent"] / row["floor_cpu_percent"]
        for side, figures in (("floor_", f), ("real_", r)):
            for k, v in figures.items():
                if k.startswith(("wakeups_", "cpu_")) and k.endswith(("_per_tick", "_percent")):
                    row[side + k] = number(v)
        row["speed_index_floor"] = f.get("machine_python_mops_p10_p50_p90", "nan")
        row["speed_index_real"] = r.get("machine_python_mops_p10_p50_p90", "nan")
        rows.append(row)
        print(
            f"# repeat {i + 1}: "
            + ", ".join(
                f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()
            ),
            flush=True,
        )
    print(f"repeats: {a.repeats}")
    for k in rows[0]:
        vals = [row[k] for row in rows if k in row]
        if isinstance(vals[0], float):
            print(f"{k}: {statistics.median(vals):.3f}  (median of {len(vals)})")
        else:
            print(f"{k}: {' | '.join(vals)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
