"""``/diagnostics`` of a node and throttled logging: one status per node at about 1 Hz, a
transient fault logged at most once per period and key, a latched fault once at ERROR."""

from __future__ import annotations

import math
import time
from typing import Any, Dict, List, Sequence, Tuple


class LogThrottle:
    """At most one line per ``period_s`` and key; the decision is made before rclpy's logger is
    called (rclpy's ``throttle_duration_sec`` inspects the caller's frame and source file on every
    call, too slow for a condition that may flap at 1 kHz). Throttling is for repeating transient
    conditions; a latched fault (once until reset) goes through :meth:`latched`, never dropped."""

    def __init__(self, logger, period_s: float = 1.0):
        self.logger = logger
        self.period_ns = int(period_s * 1e9)
        self._next: Dict[str, int] = {}

    def _due(self, key: str) -> bool:
        now = time.monotonic_ns()
        if now < self._next.get(key, 0):
            return False
        self._next[key] = now + self.period_ns
        return True

    # one call site per severity: rclpy refuses a call site whose severity changes
    def info(self, key: str, text: str) -> None:
        if self._due(key):
            self.logger.info(text)

    def warn(self, key: str, text: str) -> None:
        if self._due(key):
            self.logger.warning(text)

    def error(self, key: str, text: str) -> None:
        if self._due(key):
            self.logger.error(text)

    def latched(self, text: str) -> None:
        """ERROR, unthrottled, keyed by nothing: the caller logs a latched fault once when it
        latches (not per tick), whatever other lines were throttled just before."""
        self.logger.error(text)


def fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return f"{value:.6g}"
    return str(value)


def stats_items(prefix: str, s: Dict[str, float], unit: str = "ms") -> List[Tuple[str, str]]:
    return [
        (f"{prefix}_p50_{unit}", fmt(s["p50"])),
        (f"{prefix}_p99_{unit}", fmt(s["p99"])),
        (f"{prefix}_p99.9_{unit}", fmt(s["p999"])),
        (f"{prefix}_max_{unit}", fmt(s["max"])),
        (f"{prefix}_samples", str(s["n"])),
    ]


class Diagnostics:
    """Publisher of one DiagnosticStatus per call on ``/diagnostics`` (topic contract QoS)."""

    OK, WARN, ERROR, STALE = 0, 1, 2, 3

    def __init__(self, node, hardware_id: str = "pneumatic_axis"):
        from diagnostic_msgs.msg import DiagnosticArray

        from ..core.topics import DIAGNOSTICS, qos_profile

        self.node = node
        self.hardware_id = hardware_id
        self.pub = node.create_publisher(
            DiagnosticArray, DIAGNOSTICS.name, qos_profile(DIAGNOSTICS)
        )
        self.name = node.get_fully_qualified_name().lstrip("/")

    def publish(self, level: int, message: str, items: Sequence[Tuple[str, Any]]) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        st = DiagnosticStatus(
            level=bytes([level]),
            name=self.name,
            message=message,
            hardware_id=self.hardware_id,
            values=[KeyValue(key=k, value=fmt(v)) for k, v in items],
        )
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.node.get_clock().now().to_msg()
        self.pub.publish(arr)


class CycleDiagnostics:
    """``/diagnostics`` of a node whose state a real-time cycle owns, through its
    :class:`~pneumatic_cascade.core.handoff.CycleLink` (``link``): every ``service_period_s`` the
    executor writes the cycle's queued log lines and publishes a snapshot the cycle built; every
    ``period_s`` it runs ``before()`` (e.g. the commander gate's graph check) and asks the cycle
    for a snapshot (built at once on the executor while no cycle runs). ``build()`` returns
    ``(level, message, items, rings)``; ``rings`` are ``(prefix, RingStats)`` the cycle no longer
    writes, summarised here. A snapshot asked and not built within ``stall_s``: STALE."""

    def __init__(
        self,
        node,
        link,
        build,
        before=None,
        clock=None,
        period_s: float = 1.0,
        service_period_s: float = 0.05,
        stall_s: float = 2.0,
    ):
        self._node, self._link, self._build, self._before = node, link, build, before
        self.diag = Diagnostics(node)
        self.period_s, self._stall_ns = period_s, int(stall_s * 1e9)
        self._next = 0.0
        self._asked_ns = 0  # when a snapshot was asked of the cycle (0: none outstanding)
        node.create_timer(service_period_s, self._service, clock=clock)

    def publish_snapshot(self, snap) -> None:
        level, msg, items, rings = snap
        items = list(items)
        for prefix, ring in rings:
            items += stats_items(prefix, ring.summary())
        self.diag.publish(level, msg, items)

    def now(self) -> None:
        """Publish now (the executor owns the state, or the cycle is asked for it)."""
        self._next = 0.0
        self._service()

    def _service(self) -> None:
        link = self._link
        link.log.flush(self._node.get_logger())
        snap = link.take_snapshot()
        if snap is not None:
            self._asked_ns = 0
            self.publish_snapshot(snap)
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + self.period_s
        if self._before is not None:
            self._before()
        if not link.running:
            self.publish_snapshot(self._build())
            return
        t = time.monotonic_ns()
        if self._asked_ns and t - self._asked_ns > self._stall_ns:
            waited = (t - self._asked_ns) * 1e-9
            self.diag.publish(
                Diagnostics.STALE, f"real-time cycle stalled: no snapshot for {waited:.1f} s", []
            )
            return
        if not self._asked_ns:
            self._asked_ns = t
        link.want_snapshot()
