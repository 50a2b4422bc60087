"""The figures of one run from its bag columns (:class:`~.reading.RunData`); no ROS, no matplotlib.

Time origin: t = 0 at the trajectory start (the first reference message's stamp minus its
``time_from_start``); all times are seconds on that axis, from the messages' ``header.stamp``.

* tracking: ỹ = y − y_d, the controller's ``y_err_m`` when the bag has ``controller/state``, else
  the reference interpolated at the sensor stamps; peak and RMS over the steady-state window and
  the whole run.
* pressure: p̃Δ = (p1 − p2) − pΔd, recorded or recomputed (eqs. 12, 16, 17).
* valve: saturation fraction, chattering of U (total variation per second, sign-flip fraction,
  RMS and power fraction above a cut-off frequency).
* timing: :func:`command_timing`, missed ticks against the control rate, commands per sample.
* run: config, mass, gains, where/how recorded, message counts, what a damaged file lost.
* faults: following-error trips and safe-voltage spans (:mod:`.faults`; each also a note).
"""

from __future__ import annotations

import datetime as _dt
import math
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from ..core import metrics as M
from ..core import topics as T
from .faults import format_faults, run_faults
from .reading import RunData

__all__ = [
    "compute_metrics",
    "steady_window",
    "time_origin_ns",
    "error_series",
    "GAIN_KEYS",
    "percentiles",
    "command_timing",
    "send_times",
]

_NS = 1e-9

#: Config keys shown as "gains" of a run.
GAIN_KEYS = (
    "simulation.controller",
    "controller.control_rate_hz",
    "controller.mass_estimate_kg",
    "controller.kd_n_s_per_m",
    "controller.lambda_per_s",
    "controller.k_pa_per_s",
    "controller.boundary_layer_pa",
    "controller.kp_pressure_per_s",
    "controller.reaching_rate_per_s",
    "controller.acceleration_source",
    "controller.pressure_demand_limit",
)


def _nan() -> float:
    return float("nan")


def missed_ticks(stamps_ns, period_s: float) -> int:
    """Control periods without a command: gaps between consecutive distinct command *stamps*
    (the sensor sample times) longer than 1.5 periods, each counted as round(gap / period) - 1.
    Stamps, not receive times: commands delayed and delivered in a bunch are late, not missed."""
    st = np.unique(np.asarray(stamps_ns, dtype=np.int64))
    if st.size < 2 or not period_s > 0:
        return 0
    gaps = np.diff(st) * _NS / period_s
    big = gaps[gaps > 1.5]
    return int(np.sum(np.rint(big) - 1.0))


def percentiles(x, scale: float = 1.0) -> Dict[str, float]:
    """Summary statistics of ``x`` times ``scale``: ``n``, ``mean``, ``min``, ``p50``, ``p90``,
    ``p99``, ``p99.9``, ``max`` (NaN for no data). Percentiles by linear interpolation between
    order statistics (``numpy.percentile``'s default): the one definition of the package's
    timing figures (analyze, bag_summary, the benchmarks)."""
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        out = {k: _nan() for k in ("mean", "min", "p50", "p90", "p99", "p99.9", "max")}
        out["n"] = 0
        return out
    q = np.percentile(x, [50.0, 90.0, 99.0, 99.9])
    return {
        "n": int(x.size),
        "mean": float(np.mean(x)) * scale,
        "min": float(np.min(x)) * scale,
        "p50": float(q[0]) * scale,
        "p90": float(q[1]) * scale,
        "p99": float(q[2]) * scale,
        "p99.9": float(q[3]) * scale,
        "max": float(np.max(x)) * scale,
    }


def send_times(log_ns, pub_ns) -> Tuple[np.ndarray, bool]:
    """(the send time of every message [ns], True if that is the bag's publish time).

    A message's send time is its publish time: the DDS source timestamp its writer put on it, which
    the recorder stores as the bag's ``publish_time``. A bag whose publish times all equal its log
    times (a recorder without source timestamps, ``simulate --bag``, other writers) has no send
    time apart from the log (receive) time, which then stands in for it."""
    log = np.asarray(log_ns, dtype=np.int64)
    pub = log if pub_ns is None else np.asarray(pub_ns, dtype=np.int64)
    sent = bool(pub.size > 1 and np.any(pub != log))
    return (pub if sent else log), sent


def command_timing(
    stamp_ns, log_ns, pub_ns=None, sample_stamps_ns=None, scale: float = 1e-9
) -> Dict[str, Any]:
    """Command period and sensor-to-command latency of ``valve_command``: the one definition of
    these figures for ``analyze``, ``bag_summary`` and the benchmarks.

    As sent (the figures): period = differences of consecutive send times (:func:`send_times`,
    sorted), latency = send time − ``header.stamp`` (the stamp of the sensor sample the command
    was computed from). As received (alongside): the same with the recorder's log times. Latency
    counts only commands whose stamp is one of ``sample_stamps_ns`` (the recorded sensor stamps)
    when any is (a safe-voltage command on a timeout carries the current time, not a sample's).
    Statistics by :func:`percentiles`, times ``scale`` (1e-9: s, 1e-6: ms).

    Returns ``period``, ``latency``, ``period_received``, ``latency_received``, ``sent`` (True if
    the send times are publish times), ``basis`` and ``latency_basis`` (texts)."""
    stamp = np.asarray(stamp_ns, dtype=np.int64)
    log = np.asarray(log_ns, dtype=np.int64)
    send, sent = send_times(log, pub_ns)
    lat_idx = None
    basis = "all commands"
    if sample_stamps_ns is not None and stamp.size:
        ic, _ = _match(stamp, np.unique(np.asarray(sample_stamps_ns, dtype=np.int64)))
        if ic.size:
            lat_idx = ic
            basis = "commands whose stamp is a recorded sensor sample stamp (%d)" % ic.size

    def lat(t):
        d = t - stamp
        return d if lat_idx is None else d[lat_idx]

    return {
        "period": percentiles(np.diff(np.sort(send)), scale),
        "latency": percentiles(lat(send), scale),
        "period_received": percentiles(np.diff(np.sort(log)), scale),
        "latency_received": percentiles(lat(log), scale),
        "sent": sent,
        "basis": (
            "sent: bag publish time (DDS source timestamp)"
            if sent
            else "received: bag log time (the bag has no separate publish times)"
        ),
        "latency_basis": basis,
    }


def time_origin_ns(run: RunData) -> Optional[int]:
    """Stamp [ns] of the trajectory start (first reference stamp − its time_from_start), else the
    first sensor / command stamp; None for a bag without any of them."""
    ref = run.stream(T.REFERENCE.name)
    if ref is not None:
        tfs = ref.cols.get("tfs")
        t0 = int(ref.stamp_ns[0])
        if tfs is not None and math.isfinite(tfs[0]) and 0.0 <= tfs[0] < 1e6:
            t0 -= int(round(tfs[0] * 1e9))
        return t0
    for key in (T.JOINT_STATES.name, T.VALVE_COMMAND.name, T.CONTROLLER_STATE.name):
        s = run.stream(key)
        if s is not None:
            return int(s.stamp_ns[0])
    return None


def steady_window(
    run: RunData,
    t_end: float,
    *,
    window: Optional[Tuple[float, float]] = None,
    start_s: Optional[float] = None,
    length_s: Optional[float] = None,
    periods: Optional[float] = None,
) -> Tuple[Tuple[float, float], str]:
    """The steady-state statistics window (t0, t1) [s] and a sentence saying where it comes from.

    Default: from ``simulation.window_start_s`` (2 s) after the trajectory start over
    ``simulation.window_periods`` (2) periods of the sinusoid if the recorded config says sinusoid,
    else to the end of the run (``t_end``). ``window`` fixes both ends; ``start_s``, ``length_s``,
    ``periods`` override single parts."""
    if window is not None:
        return (float(window[0]), float(window[1])), "set by the user"
    cfg = run.config
    start = start_s if start_s is not None else (cfg.simulation.window_start_s if cfg else 2.0)
    if length_s is not None:
        return (
            start,
            start + length_s,
        ), "%.3g s after the trajectory start, %.3g s long (user)" % (start, length_s)
    flat = run.config_flat or {}
    ttype = cfg.trajectory.type if cfg else flat.get("trajectory.type")
    omega = cfg.trajectory.omega_rad_s if cfg else flat.get("trajectory.omega_rad_s")
    if ttype == "sinusoid" and omega:
        n = periods if periods is not None else (cfg.simulation.window_periods if cfg else 2.0)
        period = 2.0 * math.pi / float(omega)
        return (start, start + n * period), (
            "%.3g s after the trajectory start over %g periods of the "
            "sinusoid (%.3f s each)" % (start, n, period)
        )
    why = "no recorded config" if not flat else "trajectory %s" % ttype
    return (
        start,
        max(start, t_end),
    ), "%.3g s after the trajectory start to the end of the run (%s)" % (start, why)


def _match(a: np.ndarray, b: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Indices (ia, ib) with a[ia] == b[ib] for sorted int arrays (first match of each a)."""
    if a.size == 0 or b.size == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    j = np.searchsorted(b, a)
    j = np.minimum(j, b.size - 1)
    ok = b[j] == a
    return np.flatnonzero(ok), j[ok]


def _hermite(ts: np.ndarray, tr: np.ndarray, yr: np.ndarray, vr: Optional[np.ndarray]):
    """Reference value at times ``ts`` (inside [tr[0], tr[-1]]) by cubic Hermite interpolation
    with the reference velocity, or linear interpolation without one."""
    if vr is None or not np.all(np.isfinite(vr)) or tr.size < 2:
        return np.interp(ts, tr, yr)
    i = np.clip(np.searchsorted(tr, ts, side="right") - 1, 0, tr.size - 2)
    h = tr[i + 1] - tr[i]
    h = np.where(h > 0, h, 1.0)
    s = (ts - tr[i]) / h
    h00 = (1 + 2 * s) * (1 - s) ** 2
    h10 = s * (1 - s) ** 2
    h01 = s * s * (3 - 2 * s)
    h11 = s * s * (s - 1)
    return h00 * yr[i] + h10 * h * vr[i] + h01 * yr[i + 1] + h11 * h * vr[i + 1]


def error_series(run: RunData, t0_ns: int) -> Dict[str, Any]:
    """The position error ỹ = y − y_d [m] on its own time base [s] and how it was obtained.

    Returns ``{"t", "e", "source", "yd_at_sensor"}``: from ``controller/state`` ``y_err_m`` (the
    value the controller used, at the sensor stamp), else ``y`` of ``joint_states`` minus the
    reference interpolated at the sensor stamps (only inside the reference's time span)."""
    st = run.stream(T.CONTROLLER_STATE.name)
    js, ref = run.stream(T.JOINT_STATES.name), run.stream(T.REFERENCE.name)
    note = ""
    if st is not None and "y_err_m" in st.cols and np.isfinite(st.cols["y_err_m"]).any():
        e = st.cols["y_err_m"]
        ok = np.isfinite(e)
        # only where the controller computed (almost) every sample inside the reference's span:
        # a stretch of safe voltage (fault, following-error trip, dead controller) has no y_err
        if (
            js is None
            or ref is None
            or M.state_covers(st.stamp_ns[ok], js.stamp_ns, ref.stamp_ns[0], ref.stamp_ns[-1])
        ):
            return {
                "t": (st.stamp_ns[ok] - t0_ns) * _NS,
                "e": e[ok],
                "source": "controller/state y_err_m (the controller's y - y_d at the sensor stamp)",
            }
        note = "; controller/state has a gap > 0.1 s (safe voltage)"
    if js is None or ref is None:
        return {
            "t": np.zeros(0),
            "e": np.zeros(0),
            "source": "none: the bag has neither controller/state nor joint_states + reference",
        }
    ia, ib = _match(js.stamp_ns, ref.stamp_ns)
    ts = (js.stamp_ns - t0_ns) * _NS
    tr = (ref.stamp_ns - t0_ns) * _NS
    if ia.size >= 0.99 * js.stamp_ns.size and ia.size:
        return {
            "t": ts[ia],
            "e": js.cols["y"][ia] - ref.cols["yd"][ib],
            "source": "joint_states y - reference y_d with the same stamp" + note,
        }
    inside = (ts >= tr[0]) & (ts <= tr[-1])
    vr = ref.cols.get("vd")
    yd = _hermite(ts[inside], tr, ref.cols["yd"], vr)
    how = "cubic Hermite with v_d" if vr is not None and np.all(np.isfinite(vr)) else "linear"
    return {
        "t": ts[inside],
        "e": js.cols["y"][inside] - yd,
        "source": "joint_states y - reference interpolated (%s) at the sensor stamps%s"
        % (how, note),
    }


def _pressure_error(run: RunData, t0_ns: int) -> Dict[str, Any]:
    """p̃Δ [Pa] and pΔd [Pa] on their time base, from controller/state or recomputed."""
    st = run.stream(T.CONTROLLER_STATE.name)
    if (
        st is not None
        and "p_delta_err_pa" in st.cols
        and np.isfinite(st.cols["p_delta_err_pa"]).any()
    ):
        return {
            "t": (st.stamp_ns - t0_ns) * _NS,
            "err": st.cols["p_delta_err_pa"],
            "pd": st.cols.get("p_delta_d_pa"),
            "source": "controller/state p_delta_err_pa",
        }
    js, p1, p2, ref = (
        run.stream(k)
        for k in (
            T.JOINT_STATES.name,
            T.CHAMBER1_PRESSURE.name,
            T.CHAMBER2_PRESSURE.name,
            T.REFERENCE.name,
        )
    )
    cfg = run.config
    if js is None or p1 is None or p2 is None or ref is None or cfg is None:
        missing = "the recorded config" if cfg is None else "a sensor or reference stream"
        return {
            "t": np.zeros(0),
            "err": np.zeros(0),
            "pd": None,
            "source": "none: no controller/state and %s missing to recompute it" % missing,
        }
    i1, j1 = _match(js.stamp_ns, p1.stamp_ns)
    i2, j2 = _match(js.stamp_ns[i1], p2.stamp_ns)
    idx, k1, k2 = i1[i2], j1[i2], j2
    ts = (js.stamp_ns[idx] - t0_ns) * _NS
    tr = (ref.stamp_ns - t0_ns) * _NS
    inside = (ts >= tr[0]) & (ts <= tr[-1])
    idx, k1, k2, ts = idx[inside], k1[inside], k2[inside], ts[inside]
    vr = ref.cols.get("vd")
    yd = _hermite(ts, tr, ref.cols["yd"], vr)
    vd = np.interp(ts, tr, vr) if vr is not None else np.zeros_like(ts)
    ad = np.interp(ts, tr, ref.cols["ad"]) if "ad" in ref.cols else np.zeros_like(ts)
    e = js.cols["y"][idx] - yd
    de = js.cols["v"][idx] - vd
    c = cfg.controller
    A = cfg.cylinder.area_m2
    if cfg.simulation.controller == "pid":
        pd = c.mass_estimate_kg * ad / A if cfg.pid.pressure_feedforward else np.zeros_like(ts)
    else:
        s = de + c.lambda_per_s * e
        pd = (c.mass_estimate_kg * (ad - c.lambda_per_s * de) - c.kd_n_s_per_m * s) / A
        if c.pressure_demand_limit:
            lim = cfg.gas.supply_pressure_pa - cfg.gas.atmosphere_pressure_pa
            pd = np.clip(pd, -lim, lim)
    err = p1.cols["p"][k1] - p2.cols["p"][k2] - pd
    return {
        "t": ts,
        "err": err,
        "pd": pd,
        "source": "recomputed: (p1 - p2) - pΔd(sensors, interpolated reference, recorded gains)",
    }


def hf_content(
    u: np.ndarray, t: np.ndarray, cutoff_hz: float, rate_hz: float
) -> Tuple[float, float]:
    """(RMS [V], fraction of the variance) of ``u`` above ``cutoff_hz``: ``u`` resampled on a
    uniform ``rate_hz`` grid, mean removed, the FFT bins up to the cut-off zeroed (Parseval)."""
    if u.size < 16 or not rate_hz > 2 * cutoff_hz or t[-1] <= t[0]:
        return _nan(), _nan()
    n = int(math.floor((t[-1] - t[0]) * rate_hz)) + 1
    grid = t[0] + np.arange(n) / rate_hz
    x = np.interp(grid, t, u)
    x = x - x.mean()
    var = float(np.mean(x * x))
    X = np.fft.rfft(x)
    f = np.fft.rfftfreq(n, 1.0 / rate_hz)
    X[f <= cutoff_hz] = 0.0
    hf = np.fft.irfft(X, n)
    p = float(np.mean(hf * hf))
    return math.sqrt(p), (p / var if var > 0 else 0.0)


def _timing(run: RunData, rate_hz: Optional[float], rate_source: str) -> Dict[str, Any]:
    cmd = run.stream(T.VALVE_COMMAND.name)
    out: Dict[str, Any] = {"control_rate_hz": rate_hz, "control_rate_source": rate_source}
    if cmd is None:
        out["commands"] = 0
        return out
    js = run.stream(T.JOINT_STATES.name)
    ct = command_timing(cmd.stamp_ns, cmd.log_ns, cmd.pub_ns, None if js is None else js.stamp_ns)
    per = np.diff(np.sort(send_times(cmd.log_ns, cmd.pub_ns)[0])) * _NS
    if rate_hz is None and per.size:
        med = float(np.median(per))
        rate_hz = 1.0 / med if med > 0 else None
        out["control_rate_hz"], out["control_rate_source"] = rate_hz, "median command period"
    n = len(cmd)
    out["commands"] = n
    out["period_latency_basis"] = ct["basis"]
    out["command_period_s"] = ct["period"]
    out["command_period_received_s"] = ct["period_received"]
    span = (cmd.stamp_ns[-1] - cmd.stamp_ns[0]) * _NS
    if rate_hz:
        T_s = 1.0 / rate_hz
        expected = int(round(span * rate_hz)) + 1
        missed = missed_ticks(cmd.stamp_ns, T_s)
        out["expected_ticks"] = expected
        out["missed_ticks"] = missed
        out["missed_tick_fraction"] = missed / expected if expected else _nan()
        out["late_periods"] = int(np.count_nonzero(per > 1.5 * T_s))
        out["late_period_threshold_s"] = 1.5 * T_s
    out["latency_basis"] = ct["latency_basis"]
    out["latency_s"] = ct["latency"]
    out["latency_received_s"] = ct["latency_received"]
    if js is not None:
        lo, hi = cmd.stamp_ns[0], cmd.stamp_ns[-1]
        sens = js.stamp_ns[(js.stamp_ns >= lo) & (js.stamp_ns <= hi)]
        ia, _ = _match(np.unique(cmd.stamp_ns), sens)
        used = np.unique(sens).size
        out["sensor_samples_in_span"] = int(sens.size)
        out["sensor_samples_without_command"] = int(used - ia.size)
        ic, _ = _match(cmd.stamp_ns, np.unique(js.stamp_ns))
        out["commands_without_sensor_sample"] = int(n - ic.size)
        out["commands_reusing_a_sample"] = int(n - np.unique(cmd.stamp_ns).size)
        out["sensor_period_s"] = percentiles(
            np.diff(np.sort(send_times(js.log_ns, js.pub_ns)[0])), _NS
        )
    return out


def _lost(run: RunData) -> Dict[str, Any]:
    """What a damaged or cut bag lost. The expected message count comes from the summary (intact
    file), else metadata.yaml, else (a ``simulate --bag`` run) the recorded duration x rate x the
    streams written; without any of them the loss after a cut is unknown and only the part of the
    last record that was cut is estimated from the bytes."""
    rep = run.report
    out: Dict[str, Any] = {
        "complete": bool(rep.ok and run.decode_errors == 0),
        "truncated": bool(rep.truncated),
        "error": rep.error,
        "bytes_total": rep.bytes_total,
        "bytes_read": rep.bytes_read,
        "bytes_unread": max(0, rep.bytes_total - rep.bytes_read),
        "bad_chunks": rep.bad_chunks,
        "messages_recovered": rep.messages,
        "decode_errors": run.decode_errors + rep.decode_errors,
    }
    expected, basis = None, None
    flat = run.config_flat or {}
    if run.has_summary:
        expected, basis = sum(c for _t, c in run.bag_topics.values()), "summary"
    elif run.bag_metadata and isinstance(run.bag_metadata.get("message_count"), int):
        expected, basis = run.bag_metadata["message_count"], "metadata.yaml"
    elif (
        str(run.recording.get("source", "")).startswith("pneumatic-cascade simulate")
        and "simulation.duration_s" in flat
        and "controller.control_rate_hz" in flat
    ):
        ticks = int(
            round(float(flat["simulation.duration_s"]) * float(flat["controller.control_rate_hz"]))
        )
        streams = len([n for n in run.bag_topics if n.lstrip("/") != "diagnostics"])
        expected, basis = (
            ticks * streams,
            "recorded config: simulation.duration_s x control rate x streams",
        )
    elif rep.ok:
        expected, basis = rep.messages, "complete pass"
    out["messages_expected"], out["messages_expected_basis"] = expected, basis
    per_byte = rep.messages / rep.bytes_read if rep.bytes_read else 0.0
    per_chunk = rep.messages / rep.chunks if rep.chunks else 0.0
    out["messages_in_cut_or_bad_records_estimate"] = int(
        round(out["bytes_unread"] * per_byte + rep.bad_chunks * per_chunk)
    )
    out["messages_lost"] = max(0, expected - rep.messages) if expected is not None else None
    return out


def _iso(ns: Optional[int]) -> Optional[str]:
    if ns is None:
        return None
    return _dt.datetime.fromtimestamp(ns * _NS, _dt.timezone.utc).isoformat(timespec="milliseconds")


def compute_metrics(
    run: RunData,
    *,
    window: Optional[Tuple[float, float]] = None,
    window_start_s: Optional[float] = None,
    window_length_s: Optional[float] = None,
    window_periods: Optional[float] = None,
    cutoff_hz: float = 50.0,
    flip_threshold_v: float = 1.0,
) -> Dict[str, Any]:
    """All figures of one run as a JSON-ready dict (SI units; keys name their unit).

    Sections: ``run`` (label, path, recording, config summary, message counts, ``read`` = what was
    lost), ``window_s``/``window_source``/``time_origin``, ``tracking``, ``pressure``, ``valve``,
    ``timing``, ``diagnostics``, ``faults``, ``notes``. The window options are those of
    :func:`steady_window`; ``cutoff_hz`` is the chattering cut-off, ``flip_threshold_v`` that of
    the sign-flip count."""
    notes: List[str] = list(run.notes)
    cfg = run.config
    flat = run.config_flat or {}
    t0 = time_origin_ns(run)
    out: Dict[str, Any] = {"label": run.label, "path": run.path}
    counts = {k: len(s) for k, s in run.streams.items()}
    end_stamps = [
        int(s.stamp_ns[-1]) for s in run.streams.values() if len(s) and s.key != T.DIAGNOSTICS.name
    ]
    t_end = ((max(end_stamps) - t0) * _NS) if (end_stamps and t0 is not None) else 0.0
    recording = {
        "library": run.library,
        "profile": run.profile,
        "files": run.files,
        "bytes": run.bytes_total,
        "config_record": run.config_record,
        **run.recording,
    }
    if run.bag_metadata:
        recording["rosbag2_metadata_version"] = run.bag_metadata.get("version")
    starts = [int(s.log_ns.min()) for s in run.streams.values() if len(s)]
    recording["start_time_utc"] = _iso(min(starts)) if starts else None
    out["run"] = {
        "mass_kg": flat.get("plant.mass_kg"),
        "controller": flat.get("simulation.controller"),
        "gains": {k: flat[k] for k in GAIN_KEYS if k in flat},
        "trajectory": {k: v for k, v in flat.items() if k.startswith("trajectory.")},
        "recording": recording,
        "topics": {k: run.topic_map.get(k) for k in run.streams},
        "message_counts": counts,
        "bag_topics": {n: {"type": t, "messages": c} for n, (t, c) in run.bag_topics.items()},
        "duration_s": t_end,
        "read": _lost(run),
        "read_seconds": run.read_seconds,
        "config": flat or None,
    }
    if not flat:
        notes.append(
            "the bag holds no run configuration (metadata record): mass, gains and the "
            "sinusoid window are unknown"
        )
    if t0 is None:
        out.update(
            window_s=[_nan(), _nan()],
            window_source="no data",
            time_origin=None,
            tracking={},
            pressure={},
            valve={},
            timing=_timing(run, None, ""),
            diagnostics={},
            faults=run_faults(run, None),
            notes=notes + ["the bag holds none of the contract's data streams"],
        )
        return out
    (w0, w1), wsrc = steady_window(
        run,
        t_end,
        window=window,
        start_s=window_start_s,
        length_s=window_length_s,
        periods=window_periods,
    )
    out["window_s"] = [w0, w1]
    out["window_source"] = wsrc
    out["time_origin"] = {
        "stamp_ns": t0,
        "utc": _iso(t0),
        "definition": "trajectory start: first reference stamp - its time_from_start"
        if run.stream(T.REFERENCE.name)
        else "first sensor/command stamp (no reference)",
    }

    # tracking
    es = error_series(run, t0)
    t, e = es["t"], es["e"]
    m = M.window_mask(t, (w0, w1))
    peak, rms = M.peak_rms(e[m])
    peak_all, rms_all = M.peak_rms(e)
    dt_nom = (t[1] - t[0]) if t.size > 1 else 0.0
    covered = bool(m.any() and t[m][-1] >= w1 - 2 * dt_nom)
    if not covered and t.size:
        notes.append(
            "the run ends (t = %.2f s) before the steady-state window does (%.2f s): the "
            "window figures cover part of it" % (float(t[-1]), w1)
        )
    out["tracking"] = {
        "peak_error_m": peak,
        "rms_error_m": rms,
        "peak_error_whole_run_m": peak_all,
        "rms_error_whole_run_m": rms_all,
        "window_covered": covered,
        "samples_in_window": int(m.sum()),
        "samples": int(t.size),
        "error_source": es["source"],
    }

    # pressure
    ps = _pressure_error(run, t0)
    pm = M.window_mask(ps["t"], (w0, w1))
    pe = ps["err"]
    ppk, prms = M.peak_rms(pe[pm][np.isfinite(pe[pm])])
    ppk_all, prms_all = M.peak_rms(pe[np.isfinite(pe)])
    out["pressure"] = {
        "peak_pressure_error_pa": ppk,
        "rms_pressure_error_pa": prms,
        "peak_pressure_error_whole_run_pa": ppk_all,
        "rms_pressure_error_whole_run_pa": prms_all,
        "source": ps["source"],
    }

    # valve
    valve: Dict[str, Any] = {"cutoff_hz": cutoff_hz}
    cmd = run.stream(T.VALVE_COMMAND.name)
    rate = cfg.controller.control_rate_hz if cfg else flat.get("controller.control_rate_hz")
    rate_src = "recorded config" if rate else ""
    timing = _timing(run, rate, rate_src)
    rate = timing.get("control_rate_hz")
    null_v = cfg.valve.null_voltage_v if cfg else float(flat.get("valve.null_voltage_v", 5.0))
    if cmd is not None:
        tu = (cmd.stamp_ns - t0) * _NS
        u = cmd.cols["u"]
        um = M.window_mask(tu, (w0, w1))
        st = run.stream(T.CONTROLLER_STATE.name)
        if st is not None and "saturated" in st.cols:
            sat, ts_ = st.cols["saturated"] > 0.5, (st.stamp_ns - t0) * _NS
            valve["saturation_source"] = "controller/state saturated"
        else:
            vmin = cfg.valve.voltage_min_v if cfg else float(flat.get("valve.voltage_min_v", 0.0))
            vmax = cfg.valve.voltage_max_v if cfg else float(flat.get("valve.voltage_max_v", 10.0))
            sat, ts_ = (u <= vmin + 1e-6) | (u >= vmax - 1e-6), tu
            valve["saturation_source"] = "valve_command at its limits [%g, %g] V" % (vmin, vmax)
        sm = M.window_mask(ts_, (w0, w1))
        valve["saturated_fraction"] = float(np.mean(sat[sm])) if sm.any() else _nan()
        valve["saturated_fraction_whole_run"] = float(np.mean(sat)) if sat.size else _nan()
        valve["total_variation_v_per_s"] = (
            M.total_variation_per_s(u[um], tu[um]) if um.sum() > 1 else _nan()
        )
        valve["sign_flip_fraction"] = (
            M.sign_flip_fraction(u[um], null_v, flip_threshold_v) if um.any() else _nan()
        )
        valve["sign_flip_threshold_v"] = flip_threshold_v
        valve["null_voltage_v"] = null_v
        hf_rms, hf_frac = (
            hf_content(u[um], tu[um], cutoff_hz, rate or 0.0) if um.sum() > 16 else (_nan(), _nan())
        )
        valve["rms_above_cutoff_v"] = hf_rms
        valve["power_fraction_above_cutoff"] = hf_frac
        valve["mean_v"] = float(np.mean(u[um])) if um.any() else _nan()
    out["valve"] = valve
    out["timing"] = timing

    # diagnostics
    worst: Dict[str, int] = {}
    non_ok = 0
    for _lt, d in run.diagnostics:
        for s in d.status:
            worst[s.name] = max(worst.get(s.name, 0), int(s.level))
            non_ok += s.level != 0
    out["diagnostics"] = {
        "messages": len(run.diagnostics),
        "non_ok_statuses": non_ok,
        "worst_level": worst,
    }

    # following-error trips and safe-voltage spans
    out["faults"] = f = run_faults(run, t0)
    notes += format_faults(f)
    if run.report is not None and not out["run"]["read"]["complete"]:
        r = out["run"]["read"]
        lost = r.get("messages_lost")
        notes.append(
            "damaged/cut bag: read %d of %d bytes, %d messages recovered (up to t = %.3f s), %s%s"
            % (
                r["bytes_read"],
                r["bytes_total"],
                r["messages_recovered"],
                t_end,
                ("%d lost (expected from the %s)" % (lost, r["messages_expected_basis"]))
                if lost is not None
                else (
                    "the loss after the cut is unknown (no summary, no metadata.yaml); "
                    "about %d in the cut record"
                )
                % r["messages_in_cut_or_bad_records_estimate"],
                (": " + r["error"]) if r["error"] else "",
            )
        )
    out["notes"] = notes
    return out
