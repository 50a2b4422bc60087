#!/usr/bin/env python3
"""A late reader: a separate process that joins a running axis, subscribes to every stream of the
topic contract (as ``ros2 bag record`` or Foxglove would when started on a running system), stays
``--seconds``, and leaves. With ``--writers`` it instead creates a publisher on every stream and
publishes nothing (a late *writer*, as a second trajectory source or ``ros2 topic pub`` would be
before its first message). It prints one line, ``join_ns <system time [ns] it started> left_ns <..>
received <messages per topic>``; ``scripts/bench_ros.py --late-reader T`` starts it and measures
what its joining and leaving did to the control loop.

    ROS_DOMAIN_ID=N ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST .venv/bin/python scripts/late_reader.py
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pneumatic_cascade.core.topics import ALL_TOPICS, qos_profile  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=4.0, help="how long to stay (default 4)")
    ap.add_argument("--namespace", default="", help="namespace of the axis (default: none)")
    ap.add_argument(
        "--writers",
        action="store_true",
        help="publishers (that publish nothing) instead of subscriptions",
    )
    a = ap.parse_args(argv)
    if not a.seconds > 0:
        raise SystemExit(f"--seconds {a.seconds:g}: must be > 0")
    join_ns = time.time_ns()
    import rclpy

    rclpy.init()
    node = rclpy.create_node("late_reader", namespace=a.namespace or None)
    got = {t.name: 0 for t in ALL_TOPICS}
    for t in ALL_TOPICS:
        cls = getattr(importlib.import_module(f"{t.package}.msg"), t.type_name)

        def count(_data, name=t.name):
            got[name] += 1

        if a.writers:
            node.create_publisher(cls, t.name, qos_profile(t))
        else:
            node.create_subscription(cls, t.name, count, qos_profile(t), raw=True)
    end = time.monotonic() + a.seconds
    try:
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print(
        f"join_ns {join_ns} left_ns {time.time_ns()} received "
        + " ".join(f"{k}={v}" for k, v in got.items()),
        flush=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
