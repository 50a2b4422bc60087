"""A periodic loop on its own thread on absolute steady-clock deadlines (a hardware sampler's
clock), as ros2_control's ``ros2_control_node`` runs its update loop."""

from __future__ import annotations

import time
from typing import Callable, Optional

from .process import fail_process


class SteadyLoop:
    """Calls ``fn()`` every ``period_s`` from its own thread, on absolute steady-clock deadlines.

    The pattern of ros2_control's ``ros2_control_node``: the periodic work runs in a dedicated
    thread that sleeps until the next deadline (``clock_nanosleep`` on CLOCK_MONOTONIC inside
    :func:`time.sleep`) while the executor thread serves parameters, services and the 1 Hz
    diagnostics. An rclpy timer on the EventsExecutor is served by a timer thread of the executor
    (asio) that hands each expiry to the executor thread: two wake-ups per tick; this takes one
    (docs/decisions/sample-clock-thread.md). A missed deadline is skipped, not queued, as with an
    rclpy timer; with ``run_late`` a call that overran runs the next one at once, late (only
    deadlines a whole period in the past are skipped): an I/O cycle close to the period then
    keeps its rate instead of losing every overrun's sample.
    The thread inherits the process' scheduling (SCHED_FIFO when started with ``--realtime``).

    No lock is held around ``fn``: the owner hands requests to the cycle through a
    :class:`~pneumatic_cascade.core.handoff.CycleLink` (a lock held across the cycle's I/O or
    publishing makes whatever takes it wait on them). An exception in ``fn`` stops the loop and
    is handed to ``on_error`` (``run_nodes`` then ends the process with it, as an exception
    in a timer callback would). Always on the steady clock: a simulated ``/clock`` does not drive
    it (a real-time loop, like a hardware sampler, runs on wall time).
    """

    def __init__(
        self,
        period_s: float,
        fn: Callable[[], None],
        name: str = "loop",
        on_error: Optional[Callable[[BaseException], None]] = None,
        *,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], None] = time.sleep,
        run_late: bool = False,
    ):
        import threading

        self.period_ns = int(round(period_s * 1e9))
        self._clock_ns, self._sleep = clock_ns, sleep  # injectable for tests
        self._fn = fn
        self._run_late = run_late
        self._on_error = on_error or fail_process
        self._stop = threading.Event()
        self._next_ns = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def time_until_next_call(self) -> int:
        """Steady time [ns] until the next deadline (as ``rclpy.timer.Timer``)."""
        return self._next_ns - self._clock_ns()

    def cancel(self) -> None:
        """Stop the loop: ``fn`` is not called again once a running call has returned (at once
        when called from ``fn``)."""
        self._stop.set()

    def join(self, timeout: float = 2.0) -> None:
        """:meth:`cancel` and wait for the thread to end."""
        import threading

        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout)

    def _run(self) -> None:
        period = self.period_ns
        mono, sleep, fn, stopped = (
            self._clock_ns,
            self._sleep,
            self._fn,
            self._stop.is_set,
        )
        nxt = mono() + period
        self._next_ns = nxt
        run_late = self._run_late
        try:
            while not stopped():
                d = nxt - mono()
                if d > 0:
                    sleep(d * 1e-9)
                self._next_ns = nxt + period  # as a timer's during its callback
                if stopped():
                    break
                fn()
                nxt += period
                now = mono()
                if now >= nxt:  # missed deadlines are skipped, not queued
                    late = (now - nxt) // period + 1
                    if run_late:  # the one just missed runs at once, late
                        late -= 1
                    nxt += late * period
        except BaseException as exc:  # noqa: BLE001 - handed to the process, not swallowed
            self._on_error(exc)
