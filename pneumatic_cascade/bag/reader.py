"""Streaming, crash-tolerant reader of rosbag2 MCAP bags (no ROS import).

:func:`open_bag` accepts a rosbag2 bag directory (``metadata.yaml`` + ``.mcap`` files, also one
left without ``metadata.yaml`` by a killed recorder) or a bare ``.mcap`` file, written by this
package, by ``ros2 bag record -s mcap``, by ``rosbags`` or by the ``mcap`` libraries: schema and
channel records inside or outside chunks, chunks uncompressed or zstd/lz4, chunked or not.

:meth:`Bag.iter_messages` reads the file front to back one record (one chunk) at a time, so memory
stays bounded by the chunk size, and never raises on a damaged file: it stops at a cut (a killed
writer, a file cut at any byte), skips a chunk whose CRC or decompression fails, and records what
happened in :attr:`Bag.report` (a :class:`ReadReport`: bytes total/read, messages recovered,
``truncated``, ``error``). Topic info, message counts and metadata records come from the summary
section when the file has an intact one, otherwise from one streaming scan.
"""

from __future__ import annotations

import json
import os
import re
import struct
import zlib
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path, PurePath
from typing import Any, Dict, Iterable, Iterator, List, Optional, Tuple, Union

import yaml

from . import _mcap as M
from .cdr import DECODERS, CdrError, make_decoder
from .errors import BagError
from .qos import parse_profiles

__all__ = ["open_bag", "Bag", "TopicInfo", "ReadReport", "FileReport", "BagError"]

_MSG_HDR = M.MSG_HDR.unpack_from
_REC_HDR = M.REC_HDR.unpack_from
_LOG_TIME = itemgetter(1)
#: ``decode`` mode of the pass :mod:`.repair` copies from: raw data plus each record's sequence, and
#: the complete messages of an uncompressed chunk cut at the end of a file.
_SALVAGE = "salvage"


@dataclass
class TopicInfo:
    """One topic of a bag (merged over the bag's files)."""

    name: str
    msg_type: str
    #: ``offered_qos_profiles`` YAML as stored in the channel metadata ('' if none).
    qos: str = ""
    message_count: int = 0
    #: ros2msg schema text.
    schema: str = ""
    schema_encoding: str = ""
    message_encoding: str = "cdr"
    #: RIHS01 hash from the channel metadata ``topic_type_hash`` ('' if none).
    type_hash: str = ""

    @property
    def qos_profiles(self) -> List[Dict[str, Any]]:
        """The QoS YAML parsed: a list of dicts (history, depth, reliability, ...)."""
        return parse_profiles(self.qos)

    @property
    def decodable(self) -> bool:
        """True if :mod:`.cdr` has a decoder for this type."""
        return self.message_encoding == "cdr" and self.msg_type in DECODERS


@dataclass
class FileReport:
    """What one pass over one MCAP file recovered."""

    path: str
    bytes_total: int = 0
    #: end offset of the last record that was read completely
    bytes_read: int = 0
    messages: int = 0
    chunks: int = 0
    #: chunks skipped because they failed CRC / decompression / parsing
    bad_chunks: int = 0
    truncated: bool = False
    error: Optional[str] = None
    has_summary: bool = False
    #: compression of the chunks read ('' none), None if there was no chunk
    compression: Optional[str] = None
    #: messages recovered from a chunk cut at the end of the file (repair pass only)
    salvaged: int = 0


@dataclass
class ReadReport:
    """What one complete pass (:meth:`Bag.scan` or a finished :meth:`Bag.iter_messages`) read."""

    bytes_total: int = 0
    bytes_read: int = 0
    messages: int = 0
    chunks: int = 0
    bad_chunks: int = 0
    #: True if any file ended early (writer killed, file cut) or was damaged
    truncated: bool = False
    #: first file-level problem ('<file>: ...'), None for an intact bag
    error: Optional[str] = None
    #: messages that were dropped because their CDR did not decode (decode=True)
    decode_errors: int = 0
    decode_error: Optional[str] = None
    files: List[FileReport] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.truncated and self.error is None and not self.decode_errors

    def __str__(self) -> str:
        state = "truncated" if self.truncated else ("damaged" if self.error else "complete")
        s = "%d messages, %d/%d bytes read, %s" % (
            self.messages,
            self.bytes_read,
            self.bytes_total,
            state,
        )
        if self.error:
            s += ": " + self.error
        return s


class _FileState:
    """Per-file registry: from the summary, completed by the records met while streaming."""

    def __init__(self, path: Path):
        self.path = path
        self.size = 0
        self.profile = ""
        self.library = ""
        self.has_footer = False
        self.summary_ok = False
        self.schemas: Dict[int, Tuple[str, str, str]] = {}  # id -> (name, encoding, data)
        self.channels: Dict[
            int, Tuple[str, str, int, Dict[str, str]]
        ] = {}  # id -> topic, enc, schema, meta
        self.counts: Optional[Dict[int, int]] = None  # channel id -> messages
        self.start_time: Optional[int] = None
        self.end_time: Optional[int] = None
        self.metadata: Optional[List[Tuple[str, Dict[str, str]]]] = None
        self.scanned = False


def _natural_key(p: Path):
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name)]


class Bag:
    """An opened bag; see :func:`open_bag`."""

    def __init__(self, path: Union[str, os.PathLike]):
        self.path = Path(path)
        #: the parsed ``rosbag2_bagfile_information`` of metadata.yaml, if any
        self.bag_metadata: Optional[Dict[str, Any]] = None
        #: non-fatal inconsistencies (e.g. metadata.yaml QoS differing from the file's)
        self.warnings: List[str] = []
        self._report: Optional[ReadReport] = None
        if not self.path.exists():
            raise BagError("%s does not exist" % self.path)
        self.is_dir = self.path.is_dir()
        self.files = self._resolve_files()
        self._states = [self._open_file(p) for p in self.files]
        self._check_metadata_yaml()

    # ------------------------------------------------------------------ opening

    def _resolve_files(self) -> List[Path]:
        if not self.is_dir:
            return [self.path]
        meta = self.path / "metadata.yaml"
        if meta.is_file():
            try:
                doc = yaml.safe_load(meta.read_text(encoding="utf-8"))
                info = doc["rosbag2_bagfile_information"]
                storage = info.get("storage_identifier")
                names = [PurePath(p).name for p in info.get("relative_file_paths") or []]
            except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError) as exc:
                raise BagError(
                    "%s is not an MCAP bag: cannot read metadata.yaml: %s" % (self.path, exc)
                ) from None
            if storage != "mcap":
                raise BagError(
                    "%s is not an MCAP bag: metadata.yaml says storage_identifier %r"
                    % (self.path, storage)
                )
            mode = (info.get("compression_mode") or "").lower()
            if mode not in ("", "none"):
                raise BagError(
                    "%s: rosbag2 %s compression (%s) is not supported; decompress the bag first"
                    % (self.path, mode, info.get("compression_format"))
                )
            files = [self.path / n for n in names]
            missing = [str(p) for p in files if not p.is_file()]
            if missing:
                raise BagError(
                    "%s: files listed in metadata.yaml are missing: %s"
                    % (self.path, ", ".join(missing))
                )
            if not files:
                raise BagError("%s is not an MCAP bag: metadata.yaml lists no files" % self.path)
            self.bag_metadata = info
            return files
        files = sorted(self.path.glob("*.mcap"), key=_natural_key)
        if not files:
            raise BagError(
                "%s is not an MCAP bag: a directory with neither metadata.yaml nor .mcap files"
                % self.path
            )
        return files

    def _open_file(self, path: Path) -> _FileState:
        st = _FileState(path)
        try:
            with open(path, "rb") as f:
                st.size = os.fstat(f.fileno()).st_size
                head = f.read(8)
                if head != M.MAGIC[: len(head)]:
                    hint = (
                        " (an SQLite .db3 bag? only MCAP is supported)"
                        if head.startswith(b"SQLite f")
                        else ""
                    )
                    raise BagError(
                        "%s is not an MCAP bag: it starts with %r, not the MCAP magic %r%s"
                        % (path, head, M.MAGIC, hint)
                    )
                if len(head) < 8:
                    return st  # empty or cut inside the magic: a truncated bag with nothing in it
                hdr = f.read(9)
                if len(hdr) == 9:
                    op, length = M.REC_HDR.unpack(hdr)
                    if op == M.OP_HEADER and length <= st.size - 17:
                        body = f.read(length)
                        try:
                            st.profile, o = M.read_str(body, 0)
                            st.library, _ = M.read_str(body, o)
                        except (ValueError, struct.error, UnicodeDecodeError):
                            pass
                self._read_summary(f, st)
        except OSError as exc:
            raise BagError("cannot read %s: %s" % (path, exc)) from None
        return st

    def _read_summary(self, f, st: _FileState) -> None:
        if st.size < 8 + 9 + M.FOOTER_SIZE:
            return
        f.seek(st.size - M.FOOTER_SIZE)
        tail = f.read(M.FOOTER_SIZE)
        if tail[-8:] != M.MAGIC or tail[0] != M.OP_FOOTER or M.U64.unpack_from(tail, 1)[0] != 20:
            return
        st.has_footer = True
        summary_start, summary_offset_start, crc = M.FOOTER_BODY.unpack_from(tail, 9)
        footer_pos = st.size - M.FOOTER_SIZE
        if not summary_start or not 8 <= summary_start <= footer_pos:
            return
        f.seek(summary_start)
        data = f.read(footer_pos - summary_start)
        if crc and zlib.crc32(tail[:25], zlib.crc32(data)) != crc:
            self.warnings.append("%s: summary CRC mismatch, ignoring the summary" % st.path)
            return
        schemas, channels, meta_index = {}, {}, []
        stats = None
        try:
            p = 0
            while p < len(data):
                op, length = _REC_HDR(data, p)
                b, e = p + 9, p + 9 + length
                if e > len(data):
                    raise ValueError("record exceeds the summary")
                body = data[b:e]
                if op == M.OP_SCHEMA:
                    sid, name, enc, text = _parse_schema(body)
                    schemas[sid] = (name, enc, text)
                elif op == M.OP_CHANNEL:
                    cid, rest = _parse_channel(body)
                    channels[cid] = rest
                elif op == M.OP_STATISTICS:
                    stats = _parse_statistics(body)
                elif op == M.OP_METADATA_INDEX:
                    off, rlen = M.QQ.unpack_from(body, 0)
                    name, _ = M.read_str(body, 16)
                    meta_index.append((off, rlen, name))
                p = e
        except (ValueError, struct.error, UnicodeDecodeError) as exc:
            self.warnings.append("%s: unreadable summary (%s), scanning instead" % (st.path, exc))
            return
        if stats is None or (channels and not schemas):
            return  # an incomplete summary: take everything from a scan
        metadata = []
        for off, rlen, _name in meta_index:
            try:
                f.seek(off)
                rec = f.read(rlen)
                op, length = _REC_HDR(rec, 0)
                if op != M.OP_METADATA:
                    raise ValueError("no Metadata record at %d" % off)
                metadata.append(_parse_metadata(rec[9 : 9 + length]))
            except (ValueError, struct.error, UnicodeDecodeError) as exc:
                self.warnings.append(
                    "%s: metadata record at byte %d unreadable: %s" % (st.path, off, exc)
                )
        st.schemas, st.channels = schemas, channels
        st.counts, st.start_time, st.end_time = stats
        st.metadata = metadata
        st.summary_ok = True

    def _check_metadata_yaml(self) -> None:
        if self.bag_metadata is None or any(not s.summary_ok for s in self._states):
            return
        try:
            entries = {
                t["topic_metadata"]["name"]: t["topic_metadata"]
                for t in self.bag_metadata.get("topics_with_message_count") or []
            }
        except (KeyError, TypeError):
            return
        for name, info in self.topics.items():
            meta = entries.get(name)
            if meta is None:
                self.warnings.append("metadata.yaml does not list topic %s" % name)
                continue
            declared = meta.get("offered_qos_profiles", [])
            try:
                declared = (
                    parse_profiles(declared) if isinstance(declared, str) else (declared or [])
                )
            except (ValueError, yaml.YAMLError):
                declared = None
            if _normalize_qos(declared) != _normalize_qos(info.qos_profiles):
                self.warnings.append(
                    "metadata.yaml offered_qos_profiles of %s differ from the file's (rosbags will "
                    "return no messages for it)" % name
                )

    # ------------------------------------------------------------------ info

    def _ensure_info(self) -> None:
        if any(st.counts is None or st.metadata is None for st in self._states):
            self.scan()

    @property
    def profile(self) -> str:
        """MCAP profile of the first file (``ros2`` for rosbag2 bags)."""
        return self._states[0].profile

    @property
    def library(self) -> str:
        """MCAP header library string of the first file (who wrote it)."""
        return self._states[0].library

    @property
    def has_summary(self) -> bool:
        """True if every file has an intact summary section (closed cleanly)."""
        return all(st.summary_ok for st in self._states)

    @property
    def topics(self) -> Dict[str, TopicInfo]:
        """Topic name -> :class:`TopicInfo` (scans the bag once if a file has no summary)."""
        self._ensure_info()
        out: Dict[str, TopicInfo] = {}
        for st in self._states:
            for cid, (topic, enc, sid, meta) in st.channels.items():
                name, senc, text = st.schemas.get(sid, ("", "", ""))
                info = out.get(topic)
                if info is None:
                    info = out[topic] = TopicInfo(
                        name=topic,
                        msg_type=name,
                        qos=meta.get("offered_qos_profiles", ""),
                        schema=text,
                        schema_encoding=senc,
                        message_encoding=enc,
                        type_hash=meta.get("topic_type_hash", ""),
                    )
                info.message_count += st.counts.get(cid, 0)
        return out

    @property
    def message_counts(self) -> Dict[str, int]:
        """Topic name -> number of messages."""
        return {name: t.message_count for name, t in self.topics.items()}

    @property
    def message_count(self) -> int:
        self._ensure_info()
        return sum(sum(st.counts.values()) for st in self._states)

    @property
    def start_time(self) -> Optional[int]:
        """Earliest message log time [ns] (None for an empty bag)."""
        self._ensure_info()
        times = [st.start_time for st in self._states if st.start_time is not None]
        return min(times) if times else None

    @property
    def end_time(self) -> Optional[int]:
        """Latest message log time [ns] (None for an empty bag)."""
        self._ensure_info()
        times = [st.end_time for st in self._states if st.end_time is not None]
        return max(times) if times else None

    @property
    def metadata_records(self) -> List[Tuple[str, Dict[str, str]]]:
        """All MCAP Metadata records as (name, {key: value}) in file order (incl. ``rosbag2``)."""
        self._ensure_info()
        return [rec for st in self._states for rec in st.metadata]

    @property
    def metadata(self) -> Dict[str, Dict[str, str]]:
        """MCAP Metadata records by name (the last one of a name wins)."""
        return {name: values for name, values in self.metadata_records}

    def metadata_values(self, name: str) -> Dict[str, Any]:
        """Metadata record ``name`` with JSON values decoded (as :meth:`BagWriter.write_metadata`
        stores non-string values); values that are not JSON stay strings."""
        out = {}
        for k, v in self.metadata.get(name, {}).items():
            try:
                out[k] = json.loads(v)
            except ValueError:
                out[k] = v
        return out

    @property
    def truncated(self) -> bool:
        """True if the bag did not end cleanly (scans once unless already known)."""
        if any(not st.has_footer for st in self._states):
            return True
        return self.report.truncated

    @property
    def report(self) -> ReadReport:
        """The report of the last complete pass (runs :meth:`scan` if there was none)."""
        if self._report is None:
            self.scan()
        return self._report

    def scan(self) -> ReadReport:
        """Read the whole bag once without yielding; returns (and keeps) the :class:`ReadReport`."""
        for _ in self._iterate(None, False, "file", _count_only=True):
            pass
        return self._report

    # ------------------------------------------------------------------ messages

    def iter_messages(
        self, topics: Optional[Iterable[str]] = None, decode: bool = False, order: str = "file"
    ) -> Iterator[Tuple[str, int, int, Any]]:
        """Yield ``(topic, log_time_ns, publish_time_ns, data)`` for every message.

        ``data`` is the raw CDR ``bytes``, or with ``decode=True`` the :mod:`.cdr` namedtuple
        (types without a decoder still give bytes; undecodable messages are dropped and counted in
        the report). ``topics`` restricts to these topic names. ``order='file'`` yields in stored
        order (a recorder stores in log-time order); ``'log_time'`` also sorts the messages within
        each chunk by log time (memory stays one chunk). A damaged file ends the iteration quietly;
        see :attr:`report`."""
        if order not in ("file", "log_time"):
            raise BagError("order must be 'file' or 'log_time', not %r" % (order,))
        wanted = None if topics is None else set([topics] if isinstance(topics, str) else topics)
        return self._iterate(wanted, decode, order)

    __iter__ = iter_messages

    def iter_chunks(
        self, topics: Optional[Iterable[str]] = None, decode: bool = False, order: str = "file"
    ) -> Iterator[List[Tuple[str, int, int, Any]]]:
        """Like :meth:`iter_messages`, but yields one list of message tuples per chunk (or per
        message record outside chunks): the fastest way through a large bag."""
        if order not in ("file", "log_time"):
            raise BagError("order must be 'file' or 'log_time', not %r" % (order,))
        wanted = None if topics is None else set([topics] if isinstance(topics, str) else topics)
        return self._batches(wanted, decode, order == "log_time", False)

    def _salvage_batches(self) -> Iterator[List[Tuple[str, int, int, bytes, int]]]:
        """Lists of ``(topic, log_time, publish_time, data, sequence)`` in file order, one per
        chunk, including the complete messages of an uncompressed chunk cut at the end of a file
        (what :mod:`.repair` copies; :meth:`iter_messages` skips a cut chunk)."""
        return self._batches(None, _SALVAGE, False, False)

    def _iterate(self, wanted, decode, order, _count_only=False):
        for batch in self._batches(wanted, decode, order == "log_time", _count_only):
            yield from batch

    def _batches(self, wanted, decode, sort, count_only):
        report = ReadReport()
        for st in self._states:
            frep = FileReport(path=str(st.path), bytes_total=st.size, has_summary=st.summary_ok)
            report.files.append(frep)
            yield from _iter_file(st, frep, report, wanted, decode, sort, count_only)
            report.bytes_total += frep.bytes_total
            report.bytes_read += frep.bytes_read
            report.messages += frep.messages
            report.chunks += frep.chunks
            report.bad_chunks += frep.bad_chunks
            report.truncated = report.truncated or frep.truncated
            if frep.error and report.error is None:
                report.error = "%s: %s" % (st.path.name, frep.error)
        self._report = report

    def close(self) -> None:
        """Nothing to release (files are opened per pass); for symmetry with the writer."""

    def __enter__(self) -> "Bag":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return "Bag(%r, %d file%s)" % (
            str(self.path),
            len(self.files),
            "" if len(self.files) == 1 else "s",
        )


def open_bag(path: Union[str, os.PathLike]) -> Bag:
    """Open a bag directory (with or without metadata.yaml) or a bare ``.mcap`` file.

    Raises :class:`BagError` (``"<path> is not an MCAP bag: ..."``) for anything that is not one.
    """
    return Bag(path)


# ---------------------------------------------------------------------- record parsing


def _parse_schema(body):
    (sid,) = M.U16.unpack_from(body, 0)
    name, o = M.read_str(body, 2)
    enc, o = M.read_str(body, o)
    (n,) = M.U32.unpack_from(body, o)
    o += 4
    if o + n > len(body):
        raise ValueError("schema data exceeds its record")
    return sid, name, enc, bytes(body[o : o + n]).decode("utf-8", "replace")


def _parse_channel(body):
    cid, sid = struct.unpack_from("<HH", body, 0)
    topic, o = M.read_str(body, 4)
    enc, o = M.read_str(body, o)
    meta, _ = M.read_map(body, o)
    return cid, (topic, enc, sid, meta)


def _parse_metadata(body):
    name, o = M.read_str(body, 0)
    values, _ = M.read_map(body, o)
    return name, values


def _parse_statistics(body):
    (n_msgs, _ns, _nc, _na, _nm, _nch, start, end) = M.STATS.unpack_from(body, 0)
    (n,) = M.U32.unpack_from(body, M.STATS.size)
    o = M.STATS.size + 4
    counts = {}
    for i in range(n // 10):
        cid, c = M.HQ.unpack_from(body, o + 10 * i)
        counts[cid] = c
    return counts, (start if n_msgs else None), (end if n_msgs else None)


def _normalize_qos(profiles):
    if profiles is None:
        return None
    from .qos import to_v9_profiles

    try:
        return to_v9_profiles(profiles)
    except (TypeError, ValueError, AttributeError):
        return profiles


# ---------------------------------------------------------------------- the streaming pass


class _Pass:
    """State of one pass over one file: schema/channel registry, selection, counters."""

    def __init__(self, st: _FileState, report: ReadReport, wanted, decode, count_only):
        self.schemas = dict(st.schemas)
        self.channels: Dict[int, Tuple[str, str, int, Dict[str, str]]] = {}
        self.sel: Dict[int, Tuple[str, Any]] = {}  # channel id -> (topic, decoder or None)
        self.counts: Dict[int, int] = {}
        self.metadata: List[Tuple[str, Dict[str, str]]] = []
        self.times: List[Optional[int]] = [None, None]
        self.decompressors: Dict[str, Any] = {}
        self.report = report
        self.wanted = wanted
        self.decode = decode
        self.count_only = count_only
        #: per-channel counts are needed only where the file has no (usable) summary
        self.count_channels = count_only or not st.summary_ok
        self.seen = 0
        self.compression: Optional[str] = None
        #: offset in the last chunk body after its last complete record
        self.chunk_pos = 0
        for cid, rest in st.channels.items():
            self.add_channel(cid, rest)

    def add_channel(self, cid, rest) -> None:
        self.channels[cid] = rest
        topic, enc, sid, _meta = rest
        if self.count_only or (self.wanted is not None and topic not in self.wanted):
            self.sel.pop(cid, None)
            return
        dec = None
        if self.decode is _SALVAGE:
            dec = _SALVAGE
        elif self.decode and enc == "cdr":
            msg_type = self.schemas.get(sid, ("",))[0]
            if msg_type in DECODERS:
                dec = make_decoder(msg_type)  # one per channel: its own shape memory
        self.sel[cid] = (topic, dec)

    def note_time(self, lo, hi) -> None:
        t = self.times
        if t[0] is None or lo < t[0]:
            t[0] = lo
        if t[1] is None or hi > t[1]:
            t[1] = hi

    def decode_failed(self, topic, log_time, exc) -> None:
        self.report.decode_errors += 1
        if self.report.decode_error is None:
            self.report.decode_error = "%s at %d: %s" % (topic, log_time, exc)


def _iter_file(
    st: _FileState, frep: FileReport, report: ReadReport, wanted, decode, sort, count_only
):
    """Stream one MCAP file, yielding lists of message tuples (one per chunk); fills ``frep``;
    never raises on bad data."""
    ps = _Pass(st, report, wanted, decode, count_only)
    size = st.size
    data_end = footer = False
    pos = 0
    try:
        f = open(st.path, "rb")
    except OSError as exc:
        frep.truncated, frep.error = True, "cannot open: %s" % exc
        return
    with f:
        magic = f.read(8)
        if len(magic) < 8:
            frep.truncated = True
            frep.error = "file is empty" if not magic else "file ends inside the MCAP magic"
            _finish(st, frep, ps)
            return
        pos = 8
        read = f.read
        while True:
            hdr = read(9)
            if len(hdr) < 9:
                frep.truncated = True
                frep.error = (
                    "file ends at byte %d without DataEnd/Footer (writer killed?)" % pos
                    if not hdr
                    else "file ends inside a record header at byte %d" % pos
                )
                break
            op, length = M.REC_HDR.unpack(hdr)
            if length > size - pos - 9:
                frep.truncated = True
                frep.error = "%s record at byte %d needs %d bytes, only %d left (file cut)" % (
                    M.OP_NAMES.get(op, "op 0x%02x" % op),
                    pos,
                    length,
                    size - pos - 9,
                )
                if op == M.OP_CHUNK and decode is _SALVAGE:
                    out = []
                    ps.chunk_pos = 0
                    _read_chunk(read(size - pos - 9), ps, out, cut=True)
                    frep.salvaged = len(out)
                    if out:
                        yield out
                        pos += 9 + ps.chunk_pos
                break
            if op == M.OP_CHUNK:
                out: List[tuple] = []
                err = _read_chunk(read(length), ps, out)
                if err is None:
                    frep.chunks += 1
                else:
                    frep.bad_chunks += 1
                    if frep.error is None:
                        frep.error = "chunk at byte %d: %s" % (pos, err)
                if out:
                    if sort:
                        out.sort(key=_LOG_TIME)
                    yield out
            elif op == M.OP_MESSAGE:
                body = read(length)
                if length < 22:
                    frep.error = frep.error or "short Message record at byte %d" % pos
                else:
                    cid, seq, lt, pt = M.MSG_BODY.unpack_from(body, 0)
                    ps.seen += 1
                    ps.counts[cid] = ps.counts.get(cid, 0) + 1
                    ps.note_time(lt, lt)
                    target = ps.sel.get(cid)
                    if target is not None:
                        topic, dec = target
                        if dec is None:
                            yield [(topic, lt, pt, body[22:])]
                        elif dec is _SALVAGE:
                            yield [(topic, lt, pt, body[22:], seq)]
                        else:
                            try:
                                yield [(topic, lt, pt, dec(memoryview(body)[22:]))]
                            except CdrError as exc:
                                ps.decode_failed(topic, lt, exc)
            elif op in (M.OP_SCHEMA, M.OP_CHANNEL, M.OP_METADATA):
                body = read(length)
                try:
                    if op == M.OP_SCHEMA:
                        sid, name, enc, text = _parse_schema(body)
                        ps.schemas[sid] = (name, enc, text)
                    elif op == M.OP_CHANNEL:
                        cid, rest = _parse_channel(body)
                        ps.add_channel(cid, rest)
                    else:
                        ps.metadata.append(_parse_metadata(body))
                except (ValueError, struct.error, UnicodeDecodeError) as exc:
                    frep.truncated = True
                    frep.error = "corrupt %s record at byte %d: %s" % (M.OP_NAMES[op], pos, exc)
                    break
            elif op == M.OP_DATA_END:
                data_end = True
                pos += 9 + length
                break
            elif op == M.OP_FOOTER:
                footer = True
                pos += 9 + length
                break
            elif op == 0:
                frep.truncated = True
                frep.error = "invalid record opcode 0x00 at byte %d (corrupt file)" % pos
                break
            else:  # indexes, attachments, unknown records
                f.seek(length, 1)
            pos += 9 + length
    frep.bytes_read = pos
    if (data_end or footer) and not st.has_footer:
        frep.truncated = True
        frep.error = frep.error or "file cut after the data section (summary/footer incomplete)"
    _finish(st, frep, ps)


def _finish(st: _FileState, frep: FileReport, ps: _Pass) -> None:
    frep.messages = ps.seen
    frep.compression = ps.compression
    if st.summary_ok:
        return
    # no summary: keep what the complete pass found
    st.schemas, st.channels, st.counts, st.metadata = (
        ps.schemas,
        ps.channels,
        ps.counts,
        ps.metadata,
    )
    st.start_time, st.end_time = ps.times
    st.scanned = True


def _read_chunk(body, ps: _Pass, out: list, cut: bool = False) -> Optional[str]:
    """Parse one Chunk record body; message tuples go to ``out``; returns an error or None.

    ``cut``: ``body`` is what a cut file holds of the chunk; an uncompressed one gives the
    messages of its complete records (no CRC to check them by)."""
    try:
        start, end, usize, crc = M.CHUNK_HDR.unpack_from(body, 0)
        comp, o = M.read_str(body, 28)
        (clen,) = M.U64.unpack_from(body, o)
        o += 8
    except (ValueError, struct.error, UnicodeDecodeError) as exc:
        return "bad chunk header: %s" % exc
    ps.compression = comp
    if cut:
        if comp:
            return "a cut %s chunk cannot be decompressed" % comp
        clen = usize = min(clen, len(body) - o)
        crc = 0
    if o + clen > len(body):
        return "chunk data (%d bytes) exceeds the record" % clen
    dec = ps.decompressors.get(comp)
    if dec is None:
        try:
            dec = ps.decompressors[comp] = M.make_decompressor(comp)
        except (ImportError, ValueError) as exc:
            return str(exc)
    try:
        raw = dec(body[o : o + clen], usize)
    except Exception as exc:  # noqa: BLE001 - zstd/lz4 errors have library-specific types
        return "%s decompression failed: %s" % (comp or "none", exc)
    if len(raw) != usize:
        return "uncompressed size %d, header says %d" % (len(raw), usize)
    if crc and zlib.crc32(raw) != crc:
        return "CRC mismatch (corrupt chunk)"
    buf = memoryview(raw)
    n = len(raw)
    p = 0
    counts = ps.counts
    count_channels = ps.count_channels
    sel_get = ps.sel.get
    append = out.append
    seen = 0
    try:
        while p < n:
            try:
                op, length, cid, seq, lt, pt = _MSG_HDR(raw, p)
            except struct.error:  # fewer than 31 bytes left: not a message record
                op, length = _REC_HDR(raw, p)
            e = p + 9 + length
            if e > n:
                return "record at chunk offset %d exceeds the chunk" % p
            if op == 5:
                if length < 22:
                    return "short Message record in chunk"
                seen += 1
                if count_channels:
                    counts[cid] = counts.get(cid, 0) + 1
                target = sel_get(cid)
                if target is not None:
                    topic, dec = target
                    if dec is None:
                        append((topic, lt, pt, raw[p + 31 : e]))
                    elif dec is _SALVAGE:
                        append((topic, lt, pt, raw[p + 31 : e], seq))
                    else:
                        try:
                            append((topic, lt, pt, dec(buf[p + 31 : e])))
                        except CdrError as exc:
                            ps.decode_failed(topic, lt, exc)
            elif op == M.OP_SCHEMA:
                sid, name, enc, text = _parse_schema(raw[p + 9 : e])
                ps.schemas[sid] = (name, enc, text)
            elif op == M.OP_CHANNEL:
                ccid, rest = _parse_channel(raw[p + 9 : e])
                ps.add_channel(ccid, rest)
            p = e
    except (ValueError, struct.error, UnicodeDecodeError) as exc:
        return "bad record in chunk at offset %d: %s" % (p, exc)
    finally:
        ps.chunk_pos = o + p
        if seen:
            ps.note_time(start, end)
            ps.seen += seen
    return None
