"""A Modbus device that emulates the axis behind a register map: the test bench of the valve
driver without hardware (``pneumatic-cascade emulate``, and the ROS-free driver tests).

Device model. A read converts the inputs at its arrival, as a DAQ in command-response mode does:
the plant integrated exactly to the request's arrival and the sensor model sampled there
(:meth:`~pneumatic_cascade.core.sampling.PlantSampler.advance_to`). Between requests a scan thread
on absolute steady-clock deadlines (:data:`SCAN_RATE_HZ`, ``rate_hz``) keeps the plant current
and the watchdog acting. Each conversion publishes the sensed input registers (the map's inverse
scaling with ADC quantisation: ``raw_quantum``, one count for integer types) as one immutable
snapshot. The plant is taken with ``acquire(blocking=False)`` by whichever side converts: a read
that finds the scan thread converting is answered from the newest snapshot, and the scan thread
skips a scan while a read converts, so neither waits on the other and a slow plant step never
delays a reply. The plant and its sensor model are
:class:`~pneumatic_cascade.core.sampling.PlantSampler`, the code of the ROS plant simulator.

Every write of the ``io_valve`` register(s) is decoded to volts (DAC step) in the request hook,
stamped with its steady receive time and queued; the next conversion takes the queue and holds
each voltage from its receive time (causal zero-order hold, as the simulator holds a
``valve_command``), so a write acts when it arrives. Over TCP the server is
:class:`~pneumatic_cascade.hardware.mbtcp.TcpServer` (one thread, functions 3, 4, 6, 16 and 23);
over RTU on a serial device pymodbus' serial server on an asyncio thread. It answers every unit
id. Only the map's registers exist (from the lowest to the highest register of each table, gaps
read as 0) plus the control block; anything else is answered with exception 2 (illegal address).

Control registers (holding, from ``control_address``, default 60000), for tests and procedures
run against an emulator in another process; reading them returns the current setting:

========  ==========  =============================================================
register  name        values
========  ==========  =============================================================
+0        fault       0 none, 1 mute (no reply: requests time out), 2 exception (every
                      request answered with Modbus exception 4, server device failure),
                      3 garbage (every reply replaced by as many random bytes), 4 freeze
                      (sensor registers stop updating, the plant runs on), 5 position
                      out of range (the position register holds a raw value beyond
                      ``io_position.min_m``/``max_m``)
+1        supply      1 supply pressure on (default), 0 off: the plant's supply is the
                      atmosphere, so both chambers vent through the valve when it opens
+2        output      read only: the valve voltage applied now [mV] (the last write, or the
                      output watchdog's null)
+3, +4    output_us   read only: since when the output holds that value, CLOCK_MONOTONIC
                      [µs] modulo 2^32 (+3 the high word): the receive time of the write that
                      changed it, so a latency is measured at the device, not by its poller
========  ==========  =============================================================

A request that touches the control block is always served and answered, whatever the fault, so
a fault set over Modbus can be cleared over Modbus. Under mute and exception the valve writes are
not applied (the device is gone or failing); under garbage they are (only the reply is corrupted).
A fault acts on the next request: the hook reads it as an attribute (freeze serves the snapshot
of the moment it was set, out of range replaces the position registers of each reply). A supply
change is taken by the next conversion.

Output watchdog (``watchdog_s``, default :data:`WATCHDOG_S`): no valve write for that long puts
the valve output at null (``valve.null_voltage_v``) until the next write, as the communication
watchdog of a fieldbus coupler or DAQ does; a lost connection or a mute device then leaves the
valve at null without the driver. It acts on wall time: the null holds from exactly the last
write's receive time plus ``watchdog_s``, also when the scan that sees it runs late.
:attr:`valve_log` keeps the last applied voltages with their steady times (for latency
measurements); :attr:`watchdog_trips`, :attr:`requests` and :attr:`valve_writes` count, and
:attr:`error` holds what stopped the scan thread.

Garbage frames: each outgoing frame passes one hook (:meth:`Emulator._trace_packet`, pymodbus'
``trace_packet`` for RTU), which returns random bytes of the same length instead (for TCP with a
non-zero protocol id, so a client can never take them for a reply). Mute sends nothing.
"""

from __future__ import annotations

import asyncio
import os
import random
import select
import struct
import threading
import time
from collections import deque
from typing import Optional

from pymodbus import FramerType
from pymodbus.constants import ExcCodes
from pymodbus.server import ModbusSerialServer
from pymodbus.simulator import DataType, SimData, SimDevice

from ..core.config import AxisConfig, ConfigError
from ..core.sampling import PlantSampler
from .iomap import RegisterMap
from .mbtcp import (
    DEVICE_FAILURE,
    ILLEGAL_ADDRESS,
    ILLEGAL_FUNCTION,
    ILLEGAL_VALUE,
    MAX_READ,
    PDU_R,
    PDU_RW,
    PDU_W1,
    PDU_WN,
    TcpServer,
    exception_pdu,
    words,
)
from .modbus import quiet_pymodbus

#: Fault names, index = the value of the fault control register.
FAULTS = ("none", "mute", "exception", "garbage", "freeze", "position_out_of_range")
NONE, MUTE, EXCEPTION, GARBAGE, FREEZE, POSITION_OUT_OF_RANGE = range(len(FAULTS))
#: Scan rate of the emulated device [Hz]: between reads the plant is kept current this often
#: (a read converts at its arrival; it returns the newest scan only while one is under way).
SCAN_RATE_HZ = 1000.0
#: Output watchdog of the emulated device [s]: no valve write for this long -> the valve output
#: to null, as a fieldbus coupler's or DAQ's communication watchdog does (0: off).
WATCHDOG_S = 0.04
#: First register of the control block (holding registers).
CONTROL_ADDRESS = 60000
#: Offsets in the control block.
CONTROL_FAULT, CONTROL_SUPPLY, CONTROL_OUTPUT, CONTROL_OUTPUT_US = 0, 1, 2, 3
CONTROL_REGISTERS = 5
#: Most valve writes queued for the scan thread: far more than one catch-up of the plant needs
#: (the oldest go first when a stalled scan thread lets the queue fill).
INBOX_WRITES = 4096


def _millivolts(u: float) -> int:
    """The output register's value for ``u`` [V]."""
    return min(max(int(round(u * 1000.0)), 0), 65535)


class EmulatorError(Exception):
    """The emulator cannot start as asked (port in use, no such serial device); one line."""


class Emulator:
    """The axis of ``cfg`` behind its register map as a Modbus server (see the module doc).

    TCP on ``host:port`` (``port=0``: any free port, then :attr:`port`), or RTU on the serial
    device ``serial_port`` (``driver.baud_rate``, ``parity``, ``stop_bits``). ``rate_hz``: the
    scan rate (default :data:`SCAN_RATE_HZ`). Use as a context manager, or :meth:`start` /
    :meth:`stop`.

    Threads: the server's asyncio thread writes the request-side state (register tables,
    :attr:`u_v`, :attr:`valve_log`, the output register); the plant and the snapshot belong to
    whichever side holds :attr:`_plant` (taken without waiting); they meet in attributes swapped
    by one assignment and in a deque. :meth:`set_fault` and :meth:`set_supply` are such
    assignments, safe from any thread."""

    def __init__(
        self,
        cfg: AxisConfig,
        host: str = "127.0.0.1",
        port: int = 5020,
        rate_hz: Optional[float] = None,
        serial_port: Optional[str] = None,
        control_address: int = CONTROL_ADDRESS,
        watchdog_s: float = WATCHDOG_S,
    ):
        quiet_pymodbus()
        self.cfg = cfg
        self.map = RegisterMap(cfg)
        self.host, self.port, self.serial_port = host, port, serial_port
        self.rate_hz = float(rate_hz or SCAN_RATE_HZ)
        self.control_address = control_address
        self._check_control()
        self._regs = {"input": [0] * 65536, "holding": [0] * 65536}  # as written by requests
        s = self.sampler = PlantSampler(cfg)
        s.start(self.rate_hz)
        s.next_sample = False  # a device's output follows a write when it arrives
        p = s.plant
        s.sensors.load(cfg.simulator, self.rate_hz, p.y, p.v, p.p1, p.p2)  # delay in scans
        self._null = cfg.valve.null_voltage_v
        self.fault = NONE
        self.supply_on = True
        self.u_v = self._null  # the valve voltage applied now (last write, or watchdog null)
        self.requests = 0
        self.valve_writes = 0
        self.watchdog_ns = int(watchdog_s * 1e9)
        self.watchdog_trips = 0
        self.valve_log: deque = deque(maxlen=1000)  # (steady time [ns], U [V]) applied, newest
        self.error: Optional[BaseException] = None  # what stopped the scan thread
        # the plant and its hold queue: taken by a read (convert at the read) or by the scan
        # thread, each only when free (acquire(blocking=False)): neither side waits on it
        self._plant = threading.Lock()
        # hook -> conversion: the valve writes, (steady receive time [ns], U [V])
        self._inbox: deque = deque(maxlen=INBOX_WRITES)
        self._writing = False  # the hook is between stamping a write and queuing it
        self._t_write = time.monotonic_ns()  # hook: receive time of the last valve write
        # the converting side only (with _plant held)
        self._pend: deque = deque()  # the hold queue (t_ns, U, -1)
        self._wd_t = 0  # receive time of the last write taken from the inbox
        self._wd_armed = False  # that write put the valve off null
        self._supply_model = True  # the supply the model runs with
        # the snapshot: the sensed registers of position, pressure1, pressure2, concatenated
        self._slots = []  # (holding table, address, count, offset in the snapshot)
        k = 0
        for c in self.map.inputs:
            self._slots.append((self.map.fc23 or c.table == "holding", c.address, c.count, k))
            k += c.count
        self._buf = [0] * k
        c = self.map.position
        oor = [0] * c.count
        c.raw_into(c.out_of_range_raw(), oor)
        self._oor = tuple(oor)
        self._rng = random.Random(0x5EED)
        self._answer = False  # the reply being sent answers a control request
        self._loop = self._thread = self._server = self._scanner = None
        self._tcp: Optional[TcpServer] = None
        # the registers that exist, per table (holding: True): the map's span and the control block
        spans = {True: [], False: []}
        for c in self.map.inputs + (self.map.valve,):
            spans[self.map.fc23 or c.table == "holding"].append((c.address, c.address + c.count))
        self._blocks = {
            h: ([(min(a for a, _ in v), max(b for _, b in v))] if v else [])
            for h, v in spans.items()
        }
        self._blocks[True].append((control_address, control_address + CONTROL_REGISTERS))
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._start_error: Optional[BaseException] = None
        v = self.map.valve
        hr = self._regs["holding"]
        v.encode(self.u_v, hr, v.address)
        hr[control_address + CONTROL_SUPPLY] = 1
        self._output(self.u_v, time.monotonic_ns(), first=True)
        self._publish()
        self._frozen = self._snap  # the snapshot a freeze serves

    # ------------------------------------------------------------------ public
    @property
    def plant(self):
        return self.sampler.plant

    @property
    def address(self) -> str:
        """``host:port`` or the serial device."""
        return self.serial_port if self.serial_port else f"{self.host}:{self.port}"

    def start(self) -> "Emulator":
        """Start the server and the scan thread; returns once the server listens."""
        if self._thread is not None or self._tcp is not None:
            return self
        if self.serial_port and not os.path.exists(self.serial_port):
            raise EmulatorError(f"emulate: serial device '{self.serial_port}' does not exist")
        t0 = time.monotonic_ns()  # the scan grid's origin, before any request can arrive
        if not self.serial_port:
            self._start_tcp()
            self._start_scan(t0)
            return self
        self._ready.clear()
        self._thread = threading.Thread(target=self._serve, name="emulator-server", daemon=True)
        self._thread.start()
        self._ready.wait(10.0)
        if self._start_error is not None or not self._ready.is_set():
            err = self._start_error
            self._thread.join(2.0)
            self._thread = None
            raise EmulatorError(str(err) if err else "emulate: the server did not start")
        self._start_scan(t0)
        return self

    def _start_tcp(self) -> None:
        tcp = TcpServer(
            self.host,
            self.port,
            self._request,
            lambda frame: self._trace_packet(True, frame),
            name="emulator-server",
        )
        try:
            tcp.start()
        except OSError as exc:
            raise EmulatorError(
                f"emulate: cannot listen on {self.host}:{self.port}: {exc.strerror or exc}"
            ) from None
        self._tcp, self.port = tcp, tcp.port

    def _start_scan(self, t0: int) -> None:
        self.sampler.plant_ns = t0
        self._stop.clear()
        self._scanner = threading.Thread(target=self._run, name="emulator-scan", daemon=True)
        self._scanner.start()

    def stop(self) -> None:
        """Stop the scan thread and the server, close every connection (idempotent)."""
        if self._scanner is not None:
            self._stop.set()
            self._scanner.join(2.0)
            self._scanner = None
        if self._tcp is not None:
            self._tcp.stop()
            self._tcp = None
        loop, thread = self._loop, self._thread
        if loop is not None and thread is not None and thread.is_alive():
            try:
                asyncio.run_coroutine_threadsafe(self._shutdown(), loop).result(5.0)
            except Exception:  # noqa: BLE001 - stopping: the loop ends below either way
                pass
            loop.call_soon_threadsafe(loop.stop)
            thread.join(5.0)
        self._thread = self._loop = self._server = None

    def __enter__(self) -> "Emulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def set_fault(self, name: str) -> None:
        """Inject a fault by name (:data:`FAULTS`); ``"none"`` clears it. Acts on the next
        request."""
        if name not in FAULTS:
            raise ValueError(f"unknown emulator fault {name!r}: one of {', '.join(FAULTS)}")
        self._set_fault(FAULTS.index(name))

    def set_supply(self, on: bool) -> None:
        """Supply pressure on, or off (the supply port at atmosphere), from the next scan."""
        self._set_supply(bool(on))

    # ---------------------------------------------------------------- scan thread
    def _run(self) -> None:
        """:meth:`_convert` on absolute steady-clock deadlines, one scan period apart, when no
        read converted within the period and no read is converting now; a missed deadline is
        skipped."""
        period = self.sampler.dt_ns
        mono, sleep, stopped = time.monotonic_ns, time.sleep, self._stop.is_set
        lock, sampler = self._plant, self.sampler
        nxt = sampler.plant_ns + period
        try:
            while not stopped():
                d = nxt - mono()
                if d > 0:
                    sleep(d * 1e-9)
                now = mono()
                if now - sampler.plant_ns >= period and lock.acquire(blocking=False):
                    try:
                        self._convert(now)
                    finally:
                        lock.release()
                nxt += period
                late = mono() - nxt
                if late >= 0:
                    nxt += (late // period + 1) * period
        except BaseException as exc:  # noqa: BLE001 - reported through error (emulate exits)
            self.error = exc

    def _convert(self, now_ns: int) -> None:
        """With the plant held (:attr:`_plant`, never waited for): the queued writes and the
        watchdog into the hold queue, the supply switch, the plant to ``now_ns``, the sensors
        sampled there into the snapshot."""
        while self._writing:  # a write stamped before now_ns is about to be queued
            time.sleep(0)
        inbox, pend, wd = self._inbox, self._pend, self.watchdog_ns
        while inbox:
            t, u = inbox.popleft()
            if self._wd_armed and wd and t - self._wd_t > wd:
                self._trip()  # the gap lies between two writes
            pend.append((t, u, -1))
            self._wd_t = t
            self._wd_armed = u != self._null
        if self._wd_armed and wd and now_ns - self._wd_t > wd:
            self._trip()
        on = self.supply_on
        if on != self._supply_model:
            self._supply_model = on
            g, p = self.cfg.gas, self.sampler.plant
            p._p_s = p.valve.p_s = g.supply_pressure_pa if on else g.atmosphere_pressure_pa
        s = self.sampler
        t = s.plant_ns
        s.advance_to(now_ns, pend)
        if s.plant_ns != t:
            self._publish()

    def _trip(self) -> None:
        """The output watchdog: the valve at null from the last write's time + watchdog_s."""
        t_last = self._wd_t
        t = t_last + self.watchdog_ns
        self._pend.append((t, self._null, -1))
        self._wd_armed = False
        self.watchdog_trips += 1
        tcp, loop = self._tcp, self._loop
        if tcp is not None:
            tcp.call_soon(lambda: self._tripped(t_last, t))
        elif loop is not None:
            try:
                loop.call_soon_threadsafe(self._tripped, t_last, t)
            except RuntimeError:  # the server is stopping
                pass

    def _publish(self) -> None:
        """The newest sensor sample as input registers, published by one assignment."""
        t, y, _v, p1, p2 = self.sampler.sample(0)
        m, b, slots = self.map, self._buf, self._slots
        m.position.sense(y, b, 0)
        m.pressure1.sense(p1, b, slots[1][3])
        m.pressure2.sense(p2, b, slots[2][3])
        self._snap = (t, tuple(b))

    # ---------------------------------------------------------------- request side
    def _tripped(self, t_last: int, t_ns: int) -> None:
        """Server thread: the watchdog's null at ``t_ns`` in the output state, unless a write
        came after the trip (the null then goes before it in :attr:`valve_log`)."""
        log, u = self.valve_log, self._null
        if self._t_write == t_last:
            log.append((t_ns, u))
            self._output(u, t_ns)
            self.u_v = u
            return
        newer = []
        while log and log[-1][0] > t_ns:
            newer.append(log.pop())
        log.append((t_ns, u))
        log.extend(reversed(newer))

    def _set_fault(self, code: int) -> None:
        if code == FREEZE and self.fault != FREEZE:
            self._frozen = self._snap
        self.fault = code
        self._regs["holding"][self.control_address + CONTROL_FAULT] = code

    def _set_supply(self, on: bool) -> None:
        self.supply_on = on
        self._regs["holding"][self.control_address + CONTROL_SUPPLY] = 1 if on else 0

    def _check_control(self) -> None:
        lo, hi = self.control_address, self.control_address + CONTROL_REGISTERS
        if not 0 <= lo <= 65536 - CONTROL_REGISTERS:
            raise ConfigError(
                f"emulator control_address = {lo!r}: must lie in [0, {65536 - CONTROL_REGISTERS}]"
            )
        for c in self.map.inputs + (self.map.valve,):
            table = "holding" if self.map.fc23 else c.table
            if table == "holding" and c.address < hi and lo < c.address + c.count:
                raise ConfigError(
                    f"config key '{c.name}.address' = {c.address!r}: collides with the "
                    f"emulator's control registers {lo}..{hi - 1}"
                )

    def _device(self):
        """pymodbus' device for RTU: the registers of :attr:`_blocks` (one entry per table at
        least: pymodbus needs one)."""

        def block(spans):
            out = [
                SimData(lo, count=hi - lo, values=0, datatype=DataType.REGISTERS)
                for lo, hi in spans
            ]
            return out or [SimData(0, count=1, values=0, datatype=DataType.REGISTERS)]

        bits = [SimData(0, values=False, datatype=DataType.BITS)]
        return SimDevice(
            0,  # every unit id
            simdata=(
                bits,
                [SimData(0, values=False, datatype=DataType.BITS)],
                block(self._blocks[True]),
                block(self._blocks[False]),
            ),
            action=self._action,
        )

    async def _action(self, fc, start, address, count, registers, values):
        """pymodbus' register hook (RTU; server thread): :meth:`_read` or :meth:`_write`."""
        if fc in (1, 2, 5, 15):
            return ExcCodes.ILLEGAL_ADDRESS
        holding = fc != 4
        control = self._is_control(holding, address, count)
        if control:
            self._answer = True  # its reply goes out whatever the fault (_trace_packet)
        if values is not None:
            code = self._write(address, count, values, control)
        else:
            got = self._read(holding, address, count, control)
            if isinstance(got, int):
                code = got
            else:
                o = address - start
                registers[o : o + count] = got
                code = None
        return None if code is None else ExcCodes(code)

    def _is_control(self, holding: bool, address: int, count: int) -> bool:
        ca = self.control_address
        return holding and address < ca + CONTROL_REGISTERS and ca < address + count

    def _exists(self, holding: bool, address: int, count: int) -> bool:
        """The registers ``address`` .. + ``count`` lie in one block of the device (TCP)."""
        end = address + count
        return any(lo <= address and end <= hi for lo, hi in self._blocks[holding])

    def _request(self, pdu: bytes) -> Optional[bytes]:
        """One Modbus TCP request (server thread): the reply PDU, or None (mute). A request that
        touches the control block is always answered (:attr:`_answer`, for :meth:`_outgoing`)."""
        self.requests += 1
        self._answer = False
        fc = pdu[0]
        try:
            reply = self._dispatch(fc, pdu)
        except struct.error:  # a request shorter than its function's fields
            reply = exception_pdu(fc, ILLEGAL_VALUE)
        if self.fault == MUTE and not self._answer:
            return None
        return reply

    def _dispatch(self, fc: int, pdu: bytes) -> bytes:
        if fc in (3, 4):
            _, address, count = PDU_R.unpack_from(pdu)
            return self._read_reply(fc, fc == 3, address, count)
        if fc == 6:
            _, address, value = PDU_W1.unpack_from(pdu)
            return self._write_reply(fc, address, 1, (value,)) or pdu[:5]
        if fc == 16:
            _, address, count, nbytes = PDU_WN.unpack_from(pdu)
            if not 1 <= count <= 123 or nbytes != 2 * count or len(pdu) != 6 + nbytes:
                return exception_pdu(fc, ILLEGAL_VALUE)
            values = words(nbytes).unpack_from(pdu, 6)
            return self._write_reply(fc, address, count, values) or pdu[:5]
        if fc == 23:  # the write first, then the read (Modbus application protocol 6.17)
            _, ra, rn, wa, wn, nbytes = PDU_RW.unpack_from(pdu)
            if not 1 <= wn <= 121 or nbytes != 2 * wn or len(pdu) != 10 + nbytes:
                return exception_pdu(fc, ILLEGAL_VALUE)
            values = words(nbytes).unpack_from(pdu, 10)
            return self._write_reply(fc, wa, wn, values) or self._read_reply(fc, True, ra, rn)
        if fc in (1, 2, 5, 15):  # coils and discrete inputs: none on this device
            return exception_pdu(fc, ILLEGAL_ADDRESS)
        return exception_pdu(fc, ILLEGAL_FUNCTION)

    def _read_reply(self, fc: int, holding: bool, address: int, count: int) -> bytes:
        if not 1 <= count <= MAX_READ:
            return exception_pdu(fc, ILLEGAL_VALUE)
        if not self._exists(holding, address, count):
            return exception_pdu(fc, ILLEGAL_ADDRESS)
        control = self._is_control(holding, address, count)
        self._answer |= control
        got = self._read(holding, address, count, control)
        if isinstance(got, int):
            return exception_pdu(fc, got)
        return bytes((fc, 2 * count)) + words(2 * count).pack(*got)

    def _write_reply(self, fc: int, address: int, count: int, values) -> Optional[bytes]:
        """None if written, else the exception reply."""
        if not self._exists(True, address, count):
            return exception_pdu(fc, ILLEGAL_ADDRESS)
        control = self._is_control(True, address, count)
        self._answer |= control
        code = self._write(address, count, values, control)
        return None if code is None else exception_pdu(fc, code)

    def _read(self, holding: bool, address: int, count: int, control: bool):
        """The registers read (a list), or an exception code: from the tables, the sensed ones
        converted at the read (or the newest scan while the scan thread converts)."""
        f = self.fault
        if f == EXCEPTION and not control:
            return DEVICE_FAILURE
        if not control and self._plant.acquire(blocking=False):  # else: the newest scan
            try:
                self._convert(time.monotonic_ns())  # converted at the read
            finally:
                self._plant.release()
        end = address + count
        registers = self._regs["holding" if holding else "input"][address:end]
        snap = (self._frozen if f == FREEZE else self._snap)[1]
        if f == POSITION_OUT_OF_RANGE:
            snap = self._oor + snap[len(self._oor) :]
        for hold, a, n, k in self._slots:
            if hold == holding and a < end and address < a + n:
                lo, hi = max(a, address), min(a + n, end)
                registers[lo - address : hi - address] = snap[k + lo - a : k + hi - a]
        return registers

    def _write(self, address: int, count: int, values, control: bool):
        """A write request: the control block, then the tables and the valve."""
        ca = self.control_address
        hr = self._regs["holding"]
        if control:
            for k, val in enumerate(values):
                r = address + k - ca
                if r == CONTROL_FAULT:
                    self._set_fault(val if 0 <= val < len(FAULTS) else NONE)
                elif r == CONTROL_SUPPLY:
                    self._set_supply(val != 0)
            if address >= ca and address + count <= ca + CONTROL_REGISTERS:
                return None
        f = self.fault
        if f == EXCEPTION or f == MUTE:
            return None if control else DEVICE_FAILURE
        hr[address : address + count] = values
        v = self.map.valve
        if address < v.address + v.count and v.address < address + count:
            u = v.to_si(v.quantise(v.raw_from(hr, v.address)))  # DAC step
            self._writing = True
            try:
                t = time.monotonic_ns()
                self._inbox.append((t, u))
            finally:
                self._writing = False
            self._t_write = t
            self.valve_log.append((t, u))
            self._output(u, t)
            self.u_v = u
            self.valve_writes += 1
        return None

    def _output(self, u_v: float, t_ns: int, first: bool = False) -> None:
        """The output registers: ``u_v`` applied at steady time ``t_ns`` (the time kept while
        the value stays: the driver writes every cycle)."""
        hr, ca = self._regs["holding"], self.control_address
        mv = _millivolts(u_v)
        if hr[ca + CONTROL_OUTPUT] == mv and not first:
            return
        us = (t_ns // 1000) & 0xFFFFFFFF
        hr[ca + CONTROL_OUTPUT] = mv
        hr[ca + CONTROL_OUTPUT_US] = us >> 16
        hr[ca + CONTROL_OUTPUT_US + 1] = us & 0xFFFF

    def _trace_packet(self, sending: bool, data: bytes) -> bytes:
        """pymodbus' packet hook: the mute and garbage faults act on the outgoing bytes."""
        if not sending:
            self.requests += 1
            return data
        if self._answer:
            self._answer = False
            return data
        f = self.fault
        if f == MUTE:
            return b""
        if f == GARBAGE:
            junk = bytearray(self._rng.randbytes(max(len(data), 8)))
            if not self.serial_port:
                junk[2] |= 0x80  # MBAP protocol id != 0: never a reply
            return bytes(junk)
        return data

    def _serve(self) -> None:
        loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        self._loop = loop
        try:
            loop.run_until_complete(self._listen())
        except BaseException as exc:  # noqa: BLE001 - reported by start() as one line
            self._start_error = exc
            self._loop = None
            loop.close()
            self._ready.set()
            return
        self._ready.set()
        try:
            loop.run_forever()
        finally:
            for task in asyncio.all_tasks(loop):
                task.cancel()
            loop.run_until_complete(asyncio.sleep(0))
            loop.close()

    async def _listen(self) -> None:
        """RTU on :attr:`serial_port` (pymodbus' serial server; TCP is :meth:`_start_tcp`)."""
        d = self.cfg.driver
        self._server = ModbusSerialServer(
            self._device(),
            framer=FramerType.RTU,
            port=self.serial_port,
            baudrate=d.baud_rate,
            parity=d.parity,
            stopbits=d.stop_bits,
            trace_packet=self._trace_packet,
        )
        try:
            await self._server.serve_forever(background=True)
        except RuntimeError:
            raise EmulatorError(self._why_not_listening()) from None

    def _why_not_listening(self) -> str:
        """One line: why the serial server could not start (pymodbus only logs the reason)."""
        try:
            import serial

            serial.Serial(self.serial_port).close()
        except Exception as exc:  # noqa: BLE001 - the reason is the message
            return f"emulate: cannot open serial device '{self.serial_port}': {exc}"
        return f"emulate: cannot open serial device '{self.serial_port}'"

    async def _shutdown(self) -> None:
        if self._server is not None:
            await self._server.shutdown()


class PtyLink:
    """Two pseudo-terminals joined back to back, a null-modem cable for RTU without hardware:
    the emulator opens :attr:`device_a`, the driver :attr:`device_b`. A thread copies the bytes
    (baud rate and parity are not emulated: bytes arrive at once)."""

    def __init__(self):
        import tty

        self._masters, self._slaves, names = [], [], []
        for _ in range(2):
            m, s = os.openpty()
            tty.setraw(s)  # no echo before a client sets its own mode
            self._masters.append(m)
            self._slaves.append(s)
            names.append(os.ttyname(s))
        self.device_a, self.device_b = names
        self._wake_r, self._wake_w = os.pipe()
        self._thread = threading.Thread(target=self._run, name="pty-link", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        a, b = self._masters
        peer = {a: b, b: a}
        while True:
            ready, _, _ = select.select([a, b, self._wake_r], [], [])
            if self._wake_r in ready:
                return
            for fd in ready:
                try:
                    data = os.read(fd, 4096)
                    if data:
                        os.write(peer[fd], data)
                except OSError:
                    pass

    def close(self) -> None:
        """Stop the copying thread and close both terminals (idempotent)."""
        if self._wake_w is None:
            return
        os.write(self._wake_w, b"x")
        self._thread.join(2.0)
        for fd in self._masters + self._slaves + [self._wake_r, self._wake_w]:
            try:
                os.close(fd)
            except OSError:
                pass
        self._wake_w = None

    def __enter__(self) -> "PtyLink":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
