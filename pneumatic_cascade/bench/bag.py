"""Bag benchmarks: synthesize a contract bag, time our reader/decoder against other readers.

``python -m pneumatic_cascade.bench.bag [--duration 60] [--keep PATH]`` synthesizes a 1 kHz bag
(a rosbag2 directory) and prints the figures of :func:`synthesize_contract_bag` and
:func:`bench_read` as JSON (for ``make bench``).

Each baseline does the same work as the figure of ours it is set against and is timed side by
side with it (compare the ``ratio_*`` figures, not absolute rates): raw read (``mcap``,
``rosbags``) against our raw reader; ``joint_states`` into numpy columns, every reader's payloads
through the same decoder (:func:`joint_state_columns`); decoded message objects
(``mcap_ros2.reader.read_ros2_messages``) against our decoder. Rates are per wall-clock second and
per CPU second of this process (``time.process_time``, the steadier one on a shared machine).
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, Optional, Union

from ..bag import cdr
from ..bag.reader import open_bag
from ..bag.writer import BagWriter
from ..core import topics

__all__ = [
    "synthesize_contract_bag",
    "bench_read",
    "bench_decode",
    "bench_baselines",
    "joint_state_columns",
    "main",
]

#: Streams of the synthesized bag: the five 1 kHz contract topics.
SYNTH_TOPICS = (
    topics.JOINT_STATES,
    topics.CHAMBER1_PRESSURE,
    topics.CHAMBER2_PRESSURE,
    topics.REFERENCE,
    topics.VALVE_COMMAND,
)

_T0 = 1_760_000_000 * 1_000_000_000  # fixed epoch so that synthesized bags are reproducible


def _tick_messages(k: int, dt_ns: int):
    """The five contract messages of tick ``k`` (plausible signals, SI units) and their stamp."""
    stamp = _T0 + k * dt_ns
    t = k * dt_ns * 1e-9
    w = 2 * math.pi * 0.5
    yd = 0.10 + 0.05 * math.sin(w * t)
    vd = 0.05 * w * math.cos(w * t)
    ad = -0.05 * w * w * math.sin(w * t)
    jd = -0.05 * w**3 * math.cos(w * t)
    y = yd - 1e-4 * math.sin(3 * w * t)
    p1 = 3.0e5 + 5e4 * math.sin(w * t)
    p2 = 3.0e5 - 5e4 * math.sin(w * t)
    force = 4.9e-4 * (p1 - p2)
    u = 5.0 + 0.8 * math.cos(w * t)
    return stamp, (
        (
            topics.JOINT_STATES.name,
            cdr.encode_joint_state(
                cdr.JointState(stamp, (topics.AXIS_JOINT,), (y,), (vd,), (force,))
            ),
        ),
        (
            topics.CHAMBER1_PRESSURE.name,
            cdr.encode_fluid_pressure(cdr.FluidPressure(stamp, p1, 0.0)),
        ),
        (
            topics.CHAMBER2_PRESSURE.name,
            cdr.encode_fluid_pressure(cdr.FluidPressure(stamp, p2, 0.0)),
        ),
        (
            topics.REFERENCE.name,
            cdr.encode_joint_trajectory(
                cdr.JointTrajectory(
                    stamp,
                    (topics.AXIS_JOINT,),
                    (cdr.JointTrajectoryPoint((yd,), (vd,), (ad,), (jd,), k * dt_ns),),
                )
            ),
        ),
        (
            topics.VALVE_COMMAND.name,
            cdr.encode_joint_state(cdr.JointState(stamp, ("valve",), (u,), (), ())),
        ),
    )


def synthesize_contract_bag(
    path: Union[str, os.PathLike],
    duration_s: float = 60.0,
    rate_hz: float = 1000.0,
    *,
    compression: str = "none",
    chunk_size: int = 32 * 1024,
    bag_dir: bool = False,
    overwrite: bool = True,
) -> Dict[str, Any]:
    """Write a contract bag: joint_states, chamber1/2 pressure, reference and valve_command, each
    at ``rate_hz`` for ``duration_s`` (60 s at 1 kHz = 300 000 messages).

    Returns the path, message count, file size and the timed writer cost
    (``write_us_per_msg`` wall, ``write_cpu_us_per_msg``: :meth:`BagWriter.write` alone, messages
    pre-encoded per batch) and the encoding cost (``encode_us_per_msg``, signals included)."""
    dt_ns = int(round(1e9 / rate_hz))
    ticks = int(round(duration_s * rate_hz))
    write_s = encode_s = write_cpu = 0.0
    n = 0
    with BagWriter(
        path, chunk_size=chunk_size, compression=compression, bag_dir=bag_dir, overwrite=overwrite
    ) as w:
        for t in SYNTH_TOPICS:
            w.add_topic(t.name, t.msg_type)
        w.write_metadata(
            {
                "generator": "pneumatic_cascade.bench.bag.synthesize_contract_bag",
                "duration_s": duration_s,
                "rate_hz": rate_hz,
            }
        )
        write = w.write
        batch = 1000
        for k0 in range(0, ticks, batch):
            c0 = time.perf_counter()
            msgs = []
            for k in range(k0, min(ticks, k0 + batch)):
                stamp, tick = _tick_messages(k, dt_ns)
                recv = stamp + 80_000  # receive 80 us after the sample
                for j, (name, data) in enumerate(tick):
                    msgs.append((name, data, recv + 1000 * j, stamp + 20_000))
            c1, p1 = time.perf_counter(), time.process_time()
            for name, data, log_time, pub_time in msgs:
                write(name, data, log_time, pub_time)
            c2, p2 = time.perf_counter(), time.process_time()
            encode_s += c1 - c0
            write_s += c2 - c1
            write_cpu += p2 - p1
            n += len(msgs)
        file_path = w.file_path
    return {
        "path": str(path),
        "file": str(file_path),
        "messages": n,
        "bytes": file_path.stat().st_size,
        "write_us_per_msg": 1e6 * write_s / max(n, 1),
        "write_cpu_us_per_msg": 1e6 * write_cpu / max(n, 1),
        "encode_us_per_msg": 1e6 * encode_s / max(n, 1),
    }


def _timed(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    n = fn()
    w1, c1 = time.perf_counter(), time.process_time()
    return n, w1 - w0, c1 - c0


def _rates(prefix: str, n: int, wall: float, cpu: float, out: Dict[str, Any]) -> None:
    out[prefix + "_msgs_per_s"] = n / wall if wall > 0 else float("inf")
    out[prefix + "_msgs_per_cpu_s"] = n / cpu if cpu > 0 else float("inf")
    out[prefix + "_seconds"] = wall


def bench_decode(
    path: Optional[Union[str, os.PathLike]] = None, n: int = 100_000
) -> Dict[str, Any]:
    """Decoder-only rates (msgs/s) for JointState, FluidPressure and JointTrajectory payloads
    (taken from the bag at ``path`` if given, else synthesized)."""
    samples = {}
    if path is not None:
        from ..analysis.reading import resolve_topics

        bag = open_bag(path)
        contract = {v: k for k, v in resolve_topics(bag.topics)[0].items()}
        for topic, _lt, _pt, data in bag.iter_messages(topics=list(contract)):
            samples.setdefault(contract[topic], data)
            if len(samples) >= len(contract):
                break
    if not {topics.JOINT_STATES.name, topics.CHAMBER1_PRESSURE.name, topics.REFERENCE.name} <= set(
        samples
    ):
        samples = dict(_tick_messages(12345, 1_000_000)[1])
    out: Dict[str, Any] = {}
    cases = (
        ("joint_state", cdr.decode_joint_state, samples[topics.JOINT_STATES.name]),
        ("fluid_pressure", cdr.decode_fluid_pressure, samples[topics.CHAMBER1_PRESSURE.name]),
        ("joint_trajectory", cdr.decode_joint_trajectory, samples[topics.REFERENCE.name]),
    )
    for name, fn, data in cases:

        def loop(fn=fn, data=memoryview(data)):
            for _ in range(n):
                fn(data)
            return n

        _rates("decode_" + name, *_best(loop, 3), out)
    return out


def _best(fn, repeat: int):
    """Best (fastest by CPU time) of ``repeat`` timed runs: (n, wall, cpu)."""
    runs = [_timed(fn) for _ in range(max(1, repeat))]
    return min(runs, key=lambda r: (r[2], r[1]))


def mcap_ros2_loop(files) -> int:
    """The plain ``mcap_ros2`` reader loop over ``files`` (decodes every message): the baseline."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        from mcap_ros2.reader import read_ros2_messages

        k = 0
        for f in files:
            for _m in read_ros2_messages(str(f)):
                k += 1
    return k


def joint_state_columns(datas) -> Dict[str, Any]:
    """CDR payloads of ``sensor_msgs/JointState`` -> numpy columns ``stamp_ns``, ``position``,
    ``velocity``, ``effort`` (element 0 of each; NaN where empty): one :func:`.cdr.batch_layout`
    pass per byte length, the per-message decoder for messages of another shape."""
    import numpy as np

    groups: Dict[int, list] = {}
    for d in datas:
        groups.setdefault(len(d), []).append(d)
    cols: Dict[str, list] = {"stamp_ns": [], "position": [], "velocity": [], "effort": []}
    fields = ("position", "velocity", "effort")
    for group in groups.values():
        lay = None
        try:
            lay = cdr.batch_layout("sensor_msgs/msg/JointState", group[0])
            buf = b"".join(group)
            rec = lay.records(buf)
            if not lay.valid(rec, buf).all():
                lay = None
        except cdr.CdrError:
            lay = None
        if lay is not None:
            cols["stamp_ns"].append(lay.stamp_ns(rec))
            for f in fields:
                v = lay.values(rec, f, 0)
                cols[f].append(np.full(len(rec), np.nan) if v is None else v)
            continue
        dec = cdr.make_decoder("sensor_msgs/msg/JointState")
        msgs = [dec(d) for d in group]
        cols["stamp_ns"].append(np.array([m.stamp for m in msgs], np.int64))
        for f in fields:
            cols[f].append(np.array([getattr(m, f)[0] if getattr(m, f) else np.nan for m in msgs]))
    return {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in cols.items()}


_BLOCK = 4096  # payloads decoded per vectorised pass (bounded memory, as the analysis)


def _columns_of(payloads) -> int:
    """Decode an iterable of JointState payloads block by block; the message count."""
    k = 0
    block = []
    for d in payloads:
        block.append(d)
        if len(block) >= _BLOCK:
            k += len(joint_state_columns(block)["stamp_ns"])
            block = []
    if block:
        k += len(joint_state_columns(block)["stamp_ns"])
    return k


def _mcap_raw(files, topics=None):
    from mcap.reader import make_reader

    for f in files:
        with open(f, "rb") as fh:
            for _schema, _channel, message in make_reader(fh).iter_messages(
                topics=topics, log_time_order=False
            ):
                yield message.data


def _rosbags_raw(path, topics=None):
    from rosbags.rosbag2 import Reader

    with Reader(path) as r:
        conns = [c for c in r.connections if topics is None or c.topic in topics]
        for _conn, _t, data in r.messages(connections=conns):
            yield data


def _count(it) -> int:
    k = 0
    for _ in it:
        k += 1
    return k


def bench_baselines(path: Union[str, os.PathLike], *, repeat: int = 3) -> Dict[str, Any]:
    """Raw read and ``joint_states``-to-numpy rates of our reader, ``mcap`` and ``rosbags`` on the
    bag at ``path``, each the best of ``repeat`` passes, and their ratios (ours / theirs). A
    baseline that cannot run (package missing; ``rosbags`` on a bare ``.mcap`` file: it reads
    rosbag2 directories only) gives None and a ``*_skipped`` reason."""
    from ..analysis.reading import resolve_topics

    bag = open_bag(path)
    js = resolve_topics(bag.topics)[0].get(topics.JOINT_STATES.name)
    out: Dict[str, Any] = {}

    def ours_payloads(wanted=None):
        for batch in bag.iter_chunks(topics=wanted):
            for m in batch:
                yield m[3]

    loops = {
        "ours_raw": lambda: _count(ours_payloads()),
        "ours_joint_states_numpy": lambda: _columns_of(ours_payloads([js])),
        "mcap_raw": lambda: _count(_mcap_raw(bag.files)),
        "mcap_joint_states_numpy": lambda: _columns_of(_mcap_raw(bag.files, [js])),
        "rosbags_raw": lambda: _count(_rosbags_raw(path)),
        "rosbags_joint_states_numpy": lambda: _columns_of(_rosbags_raw(path, [js])),
    }
    skip = {}
    try:
        import mcap.reader  # noqa: F401
    except ImportError:
        skip["mcap"] = "the mcap package is not installed"
    try:
        import rosbags.rosbag2  # noqa: F401
    except ImportError:
        skip["rosbags"] = "the rosbags package is not installed"
    if "rosbags" not in skip and not Path(path, "metadata.yaml").is_file():
        skip["rosbags"] = "rosbags reads rosbag2 directories (metadata.yaml) only"
    for name, fn in loops.items():
        lib = name.split("_")[0]
        if lib in skip or (js is None and "joint_states" in name):
            out[name + "_msgs_per_s"] = None
            continue
        n, wall, cpu = _best(fn, repeat)
        _rates(name, n, wall, cpu, out)
        out[name + "_messages"] = n
    for lib, why in skip.items():
        out[lib + "_skipped"] = why
    for lib in ("mcap", "rosbags"):
        for what in ("raw", "joint_states_numpy"):
            ours, theirs = (
                out.get("ours_%s_msgs_per_s" % what),
                out.get("%s_%s_msgs_per_s" % (lib, what)),
            )
            if ours and theirs:
                out["ratio_%s_vs_%s" % (what, lib)] = ours / theirs
                out["ratio_%s_vs_%s_cpu" % (what, lib)] = (
                    out["ours_%s_msgs_per_cpu_s" % what] / out["%s_%s_msgs_per_cpu_s" % (lib, what)]
                )
    return out


def bench_read(
    path: Union[str, os.PathLike], *, mcap_ros2: bool = True, repeat: int = 3
) -> Dict[str, Any]:
    """Time, on the same bag in the same run: our reader raw, our reader + decoder (per message
    and per chunk batch), each the best of ``repeat`` passes, one pass of the plain
    ``mcap_ros2.reader.read_ros2_messages`` loop (decodes every message), and
    :func:`bench_baselines` (``mcap`` and ``rosbags``)."""
    bag = open_bag(path)
    out: Dict[str, Any] = {
        "path": str(path),
        "messages": bag.message_count,
        "bytes": sum(p.stat().st_size for p in bag.files),
        "repeat": repeat,
    }

    def ours_decoded():
        k = 0
        for _m in bag.iter_messages(decode=True):
            k += 1
        return k

    def ours_batched():
        return sum(len(b) for b in bag.iter_chunks(decode=True))

    for name, fn in (("ours_decoded", ours_decoded), ("ours_batched_decoded", ours_batched)):
        _rates(name, *_best(fn, repeat), out)
    out["report"] = str(bag.report)
    out.update(bench_baselines(path, repeat=repeat))
    if mcap_ros2:
        import warnings

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                import mcap_ros2.reader  # noqa: F401 - is the baseline installed?
        except ImportError:
            out["mcap_ros2_msgs_per_s"] = None
        else:
            k, wall, cpu = _timed(lambda: mcap_ros2_loop(bag.files))
            _rates("mcap_ros2", k, wall, cpu, out)
            out["mcap_ros2_messages"] = k
            out["speedup_decoded_vs_mcap_ros2"] = (
                out["ours_decoded_msgs_per_s"] / out["mcap_ros2_msgs_per_s"]
            )
            out["speedup_decoded_vs_mcap_ros2_cpu"] = (
                out["ours_decoded_msgs_per_cpu_s"] / out["mcap_ros2_msgs_per_cpu_s"]
            )
    out.update(bench_decode(path))
    return out


def main(argv=None) -> int:
    import argparse

    parser = argparse.ArgumentParser(description="bag write/read benchmark")
    parser.add_argument("--duration", type=float, default=60.0, help="seconds of 1 kHz data")
    parser.add_argument("--compression", default="none", choices=("none", "zstd", "lz4"))
    parser.add_argument("--bag", help="benchmark this existing bag instead of a synthesized one")
    parser.add_argument(
        "--keep",
        help="write the synthesized bag to KEEP (a bag directory unless it "
        "ends in .mcap; default: a temp dir)",
    )
    parser.add_argument("--no-mcap-ros2", action="store_true", help="skip the mcap_ros2 loop")
    parser.add_argument("--repeat", type=int, default=3, help="passes of our reader (best is kept)")
    args = parser.parse_args(argv)
    result: Dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = args.bag
        if path is None:
            path = args.keep or str(Path(tmp, "synth"))
            result["write"] = synthesize_contract_bag(
                path,
                args.duration,
                compression=args.compression,
                bag_dir=not path.endswith(".mcap"),
            )
        result["read"] = bench_read(path, mcap_ros2=not args.no_mcap_ros2, repeat=args.repeat)
    json.dump(result, sys.stdout, indent=2, default=str)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
