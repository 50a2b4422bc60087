"""``pneumatic-cascade analyze`` on real bags: a ``simulate --bag`` run (figures agree with the
in-memory simulation), a bag written by the independent ``rosbags`` library in the rosbag2
directory layout (namespaced, remapped, no controller/state, latency and dropped commands), a cut
bag, a 4-node ROS run (slow), and the one-line errors."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ros_helpers import REPO

from pneumatic_cascade.analysis import AnalysisError, compute_metrics, load_run, resolve_topics
from pneumatic_cascade.cli import main
from pneumatic_cascade.core import topics as T


def _cli(*args, env=None, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "pneumatic_cascade.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=str(REPO),
        env=env,
    )


def _rel(a, b):
    return abs(a - b) / abs(b)


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    """A ``simulate --bag`` run covering the whole default window [2, 8.28] s, and its summary."""
    d = tmp_path_factory.mktemp("sim")
    bag = d / "sim_bag"
    rc = main(
        [
            "simulate",
            "--mass",
            "3",
            "--duration",
            "8.4",
            "--out",
            str(d / "out"),
            "--bag",
            str(bag),
            "-q",
        ]
    )
    assert rc == 0
    summary = json.loads((d / "out" / "summary.json").read_text())
    return bag, summary


def _write_rosbags_bag(
    path,
    res,
    cfg,
    namespace="/axis2",
    command_topic="valve_cmd",
    drop=(),
    latency_ns=250_000,
    ref_shift_ns=500_000,
    compression=None,
):
    """Write a run with ``rosbags`` (rosbag2 directory, MCAP storage): sensors, a reference stamped
    ``ref_shift_ns`` after each sensor sample (trajectory sampled there), commands logged
    ``latency_ns`` after their stamp, some commands dropped; no controller/state, no metadata."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from pneumatic_cascade.core.simulation import build_trajectory

    ts = get_typestore(Stores.ROS2_JAZZY)
    Time = ts.types["builtin_interfaces/msg/Time"]
    Duration = ts.types["builtin_interfaces/msg/Duration"]
    Header = ts.types["std_msgs/msg/Header"]
    JS = ts.types["sensor_msgs/msg/JointState"]
    FP = ts.types["sensor_msgs/msg/FluidPressure"]
    JT = ts.types["trajectory_msgs/msg/JointTrajectory"]
    JTP = ts.types["trajectory_msgs/msg/JointTrajectoryPoint"]
    traj = build_trajectory(cfg, start_position_m=cfg.plant.initial_position_m)
    t0 = 1_700_000_000 * 10**9
    a = lambda *x: np.array(x, dtype=np.float64)  # noqa: E731

    def hdr(ns):
        return Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="")

    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if compression:
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

        writer.set_compression(CompressionMode[compression.upper()], CompressionFormat.ZSTD)
    with writer as w:
        c_js = w.add_connection(namespace + "/joint_states", JS.__msgtype__, typestore=ts)
        c_p1 = w.add_connection(namespace + "/chamber1/pressure", FP.__msgtype__, typestore=ts)
        c_p2 = w.add_connection(namespace + "/chamber2/pressure", FP.__msgtype__, typestore=ts)
        c_ref = w.add_connection(namespace + "/reference", JT.__msgtype__, typestore=ts)
        c_cmd = w.add_connection(namespace + "/" + command_topic, JS.__msgtype__, typestore=ts)
        col = res.array
        for k, (t, y, v, p1, p2, u) in enumerate(
            zip(col("t_s"), col("y_m"), col("v_m_s"), col("p1_pa"), col("p2_pa"), col("voltage_v"))
        ):
            stamp = t0 + int(round(t * 1e9))
            ser = ts.serialize_cdr
            w.write(
                c_js,
                stamp + 50_000,
                ser(
                    JS(
                        header=hdr(stamp),
                        name=["axis"],
                        position=a(y),
                        velocity=a(v),
                        effort=a(0.0),
                    ),
                    JS.__msgtype__,
                ),
            )
            w.write(
                c_p1,
                stamp + 60_000,
                ser(FP(header=hdr(stamp), fluid_pressure=float(p1), variance=0.0), FP.__msgtype__),
            )
            w.write(
                c_p2,
                stamp + 70_000,
                ser(FP(header=hdr(stamp), fluid_pressure=float(p2), variance=0.0), FP.__msgtype__),
            )
            tr = t + ref_shift_ns * 1e-9
            yd, vd, ad, jd = traj.sample(tr)
            rs = stamp + ref_shift_ns
            w.write(
                c_ref,
                rs + 30_000,
                ser(
                    JT(
                        header=hdr(rs),
                        joint_names=["axis"],
                        points=[
                            JTP(
                                positions=a(yd),
                                velocities=a(vd),
                                accelerations=a(ad),
                                effort=a(jd),
                                time_from_start=Duration(
                                    sec=int(tr), nanosec=int(round((tr - int(tr)) * 1e9))
                                ),
                            )
                        ],
                    ),
                    JT.__msgtype__,
                ),
            )
            if k not in drop:
                w.write(
                    c_cmd,
                    stamp + latency_ns,
                    ser(
                        JS(
                            header=hdr(stamp),
                            name=["valve"],
                            position=a(u),
                            velocity=a(),
                            effort=a(),
                        ),
                        JS.__msgtype__,
                    ),
                )


@pytest.fixture(scope="module")
def rosbags_run(tmp_path_factory):
    from pneumatic_cascade.core.config import default_paths, load_config
    from pneumatic_cascade.core.simulation import simulate

    cfg = load_config(default_paths(), {"plant.mass_kg": 10.0, "simulation.duration_s": 4.0})
    res = simulate(cfg)
    path = tmp_path_factory.mktemp("rosbags") / "ros_bag"
    drop = set(range(1000, 4000, 300))  # 10 commands lost
    _write_rosbags_bag(path, res, cfg, drop=drop)
    return path, res, cfg, drop


# ----------------------------------------------------------------------------- simulate --bag
def test_offline_bag_reproduces_simulate_figures(sim_run, tmp_path, capsys):
    bag, summary = sim_run
    sim = summary["metrics"]
    out = tmp_path / "a.json"
    rc = main(
        [
            "analyze",
            str(bag),
            "--json",
            str(out),
            "--out",
            str(tmp_path / "png"),
            "-q",
            "--report",
            str(tmp_path / "report.html"),
        ]
    )
    assert rc == 0
    rec = json.loads(out.read_text())[0]
    tr = rec["tracking"]
    assert rec["window_s"] == pytest.approx(sim["window_s"])
    assert tr["window_covered"]
    for key in ("peak_error_m", "rms_error_m", "peak_error_whole_run_m", "rms_error_whole_run_m"):
        assert _rel(tr[key], sim[key]) < 0.01, key
    assert tr["error_source"].startswith("controller/state")
    assert _rel(rec["pressure"]["rms_pressure_error_pa"], sim["rms_pressure_error_pa"]) < 0.01
    assert (
        _rel(rec["valve"]["total_variation_v_per_s"], sim["voltage_total_variation_v_per_s"]) < 0.01
    )
    assert rec["valve"]["saturated_fraction"] == pytest.approx(
        sim["valve_saturated_fraction"], abs=1e-9
    )
    assert rec["valve"]["sign_flip_fraction"] == pytest.approx(
        sim["voltage_sign_flip_fraction"], abs=1e-9
    )
    assert rec["run"]["mass_kg"] == 3.0 and rec["run"]["read"]["complete"]
    assert rec["run"]["recording"]["source"] == "pneumatic-cascade simulate"
    assert (
        rec["run"]["gains"]["controller.kd_n_s_per_m"]
        == summary["config"]["controller.kd_n_s_per_m"]
    )
    n = int(round(8.4 * 1000))
    assert rec["run"]["message_counts"]["valve_command"] == n
    assert rec["timing"]["missed_ticks"] == 0 and rec["timing"]["latency_s"]["max"] == 0.0
    assert rec["timing"]["command_period_s"]["p50"] == pytest.approx(1e-3)
    for name in (
        "position.png",
        "position_error.png",
        "pressures.png",
        "valve_voltage.png",
        "control_periods.png",
    ):
        assert (tmp_path / "png" / name).stat().st_size > 10_000
    html = (tmp_path / "report.html").read_text()
    assert html.count("data:image/png;base64,") == 5 and "peak |y-yd| window [mm]" in html
    text = capsys.readouterr().out
    assert "peak |y-yd| window [mm]" in text and "M = 3 kg" in text


def test_offline_bag_has_absolute_topic_names(sim_run):
    """``simulate --bag`` stores fully qualified names, as the live recorder (root namespace)."""
    from pneumatic_cascade.bag import open_bag

    bag, _ = sim_run
    names = set(open_bag(bag).topics)
    assert names == {"/" + t.name for t in T.ALL_TOPICS if t is not T.DIAGNOSTICS}
    run = load_run(bag)
    assert run.topic_map[T.VALVE_COMMAND.name] == "/valve_command" and not run.notes


def test_recomputed_pressure_error_matches_controller_state(sim_run):
    """Without controller/state the analysis recomputes p̃Δ from sensors, reference and gains."""
    bag, _ = sim_run
    full = load_run(bag)
    part = load_run(bag, streams=[k for k in full.streams if k != T.CONTROLLER_STATE.name])
    mf, mp = compute_metrics(full), compute_metrics(part)
    assert mp["pressure"]["source"].startswith("recomputed")
    assert mp["tracking"]["error_source"].startswith(
        "joint_states y - reference y_d with the same stamp"
    )
    assert (
        _rel(mp["pressure"]["rms_pressure_error_pa"], mf["pressure"]["rms_pressure_error_pa"])
        < 1e-6
    )
    assert _rel(mp["tracking"]["rms_error_m"], mf["tracking"]["rms_error_m"]) < 1e-9
    assert mp["valve"]["saturation_source"].startswith("valve_command at its limits")


def test_several_bags_overlaid_with_markdown_report(sim_run, rosbags_run, tmp_path):
    bag, _ = sim_run
    rb, *_ = rosbags_run
    rc = main(
        [
            "analyze",
            str(bag),
            str(rb),
            "--label",
            "offline",
            "--label",
            "rosbags",
            "-q",
            "--out",
            str(tmp_path),
            "--report",
            str(tmp_path / "r.md"),
            "--json",
            str(tmp_path / "x.json"),
        ]
    )
    assert rc == 0
    md = (tmp_path / "r.md").read_text()
    assert "| run | offline | rosbags |" in md and "](position.png)" in md
    recs = json.loads((tmp_path / "x.json").read_text())
    assert [r["label"] for r in recs] == ["offline", "rosbags"]


# ----------------------------------------------------------------------------- rosbags bag
def test_rosbags_directory_bag(rosbags_run):
    path, res, cfg, drop = rosbags_run
    assert (path / "metadata.yaml").is_file()
    with pytest.raises(AnalysisError, match="valve_cmd"):
        load_run(path, remaps=[("valve_command", "valve_command_nope")])
    run = load_run(path, remaps=[("valve_command", "valve_cmd")])
    assert any("namespace /axis2" in n for n in run.notes)
    assert run.topic_map[T.VALVE_COMMAND.name] == "/axis2/valve_cmd"
    assert run.fast_decoded == run.messages_read  # rosbags' CDR goes through the fast path
    m = compute_metrics(run, window=(2.0, 4.0))
    tr = m["tracking"]
    assert "interpolated (cubic Hermite" in tr["error_source"]
    t, e = res.array("t_s"), res.array("y_m") - res.array("yd_m")
    w = (t >= 2.0) & (t <= 4.0)
    assert _rel(tr["peak_error_m"], np.max(np.abs(e[w]))) < 0.01
    assert _rel(tr["rms_error_m"], np.sqrt(np.mean(e[w] ** 2))) < 0.01
    tm = m["timing"]
    assert tm["commands"] == len(t) - len(drop)
    assert tm["control_rate_source"] == "median command period"
    assert tm["missed_ticks"] == len(drop) and tm["late_periods"] == len(drop)
    assert tm["sensor_samples_without_command"] == len(drop)
    assert tm["latency_s"]["p50"] == pytest.approx(250e-6, abs=1e-9)
    assert m["run"]["mass_kg"] is None and any("no run configuration" in n for n in m["notes"])
    assert m["pressure"]["source"].startswith("none")


@pytest.mark.parametrize("mode", ["file", "message"])
def test_rosbag2_compressed_bags(tmp_path, mode):
    """``ros2 bag record --compression-mode file|message --compression-format zstd`` layouts."""
    from pneumatic_cascade.core.config import default_paths, load_config
    from pneumatic_cascade.core.simulation import simulate

    cfg = load_config(default_paths(), {"simulation.duration_s": 1.0})
    res = simulate(cfg)
    path = tmp_path / ("bag_" + mode)
    _write_rosbags_bag(
        path, res, cfg, namespace="", command_topic="valve_command", compression=mode
    )
    assert next(path.glob("*.zstd")) if mode == "file" else next(path.glob("*.mcap"))
    run = load_run(path)
    assert run.messages_read == 5000 and run.decode_errors == 0
    assert any("rosbag2 %s compression" % mode in n for n in run.notes)
    m = compute_metrics(run)
    t, e = res.array("t_s"), res.array("y_m") - res.array("yd_m")
    assert _rel(m["tracking"]["peak_error_whole_run_m"], np.max(np.abs(e[t >= 5e-4]))) < 0.01
    assert m["run"]["read"]["complete"] and m["run"]["read"]["messages_lost"] == 0
    assert all(Path(f).exists() for f in run.files)


def test_namespace_and_remap_options(rosbags_run, tmp_path):
    path, *_ = rosbags_run
    r = _cli(
        "analyze",
        str(path),
        "--namespace",
        "/axis2",
        "--remap",
        "valve_command=valve_cmd",
        "--no-plots",
        "--json",
        str(tmp_path / "a.json"),
        "--window",
        "2:4",
    )
    assert r.returncode == 0, r.stderr
    rec = json.loads((tmp_path / "a.json").read_text())[0]
    assert rec["run"]["topics"]["valve_command"] == "/axis2/valve_cmd"
    assert rec["window_s"] == [2.0, 4.0] and rec["window_source"] == "set by the user"
    r = _cli("analyze", str(path), "--namespace", "/axis3", "--no-plots")
    assert (
        r.returncode == 2
        and "no topic of the contract found under the namespace /axis3" in r.stderr
    )
    assert "Traceback" not in r.stderr


def test_resolve_topics_rules():
    names = ["/joint_states", "/reference", "/axis1/joint_states", "/diagnostics"]
    found, _ = resolve_topics(names)
    assert found["joint_states"] == "/joint_states" and found["/diagnostics"] == "/diagnostics"
    found, _ = resolve_topics(names, namespace="/axis1")
    assert found == {"joint_states": "/axis1/joint_states", "/diagnostics": "/diagnostics"}
    with pytest.raises(AnalysisError, match="several namespaces"):
        resolve_topics(["/a/joint_states", "/b/joint_states"])
    with pytest.raises(AnalysisError, match="not a contract topic"):
        resolve_topics(names, remaps=[("position", "/x")])


# ----------------------------------------------------------------------------- timing figures
def _timing_bag(path, source_timestamps=True):
    """1000 samples at 1 kHz and their commands: sent 0.3 ms after the sample (0.6 ms on every 7th),
    received 50 us later (0.9 ms on every 10th); one safe-voltage command stamped off the sample
    grid; publish time = log time without ``source_timestamps``."""
    from pneumatic_cascade.bag import BagWriter
    from pneumatic_cascade.bag.cdr import JointState, encode_joint_state

    t0 = 1_800_000_000 * 10**9
    with BagWriter(path) as w:
        w.add_topic("/joint_states", T.JOINT_STATES.msg_type)
        w.add_topic("/valve_command", T.VALVE_COMMAND.msg_type)
        for k in range(1000):
            stamp = t0 + k * 10**6
            w.write(
                "/joint_states",
                encode_joint_state(JointState(stamp, ("axis",), (0.1,), (0.0,), (0.0,))),
                stamp + 20_000,
            )
            sent = stamp + (600_000 if k % 7 == 3 else 300_000)
            rx = sent + (900_000 if k % 10 == 5 else 50_000)
            w.write(
                "/valve_command",
                encode_joint_state(JointState(stamp, ("valve",), (5.0,))),
                rx,
                publish_time_ns=sent if source_timestamps else rx,
            )
        safe = t0 + 1000 * 10**6 + 123_456  # not a sample stamp: no latency
        w.write(
            "/valve_command",
            encode_joint_state(JointState(safe, ("valve",), (5.0,))),
            safe + 10,
            publish_time_ns=safe if source_timestamps else safe + 10,
        )


@pytest.mark.parametrize("source_timestamps", [True, False])
def test_analyze_and_bag_summary_report_the_same_timing(tmp_path, source_timestamps):
    """One definition (analysis.figures.command_timing): command period and latency as sent
    (publish time), as received (log time) alongside, the same percentiles in both tools."""
    from pneumatic_cascade.analysis.figures import command_timing, percentiles
    from pneumatic_cascade.analysis.summary import format_summary, summarize_run

    p = tmp_path / "t.mcap"
    _timing_bag(p, source_timestamps)
    tm = compute_metrics(load_run(p))["timing"]
    s = summarize_run(p)
    sent_ms = s["command_period_sent_ms"] if source_timestamps else s["command_period_ms"]
    lat_ms = s["latency_sent_ms"] if source_timestamps else s["latency_ms"]
    assert (s["command_period_sent_ms"] is None) is (not source_timestamps)
    for a, b in (
        (tm["command_period_s"], sent_ms),
        (tm["latency_s"], lat_ms),
        (tm["command_period_received_s"], s["command_period_ms"]),
        (tm["latency_received_s"], s["latency_ms"]),
    ):
        for k in ("p50", "p90", "p99", "p99.9", "max", "n"):
            assert a[k] * (1e3 if k != "n" else 1) == pytest.approx(b[k], rel=1e-9, abs=1e-12), k
    assert tm["period_latency_basis"] == s["period_latency_basis"]
    assert tm["latency_s"]["n"] == 1000  # the safe-voltage command is left out
    if source_timestamps:
        assert tm["latency_s"]["max"] == pytest.approx(0.6e-3, abs=1e-12)
        assert tm["latency_received_s"]["max"] == pytest.approx(1.5e-3, abs=1e-12)
        assert "as sent" in format_summary(s)
    else:
        assert tm["latency_s"] == tm["latency_received_s"]
    # percentiles: linear interpolation between order statistics (numpy's default)
    x = np.array([1.0, 2.0, 3.0, 10.0])
    assert percentiles(x)["p50"] == 2.5 and percentiles(x)["p99"] == pytest.approx(9.79)
    ct = command_timing([0, 10], [5, 25], [1, 12], scale=1.0)
    assert ct["sent"] and ct["period"]["max"] == 11 and ct["period_received"]["max"] == 20
    assert ct["latency"]["p50"] == 1.5 and ct["latency_received"]["p50"] == 10


def test_bag_summary_uses_the_analysis_topic_resolver(rosbags_run):
    """bag_summary finds the namespaced topics (and the same ones) as analyze does."""
    from pneumatic_cascade.analysis.summary import summarize_run

    path, *_ = rosbags_run
    s = summarize_run(path)
    run = load_run(path)
    assert s["message_counts"]["/axis2/joint_states"] == len(run.streams["joint_states"])
    assert s["error_source"].startswith("joint_states position - reference position")
    assert s["commands"] == 0  # valve_cmd is no contract name: analyze needs --remap
    assert math.isfinite(s["peak_error_m"])


# ----------------------------------------------------------------------------- damaged bags
@pytest.mark.parametrize("layout", ["bare_file", "bag_dir"])
def test_truncated_bag_is_analysed_as_far_as_it_goes(sim_run, tmp_path, layout):
    """A file cut at 60 % (writer killed): read up to the cut; the loss is counted from the
    recorded config (bare file) or from metadata.yaml (bag directory)."""
    bag, _ = sim_run
    src = next(Path(bag).glob("*.mcap"))
    data = src.read_bytes()
    if layout == "bare_file":
        target = cut = tmp_path / "cut.mcap"
    else:
        target = tmp_path / "cutdir"
        shutil.copytree(bag, target)
        cut = target / src.name
    cut.write_bytes(data[: int(len(data) * 0.6)])
    r = _cli("analyze", str(target), "--no-plots", "--json", str(tmp_path / "c.json"))
    assert r.returncode == 0, r.stderr
    assert "TRUNCATED: " in r.stdout and "messages recovered (" in r.stdout
    rec = json.loads((tmp_path / "c.json").read_text())[0]
    rd = rec["run"]["read"]
    assert rd["truncated"] and not rd["complete"]
    total = 6 * 8400
    assert 0.5 * total < rd["messages_recovered"] < 0.62 * total
    assert rd["messages_expected"] == total
    assert rd["messages_lost"] == total - rd["messages_recovered"]
    assert ("metadata.yaml" if layout == "bag_dir" else "recorded config") in rd[
        "messages_expected_basis"
    ]
    assert rec["tracking"]["samples"] > 4000 and math.isfinite(rec["tracking"]["peak_error_m"])
    assert any("damaged/cut bag" in n for n in rec["notes"])
    assert 4.5 < rec["run"]["duration_s"] < 5.2


def test_cut_bag_without_any_expectation_says_unknown(tmp_path):
    from pneumatic_cascade.bench.bag import synthesize_contract_bag

    p = tmp_path / "s.mcap"
    synthesize_contract_bag(p, 2.0)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    run = load_run(p)
    m = compute_metrics(run)
    assert m["run"]["read"]["messages_lost"] is None
    assert any("loss after the cut is unknown" in n for n in m["notes"])
    from pneumatic_cascade.analysis.report import read_status

    assert "loss after the cut unknown" in read_status(m)


@pytest.mark.parametrize("kind", ["text", "empty_dir", "missing", "sqlite"])
def test_not_a_bag_is_one_line_exit_2(tmp_path, kind):
    p = tmp_path / "x.mcap"
    if kind == "text":
        p.write_text("hello, I am not a bag\n" * 10)
    elif kind == "empty_dir":
        p = tmp_path / "d"
        p.mkdir()
    elif kind == "sqlite":
        p = tmp_path / "b.db3"
        p.write_bytes(b"SQLite format 3\x00" + b"\x00" * 100)
    else:
        p = tmp_path / "nope"
    r = _cli("analyze", str(p), "--no-plots")
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("pneumatic-cascade: error:")


def test_bad_options_are_one_line(sim_run):
    bag, _ = sim_run
    for args in (
        ["--window", "5:2"],
        ["--remap", "nonsense"],
        ["--label", "a", "--label", "b"],
        ["--cutoff", "-3"],
    ):
        r = _cli("analyze", str(bag), "--no-plots", *args)
        assert r.returncode == 2 and "Traceback" not in r.stderr, args


def test_zstd_chunks_and_progress(tmp_path, capsys):
    """Chunk-compressed bag (our writer, zstd), streamed, with the progress lines."""
    from pneumatic_cascade.bench.bag import synthesize_contract_bag

    p = tmp_path / "z.mcap"
    synthesize_contract_bag(p, 2.0, compression="zstd")
    import io

    buf = io.StringIO()
    run = load_run(p, progress=True, progress_stream=buf)
    assert run.messages_read == 10_000 and run.fast_decoded == 10_000
    assert "reading z.mcap: 100 %" in buf.getvalue()
    m = compute_metrics(run)
    assert m["tracking"]["error_source"].startswith(
        "joint_states y - reference y_d with the same stamp"
    )
    # as sent (publish time, 20 us after the stamp), as received (log time, 84 us after it)
    assert m["timing"]["period_latency_basis"].startswith("sent")
    assert m["timing"]["latency_s"]["p50"] == pytest.approx(20e-6, abs=2e-6)
    assert m["timing"]["latency_received_s"]["p50"] == pytest.approx(84e-6, abs=2e-6)


def test_fast_path_falls_back_on_other_shapes(tmp_path):
    """Messages of one topic with other shapes (joint order, frame_id length) decode correctly,
    also when the byte length is the same as the first message's."""
    from pneumatic_cascade.bag import BagWriter
    from pneumatic_cascade.bag.cdr import JointState, encode_joint_state

    p = tmp_path / "shapes.mcap"
    with BagWriter(p) as w:
        w.add_topic("/joint_states", T.JOINT_STATES.msg_type)
        for k in range(300):
            y = 0.001 * k
            if k % 3 == 0:
                m = JointState(k * 10**6, ("axis", "jb"), (y, 9.0), (1.0, 9.0), (2.0, 9.0), "")
            elif k % 3 == 1:  # same byte length, the axis is the second joint
                m = JointState(k * 10**6, ("jb", "axis"), (9.0, y), (9.0, 1.0), (9.0, 2.0), "")
            else:
                m = JointState(k * 10**6, ("axis",), (y,), (1.0,), (2.0,), "frame_%d" % k)
            w.write("/joint_states", encode_joint_state(m), k * 10**6)
    run = load_run(p)
    js = run.streams["joint_states"]
    assert len(js) == 300
    np.testing.assert_allclose(js.cols["y"], 0.001 * np.arange(300), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(js.cols["v"], np.ones(300))
    np.testing.assert_array_equal(js.stamp_ns, np.arange(300) * 10**6)


def test_bench_script_prints_name_value_lines():
    r = subprocess.run(
        [
            sys.executable,
            str(REPO / "scripts" / "bench_bag.py"),
            "--duration",
            "1",
            "--repeat",
            "1",
            "--no-mcap-ros2",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    vals = dict(ln.split(": ", 1) for ln in r.stdout.splitlines())
    assert int(vals["bag_messages"]) == 5000 and int(vals["analysis_read_decode_messages"]) == 5000
    assert float(vals["analysis_read_decode_msgs_per_s"]) > 0 and vals["goal_met_wall"] in (
        "yes",
        "no",
    )


def test_core_is_ros_free():
    code = (
        "import sys; import pneumatic_cascade.analysis as a, pneumatic_cascade.analysis.replay, "
        "pneumatic_cascade.cli.bag, pneumatic_cascade.analysis.figures; "
        "print(sorted(m for m in ('rclpy', 'matplotlib') if m in sys.modules))"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=str(REPO)
    )
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


# ----------------------------------------------------------------------------- ROS run
@pytest.mark.slow
@pytest.mark.ros
def test_ros_run_of_the_four_nodes(tmp_path):
    try:
        import rclpy  # noqa: F401

        from pneumatic_cascade.cli import up  # noqa: F401
    except ImportError as exc:
        pytest.skip(f"no ROS run possible: {exc}")
    bag = tmp_path / "ros_run"
    env = dict(
        os.environ,
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        ROS_DOMAIN_ID=str(1 + (os.getpid() + 37) % 100),
    )
    # the analysis and replay of a ROS run are under test, not the control: without the preset's
    # following-error trip the law runs to the end even on a starved machine (heavy CPU steal can
    # trip it), so controller/state covers the run
    r = _cli(
        "up",
        "--duration",
        "6",
        "--bag",
        str(bag),
        "--quiet",
        "--set",
        "controller.max_following_error_m=0",
        env=env,
        timeout=240,
    )
    assert r.returncode in (0, 1), r.stderr[-3000:]
    assert bag.exists(), r.stdout + r.stderr[-3000:]
    r = _cli("analyze", str(bag), "--no-plots", "--json", str(tmp_path / "a.json"))
    assert r.returncode == 0, r.stderr
    rec = json.loads((tmp_path / "a.json").read_text())[0]
    assert rec["run"]["recording"]["source"] == "bag_recorder"
    assert rec["run"]["mass_kg"] == 1.0
    assert rec["tracking"]["error_source"].startswith("controller/state")
    assert rec["timing"]["commands"] > 1000
    lat = rec["timing"]["latency_s"]
    assert 0.0 < lat["p50"] < 0.05  # publish time - stamp: a real (positive) latency
    assert math.isfinite(rec["tracking"]["peak_error_m"])
    r = _cli("replay", str(bag), "--check", "--json", str(tmp_path / "r.json"))
    assert r.returncode == 0, r.stdout + r.stderr
    # bit for bit; ticks whose reference never reached the bag (the trajectory node's last
    # messages at shutdown) are reported but not checkable
    assert json.loads((tmp_path / "r.json").read_text())["max_abs_du_checkable_v"] == 0.0, r.stdout


def test_batched_reference_fast_and_slow_paths_agree(tmp_path):
    """A batched reference (N points per message) reads the same through the numpy fast path
    (groups of >= 4 equal-length messages) and the decoder (fewer), every point at
    stamp + tfs_i - tfs_0, and the stream rows keep each message's points before the next."""
    from pneumatic_cascade.bag import BagWriter
    from pneumatic_cascade.bag.cdr import (
        JointTrajectory,
        JointTrajectoryPoint,
        encode_joint_trajectory,
    )

    def write(p, n_msgs):
        with BagWriter(p) as w:
            w.add_topic("/reference", T.REFERENCE.msg_type)
            for m in range(n_msgs):
                stamp = 5 * 10**9 + m * 3_000_000 + 17
                pts = tuple(
                    JointTrajectoryPoint(
                        (0.1 * m + 0.001 * i,),
                        (1.0 * i,),
                        (2.0,),
                        (m + 0.5,),
                        10**9 + m * 3_000_000 + i * 1_000_000,
                    )
                    for i in range(5)
                )
                w.write(
                    "/reference",
                    encode_joint_trajectory(JointTrajectory(stamp, ("axis",), pts)),
                    stamp + 1000,
                )

    fast, slow = tmp_path / "fast.mcap", tmp_path / "slow.mcap"
    write(fast, 8)
    write(slow, 3)
    rf, rs = load_run(fast).stream("reference"), load_run(slow).stream("reference")
    assert rf.points["point"].size == 40 and rs.points["point"].size == 15
    for k in ("yd", "vd", "ad", "jd", "tfs", "msg", "point", "stamp_ns", "log_ns"):
        np.testing.assert_array_equal(rf.points[k][:15], rs.points[k], err_msg=k)
    # messages every 3 ms with 5 points: 3 rows of each message, 5 of the last one
    assert len(rf) == 7 * 3 + 5 and np.all(np.diff(rf.stamp_ns) == 1_000_000)
    np.testing.assert_array_equal(rf.cols["point"], [0, 1, 2] * 7 + [0, 1, 2, 3, 4])
    assert rf.stamp_ns[0] == 5 * 10**9 + 17 and rf.cols["yd"][4] == pytest.approx(0.101)


def test_error_source_falls_back_to_joint_states_where_the_controller_published_no_state():
    """controller/state has no rows where the controller held the safe voltage (a fault, a
    following-error trip, a dead controller): a gap > 0.1 s in it, or states ending early, sends
    the tracking error to joint_states - reference; the jitter of a loaded machine does not."""
    from pneumatic_cascade.core.metrics import state_covers

    ms = 1_000_000
    js = np.arange(0, 2000 * ms, ms)
    assert state_covers(js, js, 0, 2000 * ms)
    jittery = js[np.random.default_rng(1).random(js.size) > 0.3]  # 30 % of samples missed
    assert state_covers(jittery, js, 0, 2000 * ms)
    assert not state_covers(js[js < 1500 * ms], js, 0, 2000 * ms)  # tripped at 1.5 s
    assert not state_covers(
        np.concatenate([js[js < 500 * ms], js[js > 700 * ms]]), js, 0, 2000 * ms
    )
    assert state_covers(js[js < 1500 * ms], js, 0, 1450 * ms)  # outside the window: fine
    assert not state_covers([], js, 0, 2000 * ms)


# ----------------------------------------------------------------------------- trips, safe voltage
_MS = 1_000_000
_T0 = 1_800_000_000 * 10**9  # trajectory start (stamp of the first reference)
_STALE = "no new sensor sample for 12.0 ms (> controller.sensor_timeout_s)"
_TRIP = (
    "following error 0.2 mm beyond controller.max_following_error_m = 0.0001 m (latched: "
    "deactivate and activate the controller to reset)"
)


def _write_fault_bag(path, variant: str = "latched"):
    """3 s of a controller's bag with the keys its /diagnostics publishes: safe voltage before
    the first reference (start-up), a 20 ms stale-sample span at t = 1 s, 5 ms of stale samples
    right before a following-error trip at t = 2 s, the trip latched to the end ("latched") or
    reset by re-activation at 2.5 s ("reset"), then 50 ms of safe voltage after the trajectory
    stopped (the end of the run). "first_sample": the trip at the first computed sample (t = 0),
    no command of the law ever. Returns the number of /diagnostics messages."""
    from pneumatic_cascade.bag import BagWriter
    from pneumatic_cascade.bag.cdr import (
        DiagnosticArray,
        DiagnosticStatus,
        JointState,
        JointTrajectory,
        JointTrajectoryPoint,
        KeyValue,
        encode_diagnostic_array,
        encode_joint_state,
        encode_joint_trajectory,
    )
    from pneumatic_cascade.core.controller import SIGNAL_NAMES

    safe_v = 5.0
    k_trip = 0 if variant == "first_sample" else 2000
    k_reset = 2500 if variant == "reset" else 10**9
    n_diag = 0

    def law(k):
        if variant == "first_sample":
            return False
        return 0 <= k < 3000 and not 1000 <= k < 1020 and not 1995 <= k < k_reset

    with BagWriter(path) as w:
        w.write_metadata(
            {
                "controller.safe_voltage_v": safe_v,
                "controller.control_rate_hz": 1000.0,
                "plant.mass_kg": 1.0,
                "simulation.controller": "cascade",
                "trajectory.type": "sinusoid",
            }
        )
        for t in (T.VALVE_COMMAND, T.CONTROLLER_STATE, T.REFERENCE, T.DIAGNOSTICS):
            w.add_topic("/" + t.name.lstrip("/"), t.msg_type)

        def diag(stamp, level, msg, **kv):
            nonlocal n_diag
            ctrl = DiagnosticStatus(
                level,
                "cascade_controller",
                msg,
                "pneumatic_axis",
                tuple(KeyValue(k, str(v)) for k, v in kv.items()),
            )
            sim = DiagnosticStatus(
                0, "plant_simulator", "ok", "pneumatic_axis", (KeyValue("watchdog", "ok"),)
            )
            w.write(
                "/diagnostics",
                encode_diagnostic_array(DiagnosticArray(stamp, (ctrl, sim))),
                stamp + 100_000,
            )
            n_diag += 1

        def window(last, n, *entries):
            kv = dict(
                state="active",
                safe_voltage_window=n,
                following_error_trip="-",
                following_error_trip_stamp_ns="-",
                last_fault=last,
                fault_entries_window=len(entries),
            )
            for i, (k, text) in enumerate(entries):
                kv[f"fault_{i}_stamp_ns"], kv[f"fault_{i}"] = _T0 + k * _MS, text
            return kv

        trip = dict(
            window(_TRIP, 400),
            following_error_trip=_TRIP,
            following_error_trip_stamp_ns=_T0 + k_trip * _MS,
        )
        # the start-up wait is no fault entry (the controller starts faulted)
        diag(
            _T0 - 400 * _MS,
            1,
            "safe voltage on 300 sample(s) (now): reference: none received yet",
            **window("reference: none received yet", 300),
        )
        for k in range(-300, 3050):  # 1 kHz commands, t = -0.3 .. 3.05 s
            stamp = _T0 + k * _MS
            u = 5.0 + 0.5 * math.sin(k * 1e-3) + 0.1 if law(k) else safe_v
            w.write(
                "/valve_command",
                encode_joint_state(JointState(stamp, ("valve",), (u,), (), (), "")),
                stamp + 300_000,
            )
            if law(k):
                sig = tuple(float(i) for i in range(len(SIGNAL_NAMES)))
                w.write(
                    "/controller/state",
                    encode_joint_state(JointState(stamp, tuple(SIGNAL_NAMES), sig, (), (), "")),
                    stamp + 350_000,
                )
            if 0 <= k < 3000 and k % 10 == 0:
                pt = JointTrajectoryPoint((0.5,), (0.0,), (0.0,), (0.0,), k * _MS)
                w.write(
                    "/reference",
                    encode_joint_trajectory(JointTrajectory(stamp, ("axis",), (pt,))),
                    stamp + 200_000,
                )
            if k == k_trip:  # published at once when it trips
                stale = [(1995, _STALE)] if k_trip == 2000 else []
                diag(
                    stamp + 50_000,
                    2,
                    "tripped: " + _TRIP,
                    **dict(
                        window(_TRIP, 6, *stale),
                        following_error_trip=_TRIP,
                        following_error_trip_stamp_ns=stamp,
                    ),
                )
            elif k == 500 and k_trip > k:
                diag(stamp, 0, "running", **window("-", 0))
            elif k == 1500 and k_trip > k:
                diag(
                    stamp,
                    1,
                    "safe voltage on 20 sample(s) (recovered): " + _STALE,
                    **window(_STALE, 20, (1000, _STALE)),
                )
            elif k in (500, 1500, 2400) or (k == 3040 and k_reset > 3000):
                diag(stamp, 2, "tripped: " + _TRIP, **trip)
            elif k == 3040:  # after the reset and the trajectory's end
                diag(
                    stamp,
                    1,
                    "safe voltage on 40 sample(s) (now): reference ran out",
                    **window("reference ran out", 40, (3000, "reference ran out")),
                )
    return n_diag


def test_diagnostics_are_counted_like_every_stream(tmp_path):
    """run.message_counts['/diagnostics'] is the number of diagnostics messages in the bag (the
    decoded messages are kept whole, but the stream counts them like every other stream)."""
    p = tmp_path / "d.mcap"
    n = _write_fault_bag(p, "latched")
    rec = compute_metrics(load_run(p))
    assert n == 6
    assert rec["run"]["message_counts"][T.DIAGNOSTICS.name] == n
    assert rec["run"]["bag_topics"]["/diagnostics"]["messages"] == n
    assert rec["diagnostics"]["messages"] == n


def test_analyze_reports_a_latched_trip_and_a_transient_span(tmp_path):
    """JSON and text: the stale-sample spans (start, end, duration, reason) and the trip at 2 s,
    latched to the end, a span of its own although stale samples came just before it; neither the
    start-up wait for the reference nor the safe voltage after the trajectory stopped counts.
    bag_summary (`up`'s summary) says the same."""
    from pneumatic_cascade.analysis.summary import format_summary, summarize_run

    bag = tmp_path / "trip.mcap"
    _write_fault_bag(bag, "latched")
    out = tmp_path / "a.json"
    r = _cli("analyze", str(bag), "--no-plots", "--json", str(out))
    assert r.returncode == 0, r.stderr
    f = json.loads(out.read_text())[0]["faults"]
    assert f["tripped"] and f["trip"]["t_s"] == pytest.approx(2.0, abs=1e-9)
    assert f["trip"]["reason"] == _TRIP
    assert f["safe_voltage_spans"] == 3 and f["trips"] == 1
    stale, stale2, trip = f["spans"]
    assert stale["start_s"] == pytest.approx(1.0, abs=1e-9)
    assert stale["end_s"] == pytest.approx(1.02, abs=1e-9)
    assert stale["duration_s"] == pytest.approx(0.02, abs=1e-9) and stale["commands"] == 20
    assert stale["reason"] == _STALE and not stale["trip"] and not stale["until_end"]
    assert stale["diagnostics_level"] == 1
    assert stale2["start_s"] == pytest.approx(1.995, abs=1e-9)
    assert stale2["end_s"] == pytest.approx(2.0, abs=1e-9)
    assert stale2["commands"] == 5 and stale2["reason"] == _STALE and not stale2["trip"]
    assert trip["start_s"] == pytest.approx(2.0, abs=1e-9) and trip["until_end"] and trip["trip"]
    assert trip["end_s"] == pytest.approx(3.049, abs=1e-9) and trip["reason"] == _TRIP
    assert trip["diagnostics_level"] == 2
    text = r.stdout
    assert re.search(r"tripped \(latched at the end\)\s+yes, t = 2\.000 s", text), text
    assert re.search(r"safe-voltage spans / time \[s\]\s+3 / 1\.074", text), text
    assert "note: tripped at t = 2.000 s: " + _TRIP in text
    assert "note: safe voltage t = 1.000 s .. 1.020 s (0.020 s, 20 commands): " + _STALE in text
    s = summarize_run(bag)
    assert s["faults"] == f
    assert "faults           tripped at t = 2.000 s: " + _TRIP in format_summary(s)


def test_a_trip_reset_during_the_run_is_reported_but_not_latched(tmp_path):
    from pneumatic_cascade.analysis.faults import faults_of_bag
    from pneumatic_cascade.analysis.report import format_table

    bag = tmp_path / "reset.mcap"
    _write_fault_bag(bag, "reset")
    f = faults_of_bag(bag)
    assert not f["tripped"] and f["trip"] is None and f["trips"] == 1
    assert [(round(s["start_s"], 6), round(s["end_s"], 6), s["trip"]) for s in f["spans"]] == [
        (1.0, 1.02, False),
        (1.995, 2.0, False),
        (2.0, 2.5, True),
    ]
    assert "no (1 trip(s), reset)" in format_table([compute_metrics(load_run(bag))])


def test_a_trip_at_the_first_computed_sample_is_a_span(tmp_path):
    """The law never published a command (the first sample it computed tripped, e.g. after the
    reference ran ahead of a controller without samples): the trip still starts a span."""
    from pneumatic_cascade.analysis.faults import faults_of_bag

    bag = tmp_path / "first.mcap"
    _write_fault_bag(bag, "first_sample")
    f = faults_of_bag(bag)
    assert f["tripped"] and f["trip"]["t_s"] == 0.0
    assert [(s["start_s"], s["trip"], s["until_end"], s["reason"]) for s in f["spans"]] == [
        (0.0, True, True, _TRIP)
    ]


def test_a_latched_command_source_fault_is_reported():
    """The simulator's refusal of a foreign commander (latched) is a fault of the run: ``up``
    exits non-zero on it, ``analyze`` names it; a later accepting status clears it."""
    from pneumatic_cascade.analysis.faults import find_faults, format_faults
    from pneumatic_cascade.bag.cdr import DiagnosticArray, DiagnosticStatus, KeyValue

    def sim(stamp, source, message):
        return DiagnosticArray(
            stamp=stamp,
            status=(
                DiagnosticStatus(
                    level=2 if source == "fault" else 0,
                    name="plant_simulator",
                    message=message,
                    hardware_id="pneumatic_axis",
                    values=(KeyValue(key="command_source", value=source),),
                ),
            ),
            frame_id="",
        )

    cmd = [i * 1_000_000 for i in range(5)]
    args = dict(t0_ns=0, last_reference_ns=None, safe_voltage_v=5.0)
    f = find_faults(
        cmd,
        cmd,
        [6.0] * 5,
        cmd,
        [sim(1, "accepting", "ok"), sim(2, "fault", "foreign writer /rogue")],
        **args,
    )
    assert f["command_fault"] == {"node": "plant_simulator", "reason": "foreign writer /rogue"}
    assert any("refused (latched) by plant_simulator" in line for line in format_faults(f))
    f = find_faults(
        cmd, cmd, [6.0] * 5, cmd, [sim(2, "fault", "x"), sim(3, "accepting", "ok")], **args
    )
    assert f["command_fault"] is None


def test_a_valve_driver_fault_latched_at_the_end_is_a_latched_run():
    """The driver's last status decides: a fault shown there (e-stop, I/O, sensor) is reported
    and makes ``up`` exit 3; one reset before the end is not."""
    from pneumatic_cascade.analysis.faults import find_faults, format_faults
    from pneumatic_cascade.bag.cdr import DiagnosticArray, DiagnosticStatus, KeyValue

    def drv(stamp, fault, message):
        values = {"output": "fault" if fault != "-" else "enabled", "fault": fault}
        values["fault_message"] = message
        return DiagnosticArray(
            stamp=stamp,
            status=(
                DiagnosticStatus(
                    level=2 if fault != "-" else 0,
                    name="valve_driver",
                    message=message,
                    hardware_id="pneumatic_axis",
                    values=tuple(KeyValue(key=k, value=v) for k, v in values.items()),
                ),
            ),
            frame_id="",
        )

    cmd = [i * 1_000_000 for i in range(5)]
    args = dict(t0_ns=0, last_reference_ns=None, safe_voltage_v=5.0)
    f = find_faults(cmd, cmd, [6.0] * 5, cmd, [drv(1, "-", "-"), drv(2, "estop", "e-stop")], **args)
    assert f["driver_fault"] == {"node": "valve_driver", "fault": "estop", "reason": "e-stop"}
    assert "valve_driver fault latched (estop): e-stop" in format_faults(f)
    f = find_faults(cmd, cmd, [6.0] * 5, cmd, [drv(2, "estop", "e-stop"), drv(3, "-", "-")], **args)
    assert f["driver_fault"] is None


def test_missed_ticks_one_definition_for_analyze_and_the_summary():
    from pneumatic_cascade.analysis.figures import missed_ticks

    ms = 1_000_000
    grid = [k * ms for k in range(100)]
    assert missed_ticks(grid, 1e-3) == 0
    assert missed_ticks(grid + [5 * ms, 5 * ms], 1e-3) == 0  # a stamp commanded twice
    gaps = [t for t in grid if t // ms not in (10, 40, 41, 42)]
    assert missed_ticks(gaps, 1e-3) == 4  # one alone, three in a row
    jitter = [t + (200_000 if k % 2 else -200_000) for k, t in enumerate(grid)]
    assert missed_ticks(jitter, 1e-3) == 0  # gaps of 1.4 periods: late, not missed
    assert missed_ticks(grid[:1], 1e-3) == 0 and missed_ticks(grid, 0.0) == 0
