#!/usr/bin/env python3
"""Bag analysis benchmark: read + decode rate of ``pneumatic-cascade analyze`` against the plain
``mcap_ros2`` reader loop and the raw ``mcap`` and ``rosbags`` readers, on the same synthetic
1 kHz contract bag in the same run.

    .venv/bin/python scripts/bench_bag.py [--duration 60] [--bag PATH] [--repeat 3] [--no-mcap-ros2]

Figures (``name: value``, messages per wall-clock and per CPU second, the CPU one the steadier on
a shared machine; compare ratios): ``analysis_read_decode`` (``load_run``, best of ``--repeat``),
``analysis_full`` (+ ``compute_metrics``), ``mcap_ros2_loop`` (decode to objects), ``baseline_*``
(:func:`pneumatic_cascade.bench.bag.bench_baselines`: raw reads and ``joint_states`` into numpy
columns per reader, with ratios) and ``analysis_vs_*_raw``. Goal:
``analysis_read_decode_msgs_per_s >= 200000``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

GOAL_MSGS_PER_S = 200_000


def _timed(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    n = fn()
    return n, time.perf_counter() - w0, time.process_time() - c0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--duration", type=float, default=60.0, help="seconds of synthetic 1 kHz data (default 60)"
    )
    p.add_argument("--bag", help="benchmark this bag instead of a synthetic one")
    p.add_argument(
        "--repeat", type=int, default=3, help="runs of our reader; the best is reported (default 3)"
    )
    p.add_argument("--no-mcap-ros2", action="store_true", help="skip the (slow) mcap_ros2 loop")
    args = p.parse_args(argv)

    from pneumatic_cascade.analysis import compute_metrics, load_run
    from pneumatic_cascade.bag import open_bag
    from pneumatic_cascade.bench.bag import bench_baselines, synthesize_contract_bag

    out = []

    def emit(name, value):
        out.append((name, value))
        if isinstance(value, float):
            value = f"{value:.6g}" if abs(value) < 1e3 else f"{value:.0f}"
        print(f"{name}: {value}", flush=True)

    with tempfile.TemporaryDirectory() as tmp:
        path = args.bag
        if path is None:
            path = os.path.join(tmp, "synth")  # a rosbag2 directory: rosbags reads it too
            synthesize_contract_bag(path, args.duration, bag_dir=True)
            emit("bag", "synthetic %g s at 1 kHz (%s)" % (args.duration, "5 contract topics"))
        else:
            emit("bag", path)
        bag = open_bag(path)
        n_msgs = bag.message_count
        emit("bag_messages", n_msgs)
        emit("bag_bytes", sum(f.stat().st_size for f in bag.files))

        best = None
        for _ in range(max(1, args.repeat)):
            n, wall, cpu = _timed(lambda: load_run(path, progress=False).messages_read)
            if best is None or wall < best[1]:
                best = (n, wall, cpu)
        n, wall, cpu = best
        emit("analysis_read_decode_messages", n)
        emit("analysis_read_decode_seconds", wall)
        emit("analysis_read_decode_msgs_per_s", n / wall)
        emit("analysis_read_decode_msgs_per_cpu_s", n / cpu if cpu > 0 else float("inf"))
        ours = n / wall

        def full():
            run = load_run(path, progress=False)
            compute_metrics(run)
            return run.messages_read

        n2, wall2, cpu2 = _timed(full)
        emit("analysis_full_msgs_per_s", n2 / wall2)
        emit("analysis_full_msgs_per_cpu_s", n2 / cpu2 if cpu2 > 0 else float("inf"))

        base = bench_baselines(path, repeat=args.repeat)
        for key, value in base.items():
            if not key.endswith("_seconds"):
                emit("baseline_" + key, "n/a" if value is None else value)
        for lib in ("mcap", "rosbags"):
            raw = base.get(lib + "_raw_msgs_per_s")
            emit(f"analysis_vs_{lib}_raw", ours / raw if raw else "n/a")

        if not args.no_mcap_ros2:
            from pneumatic_cascade.bench.bag import mcap_ros2_loop

            k, wall3, cpu3 = _timed(lambda: mcap_ros2_loop(bag.files))
            emit("mcap_ros2_loop_messages", k)
            emit("mcap_ros2_loop_seconds", wall3)
            emit("mcap_ros2_loop_msgs_per_s", k / wall3)
            emit("mcap_ros2_loop_msgs_per_cpu_s", k / cpu3 if cpu3 > 0 else float("inf"))
            emit("speedup_vs_mcap_ros2", ours / (k / wall3))
            emit(
                "speedup_vs_mcap_ros2_cpu",
                (n / cpu) / (k / cpu3) if cpu > 0 and cpu3 > 0 else float("nan"),
            )
        emit("goal_msgs_per_s", GOAL_MSGS_PER_S)
        emit("goal_met_wall", "yes" if ours >= GOAL_MSGS_PER_S else "no")
        emit("goal_met_cpu", "yes" if (n / cpu if cpu > 0 else 0) >= GOAL_MSGS_PER_S else "no")
    return 0


if __name__ == "__main__":
    sys.exit(main())
