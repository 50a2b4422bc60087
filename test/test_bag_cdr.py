"""CDR encoders/decoders of pneumatic_cascade.bag.cdr against rclpy (rmw_fastrtps) and rosbags.

Byte equality with ``rclpy.serialization.serialize_message``: rclpy leaves alignment padding and the
slack after the message (its buffer is sized by an upper-bound estimate) uninitialised, so those
bytes are masked with an independent layout walk over the rclpy message; every content byte must be
equal, every padding byte of ours zero, and ours exactly as long as the content. No rclpy.init():
serialization needs no node.
"""

import math
import random
import struct
import time

import pytest

from pneumatic_cascade.bag import cdr

NS = 1_000_000_000
WORDS = ["", "axis", "valve", "a", "ab", "abc", "abcd", "chamber1", "αβγ", "Zürich", "x" * 13]


def rand_floats(rng, n):
    return tuple(
        rng.choice([0.0, -0.0, 1.0, -2.5, 1e-300, 1e300, math.pi, rng.uniform(-1e6, 1e6)])
        for _ in range(n)
    )


def rand_stamp(rng):
    return rng.randint(-(2**31), 2**31 - 1) * NS + rng.randint(0, NS - 1)


def rand_joint_state(rng):
    n = rng.randint(0, 4)
    return cdr.JointState(
        rand_stamp(rng),
        tuple(rng.choice(WORDS) for _ in range(n)),
        rand_floats(rng, rng.choice([0, n, rng.randint(0, 5)])),
        rand_floats(rng, rng.choice([0, n, rng.randint(0, 5)])),
        rand_floats(rng, rng.choice([0, n, rng.randint(0, 5)])),
        rng.choice(WORDS),
    )


def rand_fluid_pressure(rng):
    return cdr.FluidPressure(
        rand_stamp(rng), rng.uniform(0, 1e6), rng.uniform(0, 10), rng.choice(WORDS)
    )


def rand_joint_trajectory(rng):
    points = tuple(
        cdr.JointTrajectoryPoint(
            *(rand_floats(rng, rng.randint(0, 3)) for _ in range(4)), rand_stamp(rng)
        )
        for _ in range(rng.randint(0, 3))
    )
    return cdr.JointTrajectory(
        rand_stamp(rng),
        tuple(rng.choice(WORDS) for _ in range(rng.randint(0, 3))),
        points,
        rng.choice(WORDS),
    )


def rand_diagnostic_array(rng):
    status = tuple(
        cdr.DiagnosticStatus(
            rng.randint(0, 3),
            rng.choice(WORDS),
            rng.choice(WORDS),
            rng.choice(WORDS),
            tuple(
                cdr.KeyValue(rng.choice(WORDS), rng.choice(WORDS)) for _ in range(rng.randint(0, 3))
            ),
        )
        for _ in range(rng.randint(0, 3))
    )
    return cdr.DiagnosticArray(rand_stamp(rng), status, rng.choice(WORDS))


GENERATORS = {
    "sensor_msgs/msg/JointState": rand_joint_state,
    "sensor_msgs/msg/FluidPressure": rand_fluid_pressure,
    "trajectory_msgs/msg/JointTrajectory": rand_joint_trajectory,
    "diagnostic_msgs/msg/DiagnosticArray": rand_diagnostic_array,
}


def cases(n=60, seed=1):
    rng = random.Random(seed)
    out = []
    for msg_type, gen in GENERATORS.items():
        out += [(msg_type, gen(rng)) for _ in range(n)]
    return out


# ------------------------------------------------------------------ rclpy conversion + oracle


def to_rclpy(msg_type, m):
    from builtin_interfaces.msg import Duration, Time
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from sensor_msgs.msg import FluidPressure, JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    def header(obj, stamp, frame_id):
        sec, nsec = divmod(stamp, NS)
        obj.header.stamp = Time(sec=sec, nanosec=nsec)
        obj.header.frame_id = frame_id
        return obj

    if msg_type == "sensor_msgs/msg/JointState":
        r = header(JointState(), m.stamp, m.frame_id)
        r.name, r.position, r.velocity, r.effort = (
            list(m.name),
            list(m.position),
            list(m.velocity),
            list(m.effort),
        )
    elif msg_type == "sensor_msgs/msg/FluidPressure":
        r = header(FluidPressure(), m.stamp, m.frame_id)
        r.fluid_pressure, r.variance = m.fluid_pressure, m.variance
    elif msg_type == "trajectory_msgs/msg/JointTrajectory":
        r = header(JointTrajectory(), m.stamp, m.frame_id)
        r.joint_names = list(m.joint_names)
        for p in m.points:
            sec, nsec = divmod(p.time_from_start, NS)
            r.points.append(
                JointTrajectoryPoint(
                    positions=list(p.positions),
                    velocities=list(p.velocities),
                    accelerations=list(p.accelerations),
                    effort=list(p.effort),
                    time_from_start=Duration(sec=sec, nanosec=nsec),
                )
            )
    else:
        r = header(DiagnosticArray(), m.stamp, m.frame_id)
        for s in m.status:
            r.status.append(
                DiagnosticStatus(
                    level=bytes([s.level]),
                    name=s.name,
                    message=s.message,
                    hardware_id=s.hardware_id,
                    values=[KeyValue(key=k, value=v) for k, v in s.values],
                )
            )
    return r


class Oracle:
    """Content/padding mask of the CDR encoding of an rclpy message (independent walk)."""

    def __init__(self):
        self.mask = [True] * 4  # encapsulation header

    def pad(self, a):
        while (len(self.mask) - 4) % a:
            self.mask.append(False)

    def prim(self, size):
        self.pad(size)
        self.mask += [True] * size

    def string(self, s):
        self.prim(4)
        self.mask += [True] * (len(s.encode()) + 1)

    def f64s(self, arr):
        self.prim(4)
        if len(arr):
            self.pad(8)
            self.mask += [True] * (8 * len(arr))

    def header(self, h):
        self.prim(4), self.prim(4)
        self.string(h.frame_id)


def oracle_mask(msg_type, r):
    o = Oracle()
    o.header(r.header)
    if msg_type == "sensor_msgs/msg/JointState":
        o.prim(4)
        for s in r.name:
            o.string(s)
        for arr in (r.position, r.velocity, r.effort):
            o.f64s(arr)
    elif msg_type == "sensor_msgs/msg/FluidPressure":
        o.prim(8), o.prim(8)
    elif msg_type == "trajectory_msgs/msg/JointTrajectory":
        o.prim(4)
        for s in r.joint_names:
            o.string(s)
        o.prim(4)
        for p in r.points:
            for arr in (p.positions, p.velocities, p.accelerations, p.effort):
                o.f64s(arr)
            o.prim(4), o.prim(4)
    else:
        o.prim(4)
        for s in r.status:
            o.prim(1)
            for t in (s.name, s.message, s.hardware_id):
                o.string(t)
            o.prim(4)
            for kv in s.values:
                o.string(kv.key), o.string(kv.value)
    return o.mask


# ------------------------------------------------------------------ tests against rclpy


@pytest.mark.parametrize("msg_type,msg", cases())
def test_bytes_equal_rclpy_serialize_message(msg_type, msg):
    pytest.importorskip("rclpy")
    from rclpy.serialization import serialize_message

    r = to_rclpy(msg_type, msg)
    theirs = serialize_message(r)
    ours = cdr.encode(msg)
    mask = oracle_mask(msg_type, r)
    assert ours[:4] == b"\x00\x01\x00\x00" == theirs[:4]
    assert len(ours) == len(mask), "ours must be exactly the content, no trailing bytes"
    assert len(theirs) >= len(mask)
    for i, content in enumerate(mask):
        if content:
            assert ours[i] == theirs[i], "byte %d differs: ours %s theirs %s" % (
                i,
                ours.hex(),
                theirs.hex(),
            )
        else:
            assert ours[i] == 0, "padding byte %d not zero" % i


@pytest.mark.parametrize("msg_type,msg", cases(40, seed=2))
def test_round_trip_with_rclpy(msg_type, msg):
    pytest.importorskip("rclpy")
    from rclpy.serialization import deserialize_message, serialize_message

    r = to_rclpy(msg_type, msg)
    # ours -> rclpy
    assert deserialize_message(cdr.encode(msg), type(r)) == r
    # rclpy (garbage padding, slack after the message) -> ours
    assert cdr.decode(msg_type, serialize_message(r)) == msg


@pytest.mark.parametrize("msg_type,msg", cases(40, seed=3))
def test_round_trip_ours(msg_type, msg):
    data = cdr.encode(msg)
    assert cdr.decode(msg_type, data) == msg
    assert cdr.decode(msg_type, memoryview(data)) == msg
    assert cdr.decode(msg_type, bytearray(data) + b"\xff" * 7) == msg  # trailing bytes ignored
    assert cdr.make_decoder(msg_type)(data) == msg


def to_rosbags(msg_type, m):
    """Our namedtuple -> (rosbags typestore, rosbags message) of ROS 2 Jazzy."""
    import numpy as np
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types

    def hdr(stamp, frame_id):
        sec, nsec = divmod(stamp, NS)
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id
        )

    if msg_type == "sensor_msgs/msg/JointState":
        return ts, T[msg_type](
            header=hdr(m.stamp, m.frame_id),
            name=list(m.name),
            position=np.array(m.position, dtype=np.float64),
            velocity=np.array(m.velocity, dtype=np.float64),
            effort=np.array(m.effort, dtype=np.float64),
        )
    if msg_type == "sensor_msgs/msg/FluidPressure":
        return ts, T[msg_type](
            header=hdr(m.stamp, m.frame_id), fluid_pressure=m.fluid_pressure, variance=m.variance
        )
    if msg_type == "trajectory_msgs/msg/JointTrajectory":
        pts = []
        for p in m.points:
            sec, nsec = divmod(p.time_from_start, NS)
            pts.append(
                T["trajectory_msgs/msg/JointTrajectoryPoint"](
                    *(np.array(a, dtype=np.float64) for a in p[:4]),
                    time_from_start=T["builtin_interfaces/msg/Duration"](sec=sec, nanosec=nsec),
                )
            )
        return ts, T[msg_type](
            header=hdr(m.stamp, m.frame_id), joint_names=list(m.joint_names), points=pts
        )
    return ts, T[msg_type](
        header=hdr(m.stamp, m.frame_id),
        status=[
            T["diagnostic_msgs/msg/DiagnosticStatus"](
                level=s.level,
                name=s.name,
                message=s.message,
                hardware_id=s.hardware_id,
                values=[T["diagnostic_msgs/msg/KeyValue"](key=k, value=v) for k, v in s.values],
            )
            for s in m.status
        ],
    )


def test_bytes_equal_rosbags_serializer():
    """Independent implementation (rosbags, zero padding, exact length): identical bytes."""
    for msg_type, m in cases(25, seed=4):
        ts, theirs = to_rosbags(msg_type, m)
        theirs = ts.serialize_cdr(theirs, msg_type)
        assert cdr.encode(m) == bytes(theirs), msg_type
        assert cdr.decode(msg_type, theirs) == m


def test_interleaved_shapes_share_module_decoder():
    rng = random.Random(5)
    msgs = [rand_joint_state(rng) for _ in range(300)]
    datas = [cdr.encode(m) for m in msgs]
    assert [cdr.decode_joint_state(d) for d in datas] == msgs
    dec = cdr.make_decoder("sensor_msgs/msg/JointState")
    assert [dec(d) for d in datas * 2] == msgs * 2


def test_contract_shapes_and_stamp_helpers():
    m = cdr.JointState(1_700_000_000_123_456_789, ("axis",), (0.1,), (0.2,), (0.3,))
    data = cdr.encode(m)
    assert len(data) == 84
    assert cdr.ns_to_stamp(m.stamp) == (1_700_000_000, 123_456_789)
    assert cdr.stamp_to_ns(-1, 999_999_999) == -1
    assert cdr.decode("sensor_msgs/JointState", data) == m  # pkg/Type accepted
    f = cdr.FluidPressure(5, 3e5)
    assert cdr.decode_fluid_pressure(cdr.encode(f)) == f
    assert len(cdr.encode(f)) == 36


@pytest.mark.parametrize("msg_type,msg", cases(8, seed=6))
def test_cut_or_corrupt_buffers_raise_cdr_error(msg_type, msg):
    data = cdr.encode(msg)
    dec = cdr.make_decoder(msg_type)
    for cut in range(len(data)):
        with pytest.raises(cdr.CdrError):
            dec(data[:cut])
    with pytest.raises(cdr.CdrError):
        dec(b"\x00\x00\x00\x00" + data[4:])  # big-endian CDR: not supported
    rng = random.Random(len(data))
    for _ in range(50):  # random garbage: a CdrError or some message, nothing else
        junk = bytearray(data)
        for _k in range(3):
            junk[rng.randrange(4, len(junk))] = rng.randrange(256)
        try:
            dec(bytes(junk))
        except cdr.CdrError:
            pass


def test_encode_errors():
    with pytest.raises(cdr.CdrError):
        cdr.encode(cdr.JointState(2**31 * NS, ("axis",), (1.0,)))  # sec does not fit int32
    with pytest.raises(cdr.CdrError):
        cdr.encode((1, 2), "std_msgs/msg/String")
    with pytest.raises(cdr.CdrError):
        cdr.decode("std_msgs/msg/String", b"\x00\x01\x00\x00")


def test_decoder_speed_report(capsys):
    """Measure decoder msgs/s for the 1 kHz contract messages (printed; no threshold: a benchmark
    figure, not a test)."""
    js = memoryview(cdr.encode(cdr.JointState(1, ("axis",), (0.1,), (0.2,), (0.3,))))
    fp = memoryview(cdr.encode(cdr.FluidPressure(1, 3e5, 0.0)))
    rates = {}
    for name, fn, data in (
        ("JointState", cdr.make_decoder("sensor_msgs/msg/JointState"), js),
        ("FluidPressure", cdr.make_decoder("sensor_msgs/msg/FluidPressure"), fp),
    ):
        best = 0.0
        for _ in range(5):
            c0 = time.process_time()
            for _k in range(20000):
                fn(data)
            dt = time.process_time() - c0
            best = max(best, 20000 / dt if dt > 0 else float("inf"))
        rates[name] = best
    with capsys.disabled():
        print("\ndecoder msgs per CPU second:", {k: round(v) for k, v in rates.items()})
    assert all(v > 0 for v in rates.values())


# ------------------------------------------------------------------ fixed-shape packers (nodes)


def test_packers_equal_the_general_encoders():
    """The nodes' fixed-shape packers give the same bytes as the encoders tested above against
    rclpy and rosbags, for the shapes the nodes publish and a few others."""
    rng = random.Random(7)
    for _ in range(50):
        names = tuple("n" * rng.randint(0, 6) + str(k) for k in range(rng.randint(0, 14)))
        n_pos, n_vel, n_eff = rng.randint(0, 14), rng.randint(0, 3), rng.randint(0, 3)
        frame = "f" * rng.randint(0, 9)
        sec, nsec = rng.randint(0, 2**31 - 1), rng.randint(0, 999_999_999)
        pos, vel, eff = rand_floats(rng, n_pos), rand_floats(rng, n_vel), rand_floats(rng, n_eff)
        pack = cdr.joint_state_packer(names, n_pos, n_vel, n_eff, frame)
        ref = cdr.encode_joint_state(
            cdr.JointState(sec * 10**9 + nsec, names, tuple(pos), tuple(vel), tuple(eff), frame)
        )
        assert pack(sec, nsec, *pos, *vel, *eff) == ref

        p, var = rng.uniform(0, 1e6), rng.uniform(0, 10)
        assert cdr.fluid_pressure_packer(frame)(sec, nsec, p, var) == cdr.encode_fluid_pressure(
            cdr.FluidPressure(sec * 10**9 + nsec, p, var, frame)
        )

        counts = [rng.randint(0, 3) for _ in range(4)]
        n_points = rng.randint(1, 4)
        points, args = [], []
        for _k in range(n_points):
            arrs = [rand_floats(rng, c) for c in counts]
            tfs = rng.randint(0, 10**12)
            points.append(cdr.JointTrajectoryPoint(*map(tuple, arrs), tfs))
            args += [x for a in arrs for x in a] + list(divmod(tfs, 10**9))
        pack = cdr.joint_trajectory_point_packer(names, *counts, frame_id=frame, n_points=n_points)
        ref = cdr.encode_joint_trajectory(
            cdr.JointTrajectory(sec * 10**9 + nsec, names, tuple(points), frame)
        )
        assert pack(sec, nsec, *args) == ref


def test_packer_rejects_a_wrong_value_count():
    pack = cdr.joint_state_packer(["valve"], 1)
    with pytest.raises(TypeError):
        pack(1, 2, 4.5, 5.0)
    with pytest.raises(struct.error):
        pack(1, 2, "4.5")


# ------------------------------------------------------------------ node readers


def _first(seq):
    return seq[0] if len(seq) else math.nan


def _reader_expectation(msg_type, m):
    """What the node reader of ``msg_type`` returns for the decoded message ``m``."""
    if msg_type == "sensor_msgs/msg/JointState":
        return m.stamp, len(m.position), _first(m.position), len(m.velocity), _first(m.velocity)
    if msg_type == "sensor_msgs/msg/FluidPressure":
        return m.stamp, m.fluid_pressure
    tfs0 = m.points[0].time_from_start if m.points else 0
    return (
        m.stamp,
        [m.stamp + p.time_from_start - tfs0 for p in m.points],
        *(
            [_first(getattr(p, f)) for p in m.points]
            for f in ("positions", "velocities", "accelerations", "effort")
        ),
    )


READERS = {
    "sensor_msgs/msg/JointState": cdr.read_joint_state,
    "sensor_msgs/msg/FluidPressure": cdr.read_fluid_pressure,
    "trajectory_msgs/msg/JointTrajectory": cdr.read_reference_points,
}


def _reader_cases():
    out = [c for c in cases(40, seed=7) if c[0] in READERS]
    rng = random.Random(8)
    for n_points in (1, 2, 5, 20):  # the trajectory node's shape: one value per field and point
        pts = tuple(
            cdr.JointTrajectoryPoint(
                *((rng.uniform(-1, 1),) for _ in range(4)), rng.randint(0, 10**12)
            )
            for _ in range(n_points)
        )
        out.append(
            (
                "trajectory_msgs/msg/JointTrajectory",
                cdr.JointTrajectory(rand_stamp(rng), ("axis",), pts, rng.choice(WORDS)),
            )
        )
    return out


@pytest.mark.parametrize("little_endian", [True, False])
def test_node_readers_match_the_decoder_in_both_byte_orders(little_endian):
    """The nodes' per-tick readers read the fields the decoder reads, from plain CDR of either byte
    order (rosbags writes both)."""
    for msg_type, m in _reader_cases():
        ts, msg = to_rosbags(msg_type, m)
        data = bytes(ts.serialize_cdr(msg, msg_type, little_endian=little_endian))
        assert data[:2] == (b"\x00\x01" if little_endian else b"\x00\x00")
        got = READERS[msg_type](data)
        assert repr(got) == repr(_reader_expectation(msg_type, m)), msg_type
        if little_endian:
            assert repr(READERS[msg_type](cdr.encode(m))) == repr(got)


def test_node_readers_reject_other_encapsulations_and_cut_buffers():
    data = cdr.encode(cdr.JointState(5, ("axis",), (0.5,), (0.1,)))
    for bad in (b"\x00\x07" + data[2:], b"\x01\x01" + data[2:]):  # XCDR2, not plain CDR
        for read in READERS.values():
            with pytest.raises(struct.error, match="encapsulation"):
                read(bad)
    with pytest.raises(struct.error):
        cdr.read_joint_state(data[:30])


# ------------------------------------------------------------------ batch layouts (numpy)


def _same_shape(rng, msg_type, m):
    """A message of ``m``'s shape (names, array sizes, frame_id) with other values."""
    if msg_type == "sensor_msgs/msg/JointState":
        return m._replace(
            stamp=rand_stamp(rng),
            position=rand_floats(rng, len(m.position)),
            velocity=rand_floats(rng, len(m.velocity)),
            effort=rand_floats(rng, len(m.effort)),
        )
    if msg_type == "sensor_msgs/msg/FluidPressure":
        return m._replace(stamp=rand_stamp(rng), fluid_pressure=rng.uniform(0, 1e6))
    return m._replace(
        stamp=rand_stamp(rng),
        points=tuple(
            p._replace(
                positions=rand_floats(rng, len(p.positions)),
                effort=rand_floats(rng, len(p.effort)),
                time_from_start=rng.randint(0, 10**12),
            )
            for p in m.points
        ),
    )


def test_batch_layout_reads_what_the_decoder_reads():
    import numpy as np

    rng = random.Random(9)
    for msg_type, m in _reader_cases():
        msgs = [m] + [_same_shape(rng, msg_type, m) for _ in range(6)]
        datas = [cdr.encode(x) for x in msgs]
        buf = b"".join(datas)
        lay = cdr.batch_layout(msg_type, datas[0])
        rec = lay.records(buf)
        assert lay.valid(rec, buf).all() and len(rec) == len(msgs)
        np.testing.assert_array_equal(lay.stamp_ns(rec), [x.stamp for x in msgs])
        assert lay.frame_id == m.frame_id
        if msg_type == "sensor_msgs/msg/FluidPressure":
            np.testing.assert_array_equal(
                lay.values(rec, "fluid_pressure"), [x.fluid_pressure for x in msgs]
            )
            continue
        if msg_type == "sensor_msgs/msg/JointState":
            assert lay.names == m.name
            fields = [
                (0, f, [getattr(x, f) for x in msgs]) for f in ("position", "velocity", "effort")
            ]
        else:
            assert lay.names == m.joint_names and lay.n_points == len(m.points)
            fields = [
                (k, f, [getattr(x.points[k], f) for x in msgs])
                for k in range(len(m.points))
                for f in ("positions", "velocities", "accelerations", "effort")
            ]
            for k in range(len(m.points)):
                np.testing.assert_array_equal(
                    lay.time_from_start_ns(rec, k), [x.points[k].time_from_start for x in msgs]
                )
        for k, f, want in fields:
            n = len(want[0])
            assert lay.count(f, k) == n and lay.values(rec, f, n, k) is None
            for i in range(n):
                np.testing.assert_array_equal(lay.values(rec, f, i, k), [w[i] for w in want])


def test_batch_layout_tells_other_shapes_of_the_same_length():
    a = cdr.encode(cdr.JointState(1, ("axis", "jb"), (1.0, 2.0), (3.0,), ()))
    others = [
        cdr.JointState(2, ("jb", "axis"), (1.0, 2.0), (3.0,), ()),  # names swapped
        cdr.JointState(3, ("axis", "jb"), (1.0,), (2.0, 3.0), ()),  # counts moved
        cdr.JointState(4, ("axis", "jb"), (1.0, 2.0), (3.0,), (), ""),
    ]
    datas = [a] + [cdr.encode(m) for m in others]
    assert {len(d) for d in datas} == {len(a)}
    buf = b"".join(datas)
    lay = cdr.batch_layout("sensor_msgs/msg/JointState", a)
    assert lay.valid(lay.records(buf), buf).tolist() == [True, False, False, True]
    with pytest.raises(cdr.CdrError):
        cdr.batch_layout("sensor_msgs/msg/JointState", b"\x00\x00" + a[2:])  # big endian
    with pytest.raises(cdr.CdrError):
        cdr.batch_layout(
            "diagnostic_msgs/msg/DiagnosticArray", cdr.encode(cdr.DiagnosticArray(1, ()))
        )
