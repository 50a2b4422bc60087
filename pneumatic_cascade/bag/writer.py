"""rosbag2-compatible MCAP writer that takes raw CDR bytes (no ROS import).

The file is what ``ros2 bag record -s mcap`` and ``rosbags`` produce (readable by both, by
``ros2 bag``, ``mcap_ros2`` and Foxglove):

* profile ``ros2``; ``ros2msg`` schemas (:func:`schemas.message_definition`); ``cdr`` messages;
  channel metadata ``offered_qos_profiles`` (:mod:`.qos`) and ``topic_type_hash`` (RIHS01);
* Schema, Channel and Metadata records at once, outside chunks; messages in chunks of about
  ``chunk_size`` bytes (optionally zstd/lz4), each with its MessageIndex records in one ``write``
  on an unbuffered file, so a SIGKILL loses at most the chunk in memory (default 32 KiB: about
  60 ms of the five 1 kHz contract streams);
* :meth:`BagWriter.close`: a ``rosbag2`` Metadata record, DataEnd and a summary with CRC; with
  ``bag_dir=True`` also ``metadata.yaml`` (version 9) whose ``offered_qos_profiles`` are exactly
  the channels' (rosbags returns no messages on a mismatch).
"""

from __future__ import annotations

import json
import os
import zlib
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Union

import yaml

from .. import __version__ as _PKG_VERSION
from . import _mcap as M
from . import qos as _qos
from . import schemas
from .errors import BagError

__all__ = ["BagWriter", "LIBRARY", "BAG_METADATA_VERSION", "write_metadata_yaml"]

#: Header ``library`` string.
LIBRARY = "pneumatic_cascade.bag/%s" % _PKG_VERSION

#: rosbag2 metadata format version written (Jazzy).
BAG_METADATA_VERSION = 9

_MSG_HDR = M.MSG_HDR.pack
_COMPRESSIONS = {"none": "", "": "", None: "", "zstd": "zstd", "lz4": "lz4"}


def write_metadata_yaml(path: Union[str, os.PathLike], info: Mapping[str, Any]) -> None:
    """Write ``metadata.yaml`` holding ``info`` (``rosbag2_bagfile_information``) by rename."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        yaml.safe_dump({"rosbag2_bagfile_information": dict(info)}, f, sort_keys=False)
    os.replace(tmp, path)


class _Channel:
    __slots__ = ("id", "topic", "msg_type", "schema_id", "qos", "type_hash", "count", "index")

    def __init__(self, cid, topic, msg_type, schema_id, qos, type_hash):
        self.id = cid
        self.topic = topic
        self.msg_type = msg_type
        self.schema_id = schema_id
        self.qos = qos
        self.type_hash = type_hash
        self.count = 0
        self.index: List[int] = []  # flat (log_time, offset) pairs of the open chunk


class BagWriter:
    """Write a rosbag2-compatible MCAP file (or bag directory) from raw CDR messages.

    :param path: the ``.mcap`` file, or with ``bag_dir=True`` the bag directory (created; holds
        ``<dirname>_0.mcap`` and, after :meth:`close`, ``metadata.yaml``).
    :param chunk_size: bytes of (uncompressed) messages per chunk; what a crash can lose.
    :param compression: ``'none'``, ``'zstd'`` or ``'lz4'`` chunk compression.
    :param bag_dir: write a rosbag2 bag directory instead of a bare file.
    :param compression_level: zstd/lz4 level (default zstd 3, lz4 0).
    :param overwrite: replace an existing file (or the .mcap/metadata.yaml of a bag directory).
    :param fsync: ``os.fsync`` after every chunk (survives power loss, not only a killed process).
    :param ros_distro: stored in the rosbag2 metadata (default ``$ROS_DISTRO`` or ``jazzy``).

    Topic names are stored as given: pass fully qualified names (``/joint_states``,
    ``/axis2/joint_states``) for a ROS recording, as ``ros2 bag record`` does. Not thread-safe:
    call from one thread (or hold a lock), e.g. from the callbacks of a single-threaded executor.
    """

    def __init__(
        self,
        path: Union[str, os.PathLike],
        chunk_size: int = 32 * 1024,
        compression: Optional[str] = "none",
        bag_dir: bool = False,
        *,
        compression_level: Optional[int] = None,
        overwrite: bool = False,
        fsync: bool = False,
        ros_distro: Optional[str] = None,
        library: str = LIBRARY,
    ):
        if compression not in _COMPRESSIONS:
            raise BagError("unknown compression %r (use 'none', 'zstd' or 'lz4')" % (compression,))
        if int(chunk_size) <= 0:
            raise BagError("chunk_size must be positive, not %r" % (chunk_size,))
        try:
            self._compression, self._compress = M.make_compressor(
                _COMPRESSIONS[compression], compression_level
            )
        except ImportError as exc:
            raise BagError(str(exc)) from None
        self.bag_dir = bool(bag_dir)
        self.path = Path(path)
        if self.bag_dir:
            self.file_path = self.path / ("%s_0.mcap" % self.path.name)
            self.metadata_path: Optional[Path] = self.path / "metadata.yaml"
            if self.path.exists() and not self.path.is_dir():
                raise BagError("%s exists and is not a directory" % self.path)
            if self.path.is_dir() and any(self.path.iterdir()):
                if not overwrite:
                    raise BagError("bag directory %s exists and is not empty" % self.path)
                for old in list(self.path.glob("*.mcap")) + [self.metadata_path]:
                    if old.exists():
                        old.unlink()
            self.path.mkdir(parents=True, exist_ok=True)
        else:
            self.file_path = self.path
            self.metadata_path = None
            if self.path.exists() and not overwrite:
                raise BagError("%s exists already (pass overwrite=True to replace it)" % self.path)
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self._chunk_size = int(chunk_size)
        self._fsync = bool(fsync)
        self._ros_distro = ros_distro or os.environ.get("ROS_DISTRO") or "jazzy"
        self._f = open(self.file_path, "wb", buffering=0)
        self._offset = 0
        self._closed = False
        self._schemas: Dict[str, int] = {}
        self._schema_records: List[bytes] = []
        self._channel_records: List[bytes] = []
        self._channels: List[_Channel] = []
        self._by_topic: Dict[str, _Channel] = {}
        self._metadata_index: List[bytes] = []
        self._chunk_indexes: List[bytes] = []
        self._chunk_count = 0
        self._message_count = 0
        self._flushed = 0
        self._start = None
        self._end = None
        self._new_chunk()
        self._write(M.MAGIC + M.record(M.OP_HEADER, M.pack_str("ros2") + M.pack_str(library)))

    # ------------------------------------------------------------------ topics and metadata

    def add_topic(
        self,
        topic_name: str,
        msg_type: str,
        qos_yaml: Optional[str] = None,
        *,
        schema_text: Optional[str] = None,
        type_hash: Optional[str] = None,
    ) -> int:
        """Register a topic; returns its MCAP channel id (again the same for a repeated call).

        ``msg_type`` is ``pkg/msg/Type``. ``qos_yaml`` is the offered QoS as rosbag2 YAML (either
        form; stored in the v9 form); ``None`` takes the contract's
        (:func:`topics.offered_qos_yaml`) for a contract topic (namespaced names too), else ``''``
        (unknown). ``schema_text``/``type_hash`` override :mod:`.schemas` (needed for types
        without a .msg file)."""
        self._check_open()
        try:
            msg_type = schemas.normalize_type(msg_type)
        except schemas.SchemaError as exc:
            raise BagError(str(exc)) from None
        old = self._by_topic.get(topic_name)
        if old is not None:
            if old.msg_type != msg_type:
                raise BagError(
                    "topic %s already added with type %s, not %s"
                    % (topic_name, old.msg_type, msg_type)
                )
            return old.id
        if qos_yaml is None:
            qos_text = _qos.contract_qos_yaml(topic_name) or ""
        else:
            try:
                qos_text = _qos.to_v9_yaml(qos_yaml)
            except (ValueError, yaml.YAMLError) as exc:
                raise BagError("bad qos_yaml for %s: %s" % (topic_name, exc)) from None
        if type_hash is None:
            type_hash = schemas.type_hash(msg_type)
        schema_id = self._schemas.get(msg_type)
        if schema_id is None:
            if schema_text is None:
                try:
                    schema_text = schemas.message_definition(msg_type)
                except schemas.SchemaError as exc:
                    raise BagError(str(exc)) from None
            schema_id = len(self._schemas) + 1
            data = schema_text.encode("utf-8")
            rec = M.record(
                M.OP_SCHEMA,
                M.U16.pack(schema_id)
                + M.pack_str(msg_type)
                + M.pack_str("ros2msg")
                + M.U32.pack(len(data))
                + data,
            )
            self._schemas[msg_type] = schema_id
            self._schema_records.append(rec)
            self._write(rec)
        cid = len(self._channels) + 1
        if cid > 0xFFFF:
            raise BagError("too many topics")
        ch = _Channel(cid, topic_name, msg_type, schema_id, qos_text, type_hash)
        rec = M.record(
            M.OP_CHANNEL,
            M.U16.pack(cid)
            + M.U16.pack(schema_id)
            + M.pack_str(topic_name)
            + M.pack_str("cdr")
            + M.pack_map({"offered_qos_profiles": qos_text, "topic_type_hash": type_hash}),
        )
        self._channel_records.append(rec)
        self._write(rec)
        self._channels.append(ch)
        self._by_topic[topic_name] = ch
        return cid

    def write_metadata(self, data: Mapping[str, Any], name: str = "pneumatic_cascade") -> None:
        """Write an MCAP Metadata record ``name`` (run config, gains...) right away.

        MCAP metadata values are strings: ``str`` values are stored as they are, anything else as
        JSON (``Bag.metadata_values`` decodes them again)."""
        self._check_open()
        entries = {}
        for k, v in data.items():
            entries[str(k)] = (
                v if isinstance(v, str) else json.dumps(v, sort_keys=True, default=str)
            )
        self._write_metadata_record(name, entries)

    def _write_metadata_record(self, name: str, entries: Mapping[str, str]) -> None:
        rec = M.record(M.OP_METADATA, M.pack_str(name) + M.pack_map(entries))
        self._metadata_index.append(
            M.record(M.OP_METADATA_INDEX, M.QQ.pack(self._offset, len(rec)) + M.pack_str(name))
        )
        self._write(rec)

    # ------------------------------------------------------------------ messages

    def write(
        self,
        topic_name: str,
        cdr_bytes,
        log_time_ns: int,
        publish_time_ns: Optional[int] = None,
        sequence: Optional[int] = None,
    ) -> None:
        """Append one message (raw CDR incl. encapsulation header, e.g. from a ``raw=True``
        subscription). ``log_time_ns``: receive time; ``publish_time_ns`` defaults to it;
        ``sequence`` defaults to a per-topic counter starting at 1."""
        ch = self._by_topic.get(topic_name)
        if ch is None:
            self._check_open()
            raise BagError("topic %r was not added (add_topic first)" % (topic_name,))
        if publish_time_ns is None:
            publish_time_ns = log_time_ns
        if type(cdr_bytes) is not bytes:
            cdr_bytes = bytes(cdr_bytes)
        count = ch.count + 1
        off = self._chunk_len
        try:
            hdr = _MSG_HDR(
                5,
                22 + len(cdr_bytes),
                ch.id,
                (count & 0xFFFFFFFF) if sequence is None else sequence,
                log_time_ns,
                publish_time_ns,
            )
        except Exception as exc:  # noqa: BLE001 - struct.error: negative/huge time, bad sequence
            raise BagError(
                "cannot write message on %s at %r: %s" % (topic_name, log_time_ns, exc)
            ) from None
        ch.count = count
        parts = self._parts
        parts.append(hdr)
        parts.append(cdr_bytes)
        index = ch.index
        if not index:
            self._touched.append(ch)
        index.append(log_time_ns)
        index.append(off)
        self._chunk_len = off + 31 + len(cdr_bytes)
        self._chunk_msgs += 1
        if log_time_ns < self._c_start:
            self._c_start = log_time_ns
        if log_time_ns > self._c_end:
            self._c_end = log_time_ns
        if self._chunk_len >= self._chunk_size:
            self._flush_chunk()

    def flush(self) -> None:
        """Write the open chunk now (a smaller chunk); after this a crash loses nothing so far."""
        self._check_open()
        self._flush_chunk()

    # ------------------------------------------------------------------ state

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def message_count(self) -> int:
        """Messages written so far (including the open chunk)."""
        return self._flushed + self._chunk_msgs

    @property
    def messages_flushed(self) -> int:
        """Messages already in the file (in complete chunks): what survives a SIGKILL now."""
        return self._flushed

    @property
    def bag_info(self) -> Dict[str, Any]:
        """The rosbag2 metadata (metadata.yaml) of the messages in the file so far."""
        return self._bag_info()

    @property
    def chunk_count(self) -> int:
        return self._chunk_count

    @property
    def topics(self) -> Dict[str, str]:
        """Topic name -> message type of the added topics."""
        return {c.topic: c.msg_type for c in self._channels}

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    def __repr__(self) -> str:
        return "BagWriter(%r, %d messages%s)" % (
            str(self.path),
            self.message_count,
            ", closed" if self._closed else "",
        )

    # ------------------------------------------------------------------ internals

    def _check_open(self) -> None:
        if self._closed:
            raise BagError("bag writer for %s is closed" % self.path)

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            n = self._f.write(view)
            if n is None:  # pragma: no cover - non-blocking files only
                continue
            view = view[n:]
        self._offset += len(data)

    def _new_chunk(self) -> None:
        self._parts: List[bytes] = []
        self._touched: List[_Channel] = []
        self._chunk_len = 0
        self._chunk_msgs = 0
        self._c_start = 1 << 64
        self._c_end = -1

    def _flush_chunk(self) -> None:
        if not self._chunk_msgs:
            return
        raw = b"".join(self._parts)
        crc = zlib.crc32(raw)
        data = raw if self._compress is None else self._compress(raw)
        start, end = self._c_start, self._c_end
        head = (
            M.CHUNK_HDR.pack(start, end, len(raw), crc)
            + M.pack_str(self._compression)
            + M.U64.pack(len(data))
        )
        chunk_start = self._offset
        chunk_len = 9 + len(head) + len(data)
        pos = chunk_start + chunk_len
        index_records = []
        index_offsets = []
        for ch in sorted(self._touched, key=lambda c: c.id):
            entries = ch.index
            body = (
                M.U16.pack(ch.id)
                + M.U32.pack(8 * len(entries))
                + b"".join(M.QQ.pack(entries[i], entries[i + 1]) for i in range(0, len(entries), 2))
            )
            rec = M.record(M.OP_MESSAGE_INDEX, body)
            index_offsets.append(M.HQ.pack(ch.id, pos))
            index_records.append(rec)
            pos += len(rec)
            ch.index = []
        index_len = pos - chunk_start - chunk_len
        self._write(
            b"".join(
                [M.REC_HDR.pack(M.OP_CHUNK, len(head) + len(data)), head, data] + index_records
            )
        )
        if self._fsync:
            os.fsync(self._f.fileno())
        offsets = b"".join(index_offsets)
        self._chunk_indexes.append(
            M.record(
                M.OP_CHUNK_INDEX,
                M.QQQQ.pack(start, end, chunk_start, chunk_len)
                + M.U32.pack(len(offsets))
                + offsets
                + M.U64.pack(index_len)
                + M.pack_str(self._compression)
                + M.QQ.pack(len(data), len(raw)),
            )
        )
        self._chunk_count += 1
        self._flushed += self._chunk_msgs
        self._start = start if self._start is None else min(self._start, start)
        self._end = end if self._end is None else max(self._end, end)
        self._new_chunk()

    def _bag_info(self) -> Dict[str, Any]:
        """The ``rosbag2_bagfile_information`` mapping (metadata.yaml, version 9)."""
        start = self._start or 0
        duration = (self._end - self._start) if self._start is not None else 0
        return {
            "version": BAG_METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self._flushed,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": c.topic,
                        "type": c.msg_type,
                        "serialization_format": "cdr",
                        # the very profiles of the channel metadata string
                        "offered_qos_profiles": _qos.parse_profiles(c.qos),
                        "type_description_hash": c.type_hash,
                    },
                    "message_count": c.count,
                }
                for c in self._channels
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file_path.name],
            "files": [
                {
                    "path": self.file_path.name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": self._flushed,
                }
            ],
            "custom_data": {},
            "ros_distro": self._ros_distro,
        }

    def close(self) -> None:
        """Finish the file (last chunk, summary, footer) and, for a bag directory, write
        ``metadata.yaml``. Idempotent; also called by ``with``."""
        if self._closed:
            return
        try:
            self._flush_chunk()
            info = self._bag_info()
            self._write_metadata_record(
                "rosbag2",
                {
                    "serialized_metadata": yaml.safe_dump(info, sort_keys=False),
                    "ROS_DISTRO": self._ros_distro,
                },
            )
            self._write(M.record(M.OP_DATA_END, M.U32.pack(0)))
            self._write_summary()
        finally:
            self._closed = True
            self._by_topic = {}
            self._f.close()
        if self.metadata_path is not None:
            write_metadata_yaml(self.metadata_path, info)

    def _write_summary(self) -> None:
        summary_start = self._offset
        parts: List[bytes] = []
        offsets: List[bytes] = []
        pos = summary_start

        def group(op: int, records: List[bytes]) -> None:
            nonlocal pos
            if not records:
                return
            length = sum(len(r) for r in records)
            parts.extend(records)
            offsets.append(M.record(M.OP_SUMMARY_OFFSET, M.BQQ.pack(op, pos, length)))
            pos += length

        counts = b"".join(M.HQ.pack(c.id, c.count) for c in self._channels if c.count)
        stats = M.record(
            M.OP_STATISTICS,
            M.STATS.pack(
                self._flushed,
                len(self._schemas),
                len(self._channels),
                0,
                len(self._metadata_index),
                self._chunk_count,
                self._start or 0,
                self._end or 0,
            )
            + M.U32.pack(len(counts))
            + counts,
        )
        group(M.OP_SCHEMA, self._schema_records)
        group(M.OP_CHANNEL, self._channel_records)
        group(M.OP_STATISTICS, [stats])
        group(M.OP_CHUNK_INDEX, self._chunk_indexes)
        group(M.OP_METADATA_INDEX, self._metadata_index)
        summary_offset_start = pos
        summary = b"".join(parts + offsets)
        footer_head = M.REC_HDR.pack(M.OP_FOOTER, 20) + M.QQ.pack(
            summary_start, summary_offset_start
        )
        crc = zlib.crc32(footer_head, zlib.crc32(summary))
        self._write(summary + footer_head + M.U32.pack(crc) + M.MAGIC)
