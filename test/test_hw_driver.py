"""The valve driver's per-cycle logic (pneumatic_cascade.hardware.driver), ROS-free: the output
chain (enable, soft limits, clamp, slew), the latched faults and the connection's life, on the sim
backend and on a scripted interface that fails on demand."""

from __future__ import annotations

from collections import deque

import pytest

from pneumatic_cascade.core.config import AxisConfig
from pneumatic_cascade.hardware import driver as D
from pneumatic_cascade.hardware.interface import CONNECTION, EXCEPTION, TIMEOUT, HardwareError
from pneumatic_cascade.hardware.sim import SimHardware

NULL = 5.0
MS = 1_000_000


class Clock:
    def __init__(self):
        self.t = 10**9

    def __call__(self):
        return self.t


class Scripted:
    """A device whose sensors read ``values`` and whose writes are recorded; ``fail`` raises."""

    description = "scripted"

    def __init__(self, values=(0.5, 4e5, 4e5)):
        self.values = list(values)
        self.written = []
        self.fail = None
        self.opened = 0

    def open(self):
        if self.fail == CONNECTION:
            raise HardwareError(CONNECTION, "refused")
        self.opened += 1

    def write(self, u):
        if self.fail:
            raise HardwareError(self.fail, "no reply")
        self.written.append(u)

    def cycle(self, u):
        self.write(u)
        return tuple(self.values)

    def close(self):
        pass

    def health(self):
        return {}


def core(cfg=None, hw=None, clock=None):
    cfg = cfg or AxisConfig()
    clock = clock or Clock()
    hw = hw or Scripted()
    c = D.DriverCore(cfg, hw, clock)
    assert c.connect()
    return c, hw, clock


def run(c, clock, u, n=1):
    out = None
    for _ in range(n):
        clock.t += MS
        c.take_commands(deque([(clock.t, u, 1)]))
        out = c.cycle(clock.t)
    return out


def test_null_until_enabled_and_enable_needs_a_sample():
    c, hw, clock = core()
    assert hw.written == [NULL]  # connect writes null
    ok, why = c.enable()
    assert not ok and "no sensor sample" in why
    run(c, clock, 8.0)
    assert hw.written[-1] == NULL
    assert c.enable(active=False)[0] is False
    assert c.enable()[0]
    run(c, clock, 8.0)
    assert hw.written[-1] == 8.0


def test_soft_limits_block_only_the_direction_into_the_end():
    c, hw, clock = core()
    run(c, clock, NULL)
    c.enable()
    hw.values[0] = 0.995  # beyond soft_limit_max_m = 0.99
    run(c, clock, 7.0)  # the cycle uses the previous sample (0.5): passes
    run(c, clock, 7.0)
    assert hw.written[-1] == NULL and c.soft_limited == 1
    run(c, clock, 3.0)  # out of the margin: passes
    assert hw.written[-1] == 3.0
    hw.values[0] = 0.005
    run(c, clock, 3.0)
    run(c, clock, 3.0)
    assert hw.written[-1] == NULL
    run(c, clock, 7.0)
    assert hw.written[-1] == 7.0


def test_clamp_and_slew():
    cfg = AxisConfig().replace(
        **{"driver.clamp_min_v": 2.0, "driver.clamp_max_v": 8.0, "driver.slew_rate_v_per_s": 1e3}
    )
    c, hw, clock = core(cfg)
    run(c, clock, NULL)
    c.enable()
    run(c, clock, 10.0)  # 1 ms at 1000 V/s: at most +1 V
    assert hw.written[-1] == pytest.approx(6.0)
    run(c, clock, 10.0, n=5)
    assert hw.written[-1] == 8.0  # clamped
    c.estop()  # a forced null is never slewed
    assert hw.written[-1] == NULL


def test_estop_latches_until_reset_and_reset_leaves_it_disabled():
    c, hw, clock = core()
    run(c, clock, NULL)
    c.enable()
    run(c, clock, 7.0)
    c.estop()
    assert c.fault == D.ESTOP and c.new_fault and hw.written[-1] == NULL
    assert not c.enable()[0]
    run(c, clock, 7.0)
    assert hw.written[-1] == NULL
    assert c.reset()[0] and c.state == D.DISABLED
    run(c, clock, 7.0)
    assert hw.written[-1] == NULL
    c.enable()
    run(c, clock, 7.0)
    assert hw.written[-1] == 7.0


@pytest.mark.parametrize("index,value", [(0, 1.2), (1, 2e6), (2, float("nan"))])
def test_out_of_range_sensor_latches(index, value):
    c, hw, clock = core()
    run(c, clock, NULL)
    c.enable()
    hw.values[index] = value
    run(c, clock, 7.0)
    assert c.fault == D.OUT_OF_RANGE and "out of range" in c.fault_message
    run(c, clock, 7.0)
    assert hw.written[-1] == NULL


@pytest.mark.parametrize("which", ["position", "pressure 1"])
def test_a_frozen_sensor_while_the_valve_is_open_latches(which):
    cfg = AxisConfig().replace(**{"driver.frozen_cycles": 20, "driver.frozen_position_cycles": 40})
    c, hw, clock = core(cfg)
    run(c, clock, NULL)
    c.enable()
    run(c, clock, NULL, n=100)  # valve closed: a still axis is no fault
    assert not c.fault
    n = 0
    frozen = 0 if which == "position" else 1
    step = (1e-4, 100.0, -100.0)
    while not c.fault and n < 100:  # the other sensors change every cycle
        for i in range(3):
            if i != frozen:
                hw.values[i] += step[i]
        run(c, clock, 7.0)
        n += 1
    assert c.fault == D.FROZEN and f"{which} sensor frozen" in c.fault_message
    assert n == (40 if which == "position" else 20) // 2  # unchanged long enough: half open


def test_lost_connection_latches_reconnects_and_stays_disabled():
    cfg = AxisConfig().replace(**{"driver.max_failed_cycles": 3, "driver.reconnect_period_s": 0.01})
    c, hw, clock = core(cfg)
    run(c, clock, NULL)
    c.enable()
    run(c, clock, 7.0)
    hw.fail = CONNECTION
    assert run(c, clock, 7.0, n=2) is None and not c.fault
    run(c, clock, 7.0)
    assert c.fault == D.CONNECTION_LOST and not c.connected
    assert "3 consecutive I/O cycles failed" in c.fault_message
    run(c, clock, 7.0, n=20)
    assert not c.connected and not c.reset()[0]
    hw.fail = None
    run(c, clock, 7.0, n=20)
    assert c.connected and c.reconnects == 1 and hw.written[-1] == NULL
    assert c.reset()[0]
    run(c, clock, 7.0, n=3)
    assert hw.written[-1] == NULL  # no re-energising without a new enable
    c.enable()
    run(c, clock, 7.0)
    assert hw.written[-1] == 7.0


@pytest.mark.parametrize("kind,code", [(TIMEOUT, "io_timeout"), (EXCEPTION, "io_exception")])
def test_a_device_that_fails_its_cycles_latches_and_stays_connected(kind, code):
    c, hw, clock = core()
    run(c, clock, NULL)
    c.enable()
    hw.fail = kind
    run(c, clock, 7.0, n=3)
    assert c.fault == code and c.connected
    hw.fail = None
    run(c, clock, 7.0, n=3)
    assert hw.written[-1] == NULL and c.reset()[0]


def test_shutdown_writes_null():
    c, hw, clock = core()
    run(c, clock, NULL)
    c.enable()
    run(c, clock, 7.0)
    c.shutdown()
    assert hw.written[-1] == NULL and not c.connected


def test_sim_backend_moves_the_plant_with_the_written_voltage():
    clock = Clock()
    cfg = AxisConfig()
    hw = SimHardware(cfg, clock)
    c, _, _ = core(cfg, hw, clock)
    y0 = run(c, clock, NULL)[0]
    c.enable()
    y1 = run(c, clock, 8.0, n=200)[0]
    assert y1 > y0 + 1e-3  # U > null fills chamber 1: +y


def test_a_live_parameter_change_keeps_the_slew_limit():
    cfg = AxisConfig().replace(**{"driver.slew_rate_v_per_s": 1e3})
    c, hw, clock = core(cfg)
    run(c, clock, NULL)
    c.enable()
    run(c, clock, 6.0)
    c.load(cfg.replace(**{"driver.clamp_max_v": 9.0}))  # as the node's parameter callback
    run(c, clock, 9.0)  # 1 ms at 1000 V/s from 6 V: at most 7 V
    assert hw.written[-1] == pytest.approx(7.0)


class SlowFirst(Scripted):
    """Its first ``n`` writes time out, each after ``timeout_ns`` of the clock."""

    def __init__(self, clock, n, timeout_ns=20 * MS):
        super().__init__()
        self.clock, self.n, self.timeout_ns = clock, n, timeout_ns

    def write(self, u):
        if self.n > 0:
            self.n -= 1
            self.clock.t += self.timeout_ns
            raise HardwareError(TIMEOUT, "no reply within 0.02 s")
        super().write(u)


def test_configure_waits_out_a_slow_first_reply_the_cycle_does_not():
    """At configure the null write is repeated on a timeout for CONNECT_PATIENCE_S; a reconnect
    from the cycle (no patience) fails at once, and patience never outlasts its bound."""
    clock = Clock()
    hw = SlowFirst(clock, 3)
    c = D.DriverCore(AxisConfig(), hw, clock)
    assert c.connect(D.CONNECT_PATIENCE_S) and hw.written == [c.null]
    hw2 = SlowFirst(clock, 1)
    assert not D.DriverCore(AxisConfig(), hw2, clock).connect()
    n = int(D.CONNECT_PATIENCE_S / 0.02) + 5  # times out for longer than the patience
    c3 = D.DriverCore(AxisConfig(), SlowFirst(clock, n), clock)
    t0 = clock.t
    assert not c3.connect(D.CONNECT_PATIENCE_S) and c3.last_error_kind == TIMEOUT
    assert clock.t - t0 <= D.CONNECT_PATIENCE_S * 1e9 + 20 * MS
    frozen = Clock()  # a clock that does not move: the attempts bound it
    hw4 = SlowFirst(frozen, 10**6, timeout_ns=0)
    assert not D.DriverCore(AxisConfig(), hw4, frozen).connect(D.CONNECT_PATIENCE_S)
    assert hw4.n == 10**6 - D.CONNECT_ATTEMPTS
