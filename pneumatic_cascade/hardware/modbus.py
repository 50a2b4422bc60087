"""The Modbus backend of the hardware interface: a Modbus TCP or RTU I/O device read and written
through the register map (:mod:`pneumatic_cascade.hardware.iomap`). pymodbus' sync clients open
and close the connection; over TCP each cycle's requests are framed here on the client's socket
(MBAP header, one ``sendall``, the reply read to its length), a fraction of the CPU per
transaction of pymodbus' client, which the I/O cycle shares the interpreter with the executor
for; RTU goes through pymodbus' serial client.

One cycle is one write of the valve register(s) (function 6, or 16 for a 32-bit value) and the
read block(s) of the map (function 4/3), or a single function-23 transaction
(``driver.read_write_multiple``).
pymodbus' own retries are off and its logger is quieted (when
nobody configured it), so a failed transaction is reported at once and never logged per cycle;
``driver.retries`` retries a transaction that timed out or did not decode within the cycle.
Failures map to :class:`~pneumatic_cascade.hardware.interface.HardwareError` kinds:

* CONNECTION: refused, reset or closed connection, serial I/O error; afterwards the backend
  reconnects by itself at most every ``driver.reconnect_period_s`` (a cycle in between fails
  at once with CONNECTION);
* TIMEOUT: no byte of a reply within ``driver.timeout_s``;
* GARBAGE: bytes arrived but no valid reply (bad frame, CRC, wrong unit, wrong function, short
  register count); the input is drained before the next transaction;
* EXCEPTION: a Modbus exception response (the message names the code);
* CONFIG (``open`` only): unresolvable host, no such serial port, nothing to connect to.

The sync RTU client of pymodbus 3.16 waits for a reply by polling the serial input every
``max(4 characters, 1 ms)`` and returns only after one poll saw no new byte, at least 2 ms per
transaction on a fast line; :class:`_SerialClient` overrides the transport's ``recv`` (the
abstract method of pymodbus' sync client) with a blocking read of what has arrived, which
pymodbus' receive loop then frames as before. The client also registers its own response PDUs
for functions 3, 4, 6, 16, 23 (``client.register``, pymodbus' hook for custom responses): the
stock ones decode register by register and are formatted to text for a debug log line on every
reply, whatever the log level.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from typing import Callable, Dict, List, Optional, Tuple

from pymodbus import FramerType
from pymodbus.client import ModbusSerialClient, ModbusTcpClient
from pymodbus.exceptions import ConnectionException, ModbusException, ModbusIOException
from pymodbus.pdu import ModbusPDU

from ..runtime.stats import RingStats
from .interface import (
    CONFIG,
    CONNECTION,
    EXCEPTION,
    GARBAGE,
    TIMEOUT,
    HardwareError,
    HardwareInterface,
)
from .iomap import RegisterMap
from .mbtcp import HH, MBAP, PDU_R, PDU_RW, PDU_W1, PDU_WN, words

KINDS = (TIMEOUT, EXCEPTION, GARBAGE, CONNECTION, CONFIG)
_EXCEPTION_NAMES = {
    1: "illegal function",
    2: "illegal data address",
    3: "illegal data value",
    4: "server device failure",
    5: "acknowledge",
    6: "server device busy",
    8: "memory parity error",
    10: "gateway path unavailable",
    11: "gateway target failed to respond",
}


def quiet_pymodbus() -> None:
    """pymodbus logs every failed transaction (and dumps frames) at error level: once per cycle
    on a failing line. Raise its logger to CRITICAL unless somebody set a level for it."""
    log = logging.getLogger("pymodbus")
    if log.level == logging.NOTSET:
        log.setLevel(logging.CRITICAL)


class _SerialClient(ModbusSerialClient):
    """pymodbus' sync RTU client with a blocking ``recv``: wait (up to the timeout) for the first
    byte, then return it with whatever else is buffered; pymodbus' receive loop calls again until
    its framer has a whole frame or its deadline passes (see the module doc)."""

    def recv(self, size: Optional[int]) -> bytes:
        s = self.socket
        if s is None:
            raise ConnectionException(str(self))
        try:
            if size is not None:
                return s.read(size)
            data = s.read(1)
            n = s.in_waiting if data else 0
            return data + s.read(n) if n else data
        except OSError:
            self.close()
            raise ConnectionException(str(self)) from None


class _Registers(ModbusPDU):
    """Reply of a register read: byte count, then big-endian words."""

    function_code = 3
    rtu_byte_count_pos = 2

    def decode(self, data: bytes) -> None:
        n = data[0]
        if n & 1 or n + 1 > len(data):
            raise ValueError(f"byte count {n} for {len(data) - 1} data bytes")
        self.registers = list(words(n).unpack_from(data, 1))

    def __str__(self) -> str:
        return self.__class__.__name__


class _InputRegisters(_Registers):
    function_code = 4


class _ReadWriteRegisters(_Registers):
    function_code = 23


class _WriteRegister(ModbusPDU):
    """Reply of function 6: the echo of address and value."""

    function_code = 6
    rtu_frame_size = 8

    def decode(self, data: bytes) -> None:
        self.address, value = HH.unpack_from(data, 0)
        self.registers = [value]

    def __str__(self) -> str:
        return self.__class__.__name__


class _WriteRegisters(_WriteRegister):
    """Reply of function 16: address and count."""

    function_code = 16

    def decode(self, data: bytes) -> None:
        self.address, self.count = HH.unpack_from(data, 0)


class _Garbage(Exception):
    """A reply that does not frame (Modbus TCP)."""


_RESPONSES = (_Registers, _InputRegisters, _ReadWriteRegisters, _WriteRegister, _WriteRegisters)


class ModbusHardware(HardwareInterface):
    """The I/O device of ``cfg.driver`` (modbus_tcp or modbus_rtu) with the map ``cfg.io_*``."""

    def __init__(self, cfg, clock_ns: Callable[[], int] = time.monotonic_ns):
        quiet_pymodbus()
        d = cfg.driver
        self.cfg = cfg
        self.map = RegisterMap(cfg)
        self.rtu = d.backend == "modbus_rtu"
        if d.backend not in ("modbus_tcp", "modbus_rtu"):
            raise HardwareError(CONFIG, f"driver.backend = {d.backend!r} is not a Modbus backend")
        self.device_id = d.device_id
        self.timeout_s = d.timeout_s
        self.retries = d.retries
        self.reconnect_period_ns = int(d.reconnect_period_s * 1e9)
        self._clock_ns = clock_ns
        if self.rtu:
            self.description = (
                f"modbus_rtu {d.serial_port} {d.baud_rate} 8{d.parity}{d.stop_bits} "
                f"unit {d.device_id}"
            )
        else:
            self.description = f"modbus_tcp {d.host}:{d.port} unit {d.device_id}"
        self.transactions = 0
        self.cycles = 0
        self.failures: Dict[str, int] = {k: 0 for k in KINDS}
        self.last_error = ""
        self.reconnects = 0
        self.rtt_ms = RingStats()  # per transaction
        self.cycle_ms = RingStats()  # per cycle (all its transactions)
        self._client = None
        self._connected = False
        self._rx = False  # bytes arrived during the current transaction
        self._dirty = False  # a reply may be left over: drain before the next request
        self._last_attempt_ns = 0
        self._steps: Tuple = ()
        self._write_step = None
        self.acquired_ns = 0
        self._framed = not self.rtu  # TCP requests framed here; RTU through pymodbus' client
        self._tid = 0  # Modbus TCP transaction id of the last request
        self._timeout_ns = int(self.timeout_s * 1e9)
        self._partial = False

    # ------------------------------------------------------------------ interface
    def open(self) -> None:
        d = self.cfg.driver
        self.close()
        if self.rtu:
            path = d.serial_port
            if "://" not in path and not os.path.exists(path):
                raise self._fail(CONFIG, f"modbus_rtu: serial port '{path}' does not exist")
            client = _SerialClient(
                path,
                framer=FramerType.RTU,
                baudrate=d.baud_rate,
                bytesize=8,
                parity=d.parity,
                stopbits=d.stop_bits,
                timeout=self.timeout_s,
                retries=0,
                reconnect_delay=0,
                trace_packet=self._trace,
            )
        else:
            try:
                socket.getaddrinfo(d.host, d.port, type=socket.SOCK_STREAM)
            except socket.gaierror as exc:
                raise self._fail(
                    CONFIG, f"modbus_tcp: cannot resolve host '{d.host}': {exc.strerror}"
                ) from None
            client = ModbusTcpClient(
                d.host,
                port=d.port,
                timeout=self.timeout_s,
                retries=0,
                reconnect_delay=0,
                trace_packet=self._trace,
            )
        client.set_max_no_responses(1 << 30)  # never its "closing connection" variant
        for cls in _RESPONSES:
            client.register(cls)
        self._client = client
        self._build_steps()
        self._last_attempt_ns = self._clock_ns()
        if not client.connect():
            raise self._fail(CONFIG, self._why_no_connection())
        self._connected = True
        self._dirty = False
        self._nodelay()

    def cycle(self, u_v: float) -> Tuple[float, float, float]:
        self.map.encode_valve(u_v)
        if not self._connected:
            self._reconnect()
        t0 = time.perf_counter_ns()
        blocks: List = []
        if not self._framed:
            for step in self._steps:
                r = self._transact(*step)
                if r is not None:
                    blocks.append(r.registers)
        else:
            for step in self._steps:
                r = step[0](*step[1:])
                if r is not None:
                    blocks.append(r)
        self.cycle_ms.add((time.perf_counter_ns() - t0) * 1e-6)
        self.cycles += 1
        return self.map.decode(blocks)

    def write(self, u_v: float) -> None:
        self.map.encode_valve(u_v)
        if not self._connected:
            self._reconnect()
        if not self._framed:
            self._transact(*self._write_step)
        else:
            self._write_step[0](*self._write_step[1:])

    def close(self) -> None:
        c, self._client = self._client, None
        self._connected = False
        if c is not None:
            try:
                c.close()
            except Exception:  # noqa: BLE001 - close never raises
                pass

    def _drop(self) -> None:
        """The connection is gone: close the socket, keep the client for the reconnect."""
        self._connected = False
        try:
            self._client.close()
        except Exception:  # noqa: BLE001 - already broken
            pass

    def health(self) -> Dict[str, object]:
        """Flat counters since start (``failures_<kind>``) and the round-trip statistics [ms]
        per transaction (``rtt_*``) and per cycle (``cycle_*``) since the previous call."""
        out: Dict[str, object] = {
            "device": self.description,
            "plan": self.map.describe(),
            "connected": self._connected,
            "cycles": self.cycles,
            "transactions": self.transactions,
        }
        for k in KINDS:
            out[f"failures_{k}"] = self.failures[k]
        out["last_error"] = self.last_error
        out["reconnects"] = self.reconnects
        for name, ring in (("rtt", self.rtt_ms), ("cycle", self.cycle_ms)):
            st = ring.summary()
            out[f"{name}_n"] = st["n"]
            for q in ("p50", "p99", "max"):
                out[f"{name}_{q}_ms"] = st[q]
        return out

    # ------------------------------------------------------------------ internals
    def _build_steps(self) -> None:
        """The cycle's transactions as (call, expected function code, register count)."""
        if self._framed:
            return self._build_tcp_steps()
        c, m, uid = self._client, self.map, self.device_id
        v, buf = m.valve, m._vbuf
        if v.count == 1:

            def write():
                return c.write_register(v.address, buf[0], device_id=uid)

            self._write_step = (write, 6, 0, "write")
        else:

            def write():
                return c.write_registers(v.address, buf, device_id=uid)

            self._write_step = (write, 16, 0, "write")
        if m.fc23:
            b = m.reads[0]

            def rw():
                return c.readwrite_registers(
                    read_address=b.address,
                    read_count=b.count,
                    write_address=v.address,
                    values=buf,
                    device_id=uid,
                )

            self._steps = ((rw, 23, b.count, "read/write"),)
            return
        steps = [self._write_step]
        for b in m.reads:
            fn = c.read_input_registers if b.table == "input" else c.read_holding_registers
            steps.append((_reader(fn, b.address, b.count, uid), b.function_code, b.count, "read"))
        self._steps = tuple(steps)

    def _build_tcp_steps(self) -> None:
        """Modbus TCP: the cycle's requests as PDU builders for :meth:`_transact_tcp` (framed on
        the socket directly; pymodbus' client costs several times the CPU per transaction)."""
        m = self.map
        v, buf = m.valve, m._vbuf
        if v.count == 1:
            w = (lambda: PDU_W1.pack(6, v.address, buf[0]), 6, 0, "write")
        else:
            n = v.count

            def w16():
                return PDU_WN.pack(16, v.address, n, 2 * n) + words(2 * n).pack(*buf)

            w = (w16, 16, 0, "write")
        self._write_step = (self._transact_tcp,) + w
        if m.fc23:
            r, n = m.reads[0], v.count

            def rw():
                head = PDU_RW.pack(23, r.address, r.count, v.address, n, 2 * n)
                return head + words(2 * n).pack(*buf)

            self._steps = ((self._transact_tcp, rw, 23, r.count, "read/write"),)
            return
        steps = [self._write_step]
        for r in m.reads:
            pdu = PDU_R.pack(r.function_code, r.address, r.count)
            steps.append(
                (self._transact_tcp, (lambda pdu=pdu: pdu), r.function_code, r.count, "read")
            )
        self._steps = tuple(steps)

    def _transact_tcp(self, build, fc: int, count: int, what: str):
        """One Modbus TCP request and its reply on the client's socket, with up to
        ``driver.retries`` retries: the registers read (a read), None (a write), or
        HardwareError of the kind the failure is (see the module doc)."""
        attempt = 0
        while True:
            if self._dirty:
                self._drain()
            sock = self._client.socket if self._client is not None else None
            if sock is None:
                self._drop()
                raise self._fail(CONNECTION, f"{self.description}: {what}: not connected")
            tid = self._tid = (self._tid + 1) & 0xFFFF
            pdu = build()
            t0 = time.monotonic_ns()
            self.transactions += 1
            got = 0  # bytes of the reply received
            try:
                sock.sendall(MBAP.pack(tid, 0, len(pdu) + 1, self.device_id) + pdu)
                deadline = t0 + self._timeout_ns
                head = self._recv(sock, 7, deadline)
                got = 7
                rtid, pid, length, uid = MBAP.unpack(head)
                if pid != 0 or rtid != tid or uid != self.device_id or not 2 <= length <= 254:
                    raise _Garbage(f"MBAP header {head.hex()} for transaction {tid}")
                body = self._recv(sock, length - 1, deadline)
            except _Garbage as exc:
                kind, msg = GARBAGE, f"{self.description}: {what}: no valid reply ({exc})"
            except TimeoutError:
                kind = GARBAGE if got or self._partial else TIMEOUT
                msg = f"{self.description}: {what}: " + (
                    f"no valid reply within {self.timeout_s:g} s (a partial frame)"
                    if kind == GARBAGE
                    else f"no reply within {self.timeout_s:g} s"
                )
            except OSError as exc:
                self._drop()
                why = exc.strerror or str(exc) or type(exc).__name__
                raise self._fail(CONNECTION, f"{self.description}: {what}: {why}") from None
            else:
                t1 = time.monotonic_ns()
                self.rtt_ms.add((t1 - t0) * 1e-6)
                rfc = body[0]
                if rfc == fc:
                    if not count:
                        return None
                    n = body[1] if len(body) > 1 else -1
                    if n >= 2 * count and n == len(body) - 2 and not n & 1:
                        self.acquired_ns = (t0 + t1) >> 1  # sampled between request and reply
                        return words(n).unpack_from(body, 2)
                    kind = GARBAGE
                    msg = (
                        f"{self.description}: {what}: reply of function {rfc} with {n} data "
                        f"bytes to function {fc} for {count} registers"
                    )
                elif rfc == fc | 0x80 and len(body) >= 2:
                    code = body[1]
                    raise self._fail(
                        EXCEPTION,
                        f"{self.description}: {what}: Modbus exception {code} "
                        f"({_EXCEPTION_NAMES.get(code, 'unknown')}) to function {fc}",
                    )
                else:
                    kind = GARBAGE
                    msg = f"{self.description}: {what}: reply of function {rfc} to function {fc}"
            self._dirty = True
            if attempt >= self.retries:
                raise self._fail(kind, msg)
            attempt += 1

    def _recv(self, sock, n: int, deadline_ns: int) -> bytes:
        """Exactly ``n`` bytes before ``deadline_ns`` (TimeoutError; OSError on a closed
        connection); :attr:`_partial` tells whether any byte came."""
        self._partial = False
        data = b""
        while len(data) < n:
            left = deadline_ns - time.monotonic_ns()
            if left <= 0:
                raise TimeoutError
            sock.settimeout(left * 1e-9)
            try:
                chunk = sock.recv(n - len(data))
            except socket.timeout:
                raise TimeoutError from None
            if not chunk:
                raise ConnectionResetError("connection closed by the device")
            data += chunk
            self._partial = True
        return data

    def _trace(self, sending: bool, data: bytes) -> bytes:
        if not sending:
            self._rx = True
        return data

    def _transact(self, call, fc: int, count: int, what: str):
        """One request with up to ``driver.retries`` retries; the reply, or HardwareError."""
        attempt = 0
        while True:
            if self._dirty:
                self._drain()
            self._rx = False
            t0 = time.monotonic_ns()
            self.transactions += 1
            try:
                r = call()
            except ConnectionException as exc:
                self._drop()
                raise self._fail(CONNECTION, f"{self.description}: {what}: {exc}") from None
            except ModbusIOException as exc:
                kind = GARBAGE if self._rx else TIMEOUT
                msg = f"{self.description}: {what}: " + (
                    f"no valid reply within {self.timeout_s:g} s ({exc.string})"
                    if self._rx
                    else f"no reply within {self.timeout_s:g} s"
                )
            except OSError as exc:
                self._drop()
                raise self._fail(
                    CONNECTION, f"{self.description}: {what}: {exc.strerror or exc}"
                ) from None
            except (ModbusException, ValueError, IndexError, TypeError) as exc:
                kind, msg = GARBAGE, f"{self.description}: {what}: undecodable reply ({exc})"
            else:
                t1 = time.monotonic_ns()
                self.rtt_ms.add((t1 - t0) * 1e-6)
                if count:  # a read: the inputs were sampled between request and reply
                    self.acquired_ns = (t0 + t1) >> 1
                rfc = r.function_code
                if rfc == fc and (count == 0 or len(r.registers) >= count):
                    return r if count else None
                if rfc & 0x80:
                    code = r.exception_code
                    raise self._fail(
                        EXCEPTION,
                        f"{self.description}: {what}: Modbus exception {code} "
                        f"({_EXCEPTION_NAMES.get(code, 'unknown')}) to function {fc}",
                    )
                kind = GARBAGE
                msg = (
                    f"{self.description}: {what}: reply of function {rfc} with "
                    f"{len(r.registers)} registers to function {fc} for {count}"
                )
            self._dirty = True
            if attempt >= self.retries:
                raise self._fail(kind, msg)
            attempt += 1

    def _drain(self) -> None:
        """Drop whatever a failed transaction left in the input (a late or garbled reply)."""
        self._dirty = False
        s = getattr(self._client, "socket", None)
        if s is None:
            return
        try:
            if self.rtu:
                s.reset_input_buffer()
                return
            s.setblocking(False)
            while s.recv(4096):
                pass
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            pass  # the next request reports the broken connection

    def _reconnect(self) -> None:
        """Reconnect at most every ``driver.reconnect_period_s``; HardwareError CONNECTION if
        not (yet) connected."""
        if self._client is None:
            raise self._fail(CONNECTION, f"{self.description}: not open")
        now = self._clock_ns()
        if now - self._last_attempt_ns < self.reconnect_period_ns:
            raise self._fail(CONNECTION, f"{self.description}: not connected")
        self._last_attempt_ns = now
        if not self._client.connect():
            raise self._fail(CONNECTION, f"{self.description}: reconnect failed")
        self._connected = True
        self._dirty = False
        self._nodelay()
        self.reconnects += 1

    def _nodelay(self) -> None:
        """TCP_NODELAY: a request goes out at once, not after the previous reply's ACK."""
        s = getattr(self._client, "socket", None)
        if not self.rtu and s is not None:
            s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def _fail(self, kind: str, msg: str) -> HardwareError:
        self.failures[kind] += 1
        self.last_error = msg
        return HardwareError(kind, msg)

    def _why_no_connection(self) -> str:
        """One line: why connect() failed (pymodbus only logs it)."""
        d = self.cfg.driver
        if self.rtu:
            try:
                import serial

                serial.serial_for_url(d.serial_port, baudrate=d.baud_rate).close()
                why = "unknown reason"
            except Exception as exc:  # noqa: BLE001 - the reason is the message
                why = str(exc)
            return f"modbus_rtu: cannot open serial port '{d.serial_port}': {why}"
        try:
            socket.create_connection((d.host, d.port), timeout=self.timeout_s).close()
            why = "connected on the second attempt only"
        except socket.timeout:
            why = f"no answer within {self.timeout_s:g} s"
        except OSError as exc:
            why = exc.strerror or str(exc)
        return f"modbus_tcp: cannot connect to {d.host}:{d.port}: {why}"


def _reader(fn, address: int, count: int, uid: int):
    def read():
        return fn(address, count=count, device_id=uid)

    return read
