"""Loop statistics: samples in a preallocated ring (one store per tick), percentiles only when
diagnostics are published."""

from __future__ import annotations

from array import array
from typing import Dict


class RingStats:
    """Samples (e.g. loop periods in ms) in a preallocated ring; summaries on demand.

    :meth:`add` is the hot path (one store, no allocation). :meth:`summary` sorts the samples of
    the current window (since the last summary, at most ``size`` of them) and resets the window.
    """

    __slots__ = ("buf", "size", "i", "window", "total", "max_all")

    def __init__(self, size: int = 4096):
        self.buf = array("d", bytes(8 * size))
        self.size = size
        self.i = 0
        self.window = 0
        self.total = 0
        self.max_all = 0.0

    def add(self, x: float) -> None:
        i = self.i
        self.buf[i] = x
        i += 1
        self.i = 0 if i == self.size else i
        self.window += 1

    def summary(self) -> Dict[str, float]:
        """``n, p50, p99, p999, max`` of the current window (NaN if empty); starts a new window."""
        n = min(self.window, self.size)
        self.total += self.window
        self.window = 0
        if n == 0:
            nan = float("nan")
            return {"n": 0, "p50": nan, "p99": nan, "p999": nan, "max": nan}
        i = self.i
        if n <= i:
            vals = sorted(self.buf[i - n : i])
        else:
            vals = sorted(self.buf[self.size - (n - i) :] + self.buf[:i])
        top = vals[-1]
        if top > self.max_all:
            self.max_all = top
        return {
            "n": n,
            "p50": _pct(vals, 0.50),
            "p99": _pct(vals, 0.99),
            "p999": _pct(vals, 0.999),
            "max": top,
        }


def _pct(sorted_vals, q: float) -> float:
    n = len(sorted_vals)
    return sorted_vals[min(n - 1, int(q * n))]
