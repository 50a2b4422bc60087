"""Identification experiments: safe, stroke- and pressure-limited excitations of the axis, each
run through the topic contract only (the plant simulator now, the valve driver on a rig) and
recorded as an MCAP bag for the fits (``pneumatic-cascade identify``).

An :class:`Experiment` is a set of config overrides computed from the axis' configuration
(stroke, supply), its needs (free stroke, supply pressure, moving mass) and its duration:

* ``stribeck``: closed-loop constant-velocity passes in both directions at log-spaced speeds
  (trajectory ``velocity_passes``): friction against velocity;
* ``presliding``: closed-loop slow reversals of 20 µm to 2 mm: the presliding stiffness;
* ``valve``: open-loop valve steps (controller ``excitation``): small ones around the null with
  the piston held, for the dead zone and the null offset; larger ones that move it inside a band.

The configuration is the ROS system's (:func:`~pneumatic_cascade.core.config.ros_default_paths`,
the robust preset), then the caller's files, the experiment's overrides, the caller's overrides.
:func:`offline_bag` runs one offline (``simulate`` + ``OfflineBagWriter``, as ``simulate --bag``);
:func:`ros_up_argv` gives the ``pneumatic-cascade up`` command line of a run on the ROS system.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple, Union

from ..core.config import AxisConfig, ConfigError, load_config, parse_override, ros_default_paths
from ..core.simulation import build_trajectory
from . import excitation

__all__ = [
    "ExperimentError",
    "Experiment",
    "EXPERIMENTS",
    "get_experiment",
    "experiment_config",
    "duration_s",
    "offline_bag",
    "run_offline",
    "ros_up_argv",
]

#: Seconds recorded after the experiment's reference (or programme) ends.
TAIL_S = 1.0
#: Every stribeck pass holds its speed at least this long [s] (else the stroke is too short).
MIN_CRUISE_S = 0.5
#: Lowest supply pressure the experiments are set up for [Pa abs].
MIN_SUPPLY_PA = 4.0e5
#: Gains of ``stribeck`` on top of the robust preset: K_D = 300 N s/m and k/Φ = 500 1/s. Offline
#: they hold every pass speed at 1-10 kg (also 0.01-0.04 m/s, the falling part of the Stribeck
#: curve, where the robust preset's K_D = 200 N s/m and k/Φ = 200 1/s stick-slip), at 3-10 kg
#: also with one sample of loop delay; at 1 kg with one sample of delay the 3 mm/s passes
#: limit-cycle (the bristle mode while stuck).
STRIBECK_GAINS = {"controller.kd_n_s_per_m": 300.0, "controller.boundary_layer_pa": 1.0e4}


class ExperimentError(ConfigError):
    """An experiment that cannot run as asked (name, stroke, mass, supply); names the value."""


Overrides = Union[Mapping[str, Any], Iterable[str]]


@dataclass(frozen=True)
class Experiment:
    """One identification experiment.

    ``overrides(cfg)`` are its config keys for the axis ``cfg`` (the configuration before them);
    ``needs`` says in words what the axis must offer; ``min_stroke_m``, ``mass_range_kg``
    (``plant.mass_kg``, the moving mass) and ``min_supply_pa`` are checked before a run."""

    name: str
    purpose: str
    needs: str
    min_stroke_m: float
    mass_range_kg: Tuple[float, float]
    overrides: Callable[[AxisConfig], Dict[str, Any]]
    min_supply_pa: float = MIN_SUPPLY_PA


def _stribeck_length_m(cfg: AxisConfig) -> float:
    """Pass length: 0.6 m, at most 60 % of the stroke (the passes run about mid-stroke)."""
    return min(0.6, 0.6 * cfg.cylinder.stroke_m)


def _stribeck(cfg: AxisConfig) -> Dict[str, Any]:
    length = _stribeck_length_m(cfg)
    return {
        "simulation.controller": "cascade",
        "trajectory.type": "velocity_passes",
        "trajectory.start_m": 0.5 * cfg.cylinder.stroke_m,  # the configured (not measured) start
        "trajectory.pass_center_m": 0.5 * cfg.cylinder.stroke_m,
        "trajectory.pass_length_min_m": length,
        "trajectory.pass_length_max_m": length,
        "trajectory.pass_speed_min_m_s": 0.003,
        "trajectory.pass_speed_max_m_s": 0.3,
        "trajectory.pass_count": 8,
        "trajectory.pass_cruise_max_s": 3.0,
        "trajectory.pass_acceleration_m_s2": 2.0,
        "trajectory.pass_dwell_s": 0.5,
        **STRIBECK_GAINS,
    }


def _presliding(cfg: AxisConfig) -> Dict[str, Any]:
    """The robust preset's gains (stable at rest with one sample of loop delay, unlike
    :data:`STRIBECK_GAINS`); its following error at the break-away force is about 0.8 mm, so the
    2 mm reversals swing the force between the two break-away forces."""
    return {
        "simulation.controller": "cascade",
        "trajectory.type": "velocity_passes",
        "trajectory.start_m": 0.5 * cfg.cylinder.stroke_m,  # the configured (not measured) start
        "trajectory.pass_center_m": 0.5 * cfg.cylinder.stroke_m,
        "trajectory.pass_length_min_m": 2.0e-5,
        "trajectory.pass_length_max_m": 2.0e-3,
        "trajectory.pass_speed_min_m_s": 5.0e-4,
        "trajectory.pass_speed_max_m_s": 5.0e-4,
        "trajectory.pass_count": 6,
        "trajectory.pass_cruise_max_s": 4.0,
        "trajectory.pass_acceleration_m_s2": 0.05,
        "trajectory.pass_dwell_s": 0.5,
    }


def _valve(cfg: AxisConfig) -> Dict[str, Any]:
    L = cfg.cylinder.stroke_m
    return {
        "simulation.controller": "excitation",
        "trajectory.type": "point_to_point",
        "trajectory.start_m": 0.5 * L,
        "trajectory.goal_m": 0.5 * L,
        "trajectory.move_time_s": 1.0,
        # the backstop of the excitation's stroke guard: twice its band
        "controller.max_following_error_m": 2.0 * excitation.BAND_FRACTION * L,
    }


EXPERIMENTS: Dict[str, Experiment] = {
    e.name: e
    for e in (
        Experiment(
            "stribeck",
            "friction against velocity: closed-loop constant-velocity passes both ways at 8 "
            "log-spaced speeds 0.003-0.3 m/s",
            "free stroke min(0.6 m, 0.6 L) about mid-stroke; the 0.3 m/s pass holds its speed "
            f">= {MIN_CRUISE_S:g} s",
            0.42,
            (1.0, 10.0),
            _stribeck,
        ),
        Experiment(
            "presliding",
            "presliding stiffness: closed-loop reversals of 20 um to 2 mm at 0.5 mm/s",
            "free stroke 2 mm about mid-stroke",
            0.05,
            (0.3, 10.0),
            _presliding,
        ),
        Experiment(
            "valve",
            "valve map: open-loop steps, small ones about the null with the piston held (dead "
            "zone, null offset), larger ones moving it",
            f"free stroke +-{excitation.BAND_FRACTION:g} L about mid-stroke (start the piston "
            f"within +-{2 * excitation.BAND_FRACTION:g} L of it)",
            0.2,
            (0.3, 10.0),
            _valve,
        ),
    )
}


def get_experiment(name: str) -> Experiment:
    """The experiment ``name``; ExperimentError naming it and the known ones otherwise."""
    try:
        return EXPERIMENTS[name]
    except KeyError:
        raise ExperimentError(
            f"unknown experiment {name!r}; known: {', '.join(EXPERIMENTS)}"
        ) from None


def _override_items(overrides: Overrides) -> List[Tuple[str, Any]]:
    if isinstance(overrides, Mapping):
        return list(overrides.items())
    return [parse_override(o) for o in overrides]


def experiment_config(
    name: str, cfg_paths: Sequence[Union[str, Path]] = (), overrides: Overrides = ()
) -> Tuple[AxisConfig, Dict[str, Any]]:
    """(configuration, the experiment's own overrides) of experiment ``name``: the ROS default
    files, ``cfg_paths``, the experiment's keys, ``overrides`` (strings ``"k=v"`` or a mapping;
    they win). Checks the needs and the trajectory (ExperimentError / TrajectoryError)."""
    exp = get_experiment(name)
    paths = [*ros_default_paths(), *map(Path, cfg_paths)]
    user = dict(_override_items(overrides))
    base = load_config(paths, user)
    own = exp.overrides(base)
    cfg = load_config(paths, {**own, **user})
    check_needs(exp, cfg)
    return cfg, own


def check_needs(exp: Experiment, cfg: AxisConfig) -> None:
    """Stroke, supply and mass against the experiment's needs, and its trajectory feasible."""
    L, ps, m = cfg.cylinder.stroke_m, cfg.gas.supply_pressure_pa, cfg.plant.mass_kg
    if L < exp.min_stroke_m:
        raise ExperimentError(
            f"experiment {exp.name}: cylinder.stroke_m = {L:g} m is too short (needs >= "
            f"{exp.min_stroke_m:g} m: {exp.needs})"
        )
    if ps < exp.min_supply_pa:
        raise ExperimentError(
            f"experiment {exp.name}: gas.supply_pressure_pa = {ps:g} Pa is below "
            f"{exp.min_supply_pa:g} Pa abs"
        )
    lo, hi = exp.mass_range_kg
    if not lo <= m <= hi:
        raise ExperimentError(
            f"experiment {exp.name}: plant.mass_kg = {m:g} kg outside the tested moving mass "
            f"range [{lo:g}, {hi:g}] kg"
        )
    traj = build_trajectory(cfg)  # TrajectoryError: leaves the stroke / exceeds the limits
    if exp.name == "stribeck":
        n = 2 * len(traj.speeds_m_s)
        if len(traj.cruise_windows) < n:
            v = traj.speeds_m_s[len(traj.cruise_windows) // 2]
            raise ExperimentError(
                f"experiment stribeck: the {v:.3g} m/s pass never reaches its speed over "
                f"trajectory.pass_length_max_m = {cfg.trajectory.pass_length_max_m:g} m with "
                f"trajectory.pass_acceleration_m_s2 = {cfg.trajectory.pass_acceleration_m_s2:g} "
                "m/s^2"
            )
        for t0, t1, v in traj.cruise_windows:
            if t1 - t0 < MIN_CRUISE_S:
                raise ExperimentError(
                    f"experiment stribeck: the {abs(v):.3g} m/s pass holds its speed only "
                    f"{t1 - t0:.2f} s (< {MIN_CRUISE_S:g} s) over trajectory.pass_length_max_m "
                    f"= {cfg.trajectory.pass_length_max_m:g} m (cylinder.stroke_m = {L:g} m)"
                )


def duration_s(cfg: AxisConfig, start_m: Optional[float] = None) -> float:
    """Seconds to record: the reference from ``start_m`` (None: the longer of the two starts at
    the stroke margins, as on a rig the start is not known beforehand), the excitation
    programme with ``simulation.controller = excitation``, plus :data:`TAIL_S`."""
    if start_m is None:
        m = cfg.trajectory.margin_m
        starts: Sequence[float] = (m, cfg.cylinder.stroke_m - m)
    else:
        starts = (start_m,)
    t = max(build_trajectory(cfg, start_position_m=s).duration_s for s in starts)
    if math.isinf(t):
        raise ExperimentError(f"trajectory.type = {cfg.trajectory.type!r} never ends")
    if cfg.simulation.controller == "excitation":
        t = max(t, excitation.program_duration_s(cfg))
    return t + TAIL_S


def run_offline(
    name: str,
    path: Union[str, Path],
    cfg_paths: Sequence[Union[str, Path]] = (),
    overrides: Overrides = (),
):
    """Run experiment ``name`` offline into the bag ``path``; returns the SimResult. The bag
    holds what the controller saw (the sensor model's values with ``simulation.sensor_model``),
    and an MCAP metadata record ``pneumatic_cascade.experiment`` (name, duration)."""
    from ..bag.offline import OfflineBagWriter
    from ..core.simulation import simulate

    exp = get_experiment(name)
    cfg, _own = experiment_config(name, cfg_paths, overrides)
    t_end = duration_s(cfg, start_m=cfg.plant.initial_position_m)
    writer = OfflineBagWriter(path, cfg)
    writer.writer.write_metadata(
        {"name": exp.name, "purpose": exp.purpose, "duration_s": t_end},
        name="pneumatic_cascade.experiment",
    )
    try:
        return simulate(cfg, duration_s=t_end, on_tick=writer.on_tick)
    finally:
        writer.close()


def offline_bag(
    name: str,
    path: Union[str, Path],
    cfg_paths: Sequence[Union[str, Path]] = (),
    overrides: Overrides = (),
) -> Path:
    """Write experiment ``name``'s offline bag to ``path`` (directory, or a ``.mcap`` file) and
    return it. ``cfg_paths`` are loaded after the ROS defaults (e.g.
    ``config/sensors_realistic.yaml``), ``overrides`` (``"k=v"`` strings or a mapping) last."""
    run_offline(name, path, cfg_paths, overrides)
    return Path(path)


def ros_up_argv(
    name: str,
    cfg_paths: Sequence[Union[str, Path]] = (),
    overrides: Overrides = (),
    up_options: Sequence[str] = (),
) -> List[str]:
    """The ``pneumatic-cascade up`` arguments (after ``up``) that run experiment ``name`` on the
    ROS system: the ROS default files and ``cfg_paths`` as ``--config``, the experiment's and the
    caller's overrides as ``--set``, ``--duration`` (:func:`duration_s` for an unknown start),
    then ``up_options`` (``--bag``, ``--hardware`` ...)."""
    from ..cli.up import ros_param_value

    cfg, own = experiment_config(name, cfg_paths, overrides)
    argv = []
    for f in (*ros_default_paths(), *map(Path, cfg_paths)):
        argv += ["--config", str(f)]
    for key, value in {**own, **dict(_override_items(overrides))}.items():
        argv += ["--set", f"{key}={ros_param_value(value)}"]
    argv += ["--duration", f"{duration_s(cfg):.3f}"]
    return argv + list(up_options)
