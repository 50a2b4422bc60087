"""``pneumatic-cascade up`` (pneumatic_cascade/cli/up.py).

Without ROS: the command lines and environment the runner builds, the domain-id rule, and every user
mistake (exit code 2, one line, no process started). With ROS (one short real run): the overrides
reach the nodes with their schema types, all four nodes exit 0 after the ordered stop, the bag is
closed and no process of the run is left.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from ros_helpers import REPO, new_domain_id, ros_env
from ros_helpers import group_alive as _group_alive
from ros_helpers import process_alive as _alive

from pneumatic_cascade import cli
from pneumatic_cascade.bench.floor import Floor, describe, stalls_in
from pneumatic_cascade.cli import up as runner
from pneumatic_cascade.core.config import default_paths, ros_default_paths


def test_ros_param_values_keep_their_types():
    v = runner.ros_param_value
    assert v(True) == "true" and v(False) == "false"
    assert v(3) == "3"
    assert (
        v(3.0) == "3.0"
        and v(1e-05) == "1.0e-05"
        and v(2.5e-7) == "2.5e-07"
        and v(7e5) == "700000.0"
    )
    assert v("point_to_point") == "'point_to_point'"
    assert v("it's") == "'it''s'"
    assert v("true") == "'true'"  # a string stays a string


def test_argv_and_env(tmp_path):
    files = default_paths()
    r = runner.Runner(
        files, {"plant.mass_kg": 3.0, "trajectory.type": "sinusoid"}, tmp_path / "bag", 42
    )
    for name in runner.NODES:
        argv = r.argv(name)
        assert argv[:4] == [sys.executable, "-m", f"pneumatic_cascade.nodes.{name}", "--ros-args"]
        pf = [argv[i + 1] for i, a in enumerate(argv) if a == "--params-file"]
        assert pf[:-1] == [str(Path(f).resolve()) for f in files]
        assert "overrides_" in pf[-1]  # the overrides again as the last file (rcl precedence)
        ps = [argv[i + 1] for i, a in enumerate(argv) if a == "-p"]
        assert "plant.mass_kg:=3.0" in ps and "trajectory.type:='sinusoid'" in ps
        has_out = any(p.startswith("recorder.output_path:=") for p in ps)
        assert has_out == (name == "bag_recorder")
        assert argv.index("-p") > max(i for i, a in enumerate(argv) if a == "--params-file"), (
            "overrides come after the files (the later wins)"
        )
    assert f"recorder.output_path:='{(tmp_path / 'bag').resolve()}'" in r.argv("bag_recorder")
    env = r.env()
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and env["ROS_DOMAIN_ID"] == "42"
    assert env["PYTHONPATH"].split(os.pathsep)[0] == str(REPO)


def test_domain_id_rule(monkeypatch):
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    d = runner.resolve_domain_id(None)
    assert 1 <= d <= 100 and d == runner.default_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", "17")
    assert runner.resolve_domain_id(None) == 17
    assert runner.resolve_domain_id(5) == 5
    for bad in (-1, 233):
        with pytest.raises(cli.UserError):
            runner.resolve_domain_id(bad)
    monkeypatch.setenv("ROS_DOMAIN_ID", "x")
    with pytest.raises(cli.UserError):
        runner.resolve_domain_id(None)


def test_default_bag_path_is_new(tmp_path):
    a = runner.default_bag_path(tmp_path)
    a.mkdir()
    b = runner.default_bag_path(tmp_path)
    assert a != b and not b.exists() and b.parent == tmp_path


@pytest.mark.parametrize(
    "args, words",
    [
        (["--set", "plant.mass_kg=-1"], ["plant.mass_kg", "-1"]),
        (["--set", "plant.nope=1"], ["plant.nope"]),
        (["--set", "plant.mass_kg"], ["section.key=value"]),
        (["--mass", "0"], ["plant.mass_kg"]),
        (["--set", "trajectory.type=zigzag"], ["trajectory.type", "zigzag"]),
        (["--config", "/nonexistent/axis.yaml"], ["/nonexistent/axis.yaml"]),
        (["--duration", "0"], ["--duration"]),
        (["--domain-id", "400"], ["400"]),
    ],
)
def test_user_errors_exit_2_before_starting(args, words, capsys, monkeypatch, tmp_path):
    started = []
    monkeypatch.setattr(runner.Runner, "_spawn", lambda self, name: started.append(name))
    rc = cli.main(["up", "--bag", str(tmp_path / "b")] + args)
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert (
        err.startswith("pneumatic-cascade: error:") and "\n" not in err and "Traceback" not in err
    )
    for w in words:
        assert w in err
    assert not started


def test_existing_bag_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(runner.Runner, "_spawn", lambda self, name: pytest.fail("started a node"))
    bag = tmp_path / "old"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("x")
    assert cli.main(["up", "--bag", str(bag)]) == 2
    assert "exists" in capsys.readouterr().err


def test_help_lists_the_options(capsys):
    with pytest.raises(SystemExit):
        cli.main(["up", "--help"])
    out = capsys.readouterr().out
    for opt in ("--config", "--set", "--duration", "--bag", "--mass", "--domain-id"):
        assert opt in out


def _last_diagnostics(bag) -> dict:
    """``{node: {key: value}}`` of the last DiagnosticStatus of every node in ``bag``."""
    diags = {}
    for _t, _l, _p, msg in bag.iter_messages(topics=["/diagnostics"], decode=True):
        for st in msg.status:
            diags[st.name] = {kv.key: kv.value for kv in st.values}
    return diags


@pytest.mark.ros
@pytest.mark.slow
def test_short_run(tmp_path):
    """3 s of the real system with overrides: typed parameters, exit codes, closed bag, no
    leftovers."""
    bag = tmp_path / "bag"
    dom = new_domain_id()
    env = ros_env(dom)
    # plumbing, not control: an integer for a float gain, and the trip off (exit 3 on a tripped
    # axis is test_a_tripped_axis_fails_the_run's; a starved machine could trip this run)
    cmd = [
        sys.executable,
        "-m",
        "pneumatic_cascade.cli",
        "up",
        "--no-composed",
        "--duration",
        "3",
        "--bag",
        str(bag),
        "--mass",
        "3",
        "--set",
        "controller.kd_n_s_per_m=250",
        "--set",
        "trajectory.type=sinusoid",
        "--set",
        "controller.max_following_error_m=0",
        "--quiet",
    ]
    p = subprocess.run(cmd, cwd=str(REPO), env=env, capture_output=True, text=True, timeout=240)
    out = p.stdout + p.stderr
    assert p.returncode == 0, out
    assert f"ROS_DOMAIN_ID={dom}" in out
    pids = {m.group(1): int(m.group(2)) for m in re.finditer(r"started (\w+) \(pid (\d+)\)", out)}
    assert list(pids) == list(runner.NODES)
    for name in runner.NODES:
        assert re.search(rf"{name}: exit code 0 \(after SIGINT\)", out), out
    stopped = [m.group(1) for m in re.finditer(r"up: stopping (\w+)", out)]
    want = [n for n in runner.STOP_ORDER if n in runner.NODES]
    assert stopped == want, "the reference source first, the recorder last"
    # the start waited for the recorder's "first message on" lines, not for a time-out
    assert "carrying on" not in out, out
    assert f"bag: {bag.resolve()}" in out
    time.sleep(0.2)
    assert not any(_alive(pid) for pid in pids.values())
    assert not _group_alive(pids["bag_recorder"])

    from pneumatic_cascade.bag import open_bag

    b = open_bag(bag)
    assert b.has_summary and not b.truncated
    cfg = b.metadata_values("pneumatic_cascade")
    assert cfg["plant.mass_kg"] == 3.0 and cfg["controller.kd_n_s_per_m"] == 250.0
    assert cfg["ros_domain_id"] == dom
    counts = b.message_counts
    # plumbing, not timing (the reference is one batch per 10 control periods)
    assert counts["/valve_command"] > 100 and counts["/reference"] > 10
    diags = _last_diagnostics(b)
    assert set(diags) >= set(runner.NODES), "every node published diagnostics"
    assert float(diags["plant_simulator"]["mass_kg"]) == 3.0
    assert _publishers(b)["/joint_states"] == ["/plant_simulator"]


def _publishers(bag) -> dict:
    """``{topic: [publishing nodes]}`` of the bag's ``pneumatic_cascade.publishers`` records."""
    import json

    return {
        v["topic"]: json.loads(v["nodes"])
        for name, v in bag.metadata_records
        if name == "pneumatic_cascade.publishers"
    }


#: The longest ``valve_command`` gap [ms] allowed after the trajectory's first second: half the
#: emulated module's output watchdog (40 ms). A stall is a failure, not a skip.
STALL_MS = 20.0
#: The peak |y - y_d| [mm] allowed (the simulator's runs stay under 2 mm).
PEAK_MM = 5.0
#: Seconds before an incident in which a platform stall counts as its cause (the error peaks
#: within a few hundred ms of a stall held at the valve).
INCIDENT_LEAD_S = 0.5


def _run_times(bag, skip_s: float = 1.0):
    """From the bag, ``skip_s`` or more after the trajectory's start (first ``reference``:
    stamp − time_from_start): (longest ``valve_command`` stamp gap [ms], its start [wall ns],
    first stamp with |y − y_d| over PEAK_MM or None, the start [wall ns])."""
    import numpy as np

    from pneumatic_cascade.analysis.reading import load_run

    run = load_run(bag, streams=["valve_command", "reference", "controller/state"], progress=False)
    cmd, ref = run.stream("valve_command").stamp_ns, run.stream("reference").points
    i = int(np.argmin(ref["log_ns"]))
    origin = int(ref["stamp_ns"][i] - round(ref["tfs"][i] * 1e9))
    t = np.sort(cmd[cmd >= origin + int(skip_s * 1e9)])
    k = int(np.argmax(np.diff(t)))
    st = run.stream("controller/state")
    over = st.stamp_ns[
        (st.stamp_ns >= origin + int(skip_s * 1e9)) & (np.abs(st.cols["y_err_m"]) > PEAK_MM * 1e-3)
    ]
    first = int(over.min()) if over.size else None
    return float(t[k + 1] - t[k]) * 1e-6, int(t[k]), first, origin


def _modbus_up(tmp_path):
    """``up --hardware modbus`` with realistic sensors for 10 s, the floor (``bench.floor``,
    above every thread of the run) beside it: (the process, its output with the floor's
    periods, ``_run_times`` of the bag or None, the floor, the summary's peak [mm] or None)."""
    bag = tmp_path / "bag"
    files = [*ros_default_paths(), REPO / "config" / "sensors_realistic.yaml"]
    cmd = [sys.executable, "-m", "pneumatic_cascade.cli", "up", "--hardware", "modbus"]
    for f in files:
        cmd += ["--config", str(f)]
    cmd += ["--duration", "10", "--bag", str(bag), "--quiet", "--summary"]
    floor = Floor().start()
    try:
        p = subprocess.run(
            cmd, cwd=str(REPO), env=ros_env(new_domain_id()), capture_output=True, text=True,
            timeout=300,
        )  # fmt: skip
    finally:
        fl = floor.stop()
    times = None
    if (bag / "metadata.yaml").exists():
        try:
            times = _run_times(bag)
        except Exception:  # noqa: BLE001 - an unreadable bag fails the caller, with the output
            times = None
    out = p.stdout + p.stderr + "\n" + describe(fl, times[3] if times else None)
    m = re.search(r"tracking error\s+peak ([\d.]+) mm", out)
    return p, out, times, fl, (float(m.group(1)) if m else None)


@pytest.mark.ros
@pytest.mark.slow
def test_up_hardware_modbus_runs_the_paper_scenario_through_the_emulated_module(tmp_path):
    """``up --hardware modbus``: the emulated I/O module first, the valve driver in the
    simulator's place (one process), realistic sensors, 10 s. It ends with exit 0, or with
    runner.EXIT_TRIPPED and the trip's line; the emulator started first and stopped last, no
    process left; the bag is whole and readable, its records name the valve driver as the
    sensors' publisher; after a run that did not trip the driver's output is enabled without a
    fault. The tracking goals (no trip, no stall, peak within PEAK_MM) do not hold on every run
    yet: test_acceptance_up_hardware_modbus_never_stalls_or_trips judges them."""
    p, out, times, _fl, peak = _modbus_up(tmp_path)
    assert p.returncode in (0, runner.EXIT_TRIPPED), out
    if p.returncode == runner.EXIT_TRIPPED:
        assert re.search(r"^tripped at t = \d+\.\d+ s: ", p.stdout, re.M), out
    pids = {m.group(1): int(m.group(2)) for m in re.finditer(r"started (\w+) \(pid (\d+)\)", out)}
    assert list(pids) == [runner.EMULATOR, runner.CONTAINER], out
    stopped = [m.group(1) for m in re.finditer(r"up: stopping (\w+)", out)]
    assert stopped == [runner.CONTAINER, runner.EMULATOR], out
    time.sleep(0.2)
    assert not any(_alive(pid) for pid in pids.values())

    from pneumatic_cascade.bag import open_bag

    b = open_bag(tmp_path / "bag")
    assert b.has_summary and not b.truncated
    assert _publishers(b)["/joint_states"] == ["/valve_driver"]
    assert b.metadata_values("pneumatic_cascade")["driver.backend"] == "modbus_tcp"
    assert times is not None and peak is not None, out
    if p.returncode == 0:
        diags = _last_diagnostics(b)
        assert diags["valve_driver"]["output"] == "enabled", out
        assert diags["valve_driver"]["fault"] == "-", out


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.acceptance
def test_acceptance_up_hardware_modbus_never_stalls_or_trips(tmp_path):
    """Issue goal, not met on every run yet (figures: docs/performance.md): no trip, no
    ``valve_command`` gap of STALL_MS after the first second, peak within PEAK_MM. A failure
    within INCIDENT_LEAD_S after the platform floor stalled is an xfail that names the floor's
    periods; any other is a failure. ``pytest -m acceptance``."""
    p, out, times, fl, peak = _modbus_up(tmp_path)
    assert times is not None and peak is not None, out
    loop_failures = []
    if p.returncode == runner.EXIT_TRIPPED:
        loop_failures.append("tripped (exit 3)")
    if times[0] >= STALL_MS:
        loop_failures.append(f"valve_command gap {times[0]:.1f} ms")
    if peak >= PEAK_MM:
        loop_failures.append(f"peak {peak} mm")
    gap_ms, gap_at, first_over, origin = times
    at = first_over if first_over is not None else gap_at
    hits = stalls_in(fl, at - int(INCIDENT_LEAD_S * 1e9), at + int(gap_ms * 1e6))
    if loop_failures and hits:
        # the platform itself (the floor, above every thread of the run) woke late just before
        pytest.xfail(
            f"{', '.join(loop_failures)} at t = {(at - origin) * 1e-9:.2f} s, after the "
            "platform stalled: "
            + ", ".join(f"cpu{c} {d * 1e-6:.1f} ms at t = {(t0 - origin) * 1e-9:.2f} s"
                        for t0, d, c in hits)
            + f"\n{describe(fl, origin)}"
        )  # fmt: skip
    assert not loop_failures, out


@pytest.mark.ros
@pytest.mark.slow
def test_composed_run_is_one_process_with_the_same_contract(tmp_path):
    """``up --composed``: one process (axis_container) runs the four nodes with the overrides; it
    exits 0 after SIGINT, the bag is closed and holds every node's diagnostics, every contract
    stream and a reference that started after the loop's streams were recorded."""
    bag = tmp_path / "bag"
    dom = new_domain_id()
    env = ros_env(dom)
    cmd = [
        sys.executable,
        "-m",
        "pneumatic_cascade.cli",
        "up",
        "--composed",
        "--duration",
        "3",
        "--bag",
        str(bag),
        "--mass",
        "3",
        "--set",
        "controller.kd_n_s_per_m=250",
        "--set",
        "controller.max_following_error_m=0",
        "--quiet",
    ]  # the trip off: as test_short_run
    p = subprocess.run(cmd, cwd=str(REPO), env=env, capture_output=True, text=True, timeout=240)
    out = p.stdout + p.stderr
    assert p.returncode == 0, out
    pids = {m.group(1): int(m.group(2)) for m in re.finditer(r"started (\w+) \(pid (\d+)\)", out)}
    assert list(pids) == [runner.CONTAINER], out
    assert re.search(r"axis_container: exit code 0 \(after SIGINT\)", out), out
    time.sleep(0.2)
    assert not _alive(pids[runner.CONTAINER]) and not _group_alive(pids[runner.CONTAINER])

    from pneumatic_cascade.bag import open_bag
    from pneumatic_cascade.core.topics import ALL_TOPICS

    b = open_bag(bag)
    assert b.has_summary and not b.truncated
    cfg = b.metadata_values("pneumatic_cascade")
    assert cfg["plant.mass_kg"] == 3.0 and cfg["controller.kd_n_s_per_m"] == 250.0
    counts = b.message_counts
    for t in ALL_TOPICS:
        assert counts.get("/" + t.name.lstrip("/"), 0) > 0, (t.name, counts)
    assert counts["/valve_command"] > 1000
    first = {}
    for topic, log_ns, _p, _d in b.iter_messages():
        first.setdefault(topic, log_ns)
    assert first["/reference"] > max(first["/joint_states"], first["/valve_command"]), (
        "the trajectory starts after the loop's streams are recorded"
    )
    diags = _last_diagnostics(b)
    assert set(diags) >= set(runner.NODES), "every node published diagnostics"
    assert float(diags["plant_simulator"]["mass_kg"]) == 3.0
    assert _publishers(b)["/joint_states"] == ["/plant_simulator"]


@pytest.mark.ros
def test_composed_config_error_is_one_line_and_closes_the_bag(tmp_path):
    """A bad value given to the container ends it with exit code 2 and one line naming the key and
    the value (no traceback); the recorder, made before the node that refused, closes its bag."""
    from pneumatic_cascade.bag import open_bag
    from pneumatic_cascade.core.config import ros_default_paths

    bag = tmp_path / "bag"
    env = ros_env(new_domain_id())
    cmd = [sys.executable, "-m", "pneumatic_cascade.nodes.axis_container", "--ros-args"]
    for f in ros_default_paths():
        cmd += ["--params-file", str(f)]
    cmd += ["-p", "plant.mass_kg:=-1.0", "-p", f"recorder.output_path:={bag}"]
    p = subprocess.run(cmd, cwd=str(REPO), env=env, capture_output=True, text=True, timeout=60)
    out = p.stdout + p.stderr
    assert p.returncode == 2, out
    assert "Traceback" not in out, out
    errors = [ln for ln in out.splitlines() if "ERROR" in ln]
    assert len(errors) == 1 and "plant.mass_kg" in errors[0] and "-1" in errors[0], out
    b = open_bag(bag)
    assert b.has_summary and not b.truncated


# --------------------------------------------------------------------------- bag summary (ROS-free)
@pytest.fixture(scope="module")
def offline_bag(tmp_path_factory):
    """``simulate --bag``'s bag of 8.5 s of the default configuration, and the simulation."""
    from pneumatic_cascade.bag.offline import OfflineBagWriter
    from pneumatic_cascade.core.config import load_config
    from pneumatic_cascade.core.simulation import simulate

    cfg = load_config(default_paths(), {"simulation.duration_s": 8.5})
    path = tmp_path_factory.mktemp("offline") / "bag"
    w = OfflineBagWriter(path, cfg)
    res = simulate(cfg, on_tick=w.on_tick)
    w.close()
    return path, res


def test_summary_separates_sent_from_received_commands(tmp_path):
    """A bag with source timestamps: the as-sent period and latency come from ``publish_time``
    (when the controller sent each command), the received ones from ``log_time`` (the recorder's
    reception, with its own jitter); the two are not mixed up."""
    from pneumatic_cascade.analysis.summary import format_summary, summarize_run
    from pneumatic_cascade.bag import BagWriter
    from pneumatic_cascade.bag.cdr import JointState, encode_joint_state
    from pneumatic_cascade.core import topics as T

    p = tmp_path / "sent.mcap"
    t0 = 1_800_000_000 * 10**9
    with BagWriter(p) as w:
        w.add_topic("/valve_command", T.VALVE_COMMAND.msg_type)
        for k in range(1000):
            stamp = t0 + k * 10**6  # the sample's time, 1 ms grid
            sent = stamp + 300_000  # sent 0.3 ms after the sample, always
            rx = sent + (900_000 if k % 10 == 5 else 50_000)  # the recorder late on 1 in 10
            m = JointState(stamp, ("valve",), (5.0,), (), (), "")
            w.write("/valve_command", encode_joint_state(m), rx, publish_time_ns=sent)
    s = summarize_run(p)
    assert s["command_period_sent_ms"]["max"] == pytest.approx(1.0, abs=1e-9)
    assert s["latency_sent_ms"]["p50"] == pytest.approx(0.3, abs=1e-9)
    assert s["latency_sent_ms"]["max"] == pytest.approx(0.3, abs=1e-9)
    assert s["latency_ms"]["max"] == pytest.approx(1.2, abs=1e-9)
    assert s["command_period_ms"]["max"] == pytest.approx(1.85, abs=1e-9)
    assert "as sent" in format_summary(s)


def test_summary_of_an_offline_run_matches_the_simulation(offline_bag):
    from pneumatic_cascade.analysis.summary import format_summary, summarize_run

    path, res = offline_bag
    s = summarize_run(path)
    m = res.metrics()
    assert s["bag_complete"] and s["window_covered"]
    assert s["window_s"] == m["window_s"]
    assert (
        s["commands"] == res.ticks and s["ticks_fraction"] == pytest.approx(1.0) and s["ticks_ok"]
    )
    assert s["missed_ticks"] == 0
    assert s["peak_error_m"] == pytest.approx(m["peak_error_m"], rel=1e-12)
    assert s["rms_error_m"] == pytest.approx(m["rms_error_m"], rel=1e-12)
    assert s["command_period_ms"]["p99"] == pytest.approx(1.0, abs=1e-6)
    assert s["latency_ms"]["max"] == 0.0  # offline: command stamp = log time
    assert s["latency_sent_ms"] is None  # and no source timestamps
    assert s["error_source"].startswith("controller/state")
    assert s["config_source"] == "pneumatic_cascade" and s["mass_kg"] == 1.0
    text = format_summary(s)
    assert "100.00 %" in text and f"{m['peak_error_m'] * 1e3:.3f} mm" in text


def test_summary_without_controller_state_uses_joint_states(offline_bag, tmp_path):
    from pneumatic_cascade.analysis.summary import summarize_run
    from pneumatic_cascade.bag import BagWriter, open_bag

    path, res = offline_bag
    src = open_bag(path)
    out = tmp_path / "no_state.mcap"
    with BagWriter(out) as w:
        for name, values in src.metadata_records:
            if name != "rosbag2":
                w.write_metadata(values, name=name)
        for name, info in src.topics.items():
            if name != "/controller/state":
                w.add_topic(name, info.msg_type, info.qos)
        for name, log_ns, pub_ns, data in src.iter_messages():
            if name != "/controller/state":
                w.write(name, data, log_ns, pub_ns)
    s = summarize_run(out)
    assert s["error_source"].startswith("joint_states")
    assert s["peak_error_m"] == pytest.approx(res.metrics()["peak_error_m"], rel=1e-9)


def test_summary_of_a_bag_with_a_time_window(offline_bag):
    from pneumatic_cascade.analysis.summary import summarize_run
    from pneumatic_cascade.bag import open_bag

    path, _res = offline_bag
    t0 = open_bag(path).start_time
    s = summarize_run(path, log_window=(t0 + 1_000_000_000, t0 + 3_000_000_000))
    assert s["commands"] == 2001 and s["command_span_s"] == pytest.approx(2.0)


def test_realtime_gives_the_child_sched_fifo_or_says_why(tmp_path):
    """``up --realtime``: the child runs SCHED_FIFO at its priority where permitted; where not, the
    child still starts (normal scheduling) and one log line says why."""
    logs = []
    r = runner.Runner(default_paths(), {}, tmp_path / "bag", 42, log=logs.append, realtime=True)
    pre = runner._preexec(0, runner.REALTIME_PRIORITIES["cascade_controller"])
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(5)"], preexec_fn=pre)
    try:
        r._check_realtime(
            "cascade_controller", child.pid, runner.REALTIME_PRIORITIES["cascade_controller"]
        )
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
            permitted = True
        except PermissionError:
            permitted = False
        if permitted:
            assert os.sched_getscheduler(child.pid) == os.SCHED_FIFO
            assert (
                r.realtime_applied
                == {"cascade_controller": runner.REALTIME_PRIORITIES["cascade_controller"]}
                and not logs
            )
        else:
            assert r.realtime_applied == {} and "not permitted" in logs[0]
    finally:
        child.kill()
        child.wait()


def test_controller_runs_above_the_simulator_and_the_trajectory():
    """The order of runner.REALTIME_PRIORITIES: a simulator (or valve driver) above the controller
    pre-empts it mid-computation through its DDS receive thread (docs/performance.md)."""
    p = runner.REALTIME_PRIORITIES
    assert p["cascade_controller"] > p["plant_simulator"] > p["trajectory_generator"] > 0
    assert runner.CONTAINER_PRIORITY == p["cascade_controller"]


def test_up_asks_for_realtime_scheduling_by_default():
    """``up`` runs the control loop SCHED_FIFO where permitted unless ``--no-realtime`` (it keeps
    the ticks under CPU load, docs/performance.md)."""
    from pneumatic_cascade.cli import build_parser

    p = build_parser()
    assert p.parse_args(["up"]).realtime is True
    assert p.parse_args(["up", "--realtime"]).realtime is True
    assert p.parse_args(["up", "--no-realtime"]).realtime is False


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("mode", ["--composed", "--no-composed"])
def test_a_tripped_axis_fails_the_run(tmp_path, mode):
    """A following-error limit of 0.1 mm trips during the soft start: ``up`` exits with
    runner.EXIT_TRIPPED, prints "tripped at t = ... s: <reason>" (read from the bag, one process
    or four), the controller logged the trip once at ERROR, and ``analyze`` reads the same trip."""
    import json

    bag = tmp_path / "bag"
    cmd = [
        sys.executable,
        "-m",
        "pneumatic_cascade.cli",
        "up",
        mode,
        "--duration",
        "3",
        "--bag",
        str(bag),
        "--set",
        "controller.max_following_error_m=0.0001",
    ]
    p = subprocess.run(
        cmd,
        cwd=str(REPO),
        env=ros_env(new_domain_id()),
        capture_output=True,
        text=True,
        timeout=240,
    )
    out = p.stdout + p.stderr
    assert p.returncode == runner.EXIT_TRIPPED, out
    m = re.search(
        r"^tripped at t = (\d+\.\d+) s: following error (-?\d+\.\d) mm beyond "
        r"controller\.max_following_error_m = 0\.0001 m",
        p.stdout,
        re.M,
    )
    assert m, out
    t_trip = float(m.group(1))
    assert 0.0 < t_trip < 10.0 and abs(float(m.group(2))) >= 0.1, out
    errors = [ln for ln in p.stderr.splitlines() if "ERROR" in ln and "[cascade_controller]" in ln]
    assert len(errors) == 1 and "following error" in errors[0], out
    assert f"bag: {bag.resolve()}" in out
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pneumatic_cascade.cli",
            "analyze",
            str(bag),
            "--no-plots",
            "--json",
            str(tmp_path / "a.json"),
        ],
        cwd=str(REPO),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    f = json.loads((tmp_path / "a.json").read_text())[0]["faults"]
    assert f["tripped"] and f"{f['trip']['t_s']:.3f}" == m.group(1), f
    assert f["spans"][-1]["trip"] and f["spans"][-1]["until_end"], f


@pytest.mark.ros
@pytest.mark.slow
def test_a_transient_safe_voltage_span_is_reported_and_the_run_succeeds(tmp_path):
    """The plant simulator stalls (SIGSTOP) for 60 ms while the axis runs: the controller holds
    the safe voltage on its stale samples and runs again after them. The trip is off, so the axis
    does not end latched: ``up`` exits 0 and prints the span with its reason."""
    import queue
    import signal
    import threading

    bag = tmp_path / "bag"
    cmd = [
        sys.executable,
        "-m",
        "pneumatic_cascade.cli",
        "up",
        "--no-composed",
        "--duration",
        "3",
        "--bag",
        str(bag),
        "--quiet",
        "--set",
        "controller.max_following_error_m=0",
    ]
    p = subprocess.Popen(
        cmd,
        cwd=str(REPO),
        env=ros_env(new_domain_id()),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: "queue.Queue[str]" = queue.Queue()
    out: list = []

    def pump():
        for ln in p.stdout:
            out.append(ln)
            lines.put(ln)

    threading.Thread(target=pump, daemon=True).start()
    try:
        sim_pid, deadline = None, time.monotonic() + 180
        while True:
            ln = lines.get(timeout=max(0.1, deadline - time.monotonic()))
            m = re.search(r"started plant_simulator \(pid (\d+)\)", ln)
            if m:
                sim_pid = int(m.group(1))
            if "running for 3 s" in ln:
                break
        assert sim_pid is not None, "".join(out)
        os.kill(sim_pid, signal.SIGSTOP)
        time.sleep(0.06)  # the stall injected, not a wait for a condition
        os.kill(sim_pid, signal.SIGCONT)
        rc = p.wait(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    time.sleep(0.1)  # let the pump thread take the last lines
    text = "".join(out)
    assert rc == 0, text
    assert "tripped at" not in text, text
    from pneumatic_cascade.analysis.faults import faults_of_bag

    assert re.search(
        r"^safe voltage t = \d+\.\d{3} s \.\. \d+\.\d{3} s \(\d+\.\d{3} s, \d+ commands\): "
        r".*sensor sample",
        text,
        re.M,
    ), (text, faults_of_bag(bag))


def test_a_trip_while_starting_ends_the_wait_for_running(tmp_path):
    """The controller's first law run tripped (its reference came late): it will not report
    running, so ``up`` stops waiting at its trip line instead of after RUNNING_TIMEOUT_S."""
    r = runner.Runner(default_paths(), {}, tmp_path / "bag", 42, output=None)
    line = (
        "[ERROR] [1.0] [cascade_controller]: safe voltage 5 V: following error 185.4 mm beyond "
        "controller.max_following_error_m = 0.05 m (latched: deactivate and activate the "
        "controller to reset)"
    )
    script = f"import sys, time; print({line!r}, flush=True); time.sleep(30)"
    popen = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    proc = runner.NodeProcess("cascade_controller", [], popen, time.monotonic())
    pump = threading.Thread(target=r._pump, args=(proc,), daemon=True)
    pump.start()
    try:
        t0 = time.monotonic()
        assert not r._wait_ready(proc, runner.RUNNING_TIMEOUT_S, None)
        assert time.monotonic() - t0 < runner.RUNNING_TIMEOUT_S / 2
        assert "following error 185.4 mm" in proc.trip_line
    finally:
        popen.kill()
        popen.wait()
