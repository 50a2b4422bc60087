"""The sampling side of the loop without ROS (pneumatic_cascade.core.sampling): command intake,
gate, watchdog, the sample grid with catch-up, the causal hold and the sensor model."""

import math
from collections import deque

from pneumatic_cascade.core.commander import CommandGate
from pneumatic_cascade.core.config import AxisConfig
from pneumatic_cascade.core.plant import PneumaticAxis, hold_interval
from pneumatic_cascade.core.sampling import (
    FOLLOWS,
    MAX_CATCHUP_S,
    NOTHING,
    REFUSED,
    REJECTED,
    WATCHDOG,
    CommandIntake,
    PlantSampler,
    grid_start,
)

MS = 1_000_000


class OpenGate:
    open = True

    def __init__(self, admit=True):
        self._admit = admit

    def admit(self, seq):
        return self._admit


def intake(**over):
    return CommandIntake(AxisConfig().replace(**over), OpenGate())


def test_valid_commands_are_queued_from_their_receive_time():
    c = intake()
    assert c.command(1, 1, 6.0, at_ns=10 * MS, now_ns=11 * MS, seq=1) == FOLLOWS
    assert c.command(2, 1, 5.5, at_ns=11 * MS, now_ns=11 * MS, seq=2) == NOTHING
    assert list(c.pend) == [(10 * MS, 6.0, 1), (11 * MS, 5.5, 2)]
    assert c.have_cmd and not c.tripped and c.u_last == 5.5 and c.n_valid == 2


def test_bad_commands_put_the_valve_at_null_and_say_why():
    c = intake()
    null = c.u_null
    assert c.command(1, 1, 11.0, 5, 5, 1) == REJECTED and "outside [0, 10] V" in c.last_rejected
    assert c.command(1, 1, math.nan, 6, 6, 2) == REJECTED and c.last_rejected == "nan"
    assert c.command(1, 0, 0.0, 7, 7, 3) == REJECTED and c.last_rejected == "no position[0]"
    assert c.command(-1, -1, math.nan, 8, 8, 4) == REJECTED
    assert c.last_rejected == "malformed message"
    assert [u for _t, u, _s in c.pend] == [null] * 4 and c.n_rejected == c.win_rejected == 4
    assert not c.have_cmd


def test_a_command_older_than_the_watchdog_timeout_is_rejected():
    # a controller stopped (SIGSTOP, a stall) between its sample and its publish sends, on
    # resuming, a command for a sample long gone: the watchdog's timeout bounds a command's age
    c = intake(**{"simulator.command_timeout_s": 0.05})
    assert c.command(1, 1, 6.0, 10 * MS, 10 * MS, 1, age_ns=49 * MS) == FOLLOWS
    assert c.command(2, 1, 4.0, 11 * MS, 11 * MS, 2, age_ns=508 * MS) == REJECTED
    assert c.last_rejected == (
        "computed from a sample 508.0 ms old (> simulator.command_timeout_s = 0.05 s)"
    )
    assert list(c.pend)[-1] == (11 * MS, c.u_null, -1) and c.u_last == 6.0
    # unstamped (header.stamp 0: a command written by hand, not computed from a sample): taken
    assert c.command(0, 1, 5.5, 12 * MS, 12 * MS, 3, age_ns=10**18) == NOTHING and c.u_last == 5.5


def test_a_refused_or_closed_gate_holds_null_once():
    c = CommandIntake(AxisConfig(), OpenGate(admit=False))
    assert c.command(1, 1, 6.0, 5, 5, 1) == REFUSED
    assert c.command(2, 1, 6.0, 6, 6, 2) == REFUSED
    assert c.command(-1, -1, math.nan, 7, 7, 3) == REFUSED  # the gate sees undecodable ones too
    assert list(c.pend) == [(5, c.u_null, -1)]
    g = CommandGate("/cascade_controller")  # closed: never assessed
    c = CommandIntake(AxisConfig(), g)
    c.tick(9)
    assert list(c.pend) == [(9, c.u_null, -1)] and c.refusing


def test_watchdog_trips_after_the_timeout_and_follows_again():
    c = intake(**{"simulator.command_timeout_s": 0.05})
    c.command(1, 1, 6.0, 0, 0, 1)
    assert c.tick(50 * MS) == NOTHING
    assert c.tick(50 * MS + 1) == WATCHDOG
    assert list(c.pend) == [(50 * MS + 1, c.u_null, -1)] and c.trips == 1
    assert c.trip_after_ms > 50.0 and c.tick(60 * MS) == NOTHING
    assert c.command(2, 1, 6.0, 61 * MS, 61 * MS, 2) == FOLLOWS


def test_grid_start_follows_the_timer_schedule():
    assert grid_start(100, None, 10) == 90
    assert grid_start(100, 4, 10) == 84  # scheduled at 94: one step before is 84
    assert grid_start(100, 11, 10) == 90  # not plausible: from now


def test_steps_on_the_grid_catch_up_and_drop_only_beyond_the_maximum():
    s = PlantSampler(AxisConfig())
    pend = deque()
    assert s.advance(10 * MS, pend) == 1  # aligned: one step before the first tick
    assert s.advance(10 * MS + MS // 2, pend) == 0 and s.idle_ticks == 1
    assert s.advance(14 * MS, pend) == 4 and s.catchup_steps == 3
    n_max = int(MAX_CATCHUP_S * 1000)
    assert s.advance(14 * MS + (n_max + 50) * MS, pend) == n_max
    assert s.lost_ns == 50 * MS and s.steps == 5 + n_max
    assert s.plant_ns == 14 * MS + (n_max + 50) * MS


def test_the_plant_holds_each_command_from_its_receive_time():
    cfg = AxisConfig().replace(**{"simulator.actuation": "on_receive"})
    s = PlantSampler(cfg)
    s.advance(10 * MS, deque())
    pend = deque([(int(10.4 * MS), 7.0, 42)])
    ref = PneumaticAxis(cfg)
    ref.step(cfg.valve.null_voltage_v, 1e-3)
    hold_interval(
        ref.step, cfg.valve.null_voltage_v, -1, 10 * MS, 11 * MS, deque([(int(10.4 * MS), 7.0, 42)])
    )
    assert s.advance(11 * MS, pend) == 1
    assert (s.plant.y, s.plant.p1, s.u, s.u_stamp) == (ref.y, ref.p1, 7.0, 42)


def test_sensor_delay_quantisation_and_stamp():
    cfg = AxisConfig().replace(
        **{"simulator.sensor_delay_s": 0.002, "simulator.position_quantum_m": 1e-3}
    )
    s = PlantSampler(cfg)
    assert s.delay_steps == 2
    pend = deque([(0, 9.0, 1)])
    ys = []
    for k in range(1, 8):
        s.advance(k * MS, pend)
        ys.append(s.plant.y)
        t_ns, y, _v, _p1, _p2 = s.sample(off_ns=5)
        assert t_ns == s.plant_ns + 5
        if k > 2:
            assert y == round(ys[-3] / 1e-3) * 1e-3  # two steps old, quantised
    assert s.pub_stamps[0] == t_ns


def test_tick_clock_offset_period_and_count():
    """runtime.clock.TickClock: the node-minus-steady offset from two reads around the steady
    one, the period since the last tick, the tick count."""
    import time

    from pneumatic_cascade.runtime.clock import TickClock
    from pneumatic_cascade.runtime.stats import RingStats

    node_off = 123_456_789_000
    clock = TickClock(lambda: time.monotonic_ns() + node_off, RingStats())
    now = clock.tick()
    time.sleep(0.002)
    later = clock.tick()
    assert later - now >= 2_000_000 and clock.ticks == 2
    assert abs(clock.off - node_off) < 1_000_000
    st = clock.period.summary()  # (starts a new window)
    assert st["n"] == 2 and st["max"] >= 2.0


def test_next_sample_actuation_latches_each_command_at_the_next_sample_instant():
    """simulator.actuation = next_sample: a command received within (t_k, t_k+1] acts over the
    whole of [t_k+1, t_k+2], exactly one period after a sample it was computed in time for."""
    cfg = AxisConfig()
    assert cfg.simulator.actuation == "next_sample"
    s = PlantSampler(cfg)
    s.advance(10 * MS, deque())
    pend = deque([(int(10.4 * MS), 7.0, 42)])
    ref = PneumaticAxis(cfg)
    null = cfg.valve.null_voltage_v
    ref.step(null, 1e-3)
    ref.step(null, 1e-3)  # [10, 11] ms: the command arrived after 10 ms, so not yet
    assert s.advance(11 * MS, pend) == 1
    assert (s.plant.y, s.plant.p1, s.u, s.u_stamp) == (ref.y, ref.p1, null, -1)
    assert len(pend) == 1
    ref.step(7.0, 1e-3)  # [11, 12] ms: latched at 11 ms, held over the whole period
    assert s.advance(12 * MS, pend) == 1
    assert (s.plant.y, s.plant.p1, s.u, s.u_stamp) == (ref.y, ref.p1, 7.0, 42)
    assert not pend
    # two commands within one period: the newest is latched
    pend.extend([(int(12.2 * MS), 6.0, 43), (int(12.7 * MS), 8.0, 44)])
    s.advance(13 * MS, pend)
    s.advance(14 * MS, pend)
    assert (s.u, s.u_stamp) == (8.0, 44)
