#!/usr/bin/env python3
"""What one DDS publish costs, hot (back to back) and cold (after a 1 ms sleep, as in a 1 kHz node).

One process, no subscriber, a reliable and a best-effort publisher of a 52-byte
sensor_msgs/FluidPressure, published as CDR bytes (``Publisher.publish(bytes)``, what the nodes do)
and as an rclpy message. Prints the mean wall time of the ``publish`` call per case, plus the same
for a pure-Python loop of 100 float additions, so the cold/hot ratio of DDS code can be compared
with that of plain interpreter work.

A 1 kHz node wakes up cold every tick, so the number of messages and wake-ups per millisecond
sets its CPU, not the arithmetic (figures: docs/performance.md).

    .venv/bin/python scripts/bench_publish_cost.py [--n 3000]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


def _mean_us(fn, n: int, sleep_s: float) -> float:
    pc = time.perf_counter
    total = 0.0
    for _ in range(n):
        t = pc()
        fn()
        total += pc() - t
        if sleep_s:
            time.sleep(sleep_s)
    return total / n * 1e6


def _python_work():
    s = 0.0
    for i in range(100):
        s += i * 0.5
    return s


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=3000, help="calls per case (default 3000)")
    ap.add_argument("--domain-id", type=int, default=None)
    a = ap.parse_args(argv)

    from pneumatic_cascade.cli.up import default_domain_id

    os.environ["ROS_DOMAIN_ID"] = str(
        a.domain_id if a.domain_id is not None else 150 + default_domain_id() % 80
    )
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import FluidPressure

    from pneumatic_cascade.bag.cdr import fluid_pressure_packer

    rclpy.init()
    node = Node("bench_publish_cost")
    data = fluid_pressure_packer()(1, 0, 4.0e5, 0.0)
    msg = FluidPressure(fluid_pressure=4.0e5)
    lines = []
    try:
        for sleep_s, label in ((0.0, "hot"), (0.001, "cold")):
            lines.append(f"python_loop_{label}_us: {_mean_us(_python_work, a.n, sleep_s):.2f}")
        for rel in (ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT):
            qos = QoSProfile(depth=10, reliability=rel, history=HistoryPolicy.KEEP_LAST)
            pub = node.create_publisher(
                FluidPressure, f"bench_publish_cost_{rel.name.lower()}", qos
            )
            for what, fn in (
                ("bytes", lambda: pub.publish(data)),
                ("message", lambda: pub.publish(msg)),
            ):
                for sleep_s, label in ((0.0, "hot"), (0.001, "cold")):
                    us = _mean_us(fn, a.n, sleep_s)
                    lines.append(f"publish_{rel.name.lower()}_{what}_{label}_us: {us:.2f}")
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print("\n".join(lines), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
