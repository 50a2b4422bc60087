"""Tracking and valve metrics of one run (shared by the offline simulation and the bag analysis).

All inputs are numpy arrays in SI units sampled at the control ticks.
"""

from __future__ import annotations

import math
from typing import Tuple

import numpy as np


def window_mask(t: np.ndarray, window: Tuple[float, float]) -> np.ndarray:
    return (t >= window[0]) & (t <= window[1])


def peak_rms(x: np.ndarray) -> Tuple[float, float]:
    if x.size == 0:
        return float("nan"), float("nan")
    return float(np.max(np.abs(x))), float(np.sqrt(np.mean(x * x)))


def total_variation_per_s(u: np.ndarray, t: np.ndarray) -> float:
    """Σ|ΔU| / duration [V/s]: a chattering measure of the valve voltage."""
    if u.size < 2 or t[-1] <= t[0]:
        return float("nan")
    return float(np.sum(np.abs(np.diff(u))) / (t[-1] - t[0]))


def sign_flip_fraction(u: np.ndarray, null_v: float = 5.0, threshold_v: float = 1.0) -> float:
    """Fraction of ticks where the command jumps from beyond +threshold to beyond -threshold about
    the null (or back): the "bang-bang" chatter that position error alone hides
    (docs/MODEL.md §8.2)."""
    if u.size < 2:
        return float("nan")
    c = u - null_v
    flips = ((c[1:] > threshold_v) & (c[:-1] < -threshold_v)) | (
        (c[1:] < -threshold_v) & (c[:-1] > threshold_v)
    )
    return float(np.mean(flips))


def run_metrics(t, y, yd, voltage, saturated, p_err, window, null_v: float = 5.0) -> dict:
    """Peak/RMS tracking error in the steady-state ``window`` (t0, t1) [s] and over the whole run,
    valve saturation fraction, chattering (total variation [V/s], sign-flip fraction about the null
    voltage ``null_v`` [V]) and peak |p̃Δ|."""
    e = y - yd
    m = window_mask(t, window)
    peak, rms = peak_rms(e[m])
    peak_all, rms_all = peak_rms(e)
    return {
        "window_s": [float(window[0]), float(window[1])],
        "window_covered": bool(
            m.any() and t[m][-1] >= window[1] - 2 * (t[1] - t[0] if t.size > 1 else 0)
        ),
        "peak_error_m": peak,
        "rms_error_m": rms,
        "peak_error_whole_run_m": peak_all,
        "rms_error_whole_run_m": rms_all,
        "valve_saturated_fraction": float(np.mean(saturated[m])) if m.any() else float("nan"),
        "valve_saturated_fraction_whole_run": float(np.mean(saturated))
        if saturated.size
        else float("nan"),
        "voltage_total_variation_v_per_s": total_variation_per_s(voltage[m], t[m])
        if m.any()
        else math.nan,
        "voltage_sign_flip_fraction": sign_flip_fraction(voltage[m], null_v)
        if m.any()
        else math.nan,
        "peak_pressure_error_pa": float(np.max(np.abs(p_err[m]))) if m.any() else math.nan,
        "rms_pressure_error_pa": float(np.sqrt(np.mean(p_err[m] ** 2))) if m.any() else math.nan,
    }


#: A controller/state gap longer than this [ns] means the law did not run there (safe voltage).
STATE_GAP_NS = 100_000_000


def state_covers(
    state_stamps, sample_stamps, lo_ns: int, hi_ns: int, max_gap_ns: int = STATE_GAP_NS
) -> bool:
    """Whether the controller's ``controller/state`` stamps cover the sensor samples in
    ``[lo_ns, hi_ns]``: no stretch longer than ``max_gap_ns`` with samples but no state, counting
    the stretches before the first and after the last state. A controller at the safe voltage (a
    fault, a following-error trip) or a dead one publishes no state, so there the axis' error must
    come from ``joint_states`` and the reference instead."""
    js = np.asarray(sample_stamps, dtype=np.int64)
    js = js[(js >= lo_ns) & (js <= hi_ns)]
    if js.size == 0:
        return True
    st = np.asarray(state_stamps, dtype=np.int64)
    st = np.sort(st[(st >= lo_ns) & (st <= hi_ns)])
    if st.size == 0:
        return False
    edges = np.concatenate(([js.min()], st, [js.max()]))
    return bool(np.diff(edges).max() <= max_gap_ns)
