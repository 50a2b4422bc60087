#!/usr/bin/env python3
"""``make soak``: the axis for a long run under the disturbances of a live ROS system, then a
full read-back of its bag.

Runs ``up``'s machinery (:class:`pneumatic_cascade.cli.up.Runner`, default configuration, 1 kHz,
SCHED_FIFO where permitted) for ``--minutes`` (default 30), composed unless ``--no-composed``.
Every minute, at :data:`JOIN_AT_S` a new process joins the domain with a bare rclpy node for
:data:`JOIN_STAY_S`, and at :data:`SET_AT_S` one sets ``controller.kd_n_s_per_m`` one
:data:`SET_STEP` higher and, :data:`SET_HOLD_S` later, back; each reports its system-clock times.

The summary (``--json OUT``: as JSON): messages per topic, in the bag and recorded against the
publisher-side counts of each node's last ``/diagnostics``; the longest ``valve_command`` gap by
publish time and by stamp, the longest ``joint_states`` gap by publish time (a stalled sensor path
shows in it), and both publish-time gaps within :data:`EVENT_WINDOW_S` after each event; control
ticks and trips; peak and RMS |y − y_d| after the soft start; each node's ``VmRSS`` at the start
and the end; the read-back (``rosbags`` ``AnyReader`` counts against the summary, ``analyze``).

Exit code: 0; 1 when the run failed (a node exited, a child failed, the bag is not closed, a
read-back disagrees); 3 when the controller tripped.

    .venv/bin/python scripts/soak.py [--minutes 30] [--no-composed] [--bag PATH] [--keep]
                                     [--json OUT] [--domain-id N] [--verbose]
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import threading
import time
from array import array
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pneumatic_cascade.cli.up import EXIT_TRIPPED  # noqa: E402
from pneumatic_cascade.core import topics as T  # noqa: E402

#: Seconds into each minute at which a bare node joins, and how long it stays [s].
JOIN_AT_S = 20.0
JOIN_STAY_S = 3.0
#: Seconds into each minute at which a parameter set starts; the gain, its relative step, and how
#: long the changed value stays before it is set back [s].
SET_AT_S = 50.0
SET_KEY = "controller.kd_n_s_per_m"
SET_STEP = 0.01
SET_HOLD_S = 1.0
SET_NODE = "/cascade_controller"
#: Window after each join, leave and set in which the longest command gap is reported [s].
EVENT_WINDOW_S = 2.0
#: A child that has not ended after this long is killed (and the run fails) [s].
CHILD_TIMEOUT_S = 60.0
_NS = 1_000_000_000


# ----------------------------------------------------------------------------- pure helpers
def longest_gap(
    times_ns: Sequence[int], lo_ns: Optional[int] = None, hi_ns: Optional[int] = None
) -> Optional[Tuple[int, int]]:
    """``(gap_ns, start_ns)`` of the longest gap between consecutive sorted ``times_ns`` that
    overlaps ``[lo_ns, hi_ns]`` (a gap that begins before the window and ends in it counts);
    None without two times there."""
    import numpy as np

    t = np.asarray(times_ns, dtype=np.int64)
    if t.size < 2:
        return None
    a, b = t[:-1], t[1:]
    keep = np.ones(a.size, bool)
    if lo_ns is not None:
        keep &= b >= lo_ns
    if hi_ns is not None:
        keep &= a <= hi_ns
    if not keep.any():
        return None
    d = (b - a)[keep]
    k = int(np.argmax(d))
    return int(d[k]), int(a[keep][k])


def published_counts(last: Dict[str, Dict[str, str]]) -> Dict[str, Tuple[int, str]]:
    """Publisher-side message counts per contract topic from the nodes' last diagnostics values
    (``{node: {key: value}}``): ``{topic: (count, how)}``; topics without a counter are absent."""
    out: Dict[str, Tuple[int, str]] = {}
    sim = last.get("plant_simulator")
    if sim and "ticks" in sim and "idle_ticks" in sim:
        n = int(sim["ticks"]) - int(sim["idle_ticks"])
        for t in (T.JOINT_STATES, T.CHAMBER1_PRESSURE, T.CHAMBER2_PRESSURE):
            out[t.name] = (n, "plant_simulator ticks - idle_ticks")
    ctrl = last.get("cascade_controller")
    if ctrl and "commands_computed" in ctrl and "safe_voltage_count" in ctrl:
        computed, safe = int(ctrl["commands_computed"]), int(ctrl["safe_voltage_count"])
        out[T.VALVE_COMMAND.name] = (
            computed + safe,
            "cascade_controller commands_computed + safe_voltage_count",
        )
        out[T.CONTROLLER_STATE.name] = (computed, "cascade_controller commands_computed")
    traj = last.get("trajectory_generator")
    if traj and "published" in traj:
        out[T.REFERENCE.name] = (int(traj["published"]), "trajectory_generator published")
    return out


def rss_kib(pid: int) -> Optional[int]:
    """Resident memory of ``pid`` [KiB] (``VmRSS``), None if it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


# ----------------------------------------------------------------------------- the children
def child_join(name: str, seconds: float) -> int:
    """A bare rclpy node: joins the domain, stays ``seconds``, leaves; prints its times."""
    join_ns = time.time_ns()
    import rclpy

    rclpy.init()
    node = rclpy.create_node(name)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    leave_ns = time.time_ns()
    node.destroy_node()
    rclpy.try_shutdown()
    print(json.dumps({"join_ns": join_ns, "leave_ns": leave_ns}), flush=True)
    return 0


def child_set(name: str, target: str, key: str, step: float, hold_s: float) -> int:
    """Join, set ``key`` of ``target`` to (1 + step) x its value, hold, set it back; prints the
    times and results. Exit 1 if a service or a set failed."""
    join_ns = time.time_ns()
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    rclpy.init()
    node = rclpy.create_node(name)
    out: Dict[str, Any] = {"join_ns": join_ns, "sets": []}
    rc = 1
    try:
        client = AsyncParameterClient(node, target)
        if not client.wait_for_services(timeout_sec=30.0):
            out["error"] = f"no parameter services of {target}"
            return rc

        def call(future):
            rclpy.spin_until_future_complete(node, future, timeout_sec=10.0)
            if not future.done():
                raise TimeoutError("parameter service call timed out")
            return future.result()

        value = call(client.get_parameters([key])).values[0].double_value
        out["value"] = value
        for i, v in enumerate((value * (1.0 + step), value)):
            if i:
                end = time.monotonic() + hold_s
                while time.monotonic() < end:
                    rclpy.spin_once(node, timeout_sec=0.05)
            t_ns = time.time_ns()
            res = call(client.set_parameters([Parameter(key, value=v)])).results[0]
            out["sets"].append(
                {"t_ns": t_ns, "value": v, "successful": bool(res.successful), "reason": res.reason}
            )
        rc = 0 if all(s["successful"] for s in out["sets"]) else 1
    except Exception as exc:  # noqa: BLE001 - reported in the summary, the run fails
        out["error"] = f"{type(exc).__name__}: {exc}"
    finally:
        out["leave_ns"] = time.time_ns()
        node.destroy_node()
        rclpy.try_shutdown()
        print(json.dumps(out), flush=True)
    return rc


class Event:
    """One child process of the run (a join or a parameter set) and what it reported."""

    def __init__(self, kind: str, index: int, argv: List[str], env: Dict[str, str]):
        self.kind, self.index = kind, index
        self.spawn_ns = time.time_ns()
        self.started = time.monotonic()
        self.proc = subprocess.Popen(
            argv,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.rc: Optional[int] = None
        self.report: Dict[str, Any] = {}
        self.output = ""

    def poll(self, wait_s: Optional[float] = None) -> bool:
        """True once the child has ended and is reaped. ``wait_s``: wait that long for it first;
        a child still running then, or after :data:`CHILD_TIMEOUT_S`, is killed (the run fails)."""
        if self.rc is not None:
            return True
        if wait_s is not None:
            try:
                self.proc.wait(wait_s)
            except subprocess.TimeoutExpired:
                pass
        if self.proc.poll() is None:
            if wait_s is None and time.monotonic() - self.started < CHILD_TIMEOUT_S:
                return False
            self.proc.kill()
        self.output = self.proc.communicate()[0]
        self.rc = self.proc.returncode
        for line in reversed(self.output.splitlines()):
            if line.startswith("{"):
                try:
                    self.report = json.loads(line)
                except ValueError:
                    pass
                break
        return True

    def windows(self) -> List[Tuple[str, int]]:
        """(what, start_ns) of each disturbance this child made: its join (every child is a new
        participant), and its leave or its parameter sets."""
        r = self.report
        out = [("join", int(r.get("join_ns", self.spawn_ns)))]
        if self.kind == "join" and "leave_ns" in r:
            out.append(("leave", int(r["leave_ns"])))
        for i, st in enumerate(r.get("sets", [])):
            out.append(("set" if i == 0 else "set back", int(st["t_ns"])))
        return out


# ----------------------------------------------------------------------------- read-back
def read_bag_times(bag_path) -> Dict[str, Any]:
    """One pass over the bag (raw): publish times per topic, command stamps, and the publish time
    of each /diagnostics message by its log time."""
    import numpy as np

    from pneumatic_cascade.bag import open_bag

    pub: Dict[str, array] = {}
    stamps = array("q")
    diag_pub: Dict[int, int] = {}
    for chunk in open_bag(bag_path).iter_chunks():
        for topic, log_ns, pub_ns, data, *_ in chunk:
            a = pub.get(topic)
            if a is None:
                a = pub[topic] = array("q")
            a.append(pub_ns)
            name = topic.lstrip("/")
            if name == T.VALVE_COMMAND.name:
                sec = int.from_bytes(data[4:8], "little", signed=True)
                nsec = int.from_bytes(data[8:12], "little")
                stamps.append(sec * _NS + nsec)
            elif name == T.DIAGNOSTICS.name:
                diag_pub[log_ns] = pub_ns
    return {
        "pub": {k: np.sort(np.frombuffer(v, dtype=np.int64)) for k, v in pub.items()},
        "cmd_stamps": np.sort(np.frombuffer(stamps, dtype=np.int64)),
        "diag_pub": diag_pub,
    }


def rosbags_counts(bag_path) -> Dict[str, int]:
    """Every message of the bag counted by rosbags' AnyReader (no deserialisation)."""
    from rosbags.highlevel import AnyReader

    counts: Dict[str, int] = {}
    with AnyReader([Path(bag_path)]) as reader:
        for conn, _t, _raw in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
    return counts


def analyze_json(bag_path, window: Tuple[float, float], out_path: Path) -> Dict[str, Any]:
    """``pneumatic-cascade analyze BAG --window T0:T1 --json`` (a subprocess, as a user runs it)."""
    cmd = [
        sys.executable,
        "-m",
        "pneumatic_cascade.cli",
        "analyze",
        str(bag_path),
        "--no-plots",
        "--quiet",
        "--window",
        f"{window[0]:g}:{window[1]:g}",
        "--json",
        str(out_path),
    ]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"analyze exited {p.returncode}: {p.stderr.strip()[-500:]}")
    return json.loads(out_path.read_text())[0]


# ----------------------------------------------------------------------------- the run
def run_soak(a) -> Tuple[Dict[str, Any], int]:
    from pneumatic_cascade.analysis.faults import format_faults
    from pneumatic_cascade.analysis.summary import summarize_run
    from pneumatic_cascade.cli.up import Runner, resolve_domain_id, signal_name
    from pneumatic_cascade.core.config import load_config, ros_default_paths

    tmp = None
    if a.bag:
        bag = Path(a.bag)
        if bag.exists() and (not bag.is_dir() or any(bag.iterdir())):
            raise SystemExit(f"--bag {bag}: exists already")
    else:
        tmp = Path(tempfile.mkdtemp(prefix="soak_"))
        bag = tmp / "bag"
    cfg = load_config(ros_default_paths())
    domain = resolve_domain_id(a.domain_id)

    def log(m):
        print(f"# {m}", file=sys.stderr, flush=True)

    runner = Runner(
        ros_default_paths(),
        {},
        bag,
        domain,
        output=sys.stderr if a.verbose else None,
        log=log,
        realtime=True,
        composed=not a.no_composed,
    )
    duration_s = 60.0 * a.minutes
    schedule = sorted(
        [
            (60.0 * k + JOIN_AT_S, "join", k)
            for k in range(math.ceil(a.minutes))
            if 60.0 * k + JOIN_AT_S + JOIN_STAY_S < duration_s
        ]
        + [
            (60.0 * k + SET_AT_S, "set", k)
            for k in range(math.ceil(a.minutes))
            if 60.0 * k + SET_AT_S + SET_HOLD_S < duration_s
        ]
    )
    me = str(Path(__file__).resolve())
    events: List[Event] = []
    rss: Dict[str, Dict[str, Optional[int]]] = {}
    stop = threading.Event()
    ok = False
    try:
        if not runner.start(stop):
            log("the axis did not start")
            return {"error": "the axis did not start"}, 1
        for p in runner.procs:
            rss[p.name] = {"start_kib": rss_kib(p.pid), "pid": p.pid}
        log(
            f"running {a.minutes:g} min ({'one process' if runner.composed else 'four processes'}, "
            f"ROS_DOMAIN_ID={domain}, bag {runner.bag_path}); {len(schedule)} joins/sets"
        )
        pending = list(schedule)
        progress = {"minute": 0}

        def on_poll(elapsed):
            while pending and elapsed >= pending[0][0]:
                _at, kind, k = pending.pop(0)
                name = f"soak_visitor_{k}" if kind == "join" else f"soak_setter_{k}"
                argv = [sys.executable, me, "--child", kind, "--child-name", name]
                events.append(Event(kind, k, argv, runner.env()))
            for ev in events:
                ev.poll()
            if elapsed >= 60.0 * (progress["minute"] + 1):
                progress["minute"] += 1
                log(f"{progress['minute']} of {a.minutes:g} min, {len(events)} joins/sets so far")

        ok = runner.run(duration_s, stop, on_poll=on_poll)
        for p in runner.procs:
            rss[p.name]["end_kib"] = rss_kib(p.pid)
    except KeyboardInterrupt:
        log("interrupted: stopping")
    finally:
        for ev in events:
            ev.poll(wait_s=10.0)
        codes = runner.stop()
    failed = [f"{n}: {signal_name(rc)}" for n, rc in codes.items() if rc != 0]

    # ------------------------------------------------------------------ read-back and figures
    log("reading the bag back")
    s = summarize_run(runner.bag_path)
    times = read_bag_times(runner.bag_path)
    cmd_topic = next((t for t in times["pub"] if t.lstrip("/") == T.VALVE_COMMAND.name), None)
    cmd_pub = times["pub"].get(cmd_topic) if cmd_topic else None
    js_topic = next((t for t in times["pub"] if t.lstrip("/") == T.JOINT_STATES.name), None)
    js_pub = times["pub"].get(js_topic) if js_topic else None

    # recorded against published, up to each node's last diagnostics (its publish time)
    last_status: Dict[str, Tuple[int, Dict[str, str]]] = {}
    for node, series in s["diagnostics_series"].items():
        if series:
            log_ns, values = series[-1]
            last_status[node] = (times["diag_pub"].get(log_ns, log_ns), values)
    pub_counts = published_counts({n: v for n, (_t, v) in last_status.items()})
    node_of = {
        T.JOINT_STATES.name: "plant_simulator",
        T.CHAMBER1_PRESSURE.name: "plant_simulator",
        T.CHAMBER2_PRESSURE.name: "plant_simulator",
        T.VALVE_COMMAND.name: "cascade_controller",
        T.CONTROLLER_STATE.name: "cascade_controller",
        T.REFERENCE.name: "trajectory_generator",
    }
    import numpy as np

    topics: Dict[str, Any] = {}
    for topic, n in sorted(s["message_counts"].items()):
        name = topic.lstrip("/")
        row: Dict[str, Any] = {"in_bag": n}
        if name in pub_counts:
            count, how = pub_counts[name]
            until = last_status[node_of[name]][0]
            rec = int(np.searchsorted(times["pub"][topic], until, side="right"))
            row.update(
                published_until_last_diagnostics=count,
                recorded_until_then=rec,
                lost=count - rec,
                counted_by=how,
            )
        else:
            row["published"] = "no publisher-side count"
        topics[topic] = row

    soft = cfg.trajectory.soft_start_s
    with tempfile.TemporaryDirectory(prefix="soak_analyze_") as d:
        try:
            an = analyze_json(runner.bag_path, (soft, duration_s + 60.0), Path(d) / "a.json")
        except (RuntimeError, ValueError, OSError) as exc:
            an = {"error": str(exc)}
    # times from the trajectory start, as analyze and the trips report them
    t0 = (an.get("time_origin") or {}).get("stamp_ns")
    if t0 is None:
        t0 = int(times["cmd_stamps"][0]) if times["cmd_stamps"].size else 0
    gap_pub = s["command_period_sent_ms"] or s["command_period_ms"]
    gs = longest_gap(times["cmd_stamps"])
    gjs = longest_gap(js_pub) if js_pub is not None else None
    ev_rows = []
    for ev in events:
        for what, at in ev.windows():
            end = at + int(EVENT_WINDOW_S * _NS)
            g = longest_gap(cmd_pub, at, end) if cmd_pub is not None else None
            gj = longest_gap(js_pub, at, end) if js_pub is not None else None
            ev_rows.append(
                {
                    "kind": ev.kind,
                    "index": ev.index,
                    "what": what,
                    "at_ns": at,
                    "at_s": (at - t0) / _NS,
                    "rc": ev.rc,
                    "longest_gap_ms": g[0] / 1e6 if g else None,
                    "longest_gap_at_s": (g[1] - t0) / _NS if g else None,
                    "longest_sensor_gap_ms": gj[0] / 1e6 if gj else None,
                    "report": ev.report,
                    **({"output": ev.output[-1000:]} if ev.rc != 0 else {}),
                }
            )
    rb = rosbags_counts(runner.bag_path)
    summary = {
        "minutes": a.minutes,
        "processes": "one (axis_container)" if runner.composed else "four",
        "scheduling": runner.realtime_applied or "normal (SCHED_OTHER)",
        "bag": str(runner.bag_path),
        "bag_complete": s["bag_complete"],
        "node_exit": codes,
        "failed": failed,
        "topics": topics,
        "longest_command_gap_publish_ms": gap_pub["max"],
        "longest_command_gap_stamp_ms": gs[0] / 1e6 if gs else None,
        "longest_command_gap_stamp_at_s": (gs[1] - t0) / _NS if gs else None,
        "longest_sensor_gap_publish_ms": gjs[0] / 1e6 if gjs else None,
        "longest_sensor_gap_publish_at_s": (gjs[1] - t0) / _NS if gjs else None,
        "commands": s["commands"],
        "ticks_expected": s["ticks_expected"],
        "ticks_fraction": s["ticks_fraction"],
        "missed_ticks": s["missed_ticks"],
        "tracking": {
            "window_s": an.get("window_s"),
            **{
                k: an.get("tracking", {}).get(k)
                for k in ("peak_error_m", "rms_error_m", "samples_in_window", "error_source")
            },
        },
        "trips": s["faults"]["trips"],
        "tripped": s["faults"]["tripped"],
        "safe_voltage_spans": s["faults"]["safe_voltage_spans"],
        "faults": format_faults(s["faults"]),
        "rss_kib": rss,
        "events": ev_rows,
        "rosbags_counts": rb,
        "rosbags_matches_summary": rb == s["message_counts"],
        "analyze": {
            "error": an.get("error"),
            **(
                {
                    k: an["run"]["read"].get(k)
                    for k in (
                        "complete",
                        "messages_recovered",
                        "messages_expected",
                        "messages_lost",
                        "decode_errors",
                    )
                }
                if "run" in an
                else {}
            ),
            "trips": an.get("faults", {}).get("trips"),
        },
    }
    rc = 0
    bad_events = [e for e in events if e.rc != 0]
    if (
        not ok
        or failed
        or bad_events
        or not s["bag_complete"]
        or not summary["rosbags_matches_summary"]
        or an.get("error")
        or not summary["analyze"].get("complete")
    ):
        rc = 1
    if s["faults"]["trips"] or s["faults"]["tripped"]:
        rc = EXIT_TRIPPED
    summary["exit_code"] = rc
    if tmp is not None and not a.keep and rc == 0:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
        summary["bag_deleted"] = True
    return summary, rc


def format_summary(s: Dict[str, Any]) -> str:
    def ms(x):
        return "n/a" if x is None else f"{x:.1f} ms"

    def mm(x):
        return "n/a" if x is None or not math.isfinite(x) else f"{1e3 * x:.3f} mm"

    sched = s["scheduling"]
    if isinstance(sched, dict):
        sched = "SCHED_FIFO " + ", ".join(f"{n} {p}" for n, p in sched.items())
    lines = [
        f"soak: {s['minutes']:g} min, processes: {s['processes']}, scheduling {sched}",
        f"bag: {s['bag']} ({'complete' if s['bag_complete'] else 'NOT CLOSED'}"
        + ("; deleted: --keep keeps it, as a failed run does)" if s.get("bag_deleted") else ")"),
    ]
    lines.append("messages (in the bag; recorded / published up to the node's last diagnostics):")
    for topic, r in s["topics"].items():
        if "published_until_last_diagnostics" in r:
            lines.append(
                f"  {topic:22s} {r['in_bag']:9d}  {r['recorded_until_then']:9d} / "
                f"{r['published_until_last_diagnostics']:9d} (lost {r['lost']}; "
                f"{r['counted_by']})"
            )
        else:
            lines.append(f"  {topic:22s} {r['in_bag']:9d}  {r['published']}")
    cmd_at = s["longest_command_gap_stamp_at_s"]
    lines.append(
        f"longest command gap: {ms(s['longest_command_gap_publish_ms'])} (DDS publish time), "
        f"{ms(s['longest_command_gap_stamp_ms'])} (command stamps, at t = "
        f"{cmd_at if cmd_at is not None else float('nan'):.1f} s)"
    )
    at = s["longest_sensor_gap_publish_at_s"]
    lines.append(
        f"longest sensor gap: {ms(s['longest_sensor_gap_publish_ms'])} (joint_states recorded, "
        f"DDS publish time, at t = {at if at is not None else float('nan'):.1f} s)"
    )
    lines.append(
        f"ticks: {s['commands']} commands / {s['ticks_expected']:.0f} expected = "
        f"{100 * s['ticks_fraction']:.3f} %, missed {s['missed_ticks']}"
    )
    tr = s["tracking"]
    w = tr.get("window_s") or [float("nan"), float("nan")]
    lines.append(
        f"tracking after the soft start (t >= {w[0]:g} s): peak {mm(tr.get('peak_error_m'))}, "
        f"RMS {mm(tr.get('rms_error_m'))} ({tr.get('samples_in_window')} samples)"
    )
    lines.append(
        f"trips: {s['trips']}{' (ENDED TRIPPED)' if s['tripped'] else ''}; safe-voltage "
        f"spans: {s['safe_voltage_spans']}"
    )
    lines += [f"  {f}" for f in s["faults"]]
    for name, r in s["rss_kib"].items():
        lines.append(
            f"RSS {name}: {r.get('start_kib')} KiB at the start, {r.get('end_kib')} KiB at the end"
        )
    lines.append(
        f"events (t from the trajectory start; within {EVENT_WINDOW_S:g} s after each the longest "
        "gap by publish time of valve_command, where it starts, and of joint_states):"
    )
    for e in s["events"]:
        extra = ""
        sets = e["report"].get("sets") or []
        k = {"set": 0, "set back": 1}.get(e["what"])
        if k is not None and k < len(sets):
            x = sets[k]
            ok = "ok" if x["successful"] else "REFUSED " + x["reason"]
            extra = f" ({SET_KEY} = {x['value']:g}: {ok})"
        if e["rc"] != 0:
            extra += f" FAILED (exit {e['rc']}: {e['report'].get('error', '')})"
        at = "" if e["longest_gap_at_s"] is None else f" at {e['longest_gap_at_s']:.2f} s"
        lines.append(
            f"  t = {e['at_s']:8.2f} s  {e['kind']} {e['index']:3d} {e['what']:9s}: "
            f"{ms(e['longest_gap_ms'])}{at}, sensors {ms(e['longest_sensor_gap_ms'])}{extra}"
        )
    rb = "matches the bag's summary" if s["rosbags_matches_summary"] else "DIFFERS from the summary"
    lines.append(f"read-back rosbags AnyReader: {sum(s['rosbags_counts'].values())} messages, {rb}")
    an = s["analyze"]
    lines.append(
        "read-back analyze: "
        + (
            f"ERROR {an['error']}"
            if an.get("error")
            else f"{an.get('messages_recovered')} messages read of {an.get('messages_expected')}, "
            f"complete {an.get('complete')}, lost {an.get('messages_lost')}, decode errors "
            f"{an.get('decode_errors')}, trips {an.get('trips')}"
        )
    )
    if s["failed"]:
        lines.append("node exits: " + "; ".join(s["failed"]))
    lines.append(f"exit code {s['exit_code']}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0, help="minutes to run (default 30)")
    ap.add_argument(
        "--no-composed",
        action="store_true",
        help="four node processes instead of one, as `up --no-composed`",
    )
    ap.add_argument("--bag", metavar="PATH", help="bag directory (default: a temporary one)")
    ap.add_argument(
        "--keep",
        action="store_true",
        help="keep the temporary bag (a failed or tripped run keeps it anyway)",
    )
    ap.add_argument("--json", metavar="OUT", help="write the summary as JSON")
    ap.add_argument(
        "--domain-id",
        type=int,
        metavar="N",
        help="ROS_DOMAIN_ID (default $ROS_DOMAIN_ID, else 1 + pid %% 100)",
    )
    ap.add_argument("--verbose", action="store_true", help="forward the nodes' output")
    ap.add_argument("--child", choices=("join", "set"), help=argparse.SUPPRESS)
    ap.add_argument("--child-name", default="soak_child", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child == "join":
        return child_join(a.child_name, JOIN_STAY_S)
    if a.child == "set":
        return child_set(a.child_name, SET_NODE, SET_KEY, SET_STEP, SET_HOLD_S)
    if not (math.isfinite(a.minutes) and a.minutes > 0):
        ap.error(f"--minutes {a.minutes:g}: must be > 0")
    summary, rc = run_soak(a)
    if "topics" in summary:
        print(format_summary(summary), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(summary, indent=2, default=str))
    return rc


if __name__ == "__main__":
    sys.exit(main())
