"""Repair a bag whose writer was killed: rewrite it as a complete MCAP (``bag repair``).

A killed recorder leaves an MCAP file without summary and footer, and a bag directory without
``metadata.yaml``, which ``rosbags`` and ``ros2 bag`` refuse. :func:`repair_bag` reads the file with
:mod:`.reader` (every intact chunk, and the complete messages of an uncompressed chunk cut at the
end) and writes it again with :class:`.writer.BagWriter`: the same schemas, channels (topic, type,
QoS, type hash), metadata records, messages (times and sequence numbers) and chunk compression, and
what a clean close writes: rosbag2 metadata record, summary, statistics, chunk indexes, footer and,
for a bag directory, ``metadata.yaml`` from the same channels.

In place (default) the repaired file is written in a hidden directory beside the original, fsynced
and renamed over it; the original stays as ``<file>.orig`` (a replaced ``metadata.yaml`` as
``metadata.yaml.orig``). With ``out`` the input is left alone. A complete file is not rewritten; in
a bag directory without ``metadata.yaml`` that one is written from the file's rosbag2 record.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Union

import yaml

from .errors import BagError
from .reader import Bag, open_bag
from .writer import LIBRARY, BagWriter, write_metadata_yaml

__all__ = ["repair_bag", "RepairResult", "ORIG_SUFFIX"]

#: Suffix of the original file (and metadata.yaml) kept by an in-place repair.
ORIG_SUFFIX = ".orig"
_ROSBAG2_RECORD = "rosbag2"


@dataclass
class RepairResult:
    """What :func:`repair_bag` found and did."""

    path: Path
    #: the MCAP file that was read
    source: Path
    #: the file was complete: nothing rewritten
    complete: bool = False
    #: the repaired MCAP file (None if none was written)
    output: Optional[Path] = None
    #: metadata.yaml written (None if none)
    metadata_yaml: Optional[Path] = None
    #: where the original was kept (in-place repair)
    kept: List[Path] = field(default_factory=list)
    #: messages written per topic (every channel, also those without messages)
    messages: Dict[str, int] = field(default_factory=dict)
    #: of those, from the chunk cut at the end of the file
    salvaged: int = 0
    #: damaged chunks skipped (CRC, decompression)
    bad_chunks: int = 0
    #: messages on channels first defined inside the cut tail (no topic to write them under)
    dropped: int = 0
    bytes_total: int = 0
    #: end of the last record recovered; the bytes after it are lost
    bytes_recovered: int = 0
    #: what was wrong with the file (the reader's diagnosis)
    problem: Optional[str] = None
    note: Optional[str] = None

    @property
    def bytes_lost(self) -> int:
        return self.bytes_total - self.bytes_recovered

    def lines(self) -> List[str]:
        """Human-readable summary, one item per line."""
        if self.complete:
            out = [
                f"{self.source}: complete ({sum(self.messages.values())} messages, summary and "
                f"footer intact), left untouched"
            ]
            if self.metadata_yaml is not None:
                out.append(
                    f"metadata.yaml written from the file's rosbag2 record: {self.metadata_yaml}"
                )
            if self.note:
                out.append(self.note)
            return out
        out = [f"{self.source}: {self.problem}"]
        total = sum(self.messages.values())
        extra = f" ({self.salvaged} of them from the cut last chunk)" if self.salvaged else ""
        out.append(f"recovered {total} messages on {len(self.messages)} topics{extra}:")
        width = max((len(t) for t in self.messages), default=0)
        out += [f"  {t:<{width}}  {n}" for t, n in self.messages.items()]
        if self.bytes_lost:
            out.append(f"lost: the last {self.bytes_lost} of {self.bytes_total} bytes (cut tail)")
        else:
            out.append("lost: nothing of the file (it ends at a record boundary)")
        if self.bad_chunks:
            out.append(f"lost: {self.bad_chunks} damaged chunk(s) skipped with their messages")
        if self.dropped:
            out.append(f"lost: {self.dropped} messages on channels defined only in the cut tail")
        out.append(f"repaired: {self.output}")
        if self.metadata_yaml is not None:
            out.append(f"metadata.yaml: {self.metadata_yaml}")
        for p in self.kept:
            out.append(f"original kept as {p}")
        return out


def repair_bag(
    path: Union[str, os.PathLike], out: Union[str, os.PathLike, None] = None
) -> RepairResult:
    """Repair the bag at ``path`` (bag directory of one .mcap file, or a bare .mcap file).

    ``out``: write the repaired bag there (a path ending in ``.mcap``: a bare file, else a bag
    directory with metadata.yaml) instead of in place. Raises :class:`BagError` for what is not
    an MCAP bag, a bag of several files, an existing ``out`` or ``.orig``."""
    path = Path(path)
    bag = open_bag(path)
    if len(bag.files) != 1:
        raise BagError(
            f"{path}: a bag of {len(bag.files)} .mcap files; repair one file at a time "
            f"(bag repair {bag.files[0]})"
        )
    src = bag.files[0]
    rep = bag.report
    frep = rep.files[0]
    res = RepairResult(
        path=path,
        source=src,
        bytes_total=frep.bytes_total,
        bytes_recovered=frep.bytes_read,
        bad_chunks=frep.bad_chunks,
        problem=frep.error,
    )
    if bag.has_summary and rep.ok:
        res.complete = True
        res.messages = bag.message_counts
        if out is None and bag.is_dir and not (path / "metadata.yaml").exists():
            _metadata_from_record(bag, src, res)
        return res
    if frep.bytes_total < 8:
        raise BagError(f"{src}: nothing to recover ({frep.error})")
    out_path = None if out is None else Path(out)
    if out_path is not None and out_path.exists():
        raise BagError(f"{out_path} exists already; choose another output path")
    if out_path is None:
        _repair_in_place(bag, src, res)
    else:
        _repair_to(bag, out_path, res)
    return res


# ----------------------------------------------------------------------------- steps


def _copy(bag: Bag, writer: BagWriter, res: RepairResult) -> None:
    """Topics, metadata records and every recoverable message of ``bag`` into ``writer``."""
    for name, t in bag.topics.items():
        if t.message_encoding != "cdr" or t.schema_encoding not in ("ros2msg", ""):
            raise BagError(
                f"{res.source}: topic {name} has message encoding {t.message_encoding!r}, "
                f"schema encoding {t.schema_encoding!r}; repair writes rosbag2 (cdr, "
                f"ros2msg) bags only"
            )
        writer.add_topic(
            name, t.msg_type, t.qos, schema_text=t.schema or None, type_hash=t.type_hash
        )
        res.messages[name] = 0
    for name, values in bag.metadata_records:
        if name != _ROSBAG2_RECORD:  # the writer writes its own on close
            writer.write_metadata(values, name=name)
    counts = res.messages
    write = writer.write
    for batch in bag._salvage_batches():
        for topic, log_time, publish_time, data, sequence in batch:
            if topic not in counts:
                res.dropped += 1
                continue
            write(topic, data, log_time, publish_time, sequence)
            counts[topic] += 1
    frep = bag.report.files[0]
    res.salvaged = frep.salvaged
    res.bytes_recovered = frep.bytes_read
    res.bad_chunks = frep.bad_chunks
    res.problem = frep.error or res.problem


def _writer(bag: Bag, dest: Path, bag_dir: bool) -> BagWriter:
    comp = bag.report.files[0].compression or "none"
    distro = bag.metadata.get(_ROSBAG2_RECORD, {}).get("ROS_DISTRO")
    return BagWriter(
        dest, compression=comp, bag_dir=bag_dir, ros_distro=distro, library=bag.library or LIBRARY
    )


def _write(bag: Bag, writer: BagWriter, res: RepairResult) -> None:
    """Copy, close, and check that the new file reads back complete with every message."""
    try:
        _copy(bag, writer, res)
    finally:
        writer.close()
    check = open_bag(writer.file_path)
    if not check.has_summary or check.message_counts != res.messages:
        raise BagError(f"{writer.file_path}: the repaired file does not read back as written")


def _repair_to(bag: Bag, out: Path, res: RepairResult) -> None:
    bag_dir = out.suffix != ".mcap"
    try:
        w = _writer(bag, out, bag_dir)
        _write(bag, w, res)
    except BaseException as exc:
        if bag_dir:
            shutil.rmtree(out, ignore_errors=True)
        elif out.exists():
            out.unlink()
        if isinstance(exc, OSError) and not isinstance(exc, (FileNotFoundError, PermissionError)):
            raise BagError(f"{out}: cannot write the repaired bag: {exc}") from None
        raise
    res.output = w.file_path
    res.metadata_yaml = w.metadata_path


def _repair_in_place(bag: Bag, src: Path, res: RepairResult) -> None:
    kept = src.with_name(src.name + ORIG_SUFFIX)
    meta = src.parent / "metadata.yaml" if bag.is_dir else None
    meta_kept = None
    if meta is not None and meta.exists():
        meta_kept = meta.with_name(meta.name + ORIG_SUFFIX)
    for p in (kept, meta_kept):
        if p is not None and p.exists():
            raise BagError(
                f"{p} exists already (from an earlier repair?); move it away or use --out"
            )
    tmpdir = Path(tempfile.mkdtemp(prefix=f".{src.name}.repair-", dir=src.parent))
    try:
        w = _writer(bag, tmpdir / src.name, False)  # the final name: the rosbag2 record lists it
        _write(bag, w, res)
        _fsync(w.file_path)
        try:
            os.link(src, kept)  # the original name is never missing
        except OSError:
            os.rename(src, kept)
        os.replace(w.file_path, src)
        res.kept.append(kept)
        if meta is not None:
            if meta_kept is not None:
                os.replace(meta, meta_kept)
                res.kept.append(meta_kept)
            write_metadata_yaml(meta, w.bag_info)
            res.metadata_yaml = meta
        _fsync(src.parent)
    except OSError as exc:
        raise BagError(f"{src}: cannot write the repaired bag: {exc}") from None
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
    res.output = src


def _metadata_from_record(bag: Bag, src: Path, res: RepairResult) -> None:
    """A complete file in a directory without metadata.yaml: write it from the rosbag2 record."""
    text = bag.metadata.get(_ROSBAG2_RECORD, {}).get("serialized_metadata")
    try:
        info = yaml.safe_load(text) if text else None
        names = [Path(p).name for p in info["relative_file_paths"]]
    except (yaml.YAMLError, KeyError, TypeError):
        info, names = None, []
    if names != [src.name]:
        res.note = "no metadata.yaml written: the file has no rosbag2 metadata record naming it"
        return
    meta = src.parent / "metadata.yaml"
    write_metadata_yaml(meta, info)
    res.metadata_yaml = meta


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
