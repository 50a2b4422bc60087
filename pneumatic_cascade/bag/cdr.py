"""Pure-Python CDR encoders and decoders for the message types of the topic contract.

The wire format of ``rmw_fastrtps`` (Fast CDR 2, XCDR1) in a ROS 2 Jazzy message, a ``raw=True``
subscription or a rosbag2 MCAP file: a 4-byte encapsulation header ``00 01 00 00`` (CDR, little
endian), then the fields in declaration order, each primitive aligned to its size (max 8) relative
to the first byte after the header, zero padding; ``string``: ``uint32`` length with the NUL, the
UTF-8 bytes, the NUL; ``T[]``: ``uint32`` count, then the elements (aligned only if not empty).

Types: JointState, FluidPressure, JointTrajectory (of JointTrajectoryPoint), DiagnosticArray (of
DiagnosticStatus, KeyValue), with Header, Time and Duration inside. Decoded messages are
namedtuples: ``header.stamp`` is one integer-nanosecond ``stamp`` field, ``frame_id`` the last
field, float arrays tuples, a ``Duration`` integer nanoseconds. The high-rate types compile one
:class:`struct.Struct` per shape (string lengths, array sizes), so a message costs one
``unpack_from``. Also: fixed-shape packers (:func:`joint_state_packer`...), node readers
(:func:`read_joint_state`...) and numpy batch layouts (:func:`batch_layout`). No ROS import.
"""

from __future__ import annotations

import struct
from collections import namedtuple
from typing import Any, Callable, Dict, Tuple

__all__ = [
    "CdrError",
    "ENCAPSULATION_CDR_LE",
    "JointState",
    "FluidPressure",
    "JointTrajectory",
    "JointTrajectoryPoint",
    "DiagnosticArray",
    "DiagnosticStatus",
    "KeyValue",
    "encode_joint_state",
    "decode_joint_state",
    "encode_fluid_pressure",
    "decode_fluid_pressure",
    "encode_joint_trajectory",
    "decode_joint_trajectory",
    "encode_diagnostic_array",
    "decode_diagnostic_array",
    "ENCODERS",
    "DECODERS",
    "MESSAGE_CLASSES",
    "encode",
    "decode",
    "make_decoder",
    "stamp_to_ns",
    "ns_to_stamp",
    "joint_state_packer",
    "fluid_pressure_packer",
    "joint_trajectory_point_packer",
    "read_joint_state",
    "read_fluid_pressure",
    "read_reference_points",
    "BatchLayout",
    "batch_layout",
]

#: The encapsulation header rmw_fastrtps writes: representation CDR_LE, options 0.
ENCAPSULATION_CDR_LE = b"\x00\x01\x00\x00"

_NS = 1_000_000_000


class CdrError(ValueError):
    """A buffer is not a valid CDR encoding of the requested type (or a value does not fit)."""


# --------------------------------------------------------------------------------------------
# Decoded message records
# --------------------------------------------------------------------------------------------

JointState = namedtuple(
    "JointState",
    ["stamp", "name", "position", "velocity", "effort", "frame_id"],
    defaults=((), (), (), (), ""),
)
JointState.__doc__ = """sensor_msgs/msg/JointState: ``stamp`` [ns], ``name`` (tuple of str),
``position``/``velocity``/``effort`` (tuples of float), ``frame_id`` (str)."""

FluidPressure = namedtuple(
    "FluidPressure",
    ["stamp", "fluid_pressure", "variance", "frame_id"],
    defaults=(0.0, 0.0, ""),
)
FluidPressure.__doc__ = """sensor_msgs/msg/FluidPressure: ``stamp`` [ns], ``fluid_pressure`` [Pa],
``variance`` [Pa^2], ``frame_id``."""

JointTrajectoryPoint = namedtuple(
    "JointTrajectoryPoint",
    ["positions", "velocities", "accelerations", "effort", "time_from_start"],
    defaults=((), (), (), (), 0),
)
JointTrajectoryPoint.__doc__ = """trajectory_msgs/msg/JointTrajectoryPoint: four float tuples and
``time_from_start`` [ns] (builtin_interfaces/Duration)."""

JointTrajectory = namedtuple(
    "JointTrajectory",
    ["stamp", "joint_names", "points", "frame_id"],
    defaults=((), (), ""),
)
JointTrajectory.__doc__ = """trajectory_msgs/msg/JointTrajectory: ``stamp`` [ns], ``joint_names``
(tuple of str), ``points`` (tuple of :class:`JointTrajectoryPoint`), ``frame_id``."""

KeyValue = namedtuple("KeyValue", ["key", "value"])
KeyValue.__doc__ = "diagnostic_msgs/msg/KeyValue."

DiagnosticStatus = namedtuple(
    "DiagnosticStatus",
    ["level", "name", "message", "hardware_id", "values"],
    defaults=(0, "", "", "", ()),
)
DiagnosticStatus.__doc__ = """diagnostic_msgs/msg/DiagnosticStatus: ``level`` as int (0 OK, 1 WARN,
2 ERROR, 3 STALE), strings, ``values`` (tuple of :class:`KeyValue`)."""

DiagnosticArray = namedtuple("DiagnosticArray", ["stamp", "status", "frame_id"], defaults=((), ""))
DiagnosticArray.__doc__ = """diagnostic_msgs/msg/DiagnosticArray: ``stamp`` [ns], ``status`` (tuple
of :class:`DiagnosticStatus`), ``frame_id``."""


def stamp_to_ns(sec: int, nanosec: int) -> int:
    """builtin_interfaces Time/Duration -> integer nanoseconds."""
    return sec * _NS + nanosec


def ns_to_stamp(ns: int) -> Tuple[int, int]:
    """Integer nanoseconds -> (sec, nanosec) with 0 <= nanosec < 10**9 (as rclpy does)."""
    return divmod(int(ns), _NS)


# --------------------------------------------------------------------------------------------
# Layout compiler: one struct format per message shape
# --------------------------------------------------------------------------------------------


class _Layout:
    """Builds a struct format with explicit CDR padding.

    ``pos`` counts bytes after the encapsulation header (CDR alignment origin); ``n`` counts the
    items the struct produces (decode) or consumes (encode). By default the format starts with the
    encapsulation header; ``start`` instead starts it at that offset (after the header) with no
    header item, in byte order ``order``."""

    __slots__ = ("parts", "pos", "n")

    def __init__(self, encode: bool = False, start: int = None, order: str = "<"):
        if start is None:
            # Item 0 is the representation byte of the header 00 01 00 00 (1 = CDR little
            # endian): encode passes the constant 1, decoders check it.
            self.parts = ["<xBxx"]
            self.pos = 0
            self.n = 1
        else:
            self.parts = [order]
            self.pos = start
            self.n = 0

    def _align(self, size: int) -> None:
        pad = -self.pos % size
        if pad:
            self.parts.append("%dx" % pad)
            self.pos += pad

    def prim(self, code: str, size: int) -> int:
        self._align(size)
        self.parts.append(code)
        self.pos += size
        self.n += 1
        return self.n - 1

    def string(self, length_field: int):
        """A string whose CDR length field is ``length_field`` (bytes incl. NUL; 0 = no bytes)."""
        il = self.prim("I", 4)
        if length_field == 0:
            return il, None
        self.parts.append("%dsx" % (length_field - 1))
        self.pos += length_field
        self.n += 1
        return il, self.n - 1

    def f64s(self, count: int):
        ic = self.prim("I", 4)
        if not count:
            return ic, None
        self._align(8)
        self.parts.append("%dd" % count)
        self.pos += 8 * count
        self.n += count
        return ic, self.n - count

    def compile(self) -> struct.Struct:
        return struct.Struct("".join(self.parts))


_LOCALS_MAX = 48  # up to this many struct items, unpack into local names (faster than t[i])


class _Gen:
    """Expression helper for generated decoders: item ``i`` is local ``v<i>`` or ``t[i]``."""

    def __init__(self, n_items: int):
        self.local = n_items <= _LOCALS_MAX
        self.n = n_items

    def head(self) -> str:
        if self.local:
            return "    %s, = unpack(buf)\n" % ", ".join("v%d" % i for i in range(self.n))
        return "    t = unpack(buf)\n"

    def item(self, i: int) -> str:
        return "v%d" % i if self.local else "t[%d]" % i

    def cond(self, checks) -> str:
        return " or ".join("%s != %d" % (self.item(i), v) for i, v in checks) or "False"

    def string(self, ib, length_field) -> str:
        return "%s.decode()" % self.item(ib) if ib is not None and length_field > 1 else "''"

    def strings(self, items, lengths) -> str:
        if not items:
            return "()"
        return (
            "(" + "".join(self.string(ib, L) + ", " for (_il, ib), L in zip(items, lengths)) + ")"
        )

    def array(self, i0, count) -> str:
        if not count:
            return "()"
        if self.local:
            return "(" + "".join("v%d, " % i for i in range(i0, i0 + count)) + ")"
        return "t[%d:%d]" % (i0, i0 + count)

    def stamp(self, i_sec, i_nsec) -> str:
        return "%s * 1000000000 + %s" % (self.item(i_sec), self.item(i_nsec))


def _exec(src: str, env: Dict[str, Any], name: str) -> Callable:
    exec(compile(src, "<cdr:%s>" % name, "exec"), env)  # noqa: S102 - generated from ints only
    return env[name]


_MAX_SHAPES = 64  # per type and direction; beyond that, shapes are compiled without caching


class _ShapeCache:
    __slots__ = ("compile", "table")

    def __init__(self, compile_fn):
        self.compile = compile_fn
        self.table: Dict[tuple, Callable] = {}

    def get(self, shape):
        fn = self.table.get(shape)
        if fn is None:
            fn = self.compile(shape)
            if len(self.table) < _MAX_SHAPES:
                self.table[shape] = fn
        return fn


# --------------------------------------------------------------------------------------------
# Slow-path walkers: read only the shape fields (lengths, counts), with bounds checks
# --------------------------------------------------------------------------------------------

_U32 = struct.Struct("<I").unpack_from
_I32U32 = struct.Struct("<iI").unpack_from


def _check_header(buf) -> int:
    n = len(buf)
    if n < 4:
        raise CdrError("CDR buffer too short (%d bytes)" % n)
    if buf[0] != 0 or buf[1] != 1:
        raise CdrError(
            "unsupported CDR encapsulation %s (only 00 01 = CDR little endian)"
            % bytes(buf[:2]).hex()
        )
    return n


def _walk_str(buf, off: int, n: int):
    off = (off + 3) & ~3
    if off + 4 > n:
        raise CdrError("CDR buffer ends inside a string length at byte %d" % off)
    (length,) = _U32(buf, off)
    off += 4 + length
    if off > n:
        raise CdrError("CDR string of %d bytes exceeds the buffer" % length)
    if length and buf[off - 1] != 0:
        raise CdrError("CDR string is not NUL-terminated")
    return length, off


def _walk_count(buf, off: int, n: int, min_elem: int):
    off = (off + 3) & ~3
    if off + 4 > n:
        raise CdrError("CDR buffer ends inside a sequence length at byte %d" % off)
    (count,) = _U32(buf, off)
    off += 4
    if count * min_elem > n - off:
        raise CdrError("CDR sequence of %d elements exceeds the buffer" % count)
    return count, off


def _walk_f64s(buf, off: int, n: int):
    count, off = _walk_count(buf, off, n, 8)
    if count:
        off += -(off - 4) % 8
        off += 8 * count
        if off > n:
            raise CdrError("CDR float64 sequence exceeds the buffer")
    return count, off


def _walk_header(buf, n: int):
    if n < 16:
        raise CdrError("CDR buffer too short for a std_msgs/Header (%d bytes)" % n)
    return _walk_str(buf, 12, n)


def _walk_strs(buf, off: int, n: int):
    count, off = _walk_count(buf, off, n, 4)
    lengths = []
    for _ in range(count):
        length, off = _walk_str(buf, off, n)
        lengths.append(length)
    return tuple(lengths), off


def _decode_str(buf, off: int, n: int):
    length, end = _walk_str(buf, off, n)
    start = end - length
    return (bytes(buf[start : end - 1]).decode() if length > 1 else ""), end


def _shape_decoder(cache: _ShapeCache, shape_of: Callable, initial, type_name: str) -> Callable:
    """A decoder that tries the shape of the previous message first, then walks and compiles.

    Each decoder keeps its own "last shape": give every stream its own (:func:`make_decoder`)
    when streams of one type with different shapes interleave (joint_states / valve_command)."""
    fn = cache.get(initial)

    def decode(buf):
        nonlocal fn
        try:
            msg = fn(buf)
            if msg is not None:
                return msg
        except (struct.error, UnicodeDecodeError):
            pass
        new = cache.get(shape_of(buf))
        try:
            msg = new(buf)
        except (struct.error, UnicodeDecodeError) as exc:
            raise CdrError("invalid %s: %s" % (type_name, exc)) from None
        if msg is None:  # pragma: no cover - the walker and the layout disagree
            raise CdrError("invalid %s: inconsistent shape" % type_name)
        fn = new
        return msg

    decode.__name__ = "decode_" + type_name.split("/")[-1]
    decode.__doc__ = (
        "CDR bytes (bytes/bytearray/memoryview, trailing bytes ignored) -> decoded %s." % type_name
    )
    return decode


# --------------------------------------------------------------------------------------------
# sensor_msgs/msg/JointState
# --------------------------------------------------------------------------------------------


def _compile_js_decoder(shape):
    fl, name_lens, n_pos, n_vel, n_eff = shape
    lay = _Layout(encode=False)
    i_sec, i_nsec = lay.prim("i", 4), lay.prim("I", 4)
    i_fl, i_fb = lay.string(fl)
    i_nc = lay.prim("I", 4)
    names = [lay.string(L) for L in name_lens]
    i_pc, i_p = lay.f64s(n_pos)
    i_vc, i_v = lay.f64s(n_vel)
    i_ec, i_e = lay.f64s(n_eff)
    checks = [(0, 1), (i_fl, fl), (i_nc, len(name_lens))]
    checks += [(il, L) for (il, _ib), L in zip(names, name_lens)]
    checks += [(i_pc, n_pos), (i_vc, n_vel), (i_ec, n_eff)]
    g = _Gen(lay.n)
    src = (
        "def dec(buf):\n" + g.head() + "    if %s:\n"
        "        return None\n"
        "    return new(JS, (%s, %s, %s, %s, %s, %s))\n"
    ) % (
        g.cond(checks),
        g.stamp(i_sec, i_nsec),
        g.strings(names, name_lens),
        g.array(i_p, n_pos),
        g.array(i_v, n_vel),
        g.array(i_e, n_eff),
        g.string(i_fb, fl),
    )
    env = {"unpack": lay.compile().unpack_from, "JS": JointState, "new": tuple.__new__}
    return _exec(src, env, "dec")


def _compile_js_encoder(shape):
    fl, name_lens, n_pos, n_vel, n_eff = shape
    lay = _Layout(encode=True)
    args = ["1", "sec", "nsec"]
    lay.prim("i", 4), lay.prim("I", 4)
    lay.string(fl)
    args += [str(fl), "fb"]
    lay.prim("I", 4)
    args.append(str(len(name_lens)))
    for k, L in enumerate(name_lens):
        lay.string(L)
        args += [str(L), "nbs[%d]" % k]
    for count, var in ((n_pos, "pos"), (n_vel, "vel"), (n_eff, "eff")):
        lay.f64s(count)
        args.append(str(count))
        if count:
            args.append("*" + var)
    src = "def enc(sec, nsec, fb, nbs, pos, vel, eff):\n    return pack(%s)\n" % ", ".join(args)
    return _exec(src, {"pack": lay.compile().pack}, "enc")


def _js_shape(buf):
    n = _check_header(buf)
    fl, off = _walk_header(buf, n)
    name_lens, off = _walk_strs(buf, off, n)
    n_pos, off = _walk_f64s(buf, off, n)
    n_vel, off = _walk_f64s(buf, off, n)
    n_eff, off = _walk_f64s(buf, off, n)
    return (fl, name_lens, n_pos, n_vel, n_eff)


_JS_DEC = _ShapeCache(_compile_js_decoder)
_JS_ENC = _ShapeCache(_compile_js_encoder)

#: CDR bytes -> :class:`JointState`.
decode_joint_state = _shape_decoder(
    _JS_DEC, _js_shape, (1, (), 0, 0, 0), "sensor_msgs/msg/JointState"
)


def encode_joint_state(msg) -> bytes:
    """:class:`JointState` (or any 6-sequence in its field order) -> CDR bytes."""
    stamp, name, position, velocity, effort, frame_id = msg
    fb = frame_id.encode()
    nbs = [s.encode() for s in name]
    shape = (
        len(fb) + 1,
        tuple([len(b) + 1 for b in nbs]),
        len(position),
        len(velocity),
        len(effort),
    )
    sec, nsec = divmod(stamp, _NS)
    try:
        return _JS_ENC.get(shape)(sec, nsec, fb, nbs, position, velocity, effort)
    except struct.error as exc:
        raise CdrError("cannot encode sensor_msgs/msg/JointState: %s" % exc) from None


# --------------------------------------------------------------------------------------------
# sensor_msgs/msg/FluidPressure
# --------------------------------------------------------------------------------------------


def _fp_layout(fl: int, encode: bool):
    lay = _Layout(encode)
    i_sec, i_nsec = lay.prim("i", 4), lay.prim("I", 4)
    i_fl, i_fb = lay.string(fl)
    i_p, i_var = lay.prim("d", 8), lay.prim("d", 8)
    return lay, i_sec, i_nsec, i_fl, i_fb, i_p, i_var


def _compile_fp_decoder(fl):
    lay, i_sec, i_nsec, i_fl, i_fb, i_p, i_var = _fp_layout(fl, False)
    g = _Gen(lay.n)
    src = (
        "def dec(buf):\n" + g.head() + "    if %s:\n"
        "        return None\n"
        "    return new(FP, (%s, %s, %s, %s))\n"
    ) % (
        g.cond([(0, 1), (i_fl, fl)]),
        g.stamp(i_sec, i_nsec),
        g.item(i_p),
        g.item(i_var),
        g.string(i_fb, fl),
    )
    env = {"unpack": lay.compile().unpack_from, "FP": FluidPressure, "new": tuple.__new__}
    return _exec(src, env, "dec")


def _compile_fp_encoder(fl):
    lay = _fp_layout(fl, True)[0]
    src = "def enc(sec, nsec, fb, p, var):\n    return pack(1, sec, nsec, %d, fb, p, var)\n" % fl
    return _exec(src, {"pack": lay.compile().pack}, "enc")


def _fp_shape(buf):
    n = _check_header(buf)
    fl, off = _walk_header(buf, n)
    off += -(off - 4) % 8
    if off + 16 > n:
        raise CdrError("invalid sensor_msgs/msg/FluidPressure: buffer too short (%d bytes)" % n)
    return fl


_FP_DEC = _ShapeCache(_compile_fp_decoder)
_FP_ENC = _ShapeCache(_compile_fp_encoder)

#: CDR bytes -> :class:`FluidPressure`.
decode_fluid_pressure = _shape_decoder(_FP_DEC, _fp_shape, 1, "sensor_msgs/msg/FluidPressure")


def encode_fluid_pressure(msg) -> bytes:
    """:class:`FluidPressure` (stamp, fluid_pressure, variance, frame_id) -> CDR bytes."""
    stamp, pressure, variance, frame_id = msg
    fb = frame_id.encode()
    sec, nsec = divmod(stamp, _NS)
    try:
        return _FP_ENC.get(len(fb) + 1)(sec, nsec, fb, pressure, variance)
    except struct.error as exc:
        raise CdrError("cannot encode sensor_msgs/msg/FluidPressure: %s" % exc) from None


# --------------------------------------------------------------------------------------------
# trajectory_msgs/msg/JointTrajectory
# --------------------------------------------------------------------------------------------


def _compile_jt_decoder(shape):
    fl, name_lens, points = shape
    lay = _Layout(encode=False)
    i_sec, i_nsec = lay.prim("i", 4), lay.prim("I", 4)
    i_fl, i_fb = lay.string(fl)
    i_nc = lay.prim("I", 4)
    names = [lay.string(L) for L in name_lens]
    i_ptc = lay.prim("I", 4)
    checks = [(0, 1), (i_fl, fl), (i_nc, len(name_lens))]
    checks += [(il, L) for (il, _ib), L in zip(names, name_lens)]
    checks.append((i_ptc, len(points)))
    point_items = []
    for counts in points:
        arrs = []
        for count in counts:
            ic, i0 = lay.f64s(count)
            checks.append((ic, count))
            arrs.append((i0, count))
        point_items.append((arrs, lay.prim("i", 4), lay.prim("I", 4)))
    g = _Gen(lay.n)
    point_exprs = [
        "new(P, (%s, %s, %s, %s, %s))" % (*(g.array(i0, c) for i0, c in arrs), g.stamp(i_ds, i_dn))
        for arrs, i_ds, i_dn in point_items
    ]
    pts = "(" + "".join(e + ", " for e in point_exprs) + ")" if point_exprs else "()"
    src = (
        "def dec(buf):\n" + g.head() + "    if %s:\n"
        "        return None\n"
        "    return new(JT, (%s, %s, %s, %s))\n"
    ) % (
        g.cond(checks),
        g.stamp(i_sec, i_nsec),
        g.strings(names, name_lens),
        pts,
        g.string(i_fb, fl),
    )
    env = {
        "unpack": lay.compile().unpack_from,
        "JT": JointTrajectory,
        "P": JointTrajectoryPoint,
        "new": tuple.__new__,
    }
    return _exec(src, env, "dec")


def _compile_jt_encoder(shape):
    fl, name_lens, points = shape
    lay = _Layout(encode=True)
    args = ["1", "sec", "nsec"]
    lay.prim("i", 4), lay.prim("I", 4)
    lay.string(fl)
    args += [str(fl), "fb"]
    lay.prim("I", 4)
    args.append(str(len(name_lens)))
    for k, L in enumerate(name_lens):
        lay.string(L)
        args += [str(L), "nbs[%d]" % k]
    lay.prim("I", 4)
    args.append(str(len(points)))
    for j, counts in enumerate(points):
        for f, count in enumerate(counts):
            lay.f64s(count)
            args.append(str(count))
            if count:
                args.append("*pts[%d][%d]" % (j, f))
        lay.prim("i", 4), lay.prim("I", 4)
        args += ["ds[%d][0]" % j, "ds[%d][1]" % j]
    src = "def enc(sec, nsec, fb, nbs, pts, ds):\n    return pack(%s)\n" % ", ".join(args)
    return _exec(src, {"pack": lay.compile().pack}, "enc")


def _jt_shape(buf):
    n = _check_header(buf)
    fl, off = _walk_header(buf, n)
    name_lens, off = _walk_strs(buf, off, n)
    n_points, off = _walk_count(buf, off, n, 24)
    points = []
    for _ in range(n_points):
        counts = []
        for _f in range(4):
            count, off = _walk_f64s(buf, off, n)
            counts.append(count)
        off = ((off + 3) & ~3) + 8
        if off > n:
            raise CdrError("CDR buffer ends inside a JointTrajectoryPoint")
        points.append(tuple(counts))
    return (fl, name_lens, tuple(points))


_JT_DEC = _ShapeCache(_compile_jt_decoder)
_JT_ENC = _ShapeCache(_compile_jt_encoder)

#: CDR bytes -> :class:`JointTrajectory`.
decode_joint_trajectory = _shape_decoder(
    _JT_DEC, _jt_shape, (1, (), ()), "trajectory_msgs/msg/JointTrajectory"
)


def encode_joint_trajectory(msg) -> bytes:
    """:class:`JointTrajectory` (points as :class:`JointTrajectoryPoint` or 5-sequences) -> CDR."""
    stamp, joint_names, points, frame_id = msg
    fb = frame_id.encode()
    nbs = [s.encode() for s in joint_names]
    pts = []
    ds = []
    counts = []
    for p in points:
        positions, velocities, accelerations, effort, tfs = p
        arrs = (positions, velocities, accelerations, effort)
        pts.append(arrs)
        counts.append((len(positions), len(velocities), len(accelerations), len(effort)))
        ds.append(divmod(tfs, _NS))
    shape = (len(fb) + 1, tuple([len(b) + 1 for b in nbs]), tuple(counts))
    sec, nsec = divmod(stamp, _NS)
    try:
        return _JT_ENC.get(shape)(sec, nsec, fb, nbs, pts, ds)
    except struct.error as exc:
        raise CdrError("cannot encode trajectory_msgs/msg/JointTrajectory: %s" % exc) from None


# --------------------------------------------------------------------------------------------
# diagnostic_msgs/msg/DiagnosticArray (about 1 Hz, variable strings: plain walker)
# --------------------------------------------------------------------------------------------


def decode_diagnostic_array(buf) -> DiagnosticArray:
    """CDR bytes -> :class:`DiagnosticArray`."""
    try:
        n = _check_header(buf)
        if n < 16:
            raise CdrError("buffer too short (%d bytes)" % n)
        sec, nsec = _I32U32(buf, 4)
        frame_id, off = _decode_str(buf, 12, n)
        count, off = _walk_count(buf, off, n, 20)
        status = []
        for _ in range(count):
            if off >= n:
                raise CdrError("buffer ends inside a DiagnosticStatus")
            level = buf[off]
            off += 1
            name, off = _decode_str(buf, off, n)
            message, off = _decode_str(buf, off, n)
            hardware_id, off = _decode_str(buf, off, n)
            n_values, off = _walk_count(buf, off, n, 10)
            values = []
            for _v in range(n_values):
                key, off = _decode_str(buf, off, n)
                value, off = _decode_str(buf, off, n)
                values.append(KeyValue(key, value))
            status.append(DiagnosticStatus(level, name, message, hardware_id, tuple(values)))
    except (struct.error, UnicodeDecodeError, CdrError) as exc:
        raise CdrError("invalid diagnostic_msgs/msg/DiagnosticArray: %s" % exc) from None
    return DiagnosticArray(sec * _NS + nsec, tuple(status), frame_id)


_PACK_U32 = struct.Struct("<I").pack


def _put_str(out: bytearray, s: str) -> None:
    b = s.encode()
    out += b"\x00" * (-(len(out) - 4) % 4)
    out += _PACK_U32(len(b) + 1)
    out += b
    out += b"\x00"


def _put_count(out: bytearray, count: int) -> None:
    out += b"\x00" * (-(len(out) - 4) % 4)
    out += _PACK_U32(count)


def encode_diagnostic_array(msg) -> bytes:
    """:class:`DiagnosticArray` (status entries as :class:`DiagnosticStatus` or 5-sequences,
    values as :class:`KeyValue` or (key, value) pairs; level int or 1-byte bytes) -> CDR."""
    stamp, status, frame_id = msg
    sec, nsec = divmod(stamp, _NS)
    out = bytearray(ENCAPSULATION_CDR_LE)
    try:
        out += struct.pack("<iI", sec, nsec)
        _put_str(out, frame_id)
        _put_count(out, len(status))
        for level, name, message, hardware_id, values in status:
            if isinstance(level, (bytes, bytearray)):
                level = level[0]
            out.append(level)
            _put_str(out, name)
            _put_str(out, message)
            _put_str(out, hardware_id)
            _put_count(out, len(values))
            for key, value in values:
                _put_str(out, key)
                _put_str(out, value)
    except (struct.error, ValueError, TypeError) as exc:
        raise CdrError("cannot encode diagnostic_msgs/msg/DiagnosticArray: %s" % exc) from None
    return bytes(out)


# --------------------------------------------------------------------------------------------
# Dispatch by type name
# --------------------------------------------------------------------------------------------

#: ROS type name (``pkg/msg/Type``) -> decoder ``f(buffer) -> namedtuple``.
DECODERS: Dict[str, Callable[[Any], Any]] = {
    "sensor_msgs/msg/JointState": decode_joint_state,
    "sensor_msgs/msg/FluidPressure": decode_fluid_pressure,
    "trajectory_msgs/msg/JointTrajectory": decode_joint_trajectory,
    "diagnostic_msgs/msg/DiagnosticArray": decode_diagnostic_array,
}

#: ROS type name -> encoder ``f(namedtuple) -> bytes``.
ENCODERS: Dict[str, Callable[[Any], bytes]] = {
    "sensor_msgs/msg/JointState": encode_joint_state,
    "sensor_msgs/msg/FluidPressure": encode_fluid_pressure,
    "trajectory_msgs/msg/JointTrajectory": encode_joint_trajectory,
    "diagnostic_msgs/msg/DiagnosticArray": encode_diagnostic_array,
}

#: ROS type name -> namedtuple class of the decoded message.
MESSAGE_CLASSES = {
    "sensor_msgs/msg/JointState": JointState,
    "sensor_msgs/msg/FluidPressure": FluidPressure,
    "trajectory_msgs/msg/JointTrajectory": JointTrajectory,
    "diagnostic_msgs/msg/DiagnosticArray": DiagnosticArray,
}

_BY_CLASS = {cls: ENCODERS[name] for name, cls in MESSAGE_CLASSES.items()}

_FACTORIES = {
    "sensor_msgs/msg/JointState": lambda: _shape_decoder(
        _JS_DEC, _js_shape, (1, (), 0, 0, 0), "sensor_msgs/msg/JointState"
    ),
    "sensor_msgs/msg/FluidPressure": lambda: _shape_decoder(
        _FP_DEC, _fp_shape, 1, "sensor_msgs/msg/FluidPressure"
    ),
    "trajectory_msgs/msg/JointTrajectory": lambda: _shape_decoder(
        _JT_DEC, _jt_shape, (1, (), ()), "trajectory_msgs/msg/JointTrajectory"
    ),
    "diagnostic_msgs/msg/DiagnosticArray": lambda: decode_diagnostic_array,
}


def make_decoder(msg_type: str) -> Callable[[Any], Any]:
    """A new decoder for ``msg_type`` with its own shape memory: use one per stream (topic)."""
    try:
        return _FACTORIES[_normalize(msg_type)]()
    except KeyError:
        raise CdrError(
            "no CDR decoder for %r (have: %s)" % (msg_type, ", ".join(DECODERS))
        ) from None


def _normalize(msg_type: str) -> str:
    parts = msg_type.split("/")
    return "%s/msg/%s" % (parts[0], parts[-1]) if len(parts) == 2 else msg_type


def decode(msg_type: str, buf):
    """Decode ``buf`` as ``msg_type`` (``pkg/msg/Type`` or ``pkg/Type``)."""
    try:
        return DECODERS[_normalize(msg_type)](buf)
    except KeyError:
        raise CdrError(
            "no CDR decoder for %r (have: %s)" % (msg_type, ", ".join(DECODERS))
        ) from None


def encode(msg, msg_type: str = None) -> bytes:
    """Encode a decoded-message namedtuple; ``msg_type`` is needed only for plain tuples."""
    fn = _BY_CLASS.get(type(msg)) if msg_type is None else ENCODERS.get(_normalize(msg_type))
    if fn is None:
        raise CdrError("no CDR encoder for %r" % (msg_type or type(msg).__name__))
    return fn(msg)


# --------------------------------------------------------------------------------------------
# Fixed-shape packers: the publishers of the 1 kHz streams
# --------------------------------------------------------------------------------------------
# A node that publishes one stream keeps one shape (same names, same array sizes) for its whole
# life. A packer compiles that shape once, with the strings as constants, into a function of only
# the varying values: ``pack(sec, nanosec, x0, x1, ...) -> bytes``. rclpy publishes such bytes as
# they are (``Publisher.publish(bytes)`` = ``publish_raw``), which skips rclpy's Python-to-C
# message conversion (cost compared by scripts/bench_publish_cost.py; docs/performance.md).


class _FixedShape:
    """Builds a packer: constants (strings, counts) are baked in, values are parameters."""

    def __init__(self):
        self.lay = _Layout(encode=True)
        self.args = ["1", "sec", "nsec"]
        self.lay.prim("i", 4)
        self.lay.prim("I", 4)
        self.consts: Dict[str, bytes] = {}
        self.values: list = []

    def string(self, s: str) -> None:
        b = s.encode()
        self.lay.string(len(b) + 1)
        name = "c%d" % len(self.consts)
        self.consts[name] = b
        self.args += [str(len(b) + 1), name]

    def strings(self, items) -> None:
        self.lay.prim("I", 4)
        self.args.append(str(len(items)))
        for s in items:
            self.string(s)

    def count(self, n: int) -> None:
        self.lay.prim("I", 4)
        self.args.append(str(n))

    def f64s(self, n: int) -> None:
        self.lay.f64s(n)
        self.args.append(str(n))
        for _ in range(n):
            self.value()

    def value(self, code: str = None) -> None:
        if code is not None:
            self.lay.prim(code, struct.calcsize(code))
        name = "x%d" % len(self.values)
        self.values.append(name)
        self.args.append(name)

    def build(self, fn_name: str) -> Callable:
        params = "".join(", " + v for v in self.values)
        src = "def %s(sec, nsec%s):\n    return pack(%s)\n" % (
            fn_name,
            params,
            ", ".join(self.args),
        )
        env: Dict[str, Any] = {"pack": self.lay.compile().pack}
        env.update(self.consts)
        return _exec(src, env, fn_name)


def joint_state_packer(
    names, n_position: int, n_velocity: int = 0, n_effort: int = 0, frame_id: str = ""
) -> Callable[..., bytes]:
    """``pack(sec, nanosec, *position, *velocity, *effort) -> CDR bytes`` of a
    sensor_msgs/msg/JointState with these ``names`` and array sizes (positional float values,
    ``n_position + n_velocity + n_effort`` of them)."""
    f = _FixedShape()
    f.string(frame_id)
    f.strings(list(names))
    for n in (n_position, n_velocity, n_effort):
        f.f64s(n)
    return f.build("pack_joint_state")


def fluid_pressure_packer(frame_id: str = "") -> Callable[..., bytes]:
    """``pack(sec, nanosec, fluid_pressure_pa, variance_pa2) -> CDR bytes`` of a
    sensor_msgs/msg/FluidPressure."""
    f = _FixedShape()
    f.string(frame_id)
    f.value("d")
    f.value("d")
    return f.build("pack_fluid_pressure")


def joint_trajectory_point_packer(
    joint_names,
    n_positions: int,
    n_velocities: int,
    n_accelerations: int,
    n_effort: int,
    frame_id: str = "",
    n_points: int = 1,
) -> Callable[..., bytes]:
    """``pack(sec, nanosec, *point_0, *point_1, ...) -> CDR bytes`` of a
    trajectory_msgs/msg/JointTrajectory with ``n_points`` points of the same shape; each point's
    arguments are ``*positions, *velocities, *accelerations, *effort, tfs_sec, tfs_nanosec``."""
    f = _FixedShape()
    f.string(frame_id)
    f.strings(list(joint_names))
    f.count(n_points)
    for _ in range(n_points):
        for n in (n_positions, n_velocities, n_accelerations, n_effort):
            f.f64s(n)
        f.value("i")
        f.value("I")
    return f.build("pack_joint_trajectory")


# --------------------------------------------------------------------------------------------
# Node readers: the few fields a 1 kHz node uses, straight from the CDR bytes
# --------------------------------------------------------------------------------------------
# A node's raw subscription hands over CDR bytes; rclpy would deserialise a JointState in tens of
# microseconds, these readers take out the fields used with a few ``unpack_from`` calls and
# allocate nothing beyond the returned tuple (lists for the reference points). They read plain
# CDR in either byte order (00 01 little endian, what Fast DDS sends for ROS 2 types; 00 00 big
# endian); another encapsulation, or a truncated message, raises ``struct.error`` (the nodes treat
# it as a malformed input).


def _unsupported(b):
    raise struct.error(
        "unsupported CDR encapsulation %s (plain CDR only: 0001 little endian, "
        "0000 big endian)" % bytes(b[:2]).hex()
    )


def _node_readers(order: str, representation: int, other):
    """``(read_joint_state, read_fluid_pressure, read_reference_points)`` for byte order
    ``order`` (encapsulation ``00 <representation>``); a buffer with another encapsulation goes to
    the matching function of ``other``."""
    U32 = struct.Struct(order + "I").unpack_from
    STAMP = struct.Struct(order + "iI").unpack_from
    F64 = struct.Struct(order + "d").unpack_from
    NAN = float("nan")
    other_js, other_fp, other_ref = other
    points_1: Dict[tuple, Any] = {}

    # offsets ``r`` count from the end of the 4-byte header (CDR alignment origin): byte r + 4
    def after_string(b, r: int) -> int:
        r = (r + 3) & -4
        return r + 4 + U32(b, r + 4)[0]

    def after_strings(b, r: int) -> int:
        r = (r + 3) & -4
        n = U32(b, r + 4)[0]
        r += 4
        for _ in range(n):
            r = (r + 3) & -4
            r += 4 + U32(b, r + 4)[0]
        return r

    def f64_seq(b, r: int):
        """(count, first element or nan, offset after the sequence)."""
        r = (r + 3) & -4
        n = U32(b, r + 4)[0]
        r += 4
        if n == 0:
            return 0, NAN, r
        r = (r + 7) & -8
        return n, F64(b, r + 4)[0], r + 8 * n

    def read_joint_state(b):
        """CDR of sensor_msgs/JointState -> ``(stamp_ns, n_position, position[0], n_velocity,
        velocity[0])`` (nan for an empty array)."""
        if b[1] != representation or b[0]:
            return other_js(b)
        sec, nsec = STAMP(b, 4)
        r = after_strings(b, after_string(b, 8))
        npos, pos0, r = f64_seq(b, r)
        nvel, vel0, r = f64_seq(b, r)
        return sec * 1_000_000_000 + nsec, npos, pos0, nvel, vel0

    def read_fluid_pressure(b):
        """CDR of sensor_msgs/FluidPressure -> ``(stamp_ns, fluid_pressure)``."""
        if b[1] != representation or b[0]:
            return other_fp(b)
        sec, nsec = STAMP(b, 4)
        r = (after_string(b, 8) + 7) & -8
        return sec * 1_000_000_000 + nsec, F64(b, r + 4)[0]

    def one_value_points(r: int, npts: int, length: int):
        """``unpack_from`` bound to byte ``r + 4`` for ``npts`` points of one value per field, or
        False if such points do not end the message exactly at ``length``. Per point the tuple
        holds (1, y, 1, v, 1, a, 1, j, sec, nsec)."""
        lay = _Layout(start=r, order=order)
        for _ in range(npts):
            for _f in range(4):
                lay.f64s(1)
            lay.prim("i", 4)
            lay.prim("I", 4)
        if lay.pos + 4 != length:
            return False
        unpack, off = lay.compile().unpack_from, r + 4
        return lambda b: unpack(b, off)

    def read_reference_points(b):
        """CDR of trajectory_msgs/JointTrajectory -> ``(stamp_ns, t_ns, y_d, v_d, a_d, j_d)``: the
        message stamp and, per point, its time ``t_ns[i] = stamp + (time_from_start[i] -
        time_from_start[0])`` [ns] (the topic contract: point 0 applies at the stamp) and its
        values (lists; nan for a missing field; the jerk is ``effort[0]`` by the contract). No
        points: empty lists."""
        if b[1] != representation or b[0]:
            return other_ref(b)
        sec, nsec = STAMP(b, 4)
        stamp = sec * 1_000_000_000 + nsec
        r = after_strings(b, after_string(b, 8))
        r = (r + 3) & -4
        npts = U32(b, r + 4)[0]
        r += 4
        if npts > 1:
            # the trajectory node's shape (one value per field and point): one unpack call,
            # cached per (length, offset, points); about 10x faster than the walk below
            key = (len(b), r, npts)
            unpack = points_1.get(key)
            if unpack is None:
                unpack = one_value_points(r, npts, len(b))
                if len(points_1) < _MAX_SHAPES:
                    points_1[key] = unpack
            if unpack:
                v = unpack(b)
                if (v[0::10] + v[2::10] + v[4::10] + v[6::10]).count(1) == 4 * npts:
                    base = stamp - (v[8] * 1_000_000_000 + v[9])
                    return (
                        stamp,
                        [base + ts * 1_000_000_000 + tns for ts, tns in zip(v[8::10], v[9::10])],
                        list(v[1::10]),
                        list(v[3::10]),
                        list(v[5::10]),
                        list(v[7::10]),
                    )
        t, yd, vd, ad, jd = [], [], [], [], []
        tfs0 = 0
        for i in range(npts):
            _, y, r = f64_seq(b, r)
            _, v, r = f64_seq(b, r)
            _, a, r = f64_seq(b, r)
            _, j, r = f64_seq(b, r)
            r = (r + 3) & -4
            ts, tns = STAMP(b, r + 4)
            r += 8
            tfs = ts * 1_000_000_000 + tns
            if i == 0:
                tfs0 = tfs
            t.append(stamp + tfs - tfs0)
            yd.append(y)
            vd.append(v)
            ad.append(a)
            jd.append(j)
        return stamp, t, yd, vd, ad, jd

    return read_joint_state, read_fluid_pressure, read_reference_points


_BIG_ENDIAN_READERS = _node_readers(">", 0, (_unsupported, _unsupported, _unsupported))
read_joint_state, read_fluid_pressure, read_reference_points = _node_readers(
    "<", 1, _BIG_ENDIAN_READERS
)


# --------------------------------------------------------------------------------------------
# Batch layouts: many messages of one shape decoded at once with numpy
# --------------------------------------------------------------------------------------------


class BatchLayout:
    """Where every field of one message shape lies, to decode many messages of that shape at once.

    Messages of one topic and one byte length are usually of one shape (same names, same array
    sizes): their concatenation is then one numpy structured array (:meth:`records`). The layout
    comes from one sample message (:func:`batch_layout`); :meth:`valid` tells which messages
    really share it (encapsulation, every string length and sequence count, the bytes of the name
    strings), so a message of another shape is never mis-read. Little-endian CDR only (numpy)."""

    def __init__(self, msg_type: str, size: int):
        self.msg_type = msg_type
        self.size = size
        self.frame_id = ""
        #: ``name`` (JointState) or ``joint_names`` (JointTrajectory) of the sample
        self.names: Tuple[str, ...] = ()
        #: JointTrajectory points (0 for the other types)
        self.n_points = 0
        self._enc = 0
        self._fields: Dict[str, Tuple[Any, int]] = {}
        self._checks: list = []
        self._counts: Dict[Tuple[int, str], int] = {}
        self._fixed = None
        self._dtype = None

    def _field(self, name: str, fmt, off: int) -> None:
        self._fields[name] = (fmt, off)

    def _array(self, point: int, name: str, off: int, count: int) -> None:
        self._counts[(point, name)] = count
        if count:
            self._field("%d.%s" % (point, name), ("<f8", (count,)), off)

    @property
    def dtype(self):
        """numpy structured dtype of one whole message."""
        if self._dtype is None:
            import numpy as np

            names = list(self._fields)
            self._dtype = np.dtype(
                {
                    "names": names,
                    "formats": [self._fields[k][0] for k in names],
                    "offsets": [self._fields[k][1] for k in names],
                    "itemsize": self.size,
                }
            )
        return self._dtype

    def records(self, buf):
        """The messages concatenated in ``buf`` (each ``size`` bytes) as a structured array."""
        import numpy as np

        return np.frombuffer(buf, dtype=self.dtype)

    def valid(self, rec, buf):
        """Boolean array: which records of ``records(buf)`` have this layout's shape."""
        import numpy as np

        ok = rec["_enc"] == self._enc
        for name, value in self._checks:
            ok &= rec[name] == value
        if self._fixed is not None:
            lo, hi, ref = self._fixed
            raw = np.frombuffer(buf, np.uint8).reshape(len(rec), self.size)
            ok &= (raw[:, lo:hi] == ref).all(axis=1)
        return ok

    def stamp_ns(self, rec):
        """``header.stamp`` [ns] as int64."""
        import numpy as np

        return rec["_sec"].astype(np.int64) * _NS + rec["_nsec"]

    def count(self, field: str, point: int = 0) -> int:
        """Element count of float64 sequence ``field`` (of JointTrajectory point ``point``)."""
        return self._counts.get((point, field), 0)

    def values(self, rec, field: str, i: int = 0, point: int = 0):
        """Element ``i`` of float64 field ``field`` (``position``, ``fluid_pressure``,
        ``accelerations`` of point ``point``...) of every record, or None where the sequence has
        no element ``i``."""
        if i >= self.count(field, point):
            return None
        return rec["%d.%s" % (point, field)][:, i]

    def time_from_start_ns(self, rec, point: int):
        """``time_from_start`` [ns] of JointTrajectory point ``point`` as int64."""
        import numpy as np

        return rec["%d._tfs_sec" % point].astype(np.int64) * _NS + rec["%d._tfs_nsec" % point]


def _offset_str(buf, off: int, n: int):
    """(length-field offset, length, offset after) of a string at ``off``."""
    lf = (off + 3) & ~3
    length, end = _walk_str(buf, off, n)
    return lf, length, end


def _offset_f64s(buf, off: int, n: int):
    """(count-field offset, data offset, count, offset after) of a float64 sequence at ``off``."""
    cf = (off + 3) & ~3
    count, end = _walk_f64s(buf, off, n)
    return cf, end - 8 * count, count, end


def batch_layout(msg_type: str, sample) -> BatchLayout:
    """The :class:`BatchLayout` of the shape of ``sample`` (CDR bytes of ``msg_type``: JointState,
    FluidPressure or JointTrajectory). Raises :class:`CdrError` if ``sample`` does not parse."""
    import numpy as np

    msg_type = _normalize(msg_type)
    n = _check_header(sample)
    lay = BatchLayout(msg_type, n)
    lay._enc = _U32(sample, 0)[0]
    lay._field("_enc", "<u4", 0)
    lay._field("_sec", "<i4", 4)
    lay._field("_nsec", "<u4", 8)
    checks = []
    fl, off = _walk_header(sample, n)
    checks.append((12, fl))
    lay.frame_id = bytes(sample[16 : 15 + fl]).decode("utf-8", "replace") if fl > 1 else ""

    def names(off):
        start = off
        cf = (off + 3) & ~3
        count, off = _walk_count(sample, off, n, 4)
        checks.append((cf, count))
        out = []
        for _ in range(count):
            lf, length, off = _offset_str(sample, off, n)
            checks.append((lf, length))
            out.append(
                bytes(sample[lf + 4 : lf + 3 + length]).decode("utf-8", "replace")
                if length > 1
                else ""
            )
        lay._fixed = (start, off, np.frombuffer(bytes(sample), np.uint8)[start:off].copy())
        return tuple(out), off

    def f64s(point, name, off):
        cf, data, count, off = _offset_f64s(sample, off, n)
        checks.append((cf, count))
        lay._array(point, name, data, count)
        return off

    if msg_type == "sensor_msgs/msg/JointState":
        lay.names, off = names(off)
        for name in ("position", "velocity", "effort"):
            off = f64s(0, name, off)
    elif msg_type == "sensor_msgs/msg/FluidPressure":
        off += -(off - 4) % 8
        if off + 16 > n:
            raise CdrError("invalid sensor_msgs/msg/FluidPressure: buffer too short (%d bytes)" % n)
        lay._array(0, "fluid_pressure", off, 1)
        lay._array(0, "variance", off + 8, 1)
    elif msg_type == "trajectory_msgs/msg/JointTrajectory":
        lay.names, off = names(off)
        cf = (off + 3) & ~3
        lay.n_points, off = _walk_count(sample, off, n, 24)
        checks.append((cf, lay.n_points))
        for k in range(lay.n_points):
            for name in ("positions", "velocities", "accelerations", "effort"):
                off = f64s(k, name, off)
            off = (off + 3) & ~3
            if off + 8 > n:
                raise CdrError("CDR buffer ends inside a JointTrajectoryPoint")
            lay._field("%d._tfs_sec" % k, "<i4", off)
            lay._field("%d._tfs_nsec" % k, "<u4", off + 4)
            off += 8
    else:
        raise CdrError("no batch layout for %r" % msg_type)
    for i, (o, v) in enumerate(checks):
        lay._field("_c%d" % i, "<u4", o)
        lay._checks.append(("_c%d" % i, v))
    return lay
