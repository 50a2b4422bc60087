"""The floor beside a benchmark or a test run: how late the platform wakes a 1 ms loop.

One process per CPU, pinned to it, sleeps 1 ms in a loop (``time.sleep``) at SCHED_FIFO
:data:`PRIORITY` where permitted: above every priority ``up --realtime`` gives, so no thread of the
run can delay it. What does delay it is the platform: the host not running that virtual CPU,
interrupts, the kernel. A loop at normal scheduling is starved by the run's SCHED_FIFO threads and
measures them, not the machine; where SCHED_FIFO is not permitted the loops run at normal
scheduling and :attr:`Floor.policy` says so. Steal time (``/proc/stat``) is taken beside it.

Times of slow periods are wall-clock [ns] (the clock of ROS stamps and a bag's log times), so a
run's incident can be matched with what the platform did at that moment (:func:`stalls_in`).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from typing import Dict, List, Optional, Tuple

#: SCHED_FIFO priority of the floor loops (above ``up``'s emulator, 70, and the loop's nodes).
PRIORITY = 80
#: A floor period over this [ms]: the platform stalled (the loop stays under it otherwise).
STALL_MS = 5.0
#: Periods over this [ns] are kept with their end time.
SLOW_NS = 2_000_000

#: One CPU's loop: ``python -c PROGRAM cpu priority``; sleeps 1 ms until SIGTERM, then prints its
#: figures (JSON): policy, count, longest period, 0.1 ms histogram, and every period over
#: SLOW_NS with its end (wall clock [ns]).
PROGRAM = r"""
import json, os, signal, sys, time
cpu, prio = int(sys.argv[1]), int(sys.argv[2])
os.sched_setaffinity(0, {cpu})
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    policy = f"SCHED_FIFO {prio}"
except OSError:
    policy = "normal"
stop = []
signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
hist = [0] * 10001
slow = []
n, worst, last = 0, 0, time.monotonic_ns()
while not stop:
    time.sleep(0.001)
    t = time.monotonic_ns()
    d, last = t - last, t
    n += 1
    worst = max(worst, d)
    hist[min(d // 100000, 10000)] += 1
    if d > %(slow)d and len(slow) < 10000:
        slow.append((time.time_ns(), d))
print(json.dumps({"policy": policy, "n": n, "max_ns": worst, "hist": hist, "slow": slow}))
"""


def _steal_ticks() -> Dict[int, int]:
    """Steal time per CPU [clock ticks] from ``/proc/stat`` ({} where it cannot be read)."""
    out = {}
    try:
        with open("/proc/stat") as f:
            for line in f:
                if line.startswith("cpu") and line[3].isdigit():
                    parts = line.split()
                    out[int(parts[0][3:])] = int(parts[8]) if len(parts) > 8 else 0
    except (OSError, ValueError, IndexError):
        return {}
    return out


class Floor:
    """The per-CPU floor from :meth:`start` to :meth:`stop` (see the module doc)."""

    def __init__(self, priority: int = PRIORITY):
        self.priority = priority
        self.procs: List[Tuple[int, subprocess.Popen]] = []
        self._steal0: Dict[int, int] = {}
        self.policy = ""

    def start(self) -> "Floor":
        code = PROGRAM % {"slow": SLOW_NS}
        self._steal0 = _steal_ticks()
        for cpu in sorted(os.sched_getaffinity(0)):
            p = subprocess.Popen(
                [sys.executable, "-c", code, str(cpu), str(self.priority)],
                stdout=subprocess.PIPE,
                text=True,
                start_new_session=True,
            )
            self.procs.append((cpu, p))
        return self

    def stop(self) -> dict:
        """The figures: ``policy``, ``n``, ``max_ms``, ``p99.9_ms``, ``over_5ms`` over all CPUs,
        ``slow`` [(end wall ns, period ns, cpu)], ``cpus`` {cpu: {n, max_ms}}, ``steal_ms``
        {cpu: steal time during the floor [ms]}; {} if no loop reported."""
        procs, self.procs = self.procs, []
        for _, p in procs:
            try:
                p.send_signal(signal.SIGTERM)
            except OSError:
                pass
        per = {}
        for cpu, p in procs:
            try:
                out, _ = p.communicate(timeout=10)
                per[cpu] = json.loads(out)
            except (subprocess.TimeoutExpired, ValueError, OSError):
                p.kill()
                p.wait()
        if not per:
            return {}
        steal1, tick_ms = _steal_ticks(), 1000.0 / os.sysconf("SC_CLK_TCK")
        hist = [sum(h) for h in zip(*(r["hist"] for r in per.values()))]
        n = sum(r["n"] for r in per.values())
        acc, p999 = 0, float("nan")
        for i, c in enumerate(hist):
            acc += c
            if n and acc >= 0.999 * n:
                p999 = (i + 1) * 0.1
                break
        self.policy = ", ".join(sorted({r["policy"] for r in per.values()}))
        return {
            "policy": self.policy,
            "n": n,
            "max_ms": max(r["max_ns"] for r in per.values()) * 1e-6,
            "p99.9_ms": p999,
            "over_5ms": sum(hist[50:]),
            "slow": sorted((t, d, cpu) for cpu, r in per.items() for t, d in r["slow"]),
            "cpus": {cpu: {"n": r["n"], "max_ms": r["max_ns"] * 1e-6} for cpu, r in per.items()},
            "steal_ms": {
                c: (steal1[c] - self._steal0[c]) * tick_ms
                for c in steal1
                if c in self._steal0 and c in per
            },
        }


def stalls_in(
    fl: dict, t0_ns: int, t1_ns: int, over_ms: float = STALL_MS
) -> List[Tuple[int, int, int]]:
    """The floor's periods over ``over_ms`` that overlap [t0_ns, t1_ns] (wall clock):
    [(start wall ns, period ns, cpu)]."""
    lim = over_ms * 1e6
    return [
        (t - d, d, cpu)
        for t, d, cpu in (fl or {}).get("slow", ())
        if d > lim and t > t0_ns and t - d < t1_ns
    ]


def describe(fl: dict, origin_ns: Optional[int] = None, over_ms: float = STALL_MS) -> str:
    """One line: the floor's policy, longest period and its periods over ``over_ms`` (in run time
    from ``origin_ns`` when given), with the steal time."""
    if not fl:
        return "floor: not measured"
    slow = [(t - d, d, c) for t, d, c in fl["slow"] if d > over_ms * 1e6]
    at = ", ".join(
        f"cpu{c} {d * 1e-6:.1f} ms at "
        + (f"t = {(t0 - origin_ns) * 1e-9:.2f} s" if origin_ns else f"{t0 * 1e-9:.2f}")
        for t0, d, c in slow[:20]
    )
    steal = ", ".join(f"cpu{c} {v:.0f} ms" for c, v in sorted(fl.get("steal_ms", {}).items()))
    return (
        f"floor (1 ms loop per CPU, {fl['policy']}): max {fl['max_ms']:.1f} ms; over "
        f"{over_ms:g} ms: {at or 'none'}; steal {steal or 'n/a'}"
    )
