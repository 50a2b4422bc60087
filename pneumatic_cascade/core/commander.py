"""Who may command the valve: one configured node; any other writer on ``valve_command`` is a fault.

The sampling side (plant simulator, later a valve driver) applies ``valve_command`` only from the
node ``simulator.commander_node`` (default ``cascade_controller``, resolved in the sampler's own
namespace). DDS gives no access control (no DDS Security in the Jazzy wheels) and a received
message does not name its writer (rclpy's message info has sequence numbers and timestamps, no
publisher GID), so two detectors decide, and both treat "not known to be the commander" as
"not the commander":

* graph (not per tick: when the reader's matched-writer count changes, at the diagnostics rate
  and when asked):
  the writers the ROS graph lists on the topic with their node names, and the reader's own
  matched-writer count (current before any data of a new writer is accepted). A matched writer
  whose node the graph does not name yet is unidentified.
* sequence (per message, plain ints): one writer numbers its messages 1, 2, 3, ...; any other step
  (a second writer interleaving, a jump back or ahead) refuses that message, closes the gate and
  asks for a graph check. A commander's lost messages close it too (until the check reopens it).

States (:attr:`CommandGate.state`), commands applied only in ``accepting``:

``accepting``    every matched writer is the commander's (at least one).
``no writer``    none matched: not a fault (the watchdog holds the valve at null).
``identifying``  a matched writer not named yet, or a sequence break not yet explained: valve at
                 null, not latched; the graph then shows only the commander (e.g. it restarted)
                 -> ``accepting``, another node -> ``fault``, still unnamed after
                 :data:`IDENTIFY_TIMEOUT_S` -> ``fault``.
``fault``        a writer of another node was listed: valve at null, ERROR naming it, latched.

Why latched: while the valve was at null the commander's reference ran on (and the foreign node
may have moved the axis); resuming by itself when the foreign writer leaves would start the axis
unexpectedly, which a protective stop must not do (IEC 60204-1 §7.5). The reset is the deliberate
act of naming the commander: setting ``simulator.commander_node`` (the same node or a new one) is
refused while any writer other than that node is listed, and otherwise clears the fault; commands
are applied again once the graph confirms that node's writer. That is also the handover.

Residual: a foreign message is applied only if it arrives before its writer's match reaches the
node and its number continues the commander's exactly, or it is the first message after the gate
opened. The commander must publish from one writer (two writers of one node break the sequence).
"""

from __future__ import annotations

from typing import Iterable, List, Mapping, Optional, Sequence, Tuple

#: rmw's placeholders for an endpoint whose node the graph does not know yet.
UNKNOWN_NODE_NAME = "_NODE_NAME_UNKNOWN_"
UNKNOWN_NAMESPACE = "_NODE_NAMESPACE_UNKNOWN_"
#: A matched writer still unnamed after this long is a fault [s] (discovery names nodes in ms).
IDENTIFY_TIMEOUT_S = 5.0

ACCEPTING, NO_WRITER, IDENTIFYING, FAULT = "accepting", "no writer", "identifying", "fault"

#: ``/diagnostics`` keys of a sampling-side node's command input (runtime/command_input.py), read
#: by the trajectory's start gate (:func:`applies_commands_of`).
DIAG_COMMANDER, DIAG_SOURCE, DIAG_WATCHDOG = "commander", "command_source", "watchdog"
#: ``watchdog`` value while valid commands arrive within the timeout.
WATCHDOG_OK = "ok"
#: ``/diagnostics`` key of a node whose output stage is switched (the valve driver: disabled,
#: enabled, fault); a node without it applies what it accepts.
DIAG_OUTPUT, OUTPUT_ENABLED = "output", "enabled"


def applies_commands_of(values: Mapping[str, str], controllers: Iterable[str]) -> Optional[bool]:
    """From the ``/diagnostics`` values of a node that publishes ``joint_states``: True when it
    applies the commands of one of ``controllers`` (fully qualified names) now (its commander,
    gate accepting, watchdog ok, its output stage enabled where it has one), False when not,
    None when the status has no command items (a plant not of this package: nothing to
    judge)."""
    if DIAG_COMMANDER not in values:
        return None
    return (
        values[DIAG_COMMANDER] in set(controllers)
        and values.get(DIAG_SOURCE) == ACCEPTING
        and values.get(DIAG_WATCHDOG) == WATCHDOG_OK
        and values.get(DIAG_OUTPUT, OUTPUT_ENABLED) == OUTPUT_ENABLED
    )


def resolve_node_name(name: str, namespace: str) -> str:
    """Fully qualified node name: ``name`` if absolute, else ``name`` inside ``namespace``."""
    if name.startswith("/"):
        return name
    return namespace.rstrip("/") + "/" + name


def writer_name(node_name: str, node_namespace: str) -> Optional[str]:
    """Fully qualified name of a graph endpoint's node, or None while the graph does not know it."""
    if (
        not node_name
        or node_name == UNKNOWN_NODE_NAME
        or not node_namespace
        or node_namespace == UNKNOWN_NAMESPACE
    ):
        return None
    return resolve_node_name(node_name, node_namespace)


def _classify(commander: str, writers: Iterable[Tuple[str, str]], matched: int):
    """(commander's writers, other nodes' names, unidentified count, all names) of the graph's
    ``(node_name, node_namespace)`` writers and the reader's ``matched`` count."""
    own, unnamed = 0, 0
    others: List[str] = []
    names: List[str] = []
    for node, ns in writers:
        fq = writer_name(node, ns)
        if fq is None:
            unnamed += 1
            names.append("<unidentified>")
        elif fq == commander:
            own += 1
            names.append(fq)
        else:
            if fq not in others:
                others.append(fq)
            names.append(fq)
    unknown = max(unnamed, matched - own - len(others), 0)
    return own, others, unknown, sorted(names)


class CommandGate:
    """The accept/refuse decision for one command reader (see the module doc).

    :meth:`admit` is the per-message hot path (plain ints, no allocation); :meth:`assess`,
    :meth:`refusal` and :meth:`hand_over` run off the tick with the graph's writers. The caller
    serialises :meth:`admit` and :meth:`assess` (the sampler's loop lock) and reads
    :attr:`breaks` before it reads the graph, so a break during the query keeps the gate shut.
    """

    def __init__(self, commander: str, identify_timeout_s: float = IDENTIFY_TIMEOUT_S):
        self.commander = commander  # fully qualified node name
        self.identify_timeout_s = identify_timeout_s
        self.open = False  # read by the tick: apply commands
        self.state = NO_WRITER
        self.latched = False
        self.last_seq = -1  # publication sequence number of the last message
        self.breaks = 0  # sequence discontinuities seen
        self.refused = 0  # messages not applied (not from the commander)
        self.recheck = True  # a graph check is wanted
        self.writers: Sequence[str] = ()  # names the last check listed
        self.foreign: Sequence[str] = ()  # other nodes listed now
        self.unidentified = 0  # matched writers the graph does not name now
        self.fault_text = ""
        self._unknown_since: Optional[float] = None

    # ---------------------------------------------------------------- per message (hot path)
    def admit(self, seq: Optional[int]) -> bool:
        """True to apply the message with publication sequence number ``seq`` (None: the rmw
        gives none, the graph decides alone)."""
        if seq is None:
            if self.open:
                return True
            self.refused += 1
            return False
        last = self.last_seq
        self.last_seq = seq
        if last >= 0 and seq != last + 1:
            self.breaks += 1
            self.recheck = True
            if self.open:
                self.open = False
                self.state = IDENTIFYING
        if self.open:
            return True
        self.refused += 1
        return False

    # ---------------------------------------------------------------- off the tick
    def assess(
        self, writers: Iterable[Tuple[str, str]], matched: int, now_s: float, breaks_seen: int
    ) -> Optional[Tuple[str, str]]:
        """Update the state from the graph: ``writers`` = ``(node_name, node_namespace)`` of each
        publisher the graph lists on the topic, ``matched`` = the reader's matched-writer count,
        ``breaks_seen`` = :attr:`breaks` read before the graph was. Returns ``(state, text)`` of a
        change worth a log line (into ``fault`` or ``accepting``), else None."""
        own, others, unknown, names = _classify(self.commander, writers, matched)
        self.writers = tuple(names)
        self.foreign = tuple(others)
        self.unidentified = unknown
        self.recheck = False
        if unknown:
            if self._unknown_since is None:
                self._unknown_since = now_s
        else:
            self._unknown_since = None
        if others or (unknown and now_s - self._unknown_since >= self.identify_timeout_s):
            self.open = False
            self.state = FAULT
            if self.latched:
                return None
            self.latched = True
            who = (
                ", ".join(others)
                if others
                else (
                    f"{unknown} writer(s) the ROS graph does not name after "
                    f"{self.identify_timeout_s:g} s"
                )
            )
            self.fault_text = (
                f"valve_command from {who}, not the commander {self.commander}: "
                "valve at null, commands ignored until simulator.commander_node "
                "is set again"
            )
            return FAULT, self.fault_text
        if self.latched:
            self.open = False
            self.state = FAULT
            return None
        if unknown or breaks_seen != self.breaks:
            self.open = False
            self.state = IDENTIFYING
            self.recheck = True
            return None
        if own and matched:
            was = self.open
            self.open = True
            self.state = ACCEPTING
            return (
                None
                if was
                else (ACCEPTING, f"valve_command from the commander {self.commander} accepted")
            )
        self.open = False
        self.state = NO_WRITER
        return None

    def refusal(
        self, candidate: str, writers: Iterable[Tuple[str, str]], matched: int
    ) -> Optional[str]:
        """Why ``candidate`` (fully qualified) cannot take over now, or None: only its own
        writers may be listed at the handover."""
        _own, others, unknown, _names = _classify(candidate, writers, matched)
        if others:
            return (
                f"valve_command still has a writer of {', '.join(others)}: stop it first "
                f"(at the handover only {candidate} may publish it)"
            )
        if unknown:
            return (
                f"valve_command has {unknown} writer(s) the ROS graph does not name yet: "
                "try again when they are identified or gone"
            )
        return None

    def hand_over(self, commander: str) -> None:
        """``commander`` commands from now on; a latched fault is cleared. The gate stays shut
        until the next :meth:`assess` confirms that node's writer."""
        self.commander = commander
        self.latched = False
        self.fault_text = ""
        self.open = False
        self.state = IDENTIFYING
        self.last_seq = -1
        self.recheck = True
        self._unknown_since = None

    def message(self) -> str:
        """Diagnostics text of a state that keeps the valve at null, else ''."""
        if self.state == FAULT:
            if self.foreign or self.unidentified:
                return self.fault_text
            return self.fault_text + " (the writer is gone)"
        if self.state == IDENTIFYING:
            return "valve_command writer not identified yet: valve at null"
        return ""
