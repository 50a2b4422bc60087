"""The ROS-free helpers of scripts/soak.py (``make soak``): gaps around an event, the publisher-side
counts it reads from the nodes' diagnostics, and its command line."""

from __future__ import annotations

import importlib.util
import os

import pytest
from ros_helpers import REPO

_spec = importlib.util.spec_from_file_location("soak", REPO / "scripts" / "soak.py")
soak = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(soak)


def test_longest_gap_overall_and_in_a_window():
    t = [0, 10, 20, 150, 160, 400, 410]
    assert soak.longest_gap(t) == (240, 160)
    # a gap that starts before the window and ends inside it counts, one after it does not
    assert soak.longest_gap(t, 100, 155) == (130, 20)
    assert soak.longest_gap(t, 152, 158) == (10, 150)
    assert soak.longest_gap(t, 411, 500) is None
    assert soak.longest_gap([5]) is None


def test_published_counts_from_the_last_diagnostics():
    last = {
        "plant_simulator": {"ticks": "1000", "idle_ticks": "3"},
        "cascade_controller": {"commands_computed": "950", "safe_voltage_count": "40"},
        "trajectory_generator": {"published": "99"},
        "bag_recorder": {"messages": "5000"},
    }
    got = soak.published_counts(last)
    assert {k: v[0] for k, v in got.items()} == {
        "joint_states": 997,
        "chamber1/pressure": 997,
        "chamber2/pressure": 997,
        "valve_command": 990,
        "controller/state": 950,
        "reference": 99,
    }
    assert "diagnostics" not in got
    assert soak.published_counts({}) == {}


def test_rss_of_this_process_and_of_none():
    assert soak.rss_kib(os.getpid()) > 1000
    assert soak.rss_kib(2**22 + 1) is None


@pytest.mark.parametrize("argv", [["--minutes", "0"], ["--minutes", "-1"], ["--minutes", "nan"]])
def test_minutes_must_be_positive(argv, capsys):
    with pytest.raises(SystemExit) as e:
        soak.main(argv)
    assert e.value.code == 2
    assert "--minutes" in capsys.readouterr().err
