"""Background CPU load for benchmarks: busy-loop processes (a starved machine at will)."""

from __future__ import annotations

import multiprocessing
import time
from typing import List


def _busy(end: float) -> None:
    """A CPU hog until ``time.monotonic()`` passes ``end``."""
    x = 0
    while time.monotonic() < end:
        for _ in range(10000):
            x += 1


def start_load(n: int, seconds: float) -> List[multiprocessing.Process]:
    """``n`` busy-loop processes for at most ``seconds``."""
    procs = [
        multiprocessing.Process(target=_busy, args=(time.monotonic() + seconds,), daemon=True)
        for _ in range(n)
    ]
    for p in procs:
        p.start()
    return procs


def stop_load(procs) -> None:
    for p in procs:
        p.terminate()
    for p in procs:
        p.join(5)
