"""Crash tolerance: files cut at many byte positions, corrupted chunks, and a writer process killed
with SIGKILL; the reader recovers every complete chunk, never raises, and reports the damage."""

import os
import random
import signal
import subprocess
import sys
import time

import pytest
from ros_helpers import REPO

from pneumatic_cascade.bag import BagWriter, cdr, open_bag

NS = 1_000_000_000
T0 = 1_765_000_000 * NS


def write_reference_bag(path, n=2000, compression="none", chunk_size=4096):
    msgs = []
    with BagWriter(path, chunk_size=chunk_size, compression=compression) as w:
        w.add_topic("joint_states", "sensor_msgs/msg/JointState")
        w.add_topic("chamber1/pressure", "sensor_msgs/msg/FluidPressure")
        w.write_metadata({"n": n})
        for k in range(n):
            if k % 2:
                topic, m = "chamber1/pressure", cdr.FluidPressure(T0 + k, 1e5 + k)
            else:
                topic, m = (
                    "joint_states",
                    cdr.JointState(T0 + k, ("axis",), (k * 1e-3,), (1.0,), (2.0,)),
                )
            data = cdr.encode(m)
            w.write(topic, data, T0 + k)
            msgs.append((topic, T0 + k, T0 + k, data))
    return msgs


def chunk_ends(path):
    """(end offset of each chunk record, messages in it) from the *mcap library*'s summary."""
    from mcap.reader import make_reader
    from mcap.records import Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    out = []
    with open(path, "rb") as f:
        indexes = make_reader(f).get_summary().chunk_indexes
        for ci in indexes:
            f.seek(ci.chunk_start_offset)
            chunk = next(iter(StreamReader(f, skip_magic=True, emit_chunks=True).records))
            n = sum(isinstance(r, Message) for r in breakup_chunk(chunk))
            out.append((ci.chunk_start_offset + ci.chunk_length, n))
    return out


def expected_after_cut(ends, cut):
    return sum(n for end, n in ends if end <= cut)


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_cut_at_many_points(tmp_path, compression):
    full = tmp_path / "full.mcap"
    msgs = write_reference_bag(full, compression=compression)
    data = full.read_bytes()
    ends = chunk_ends(full)
    assert len(ends) > 10
    rng = random.Random(7)
    cuts = {
        0,
        1,
        7,
        8,
        9,
        16,
        40,
        200,
        len(data) - 1,
        len(data) - 30,
        len(data) - 37,
        len(data) - 38,
    }
    for end, _n in ends[:5] + ends[-3:]:
        cuts |= {end - 1, end, end + 1, end + 20}  # inside a chunk, at its end, inside its index
    cuts |= {rng.randrange(len(data)) for _ in range(40)}
    cut_file = tmp_path / "cut.mcap"
    for cut in sorted(c for c in cuts if 0 <= c < len(data)):
        cut_file.write_bytes(data[:cut])
        bag = open_bag(cut_file)  # must not raise
        got = list(bag.iter_messages())
        rep = bag.report
        expected = expected_after_cut(ends, cut)
        assert len(got) == expected, (cut, rep)
        assert got == msgs[:expected]  # exactly the prefix, byte for byte
        assert rep.truncated and rep.error
        assert rep.bytes_total == cut and rep.bytes_read <= cut
        assert rep.messages == expected == bag.message_count
        assert bag.truncated
    # the intact file for comparison
    bag = open_bag(full)
    assert list(bag.iter_messages()) == msgs and not bag.truncated and bag.report.ok


def test_corrupt_chunk_is_skipped(tmp_path):
    full = tmp_path / "c.mcap"
    msgs = write_reference_bag(full)
    ends = chunk_ends(full)
    data = bytearray(full.read_bytes())
    # flip a byte inside the 3rd chunk's message data: CRC mismatch
    end3, n3 = ends[2]
    data[end3 - 50] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    bag = open_bag(bad)
    got = list(bag.iter_messages())
    lost = set(range(ends[1][1] + ends[0][1], ends[1][1] + ends[0][1] + n3))
    assert got == [m for i, m in enumerate(msgs) if i not in lost]
    assert bag.report.bad_chunks == 1 and "CRC" in bag.report.error
    assert not bag.report.truncated


def test_garbage_does_not_raise(tmp_path):
    full = tmp_path / "g.mcap"
    write_reference_bag(full, n=500, compression="lz4")
    data = full.read_bytes()
    rng = random.Random(3)
    target = tmp_path / "garbage.mcap"
    for _ in range(30):
        junk = bytearray(data)
        start = rng.randrange(8, len(junk) - 64)
        junk[start : start + rng.randrange(1, 64)] = bytes(rng.randrange(256) for _ in range(64))[:]
        target.write_bytes(bytes(junk[: len(data)]))
        bag = open_bag(target)
        n = sum(1 for _ in bag.iter_messages(decode=True))
        assert n <= 500
        _ = bag.report, bag.topics, bag.metadata


WRITER_SCRIPT = r"""
import sys, time
from pneumatic_cascade.bag import BagWriter, cdr
path, n, bag_dir, forever = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "1", sys.argv[4] == "1"
w = BagWriter(path, chunk_size=32 * 1024, bag_dir=bag_dir)
w.add_topic("joint_states", "sensor_msgs/msg/JointState")
w.add_topic("chamber1/pressure", "sensor_msgs/msg/FluidPressure")
k = 0
while forever or k < n:
    js = cdr.JointState(k, ("axis",), (float(k),), (0.0,), (0.0,))
    w.write("joint_states", cdr.encode(js), k)
    w.write("chamber1/pressure", cdr.encode(cdr.FluidPressure(k, float(k))), k)
    k += 1
    if forever and k % 500 == 0:
        print("PROGRESS", w.messages_flushed, flush=True)
print("READY", w.message_count, w.messages_flushed, flush=True)
time.sleep(600)
"""


def _spawn(tmp_path, path, n, bag_dir, forever):
    script = tmp_path / "writer.py"
    script.write_text(WRITER_SCRIPT)
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen(
        [
            sys.executable,
            str(script),
            str(path),
            str(n),
            "1" if bag_dir else "0",
            "1" if forever else "0",
        ],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )


def _check_prefix(bag):
    """Recovered messages are a gap-free prefix per topic (payload k, stamp k)."""
    seen = {"joint_states": 0, "chamber1/pressure": 0}
    for topic, lt, _pt, m in bag.iter_messages(decode=True):
        assert m.stamp == lt == seen[topic]
        seen[topic] += 1
    return seen


@pytest.mark.parametrize("bag_dir", [False, True])
def test_kill_9_loses_at_most_the_open_chunk(tmp_path, bag_dir, capsys):
    path = tmp_path / ("killed" if bag_dir else "killed.mcap")
    proc = _spawn(tmp_path, path, 5000, bag_dir, forever=False)
    try:
        line = proc.stdout.readline().split()
        assert line[0] == "READY", line
        written, flushed = int(line[1]), int(line[2])
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    bag = open_bag(path)  # a bag directory without metadata.yaml, or the bare file
    assert bag.truncated and "without DataEnd" in bag.report.error
    seen = _check_prefix(bag)
    recovered = sum(seen.values())
    assert recovered == flushed == bag.report.messages
    lost = written - recovered
    # at most the chunk that was still in memory: 32 KiB of ~107-byte records
    assert 0 <= lost <= 32 * 1024 // 100
    with capsys.disabled():
        print(
            "\nkill -9: %d of %d messages recovered (%d lost, open chunk)"
            % (recovered, written, lost)
        )


def test_kill_9_at_a_random_moment(tmp_path):
    path = tmp_path / "busy.mcap"
    proc = _spawn(tmp_path, path, 0, False, forever=True)
    try:
        flushed = 0
        deadline = time.monotonic() + 60
        while flushed < 3000 and time.monotonic() < deadline:  # let it write some chunks
            line = proc.stdout.readline().split()
            if line and line[0] == "PROGRESS":
                flushed = int(line[1])
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    bag = open_bag(path)
    seen = _check_prefix(bag)
    assert bag.truncated and sum(seen.values()) >= flushed > 0
    assert abs(seen["joint_states"] - seen["chamber1/pressure"]) <= 1
