"""Modbus TCP framing, both sides: the MBAP header and the register PDUs the valve driver's client
frames on its socket (:mod:`.modbus`), and :class:`TcpServer`, the device side the emulator
answers on (:mod:`.emulator`).

A frame is the MBAP header (transaction id, protocol id 0, length = unit id + PDU bytes, unit id)
then the PDU (function code, then its fields, big-endian). Functions used: 3/4 read holding/input
registers (address, count), 6 write one register (address, value), 16 write registers (address,
count, byte count, words), 23 write then read registers (read address, read count, write address,
write count, byte count, words); an exception reply is the function code + 0x80 and one code byte.
"""

from __future__ import annotations

import os
import selectors
import socket
import struct
import threading
from collections import deque
from typing import Callable, Dict, Optional

#: MBAP header: transaction, protocol (0), length (unit id + PDU), unit id.
MBAP = struct.Struct(">HHHB")
HH = struct.Struct(">HH")
PDU_R = struct.Struct(">BHH")  # function 3/4: address, count
PDU_W1 = struct.Struct(">BHH")  # function 6: address, value
PDU_WN = struct.Struct(">BHHB")  # function 16: address, count, byte count (+ words)
PDU_RW = struct.Struct(">BHHHHB")  # function 23: read address/count, write address/count, bytes
#: Exception codes.
ILLEGAL_FUNCTION, ILLEGAL_ADDRESS, ILLEGAL_VALUE, DEVICE_FAILURE = 1, 2, 3, 4
#: Most registers one read may ask for (Modbus application protocol 6.3/6.4).
MAX_READ = 125

_WORDS: Dict[int, struct.Struct] = {}


def words(nbytes: int) -> struct.Struct:
    """The struct of ``nbytes // 2`` big-endian unsigned 16-bit words."""
    s = _WORDS.get(nbytes)
    if s is None:
        s = _WORDS[nbytes] = struct.Struct(f">{nbytes // 2}H")
    return s


def exception_pdu(fc: int, code: int) -> bytes:
    """The exception reply to function ``fc``."""
    return bytes((fc | 0x80, code))


class TcpServer:
    """A Modbus TCP server on one thread (a selector over the listening socket and every
    connection; no asyncio, no per-request task): each complete request frame's PDU goes to
    ``handle(pdu) -> reply PDU | None`` (None: no reply, a mute device); the framed reply goes
    through ``outgoing(frame) -> bytes`` (may replace it; empty: nothing sent). Every unit id is
    answered with its own id. A frame whose header is not Modbus TCP closes its connection.

    :meth:`call_soon` runs a callable on the server thread (wakes it at once), for state that only
    the server thread writes."""

    def __init__(
        self,
        host: str,
        port: int,
        handle: Callable[[bytes], Optional[bytes]],
        outgoing: Callable[[bytes], bytes] = lambda frame: frame,
        name: str = "modbus-tcp-server",
    ):
        self.host, self.port, self.name = host, port, name
        self._handle, self._outgoing = handle, outgoing
        self._calls: deque = deque()
        self._sock: Optional[socket.socket] = None
        self._thread: Optional[threading.Thread] = None
        self._stop = False
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)

    def start(self) -> "TcpServer":
        """Bind and listen (OSError if it cannot; ``port`` 0: any free port, then :attr:`port`),
        then serve on a thread of its own."""
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((self.host, self.port))
            s.listen(8)
        except OSError:
            s.close()
            raise
        s.setblocking(False)
        self._sock = s
        self.port = s.getsockname()[1]
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()
        return self

    def call_soon(self, fn: Callable[[], None]) -> None:
        self._calls.append(fn)
        try:
            os.write(self._wake_w, b"x")
        except OSError:  # stopped
            pass

    def stop(self) -> None:
        """Stop serving, close the listening socket and every connection (idempotent)."""
        t = self._thread
        if t is not None:
            self._stop = True
            self.call_soon(lambda: None)
            t.join(5.0)
            self._thread = None
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass
        self._wake_r = self._wake_w = -1

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        lsock = self._sock
        sel.register(lsock, selectors.EVENT_READ, None)
        sel.register(self._wake_r, selectors.EVENT_READ, False)
        conns: Dict[socket.socket, bytearray] = {}
        try:
            while not self._stop:
                for key, _ in sel.select():
                    if key.data is None:
                        self._accept(lsock, sel, conns)
                    elif key.data is False:
                        self._drain_calls()
                    elif not self._serve(key.fileobj, conns[key.fileobj]):
                        sel.unregister(key.fileobj)
                        del conns[key.fileobj]
                        key.fileobj.close()
        finally:
            for c in conns:
                c.close()
            lsock.close()
            sel.close()

    def _accept(self, lsock, sel, conns) -> None:
        try:
            c, _ = lsock.accept()
        except OSError:
            return
        c.setblocking(False)
        c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conns[c] = bytearray()
        sel.register(c, selectors.EVENT_READ, True)

    def _drain_calls(self) -> None:
        try:
            while os.read(self._wake_r, 4096):
                pass
        except OSError:  # nothing more (non-blocking)
            pass
        calls = self._calls
        while calls:
            calls.popleft()()

    def _serve(self, c: socket.socket, buf: bytearray) -> bool:
        """Read what arrived on ``c`` and answer each complete frame; False: close ``c``."""
        try:
            data = c.recv(4096)
        except (BlockingIOError, InterruptedError):
            return True
        except OSError:
            return False
        if not data:
            return False
        buf += data
        while len(buf) >= 7:
            tid, pid, length, uid = MBAP.unpack_from(buf, 0)
            if pid != 0 or not 2 <= length <= 254:
                return False
            end = 6 + length
            if len(buf) < end:
                break
            pdu = bytes(buf[7:end])
            del buf[:end]
            reply = self._handle(pdu)
            if reply is None:
                continue
            out = self._outgoing(MBAP.pack(tid, 0, len(reply) + 1, uid) + reply)
            if out:
                try:
                    c.sendall(out)
                except OSError:  # gone, or a client that stopped reading its replies
                    return False
        return True
