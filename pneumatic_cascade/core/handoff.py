"""Hand-offs between a real-time cycle and the executor, lock-free (ros2_control's async
hardware components): nothing the executor does waits on the cycle's I/O, and the cycle never
waits on the executor.

* requests: callables the executor posts, run by the cycle at the top of its next cycle, in the
  order posted (while no cycle owns the state, at once on the caller's thread);
* snapshots: the executor asks, the cycle builds one at the end of its next cycle and swaps it
  in by one assignment; the executor reads it whenever it likes;
* log lines: the cycle appends, the executor writes them (a blocked stderr never stalls a cycle).

``collections.deque`` ``append``/``popleft`` and attribute assignments are atomic in CPython,
which is all the two sides share.

>>> link = CycleLink()
>>> got = []
>>> link.post(lambda: got.append("now"))  # no cycle owns the state: runs at once
>>> link.running = True
>>> link.post(lambda: got.append("at the cycle"))
>>> got
['now']
>>> link.drain()  # the cycle's first act
>>> got
['now', 'at the cycle']
>>> link.want_snapshot(); link.offer(lambda: "state"); link.take_snapshot()
'state'
>>> link.take_snapshot() is None  # each snapshot is taken once
True
"""

from __future__ import annotations

from collections import deque
from typing import Any, Callable, Optional

#: Log lines kept for the executor at most (a flood is cut, its size counted).
LOG_QUEUE = 256


class DeferredLog:
    """A logger-like sink (``info``, ``warning``, ``error``) that queues the lines; the owner's
    executor writes them with :meth:`flush`. Wrap it in a ``LogThrottle`` for per-key throttling
    decided on the cycle's side."""

    def __init__(self, maxlen: int = LOG_QUEUE):
        self._q: deque = deque(maxlen=maxlen)
        self.dropped = 0

    def _put(self, level: str, text: str) -> None:
        q = self._q
        if len(q) == q.maxlen:
            self.dropped += 1
        q.append((level, text))

    def info(self, text: str) -> None:
        self._put("info", text)

    def warning(self, text: str) -> None:
        self._put("warning", text)

    def error(self, text: str) -> None:
        self._put("error", text)

    def flush(self, logger) -> None:
        """Write the queued lines, oldest first, to ``logger`` (executor side)."""
        q = self._q
        while q:
            level, text = q.popleft()
            if level == "error":
                logger.error(text)
            elif level == "warning":
                logger.warning(text)
            else:
                logger.info(text)
        if self.dropped:
            n, self.dropped = self.dropped, 0
            logger.warning(f"{n} log line(s) of the I/O cycle dropped (queue full)")


class CycleLink:
    """The hand-offs of one cycle (see the module doc). ``running``: a cycle thread owns the
    state (set by the owner when it starts the cycle, cleared once the cycle has ended)."""

    def __init__(self):
        self._inbox: deque = deque()
        self._want = False
        self._snapshot: Optional[Any] = None
        self.running = False
        self.log = DeferredLog()

    # executor side
    def post(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` at the top of the next cycle (at once while no cycle runs)."""
        if self.running:
            self._inbox.append(fn)
        else:
            self.drain()
            fn()

    def want_snapshot(self) -> None:
        self._want = True

    def take_snapshot(self):
        """The snapshot built since the last call, or None."""
        s, self._snapshot = self._snapshot, None
        return s

    # cycle side
    def drain(self) -> None:
        """Run every posted request, oldest first (the cycle's first act)."""
        q = self._inbox
        while q:
            q.popleft()()

    def offer(self, build: Callable[[], Any]) -> None:
        """At the end of a cycle: build the snapshot the executor asked for."""
        if self._want:
            self._want = False
            self._snapshot = build()
