"""The controller side of the loop without ROS (pneumatic_cascade.core.control_loop): sample
assembly, input checks, the reference rule, the fault policy, the trip, and that the node's step,
the offline loop and the replay are one law call."""

import math

import pytest

from pneumatic_cascade.core.config import AxisConfig, load_config
from pneumatic_cascade.core.control_loop import (
    ERROR,
    EV_FAULT,
    EV_RECOVERED,
    EV_TRIPPED,
    NEW_FAULT,
    NEW_SAMPLE,
    NOTHING,
    WARN,
    ControlLoop,
    ReferenceBuffer,
    effective_config,
    out_of_range,
    point_index,
)
from pneumatic_cascade.core.controller import make_controller
from pneumatic_cascade.core.trajectory import extrapolate

MS = 1_000_000
P = 3e5  # a plausible absolute chamber pressure [Pa]


class Clock:
    def __init__(self):
        self.ns = 10**9

    def __call__(self):
        return self.ns


def loop_of(**over):
    clock = Clock()
    return ControlLoop(AxisConfig().replace(**over), steady_ns=clock), clock


def sample(loop, stamp, y=0.5, v=0.0, p1=P, p2=P):
    r1 = loop.pressure(1, stamp, p1)
    r2 = loop.pressure(2, stamp, p2)
    return r1, r2, loop.joint_state(stamp, 1, y, 1, v)


def hold_reference(loop, t0, n=100, y=0.5):
    return loop.reference([t0 + i * MS for i in range(n)], [y] * n, [0.0] * n, [0.0] * n, [0.0] * n)


def test_a_sample_is_complete_with_all_three_streams_in_any_order():
    loop, _ = loop_of()
    assert loop.joint_state(5 * MS, 1, 0.5, 1, 0.1) == NOTHING
    assert loop.pressure(2, 5 * MS, P) == NOTHING
    assert loop.pressure(1, 5 * MS, 2 * P) == NEW_SAMPLE
    assert (loop.s_stamp, loop.s_y, loop.s_v, loop.s_p1, loop.s_p2) == (5 * MS, 0.5, 0.1, 2 * P, P)
    assert sample(loop, 7 * MS)[2] == NEW_SAMPLE
    # an older stamp that completes late is not the newest sample
    assert sample(loop, 6 * MS)[2] == NOTHING and loop.s_stamp == 7 * MS
    assert loop.n_samples == 2


def test_invalid_input_faults_its_topic_once_until_a_valid_message():
    loop, _ = loop_of()
    assert loop.pressure(1, MS, math.nan) == NEW_FAULT
    assert loop.invalid_topic == "chamber1/pressure" and "nan" in loop.bad["chamber1/pressure"]
    assert loop.pressure(1, MS, -1.0) == NOTHING  # still faulted: no new transition
    assert loop.fault_reason(MS)[0] == ERROR
    assert "chamber1/pressure" in loop.fault_reason(MS)[1]
    assert loop.joint_state(MS, 0, 0.5, 1, 0.0) == NEW_FAULT
    assert "missing" in loop.bad["joint_states"]
    assert loop.joint_state(MS, 1, 5.0, 1, 0.0) == NOTHING
    assert "outside" in loop.bad["joint_states"]
    sample(loop, 2 * MS)
    assert not loop.bad["chamber1/pressure"] and not loop.bad["joint_states"]
    assert loop.n_bad == 4


def test_reference_batches_are_checked():
    buf = ReferenceBuffer(0.0, 1.0)
    z = [0.0, 0.0]
    assert buf.check([], [], [], [], []) == "no trajectory point"
    assert "point 1: position 2.0 m outside [0, 1] m" == buf.check([0, 1], [0.5, 2.0], z, z, z)
    assert "non-finite" in buf.check([0, 1], [0.5, 0.5], [0.0, math.nan], z, z)
    assert "goes back by 1e-09 s" in buf.check([1, 0], [0.5, 0.5], z, z, z)
    loop, _ = loop_of()
    assert loop.reference([0, 1], [0.5, 2.0], z, z, z) == NEW_FAULT
    assert not loop.ref.have
    assert hold_reference(loop, 0) == NOTHING and loop.ref.have and not loop.bad["reference"]


def test_point_rule_and_extrapolation():
    t = [10, 20, 30]
    assert [point_index(t, 0, s) for s in (5, 10, 19, 20, 35)] == [0, 0, 0, 1, 2]
    assert point_index(t, 2, 15) == 0  # a cursor past the stamp restarts
    assert point_index([0, 1, 2, 3, 4], 1, 9, lo=1, hi=3) == 2  # within one message's slice
    buf = ReferenceBuffer()
    buf.take([0, MS], [0.1, 0.2], [1.0, 2.0], [3.0, 4.0], [5.0, 6.0])
    assert buf.at(MS // 2) == extrapolate(0.1, 1.0, 3.0, 5.0, 0.5e-3)
    assert buf.at(2 * MS, move=False) == extrapolate(0.2, 2.0, 4.0, 6.0, 1e-3) and buf.i == 0
    assert buf.at(3 * MS) and buf.i == 1


def test_fault_policy_stale_sample_and_reference():
    loop, _ = loop_of()
    sample(loop, 10 * MS)
    u = loop.compute(10 * MS)
    # not yet run since the activation: counted, but not a new fault entry
    assert not loop.law_ran and u == loop.safe_u and loop.event == 0 and loop.win_entries == 0
    assert loop.last_fault == "reference: none received yet" and loop.win_level == WARN
    assert loop.n_safe == loop.win_safe == 1
    hold_reference(loop, 0, n=5)
    # the last point (4 ms) is older than controller.reference_timeout_s at 10 ms + timeout
    late = 4 * MS + loop.ref_timeout_ns + 1
    sample(loop, late)
    assert "reference ran out" in loop.fault_reason(late)[1]
    hold_reference(loop, 0)
    stale = late + loop.sensor_timeout_ns + 1
    assert "sensor sample" in loop.fault_reason(stale)[1]
    assert loop.fault_reason(late) is None


def test_the_law_runs_from_a_reset_state_after_a_fault():
    loop, _ = loop_of()
    hold_reference(loop, 0)
    sample(loop, 10 * MS, y=0.49, v=0.01)
    u = loop.compute(10 * MS)
    assert loop.law_ran and loop.event == EV_RECOVERED and loop.n_computed == 1
    fresh = make_controller(AxisConfig())
    assert u == fresh.update(0.49, 0.01, P, P, 0.0, 0.5, 0.0, 0.0, 0.0)
    sample(loop, 11 * MS, y=0.49, v=0.01)
    assert loop.compute(11 * MS) == fresh.update(0.49, 0.01, P, P, 0.0, 0.5, 0.0, 0.0, 0.0)
    assert loop.event == 0
    # a fault entry is counted with its stamp; the next valid sample resets the law
    assert sample(loop, 12 * MS, p2=math.inf)[1] == NEW_FAULT
    assert loop.compute(12 * MS) == loop.safe_u and loop.event == EV_FAULT
    assert loop.win_entries == 1
    # the stamp is the newest complete sample's (the invalid one never completed)
    assert loop.win_entry_stamp[0] == 11 * MS and "chamber2/pressure" in loop.win_entry_text[0]
    sample(loop, 13 * MS, y=0.49, v=0.01)
    fresh.reset()
    assert loop.compute(13 * MS) == fresh.update(0.49, 0.01, P, P, 0.0, 0.5, 0.0, 0.0, 0.0)
    assert loop.event == EV_RECOVERED


def test_following_error_trip_latches_until_activate():
    loop, _ = loop_of(**{"controller.max_following_error_m": 0.03})
    hold_reference(loop, 0)
    sample(loop, 10 * MS, y=0.45)  # 50 mm off
    assert loop.compute(10 * MS) == loop.safe_u and loop.event == EV_TRIPPED
    assert "following error -50.0 mm" in loop.tripped and loop.trip_stamp_ns == 10 * MS
    sample(loop, 11 * MS, y=0.5)  # back on the reference: still latched
    assert loop.compute(11 * MS) == loop.safe_u and loop.fault_reason(11 * MS)[0] == ERROR
    loop.activate()
    assert not loop.tripped
    sample(loop, 12 * MS, y=0.5)
    loop.compute(12 * MS)
    assert loop.law_ran


def test_delay_compensation_acts_tau_ahead_clamped():
    loop, _ = loop_of(
        **{
            "controller.delay_compensation": True,
            "controller.delay_compensation_extra_s": 0.0005,
            "controller.delay_compensation_max_s": 0.002,
        }
    )
    hold_reference(loop, 0)
    sample(loop, 10 * MS)
    loop.compute(10 * MS + MS // 2)  # 0.5 ms old + 0.5 ms extra
    assert loop.ctrl.prediction_s == pytest.approx(1e-3)
    sample(loop, 11 * MS)
    loop.compute(20 * MS)  # 9.5 ms: clamped to the maximum
    assert loop.ctrl.prediction_s == pytest.approx(2e-3)


def test_supervision_without_new_samples():
    loop, clock = loop_of()
    level, text = loop.supervise(clock.ns)
    assert level == WARN and text.startswith("no complete sensor sample yet")
    sample(loop, 10 * MS)  # arrives at clock.ns
    assert not loop.needs_drain()
    assert loop.supervise(clock.ns) is None  # a new sample this tick
    assert loop.needs_drain()
    clock.ns += loop.sensor_timeout_ns + 1
    assert "no new sensor sample for" in loop.supervise(clock.ns)[1]
    loop.pressure(1, 11 * MS, 0.0)
    assert loop.supervise(clock.ns)[0] == ERROR
    assert loop.ticks_without_sample == 3


def test_measured_acceleration_is_replaced_over_the_topic_contract_only():
    cfg = AxisConfig().replace(**{"controller.acceleration_source": "measured"})
    eff, note = effective_config(cfg)
    assert eff.controller.acceleration_source == "differentiator" and "JointState" in note
    assert ControlLoop(cfg).cfg.controller.acceleration_source == "differentiator"
    offline = ControlLoop(cfg, topic_contract=False)
    assert offline.cfg.controller.acceleration_source == "measured" and offline.note == ""


def test_live_config_keeps_the_law_and_a_new_kind_replaces_it():
    loop, _ = loop_of()
    law = loop.ctrl
    loop.load(loop.cfg.replace(**{"controller.kd_n_s_per_m": 900.0}))
    assert loop.ctrl is law
    loop.load(loop.cfg.replace(**{"simulation.controller": "pid"}))
    assert loop.ctrl is not law and loop.kind == "pid"


def test_offline_loop_runs_the_same_law_call():
    """simulate() drives ControlLoop.law: the same voltage as the law called directly."""
    from pneumatic_cascade.core.simulation import simulate

    cfg = load_config(overrides={"simulation.duration_s": 0.05})
    res = simulate(cfg)
    ctrl = make_controller(cfg)
    a = res.array
    u = [
        ctrl.update(
            a("y_m")[k],
            a("v_m_s")[k],
            a("p1_pa")[k],
            a("p2_pa")[k],
            a("a_m_s2")[k],
            a("yd_m")[k],
            a("vd_m_s")[k],
            a("ad_m_s2")[k],
            a("jd_m_s3")[k],
        )
        for k in range(len(a("t_s")))
    ]
    assert u == a("voltage_v").tolist()


def test_out_of_range_texts():
    assert out_of_range("position", 0.5, 0.0, 1.0, "m") == ""
    assert out_of_range("position", math.nan, 0.0, 1.0, "m") == "position is nan"
    assert out_of_range("position", -math.inf, 0.0, 1.0, "m") == "position is -inf"
    assert "outside [0, 1] m" in out_of_range("position", 3.0, 0.0, 1.0, "m")
