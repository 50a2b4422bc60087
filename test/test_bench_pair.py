"""make bench's pairing of the real system with its hollow floor (scripts/bench_pair.py), and the
schedstat reading behind its CPU and wake-up figures; no ROS started."""

import importlib.util
import os
import time

import pytest
from ros_helpers import REPO

from pneumatic_cascade.cli.up import process_cpu_seconds, process_schedstat


def _module():
    spec = importlib.util.spec_from_file_location("bench_pair", REPO / "scripts" / "bench_pair.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


FLOOR = """variant: one process, 3 sensor message(s) per sample, controller/state on
cpu_total_percent: {cpu}  (real system's goal: < 60 of one core)
wakeups_a+b_per_tick: 8.00
command_period_p99_ms: {p99}
latency_p50_ms: 0.060
latency_p99_ms: 0.100
machine_python_mops_p10_p50_p90: 1.0 / 2.0 / 3.0
"""
REAL = """# started axis_container (pid 1)
bag_command_period_p99_ms: {p99}  (goal <= 1.25: ok)
bag_command_ticks_percent: 99.99  (goal >= 99.9: ok)
latency_p50_ms: 0.250
latency_p99_ms: 0.500  (goal <= 1.0: ok)
cpu_axis_container_percent: {cpu}
wakeups_axis_container_per_tick: 10.00
cpu_all_four_nodes_total_percent: {cpu}  (goal < 60 (of one core): ok)
peak_error_mm: 1.680
machine_python_mops_p10_p50_p90: 4.0 / 5.0 / 6.0
"""


def test_pairs_repeats_and_prints_medians_and_ratios(monkeypatch, capsys):
    mod = _module()
    runs = iter(
        [
            FLOOR.format(cpu=20.0, p99=1.0),
            REAL.format(cpu=40.0, p99=1.2),
            FLOOR.format(cpu=10.0, p99=1.1),
            REAL.format(cpu=30.0, p99=1.1),
            FLOOR.format(cpu=30.0, p99=1.0),
            REAL.format(cpu=45.0, p99=1.3),
        ]
    )
    calls = []

    def fake_run(script, args):
        calls.append((script, args))
        return mod.parse(next(runs))

    monkeypatch.setattr(mod, "run", fake_run)
    assert mod.main(["--repeats", "3", "--duration", "5", "--load", "1"]) == 0
    assert [c[0] for c in calls] == ["bench_floor.py", "bench_ros.py"] * 3
    assert "--one-process" in calls[0][1] and "--composed" in calls[1][1]
    assert calls[0][1][calls[0][1].index("--load") + 1] == "1"
    out = dict(
        line.split(": ", 1)
        for line in capsys.readouterr().out.splitlines()
        if ": " in line and not line.startswith("#")
    )
    assert out["repeats"] == "3"
    assert out["real_cpu_percent"].startswith("40.000")
    assert out["floor_cpu_percent"].startswith("20.000")
    assert out["cpu_ratio"].startswith("2.000")  # ratios per repeat: 2, 3, 1.5
    assert out["period_p99_ratio"].startswith("1.200")  # 1.2, 1.0, 1.3
    assert out["real_wakeups_axis_container_per_tick"].startswith("10.000")
    assert out["speed_index_real"] == "4.0 / 5.0 / 6.0 | 4.0 / 5.0 / 6.0 | 4.0 / 5.0 / 6.0"


def test_four_process_layout_and_bad_repeats(monkeypatch):
    mod = _module()
    calls = []
    monkeypatch.setattr(
        mod,
        "run",
        lambda s, a: (
            calls.append((s, a))
            or mod.parse((FLOOR if s == "bench_floor.py" else REAL).format(cpu=10.0, p99=1.0))
        ),
    )
    mod.main(["--repeats", "1", "--no-composed", "--no-realtime"])
    assert "--one-process" not in calls[0][1] and "--composed" not in calls[1][1]
    assert "--no-realtime" in calls[0][1] and "--no-realtime" in calls[1][1]
    with pytest.raises(SystemExit, match="--repeats 0"):
        mod.main(["--repeats", "0"])


def test_schedstat_counts_run_time_and_wakeups_of_a_process():
    cpu0, runs0 = process_schedstat(os.getpid())
    end = time.process_time() + 0.05
    while time.process_time() < end:
        pass
    for _ in range(20):
        time.sleep(0.001)  # each sleep ends with a wake-up
    cpu1, runs1 = process_schedstat(os.getpid())
    assert cpu1 - cpu0 >= 0.04 and runs1 - runs0 >= 20
    assert process_cpu_seconds(os.getpid()) >= cpu1
    assert process_schedstat(2**22 + 12345) is None  # no such process
