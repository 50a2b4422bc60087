"""The benchmarks' machine speed index (pneumatic_cascade.bench.machine_speed), ROS-free."""

import math
import time

from pneumatic_cascade.bench.machine_speed import SpeedSampler, python_mops


def test_python_mops_is_a_finite_rate_that_scales_with_the_work_not_the_count():
    a, b = python_mops(50_000), python_mops(200_000)
    assert math.isfinite(a) and a > 0 and math.isfinite(b) and b > 0
    assert 0.2 < a / b < 5.0  # a rate: four times the loop is not four times the figure


def test_sampler_summary_is_ordered_and_stops():
    s = SpeedSampler(period_s=0.01).start()
    time.sleep(0.2)
    summ = s.stop()
    n = len(s.samples)
    assert summ["n"] >= 3 and summ["p10"] <= summ["p50"] <= summ["p90"]
    time.sleep(0.05)
    assert len(s.samples) == n  # no sample after stop()
    empty = SpeedSampler().summary()
    assert empty["n"] == 0 and math.isnan(empty["p50"])
