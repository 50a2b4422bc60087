"""The floor beside benchmarks and the Modbus ``up`` test (``pneumatic_cascade.bench.floor``)."""

from __future__ import annotations

import os
import signal
import time

from pneumatic_cascade.bench.floor import Floor, describe, stalls_in


def test_floor_runs_a_loop_per_cpu_and_sees_a_stopped_loop():
    floor = Floor().start()
    try:
        time.sleep(0.3)
        cpu, proc = floor.procs[0]
        t0 = time.time_ns()
        os.kill(proc.pid, signal.SIGSTOP)  # the platform not running that CPU's loop
        time.sleep(0.04)
        os.kill(proc.pid, signal.SIGCONT)
        t1 = time.time_ns()
        time.sleep(0.1)
    finally:
        fl = floor.stop()
    assert set(fl["cpus"]) == set(os.sched_getaffinity(0))
    assert all(c["n"] > 50 for c in fl["cpus"].values())
    assert fl["policy"] in ("SCHED_FIFO 80", "normal")
    hits = stalls_in(fl, t0, t1)
    assert [c for _, _, c in hits] == [cpu]
    assert hits[0][1] >= 35e6 and fl["max_ms"] >= 35.0
    assert f"cpu{cpu} " in describe(fl) and "steal" in describe(fl)


def test_stalls_in_takes_the_periods_that_overlap_the_window():
    ms = 1_000_000
    fl = {"slow": [(100 * ms, 6 * ms, 0), (200 * ms, 3 * ms, 1), (300 * ms, 8 * ms, 1)]}
    # periods [94, 100], [197, 200] (under 5 ms), [292, 300]
    assert stalls_in(fl, 95 * ms, 96 * ms) == [(94 * ms, 6 * ms, 0)]
    assert stalls_in(fl, 101 * ms, 291 * ms) == []
    assert stalls_in(fl, 150 * ms, 295 * ms) == [(292 * ms, 8 * ms, 1)]
    assert stalls_in(fl, 150 * ms, 295 * ms, over_ms=2.0) == [
        (197 * ms, 3 * ms, 1),
        (292 * ms, 8 * ms, 1),
    ]
    assert stalls_in({}, 0, 1) == [] and describe({}) == "floor: not measured"
