#!/usr/bin/env python3
"""How far does a stalled I/O cycle throw the axis? Offline, ROS-free, deterministic.

The ROS default files with realistic sensors (``config/sensors_realistic.yaml``, the Kalman
velocity), the valve acting one period after its sample (``full_state`` prediction over one
period), the paper trajectory. At a phase t0 the I/O cycle stops for S ms: the valve holds its
last command and no sample reaches the controller or the estimator. After it, a stall longer
than ``controller.sensor_timeout_s`` puts the safe voltage out for one period and the law
restarts from its reset state (as ``ControlLoop`` does on a stale sample); a shorter one goes on.
Reported per stall length and variant: the peak |y - y_d| from t0 to t0 + 0.6 s over the phases
(p50, p90, max, phases over 5 mm), and the peak without a stall.

    .venv/bin/python scripts/bench_stall_tolerance.py [--stalls-ms 5,10,12,15,20]
        [--phases 40] [--set KEY=VALUE ...] [--variant LABEL:KEY=VALUE[,KEY=VALUE] ...]
"""

from __future__ import annotations

import argparse
import sys
from collections import deque
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pneumatic_cascade.core.config import config_dir, load_config, ros_default_paths  # noqa: E402
from pneumatic_cascade.core.control_loop import ControlLoop  # noqa: E402
from pneumatic_cascade.core.estimator import VelocityEstimator  # noqa: E402
from pneumatic_cascade.core.plant import PneumaticAxis  # noqa: E402
from pneumatic_cascade.core.sensors import SensorModel  # noqa: E402
from pneumatic_cascade.core.simulation import build_trajectory  # noqa: E402
from pneumatic_cascade.core.trajectory import extrapolate  # noqa: E402

#: Seconds after the stall's start over which its peak error is taken.
AFTER_S = 0.6
#: Phases of the stall's start [s]: after the soft start, over one and a half sine periods.
PHASE_SPAN_S = (1.0, 4.0)


def peak_after_stall(cfg, stall_s: float, t0_s: float) -> float:
    """Peak |y - y_d| [m] over [t0_s, t0_s + AFTER_S] with the cycle stalled ``stall_s`` at t0."""
    plant = PneumaticAxis(cfg)
    traj = build_trajectory(cfg, start_position_m=plant.y)
    loop = ControlLoop(cfg, topic_contract=False)
    dt = 1.0 / cfg.controller.control_rate_hz
    sens = SensorModel(cfg.simulator, 1.0 / dt, plant.y, plant.v, plant.p1, plant.p2)
    est = VelocityEstimator(cfg)
    held = deque([cfg.valve.null_voltage_v])  # the command acts one period after its sample
    k0, n_stall = int(round(t0_s / dt)), int(round(stall_s / dt))
    restart = stall_s > cfg.controller.sensor_timeout_s
    u_valve, est_dt, peak = cfg.valve.null_voltage_v, dt, 0.0
    for k in range(int(round((t0_s + AFTER_S) / dt))):
        t = k * dt
        yd, vd, ad, jd = traj.sample(t)
        sens.push(plant.y, plant.v, plant.p1, plant.p2)
        if k >= k0:
            peak = max(peak, abs(plant.y - yd))
        if k0 <= k < k0 + n_stall:  # no sample, the valve holds
            plant.step(u_valve, dt)
            est_dt += dt
            continue
        ym, _, p1m, p2m = sens.read()
        if k == 0:
            est.reset(ym)
        vm = est.update(ym, p1m, p2m, est_dt)
        est_dt = dt
        if restart and k == k0 + n_stall:
            u = cfg.controller.safe_voltage_v
            loop.faulted = True  # the next sample restarts the law (ControlLoop.recover)
        else:
            ahead = extrapolate(yd, vd, ad, jd, dt)
            u = loop.law(k, ym, vm, p1m, p2m, 0.0, (yd, vd, ad, jd), ahead, dt, dt)
        held.append(u)
        u_valve = held.popleft()
        plant.step(u_valve, dt)
    return peak


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stalls-ms", default="5,10,12,15,20")
    ap.add_argument("--phases", type=int, default=40)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="LABEL:KEY=VALUE[,KEY=VALUE]",
        help="compared with the default files (default: none)",
    )
    a = ap.parse_args(argv)
    files = [*ros_default_paths(), config_dir() / "sensors_realistic.yaml"]
    base = ["controller.max_following_error_m=0", *a.set]  # the trip off: the whole excursion
    variants = [("default", base)]
    for v in a.variant:
        label, _, sets = v.partition(":")
        variants.append((label, base + [s for s in sets.split(",") if s]))
    phases = np.linspace(*PHASE_SPAN_S, a.phases)
    for label, sets in variants:
        cfg = load_config(files, sets)
        calm = peak_after_stall(cfg, 0.0, PHASE_SPAN_S[0]) * 1e3
        print(f"{label}: no stall, peak after t = {PHASE_SPAN_S[0]:g} s: {calm:.2f} mm", flush=True)
        for s_ms in (float(x) for x in a.stalls_ms.split(",")):
            p = np.array([peak_after_stall(cfg, s_ms * 1e-3, t0) for t0 in phases]) * 1e3
            print(
                f"{label}: stall {s_ms:g} ms over {len(phases)} phases: peak p50 "
                f"{np.median(p):.2f}, p90 {np.percentile(p, 90):.2f}, max {p.max():.2f} mm; "
                f"over 5 mm in {int((p > 5.0).sum())}",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
