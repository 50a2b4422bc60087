"""MCAP record layout shared by the writer and the reader (https://mcap.dev/spec).

Every record is ``opcode: u8, length: u64, body``; strings are ``u32 length + UTF-8``, byte arrays
``u32`` (schema data) or ``u64`` (chunk records) prefixed, maps ``u32 byte length + entries``.
"""

from __future__ import annotations

import struct
from typing import Dict, Mapping, Tuple

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_ATTACHMENT = 0x09
OP_ATTACHMENT_INDEX = 0x0A
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F

OP_NAMES = {
    OP_HEADER: "Header",
    OP_FOOTER: "Footer",
    OP_SCHEMA: "Schema",
    OP_CHANNEL: "Channel",
    OP_MESSAGE: "Message",
    OP_CHUNK: "Chunk",
    OP_MESSAGE_INDEX: "MessageIndex",
    OP_CHUNK_INDEX: "ChunkIndex",
    OP_ATTACHMENT: "Attachment",
    OP_ATTACHMENT_INDEX: "AttachmentIndex",
    OP_STATISTICS: "Statistics",
    OP_METADATA: "Metadata",
    OP_METADATA_INDEX: "MetadataIndex",
    OP_SUMMARY_OFFSET: "SummaryOffset",
    OP_DATA_END: "DataEnd",
}

#: Footer record (opcode, length 20, summary_start, summary_offset_start, summary_crc) + magic.
FOOTER_SIZE = 1 + 8 + 20 + len(MAGIC)

REC_HDR = struct.Struct("<BQ")  # opcode, length
MSG_HDR = struct.Struct("<BQHIQQ")  # + channel_id, sequence, log_time, publish_time
MSG_BODY = struct.Struct("<HIQQ")
CHUNK_HDR = struct.Struct("<QQQI")  # start, end, uncompressed_size, uncompressed_crc
STATS = struct.Struct("<QHIIIIQQ")
FOOTER_BODY = struct.Struct("<QQI")
U16 = struct.Struct("<H")
U32 = struct.Struct("<I")
U64 = struct.Struct("<Q")
HQ = struct.Struct("<HQ")
QQ = struct.Struct("<QQ")
QQQQ = struct.Struct("<QQQQ")
BQQ = struct.Struct("<BQQ")


def pack_str(s: str) -> bytes:
    b = s.encode("utf-8")
    return U32.pack(len(b)) + b


def pack_map(d: Mapping[str, str]) -> bytes:
    body = b"".join(pack_str(k) + pack_str(v) for k, v in d.items())
    return U32.pack(len(body)) + body


def record(op: int, body: bytes) -> bytes:
    return REC_HDR.pack(op, len(body)) + body


def read_str(buf, off: int) -> Tuple[str, int]:
    (n,) = U32.unpack_from(buf, off)
    off += 4
    if off + n > len(buf):
        raise ValueError("string of %d bytes exceeds its record" % n)
    return bytes(buf[off : off + n]).decode("utf-8"), off + n


def read_map(buf, off: int) -> Tuple[Dict[str, str], int]:
    (n,) = U32.unpack_from(buf, off)
    off += 4
    end = off + n
    if end > len(buf):
        raise ValueError("map of %d bytes exceeds its record" % n)
    out: Dict[str, str] = {}
    while off < end:
        k, off = read_str(buf, off)
        v, off = read_str(buf, off)
        out[k] = v
    return out, end


# ----------------------------------------------------------------------------- compression


def _zstd_module():
    try:
        import zstandard  # type: ignore

        return "zstandard", zstandard
    except ImportError:
        pass
    try:  # Python >= 3.14
        from compression import zstd  # type: ignore

        return "stdlib", zstd
    except ImportError:
        pass
    try:
        from backports import zstd  # type: ignore

        return "stdlib", zstd
    except ImportError:
        return None, None


def make_compressor(compression: str, level=None):
    """``compression`` in ('', 'zstd', 'lz4') -> (mcap compression string, f(bytes) -> bytes)."""
    if compression == "":
        return "", None
    if compression == "zstd":
        kind, mod = _zstd_module()
        if mod is None:
            raise ImportError("chunk compression 'zstd' needs the 'zstandard' package")
        if kind == "zstandard":
            return "zstd", mod.ZstdCompressor(level=3 if level is None else level).compress
        lvl = 3 if level is None else level
        return "zstd", lambda data: mod.compress(data, level=lvl)
    if compression == "lz4":
        try:
            import lz4.frame  # type: ignore
        except ImportError:
            raise ImportError("chunk compression 'lz4' needs the 'lz4' package") from None
        lvl = 0 if level is None else level
        return "lz4", lambda data: lz4.frame.compress(data, compression_level=lvl)
    raise ValueError("unknown compression %r (use 'none', 'zstd' or 'lz4')" % compression)


def make_decompressor(compression: str):
    """MCAP chunk compression string -> f(data, uncompressed_size) -> bytes."""
    if compression == "":
        return lambda data, size: data
    if compression == "zstd":
        kind, mod = _zstd_module()
        if mod is None:
            raise ImportError("chunk compression 'zstd' needs the 'zstandard' package")
        if kind == "zstandard":
            dctx = mod.ZstdDecompressor()
            return lambda data, size: dctx.decompress(data, max_output_size=size)
        return lambda data, size: mod.decompress(data)
    if compression == "lz4":
        try:
            import lz4.frame  # type: ignore
        except ImportError:
            raise ImportError("chunk compression 'lz4' needs the 'lz4' package") from None
        return lambda data, size: lz4.frame.decompress(data)
    raise ValueError("unsupported chunk compression %r" % compression)
