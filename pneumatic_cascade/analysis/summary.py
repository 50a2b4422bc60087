"""A short summary of one recorded run (a bag of ``pneumatic-cascade up``), ROS-free.

:func:`summarize_run` reads the bag once and returns a dict; :func:`format_summary` prints it;
``python -m pneumatic_cascade.analysis.summary BAG`` does both. The small, checked subset of
``analyze`` the demo and the system test need:

* **control ticks**: ``valve_command`` count vs ``span × controller.control_rate_hz + 1`` (span
  between the first and last receive time; target ≥ 99.5 %); missed ticks: stamp gaps over 1.5
  periods, each round(gap / period) − 1.
* **tracking error**: ``controller/state`` ``y_err_m`` (else ``joint_states`` minus the linearly
  interpolated reference; ``error_source`` says which) in the steady-state window (default t ∈
  [2 s, 2 s + 2 periods]) of trajectory time t = stamp − t₀, t₀ = ``header.stamp −
  time_from_start`` of the first ``reference``.
* **command period** and **latency**: :func:`~pneumatic_cascade.analysis.figures.command_timing`,
  as sent (``*_sent_ms``, from publish times; None where they are the log times) and as received.
* **counts** per topic, the config from the bag's metadata; **faults** as ``analyze``
  (:func:`pneumatic_cascade.analysis.faults.find_faults`).
"""

from __future__ import annotations

import math
import sys
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from ..core import topics as T
from ..core.metrics import state_covers
from .faults import find_faults, format_faults
from .figures import command_timing, missed_ticks
from .reading import find_config, resolve_topics

#: Share of the expected control ticks that must have produced a command.
TICKS_TARGET = 0.995
_NS = 1e9


def _config(bag):
    """(AxisConfig, record name): the recorded configuration, else schema defaults and None."""
    from ..core.config import AxisConfig

    cfg, _flat, name, _info, _notes = find_config(bag.metadata_records)
    return (cfg, name) if cfg is not None else (AxisConfig(), None)


def summarize_run(bag_path, log_window: Optional[Tuple[int, int]] = None) -> Dict[str, Any]:
    """Read the bag at ``bag_path`` and return the summary dict (see the module doc).

    Times are in ms (periods, latency) or s, errors in m. ``log_window = (t0_ns, t1_ns)`` restricts
    the command figures (ticks, period, latency) to commands received in that interval (e.g. the
    steady part of a benchmark). ``diagnostics`` holds the last status of every node,
    ``diagnostics_series`` every one as ``(log_time_ns, {key: value})``. Raises ``BagError`` for a
    path that is not a bag. A truncated bag (killed recorder) is summarized as far as it can be
    read (``bag_complete`` False)."""
    from ..bag import open_bag
    from ..core.simulation import steady_window

    bag = open_bag(bag_path)
    cfg, cfg_source = _config(bag)
    topic, _notes = resolve_topics(bag.topics)
    topic = {t.name: topic.get(t.name) for t in T.ALL_TOPICS}
    t_cmd, t_state, t_ref, t_js, t_diag = (
        topic[T.VALVE_COMMAND.name],
        topic[T.CONTROLLER_STATE.name],
        topic[T.REFERENCE.name],
        topic[T.JOINT_STATES.name],
        topic[T.DIAGNOSTICS.name],
    )
    wanted = {t for t in (t_cmd, t_state, t_ref, t_js, t_diag) if t}
    cmd_log: List[int] = []
    cmd_pub: List[int] = []
    cmd_stamp: List[int] = []
    cmd_u: List[float] = []
    state_stamps: List[int] = []
    diag_msgs: List[Any] = []
    st_stamp: List[int] = []
    st_err: List[float] = []
    ref_stamp: List[int] = []
    ref_pos: List[float] = []
    js_stamp: List[int] = []
    js_pos: List[float] = []
    sample_stamps: List[int] = []
    t0_traj: Optional[int] = None
    first_ref_log: Optional[int] = None
    err_index: Optional[int] = None
    err_names: Optional[Tuple[str, ...]] = None
    diags: Dict[str, Dict[str, str]] = {}
    series: Dict[str, List[Tuple[int, Dict[str, str]]]] = {}
    for name, log_ns, pub_ns, msg in bag.iter_messages(topics=wanted, decode=True):
        if name == t_cmd:
            cmd_log.append(log_ns)
            cmd_pub.append(pub_ns)
            cmd_stamp.append(msg.stamp)
            cmd_u.append(msg.position[0] if msg.position else math.nan)
        elif name == t_state:
            state_stamps.append(msg.stamp)
            if msg.name is not err_names:
                err_names = msg.name
                err_index = msg.name.index("y_err_m") if "y_err_m" in msg.name else None
            if err_index is not None and err_index < len(msg.position):
                st_stamp.append(msg.stamp)
                st_err.append(msg.position[err_index])
        elif name == t_ref:
            if msg.points and msg.points[0].positions:
                pt = msg.points[0]
                if t0_traj is None or log_ns < first_ref_log:
                    t0_traj = msg.stamp - pt.time_from_start
                    first_ref_log = log_ns
                ref_stamp.append(msg.stamp)
                ref_pos.append(pt.positions[0])
        elif name == t_js:
            sample_stamps.append(msg.stamp)
            if msg.position:
                js_stamp.append(msg.stamp)
                js_pos.append(msg.position[0])
        elif name == t_diag:
            diag_msgs.append(msg)
            for st in msg.status:
                values = diags[st.name] = {kv.key: kv.value for kv in st.values}
                series.setdefault(st.name, []).append((log_ns, values))
    report = bag.report
    rate = cfg.controller.control_rate_hz
    period_ms = 1e3 / rate
    out: Dict[str, Any] = {
        "bag": str(bag_path),
        "bag_complete": bool(bag.has_summary and not report.truncated),
        "read_report": str(report),
        "config_source": cfg_source or "schema defaults (no config record in the bag)",
        "mass_kg": cfg.plant.mass_kg,
        "control_rate_hz": rate,
        "message_counts": {k: v for k, v in bag.message_counts.items()},
        "duration_s": ((bag.end_time - bag.start_time) / _NS)
        if bag.start_time is not None
        else 0.0,
    }

    # control ticks, command period, latency
    cl = np.asarray(cmd_log, dtype=np.int64)
    cp = np.asarray(cmd_pub, dtype=np.int64)
    cs = np.asarray(cmd_stamp, dtype=np.int64)
    order = np.argsort(cl, kind="stable")
    cl, cp, cs = cl[order], cp[order], cs[order]
    if log_window is not None:
        keep = (cl >= log_window[0]) & (cl <= log_window[1])
        cl, cp, cs = cl[keep], cp[keep], cs[keep]
    ct = command_timing(cs, cl, cp, sample_stamps if t_js else None, scale=1e-6)
    n_cmd = int(cl.size)
    span = (cl[-1] - cl[0]) / _NS if n_cmd > 1 else 0.0
    expected = span * rate + 1.0 if n_cmd else 0.0
    out.update(
        {
            "commands": n_cmd,
            "command_span_s": span,
            "ticks_expected": expected,
            "ticks_fraction": n_cmd / expected if expected > 0 else float("nan"),
            "ticks_target": TICKS_TARGET,
            "missed_ticks": missed_ticks(cs, period_ms * 1e-3),
            "command_period_ms": ct["period_received"],
            "latency_ms": ct["latency_received"],
            "command_period_sent_ms": ct["period"] if ct["sent"] else None,
            "latency_sent_ms": ct["latency"] if ct["sent"] else None,
            "period_latency_basis": ct["basis"],
            "latency_basis": ct["latency_basis"],
        }
    )
    out["ticks_ok"] = bool(out["ticks_fraction"] >= TICKS_TARGET)

    # steady-state tracking error
    w0, w1 = steady_window(cfg)
    out["window_s"] = [w0, w1]
    e = t_rel = None
    # controller/state only where the controller computed (almost) every sample: a stretch of
    # safe voltage (a fault, a following-error trip, a dead controller) has no y_err, and the
    # axis' error there is what joint_states and the reference say
    covered = True
    if t0_traj is not None and st_stamp and js_stamp:
        covered = state_covers(st_stamp, js_stamp, t0_traj + int(w0 * 1e9), t0_traj + int(w1 * 1e9))
    if t0_traj is not None and st_stamp and covered:
        out["error_source"] = "controller/state y_err_m"
        t_rel = (np.asarray(st_stamp, dtype=np.int64) - t0_traj) / _NS
        e = np.asarray(st_err, dtype=float)
    elif t0_traj is not None and js_stamp and len(ref_stamp) > 1:
        out["error_source"] = (
            "joint_states position - reference position (interpolated at the stamp)"
            + (
                ""
                if covered
                else "; controller/state has a gap > 0.1 s in the window (safe voltage)"
            )
        )
        rs = np.asarray(ref_stamp, dtype=np.int64)
        ro = np.argsort(rs, kind="stable")
        js = np.asarray(js_stamp, dtype=np.int64)
        t_rel = (js - t0_traj) / _NS
        e = np.asarray(js_pos) - np.interp(
            js.astype(float), rs[ro].astype(float), np.asarray(ref_pos)[ro]
        )
    else:
        out["error_source"] = (
            "none (no reference or no controller/state and joint_states in the bag)"
        )
    if e is not None:
        m = (t_rel >= w0) & (t_rel <= w1)
        ew = e[m]
        out["window_samples"] = int(ew.size)
        out["window_covered"] = bool(
            ew.size > 0 and t_rel[m].max() >= w1 - 2.0 / rate and t_rel[m].min() <= w0 + 2.0 / rate
        )
        out["peak_error_m"] = float(np.max(np.abs(ew))) if ew.size else float("nan")
        out["rms_error_m"] = float(np.sqrt(np.mean(ew * ew))) if ew.size else float("nan")
        out["trajectory_time_s"] = float(t_rel.max()) if t_rel.size else float("nan")
    else:
        out.update(
            window_samples=0,
            window_covered=False,
            peak_error_m=float("nan"),
            rms_error_m=float("nan"),
            trajectory_time_s=float("nan"),
        )
    out["diagnostics"] = diags
    out["diagnostics_series"] = series
    out["faults"] = find_faults(
        cmd_stamp,
        cmd_log,
        cmd_u,
        state_stamps if t_state else None,
        diag_msgs,
        t0_ns=t0_traj,
        last_reference_ns=max(ref_stamp) if ref_stamp else None,
        safe_voltage_v=cfg.controller.safe_voltage_v,
    )
    return out


def _ms(d: Dict[str, float]) -> str:
    return (
        f"p50 {d['p50']:.3f}  p99 {d['p99']:.3f}  p99.9 {d['p99.9']:.3f}  max {d['max']:.3f} ms"
        if d.get("n")
        else "n/a"
    )


def format_summary(s: Dict[str, Any]) -> str:
    """The summary dict as a few aligned lines."""

    def mm(x: float) -> str:
        return "n/a" if x is None or not math.isfinite(x) else f"{x * 1e3:.3f} mm"

    lines = [
        f"bag              {s['bag']} ({'complete' if s['bag_complete'] else 'TRUNCATED'}; "
        f"{s['duration_s']:.2f} s; mass {s['mass_kg']:g} kg)",
        f"control ticks    {s['commands']} commands / {s['ticks_expected']:.0f} expected over "
        f"{s['command_span_s']:.2f} s = {100 * s['ticks_fraction']:.2f} % "
        f"(target >= {100 * s['ticks_target']:.1f} %: {'ok' if s['ticks_ok'] else 'FAIL'}), "
        f"missed {s['missed_ticks']}",
        f"tracking error   peak {mm(s['peak_error_m'])}, RMS {mm(s['rms_error_m'])} in "
        f"t = [{s['window_s'][0]:g}, {s['window_s'][1]:.2f}] s"
        + ("" if s["window_covered"] else " (window NOT fully covered)")
        + f"; from {s['error_source']}",
    ]
    if s.get("command_period_sent_ms"):
        lines += [
            f"command period   {_ms(s['command_period_sent_ms'])} (as sent: DDS source timestamp)",
            f"latency          {_ms(s['latency_sent_ms'])} (sensor stamp -> command sent)",
            f"  as received    period {_ms(s['command_period_ms'])}",
            f"                 latency {_ms(s['latency_ms'])} (sensor stamp -> command received)",
        ]
    else:
        lines += [
            f"command period   {_ms(s['command_period_ms'])} (received by the recorder: the bag "
            "has no source timestamps)",
            f"latency          {_ms(s['latency_ms'])} (sensor stamp -> command received)",
        ]
    lines += [
        "messages         " + ", ".join(f"{k} {v}" for k, v in s["message_counts"].items()),
    ]
    faults = format_faults(s["faults"]) if s.get("faults") else []
    lines += [
        ("faults           " if i == 0 else "                 ") + f for i, f in enumerate(faults)
    ]
    if s.get("faults") and not faults:
        lines.append("faults           none (no trip, no safe-voltage span while the law ran)")
    return "\n".join(lines)


def main(argv=None) -> int:
    import argparse
    import json

    from ..bag import BagError

    p = argparse.ArgumentParser(
        prog="python -m pneumatic_cascade.analysis.summary",
        description="Summary of a recorded run.",
    )
    p.add_argument("bag")
    p.add_argument("--json", action="store_true", help="print the summary dict as JSON")
    a = p.parse_args(argv)
    try:
        s = summarize_run(a.bag)
    except BagError as exc:
        print(f"bag_summary: error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(s, indent=2, default=str) if a.json else format_summary(s))
    return 0


if __name__ == "__main__":
    sys.exit(main())
