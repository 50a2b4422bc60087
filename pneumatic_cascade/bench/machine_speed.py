"""How fast the host runs Python right now: a speed index for benchmark figures.

On a shared virtual machine the CPU time of a fixed piece of Python can change within a minute
without reported steal (docs/performance.md), and CPU percentages with it; so a CPU figure is only
comparable with one taken at the same speed, and the benchmarks print this index beside theirs.

:func:`python_mops` runs a fixed float loop and returns million loop iterations per second of
*thread CPU time* (``time.thread_time_ns``: preemption does not count, so it gives the speed of
the CPU the thread got, not the load). :class:`SpeedSampler` runs it (about 10 ms) every
``period_s`` in a background thread (about 1 % of one core at the default 1 s) and summarises the
samples.
"""

from __future__ import annotations

import threading
import time
from typing import Dict, List

#: Loop iterations per :func:`python_mops` call (about 10 ms).
_ITERATIONS = 150_000


def python_mops(iterations: int = _ITERATIONS) -> float:
    """Million iterations per second of thread CPU time of a fixed float loop."""
    t0 = time.thread_time_ns()
    x = 0.0
    for i in range(iterations):
        x += i * 0.5
    dt = time.thread_time_ns() - t0
    return iterations / (dt * 1e-9) / 1e6 if dt > 0 else float("nan")


class SpeedSampler:
    """:func:`python_mops` every ``period_s`` in a daemon thread, from :meth:`start` to
    :meth:`stop`; :meth:`summary` gives ``n``, ``p10``, ``p50``, ``p90`` [Mops/s]."""

    def __init__(self, period_s: float = 1.0):
        self.period_s = period_s
        self.samples: List[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="speed_sampler", daemon=True)

    def start(self) -> "SpeedSampler":
        self._thread.start()
        return self

    def stop(self) -> Dict[str, float]:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)
        return self.summary()

    def _run(self) -> None:
        while True:
            self.samples.append(python_mops())
            if self._stop.wait(self.period_s):
                return

    def summary(self) -> Dict[str, float]:
        v = sorted(x for x in self.samples if x == x)
        if not v:
            nan = float("nan")
            return {"n": 0, "p10": nan, "p50": nan, "p90": nan}

        def q(p):
            return v[min(len(v) - 1, int(p * len(v)))]

        return {"n": len(v), "p10": q(0.1), "p50": q(0.5), "p90": q(0.9)}
