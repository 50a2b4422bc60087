"""Read one bag into numpy columns, streaming and with bounded memory (no ROS import).

:func:`load_run` opens a bag with :func:`pneumatic_cascade.bag.open_bag` (any rosbag2 MCAP bag,
directory or bare ``.mcap``, chunks compressed or not), maps the contract topics
(:mod:`pneumatic_cascade.core.topics`) to the bag's topic names (namespace / remapping) and reads
each of their messages once, chunk by chunk, into per-stream numpy columns (:class:`Stream`).

Fast path: the messages of one topic and one byte length in a chunk are read with one structured
``np.frombuffer`` (:func:`pneumatic_cascade.bag.cdr.batch_layout`); each is checked against that
layout, and a group with another shape goes through the per-message decoder. Columns are
preallocated from the summary's message counts, so memory is a few float64 per message.

Units: stamps and log times are integer nanoseconds (``int64``); values SI (m, m/s, Pa, V, ...).
"""

from __future__ import annotations

import json
import os
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from ..bag import BagError, cdr, open_bag
from ..core import topics as T

__all__ = [
    "AnalysisError",
    "Stream",
    "RunData",
    "load_run",
    "opened_bag",
    "resolve_topics",
    "parse_remaps",
    "find_config",
    "require_streams",
    "STREAMS",
]


class AnalysisError(BagError):
    """A bag cannot be analysed as asked (ambiguous namespace, bad remapping...): a user error."""


#: Contract streams the analysis reads: key (contract name) -> kind of extraction.
STREAMS = {
    T.JOINT_STATES.name: "motion",
    T.CHAMBER1_PRESSURE.name: "pressure",
    T.CHAMBER2_PRESSURE.name: "pressure",
    T.REFERENCE.name: "reference",
    T.VALVE_COMMAND.name: "command",
    T.CONTROLLER_STATE.name: "state",
    T.DIAGNOSTICS.name: "diagnostics",
}

_CONTRACT = {t.name: t for t in T.ALL_TOPICS}

#: messages of one stream read per vectorized pass (bounds the raw bytes held: ~0.5 MB per stream)
_BLOCK = 4096
_LOG, _PUB, _DATA = itemgetter(1), itemgetter(2), itemgetter(3)


# ------------------------------------------------------------------------------- topic names


def parse_remaps(items: Iterable[str]) -> List[Tuple[str, str]]:
    """``["old=new", ...]`` (also ``old:=new``, the ROS spelling) -> list of pairs."""
    out = []
    for text in items or ():
        sep = ":=" if ":=" in text else "="
        if sep not in text:
            raise AnalysisError("--remap %r must look like contract_topic=bag_topic" % text)
        old, new = (s.strip() for s in text.split(sep, 1))
        if not old or not new:
            raise AnalysisError("--remap %r must look like contract_topic=bag_topic" % text)
        out.append((old, new))
    return out


def _join(ns: str, name: str) -> str:
    ns = "/" + ns.strip("/") if ns.strip("/") else ""
    return ns + "/" + name.lstrip("/")


def resolve_topics(
    bag_topics: Iterable[str],
    namespace: Optional[str] = None,
    remaps: Sequence[Tuple[str, str]] = (),
) -> Tuple[Dict[str, str], List[str]]:
    """Map contract topic names to the bag's topic names.

    A relative contract name ``joint_states`` matches ``/joint_states`` or ``joint_states`` (ROS
    bags store fully qualified names, our offline bags relative ones); with ``namespace`` ``/axis2``
    it matches ``/axis2/joint_states``. Without ``namespace``, if no contract topic is found at the
    root but they all sit under one namespace, that namespace is used (noted); several namespaces
    are an error. ``remaps`` ``(contract_name, bag_name)`` override single topics (a relative
    ``bag_name`` is taken inside the namespace). Returns ``({contract: bag_name}, notes)``."""
    names = set(bag_topics)
    notes: List[str] = []
    remap = {}
    for old, new in remaps:
        key = old.strip()
        if key.lstrip("/") in _CONTRACT:
            key = key.lstrip("/")
        elif key not in _CONTRACT:
            raise AnalysisError(
                "--remap %s=%s: %r is not a contract topic (%s)"
                % (old, new, old, ", ".join(_CONTRACT))
            )
        remap[key] = new

    def lookup(ns: str) -> Dict[str, str]:
        found = {}
        for c in STREAMS:
            if c in remap:
                new = remap[c]
                cands = [new] if new.startswith("/") else [_join(ns, new), new]
            elif c.startswith("/"):
                cands = [c, c.lstrip("/")]
            else:
                full = _join(ns, c)
                cands = [full, full.lstrip("/")]
            for cand in cands:
                if cand in names:
                    found[c] = cand
                    break
        return found

    ns = namespace or ""
    found = lookup(ns)
    relative = [c for c in STREAMS if not c.startswith("/")]
    if namespace is None and not any(c in found for c in relative):
        prefixes = set()
        for name in names:
            for c in relative:
                if name.endswith("/" + c) and len(name) > len(c) + 1:
                    prefix = name[: -len(c) - 1]
                    if prefix.strip("/"):
                        prefixes.add("/" + prefix.strip("/"))
        if len(prefixes) == 1:
            ns = prefixes.pop()
            found = lookup(ns)
            notes.append(
                "no contract topic at the root: using the namespace %s found in the bag" % ns
            )
        elif len(prefixes) > 1:
            raise AnalysisError(
                "the bag holds the contract topics under several namespaces (%s): "
                "choose one with --namespace" % ", ".join(sorted(prefixes))
            )
    for c, new in remap.items():
        if c not in found:
            raise AnalysisError(
                "--remap %s=%s: the bag has no topic %s (it has: %s)"
                % (c, new, new, ", ".join(sorted(names)) or "none")
            )
    return found, notes


# ------------------------------------------------------------------------------- config record


def _flatten(prefix: str, tree: Any, out: Dict[str, Any]) -> None:
    if isinstance(tree, dict):
        for k, v in tree.items():
            _flatten("%s.%s" % (prefix, k) if prefix else str(k), v, out)
    else:
        out[prefix] = tree


def _decode_value(v: str) -> Any:
    try:
        return json.loads(v)
    except ValueError:
        return v


def _as_flat(values: Dict[str, Any], keys) -> Optional[Dict[str, Any]]:
    """A flat ``section.field`` dict from a metadata record (flat keys, or one key holding the
    params as JSON/YAML: nested sections or a ROS params file)."""
    flat = {k: v for k, v in values.items() if k in keys}
    if len(flat) >= 5:
        return flat
    for k, v in values.items():
        tree = v
        if isinstance(v, str) and len(v) > 20:
            try:
                from ..core.config import yaml_load

                tree = yaml_load(v)
            except Exception:  # noqa: BLE001 - not YAML: not a config
                continue
        if not isinstance(tree, dict):
            continue
        if all(isinstance(b, dict) and "ros__parameters" in b for b in tree.values()) and tree:
            merged: Dict[str, Any] = {}
            for body in tree.values():
                _flatten("", body["ros__parameters"], merged)
            tree = merged
        cand: Dict[str, Any] = {}
        _flatten("", tree, cand)
        cand = {kk: vv for kk, vv in cand.items() if kk in keys}
        if len(cand) >= 5:
            return cand
    return None


def find_config(records: Sequence[Tuple[str, Dict[str, str]]]):
    """Find the run configuration in the bag's MCAP metadata records.

    Accepts ``simulate --bag``'s record ``pneumatic_cascade`` (flat ``section.field`` keys, JSON
    values) and a recorder's record holding the flat keys or one key with the params as JSON/YAML
    (nested sections or a ROS params file). Returns ``(AxisConfig or None, flat dict or None,
    record name or None, other keys of that record (where/how it was recorded), notes)``."""
    from ..core.config import ConfigError, from_flat, schema

    keys = set(schema())
    notes: List[str] = []
    for name, raw in reversed(list(records)):
        if name == "rosbag2":
            continue
        values = {k: _decode_value(v) for k, v in raw.items()}
        flat = _as_flat(values, keys)
        if flat is None:
            continue
        info = {
            k: v
            for k, v in values.items()
            if k not in keys and not (isinstance(v, str) and len(v) > 400)
        }
        try:
            cfg = from_flat(flat)
        except ConfigError as exc:
            notes.append(
                "metadata record %r: config not valid (%s); gains shown as recorded" % (name, exc)
            )
            cfg = None
        return cfg, flat, name, info, notes
    return None, None, None, {}, notes


# ------------------------------------------------------------------------------- columns


class _Col:
    """A growable float64/int64 column (preallocated; doubles when full)."""

    __slots__ = ("a", "n")

    def __init__(self, cap: int, dtype, fill_n: int = 0):
        self.a = np.empty(max(int(cap), fill_n, 16), dtype)
        self.n = 0
        if fill_n:
            self.extend(np.full(fill_n, np.nan))

    def extend(self, x) -> None:
        k = len(x)
        need = self.n + k
        if need > len(self.a):
            new = np.empty(max(need, 2 * len(self.a)), self.a.dtype)
            new[: self.n] = self.a[: self.n]
            self.a = new
        self.a[self.n : need] = x
        self.n = need

    def get(self) -> np.ndarray:
        return self.a[: self.n]


@dataclass
class Stream:
    """One contract stream of a bag as columns (sorted by stamp, log and publish times alongside).

    ``stamp_ns``: ``header.stamp`` [ns]; ``log_ns``: the recorder's receive (log) time [ns];
    ``pub_ns``: the bag's publish time [ns] (the DDS source timestamp where the recorder stored
    one, else the log time);
    ``cols``: value columns in SI units; for ``joint_states`` ``y`` [m], ``v`` [m/s], ``f`` [N];
    pressures ``p`` [Pa]; ``reference`` ``yd`` [m], ``vd`` [m/s], ``ad`` [m/s²], ``jd`` [m/s³],
    ``tfs`` [s] (time_from_start); ``valve_command`` ``u`` [V]; ``controller/state`` one column per
    signal name (:data:`pneumatic_cascade.core.controller.SIGNAL_NAMES`); ``/diagnostics`` none (the
    decoded messages are :attr:`RunData.diagnostics`). Missing values are NaN."""

    key: str
    topic: str
    msg_type: str
    stamp_ns: np.ndarray
    log_ns: np.ndarray
    cols: Dict[str, np.ndarray]
    #: messages of other types or undecodable ones (not in the columns)
    skipped: int = 0
    #: ``reference`` only: every point of every message (``stamp_ns``, ``log_ns``, ``pub_ns``,
    #: ``msg``, ``point`` and the value columns) in message then point order. The stream rows
    #: above keep one time line: each message's points before the next message's point 0.
    points: Optional[Dict[str, np.ndarray]] = None
    pub_ns: Optional[np.ndarray] = None

    def __len__(self) -> int:
        return len(self.stamp_ns)

    def col(self, name: str) -> Optional[np.ndarray]:
        return self.cols.get(name)


class _Builder:
    """Collects one stream; :meth:`add` takes the raw messages of one chunk."""

    def __init__(self, key: str, topic: str, msg_type: str, cap: int):
        self.key, self.topic, self.msg_type = key, topic, msg_type
        self.kind = STREAMS[key]
        self.cap = cap
        self.stamp = _Col(cap, np.int64)
        self.log = _Col(cap, np.int64)
        self.pub = _Col(cap, np.int64)
        self.cols: Dict[str, _Col] = {}
        self.layouts: Dict[int, Optional[cdr.BatchLayout]] = {}
        self.decoder = None
        self.skipped = 0
        self.decode_errors = 0
        self.decode_error: Optional[str] = None
        self.fast = 0
        self.slow = 0
        self.diag: List[Any] = []
        self.n_msgs = 0  # reference messages seen (their ``msg`` column)
        if msg_type != _CONTRACT[key].msg_type:
            self.kind = "other"

    # -- storing
    def _store(self, stamps, logs, pubs, values: Dict[str, np.ndarray]) -> None:
        n0 = self.stamp.n
        for name, arr in values.items():
            c = self.cols.get(name)
            if c is None:
                c = self.cols[name] = _Col(self.cap, np.float64, fill_n=n0)
            c.extend(arr)
        k = len(stamps)
        for name, c in self.cols.items():
            if name not in values:
                c.extend(np.full(k, np.nan))
        self.stamp.extend(stamps)
        self.log.extend(logs)
        self.pub.extend(pubs)

    # -- one chunk
    def add(self, lts: Sequence[int], pts: Sequence[int], datas: Sequence[bytes]) -> None:
        """Take the messages of this stream from one chunk: log and publish times [ns], raw CDR."""
        if self.kind == "other":
            self.skipped += len(datas)
            return
        if self.kind == "diagnostics":
            self._add_slow(lts, pts, datas)
            return
        lens = list(map(len, datas))
        if min(lens) == max(lens):
            self._add_group(lens[0], lts, pts, datas)
            return
        groups: Dict[int, List[int]] = {}
        for i, L in enumerate(lens):
            groups.setdefault(L, []).append(i)
        for L, idx in groups.items():
            self._add_group(
                L, [lts[i] for i in idx], [pts[i] for i in idx], [datas[i] for i in idx]
            )

    def _add_group(self, length: int, lts, pts, datas) -> None:
        """Messages of one byte length: one vectorised read (:func:`cdr.batch_layout` of the first
        message) if all of them have its shape, else the per-message decoder."""
        lay = self.layouts.get(length, False)
        if lay is False:
            try:
                lay = cdr.batch_layout(self.msg_type, datas[0])
            except cdr.CdrError:
                lay = None
            self.layouts[length] = lay
        n = len(datas)
        if lay is None or n < 4:
            self._add_slow(lts, pts, datas)
            return
        buf = b"".join(datas)
        rec = lay.records(buf)
        if not lay.valid(rec, buf).all():
            self._add_slow(lts, pts, datas)
            return
        self.fast += n
        stamps = lay.stamp_ns(rec)
        logs, pubs = np.array(lts, np.int64), np.array(pts, np.int64)

        def col(field, i, point=0):
            v = lay.values(rec, field, i, point)
            return np.full(n, np.nan) if v is None else v

        if self.kind == "motion":
            j = _index(lay.names, T.AXIS_JOINT)
            self._store(
                stamps,
                logs,
                pubs,
                {"y": col("position", j), "v": col("velocity", j), "f": col("effort", j)},
            )
        elif self.kind == "command":
            self._store(stamps, logs, pubs, {"u": col("position", _index(lay.names, "valve"))})
        elif self.kind == "state":
            self._store(
                stamps,
                logs,
                pubs,
                {
                    name: lay.values(rec, "position", i)
                    for i, name in enumerate(lay.names)
                    if name and i < lay.count("position")
                },
            )
        elif self.kind == "pressure":
            self._store(stamps, logs, pubs, {"p": col("fluid_pressure", 0)})
        elif lay.n_points == 0:  # a reference without points: one row of NaN at its stamp
            msg = np.arange(self.n_msgs, self.n_msgs + n, dtype=np.float64)
            self.n_msgs += n
            values = {c: np.full(n, np.nan) for c in ("yd", "vd", "ad", "jd", "tfs")}
            values["msg"], values["point"] = msg, np.zeros(n)
            self._store(stamps, logs, pubs, values)
        else:  # reference: point k applies at stamp + tfs_k - tfs_0
            j = _index(lay.names, T.AXIS_JOINT)
            msg = np.arange(self.n_msgs, self.n_msgs + n, dtype=np.float64)
            self.n_msgs += n
            tfs0 = lay.time_from_start_ns(rec, 0)
            for k in range(lay.n_points):
                tfs = tfs0 if k == 0 else lay.time_from_start_ns(rec, k)
                values = {
                    c: col(f, j, k)
                    for c, f in (
                        ("yd", "positions"),
                        ("vd", "velocities"),
                        ("ad", "accelerations"),
                        ("jd", "effort"),
                    )
                }
                values["tfs"] = tfs * 1e-9  # as the decoder: ns * 1e-9
                values["msg"], values["point"] = msg, np.full(n, float(k))
                self._store(stamps if k == 0 else stamps + (tfs - tfs0), logs, pubs, values)

    def _add_slow(self, lts, pts, datas) -> None:
        if self.decoder is None:
            self.decoder = cdr.make_decoder(self.msg_type)
        dec = self.decoder
        stamps, logs, pubs, rows = [], [], [], []
        for lt, pt, data in zip(lts, pts, datas):
            try:
                d = dec(memoryview(data))
            except cdr.CdrError as exc:
                self.decode_errors += 1
                if self.decode_error is None:
                    self.decode_error = "%s at log time %d: %s" % (self.topic, lt, exc)
                continue
            if self.kind == "diagnostics":
                # kept whole (strings), and as a row without value columns: the stream's length
                # is its message count like every other stream's
                self.diag.append((lt, d))
                stamps.append(d.stamp)
                logs.append(lt)
                pubs.append(pt)
                rows.append({})
                continue
            if self.kind == "reference":
                for k, (stamp, row) in enumerate(_reference_rows(d)):
                    row["msg"], row["point"] = float(self.n_msgs), float(k)
                    stamps.append(stamp)
                    logs.append(lt)
                    pubs.append(pt)
                    rows.append(row)
                self.n_msgs += 1
                continue
            stamps.append(d.stamp)
            logs.append(lt)
            pubs.append(pt)
            rows.append(_values_of(self.kind, d))
        self.slow += len(datas)
        if not stamps:
            return
        names = []
        for r in rows:
            for k in r:
                if k not in names:
                    names.append(k)
        values = {k: np.array([r.get(k, np.nan) for r in rows], dtype=np.float64) for k in names}
        self._store(
            np.array(stamps, np.int64), np.array(logs, np.int64), np.array(pubs, np.int64), values
        )

    def finish(self) -> Stream:
        stamp, log, pub = self.stamp.get(), self.log.get(), self.pub.get()
        cols = {k: c.get() for k, c in self.cols.items()}
        points = None
        if "point" in cols and stamp.size:
            stamp, log, pub, cols, points = _trim_batches(stamp, log, pub, cols)
        if stamp.size > 1 and np.any(np.diff(stamp) < 0):
            order = np.argsort(stamp, kind="stable")
            stamp, log, pub = stamp[order], log[order], pub[order]
            cols = {k: v[order] for k, v in cols.items()}
        # views of the preallocated buffers (no copy: the capacity came from the message counts)
        return Stream(
            self.key,
            self.topic,
            self.msg_type,
            stamp,
            log,
            cols,
            self.skipped + self.decode_errors,
            points,
            pub,
        )


def _index(names, name: str) -> int:
    """Index of ``name`` in ``names`` (the joint / signal names), 0 if absent."""
    return names.index(name) if name in names else 0


def _trim_batches(stamp, log, pub, cols):
    """The rows of a batched reference (every point of every message) -> the stream rows (each
    message's points before the next message's point 0, plus every point 0: one time line) and the
    full table (:attr:`Stream.points`, in message then point order)."""
    msg = cols["msg"].astype(np.int64)
    order = np.lexsort((cols["point"], msg))
    full = {k: v[order] for k, v in cols.items()}
    full["stamp_ns"], full["log_ns"], full["pub_ns"] = stamp[order], log[order], pub[order]
    m = msg[order]
    first = full["point"] == 0
    firsts = full["stamp_ns"][first]  # point-0 stamp per message (message order)
    by_time = np.sort(firsts)
    # the first point-0 stamp after each row's message start: rows at or beyond it are superseded
    nxt_i = np.searchsorted(by_time, firsts, side="right")
    nxt = np.where(
        nxt_i < by_time.size, by_time[np.minimum(nxt_i, by_time.size - 1)], np.iinfo(np.int64).max
    )
    starts = np.flatnonzero(first)
    limit = nxt[np.searchsorted(starts, np.arange(m.size), side="right") - 1]
    keep = first | (full["stamp_ns"] < limit)
    out = {k: v[keep] for k, v in full.items() if k not in ("stamp_ns", "log_ns", "pub_ns")}
    return full["stamp_ns"][keep], full["log_ns"][keep], full["pub_ns"][keep], out, full


def _first(seq, i=0):
    return float(seq[i]) if len(seq) > i else np.nan


def _reference_rows(d) -> List[Tuple[int, Dict[str, float]]]:
    """(stamp [ns], column values) of every point of a decoded reference message (one row of NaN
    at the message stamp if it has none). Point i applies at stamp + tfs_i - tfs_0."""
    if not d.points:
        return [(d.stamp, {"yd": np.nan, "vd": np.nan, "ad": np.nan, "jd": np.nan, "tfs": np.nan})]
    j = d.joint_names.index(T.AXIS_JOINT) if T.AXIS_JOINT in d.joint_names else 0
    tfs0 = d.points[0].time_from_start
    return [
        (
            d.stamp + p.time_from_start - tfs0,
            {
                "yd": _first(p.positions, j),
                "vd": _first(p.velocities, j),
                "ad": _first(p.accelerations, j),
                "jd": _first(p.effort, j),
                "tfs": p.time_from_start * 1e-9,
            },
        )
        for p in d.points
    ]


def _values_of(kind: str, d) -> Dict[str, float]:
    """Column values of one decoded message (the slow path; same meaning as the fast path)."""
    if kind == "motion":
        j = d.name.index(T.AXIS_JOINT) if T.AXIS_JOINT in d.name else 0
        return {"y": _first(d.position, j), "v": _first(d.velocity, j), "f": _first(d.effort, j)}
    if kind == "pressure":
        return {"p": float(d.fluid_pressure)}
    if kind == "reference":
        return _reference_rows(d)[0][1]
    if kind == "command":
        j = d.name.index("valve") if "valve" in d.name else 0
        return {"u": _first(d.position, j)}
    if kind == "state":
        return {n: float(x) for n, x in zip(d.name, d.position)}
    return {}


# ------------------------------------------------------------------------------- opening


def _zstd_decompressor():
    """f(bytes) -> bytes for one zstd frame (with or without the content size in its header)."""
    from ..bag._mcap import _zstd_module

    kind, mod = _zstd_module()
    if mod is None:
        raise AnalysisError("rosbag2 zstd compression needs the 'zstandard' package")
    if kind == "zstandard":
        dctx = mod.ZstdDecompressor()
        raw = lambda data: dctx.decompressobj().decompress(data)  # noqa: E731
    else:
        raw = mod.decompress

    def decompress(data):
        try:
            return raw(data)
        except Exception:  # noqa: BLE001 - a damaged payload: counted as undecodable later
            return b""

    return decompress


@contextmanager
def opened_bag(path):
    """Open a bag for reading; yields ``(Bag, rosbag2 metadata or None, payload decompressor or
    None, notes)``.

    Besides what :func:`pneumatic_cascade.bag.open_bag` reads, this accepts rosbag2-level zstd
    compression (``ros2 bag record --compression-mode file|message --compression-format zstd``):
    ``file`` mode files are decompressed, streaming, into a temporary folder (removed afterwards;
    it needs the uncompressed size on disk, no memory); ``message`` mode yields a decompressor for
    every message payload."""
    import shutil
    import tempfile

    import yaml

    p = Path(path)
    meta = p / "metadata.yaml" if p.is_dir() else None
    info = None
    if meta is not None and meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
        except Exception:  # noqa: BLE001 - let open_bag report an unreadable metadata.yaml
            info = None
    mode = str((info or {}).get("compression_mode") or "").lower()
    if mode in ("", "none") or info.get("storage_identifier") != "mcap":
        yield open_bag(p), None, None, []
        return
    fmt = str(info.get("compression_format") or "").lower()
    if fmt != "zstd":
        raise AnalysisError(
            "%s: rosbag2 compression format %r is not supported (only zstd)" % (p, fmt)
        )
    names = [Path(n).name for n in info.get("relative_file_paths") or []]
    missing = [n for n in names if not (p / n).is_file()]
    if missing or not names:
        raise AnalysisError(
            "%s: files listed in metadata.yaml are missing: %s"
            % (p, ", ".join(missing) or "none listed")
        )
    tmp = Path(tempfile.mkdtemp(prefix="pneumatic-cascade-bag-"))
    try:
        decomp = _zstd_decompressor()
        notes = []
        for i, n in enumerate(names):
            target = tmp / ("%06d_%s" % (i, n[:-5] if n.endswith(".zstd") else n))
            if not target.name.endswith(".mcap"):
                target = target.with_name(target.name + ".mcap")
            if mode == "file" and n.endswith(".zstd"):
                from ..bag._mcap import _zstd_module

                kind, mod = _zstd_module()
                with open(p / n, "rb") as src, open(target, "wb") as dst:
                    if kind == "zstandard":
                        mod.ZstdDecompressor().copy_stream(src, dst)
                    else:
                        dst.write(mod.decompress(src.read()))
            else:
                os.symlink((p / n).resolve(), target)
        if mode == "file":
            notes.append("rosbag2 file compression (zstd): decompressed into a temporary folder")
            yield open_bag(tmp), info, None, notes
        else:
            notes.append("rosbag2 message compression (zstd): every payload decompressed")
            yield open_bag(tmp), info, decomp, notes
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


# ------------------------------------------------------------------------------- the run


@dataclass
class RunData:
    """Everything :func:`load_run` read from one bag."""

    path: str
    label: str
    #: contract name -> :class:`Stream` (only the streams the bag has)
    streams: Dict[str, Stream]
    #: contract name -> bag topic name
    topic_map: Dict[str, str]
    config: Any = None  # AxisConfig or None
    config_flat: Optional[Dict[str, Any]] = None
    config_record: Optional[str] = None
    recording: Dict[str, Any] = field(default_factory=dict)
    library: str = ""
    profile: str = ""
    files: List[str] = field(default_factory=list)
    bytes_total: int = 0
    #: topic -> (type, message count in the summary / a scan)
    bag_topics: Dict[str, Tuple[str, int]] = field(default_factory=dict)
    bag_metadata: Optional[Dict[str, Any]] = None
    #: every file had an intact summary (so bag_topics counts are what was written)
    has_summary: bool = False
    report: Any = None  # pneumatic_cascade.bag.ReadReport
    diagnostics: List[Any] = field(default_factory=list)
    notes: List[str] = field(default_factory=list)
    read_seconds: float = 0.0
    messages_read: int = 0
    fast_decoded: int = 0
    decode_errors: int = 0

    def stream(self, key: str) -> Optional[Stream]:
        s = self.streams.get(key)
        return s if s is not None and len(s) else None

    @property
    def mass_kg(self) -> Optional[float]:
        return None if self.config is None else self.config.plant.mass_kg


class _Progress:
    def __init__(self, total: int, label: str, stream):
        self.total, self.label, self.stream = max(total, 1), label, stream
        self.done = 0
        self.next = 0.1
        self.t0 = time.perf_counter()

    def __call__(self, n: int) -> None:
        self.done += n
        frac = self.done / self.total
        if frac >= self.next:
            self.next = (int(frac * 10) + 1) / 10.0
            rate = self.done / max(time.perf_counter() - self.t0, 1e-9)
            print(
                "  reading %s: %3d %% (%d msgs, %.0f msgs/s)"
                % (self.label, min(100, int(frac * 100)), self.done, rate),
                file=self.stream,
                flush=True,
            )


def load_run(
    path,
    *,
    namespace: Optional[str] = None,
    remaps: Sequence[Tuple[str, str]] = (),
    label: Optional[str] = None,
    streams: Optional[Iterable[str]] = None,
    progress: Optional[bool] = None,
    progress_stream=None,
) -> RunData:
    """Read the contract streams of the bag at ``path`` into a :class:`RunData`.

    ``streams`` restricts to some contract names (default all of :data:`STREAMS`). ``progress``:
    True prints a progress line every 10 % to ``progress_stream`` (stderr), None does so for bags
    of more than 300 000 messages. A damaged or cut bag is read as far as it goes (see
    ``RunData.report``); a file that is not an MCAP bag raises :class:`BagError`."""
    t_start = time.perf_counter()
    with opened_bag(path) as (bag, info, decomp, open_notes):
        run = _load(bag, path, namespace, remaps, label, streams, progress, progress_stream, decomp)
        if info is not None:
            run.bag_metadata = info
            p = Path(path)
            run.files = [str(p / Path(n).name) for n in info.get("relative_file_paths") or []]
            run.bytes_total = sum(os.path.getsize(f) for f in run.files)
        run.notes[:0] = open_notes
    run.read_seconds = time.perf_counter() - t_start
    return run


def _load(
    bag, path, namespace, remaps, label, streams, progress, progress_stream, decomp
) -> RunData:
    infos = bag.topics
    topic_map, notes = resolve_topics(infos, namespace, remaps)
    if not topic_map:
        raise AnalysisError(
            "%s: no topic of the contract found%s (the bag has: %s); use --namespace "
            "or --remap"
            % (
                path,
                " under the namespace %s" % namespace if namespace else "",
                ", ".join(sorted(infos)) or "no topics",
            )
        )
    if streams is not None:
        want = set(streams)
        topic_map = {k: v for k, v in topic_map.items() if k in want}
    builders: Dict[str, _Builder] = {}
    for key, name in topic_map.items():
        info = infos[name]
        b = builders[name] = _Builder(key, name, info.msg_type, info.message_count)
        if b.kind == "other":
            notes.append(
                "%s has type %s, not %s as the contract says: ignored"
                % (name, info.msg_type, _CONTRACT[key].msg_type)
            )
    total = sum(infos[n].message_count for n in builders)
    if progress is None:
        progress = total > 300_000
    prog = _Progress(total, Path(path).name, progress_stream or sys.stderr) if progress else None
    n_read = 0
    # messages wait per stream until a block of _BLOCK is full, then one vectorized pass reads it
    pend: Dict[str, list] = {n: [] for n in builders}
    for batch in bag.iter_chunks(topics=list(builders)):
        for m in batch:
            pend[m[0]].append(m)
        n_read += len(batch)
        for name, lst in pend.items():
            if len(lst) >= _BLOCK:
                datas = list(map(_DATA, lst))
                builders[name].add(
                    list(map(_LOG, lst)),
                    list(map(_PUB, lst)),
                    datas if decomp is None else list(map(decomp, datas)),
                )
                lst.clear()
        if prog is not None:
            prog(len(batch))
    for name, lst in pend.items():
        if lst:
            datas = list(map(_DATA, lst))
            builders[name].add(
                list(map(_LOG, lst)),
                list(map(_PUB, lst)),
                datas if decomp is None else list(map(decomp, datas)),
            )
    report = bag.report
    cfg, flat, rec_name, info, cnotes = find_config(bag.metadata_records)
    notes += cnotes + list(bag.warnings)
    run = RunData(
        path=str(path),
        label=label or "",
        streams={b.key: b.finish() for b in builders.values()},
        topic_map=topic_map,
        config=cfg,
        config_flat=flat,
        config_record=rec_name,
        recording=info,
        library=bag.library,
        profile=bag.profile,
        files=[str(f) for f in bag.files],
        bytes_total=sum(os.path.getsize(f) for f in bag.files),
        bag_topics={n: (t.msg_type, t.message_count) for n, t in infos.items()},
        bag_metadata=bag.bag_metadata,
        has_summary=bag.has_summary,
        report=report,
        notes=notes,
    )
    for b in builders.values():
        run.fast_decoded += b.fast
        run.decode_errors += b.decode_errors
        if b.decode_error:
            run.notes.append("undecodable message: " + b.decode_error)
        run.diagnostics += b.diag
    run.messages_read = n_read
    if not run.label:
        run.label = default_label(run)
    return run


def require_streams(run: "RunData", topics, action: str, error=None) -> list:
    """The streams of ``run`` for the contract ``topics`` (Topic objects), in order; a missing one
    raises ``error`` (default :class:`AnalysisError`): "<bag>: cannot <action>, the bag has no
    <topics>"."""
    streams = [run.stream(t.name) for t in topics]
    missing = [t.name for t, s in zip(topics, streams) if s is None]
    if missing:
        raise (error or AnalysisError)(
            "%s: cannot %s, the bag has no %s" % (run.path, action, ", ".join(missing))
        )
    return streams


def compensation_label(cfg) -> str:
    """What the controller of ``cfg`` compensates from its identified model (``model``
    section): e.g. ``friction lugre + inertia``, or ``no compensation``."""
    m = cfg.model
    parts = []
    if m.friction_compensation != "none":
        parts.append("friction " + m.friction_compensation)
    if m.mass_feedforward and m.mass_kg > 0.0:
        parts.append("inertia")
    if m.valve_map == "identified":
        parts.append("valve map")
    return " + ".join(parts) if parts else "no compensation"


def default_label(run: RunData) -> str:
    """``M = 3 kg · name · compensation`` (mass and compensation from the recorded config, name
    of the bag)."""
    name = Path(run.path.rstrip("/")).name
    if name.endswith(".mcap"):
        name = name[:-5]
    if run.config is None:
        return name
    return "M = %g kg · %s · %s" % (run.mass_kg, name, compensation_label(run.config))
