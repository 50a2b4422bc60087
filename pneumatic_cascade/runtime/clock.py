"""Clocks of a node: the node clock in ns, the steady clock, message stamps in ns."""

from __future__ import annotations

import time
from typing import Callable


def stamp_ns(stamp) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def make_now_ns(node) -> Callable[[], int]:
    """A fast ``now()`` of the node clock in integer ns: ``time.time_ns`` (the ROS clock *is* the
    system clock, and far cheaper to read) unless ``use_sim_time`` is set at start-up, then the
    node clock."""
    try:
        sim = bool(node.get_parameter("use_sim_time").value)
    except Exception:  # noqa: BLE001 - not declared
        sim = False
    if not sim:
        return time.time_ns
    clock = node.get_clock()
    return lambda: clock.now().nanoseconds


def steady_clock():
    from rclpy.clock import Clock, ClockType

    return Clock(clock_type=ClockType.STEADY_TIME)
