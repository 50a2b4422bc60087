#!/usr/bin/env python3
"""Benchmark of the hardware loop: do ``pneumatic-cascade up --hardware modbus --duration 10`` runs
never stall or trip? And how fast does ``/valve_driver/estop`` put the valve at null?

Runs (``--runs N`` of each hardware; ``--hardware both`` alternates modbus and sim, so they pair
side by side): ``python -m pneumatic_cascade.cli up --hardware H --duration D --bag ... --domain-id
<own> --summary`` as a subprocess (output to a log file), then from its bag and summary: exit code,
tripped (exit code 3 or "tripped" in the summary), the longest gap between consecutive
``valve_command`` messages stamped after the run's first second (run time as ``up``'s ``--duration``
and summary: t = 0 at the trajectory's start, once the controller runs) by header stamp (the sensor
sample each command was computed from), by publish time (DDS source timestamp) and by the recorder's
log time, and the p99.9 of those periods; ticks % and peak / RMS |y - y_d| from the summary (its
ticks span the whole bag, start-up included) and the window's ticks (distinct sample stamps
commanded per control period after the first second); the floor (``pneumatic_cascade.bench.floor``:
a 1 ms ``time.sleep`` loop pinned to each CPU above every priority of the run, and the steal time)
beside the run, its longest period in the window the gaps are measured in (and over the whole run,
start-up included; more than 5 ms means the platform itself stalled). A stamp or publish-time gap
of more than ``--stall-ms`` (default ``controller.sensor_timeout_s``, the staleness at which the
controller trips) is a stall. CPU: user
+ system time of ``up`` and of every process it ran (getrusage of the reaped children) per second
of ``up``'s wall time, start-up included (% of one core). Exit code 0 whatever the verdict
(printed last).

E-stop latency (``--estop-calls N``): ``up --hardware modbus --duration 600 --set
controller.max_following_error_m=0.5`` in the background; once the controller runs, N times: wait
until the emulator's output register (holding 60002, the valve voltage applied now [mV]) is more
than 50 mV off null, call ``/valve_driver/estop`` (std_srvs/Trigger) from this process' own node,
poll the register until it reads null and stays there (``--null-hold-ms``, so a command crossing
null is not taken for it): latency at the device as this poll sees it, and by the device's own
clock (its ``output_us`` registers: when the output changed to null); also the service round trip
(replies are opaque: only timed). The path in three shares, from the driver's ``/diagnostics``
(``estop_request_monotonic_ns``, ``estop_latency_ms``; one monotonic clock for all processes):
call -> the driver's service callback (this process's send, DDS, the driver's executor), callback
-> null written (the hand-off to the I/O cycle), written -> seen by this process's poll. Then
``~/reset`` and ``~/enable`` (true), 0.5 s of motion, the next call.

``--busy K``: K background ``python -c "while True: pass"`` processes during all of it.

    .venv/bin/python scripts/bench_hardware_loop.py [--runs 20] [--hardware modbus|sim|both]
        [--duration 10] [--busy 0] [--estop-calls 0] [--json FILE] [--keep] [--up-args ARGS]
"""

from __future__ import annotations

import argparse
import fcntl
import inspect
import json
import os
import re
import resource
import shlex
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pneumatic_cascade.analysis.figures import percentiles  # noqa: E402
from pneumatic_cascade.analysis.reading import load_run  # noqa: E402
from pneumatic_cascade.bag import BagError  # noqa: E402
from pneumatic_cascade.bench.floor import STALL_MS as FLOOR_STALL_MS  # noqa: E402
from pneumatic_cascade.bench.floor import Floor, describe  # noqa: E402
from pneumatic_cascade.core.config import load_config, ros_default_paths  # noqa: E402

_TRACK = re.compile(r"tracking error\s+peak ([\d.]+) mm, RMS ([\d.]+) mm")
_TICKS = re.compile(r"control ticks .*? = ([\d.]+) %")
_TRIP = re.compile(r"tripped at t = ([\d.]+) s: (.*)")
_EMULATOR = re.compile(r"emulated I/O module on ([\w.:-]+?):(\d+); driver enabled on start")
_RUNNING = re.compile(r"inputs valid: controller running")
EXIT_TRIPPED = 3
#: The goals the summary judges (the figures a hardware loop must show on 20 runs in a row).
GOAL_GAP_MS, GOAL_TICKS_PERCENT, GOAL_PEAK_RATIO = 5.0, 99.9, 1.1
#: Domains: 101..232 with a file lock per id, the scheme of the tests (test/ros_helpers.py), so
#: the bench never shares a domain with a test run or another bench on this host.
DOMAIN_IDS = tuple(range(101, 233))
DOMAIN_LOCK_DIR = Path(
    os.environ.get("PNEUMATIC_CASCADE_DOMAIN_LOCKS")
    or Path(tempfile.gettempdir()) / "pneumatic_cascade-ros-domains"
)


def _env(domain: int) -> dict:
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain)
    env.setdefault("PYTHONUNBUFFERED", "1")
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    return env


class Domains:
    """ROS domain ids, one per run, each held by a file lock while in use."""

    def __init__(self):
        self._cursor = os.getpid() % len(DOMAIN_IDS)
        self._held = {}

    def take(self) -> int:
        DOMAIN_LOCK_DIR.mkdir(parents=True, exist_ok=True)
        for step in range(len(DOMAIN_IDS)):
            i = (self._cursor + step) % len(DOMAIN_IDS)
            d = DOMAIN_IDS[i]
            try:
                fd = os.open(DOMAIN_LOCK_DIR / f"{d}.lock", os.O_RDONLY | os.O_CREAT, 0o644)
            except OSError:
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                continue
            self._cursor = (i + 1) % len(DOMAIN_IDS)  # the next run: the next id
            self._held[d] = fd
            return d
        raise RuntimeError(f"no free ROS domain id in {DOMAIN_IDS[0]}..{DOMAIN_IDS[-1]}")

    def release(self, d: int) -> None:
        fd = self._held.pop(d, None)
        if fd is not None:
            os.close(fd)


# ------------------------------------------------------------------------------- processes
def _end(proc: subprocess.Popen, sigint_wait: float = 30.0) -> int:
    """SIGINT, then SIGTERM, then SIGKILL to the process group of ``proc`` (started in a session
    of its own); its exit code. ``up``'s nodes, in a group of their own, get SIGTERM from their
    parent-death signal if ``up`` itself is killed."""
    for sig, wait in ((signal.SIGINT, sigint_wait), (signal.SIGTERM, 10.0), (signal.SIGKILL, 10)):
        if proc.poll() is not None:
            break
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(wait)
        except subprocess.TimeoutExpired:
            continue
    try:  # whatever is left of the group
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    return proc.wait()


def start_busy(k: int, into: list) -> None:
    """``k`` busy-loop processes, appended to ``into`` one by one (all stopped on an interrupt)."""
    for _ in range(k):
        into.append(
            subprocess.Popen(
                [sys.executable, "-c", "while True: pass"],
                start_new_session=True,
                stdin=subprocess.DEVNULL,
            )
        )


def stop_busy(procs) -> None:
    for p in procs:
        p.kill()
    for p in procs:
        p.wait()


#: Extra ``up`` arguments of every run (``--up-args``).
UP_ARGS: list = []


def up_argv(hw: str, duration: float, bag: Path, domain: int, extra=()) -> list:
    return [
        sys.executable,
        "-m",
        "pneumatic_cascade.cli",
        "up",
        "--hardware",
        hw,
        "--duration",
        f"{duration:g}",
        "--bag",
        str(bag),
        "--domain-id",
        str(domain),
        *UP_ARGS,
        *extra,
    ]


# ------------------------------------------------------------------------------------ runs
def _gaps(t_ns, origin_ns: int):
    """(longest period [ms], its start in run time [s], p99.9 of the periods [ms]) of the
    times ``t_ns`` (sorted here)."""
    t = np.sort(np.asarray(t_ns, dtype=np.int64))
    if t.size < 3:
        return None, None, None
    d = np.diff(t)
    i = int(np.argmax(d))
    return float(d[i]) * 1e-6, float(t[i] - origin_ns) * 1e-9, percentiles(d, 1e-6)["p99.9"]


def bag_figures(bag: Path, skip_s: float = 1.0) -> dict:
    """Gaps and p99.9 periods of the ``valve_command`` messages stamped ``skip_s`` or more into
    the run, by stamp, publish and log time. Run time as ``up --summary``'s: t = 0 at the
    trajectory's start (first ``reference``: header.stamp - time_from_start), which comes when
    the controller runs, about a second after the first command (the controller's start is no
    part of the run); without a reference, from the first command."""
    run = load_run(bag, streams=["valve_command", "reference"], progress=False)
    s, ref = run.stream("valve_command"), run.stream("reference")
    if s is None:
        return {"commands": 0, "error": "no valve_command in the bag"}
    if ref is not None and ref.points is not None and len(ref.points["log_ns"]):
        p = ref.points
        i = int(np.argmin(p["log_ns"]))
        origin, origin_of = int(p["stamp_ns"][i] - round(p["tfs"][i] * 1e9)), "trajectory start"
    else:
        origin, origin_of = int(s.stamp_ns.min()), "first command (no reference in the bag)"
    keep = s.stamp_ns >= origin + int(skip_s * 1e9)
    out = {
        "commands": len(s),
        "measured": int(keep.sum()),
        "origin": origin_of,
        "origin_ns": origin,
        "gap_ms": {},
        "gap_at_s": {},
        "p999_ms": {},
    }
    if keep.sum() < 3:
        out["error"] = f"fewer than 3 commands {skip_s:g} s or more into the run"
        return out
    out["window_log_ns"] = [int(s.log_ns[keep].min()), int(s.log_ns[keep].max())]
    # ticks in the window: distinct sample stamps commanded per control period of its span
    st = np.unique(s.stamp_ns[keep])
    rate = run.config.controller.control_rate_hz if run.config is not None else 1000.0
    out["window_ticks_percent"] = 100.0 * st.size / ((st[-1] - st[0]) * 1e-9 * rate + 1.0)
    for key, t in (("stamp", s.stamp_ns), ("pub", s.pub_ns), ("log", s.log_ns)):
        if t is None:
            continue
        gap, at, p999 = _gaps(t[keep], origin)
        out["gap_ms"][key], out["gap_at_s"][key], out["p999_ms"][key] = gap, at, p999
    return out


def summary_figures(text: str) -> dict:
    """Ticks %, peak and RMS tracking [mm], the trip of ``up --summary``'s printed lines (the
    lines of ``up`` itself and of its nodes left out)."""
    lines = [ln for ln in text.splitlines() if not ln.startswith(("[", "pneumatic-cascade up:"))]
    summary = "\n".join(lines)
    m, k, t = _TRACK.search(summary), _TICKS.search(summary), _TRIP.search(summary)
    faults, inside = [], False  # the summary's "faults" block: its first line and continuations
    for ln in lines:
        if ln.startswith("faults "):
            inside = True
        elif not ln.startswith(" " * 17):
            inside = False
        if inside:
            faults.append(ln[17:].strip())
    return {
        "ticks_percent": float(k.group(1)) if k else None,
        "peak_mm": float(m.group(1)) if m else None,
        "rms_mm": float(m.group(2)) if m else None,
        "trip": f"t = {t.group(1)} s: {t.group(2)}" if t else None,
        "faults": faults,
        "tripped_in_summary": bool(re.search(r"\btripped\b", summary)),
    }


def one_run(index: int, hw: str, args, tmp: Path, domains: Domains) -> dict:
    bag, log = tmp / f"run{index}-{hw}", tmp / f"run{index}-{hw}.log"
    domain = domains.take()
    rec = {"index": index, "hardware": hw, "domain_id": domain, "log": str(log)}
    argv = up_argv(hw, args.duration, bag, domain, ["--summary"])
    floor = Floor()
    t0 = time.monotonic()
    try:
        with open(log, "w") as f:
            floor.start()
            ru0, t_up = resource.getrusage(resource.RUSAGE_CHILDREN), time.monotonic()
            proc = subprocess.Popen(
                argv, stdout=f, stderr=f, cwd=ROOT, env=_env(domain), start_new_session=True
            )
            try:
                proc.wait(args.duration + 180.0)
            except subprocess.TimeoutExpired:
                rec["timed_out"] = True
            finally:  # also on Ctrl-C: nothing left behind
                rec["rc"] = _end(proc)
            # up and the processes it waited for (node processes, emulator); the floor is not
            # reaped yet
            ru1, t_up = resource.getrusage(resource.RUSAGE_CHILDREN), time.monotonic() - t_up
            cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
            rec["cpu_s"], rec["cpu_percent"] = cpu, 100.0 * cpu / t_up
    finally:
        rec["floor"] = floor.stop()
        domains.release(domain)
    rec["wall_s"] = time.monotonic() - t0
    text = log.read_text(errors="replace")
    rec.update(summary_figures(text))
    rec["tripped"] = rec["rc"] == EXIT_TRIPPED or rec["tripped_in_summary"]
    if bag.exists():
        try:
            rec.update(bag_figures(bag))
        except (BagError, OSError, ValueError) as exc:
            rec["error"] = f"cannot read the bag: {exc}"
    else:
        rec["error"] = "no bag"
    floor = rec["floor"]
    if floor and rec.get("window_log_ns"):
        w0, w1 = rec["window_log_ns"]
        inside = [d for t, d, _ in floor["slow"] if w0 <= t <= w1 + d]
        # the floor's longest period in the measured window (None: no period over 2 ms there)
        floor["window_max_ms"] = max(inside) * 1e-6 if inside else None
        floor["slow"] = [s for s in floor["slow"] if s[1] > FLOOR_STALL_MS * 1e6]
    if rec["rc"] not in (0, EXIT_TRIPPED):
        rec["log_tail"] = _failure_lines(text)
    return rec


def _failure_lines(text: str, n: int = 12) -> list:
    """``up``'s own lines from the first "exited by itself" on (else its last lines)."""
    ups, keep = [], False
    for ln in text.splitlines():
        if ln.startswith("pneumatic-cascade up:"):
            keep = True
            ups.append(ln)
        elif keep and ln.startswith("    "):
            ups.append(ln)
        else:
            keep = False
    first = next((i for i, ln in enumerate(ups) if "exited by itself" in ln), None)
    return ups[first : first + n] if first is not None else ups[-n:]


def _f(x, fmt: str = ".2f", none: str = "n/a") -> str:
    return none if x is None else format(x, fmt)


def _stalled(rec: dict, stall_ms: float) -> bool:
    """A gap over ``stall_ms`` in the loop's own times: the stamps (the sensor samples) or the
    commands' publish times (the recorder's log times are reported, not judged: they add its
    own delays)."""
    g = rec.get("gap_ms", {})
    return any(g.get(k) is not None and g[k] > stall_ms for k in ("stamp", "pub"))


def _floor(fl: dict) -> str:
    if "window_max_ms" not in fl:
        return "n/a"
    return "<2" if fl["window_max_ms"] is None else f"{fl['window_max_ms']:.2f}"


def run_line(rec: dict, n: int, stall_ms: float) -> str:
    g, p = rec.get("gap_ms", {}), rec.get("p999_ms", {})
    stall = _stalled(rec, stall_ms)
    if rec["rc"] not in (0, EXIT_TRIPPED):
        state = "FAILED"
    else:
        state = "TRIPPED" if rec["tripped"] else ("STALL" if stall else "ok")
    fl, at = rec.get("floor", {}), rec.get("gap_at_s", {})
    text = (
        f"run {rec['index'] + 1:>3}/{n} {rec['hardware']:<6} rc {rec['rc']} {state:<7} "
        f"gap stamp/pub/log {_f(g.get('stamp'))}/{_f(g.get('pub'))}/{_f(g.get('log'))} ms "
        f"at {'/'.join(_f(at.get(k), '.1f') for k in ('stamp', 'pub', 'log'))} s  "
        f"p99.9 {_f(p.get('stamp'))}/{_f(p.get('pub'))}/{_f(p.get('log'))} ms  "
        f"ticks {_f(rec.get('ticks_percent'))} % "
        f"(window {_f(rec.get('window_ticks_percent'))} %)  peak {_f(rec.get('peak_mm'), '.3f')} "
        f"RMS {_f(rec.get('rms_mm'), '.3f')} mm  "
        f"floor {_floor(fl)} ms (whole run {_f(fl.get('max_ms'))})  "
        f"CPU {_f(rec.get('cpu_percent'), '.0f')} %"
    )
    if (fl.get("window_max_ms") or 0.0) > FLOOR_STALL_MS:
        text += "  [the machine stalled]"
    if fl and (state != "ok" or (fl.get("window_max_ms") or 0.0) > FLOOR_STALL_MS):
        text += "\n    " + describe(fl, rec.get("origin_ns"))
    if rec["tripped"] or stall:
        for ln in rec.get("faults") or ["(no faults line in the summary)"]:
            text += f"\n    faults: {ln}"
    if rec.get("error"):
        text += f"\n    {rec['error']}"
    for ln in rec.get("log_tail", ()):
        text += f"\n    | {ln}"
    return text


def _median(xs):
    return statistics.median(xs) if xs else None


def summarize_runs(recs, stall_ms: float) -> dict:
    out = {"stall_ms": stall_ms}
    for hw in ("modbus", "sim"):
        rs = [r for r in recs if r["hardware"] == hw]
        if not rs:
            continue

        def vals(get):
            return [v for v in map(get, rs) if v is not None]

        gaps = {k: vals(lambda r, k=k: r.get("gap_ms", {}).get(k)) for k in ("stamp", "pub", "log")}
        peaks = vals(lambda r: r.get("peak_mm"))
        out[hw] = {
            "runs": len(rs),
            "trips": sum(r["tripped"] for r in rs),
            "failed": sum(r["rc"] not in (0, EXIT_TRIPPED) for r in rs),
            "stalls": sum(_stalled(r, stall_ms) for r in rs),
            "max_gap_ms": {k: max(v) if v else None for k, v in gaps.items()},
            "min_ticks_percent": min(vals(lambda r: r.get("ticks_percent")), default=None),
            "min_window_ticks_percent": min(
                vals(lambda r: r.get("window_ticks_percent")), default=None
            ),
            "median_peak_mm": statistics.median(peaks) if peaks else None,
            "median_peak_untripped_mm": _median(
                [r["peak_mm"] for r in rs if r.get("peak_mm") is not None and not r["tripped"]]
            ),
            "median_rms_mm": (
                statistics.median(vals(lambda r: r.get("rms_mm"))) if peaks else None
            ),
            "median_window_ticks_percent": _median(vals(lambda r: r.get("window_ticks_percent"))),
            "median_cpu_percent": _median(vals(lambda r: r.get("cpu_percent"))),
        }
    floors = [r["floor"] for r in recs if "window_max_ms" in r.get("floor", {})]
    # in the runs' measured windows; 2.0: no period over 2 ms in any
    out["max_floor_ms"] = max((f["window_max_ms"] or 2.0 for f in floors), default=None)
    out["machine_stalled_runs"] = sum((f["window_max_ms"] or 0.0) > FLOOR_STALL_MS for f in floors)
    out["max_floor_whole_runs_ms"] = max(
        (r["floor"]["max_ms"] for r in recs if r.get("floor")), default=None
    )
    m, s = out.get("modbus", {}), out.get("sim", {})
    if m.get("median_peak_untripped_mm") and s.get("median_peak_untripped_mm"):
        # runs that tripped compare nothing but the trip
        out["peak_ratio_modbus_over_sim"] = (
            m["median_peak_untripped_mm"] / s["median_peak_untripped_mm"]
        )
    if m:
        out["claim_holds"] = m["trips"] == 0 and m["stalls"] == 0 and m["failed"] == 0
        ratio = out.get("peak_ratio_modbus_over_sim")
        out["goals"] = {
            name: (value, value is not None and ok(value))
            for name, value, ok in (
                ("modbus trips == 0", m["trips"] + m["failed"], lambda v: v == 0),
                (
                    f"modbus longest stamp gap <= {GOAL_GAP_MS:g} ms",
                    m["max_gap_ms"]["stamp"],
                    lambda v: v <= GOAL_GAP_MS,
                ),
                (
                    f"modbus window ticks >= {GOAL_TICKS_PERCENT:g} % in every run",
                    m["min_window_ticks_percent"],
                    lambda v: v >= GOAL_TICKS_PERCENT,
                ),
                (
                    f"median peak modbus / sim <= {GOAL_PEAK_RATIO:g}",
                    ratio,
                    lambda v: v <= GOAL_PEAK_RATIO,
                ),
            )
        }
    return out


def print_summary(s: dict) -> None:
    for hw in ("modbus", "sim"):
        h = s.get(hw)
        if not h:
            continue
        g = h["max_gap_ms"]
        print(
            f"{hw:<6} runs {h['runs']}  trips {h['trips']}  failed {h['failed']}  "
            f"stalls (> {s['stall_ms']:g} ms) {h['stalls']}  max gap stamps {_f(g['stamp'])} ms, "
            f"pub {_f(g['pub'])} ms, log {_f(g['log'])} ms  min ticks "
            f"{_f(h['min_ticks_percent'])} % (window {_f(h['min_window_ticks_percent'])} %)  "
            f"median peak {_f(h['median_peak_mm'], '.3f')} mm, "
            f"RMS {_f(h['median_rms_mm'], '.3f')} mm  median window ticks "
            f"{_f(h['median_window_ticks_percent'])} %  median CPU "
            f"{_f(h['median_cpu_percent'], '.0f')} % of one core",
            flush=True,
        )
    if "peak_ratio_modbus_over_sim" in s:
        print(
            f"median peak modbus / sim (runs that did not trip): "
            f"{s['peak_ratio_modbus_over_sim']:.3f}"
        )
    print(
        f"max floor (1 ms loop per CPU at SCHED_FIFO) in the measured windows: "
        f"{_f(s['max_floor_ms'])} ms "
        f"(2.00: none over 2 ms); over the whole runs, start and stop included: "
        f"{_f(s['max_floor_whole_runs_ms'])} ms; runs with a floor over {FLOOR_STALL_MS:g} ms "
        f"(the machine stalled): {s['machine_stalled_runs']}"
    )
    for name, (value, met) in s.get("goals", {}).items():
        print(f"goal {name}: {'met' if met else 'NOT MET'} ({_f(value, '.3g')})")
    if "claim_holds" in s:
        verdict = "HOLDS" if s["claim_holds"] else "DISPROVED"
        print(
            f"claim 'up --hardware modbus runs never stall or trip': {verdict} "
            f"over {s['modbus']['runs']} runs",
            flush=True,
        )


# --------------------------------------------------------------------------------- e-stop
class Registers:
    """The emulator's output register (holding ``CONTROL_ADDRESS + CONTROL_OUTPUT``) over Modbus."""

    def __init__(self, host: str, port: int):
        from pymodbus.client import ModbusTcpClient

        from pneumatic_cascade.hardware.emulator import CONTROL_ADDRESS, CONTROL_OUTPUT
        from pneumatic_cascade.hardware.modbus import quiet_pymodbus

        quiet_pymodbus()
        self.address = CONTROL_ADDRESS + CONTROL_OUTPUT
        params = inspect.signature(ModbusTcpClient.read_holding_registers).parameters
        kw = next((k for k in ("device_id", "slave", "unit") if k in params), None)
        self._unit = {kw: 1} if kw else {}
        self.client = ModbusTcpClient(host, port=port, timeout=1.0)
        if not self.client.connect():
            raise RuntimeError(f"cannot connect to the emulator at {host}:{port}")

    def output_since_ns(self) -> int:
        """Since when the output holds its value: the device's own time of the write that changed
        it (output_us, CLOCK_MONOTONIC µs mod 2^32) as monotonic ns of this machine."""
        from pneumatic_cascade.hardware.emulator import CONTROL_ADDRESS, CONTROL_OUTPUT_US

        rr = self.client.read_holding_registers(
            CONTROL_ADDRESS + CONTROL_OUTPUT_US, count=2, **self._unit
        )
        if rr.isError():
            raise RuntimeError(f"reading the output time: {rr}")
        us = (rr.registers[0] << 16) | rr.registers[1]
        now_us = time.monotonic_ns() // 1000
        return (now_us - ((now_us - us) & 0xFFFFFFFF)) * 1000

    def output_mv(self) -> int:
        rr = self.client.read_holding_registers(self.address, count=1, **self._unit)
        if rr.isError():
            raise RuntimeError(f"reading register {self.address}: {rr}")
        return rr.registers[0]

    def close(self) -> None:
        self.client.close()


class Client:
    """An rclpy node of this process on ``domain`` (spun in a thread) with the driver's services."""

    def __init__(self, domain: int):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from std_srvs.srv import SetBool, Trigger

        from pneumatic_cascade.core import topics as T
        from pneumatic_cascade.core.topics import qos_profile

        self._SetBool, self._Trigger = SetBool, Trigger
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("bench_hardware_loop", context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        self.estop = self.node.create_client(Trigger, "/valve_driver/estop")
        self.reset = self.node.create_client(Trigger, "/valve_driver/reset")
        self.enable = self.node.create_client(SetBool, "/valve_driver/enable")
        self._driver_lock = threading.Lock()
        # (estops, estop_latency_ms, estop_request_monotonic_ns) of the newest status
        self._driver = (0, float("nan"), 0)
        self.node.create_subscription(
            DiagnosticArray, T.DIAGNOSTICS.name, self._on_diag, qos_profile(T.DIAGNOSTICS)
        )

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if st.name == "valve_driver":
                v = {kv.key: kv.value for kv in st.values}
                if "estops" in v:
                    with self._driver_lock:
                        self._driver = (
                            int(v["estops"]),
                            float(v["estop_latency_ms"]),
                            int(v["estop_request_monotonic_ns"]),
                        )

    def driver_estop(self, count: int, timeout: float = 3.0):
        """``(callback time [monotonic ns], callback -> null written [ms])`` of the driver's
        ``count``-th e-stop (its /diagnostics; CLOCK_MONOTONIC is one clock for every process of
        the machine), or None if no status says so within ``timeout``."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._driver_lock:
                n, ms, t_cb = self._driver
            if n >= count:
                return (t_cb, ms) if n == count else None
            time.sleep(0.02)
        return None

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            self.ex.spin()
        except ExternalShutdownException:
            pass

    def wait_services(self, timeout: float) -> bool:
        return all(c.wait_for_service(timeout_sec=timeout) for c in (self.estop, self.reset))

    def call(self, client, request, timeout: float = 5.0):
        """(reply or None, t_sent [ns], t_reply [ns] or None): the reply's time is taken in the
        executor thread when it arrives."""
        done = threading.Event()
        t_reply = []

        def on_done(_fut):
            t_reply.append(time.monotonic_ns())
            done.set()

        t_sent = time.monotonic_ns()
        fut = client.call_async(request)
        fut.add_done_callback(on_done)
        if not done.wait(timeout):
            fut.cancel()
            return None, t_sent, None
        return fut.result(), t_sent, t_reply[0]

    def trigger(self, client, timeout: float = 5.0):
        return self.call(client, self._Trigger.Request(), timeout)

    def set_enable(self, on: bool, timeout: float = 5.0):
        return self.call(self.enable, self._SetBool.Request(data=on), timeout)

    def close(self) -> None:
        try:
            self.ex.shutdown(timeout_sec=2.0)
            self.node.destroy_node()
        finally:
            if self.ctx.ok():
                self.ctx.shutdown()
            self.thread.join(5.0)


def _wait_log(log: Path, pattern: re.Pattern, proc: subprocess.Popen, timeout: float):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = pattern.search(log.read_text(errors="replace"))
        if m:
            return m
        if proc.poll() is not None:
            return None
        time.sleep(0.1)
    return None


def _wait_moving(regs: Registers, null_mv: int, timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if abs(regs.output_mv() - null_mv) > 50:
            return True
        time.sleep(0.001)
    return False


def _wait_null(regs: Registers, null_mv: int, tol_mv: int, hold_ns: int, timeout_ns: int):
    """Poll the output register until it reads null (within ``tol_mv``) and stays there for
    ``hold_ns``; (monotonic time [ns] of the read that first saw that null, reads, polls' median
    period [ms]) or (None, ...) after ``timeout_ns``."""
    first, reads, t_prev, periods = None, 0, time.monotonic_ns(), []
    end = t_prev + timeout_ns
    while True:
        v = regs.output_mv()
        t = time.monotonic_ns()
        reads += 1
        periods.append(t - t_prev)
        t_prev = t
        if abs(v - null_mv) <= tol_mv:
            if first is None:
                first = t
            elif t - first >= hold_ns:
                return first, reads, statistics.median(periods) * 1e-6
        else:
            first = None  # the command crossing null, not the e-stop
        if t > end:
            return None, reads, statistics.median(periods) * 1e-6


def estop_session(args, tmp: Path, domains: Domains, null_mv: int) -> dict:
    domain = domains.take()
    log, bag = tmp / "estop.log", tmp / "estop-bag"
    argv = up_argv("modbus", 600.0, bag, domain, ["--set", "controller.max_following_error_m=0.5"])
    out = {"domain_id": domain, "log": str(log), "calls": [], "busy": args.busy}
    proc = client = regs = None
    floor = Floor()
    try:
        with open(log, "w") as f:
            proc = subprocess.Popen(
                argv, stdout=f, stderr=f, cwd=ROOT, env=_env(domain), start_new_session=True
            )
        m = _wait_log(log, _EMULATOR, proc, 60.0)
        if m is None:
            out["error"] = "no 'emulated I/O module on HOST:PORT' line from up"
            return out
        host, port = m.group(1), int(m.group(2))
        out["emulator"] = f"{host}:{port}"
        if _wait_log(log, _RUNNING, proc, 60.0) is None:
            out["error"] = "the controller did not report running"
            return out
        time.sleep(2.0)
        floor.start()
        regs = Registers(host, port)
        client = Client(domain)
        if not client.wait_services(15.0):
            out["error"] = "the /valve_driver services did not appear"
            return out
        hold_ns, timeout_ns = int(args.null_hold_ms * 1e6), int(2e9)
        for i in range(args.estop_calls):
            if proc.poll() is not None:
                out["error"] = f"up exited during the calls (rc {proc.returncode})"
                break
            call = {"index": i}
            out["calls"].append(call)
            if not _wait_moving(regs, null_mv):
                call["error"] = "the valve did not move within 10 s"
                out["error"] = call["error"]
                break
            call["before_mv"] = regs.output_mv()
            t0 = time.monotonic_ns()
            done = threading.Event()
            t_reply = []

            def on_done(fut, t_reply=t_reply, done=done):
                t_reply.append(time.monotonic_ns())
                done.set()

            fut = client.estop.call_async(client._Trigger.Request())
            fut.add_done_callback(on_done)
            t_null, reads, poll_ms = _wait_null(
                regs, null_mv, args.null_tol_mv, hold_ns, timeout_ns
            )
            call["null_latency_ms"] = None if t_null is None else (t_null - t0) * 1e-6
            if t_null is not None:  # the device's own time of the change to null
                t_dev = regs.output_since_ns()
                call["device_ms"] = (t_dev - t0) * 1e-6 if t_dev >= t0 else None
            call["reads"], call["poll_period_ms"] = reads, poll_ms
            if done.wait(5.0):
                call["service_rtt_ms"] = (t_reply[0] - t0) * 1e-6
                res = fut.result()
                call["estop_reply"] = [res.success, res.message] if res is not None else None
            else:
                fut.cancel()
                call["service_rtt_ms"] = None
            # the driver's share: its service callback -> null written (the rest is this process
            # sending the call and seeing the null at the device)
            drv = client.driver_estop(i + 1)
            if drv is not None and t_null is not None:
                t_cb, call["driver_ms"] = drv
                call["to_callback_ms"] = (t_cb - t0) * 1e-6
                call["readback_ms"] = (t_null - t_cb) * 1e-6 - call["driver_ms"]
            res, _, _ = client.trigger(client.reset)
            call["reset_reply"] = None if res is None else [res.success, res.message]
            for _ in range(20):  # the driver may refuse until its next cycle with a sample
                res, _, _ = client.set_enable(True)
                call["enable_reply"] = None if res is None else [res.success, res.message]
                if res is not None and res.success:
                    break
                time.sleep(0.1)
            time.sleep(0.5)
            print(
                f"estop {i + 1:>3}/{args.estop_calls}: null at device "
                f"{_f(call['null_latency_ms'], '.3f', 'NOT NULLED')} ms  service round trip "
                f"{_f(call['service_rtt_ms'], '.3f', 'NO REPLY')} ms  (poll {poll_ms:.3f} ms)",
                flush=True,
            )
    finally:
        fl = out["floor"] = floor.stop()
        if fl:
            fl["slow"] = [s for s in fl["slow"] if s[1] > FLOOR_STALL_MS * 1e6]
        if client is not None:
            client.close()
        if regs is not None:
            regs.close()
        if proc is not None:
            out["up_rc"] = _end(proc)
        domains.release(domain)
    return out


P_KEYS = ("p50", "p99", "max")


#: Per-call figures of an e-stop session summarised as p50 / p99 / max.
ESTOP_FIGURES = (
    "null_latency_ms", "service_rtt_ms", "device_ms", "to_callback_ms", "driver_ms",
    "readback_ms",
)  # fmt: skip


def estop_stats(out: dict) -> dict:
    calls = out["calls"]

    def summary(key):
        p = percentiles([c[key] for c in calls if c.get(key) is not None])
        return {k: p[k] for k in P_KEYS}

    return {
        "calls": len(calls),
        "not_nulled": sum(c.get("null_latency_ms") is None for c in calls),
        "no_reply": sum(c.get("service_rtt_ms") is None for c in calls),
        **{key: summary(key) for key in ESTOP_FIGURES},
    }


def _pct(p: dict) -> str:
    return f"p50 {_f(p['p50'], '.3f')}  p99 {_f(p['p99'], '.3f')}  max {_f(p['max'], '.3f')} ms"


def print_estop(out: dict) -> None:
    s = out["stats"]
    lat, rtt = s["null_latency_ms"], s["service_rtt_ms"]
    print(
        f"estop (busy {out['busy']}): {s['calls']} calls, not nulled {s['not_nulled']}, "
        f"no reply {s['no_reply']}\n"
        f"  null at device  p50 {lat['p50']:.3f}  p99 {lat['p99']:.3f}  max {lat['max']:.3f} ms\n"
        f"  service RTT     p50 {rtt['p50']:.3f}  p99 {rtt['p99']:.3f}  max {rtt['max']:.3f} ms\n"
        f"  null at device by its own clock (output_us) {_pct(s['device_ms'])}\n"
        f"  the null's path: call -> driver's callback {_pct(s['to_callback_ms'])}\n"
        f"                   callback -> written     {_pct(s['driver_ms'])}\n"
        f"                   written -> seen here    {_pct(s['readback_ms'])}\n"
        f"  floor during the calls: max {_f(out.get('floor', {}).get('max_ms'))} ms; "
        f"up exit code {out.get('up_rc')}",
        flush=True,
    )
    if out.get("error"):
        print(f"  {out['error']}", flush=True)


# ------------------------------------------------------------------------------------ main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=20, help="runs of each hardware (both: pairs)")
    ap.add_argument("--hardware", choices=("modbus", "sim", "both"), default="both")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--busy", type=int, default=0, help="background busy-loop processes")
    ap.add_argument("--estop-calls", type=int, default=0, help="e-stop calls (0: skip)")
    ap.add_argument(
        "--stall-ms",
        type=float,
        default=None,
        help="a command gap above this is a stall (default: controller.sensor_timeout_s)",
    )
    ap.add_argument("--null-tol-mv", type=int, default=1)
    ap.add_argument("--null-hold-ms", type=float, default=20.0)
    ap.add_argument("--json", metavar="FILE", help="write every figure to FILE")
    ap.add_argument("--keep", action="store_true", help="keep the bags and logs (path printed)")
    ap.add_argument(
        "--up-args",
        default="",
        metavar="ARGS",
        help='more arguments for every up run, one string (e.g. "--config FILE --no-composed")',
    )
    args = ap.parse_args(argv)
    UP_ARGS[:] = shlex.split(args.up_args)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

    def interrupted(signum, _frame):
        for sig in (signal.SIGINT, signal.SIGTERM):  # one is enough: let the cleanup run
            signal.signal(sig, signal.SIG_IGN)
        raise KeyboardInterrupt(signal.Signals(signum).name)

    # SIGINT (also when started in the background, where it is ignored) and SIGTERM: through
    # the finally blocks, which stop every process the bench started
    signal.signal(signal.SIGINT, interrupted)
    signal.signal(signal.SIGTERM, interrupted)

    cfg = load_config(ros_default_paths())
    stall_ms = args.stall_ms if args.stall_ms is not None else cfg.controller.sensor_timeout_s * 1e3
    null_mv = int(round(cfg.valve.null_voltage_v * 1000.0))
    hws = ("modbus", "sim") if args.hardware == "both" else (args.hardware,)
    tmp = Path(tempfile.mkdtemp(prefix="bench-hardware-loop-"))
    domains = Domains()
    result = {
        "args": vars(args),
        "cpus": os.cpu_count(),
        "stall_ms": stall_ms,
        "runs": [],
    }
    code = 0
    busy = []
    try:
        start_busy(args.busy, busy)
        if args.busy:
            print(f"busy: {args.busy} background busy-loop processes", flush=True)
        n = args.runs * len(hws)
        for _ in range(args.runs):
            for hw in hws:
                rec = one_run(len(result["runs"]), hw, args, tmp, domains)
                result["runs"].append(rec)
                print(run_line(rec, n, stall_ms), flush=True)
        if result["runs"]:
            result["summary"] = summarize_runs(result["runs"], stall_ms)
            print_summary(result["summary"])
        if args.estop_calls > 0:
            est = estop_session(args, tmp, domains, null_mv)
            est["stats"] = estop_stats(est)
            result["estop"] = est
            print_estop(est)
    except KeyboardInterrupt as exc:
        print(f"interrupted ({exc}): stopped", flush=True)
        result["interrupted"] = str(exc)
        code = 130
    finally:
        stop_busy(busy)
        if args.json:
            Path(args.json).write_text(json.dumps(result, indent=1, default=str) + "\n")
            print(f"json: {args.json}")
        if args.keep:
            print(f"bags and logs: {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)
    return code


if __name__ == "__main__":
    sys.exit(main())
