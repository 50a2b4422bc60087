"""Offline replay of a recorded run's controller (ROS-free): recompute every valve command from the
recorded sensor and reference streams, sample by sample, and compare with the recorded commands.

Per recorded ``valve_command`` (in log-time order): the sensor sample is the one with the
command's stamp; the reference is the message of that stamp (``stamp``, ``simulate --bag``) or, as
the ROS node does (``extrapolate``), the newest reference message Taylor-extrapolated to the stamp,
identified bit for bit with ``controller/state`` (else the newest one recorded before the command,
counted as a guess). ``controller.delay_compensation`` uses the recorded ``prediction_s``. A
command without a ``controller/state`` of its stamp was a safe-voltage command: the law did not
run, and the next computed sample starts from a reset controller, as in the node.

With the recorded gains a bag of this package's controller replays with zero deviation; other
gains show what that controller would have commanded on the recorded data (open loop).
``acceleration_source = measured``: offline bags take ÿ from ``controller/state accel_used_m_s2``;
a ROS run used ``differentiator`` (JointState carries no acceleration), and so does the replay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from ..core import topics as T
from ..core.config import AxisConfig, from_flat, parse_override, read_params_file, schema
from ..core.control_loop import ControlLoop, point_index
from ..core.trajectory import extrapolate
from .figures import _match, time_origin_ns
from .reading import AnalysisError, RunData, require_streams

__all__ = [
    "ReplayResult",
    "replay",
    "replay_config",
    "extrapolate",
    "reference_mode_of",
    "controller_state",
]

_NS = 1e-9
#: Offsets (in recorder receive order) around the newest reference recorded before a command that
#: are tried when identifying the reference the controller used (a loaded machine delivers the
#: reference to the controller and the recorder with different delays: offsets down to -17 seen).
_SEARCH = tuple(x for d in range(0, 65) for x in ((-d, d) if d else (0,)))


@dataclass
class ReplayResult:
    """Recorded against recomputed valve commands, in publication order.

    ``t_s``: command stamp relative to the trajectory start [s]; ``u_recorded``, ``u_replayed`` [V]
    (NaN where the tick could not be replayed); ``computed``: the law ran on that tick (else it
    was a safe-voltage command)."""

    t_s: np.ndarray
    u_recorded: np.ndarray
    u_replayed: np.ndarray
    computed: np.ndarray
    reference_mode: str
    tolerance_v: float
    config_changes: Dict[str, Any] = field(default_factory=dict)
    skipped_no_sample: int = 0
    skipped_no_reference: int = 0
    reference_identified: int = 0
    reference_guessed: int = 0
    #: guessed ticks whose reference (per controller/state) is not in the bag: reported, not checked
    reference_unrecorded: int = 0
    #: per tick: False where a stateful controller (differentiator, friction observer, full-state
    #: predictor, PID integral) had missed a tick of the bag since its last reset, so that its
    #: state cannot match the recorded one
    checkable: Optional[np.ndarray] = None
    notes: List[str] = field(default_factory=list)

    @property
    def du(self) -> np.ndarray:
        return self.u_replayed - self.u_recorded

    def stats(self) -> Dict[str, Any]:
        """max |ΔU| [V], RMS ΔU [V], ticks and fraction differing by more than the tolerance."""
        du = self.du
        ok = np.isfinite(du)
        d = du[ok]
        n = int(ok.sum())
        diff = np.abs(d) > self.tolerance_v
        first = float(self.t_s[ok][diff][0]) if diff.any() else None
        chk = self.checkable[ok] if self.checkable is not None else np.ones(n, bool)
        return {
            "commands": int(self.u_recorded.size),
            "replayed": n,
            "law_ticks": int(self.computed.sum()),
            "safe_voltage_ticks": int((~self.computed).sum()),
            "skipped_no_sensor_sample": self.skipped_no_sample,
            "skipped_no_reference": self.skipped_no_reference,
            "reference_mode": self.reference_mode,
            "reference_identified": self.reference_identified,
            "reference_guessed": self.reference_guessed,
            "reference_unrecorded": self.reference_unrecorded,
            "max_abs_du_v": float(np.max(np.abs(d))) if n else float("nan"),
            "rms_du_v": float(np.sqrt(np.mean(d * d))) if n else float("nan"),
            "mean_du_v": float(np.mean(d)) if n else float("nan"),
            "ticks_differing": int(diff.sum()),
            "fraction_differing": float(diff.mean()) if n else float("nan"),
            "ticks_checkable": int(chk.sum()),
            "ticks_after_a_gap": int(n - chk.sum()),
            "ticks_differing_checkable": int((diff & chk).sum()),
            "max_abs_du_checkable_v": float(np.max(np.abs(d[chk]))) if chk.any() else float("nan"),
            "tolerance_v": self.tolerance_v,
            "first_difference_s": first,
            "config_changes": {k: list(v) for k, v in self.config_changes.items()},
        }


def replay_config(
    run: RunData,
    params_files: Sequence[str] = (),
    overrides: Sequence[str] = (),
) -> tuple:
    """The controller config: the bag's recorded config (or the defaults, noted), then each params
    file, then ``key=value`` overrides. Returns ``(AxisConfig, {key: (recorded, new)}, notes)``."""
    keys = schema()
    notes = []
    if run.config is not None:
        base = run.config.to_flat()
    else:
        base = (
            from_flat({k: v for k, v in (run.config_flat or {}).items() if k in keys}).to_flat()
            if run.config_flat
            else AxisConfig().to_flat()
        )
        notes.append(
            "the bag holds %s: the replay uses %s"
            % (
                "an invalid config" if run.config_flat else "no config",
                "its valid keys over the defaults" if run.config_flat else "the package defaults",
            )
        )
    flat = dict(base)
    for f in params_files:
        flat.update({k: v for k, v in read_params_file(f).items() if k in keys})
    for text in overrides:
        k, v = parse_override(text)
        if k not in keys:
            raise AnalysisError("--set %s: unknown config key '%s'" % (text, k))
        flat[k] = v
    cfg = from_flat(flat)
    new = cfg.to_flat()
    changes = {k: (base[k], new[k]) for k in new if new[k] != base[k]}
    return cfg, changes, notes


def reference_mode_of(run: RunData) -> str:
    """``stamp`` for a ``simulate --bag`` run, ``extrapolate`` for anything else (a ROS run)."""
    src = str(run.recording.get("source", ""))
    return "stamp" if src.startswith("pneumatic-cascade simulate") else "extrapolate"


def controller_state(cfg: AxisConfig) -> Optional[str]:
    """The internal state the configured controller carries from tick to tick (so that a tick
    missing from the bag leaves the replay's state different until a reset), or None."""
    kind, c = cfg.simulation.controller, cfg.controller
    parts = []
    if kind == "cascade" and c.acceleration_source == "differentiator":
        parts.append("differentiator")
    if kind == "cascade" and cfg.model.friction_compensation == "lugre":
        parts.append("friction observer")  # the bristle state
    if kind == "pid" and cfg.pid.ki_v_per_m_s > 0.0:
        parts.append("integral")
    if kind == "excitation":
        parts.append("programme")
    if c.delay_compensation and c.delay_compensation_mode == "full_state":
        parts.append("full-state predictor")  # the previous command and pΔ, any kind
    return ", ".join(parts) or None


def replay(
    run: RunData,
    cfg: AxisConfig,
    *,
    reference: str = "auto",
    tolerance_v: float = 1e-9,
    config_changes: Optional[Dict[str, Any]] = None,
) -> ReplayResult:
    """Re-run the controller of ``cfg`` over the recorded commands of ``run`` (see module doc).

    ``reference``: ``auto`` (:func:`reference_mode_of`), ``stamp`` or ``extrapolate``;
    ``tolerance_v``: a tick differs if |ΔU| exceeds it [V]."""
    cmd, js, s1, s2, ref = require_streams(
        run,
        (T.VALVE_COMMAND, T.JOINT_STATES, T.CHAMBER1_PRESSURE, T.CHAMBER2_PRESSURE, T.REFERENCE),
        "replay",
    )
    mode = reference_mode_of(run) if reference == "auto" else reference
    if mode not in ("stamp", "extrapolate"):
        raise AnalysisError("reference mode %r: use auto, stamp or extrapolate" % reference)
    notes: List[str] = []
    offline = reference_mode_of(run) == "stamp"
    st = run.stream(T.CONTROLLER_STATE.name)
    # the node's control step: the same law, reset rule, compensator and reference point rule
    loop = ControlLoop(cfg, topic_contract=not offline)
    eff = loop.cfg
    if loop.note:
        notes.append("acceleration_source measured -> differentiator, as the ROS node does")
    use_meas = eff.controller.acceleration_source == "measured"
    if use_meas and (st is None or "accel_used_m_s2" not in st.cols):
        notes.append(
            "acceleration_source measured but no controller/state accel_used_m_s2: ÿ = NaN "
            "(the law then outputs the safe voltage)"
        )
    safe_u = loop.safe_u

    order = np.argsort(cmd.log_ns, kind="stable")
    c_stamp = cmd.stamp_ns[order]
    c_log = cmd.log_ns[order]
    u_rec = cmd.cols["u"][order]
    n = c_stamp.size
    # sensor samples by stamp
    ia, ij = _match(c_stamp, js.stamp_ns)
    j_js = np.full(n, -1)
    j_js[ia] = ij
    ia, i1 = _match(c_stamp, s1.stamp_ns)
    j_p1 = np.full(n, -1)
    j_p1[ia] = i1
    ia, i2 = _match(c_stamp, s2.stamp_ns)
    j_p2 = np.full(n, -1)
    j_p2[ia] = i2
    # state per command (same stamp): computed ticks and, if present, the recorded ỹ, dỹ, ÿ
    j_st = np.full(n, -1)
    if st is not None:
        ia, ist = _match(c_stamp, st.stamp_ns)
        j_st[ia] = ist
        computed = j_st >= 0
    else:
        computed = np.ones(n, bool)
        if not offline:
            notes.append(
                "no controller/state in the bag: every command is taken as computed by the law"
            )
    y, v = js.cols["y"].tolist(), js.cols["v"].tolist()
    p1, p2 = s1.cols["p"].tolist(), s2.cols["p"].tolist()
    st_e = st.cols["y_err_m"].tolist() if st is not None and "y_err_m" in st.cols else None
    st_de = st.cols["v_err_m_s"].tolist() if st is not None and "v_err_m_s" in st.cols else None
    st_a = (
        st.cols["accel_used_m_s2"].tolist()
        if st is not None and "accel_used_m_s2" in st.cols
        else None
    )
    # loop-delay compensation: the horizon tau the node used is recorded per sample
    comp = loop.comp
    st_tau = (
        st.cols["prediction_s"].tolist() if st is not None and "prediction_s" in st.cols else None
    )
    if comp is not None and st_tau is None:
        notes.append(
            "delay_compensation on but no controller/state prediction_s: tau = %g s "
            "(simulation.command_delay_s)" % eff.simulation.command_delay_s
        )
    if mode == "stamp":
        ia, ir = _match(c_stamp, ref.stamp_ns)
        j_ref = np.full(n, -1)
        j_ref[ia] = ir
        r_vals = list(
            zip(
                ref.cols["yd"].tolist(),
                ref.cols["vd"].tolist(),
                ref.cols["ad"].tolist(),
                ref.cols["jd"].tolist(),
            )
        )
    else:
        # reference messages (batches of points) in the order the recorder got them; the newest
        # before each command
        pts = (
            ref.points
            if ref.points is not None
            else dict(
                ref.cols,
                stamp_ns=ref.stamp_ns,
                log_ns=ref.log_ns,
                msg=np.arange(len(ref)),
                point=np.zeros(len(ref)),
            )
        )
        starts = np.flatnonzero(pts["point"] == 0)
        ends = np.append(starts[1:], pts["point"].size)
        m_order = np.argsort(pts["log_ns"][starts], kind="stable")
        k_last = np.searchsorted(pts["log_ns"][starts][m_order], c_log, side="right") - 1
        p_t = pts["stamp_ns"].tolist()
        p_vals = list(
            zip(pts["yd"].tolist(), pts["vd"].tolist(), pts["ad"].tolist(), pts["jd"].tolist())
        )
        msgs = [(int(starts[m]), int(ends[m])) for m in m_order]
        nref = len(msgs)

        def at(m: int, stamp: int):
            """The node's reference rule (:func:`point_index`) on message ``m``."""
            lo, hi = msgs[m]
            i = point_index(p_t, lo, stamp, lo, hi)
            return extrapolate(*p_vals[i], (stamp - p_t[i]) * 1e-9)

    u_new = np.full(n, np.nan)
    res = ReplayResult(
        t_s=np.zeros(0),
        u_recorded=u_rec,
        u_replayed=u_new,
        computed=computed,
        reference_mode=mode,
        tolerance_v=tolerance_v,
        config_changes=dict(config_changes or {}),
        notes=notes,
    )
    law = loop.law
    state = controller_state(eff)
    stateful = state is not None
    checkable = np.ones(n, bool)
    res.checkable = checkable
    tainted = False
    loop.faulted = not offline  # a ROS run's node starts from a reset law (its activation)
    nan = float("nan")
    c_stamp_l = c_stamp.tolist()
    j_js_l, j_p1_l, j_p2_l, j_st_l = j_js.tolist(), j_p1.tolist(), j_p2.tolist(), j_st.tolist()
    for i in range(n):
        if not computed[i]:
            u_new[i] = safe_u
            if not offline:
                loop.faulted = True  # the node resets the law on the next computed sample
            continue
        if loop.faulted:  # the node's first computed sample after a fault, even if not in the bag
            loop.recover()
            tainted = False
        a, b1, b2 = j_js_l[i], j_p1_l[i], j_p2_l[i]
        if a < 0 or b1 < 0 or b2 < 0:
            res.skipped_no_sample += 1
            tainted = stateful
            continue
        stamp = c_stamp_l[i]
        yy, vv = y[a], v[a]
        unrecorded = False
        if mode == "stamp":
            r = int(j_ref[i])
            if r < 0:
                res.skipped_no_reference += 1
                continue
            yd, vd, ad, jd = r_vals[r]
        else:
            k = int(k_last[i])
            js_ = j_st_l[i]
            pick = None
            if st_e is not None and st_de is not None and js_ >= 0:
                e_rec, de_rec = st_e[js_], st_de[js_]
                for dk in _SEARCH:
                    kk = k + dk
                    if 0 <= kk < nref:
                        cand = at(kk, stamp)
                        if yy - cand[0] == e_rec and vv - cand[1] == de_rec:
                            pick = cand
                            k = kk
                            res.reference_identified += 1
                            break
            if pick is None:
                if k < 0:
                    res.skipped_no_reference += 1
                    continue
                pick = at(k, stamp)
                res.reference_guessed += 1
                if st_e is not None and js_ >= 0:
                    # controller/state says no recorded reference is the one used: it never reached
                    # the bag (e.g. the trajectory node's last messages at shutdown); not checkable
                    res.reference_unrecorded += 1
                    unrecorded = True
            yd, vd, ad, jd = pick
        checkable[i] = not tainted and not unrecorded
        am = (
            st_a[j_st_l[i]]
            if (use_meas and st_a is not None and j_st_l[i] >= 0)
            else (0.0 if not use_meas else nan)
        )
        if comp is None:
            u_new[i] = law(stamp, yy, vv, p1[b1], p2[b2], am, (yd, vd, ad, jd), None, 0.0)
            continue
        js_ = j_st_l[i]
        tau_s = st_tau[js_] if st_tau is not None and js_ >= 0 else eff.simulation.command_delay_s
        if mode == "stamp":
            ahead = extrapolate(yd, vd, ad, jd, tau_s)
        else:  # the node: tau in whole ns, the message's point rule at stamp + tau
            tau_ns = int(round(tau_s * 1e9))
            tau_s = tau_ns * 1e-9
            ahead = at(k, stamp + tau_ns)
        u_new[i] = law(stamp, yy, vv, p1[b1], p2[b2], am, (yd, vd, ad, jd), ahead, tau_s)
    t0 = time_origin_ns(run) or (int(c_stamp[0]) if n else 0)
    res.t_s = (c_stamp - t0) * _NS
    if res.reference_guessed:
        notes.append(
            "%d tick(s): the reference used could not be identified from controller/state; "
            "took the newest one recorded before the command" % res.reference_guessed
        )
    if res.reference_unrecorded:
        notes.append(
            "%d of them: controller/state shows the reference used is not in the bag; "
            "not checked" % res.reference_unrecorded
        )
    if res.skipped_no_sample:
        notes.append(
            "%d command(s) without their sensor sample in the bag (not replayed)%s"
            % (
                res.skipped_no_sample,
                "; the controller's internal state (%s) misses those ticks, so the "
                "%d ticks after such a gap (until a reset) are not checkable"
                % (state, int(n - checkable.sum()))
                if stateful
                else "",
            )
        )
    if config_changes:
        notes.append("open loop: the recorded plant did not react to the new commands")
    return res


def plot_replay(res: ReplayResult, path, label: str = "") -> None:
    """Recorded and recomputed U [V] against t, and ΔU [V] below (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    k = max(1, res.t_s.size // 20000)
    a1.plot(res.t_s[::k], res.u_recorded[::k], lw=1.2, label="recorded U")
    a1.plot(res.t_s[::k], res.u_replayed[::k], lw=0.8, ls="--", label="replayed U")
    a1.set_ylabel("valve voltage U [V]")
    changes = ", ".join(
        "%s = %s" % (kk.split(".", 1)[-1], vv[1]) for kk, vv in res.config_changes.items()
    )
    a1.set_title("Replay %s: %s" % (label, changes or "recorded gains"))
    a1.legend(loc="upper right", fontsize=8)
    a2.plot(res.t_s[::k], res.du[::k], lw=0.8, color="C3")
    a2.set_ylabel("ΔU = replayed - recorded [V]")
    a2.set_xlabel("t [s]")
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def format_stats(s: Dict[str, Any]) -> str:
    """Human-readable lines of :meth:`ReplayResult.stats`."""

    def v(x, fmt="%.3g"):
        return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else fmt % x

    lines = [
        "%d commands: %d replayed (%d by the law, %d safe voltage), %d without their sensor "
        "sample, %d without a reference"
        % (
            s["commands"],
            s["replayed"],
            s["law_ticks"],
            s["safe_voltage_ticks"],
            s["skipped_no_sensor_sample"],
            s["skipped_no_reference"],
        )
    ]
    ref = {
        "stamp": "the reference message with the sensor sample's stamp",
        "extrapolate": "newest reference extrapolated to the sensor stamp (%d identified from "
        "controller/state, %d guessed)" % (s["reference_identified"], s["reference_guessed"]),
    }
    lines.append("reference: " + ref.get(s["reference_mode"], s["reference_mode"]))
    ch = s["config_changes"]
    lines.append(
        "gains: "
        + (
            "recorded"
            if not ch
            else ", ".join("%s %s -> %s" % (k, a, b) for k, (a, b) in ch.items())
        )
    )
    lines.append(
        "max |dU| = %s V, RMS dU = %s V, ticks differing by > %g V: %d (%s %%)"
        % (
            v(s["max_abs_du_v"]),
            v(s["rms_du_v"]),
            s["tolerance_v"],
            s["ticks_differing"],
            v(100 * s["fraction_differing"] if s["replayed"] else float("nan"), "%.2f"),
        )
    )
    if s["ticks_after_a_gap"]:
        lines.append(
            "checkable ticks (no missing sample since the last reset): %d, differing: %d"
            % (s["ticks_checkable"], s["ticks_differing_checkable"])
        )
    if s["ticks_checkable"] < s["replayed"]:
        lines.append("max |dU| over the checkable ticks = %s V" % v(s["max_abs_du_checkable_v"]))
    if s["first_difference_s"] is not None:
        lines.append("first difference at t = %.4f s" % s["first_difference_s"])
    return "\n".join(lines)
