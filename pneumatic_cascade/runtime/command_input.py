"""The sampling side's ``valve_command`` input as ROS glue, shared by ``plant_simulator`` and
``valve_driver``: the polled subscription, :class:`~pneumatic_cascade.core.sampling.CommandIntake`
(commander gate, range checks, watchdog), the gate's graph check in the executor (matched-writer
count polled at 10 Hz, on the diagnostics and on a handover; never per tick) and the command
items of ``/diagnostics``. The gate's state belongs to the sample clock's cycle: the executor's
graph result is handed to it through the node's :class:`~pneumatic_cascade.core.handoff.CycleLink`
(never a lock the cycle holds across its I/O or publishing)."""

from __future__ import annotations

import struct
import time

from sensor_msgs.msg import JointState

from ..bag.cdr import read_joint_state
from ..core.commander import (
    DIAG_COMMANDER,
    DIAG_SOURCE,
    DIAG_WATCHDOG,
    FAULT,
    IDENTIFYING,
    WATCHDOG_OK,
    CommandGate,
    resolve_node_name,
)
from ..core.config import AxisConfig, ConfigError
from ..core.sampling import FOLLOWS, NOTHING, REJECTED, WATCHDOG, CommandIntake
from ..core.topics import VALVE_COMMAND, qos_profile
from ..runtime.diagnostics import Diagnostics
from ..runtime.stats import RingStats
from ..runtime.subscriptions import PolledSubscription

#: Period of the graph re-check while the command gate asks for one [s] (executor, not the tick).
RECHECK_PERIOD_S = 0.1
COMMANDER_KEY = "simulator.commander_node"


class CommandInput:
    """``valve_command`` of ``node`` into a :class:`CommandIntake` (``intake``); ``link`` is the
    sample clock's :class:`~pneumatic_cascade.core.handoff.CycleLink`, ``log`` a
    :class:`~.diagnostics.LogThrottle` written from the cycle."""

    def __init__(self, node, cfg: AxisConfig, link, log, steady_clock):
        self._node, self._link, self._log = node, link, log
        self._sub = PolledSubscription(
            node, JointState, VALVE_COMMAND.name, qos_profile(VALVE_COMMAND)
        )
        self._topic = self._sub.handle.get_topic_name()
        self._matched = 0  # the reader's matched writers at the last check
        gate = CommandGate(resolve_node_name(cfg.simulator.commander_node, node.get_namespace()))
        self.intake = CommandIntake(cfg, gate)
        self.delay = RingStats()  # sample stamp -> command received [ms]
        node.create_timer(RECHECK_PERIOD_S, self._recheck, clock=steady_clock)

    # ------------------------------------------------------------------ per tick
    def take(self, now: int, off: int) -> None:
        """Every queued command, oldest first, each acting from its receive time (steady)."""
        take = self._sub.take_sequenced
        got = take()
        while got is not None:
            rx = got[1]
            at = rx - off
            self._on_command(got[0], rx, at if at < now else now, now, got[2])
            got = take()
        intake = self.intake
        if intake.tick(now) == WATCHDOG:
            self._log.warn(
                "watchdog",
                f"no valid valve command for {intake.trip_after_ms:.1f} ms "
                f"(> simulator.command_timeout_s): valve at null {intake.u_null:g} V",
            )

    def _on_command(self, data: bytes, received_ns: int, at_ns: int, now_ns: int, seq) -> None:
        intake = self.intake
        try:
            stamp, npos, u, _nv, _v = read_joint_state(data)
        except struct.error:
            stamp, npos, u = -1, -1, float("nan")
        r = intake.command(stamp, npos, u, at_ns, now_ns, seq, received_ns - stamp)
        if r == REJECTED:
            self._log.warn(
                "reject",
                f"valve command rejected ({intake.last_rejected}): "
                f"valve at null {intake.u_null:g} V",
            )
        elif r == NOTHING or r == FOLLOWS:  # a valid command
            self.delay.add((received_ns - stamp) * 1e-6)
            if r == FOLLOWS:
                self._log.info(
                    "follow", f"valve command received ({u:.3f} V): valve follows the commands"
                )

    # ------------------------------------------------------------------ graph check (executor)
    def writers(self):
        """(graph ``(node_name, node_namespace)`` of each valve_command writer, matched count)."""
        matched = self._matched = self._sub.handle.get_publisher_count()
        infos = self._node.get_publishers_info_by_topic(self._topic)
        return [(i.node_name, i.node_namespace) for i in infos], matched

    def check(self) -> None:
        """The gate's graph check: the graph read here (executor thread, never per tick), judged
        by the cycle at its next tick."""
        gate = self.intake.gate
        breaks = gate.breaks  # before the graph: a break meanwhile keeps it shut
        writers, matched = self.writers()
        now_s = time.monotonic()
        self._link.post(lambda: self._assess(writers, matched, now_s, breaks))

    def _assess(self, writers, matched: int, now_s: float, breaks: int) -> None:
        event = self.intake.gate.assess(writers, matched, now_s, breaks)
        if event is not None:
            if event[0] == FAULT:
                self._log.logger.error(event[1])
            else:
                self._log.logger.info(event[1])

    def _recheck(self) -> None:
        # polled, not a matched-event waitable: on the EventsExecutor that stalled the whole
        # executor now and then (docs/decisions/composed-default.md)
        if self.intake.gate.recheck or self._sub.handle.get_publisher_count() != self._matched:
            self.check()

    def validate_handover(self, new: AxisConfig, keys):
        """A handover (``simulator.commander_node`` set) is refused while another node writes;
        returns the new commander's full name, or None when the key is not set."""
        if COMMANDER_KEY not in keys:
            return None
        name = new.simulator.commander_node
        fq = resolve_node_name(name, self._node.get_namespace())
        why = self.intake.gate.refusal(fq, *self.writers())
        if why:
            raise ConfigError(f"config key '{COMMANDER_KEY}' = {name!r}: {why}")
        return fq

    def hand_over(self, commander) -> None:
        """On the cycle (a posted request): the gate now admits ``commander`` (validated)."""
        self.intake.gate.hand_over(commander)

    # ------------------------------------------------------------------ diagnostics
    def status(self, level: int, msg: str):
        """(level, message) with the watchdog, rejected commands and the gate folded in; the
        caller's ``level``/``msg`` describe the healthy state."""
        c = self.intake
        if not c.have_cmd:
            level, msg = max(level, Diagnostics.WARN), "no valve command yet: valve at null"
        elif c.tripped:
            level, msg = max(level, Diagnostics.WARN), "command watchdog tripped: valve at null"
        if c.win_rejected:
            level = max(level, Diagnostics.WARN)
            msg = (
                f"{c.win_rejected} valve command(s) rejected ({c.last_rejected}): "
                "valve at null; " + msg
            )
        g = c.gate
        if g.state == FAULT:
            level, msg = Diagnostics.ERROR, g.message() + "; " + msg
        elif g.state == IDENTIFYING:
            level, msg = max(level, Diagnostics.WARN), g.message() + "; " + msg
        return level, msg

    def items(self):
        """The command items of ``/diagnostics`` (resets the rejected-in-window count)."""
        c = self.intake
        g = c.gate
        wd = "waiting" if not c.have_cmd else "tripped" if c.tripped else WATCHDOG_OK
        out = [
            (DIAG_WATCHDOG, wd),
            ("watchdog_trips", c.trips),
            ("watchdog_trip_after_ms", c.trip_after_ms),
            ("valve_command_last_v", c.u_last),
            ("commands_valid", c.n_valid),
            ("commands_rejected", c.n_rejected),
            ("commands_rejected_window", c.win_rejected),
            ("last_rejected", c.last_rejected or "-"),
            (DIAG_COMMANDER, g.commander),
            (DIAG_SOURCE, g.state),
            ("valve_command_writers", ", ".join(g.writers) or "-"),
            ("foreign_writers", ", ".join(g.foreign) or "-"),
            ("commands_refused", g.refused),
            ("command_sequence_breaks", g.breaks),
        ]
        c.win_rejected = 0
        return out
