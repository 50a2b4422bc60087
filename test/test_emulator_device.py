"""The emulator as a device: a read converted at its arrival, or answered from the newest scan
while the scan thread holds the plant (never a wait), a valve write held from its receive time,
the output watchdog's null at exactly the last write + watchdog_s (also after a late scan), faults
and the supply switch without the scan thread. ROS-free, TCP on a free port."""

import threading
import time

import pytest
from pymodbus.client import ModbusTcpClient

from pneumatic_cascade.core import sampling
from pneumatic_cascade.core.config import config_dir, default_paths, load_config
from pneumatic_cascade.hardware.emulator import (
    CONTROL_ADDRESS,
    CONTROL_OUTPUT,
    CONTROL_OUTPUT_US,
    CONTROL_REGISTERS,
    Emulator,
)

#: A reply must come well within this while the scan thread stalls for STALL_S.
REPLY_BOUND_S = 0.05
STALL_S = 0.2


def axis(**over):
    return load_config([*default_paths(), config_dir() / "io_generic16.yaml"], over)


@pytest.fixture
def emu():
    with Emulator(axis(), port=0) as e:
        yield e


@pytest.fixture
def client(emu):
    c = ModbusTcpClient("127.0.0.1", port=emu.port, timeout=1.0, retries=0)
    assert c.connect()
    yield c
    c.close()


def stall_next_scan(emu, seconds=STALL_S):
    """The scan thread's next plant advance sleeps ``seconds`` first, holding the plant;
    returns (started, ended) events."""
    started, ended = threading.Event(), threading.Event()
    advance = emu.sampler.advance_to

    def slow(*args):
        if threading.current_thread().name == "emulator-scan" and not started.is_set():
            emu.sampler.advance_to = advance  # once
            started.set()
            time.sleep(seconds)
            ended.set()
        return advance(*args)

    emu.sampler.advance_to = slow
    assert started.wait(1.0)
    return started, ended


def read_inputs(emu, client):
    b = emu.map.reads[0]
    r = client.read_input_registers(b.address, count=b.count)
    assert not r.isError(), r
    return r.registers


def write_valve(emu, client, u_v):
    """One valve write (FC6); (steady time before it, after its reply)."""
    v = emu.map.valve
    t0 = time.monotonic_ns()
    r = client.write_register(v.address, emu.map.encode_valve(u_v)[0])
    t1 = time.monotonic_ns()
    assert not r.isError(), r
    return t0, t1


def output_mv(client):
    r = client.read_holding_registers(CONTROL_ADDRESS + CONTROL_OUTPUT, count=1)
    assert not r.isError(), r
    return r.registers[0]


@pytest.fixture
def held(monkeypatch):
    """The plant's hold recorded: (steady time [ns], U [V]) of every voltage the plant integrates
    from, inside :func:`hold_interval` (where a queued voltage takes over)."""
    out = []
    hold_interval = sampling.hold_interval

    def recording(step, u, stamp, a_ns, b_ns, pend):
        t = [a_ns]

        def rec(uu, dt):
            out.append((t[0], uu))
            t[0] += round(dt * 1e9)
            step(uu, dt)

        return hold_interval(rec, u, stamp, a_ns, b_ns, pend)

    monkeypatch.setattr(sampling, "hold_interval", recording)
    return out


def first_hold(held, u, after_ns, timeout=2.0):
    """Steady time the plant first integrates ``u`` from, at or after ``after_ns``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for t, uu in list(held):
            if uu == u and t >= after_ns:
                return t
        time.sleep(0.002)
    raise AssertionError(f"the plant never held {u} V")


def test_requests_are_answered_while_the_scan_thread_stalls(emu, client):
    read_inputs(emu, client)
    _started, ended = stall_next_scan(emu)
    t0 = time.monotonic()
    read_inputs(emu, client)
    t_read = time.monotonic() - t0
    t0 = time.monotonic()
    write_valve(emu, client, 7.0)
    t_write = time.monotonic() - t0
    assert not ended.is_set(), "the stall ended before the requests: nothing shown"
    assert t_read < REPLY_BOUND_S and t_write < REPLY_BOUND_S, (t_read, t_write)
    # the voltage applied now reads back at once, before any scan took the write
    assert emu.u_v == pytest.approx(7.0, abs=1e-3)
    assert output_mv(client) == 7000
    assert ended.wait(1.0)
    assert emu.error is None


def test_a_write_acts_from_its_receive_time(emu, client, held):
    u = emu.map.valve
    want = u.to_si(u.quantise(u.to_raw(7.0)))  # one DAC step
    t0, t1 = write_valve(emu, client, 7.0)
    t_rx, u_rx = emu.valve_log[-1]
    assert t0 <= t_rx <= t1 and u_rx == want
    assert output_mv(client) == 7000
    # the plant integrates the new voltage from the hook's receive time, not from a scan instant
    assert first_hold(held, want, t0) == pytest.approx(t_rx, abs=1000)
    deadline = time.monotonic() + 1.0
    while emu.sampler.u != want and time.monotonic() < deadline:
        time.sleep(0.001)
    assert emu.sampler.u == want


@pytest.mark.parametrize("late", [False, True])
def test_the_watchdog_null_lands_at_the_last_write_plus_watchdog_s(held, late):
    with Emulator(axis(), port=0, watchdog_s=0.03) as emu:
        c = ModbusTcpClient("127.0.0.1", port=emu.port, timeout=1.0, retries=0)
        assert c.connect()
        null = emu.cfg.valve.null_voltage_v
        t0, _t1 = write_valve(emu, c, 7.0)
        t_w = emu.valve_log[-1][0]
        if late:  # the scan that sees the timeout runs long after it
            _started, ended = stall_next_scan(emu, 0.08)
            assert ended.wait(1.0)
        deadline = time.monotonic() + 2.0
        while emu.u_v != null and time.monotonic() < deadline:
            time.sleep(0.002)
        t_null, u = emu.valve_log[-1]
        assert u == null and emu.watchdog_trips == 1
        assert t_null - t_w == emu.watchdog_ns  # on wall time, whatever the scan's lateness
        assert output_mv(c) == round(1000 * null)
        assert first_hold(held, null, t_w) == pytest.approx(t_null, abs=1000)
        c.close()


def test_faults_and_the_supply_act_without_the_scan_thread(emu, client):
    from pymodbus.pdu import ExceptionResponse

    atm = emu.cfg.gas.atmosphere_pressure_pa
    _started, ended = stall_next_scan(emu, 0.4)
    t0 = time.monotonic()
    emu.set_fault("exception")
    b = emu.map.reads[0]
    r = client.read_input_registers(b.address, count=b.count)
    assert isinstance(r, ExceptionResponse) and r.exception_code == 4
    emu.set_fault("position_out_of_range")
    y = emu.map.decode([read_inputs(emu, client)])[0]
    assert not emu.cfg.io_position.min_m <= y <= emu.cfg.io_position.max_m
    assert not client.write_register(CONTROL_ADDRESS, 4).isError()  # freeze over Modbus
    assert client.read_holding_registers(CONTROL_ADDRESS, count=2).registers == [4, 1]
    emu.set_supply(False)
    assert client.read_holding_registers(CONTROL_ADDRESS, count=2).registers == [4, 0]
    assert time.monotonic() - t0 < 4 * REPLY_BOUND_S and not ended.is_set()
    assert ended.wait(1.0)
    frozen = read_inputs(emu, client)
    deadline = time.monotonic() + 1.0
    while emu.plant.valve.p_s != atm and time.monotonic() < deadline:
        time.sleep(0.002)
    assert emu.plant.valve.p_s == atm  # the scan thread took the supply switch
    time.sleep(0.05)
    assert read_inputs(emu, client) == frozen  # the plant runs on, the registers do not
    assert not client.write_register(CONTROL_ADDRESS, 0).isError()
    emu.set_supply(True)
    deadline = time.monotonic() + 1.0
    while emu.plant.valve.p_s == atm and time.monotonic() < deadline:
        time.sleep(0.002)
    assert emu.plant.valve.p_s == emu.cfg.gas.supply_pressure_pa and emu.supply_on


def test_a_read_converts_at_its_arrival_or_returns_the_newest_scan():
    """A read converts at its arrival (sensor model included); while the scan thread holds the
    plant it returns the newest scan instead of waiting."""
    noisy = {"simulator.position_noise_m": 2e-4, "simulator.pressure_noise_pa": 2000.0}
    with Emulator(axis(**noisy), port=0) as emu:
        c = ModbusTcpClient("127.0.0.1", port=emu.port, timeout=1.0, retries=0)
        assert c.connect()
        t0 = time.monotonic_ns()
        first = read_inputs(emu, c)
        t1 = time.monotonic_ns()
        assert t0 <= emu._snap[0] <= t1  # converted inside the request's round trip
        _started, ended = stall_next_scan(emu)
        t_scan, regs = emu._snap
        a, b = read_inputs(emu, c), read_inputs(emu, c)
        assert not ended.is_set()
        assert a == b == list(regs)  # the newest scan, not a wait for the plant
        assert ended.wait(1.0)
        t0 = time.monotonic_ns()
        after = read_inputs(emu, c)
        t1 = time.monotonic_ns()
        assert t0 <= emu._snap[0] <= t1 and after != a and after != first  # new noise
        c.close()


def test_the_output_registers_say_when_the_write_was_applied(emu, client):
    """output_us: the receive time at the device of the write that changed the output
    (CLOCK_MONOTONIC µs mod 2^32), between the client's send and its reply; kept while the same
    value is written again."""
    t0, t1 = write_valve(emu, client, 6.5)
    assert output_mv(client) == 6500
    r = client.read_holding_registers(CONTROL_ADDRESS + CONTROL_OUTPUT_US, count=2)
    assert not r.isError(), r
    us = (r.registers[0] << 16) | r.registers[1]
    assert (t0 // 1000) & 0xFFFFFFFF <= us <= (t1 // 1000) & 0xFFFFFFFF  # no wrap in 71 min
    assert us == (emu.valve_log[-1][0] // 1000) & 0xFFFFFFFF
    write_valve(emu, client, 6.5)  # the same value again (a driver writes every cycle)
    r = client.read_holding_registers(CONTROL_ADDRESS + CONTROL_OUTPUT_US, count=2)
    assert (r.registers[0] << 16) | r.registers[1] == us


def test_the_tcp_server_speaks_modbus_to_an_independent_client(emu, client):
    """Functions 3, 4, 6, 16, 23 and the exception replies, as pymodbus' client reads them."""
    from pymodbus.pdu import ExceptionResponse

    v, b = emu.map.valve, emu.map.reads[0]
    raw = emu.map.encode_valve(6.0)[0]
    assert not client.write_registers(v.address, [raw]).isError()  # function 16
    assert emu.u_v == pytest.approx(6.0, abs=1e-3)
    r = client.readwrite_registers(  # function 23: the write, then the read (holding table)
        read_address=CONTROL_ADDRESS + CONTROL_OUTPUT,
        read_count=1,
        write_address=v.address,
        values=[emu.map.encode_valve(4.0)[0]],
    )
    assert not r.isError() and r.registers == [round(1000 * emu.u_v)]
    assert emu.u_v == pytest.approx(4.0, abs=1e-3)
    assert len(read_inputs(emu, client)) == b.count  # function 4
    for resp, code in (
        (client.read_input_registers(b.address + b.count, count=1), 2),  # beyond the map
        (client.read_holding_registers(CONTROL_ADDRESS, count=CONTROL_REGISTERS + 1), 2),
        (client.write_register(CONTROL_ADDRESS + 50, 1), 2),
        (client.read_coils(0, count=1), 2),  # no coils
    ):
        assert isinstance(resp, ExceptionResponse) and resp.exception_code == code, resp
    assert emu.requests == 7


def test_a_request_in_two_segments_and_a_foreign_frame(emu):
    """A request split across TCP segments is answered once it is whole; a count beyond 125 and
    an unknown function get their exception replies; a frame whose protocol
    id is not Modbus closes the connection (never a reply a client could take)."""
    import socket
    import struct

    b = emu.map.reads[0]
    frame = struct.pack(">HHHBBHH", 7, 0, 6, 1, 4, b.address, b.count)
    with socket.create_connection(("127.0.0.1", emu.port), timeout=1.0) as s:
        s.sendall(frame[:5])
        time.sleep(0.02)
        s.sendall(frame[5:])
        head = s.recv(9)
        assert struct.unpack(">HHHBBB", head) == (7, 0, 3 + 2 * b.count, 1, 4, 2 * b.count)
        s.recv(64)
        s.sendall(struct.pack(">HHHBBHH", 9, 0, 6, 1, 4, b.address, 126))  # > 125 registers
        assert s.recv(64) == struct.pack(">HHHBBB", 9, 0, 3, 1, 0x84, 3)
        s.sendall(struct.pack(">HHHBB", 10, 0, 2, 1, 0x2B))  # a function the device lacks
        assert s.recv(64) == struct.pack(">HHHBBB", 10, 0, 3, 1, 0xAB, 1)
    with socket.create_connection(("127.0.0.1", emu.port), timeout=1.0) as s:
        s.sendall(struct.pack(">HHHBBHH", 8, 5, 6, 1, 4, b.address, b.count))
        assert s.recv(64) == b""  # closed, no reply
