"""Offline closed loop: plant + controller at a fixed control rate with zero-order hold, and its
metrics.

>>> from pneumatic_cascade.core.config import load_config, default_paths
>>> cfg = load_config(default_paths(), {"plant.mass_kg": 3.0, "simulation.duration_s": 4.0})
>>> res = simulate(cfg)                       # doctest: +SKIP
>>> res.metrics()["peak_error_m"]             # doctest: +SKIP

The loop per control tick k (t = k·T): sample the plant (y, ẏ, p1, p2 and its true ÿ), evaluate the
reference, run the controller, hold its voltage over [t, t + T] while the plant integrates. With
``simulation.sensor_model`` the controller sees y, p1, p2 through the sensor model
(:class:`~pneumatic_cascade.core.sensors.SensorModel`, section ``simulator``, sampled at the
control rate) and ẏ from ``estimator.velocity_source`` (``sensor``: the true ẏ with the velocity
noise; else :class:`~pneumatic_cascade.core.estimator.VelocityEstimator` on the sensed y, p1, p2);
the time series keep the true state, plus the columns ``y_meas_m`` and ``v_meas_m_s``.
Time series are kept in ``array('d')`` columns (no per-tick list/dict allocation) and exposed as
numpy arrays afterwards.
"""

from __future__ import annotations

import math
import time
from array import array
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Dict, NamedTuple, Optional

from .config import AxisConfig
from .control_loop import ControlLoop
from .controller import SIGNAL_NAMES
from .estimator import VelocityEstimator
from .plant import PneumaticAxis
from .sensors import SensorModel
from .trajectory import Trajectory, check_feasible, extrapolate, make_trajectory

#: Columns of a simulation time series, besides the controller signals.
BASE_COLUMNS = (
    "t_s",
    "y_m",
    "v_m_s",
    "a_m_s2",
    "p1_pa",
    "p2_pa",
    "yd_m",
    "vd_m_s",
    "ad_m_s2",
    "jd_m_s3",
    "z_m",
)


def trajectory_params(cfg: AxisConfig, start_position_m: Optional[float] = None) -> dict:
    """The :func:`make_trajectory` parameters of ``cfg.trajectory`` (optionally blending from
    a start position)."""
    tr = cfg.trajectory
    params = {"type": tr.type}
    if tr.type == "sinusoid":
        params.update(
            center_m=tr.center_m,
            amplitude_m=tr.amplitude_m,
            omega_rad_s=tr.omega_rad_s,
            phase_rad=tr.phase_rad,
            soft_start_s=tr.soft_start_s,
        )
        if start_position_m is not None and tr.soft_start_s > 0.0:
            params["start_m"] = start_position_m
    elif tr.type == "point_to_point":
        params.update(
            start_m=tr.start_m if start_position_m is None else start_position_m,
            goal_m=tr.goal_m,
            move_time_s=tr.move_time_s,
        )
    elif tr.type == "velocity_passes":
        params.update(
            start_m=tr.start_m if start_position_m is None else start_position_m,
            pass_center_m=tr.pass_center_m,
            pass_length_min_m=tr.pass_length_min_m,
            pass_length_max_m=tr.pass_length_max_m,
            pass_speed_min_m_s=tr.pass_speed_min_m_s,
            pass_speed_max_m_s=tr.pass_speed_max_m_s,
            pass_count=tr.pass_count,
            pass_cruise_max_s=tr.pass_cruise_max_s,
            pass_acceleration_m_s2=tr.pass_acceleration_m_s2,
            pass_dwell_s=tr.pass_dwell_s,
        )
    else:
        params.update(
            start_m=tr.start_m if start_position_m is None else start_position_m,
            goal_m=tr.goal_m,
            t_step_s=tr.t_step_s,
            time_constant_s=tr.time_constant_s,
        )
    return params


def build_trajectory(cfg: AxisConfig, start_position_m: Optional[float] = None) -> Trajectory:
    """The configured trajectory, checked against the stroke and the axis limits."""
    traj = make_trajectory(trajectory_params(cfg, start_position_m))
    tr = cfg.trajectory
    check_feasible(traj, cfg.cylinder.stroke_m, tr.v_max_m_s, tr.a_max_m_s2, tr.margin_m)
    return traj


def steady_window(cfg: AxisConfig) -> tuple:
    """(t0, t1) [s] of the steady-state statistics window: from ``simulation.window_start_s`` over
    ``simulation.window_periods`` periods of the sinusoid (or 2 s for other trajectories)."""
    sim, tr = cfg.simulation, cfg.trajectory
    period = 2.0 * math.pi / tr.omega_rad_s if tr.type == "sinusoid" else 1.0
    return sim.window_start_s, sim.window_start_s + sim.window_periods * period


class Sample(NamedTuple):
    """One tick's sample as the controller saw it, what the ROS simulator publishes: the sensor
    model's y, p1, p2 and the velocity of ``estimator.velocity_source`` with
    ``simulation.sensor_model``, the true state without."""

    y: float
    v: float
    p1: float
    p2: float


@dataclass
class SimResult:
    """Time series of one closed-loop run (columns ``BASE_COLUMNS + SIGNAL_NAMES``), its config."""

    cfg: AxisConfig
    columns: Dict[str, array]
    wall_time_s: float = 0.0
    ticks: int = 0
    extra: dict = field(default_factory=dict)

    def array(self, name: str):
        import numpy as np

        return np.frombuffer(self.columns[name], dtype=float)

    def metrics(self, window: Optional[tuple] = None) -> dict:
        """Tracking and valve figures; see :func:`pneumatic_cascade.core.metrics.run_metrics`."""
        from .metrics import run_metrics

        w = window or steady_window(self.cfg)
        m = run_metrics(
            self.array("t_s"),
            self.array("y_m"),
            self.array("yd_m"),
            self.array("voltage_v"),
            self.array("saturated"),
            self.array("p_delta_err_pa"),
            w,
            self.cfg.valve.null_voltage_v,
        )
        m.update(
            mass_kg=self.cfg.plant.mass_kg,
            control_rate_hz=self.cfg.controller.control_rate_hz,
            controller=self.cfg.simulation.controller,
            real_time_factor=(self.array("t_s")[-1] + 1.0 / self.cfg.controller.control_rate_hz)
            / self.wall_time_s
            if self.wall_time_s > 0
            else float("nan"),
        )
        return m

    def to_csv(self, path) -> None:
        import numpy as np

        names = list(self.columns)
        data = np.column_stack([self.array(n) for n in names])
        np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.9g")


def simulate(
    cfg: AxisConfig,
    duration_s: Optional[float] = None,
    progress: Optional[Callable[[float], None]] = None,
    on_tick: Optional[Callable] = None,
) -> SimResult:
    """Run one closed-loop simulation of ``cfg`` for ``duration_s`` (default
    ``simulation.duration_s``).

    ``progress(fraction)`` is called about every 0.5 simulated seconds; ``on_tick(t, sample, ctrl,
    ref)`` (if given) after every controller update with the :class:`Sample` the controller saw,
    e.g. to write a bag.
    """
    duration = cfg.simulation.duration_s if duration_s is None else duration_s
    plant = PneumaticAxis(cfg)
    if cfg.simulation.start_on_reference:
        traj = build_trajectory(cfg)
        yd, vd, _, _ = traj.sample(0.0)
        plant.reset(y=yd, v=vd)
    else:
        traj = build_trajectory(cfg, start_position_m=plant.y)
    loop = ControlLoop(cfg, topic_contract=False)
    ctrl = loop.ctrl
    dt = 1.0 / cfg.controller.control_rate_hz
    n = int(round(duration / dt))
    dec = cfg.simulation.log_decimation
    # command delay: whole ticks through a queue, the fraction by splitting the hold interval
    delay = cfg.simulation.command_delay_s
    whole = int(math.floor(delay / dt + 1e-9))
    delay_frac = delay - whole * dt
    if delay_frac < 1e-12:
        delay_frac = 0.0
    null = cfg.valve.null_voltage_v
    queue = deque([null] * (whole + 1)) if (whole or delay_frac) else deque()
    base_rows, sig_rows = array("d"), array("d")  # row-major, split into columns at the end
    base, sig = base_rows.extend, sig_rows.extend
    step, law, sample, signals = plant.step, loop.law, traj.sample, ctrl.signals
    every = max(1, int(round(0.5 / dt)))
    t0 = time.perf_counter()
    # loop-delay compensation (controller.delay_compensation): the delay is known offline
    comp = cfg.controller.delay_compensation
    tau = min(delay, cfg.controller.delay_compensation_max_s)
    sensed = cfg.simulation.sensor_model
    if sensed:
        sens = SensorModel(cfg.simulator, 1.0 / dt, plant.y, plant.v, plant.p1, plant.p2)
        push, read = sens.push, sens.read
        est = (
            None if cfg.estimator.velocity_source in ("sensor", "auto") else VelocityEstimator(cfg)
        )
        meas_rows = array("d")
        meas = meas_rows.extend
    for k in range(n):
        t = k * dt
        ref = yd, vd, ad, jd = sample(t)
        y, v, p1, p2, a = plant.y, plant.v, plant.p1, plant.p2, plant.a
        if not sensed:
            ym, vm, p1m, p2m = y, v, p1, p2
        else:
            push(y, v, p1, p2)
            ym, vm, p1m, p2m = read()
            if est is not None:
                if k == 0:
                    est.reset(ym)
                vm = est.update(ym, p1m, p2m, dt)
            if k % dec == 0:
                meas((ym, vm))
        if not comp:
            u = law(k, ym, vm, p1m, p2m, a, ref, ref, 0.0, dt)
        else:
            u = law(k, ym, vm, p1m, p2m, a, ref, extrapolate(yd, vd, ad, jd, tau), tau, dt)
        if k % dec == 0:
            base((t, y, v, a, p1, p2, yd, vd, ad, jd, plant.z))
            sig(signals())
        if on_tick is not None:
            on_tick(t, Sample(ym, vm, p1m, p2m), ctrl, (yd, vd, ad, jd))
        if delay_frac == 0.0 and not queue:
            step(u, dt)
        else:
            # transport + computation delay: the valve keeps the previous command for `delay` s
            queue.append(u)
            u_old, u_new = queue[0], queue[1]
            if delay_frac > 0.0:
                step(u_old, delay_frac)
                step(u_new, dt - delay_frac)
            else:
                step(u_new, dt)
            queue.popleft()
        if progress is not None and k % every == 0:
            progress(k / n)
    wall = time.perf_counter() - t0
    if progress is not None:
        progress(1.0)
    cols = {}
    for rows, names in ((base_rows, BASE_COLUMNS), (sig_rows, SIGNAL_NAMES)):
        w = len(names)
        for i, name in enumerate(names):
            cols[name] = rows[i::w]
    if sensed:
        cols["y_meas_m"], cols["v_meas_m_s"] = meas_rows[0::2], meas_rows[1::2]
    return SimResult(cfg=cfg, columns=cols, wall_time_s=wall, ticks=n)
