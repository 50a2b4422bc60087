"""(d) Closed loop of the real processes (simulator + controller + trajectory) and sign conventions.

* Open loop, simulator only: U above the null voltage fills chamber 1 (p1 - p2 rises, effort > 0)
  and moves the piston towards +y; below null the opposite (docs/MODEL.md §1); the three sensor
  topics share each sample's stamp, and stamps lie on the simulator's step grid (no jitter).
* Closed loop: the axis follows the paper's sinusoid. The bound is loose on purpose
  (TRACKING_LIMIT_M): the shipped 1 kHz tuning needs a loop delay of essentially zero, and the
  sensor-to-valve latency of separate processes costs the default gains tens of millimetres; a
  sign error or a broken loop instead ends at an end stop (hundreds of millimetres). The error
  figures are printed for the record.
"""

from __future__ import annotations

import math
import signal
import time

import pytest
from ros_helpers import message_class

from pneumatic_cascade.bag.cdr import read_fluid_pressure, read_joint_state
from pneumatic_cascade.core import topics as T
from pneumatic_cascade.core.controller import SIGNAL_NAMES
from pneumatic_cascade.runtime.clock import stamp_ns

NODES = ("plant_simulator", "cascade_controller", "trajectory_generator")
pytestmark = [pytest.mark.ros, pytest.mark.slow]
#: Loose bound on the rms of y - y_d after the soft start (a sign error gives > 0.3 m; the loop
#: delay and a busy machine give tens of millimetres).
TRACKING_LIMIT_M = 0.2


@pytest.mark.parametrize("voltage,sign", [(6.5, +1), (3.5, -1)])
def test_open_loop_sign_conventions(rig, voltage, sign):
    lis = rig.listener
    lis.subscribe(T.JOINT_STATES)
    lis.subscribe(T.CHAMBER1_PRESSURE, parse=read_fluid_pressure)
    lis.subscribe(T.CHAMBER2_PRESSURE, parse=read_fluid_pressure)
    rig.start(
        "plant_simulator",
        {"simulator.command_timeout_s": 5.0, "simulator.commander_node": "test_listener"},
    )
    JointState = message_class(T.VALVE_COMMAND)
    pub = lis.node.create_publisher(
        JointState, T.VALVE_COMMAND.name, T.qos_profile(T.VALVE_COMMAND)
    )
    lis.wait_count("joint_states", 5, timeout=30)
    y0 = lis.latest("joint_states")[1].position[0]
    f0 = lis.latest("joint_states")[1].effort[0]
    lis.wait_subscribers(T.VALVE_COMMAND.name, 1, timeout=20)
    lis.node.create_timer(0.01, lambda: pub.publish(JointState(name=["valve"], position=[voltage])))

    def moved():
        m = lis.latest("joint_states")[1]
        return sign * (m.position[0] - y0) > 0.02

    lis.wait_for(moved, 15, f"the piston to move {'+' if sign > 0 else '-'}y at U = {voltage} V")
    m = lis.latest("joint_states")[1]
    assert sign * m.velocity[0] > 0
    lis.wait_count("joint_states", 120, timeout=30)
    # same stamp on the three sensor topics (one sample)
    js = {stamp_ns(m.header.stamp) for m in lis.since("joint_states", 0.0)}
    p1 = {st for st, _p in lis.since("chamber1/pressure", 0.0)}
    p2 = {st for st, _p in lis.since("chamber2/pressure", 0.0)}
    assert len(js & p1 & p2) > 10
    # the stamp is the sample's time on the simulator's step grid (as a sampling driver stamps
    # the acquisition), not the jittery publishing time: every gap is a whole number of periods
    st = sorted(js)
    gaps = [b - a for a, b in zip(st, st[1:])]
    off_grid = [g for g in gaps if g < 500_000 or abs(g - round(g / 1e6) * 1e6) > 50_000]
    assert len(gaps) > 50 and len(off_grid) <= 0.01 * len(gaps), off_grid[:20]
    # the pneumatic force built up in the direction of motion at the start (A*(p1 - p2))
    efforts = [msg.effort[0] for msg in lis.since("joint_states", 0.0)]
    assert sign * (max(efforts, key=lambda e: sign * e) - f0) > 10.0


def test_closed_loop_tracks_the_sinusoid(rig):
    lis = rig.listener
    lis.subscribe(T.CONTROLLER_STATE, parse=read_joint_state)  # position[0] = y_err
    lis.subscribe(T.JOINT_STATES, key="js_raw", parse=read_joint_state)
    lis.subscribe(T.DIAGNOSTICS)
    procs = [rig.start(n) for n in NODES]
    lis.wait_count("controller/state", 1, timeout=30)
    t_start = time.monotonic()
    soft_start_s = 2.0  # config/trajectory.yaml
    lis.wait_for(lambda: time.monotonic() - t_start > soft_start_s + 3.2, 20, "the run")
    assert SIGNAL_NAMES[0] == "y_err_m"
    states = lis.since("controller/state", 0.0)  # (stamp_ns, n, y_err, n, v_err)
    y_of = {stamp: y for stamp, _n, y, _nv, _v in lis.since("js_raw", 0.0)}
    t0 = states[0][0]
    pairs = [
        (y_of[stamp], y_of[stamp] - e)
        for stamp, _n, e, _nv, _v in states
        if (stamp - t0) * 1e-9 > soft_start_s + 0.5 and stamp in y_of
    ]  # (y, y_d)
    assert len(pairs) > 300, f"only {len(pairs)} matched samples after the soft start"
    errs = [y - yd for y, yd in pairs]
    peak = max(abs(e) for e in errs)
    rms = math.sqrt(sum(e * e for e in errs) / len(errs))
    ctrl, _ = lis.wait_diag("cascade_controller", timeout=5)
    sim, _ = lis.wait_diag("plant_simulator", timeout=5)
    print(
        f"closed loop: peak |y_err| {peak * 1e3:.2f} mm, rms {rms * 1e3:.2f} mm over {len(errs)} "
        f"samples; latency p50 {ctrl['latency_stamp_to_command_p50_ms']} ms p99 "
        f"{ctrl['latency_stamp_to_command_p99_ms']} ms; controller timer p99 "
        f"{ctrl['timer_period_p99_ms']} ms; simulator real-time factor "
        f"{sim['real_time_factor']}; "
        f"commands fresh/1 late/2 late/older {sim['command_for_last_sample']}/"
        f"{sim['command_1_sample_late']}/{sim['command_2_samples_late']}/"
        f"{sim['command_older_or_none']}"
    )
    # the axis follows the sinusoid: y and y_d are strongly correlated and y swings over most of
    # the reference's range (a sign error ends at an end stop: no swing, no correlation)
    ys = [y for y, _ in pairs]
    yds = [yd for _, yd in pairs]
    assert max(ys) - min(ys) > 0.5 * (max(yds) - min(yds)), (min(ys), max(ys))
    assert _correlation(ys, yds) > 0.8
    assert rms < TRACKING_LIMIT_M, f"rms tracking error {rms * 1e3:.1f} mm"
    # the compute-time split: per sample law <= until the command is out <= the whole, so the
    # same order holds for every percentile of the three series
    law, to_cmd, whole = (
        float(ctrl[k])
        for k in (
            "compute_law_fraction_of_period_p99",
            "compute_to_command_fraction_of_period_p99",
            "compute_fraction_of_period_p99",
        )
    )
    assert 0.0 < law <= to_cmd <= whole, (law, to_cmd, whole)
    assert all(p.alive() for p in procs)
    for p in procs:
        assert p.stop(signal.SIGTERM) == 0


def _correlation(a, b) -> float:
    n = len(a)
    ma, mb = sum(a) / n, sum(b) / n
    cov = sum((x - ma) * (y - mb) for x, y in zip(a, b))
    va = sum((x - ma) ** 2 for x in a)
    vb = sum((y - mb) ** 2 for y in b)
    return cov / math.sqrt(va * vb)
