"""Following-error trips and safe-voltage spans of a run, from its bag (ROS-free).

The one owner of this logic: ``up``, ``bag_summary`` and ``analyze`` all call :func:`find_faults`.

* **safe-voltage command**: a ``valve_command`` at exactly ``controller.safe_voltage_v`` without a
  ``controller/state`` of its stamp (no ``controller/state`` in the bag: the voltage decides).
* **span**: consecutive safe-voltage commands in send order, up to the next computed command or
  the bag's end (``until_end``); counted only between the first computed command and the last
  reference message. A following-error trip always starts a span of its own.
* **reason**: the trip, else the fault the controller's ``/diagnostics`` list for the span's start
  (``fault_<i>``, ``fault_<i>_stamp_ns``, else the next status' ``last_fault``).
* **command_fault**: the last status holds a latched command-source fault (a foreign writer).
* **driver_fault**: the valve driver's last status holds a latched fault (e-stop, I/O, sensor).
* **tripped**: the run ended latched (``following_error_trip_stamp_ns`` of the last status).

Times are seconds from ``t0_ns`` (the trajectory start, as in the rest of the analysis).
"""

from __future__ import annotations

import math
from typing import Any, Dict, Iterable, List, Optional, Sequence

import numpy as np

__all__ = ["find_faults", "run_faults", "faults_of_bag", "format_faults", "EMPTY_TRIP"]

#: ``following_error_trip`` value of a controller that has not tripped.
EMPTY_TRIP = "-"
#: Spans listed by :func:`format_faults` (the JSON holds all).
FORMAT_MAX_SPANS = 10
_NS = 1e-9


def _controller_statuses(diagnostics: Iterable[Any]) -> List[tuple]:
    """``(stamp_ns, level, message, {key: value})`` of the controller's statuses, by stamp."""
    out = []
    for arr in diagnostics:
        for st in arr.status:
            values = {kv.key: kv.value for kv in st.values}
            if "safe_voltage_window" in values:
                level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
                out.append((int(arr.stamp), level, st.message, values))
    out.sort(key=lambda s: s[0])
    return out


def _int(text: Any) -> Optional[int]:
    try:
        return int(text)
    except (TypeError, ValueError):
        return None


def find_faults(
    cmd_stamp_ns: Sequence[int],
    cmd_log_ns: Sequence[int],
    cmd_u_v: Sequence[float],
    state_stamp_ns: Optional[Sequence[int]],
    diagnostics: Iterable[Any],
    *,
    t0_ns: Optional[int],
    last_reference_ns: Optional[int],
    safe_voltage_v: float,
) -> Dict[str, Any]:
    """Trips and safe-voltage spans (module doc) as a JSON-ready dict.

    ``cmd_stamp_ns``/``cmd_log_ns``/``cmd_u_v``: every ``valve_command``'s stamp and log
    (receive) time [ns] and U [V];
    ``state_stamp_ns``: the ``controller/state`` stamps (None: the bag has none);
    ``diagnostics``: decoded ``DiagnosticArray`` messages (:mod:`pneumatic_cascade.bag.cdr`);
    ``t0_ns``: time origin (None: the first command); ``last_reference_ns``: stamp of the last
    reference message (None: no reference, every span counts)."""
    cs = np.asarray(cmd_stamp_ns, dtype=np.int64)
    u = np.asarray(cmd_u_v, dtype=np.float64)
    # in the order sent (one reliable writer: the receive order): a safe command on a stale
    # sample carries the time it was sent, a computed one the older stamp of its sample
    order = np.argsort(np.asarray(cmd_log_ns, dtype=np.int64), kind="stable")
    cs, u = cs[order], u[order]
    safe = u == safe_voltage_v
    if state_stamp_ns is not None and len(state_stamp_ns):
        safe &= ~np.isin(cs, np.asarray(state_stamp_ns, dtype=np.int64))
        basis = "valve_command at controller.safe_voltage_v without a controller/state of its stamp"
    else:
        basis = "valve_command at controller.safe_voltage_v (no controller/state in the bag)"
    if t0_ns is None:
        t0_ns = int(cs[0]) if cs.size else 0
    diagnostics = list(diagnostics)
    statuses = _controller_statuses(diagnostics)
    stamps = [s[0] for s in statuses]
    trips: Dict[int, str] = {}  # stamp of the tripping sample -> the trip's text
    entries: Dict[int, tuple] = {}  # stamp of a fault's first safe command -> (text, level)
    for _st, level, _msg, values in statuses:
        text = values.get("following_error_trip", EMPTY_TRIP)
        at = _int(values.get("following_error_trip_stamp_ns"))
        if text and text != EMPTY_TRIP and at is not None:
            trips.setdefault(at, text)
        i = 0
        while f"fault_{i}" in values:
            at = _int(values.get(f"fault_{i}_stamp_ns"))
            if at is not None:
                entries.setdefault(at, (values[f"fault_{i}"], level))
            i += 1
    last = statuses[-1] if statuses else None
    trip_text = last[3].get("following_error_trip", EMPTY_TRIP) if last else EMPTY_TRIP
    tripped = bool(
        trip_text and trip_text != EMPTY_TRIP and last[3].get("state", "active") == "active"
    )
    trip_ns = _int(last[3].get("following_error_trip_stamp_ns")) if tripped else None

    # span starts: the first of a run of safe commands, and every tripping sample (a trip right
    # after another fault, or at the first computed sample, starts a span of its own)
    law = np.flatnonzero(~safe)
    first_law = int(law[0]) if law.size else cs.size
    end_bound = (
        last_reference_ns if last_reference_ns is not None else (int(cs[-1]) if cs.size else 0)
    )
    runs = np.flatnonzero(safe & np.concatenate(([True], ~safe[:-1]))) if cs.size else law
    runs = runs[(runs > first_law) & (cs[runs] <= end_bound)]
    at_trip = np.flatnonzero(safe & np.isin(cs, np.fromiter(trips, np.int64, len(trips))))
    starts = np.union1d(runs, at_trip)
    spans: List[Dict[str, Any]] = []
    for n, i in enumerate(starts):
        nxt = int(np.searchsorted(law, i))
        j = int(law[nxt]) if nxt < law.size else cs.size
        if n + 1 < starts.size:
            j = min(j, int(starts[n + 1]))
        until_end = j >= cs.size
        start = int(cs[i])
        end = max(int(cs[i:j].max()), int(cs[-1]) if until_end else int(cs[j]))
        trip = start in trips
        level: Optional[int] = 2 if trip else None  # of the status that named the reason
        if trip:
            reason = trips[start]
        elif start in entries:
            reason, level = entries[start]
        else:
            reason = "unknown (no controller diagnostics after it)"
            k = int(np.searchsorted(stamps, start))
            if k < len(statuses):
                _st, level, _msg, values = statuses[k]
                reason = (
                    f"{values.get('last_fault', '-')} (the last fault of its diagnostics window)"
                )
        spans.append(
            {
                "start_s": (start - t0_ns) * _NS,
                "end_s": (end - t0_ns) * _NS,
                "duration_s": (end - start) * _NS,
                "commands": j - int(i),
                "until_end": bool(until_end),
                "trip": trip,
                "diagnostics_level": level,
                "reason": reason,
            }
        )
    trip = None
    if tripped:
        if trip_ns is None:
            open_spans = [s for s in spans if s["until_end"]]
            t_s = open_spans[0]["start_s"] if open_spans else math.nan
        else:
            t_s = (trip_ns - t0_ns) * _NS
        trip = {"t_s": t_s, "reason": trip_text}
    return {
        "tripped": tripped,
        "trip": trip,
        "command_fault": _command_fault(diagnostics),
        "driver_fault": _driver_fault(diagnostics),
        "spans": spans,
        "trips": sum(1 for s in spans if s["trip"]),
        "safe_voltage_spans": len(spans),
        "safe_voltage_s": float(sum(s["duration_s"] for s in spans)),
        "safe_voltage_commands": int(sum(s["commands"] for s in spans)),
        "safe_voltage_v": safe_voltage_v,
        "basis": basis,
        "controller_statuses": len(statuses),
    }


def _command_fault(diagnostics: Sequence[Any]) -> Optional[Dict[str, Any]]:
    """The sampling side's latched command-source fault (:mod:`pneumatic_cascade.core.commander`) if
    its last status holds one: ``{"node", "reason"}``, else None."""
    last = None
    for arr in diagnostics:
        for st in arr.status:
            values = {kv.key: kv.value for kv in st.values}
            if "command_source" in values:
                last = (st.name, st.message, values["command_source"])
    if last is None or last[2] != "fault":
        return None
    return {"node": last[0], "reason": last[1]}


def _driver_fault(diagnostics: Sequence[Any]) -> Optional[Dict[str, Any]]:
    """The valve driver's latched fault (:mod:`pneumatic_cascade.hardware.driver`) if its last
    status holds one: ``{"node", "fault", "reason"}``, else None."""
    last = None
    for arr in diagnostics:
        for st in arr.status:
            values = {kv.key: kv.value for kv in st.values}
            if "fault_message" in values and "output" in values:
                last = (st.name, values.get("fault", "-"), values["fault_message"])
    if last is None or last[1] in ("-", ""):
        return None
    return {"node": last[0], "fault": last[1], "reason": last[2]}


def run_faults(run, t0_ns: Optional[int]) -> Dict[str, Any]:
    """:func:`find_faults` of a :class:`~.reading.RunData`."""
    from ..core import topics as T

    cmd = run.stream(T.VALVE_COMMAND.name)
    st = run.stream(T.CONTROLLER_STATE.name)
    ref = run.stream(T.REFERENCE.name)
    last_ref = None
    if ref is not None:
        first = ref.cols["point"] == 0 if "point" in ref.cols else np.ones(len(ref), bool)
        last_ref = int(ref.stamp_ns[first].max()) if first.any() else int(ref.stamp_ns.max())
    cfg, flat = run.config, run.config_flat or {}
    safe_v = (
        cfg.controller.safe_voltage_v
        if cfg is not None
        else float(flat.get("controller.safe_voltage_v", 5.0))
    )
    empty = np.zeros(0, np.int64)
    return find_faults(
        cmd.stamp_ns if cmd is not None else empty,
        cmd.log_ns if cmd is not None else empty,
        cmd.cols["u"] if cmd is not None else np.zeros(0),
        st.stamp_ns if st is not None else None,
        (d for _lt, d in run.diagnostics),
        t0_ns=t0_ns,
        last_reference_ns=last_ref,
        safe_voltage_v=safe_v,
    )


def faults_of_bag(path) -> Dict[str, Any]:
    """:func:`find_faults` of the bag at ``path``, reading only the streams it needs."""
    from ..core import topics as T
    from .figures import time_origin_ns
    from .reading import load_run

    run = load_run(
        path,
        streams=(
            T.VALVE_COMMAND.name,
            T.CONTROLLER_STATE.name,
            T.REFERENCE.name,
            T.DIAGNOSTICS.name,
        ),
    )
    return run_faults(run, time_origin_ns(run))


def format_faults(f: Dict[str, Any]) -> List[str]:
    """Lines for a terminal: the trip the run ended in ("tripped at t = ... s: reason"), then the
    other spans."""
    lines = []
    spans = f.get("spans") or []
    if f.get("command_fault"):
        cf = f["command_fault"]
        lines.append(f"valve commands refused (latched) by {cf['node']}: {cf['reason']}")
    if f.get("driver_fault"):
        df = f["driver_fault"]
        lines.append(f"{df['node']} fault latched ({df['fault']}): {df['reason']}")
    if f.get("tripped"):
        lines.append(f"tripped at t = {f['trip']['t_s']:.3f} s: {f['trip']['reason']}")
        spans = [s for s in spans if not (s["trip"] and s["until_end"])]
    for s in spans[:FORMAT_MAX_SPANS]:
        end = "end of run" if s["until_end"] else f"{s['end_s']:.3f} s"
        what = "trip" if s["trip"] else "safe voltage"
        lines.append(
            f"{what} t = {s['start_s']:.3f} s .. {end} ({s['duration_s']:.3f} s, "
            f"{s['commands']} commands): {s['reason']}"
        )
    if len(spans) > FORMAT_MAX_SPANS:
        lines.append(
            f"... and {len(spans) - FORMAT_MAX_SPANS} more safe-voltage spans "
            f"({f['safe_voltage_s']:.3f} s of safe voltage in all)"
        )
    return lines
