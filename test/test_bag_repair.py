"""``bag repair``: a bag cut anywhere (inside a chunk, after a chunk, inside the rosbag2 record,
right after DataEnd, inside the summary or footer) becomes a complete MCAP that ``rosbags`` (bag
directory and bare file) and the ``mcap`` library (through its summary) read with exactly the
messages the file holds; and a real recorder killed with ``kill -9`` is repaired the same way."""

from __future__ import annotations

import signal
import struct
import subprocess
import time
from pathlib import Path

import pytest
import yaml
from ros_helpers import REPO

from pneumatic_cascade import cli
from pneumatic_cascade.bag import BagWriter, cdr, open_bag
from pneumatic_cascade.bag.qos import parse_profiles
from pneumatic_cascade.bag.repair import repair_bag

NS = 1_000_000_000
T0 = 1_765_000_000 * NS
EXTRA_QOS = "- history: 1\n  depth: 5\n  reliability: 2\n  durability: 2\n"  # best effort, depth 5


def write_bag(path, compression="none", n=2000, bag_dir=False):
    """A bag of the project's writer; returns its messages (topic, log, publish, data, sequence)."""
    msgs = []
    with BagWriter(path, chunk_size=4096, compression=compression, bag_dir=bag_dir) as w:
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        w.add_topic("/chamber1/pressure", "sensor_msgs/msg/FluidPressure")
        w.add_topic("/valve_command", "sensor_msgs/msg/JointState")  # no message
        w.add_topic("/extra", "sensor_msgs/msg/FluidPressure", EXTRA_QOS)
        w.write_metadata({"mass_kg": 3.0, "label": "cut test"}, name="pneumatic_cascade")
        for k in range(n):
            if k % 3 == 0:
                topic, m = (
                    "/joint_states",
                    cdr.JointState(T0 + k, ("axis",), (k * 1e-3,), (1.0,), (2.0,)),
                )
            else:
                topic = "/chamber1/pressure" if k % 3 == 1 else "/extra"
                m = cdr.FluidPressure(T0 + k, 1e5 + k)
            data = cdr.encode(m)
            msg = (
                topic,
                T0 + k,
                T0 + k + 7,
                data,
                1000 + k,
            )  # sequences the writer would not choose
            w.write(topic, data, T0 + k, T0 + k + 7, 1000 + k)
            msgs.append(msg)
    return msgs


def layout(path):
    """From the full file, with the mcap library: per chunk (record start, record end, [(message
    record end or None, message index)]) (record ends for uncompressed chunks only: their data
    starts at chunk start + 49), the summary start (footer) and the rosbag2 metadata record's
    offset."""
    from mcap.reader import make_reader
    from mcap.records import Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    chunks, i = [], 0
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        for ci in summary.chunk_indexes:
            f.seek(ci.chunk_start_offset)
            chunk = next(iter(StreamReader(f, skip_magic=True, emit_chunks=True).records))
            ends, pos = [], ci.chunk_start_offset + 49
            for rec in breakup_chunk(chunk):
                assert isinstance(rec, Message)
                pos += 9 + 22 + len(rec.data)
                ends.append((pos if ci.compression == "" else None, i))
                i += 1
            chunks.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, ends))
        rosbag2 = next(m.offset for m in summary.metadata_indexes if m.name == "rosbag2")
        f.seek(-37 + 9, 2)  # Footer: opcode, length, summary_start, ...
        summary_start = struct.unpack("<Q", f.read(8))[0]
    return chunks, summary_start, rosbag2


def expected_after_cut(chunks, cut):
    """(indexes of the messages a repair recovers, how many of them from the cut chunk)."""
    whole = [i for _s, end, ends in chunks if end <= cut for _e, i in ends]
    part = [
        i for _s, end, ends in chunks if end > cut for e, i in ends if e is not None and e <= cut
    ]
    return whole + part, len(part)


def cut_points(chunks, summary_start, rosbag2, size):
    first_start = chunks[0][0]
    start, end, ends = chunks[len(chunks) // 2]
    inside = ends[4][0] + 5 if ends[4][0] is not None else (start + end) // 2
    return {
        "inside_the_first_chunk_header": first_start + 20,
        "inside_a_chunk": inside,
        "at_a_chunk_end": end,
        "inside_a_message_index": end + 12,
        "inside_the_rosbag2_record": rosbag2 + 40,
        "right_after_data_end": summary_start,
        "inside_the_summary": (summary_start + size) // 2,
        "inside_the_footer": size - 10,
    }


def messages_rosbags(path):
    from rosbags.highlevel import AnyReader

    with AnyReader([Path(path)]) as reader:
        return [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]


def messages_mcap(path):
    """Messages by the mcap library's seeking reader, which reads through the summary's chunk
    indexes; also its statistics."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        got = [
            (ch.topic, m.log_time, m.publish_time, bytes(m.data), m.sequence)
            for _s, ch, m in reader.iter_messages()
        ]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        channels = {ch.topic: ch.metadata for ch in summary.channels.values()}
        return got, summary.statistics, meta, channels


def check_metadata_yaml(bag_dir, channels, counts):
    info = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    entries = {e["topic_metadata"]["name"]: e for e in info["topics_with_message_count"]}
    assert set(entries) == set(channels)
    for name, meta in channels.items():
        assert entries[name]["topic_metadata"]["offered_qos_profiles"] == parse_profiles(
            meta["offered_qos_profiles"]
        ), name
        assert entries[name]["topic_metadata"]["type_description_hash"] == meta["topic_type_hash"]
        assert entries[name]["message_count"] == counts.get(name, 0)
    assert info["message_count"] == sum(counts.values())
    assert info["relative_file_paths"] == [p.name for p in bag_dir.glob("*.mcap")]


def per_topic(msgs):
    out = {}
    for m in msgs:
        out[m[0]] = out.get(m[0], 0) + 1
    return out


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_repair_cut_bags(tmp_path, compression, capsys):
    full = tmp_path / "full.mcap"
    msgs = write_bag(full, compression)
    data = full.read_bytes()
    chunks, summary_start, rosbag2 = layout(full)
    assert len(chunks) > 10
    cuts = cut_points(chunks, summary_start, rosbag2, len(data))
    assert len(set(cuts.values())) == len(cuts)
    for name, cut in cuts.items():
        assert 0 < cut < len(data), name
        want_idx, salvaged = expected_after_cut(chunks, cut)
        want = [msgs[i] for i in want_idx]
        if name == "inside_a_chunk":  # the uncompressed cut chunk gives its complete records
            assert (salvaged > 0) == (compression == "none"), salvaged
        # the same cut file as a bag directory (no metadata.yaml) and as a bare .mcap
        bag_dir = tmp_path / f"dir_{compression}_{name}"
        bag_dir.mkdir()
        in_dir = bag_dir / f"{bag_dir.name}_0.mcap"
        bare = tmp_path / f"bare_{compression}_{name}.mcap"
        for p in (in_dir, bare):
            p.write_bytes(data[:cut])

        # what the project's reader (analyze) recovers from the cut file
        cut_bag = open_bag(in_dir)
        assert cut_bag.truncated and not cut_bag.has_summary, name
        read = [m for m in cut_bag.iter_messages()]
        assert read == [m[:4] for m in want[: len(want) - salvaged]], name
        with pytest.raises(Exception, match="File end magic is invalid"):  # rosbags on the cut file
            messages_rosbags(bare)

        assert cli.main(["bag", "repair", str(bag_dir)]) == 0
        out = capsys.readouterr().out
        assert f"recovered {len(want)} messages" in out and "lost: " in out, out
        res = repair_bag(bare)
        assert not res.complete and res.salvaged == salvaged
        assert res.messages == {
            "/joint_states": 0,
            "/chamber1/pressure": 0,
            "/valve_command": 0,
            "/extra": 0,
            **per_topic(want),
        }
        assert sum(res.messages.values()) == len(read) + salvaged
        assert res.bytes_total == cut and 0 <= res.bytes_lost <= cut, name
        lost = {
            "at_a_chunk_end": 0,
            "inside_a_message_index": 12,
            "inside_a_chunk": 5 if compression == "none" else None,
        }.get(name)
        assert lost is None or res.bytes_lost == lost, (name, res.bytes_lost)
        assert (bag_dir / f"{in_dir.name}.orig").read_bytes() == data[:cut]
        assert Path(f"{bare}.orig").read_bytes() == data[:cut]

        for repaired in (in_dir, bare):
            got, stats, meta, channels = messages_mcap(repaired)
            assert got == want, (name, repaired)
            assert stats.message_count == len(want) and stats.channel_count == 4
            assert meta["pneumatic_cascade"] == {"mass_kg": "3.0", "label": "cut test"}
            assert "serialized_metadata" in meta["rosbag2"]
            extra_qos = yaml.safe_load(channels["/extra"]["offered_qos_profiles"])[0]
            assert extra_qos["reliability"] == "best_effort" and extra_qos["depth"] == 5
            ours = open_bag(repaired)
            assert ours.has_summary and not ours.truncated and ours.report.ok and not ours.warnings
        check_metadata_yaml(bag_dir, channels, per_topic(want))
        wanted_rosbags = [(t, lt, d) for t, lt, _pt, d, _s in want]
        assert messages_rosbags(bag_dir) == wanted_rosbags, name
        assert messages_rosbags(bare) == wanted_rosbags, name

        # repairing again: complete now, left untouched
        before = in_dir.read_bytes()
        assert cli.main(["bag", "repair", str(bag_dir)]) == 0
        assert "left untouched" in capsys.readouterr().out
        assert in_dir.read_bytes() == before


def test_complete_bag_is_left_untouched(tmp_path, capsys):
    write_bag(tmp_path / "b", bag_dir=True)
    files = sorted((tmp_path / "b").iterdir())
    before = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in files}
    assert cli.main(["bag", "repair", str(tmp_path / "b")]) == 0
    assert "complete (2000 messages" in capsys.readouterr().out
    assert sorted((tmp_path / "b").iterdir()) == files
    assert {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in files} == before


def test_reindex_writes_a_missing_metadata_yaml(tmp_path, capsys):
    msgs = write_bag(tmp_path / "b", bag_dir=True)
    meta = tmp_path / "b" / "metadata.yaml"
    original = yaml.safe_load(meta.read_text())
    meta.unlink()
    mcap_bytes = (tmp_path / "b" / "b_0.mcap").read_bytes()
    assert cli.main(["bag", "reindex", str(tmp_path / "b")]) == 0
    assert "metadata.yaml written" in capsys.readouterr().out
    assert yaml.safe_load(meta.read_text()) == original
    assert (tmp_path / "b" / "b_0.mcap").read_bytes() == mcap_bytes
    assert len(messages_rosbags(tmp_path / "b")) == len(msgs)


def test_out_leaves_the_input_alone(tmp_path, capsys):
    full = tmp_path / "full.mcap"
    msgs = write_bag(full, "zstd")
    data = full.read_bytes()
    chunks, _s, _r = layout(full)
    cut = chunks[5][1] + 3
    src = tmp_path / "cut.mcap"
    src.write_bytes(data[:cut])
    n = sum(len(ends) for _s, _e, ends in chunks[:6])
    assert cli.main(["bag", "repair", str(src), "--out", str(tmp_path / "fixed")]) == 0
    assert cli.main(["bag", "repair", str(src), "--out", str(tmp_path / "fixed.mcap")]) == 0
    capsys.readouterr()
    assert src.read_bytes() == data[:cut] and not Path(f"{src}.orig").exists()
    assert sorted(p.name for p in (tmp_path / "fixed").iterdir()) == [
        "fixed_0.mcap",
        "metadata.yaml",
    ]
    want = [(t, lt, d) for t, lt, _pt, d, _s in msgs[:n]]
    assert messages_rosbags(tmp_path / "fixed") == want
    assert messages_rosbags(tmp_path / "fixed.mcap") == want
    _got, _st, _meta, channels = messages_mcap(tmp_path / "fixed" / "fixed_0.mcap")
    check_metadata_yaml(tmp_path / "fixed", channels, per_topic(msgs[:n]))
    # an existing output is refused
    assert cli.main(["bag", "repair", str(src), "--out", str(tmp_path / "fixed")]) == 2
    err = capsys.readouterr().err
    assert "fixed exists already" in err and "Traceback" not in err


def test_bad_input_is_a_one_line_error(tmp_path, capsys):
    text = tmp_path / "notes.mcap"
    text.write_text("hello, not a bag\n")
    empty_dir = tmp_path / "empty"
    empty_dir.mkdir()
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    for path, what in (
        (text, "is not an MCAP bag"),
        (empty_dir, "is not an MCAP bag"),
        (tmp_path / "missing", "does not exist"),
        (empty, "nothing to recover"),
    ):
        assert cli.main(["bag", "repair", str(path)]) == 2, path
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and str(path) in err and what in err, err
    assert text.read_text() == "hello, not a bag\n" and list(tmp_path.glob("*.orig")) == []
    # a kept original from an earlier repair is not overwritten
    full = tmp_path / "full.mcap"
    write_bag(full, n=300)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[:-100])
    Path(f"{cut}.orig").write_bytes(b"earlier")
    assert cli.main(["bag", "repair", str(cut)]) == 2
    err = capsys.readouterr().err
    assert "cut.mcap.orig exists already" in err and "Traceback" not in err
    assert cut.read_bytes() == full.read_bytes()[:-100]
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


@pytest.mark.ros
def test_kill9_recorder_then_repair(tmp_path):
    """A real bag_recorder killed with kill -9 while recording: the repaired bag has every message
    the cut file holds, rosbags reads it."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from ros_helpers import Rig
    from rosbags.highlevel import AnyReader
    from sensor_msgs.msg import JointState

    from pneumatic_cascade.core import topics as T
    from pneumatic_cascade.nodes.bag_recorder import READY_MARKER

    out = tmp_path / "bag"
    rig = Rig()
    try:
        rec = rig.start("bag_recorder", {"recorder.output_path": str(out)})
        rig.listener.wait_for(lambda: READY_MARKER in rec.output(), 60, "the recorder")
        rig.listener.subscribe(T.DIAGNOSTICS)
        deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)  # nothing dropped
        pub = rig.listener.node.create_publisher(JointState, T.JOINT_STATES.name, deep)
        rig.listener.wait_subscribers(T.JOINT_STATES.name, 1, 30)
        for i in range(1500):  # 1.5 s at about 1 kHz: several chunks
            pub.publish(
                JointState(name=["axis"], position=[float(i)], velocity=[0.0], effort=[0.0])
            )
            time.sleep(0.001)
        rig.listener.wait_diag(
            "bag_recorder",
            lambda v, _s: (
                int(v.get("count:/joint_states", 0)) == 1500 and int(v["messages_on_disk"]) > 0
            ),
            timeout=30,
        )
        rec.kill9()
        assert rec.proc.returncode == -signal.SIGKILL
    finally:
        rig.close()

    assert not (out / "metadata.yaml").exists()
    mcap = out / "bag_0.mcap"
    cut = open_bag(out)
    assert cut.truncated and not cut.has_summary
    counts = {}
    for topic, _lt, _pt, _d in cut.iter_messages():
        counts[topic] = counts.get(topic, 0) + 1
    with pytest.raises(Exception, match="File end magic is invalid"):
        AnyReader([mcap]).open()

    proc = subprocess.run(
        [str(REPO / ".venv" / "bin" / "pneumatic-cascade"), "bag", "repair", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "recovered" in proc.stdout and "lost: " in proc.stdout, proc.stdout
    assert Path(f"{mcap}.orig").is_file() and (out / "metadata.yaml").is_file()
    # the reader's repair pass: what analyze reads plus the complete messages of a cut last chunk
    salvage = {}
    for batch in open_bag(Path(f"{mcap}.orig"))._salvage_batches():
        for topic, *_rest in batch:
            salvage[topic] = salvage.get(topic, 0) + 1
    assert all(0 <= salvage[t] - counts.get(t, 0) < 32 * 1024 // 31 for t in salvage), (
        salvage,
        counts,
    )
    repaired = open_bag(out)
    assert repaired.has_summary and repaired.report.ok and not repaired.warnings
    assert {t: n for t, n in repaired.message_counts.items() if n} == salvage
    assert set(repaired.topics) == {
        t.name if t.name.startswith("/") else "/" + t.name for t in T.ALL_TOPICS
    }
    with AnyReader([out]) as reader:
        got = {}
        js = []
        for conn, _t, raw in reader.messages():
            got[conn.topic] = got.get(conn.topic, 0) + 1
            if conn.topic == "/joint_states":
                js.append(reader.deserialize(raw, conn.msgtype).position[0])
    assert got == {t: n for t, n in repaired.message_counts.items() if n}
    assert got["/joint_states"] >= counts["/joint_states"] > 0
    assert js == [float(i) for i in range(len(js))]  # a gap-free prefix of what was sent


def test_cut_file_under_an_old_metadata_yaml(tmp_path, capsys):
    """A bag directory whose metadata.yaml outlived a cut of its file: both are replaced, the old
    ones kept."""
    msgs = write_bag(tmp_path / "b", bag_dir=True)
    mcap, meta = tmp_path / "b" / "b_0.mcap", tmp_path / "b" / "metadata.yaml"
    old_meta = meta.read_text()
    chunks, _s, _r = layout(mcap)
    mcap.write_bytes(mcap.read_bytes()[: chunks[3][1]])
    n = sum(len(ends) for _s, _e, ends in chunks[:4])
    assert cli.main(["bag", "repair", str(tmp_path / "b")]) == 0
    assert f"recovered {n} messages" in capsys.readouterr().out
    assert Path(f"{meta}.orig").read_text() == old_meta
    _got, _st, _meta, channels = messages_mcap(mcap)
    check_metadata_yaml(tmp_path / "b", channels, per_topic(msgs[:n]))
    assert messages_rosbags(tmp_path / "b") == [(t, lt, d) for t, lt, _pt, d, _s in msgs[:n]]
