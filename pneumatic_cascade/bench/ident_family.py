"""Identification on a seeded family of random plants (ROS-free, offline with the sensor model).

Each plant differs from the controller's model as a user's axis does: mass, friction, the valve
(C, b, null offset, dead zone, a second-order spool) and the sensors (position resolution over
the stroke, pressure noise). Per plant: the three experiments (``ident.experiments``) offline,
``identify`` on their bags, then the paper trajectory without the model (the controller knows
only the data sheet: ``model.valve_map = identified`` at its default values, the configured
mass), with the identified keys, and with the plant's true values (:func:`true_model`).
:func:`summarise` gives, per parameter, how often the truth lies inside the 95 % interval and
the median relative error; :func:`structure_needed` what the fits' own intervals lacked, and
:func:`held_out_coverage` the coverage of each seed left out.

>>> plants = random_plants(2, seed=7)
>>> plants[0].index, plants[1].index
(0, 1)
>>> random_plants(2, seed=7)[1] == plants[1]      # plant i depends on (seed, i) only
True
>>> random_plants(1, seed=7, first=1)[0] == plants[1]
True
"""

from __future__ import annotations

import math
import shutil
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

#: The experiments every plant runs (all three accept 1-10 kg moving mass).
EXPERIMENT_NAMES = ("valve", "stribeck", "presliding")
#: Files loaded after the ROS defaults: the realistic sensors and velocity estimator.
SENSOR_FILES = ("config/sensors_realistic.yaml",)
#: Estimate name -> the plant's config key holding the truth.
TRUTH_KEYS = {
    "C": "valve.sonic_conductance_m3_per_s_pa",
    "b": "valve.critical_ratio",
    "U0": "valve.null_voltage_v",
    "u_dz": "valve.dead_zone_v",
    "M": "plant.mass_kg",
    "F_C": "friction.coulomb_n",
    "F_S": "friction.static_n",
    "v_s": "friction.stribeck_velocity_m_s",
    "sigma2": "friction.sigma2_n_s_per_m",
    "sigma0": "friction.sigma0_n_per_m",
    "sigma1": "friction.sigma1_n_s_per_m",
}
#: What the controller believes without a model: the data sheet valve (the model section's
#: defaults), the configured mass; no friction compensation (the ROS default).
WITHOUT_MODEL = {"model.valve_map": "identified"}


def true_model(cfg, kind: str = "stribeck") -> List[str]:
    """Overrides giving the controller the plant's own friction, valve and mass (the reference
    case the identified model is compared with), compensating as ``kind`` with the K_D that
    ``identify`` writes with a compensation."""
    from ..ident.fit import COMPENSATED_KD_N_S_PER_M

    f, p, v = cfg.friction, cfg.plant, cfg.valve
    return [
        f"model.friction_compensation={kind}",
        f"model.coulomb_n={f.coulomb_n}",
        f"model.static_n={f.static_n}",
        f"model.stribeck_velocity_m_s={f.stribeck_velocity_m_s}",
        f"model.viscous_n_s_per_m={f.sigma2_n_s_per_m}",
        f"model.sigma0_n_per_m={f.sigma0_n_per_m}",
        f"model.sigma1_n_s_per_m={f.sigma1_n_s_per_m}",
        "model.valve_map=identified",
        f"model.valve_sonic_conductance_m3_per_s_pa={v.sonic_conductance_m3_per_s_pa}",
        f"model.valve_critical_ratio={v.critical_ratio}",
        f"model.valve_null_voltage_v={v.null_voltage_v}",
        f"model.valve_dead_zone_v={v.dead_zone_v}",
        f"model.mass_kg={p.mass_kg}",
        "model.mass_feedforward=true",
        f"estimator.mass_kg={p.mass_kg}",
        f"controller.kd_n_s_per_m={COMPENSATED_KD_N_S_PER_M}",
    ]


@dataclass(frozen=True)
class Plant:
    """One random plant: its index in the family and the config overrides that make it."""

    index: int
    seed: int
    overrides: Tuple[Tuple[str, Any], ...]

    def get(self, key: str) -> Any:
        return dict(self.overrides)[key]

    def label(self) -> str:
        o = dict(self.overrides)
        return "M %.2f kg, %d bit, spool %.0f Hz, U0 %+.2f V, dz %.3f V, p noise %.0f Pa" % (
            o["plant.mass_kg"],
            o["_position_bits"],
            o["valve.spool_bandwidth_hz"],
            o["valve.null_voltage_v"] - 5.0,
            o["valve.dead_zone_v"],
            o["simulator.pressure_noise_pa"],
        )

    def config_overrides(self) -> Dict[str, Any]:
        """The overrides without the bookkeeping keys (those starting with ``_``)."""
        return {k: v for k, v in self.overrides if not k.startswith("_")}


@dataclass(frozen=True)
class Ranges:
    """Sampling ranges of the family (uniform unless said)."""

    mass_kg: Tuple[float, float] = (1.0, 10.0)  # log-uniform
    friction_scale: Tuple[float, float] = (0.5, 1.5)  # each friction parameter
    conductance_scale: Tuple[float, float] = (0.7, 1.3)
    critical_ratio: Tuple[float, float] = (0.2, 0.5)
    null_offset_v: Tuple[float, float] = (-0.3, 0.3)
    dead_zone_v: Tuple[float, float] = (0.0, 0.15)
    spool_bandwidth_hz: Tuple[float, float] = (60.0, 300.0)  # log-uniform
    position_bits: Tuple[int, int] = (12, 16)  # inclusive
    pressure_noise_pa: Tuple[float, float] = (500.0, 2000.0)
    #: position noise RMS as a share of one count (wiring and ADC noise)
    position_noise_counts: float = 0.5


def random_plants(
    n: int, seed: int = 1, first: int = 0, ranges: Ranges = Ranges(), stroke_m: float = 1.0
) -> List[Plant]:
    """Plants ``first`` .. ``first + n - 1`` of the family ``seed``."""
    from ..core.config import load_config, ros_default_paths

    base = load_config(list(ros_default_paths()))
    f, v = base.friction, base.valve
    out = []
    for i in range(first, first + n):
        rng = np.random.default_rng([seed, i])
        r = ranges

        def u(lo_hi):
            return float(rng.uniform(*lo_hi))

        def logu(lo_hi):
            return float(math.exp(rng.uniform(math.log(lo_hi[0]), math.log(lo_hi[1]))))

        bits = int(rng.integers(r.position_bits[0], r.position_bits[1] + 1))
        quantum = stroke_m / (2**bits - 1)
        noise = r.position_noise_counts * quantum
        fc = f.coulomb_n * u(r.friction_scale)
        o = {
            "_position_bits": bits,
            "plant.mass_kg": logu(r.mass_kg),
            "friction.coulomb_n": fc,
            "friction.static_n": fc + (f.static_n - f.coulomb_n) * u(r.friction_scale),
            "friction.stribeck_velocity_m_s": f.stribeck_velocity_m_s * u(r.friction_scale),
            "friction.sigma2_n_s_per_m": f.sigma2_n_s_per_m * u(r.friction_scale),
            "friction.sigma0_n_per_m": f.sigma0_n_per_m * u(r.friction_scale),
            "friction.sigma1_n_s_per_m": f.sigma1_n_s_per_m * u(r.friction_scale),
            "valve.sonic_conductance_m3_per_s_pa": v.sonic_conductance_m3_per_s_pa
            * u(r.conductance_scale),
            "valve.critical_ratio": u(r.critical_ratio),
            "valve.null_voltage_v": v.null_voltage_v + u(r.null_offset_v),
            "valve.dead_zone_v": u(r.dead_zone_v),
            "valve.spool_dynamics": True,
            "valve.spool_bandwidth_hz": logu(r.spool_bandwidth_hz),
            "simulator.position_quantum_m": quantum,
            "simulator.position_noise_m": noise,
            "simulator.pressure_noise_pa": u(r.pressure_noise_pa),
            # the user sets the estimator's sensor noise from the data sheet
            "estimator.position_noise_m": math.sqrt(noise**2 + quantum**2 / 12.0),
        }
        out.append(Plant(i, seed, tuple(o.items())))
    return out


@dataclass
class PlantResult:
    """Identification and tracking of one plant."""

    plant: Plant
    #: estimate name -> (value, ci95, truth, the fit's own ci95: NaN if ci95 is the fit's own)
    estimates: Dict[str, Tuple[float, float, float]] = field(default_factory=dict)
    not_identified: List[str] = field(default_factory=list)
    warnings: List[str] = field(default_factory=list)
    written: Dict[str, Any] = field(default_factory=dict)
    peak_without_m: float = math.nan
    peak_with_m: float = math.nan
    #: the same with the plant's true values (:func:`true_model`): what the model could give
    peak_true_m: float = math.nan
    #: with the true values, the estimator at the configured mass: the estimator's share
    peak_true_est_default_m: float = math.nan
    error: str = ""

    def to_json(self) -> Dict[str, Any]:
        return {
            "index": self.plant.index,
            "seed": self.plant.seed,
            "plant": self.plant.label(),
            "overrides": dict(self.plant.overrides),
            "estimates": {k: list(v) for k, v in self.estimates.items()},
            "not_identified": self.not_identified,
            "warnings": self.warnings,
            "written": self.written,
            "peak_without_mm": self.peak_without_m * 1e3,
            "peak_with_mm": self.peak_with_m * 1e3,
            "peak_true_mm": self.peak_true_m * 1e3,
            "peak_true_est_default_mm": self.peak_true_est_default_m * 1e3,
            "error": self.error,
        }


def _config(cfg_paths: Sequence[str], overrides: Dict[str, Any]):
    from ..core.config import load_config, ros_default_paths

    return load_config([*ros_default_paths(), *cfg_paths], overrides)


def _peak_m(cfg_paths: Sequence[str], overrides: Dict[str, Any]) -> float:
    from ..core.simulation import simulate

    return float(simulate(_config(cfg_paths, overrides)).metrics()["peak_error_m"])


def run_plant(plant: Plant, workdir: Path, root: Optional[Path] = None) -> PlantResult:
    """The plant's experiments, identification and the two tracking runs; bags in ``workdir``
    (removed afterwards). Errors of the flow (a refused experiment, an IdentError) are kept in
    ``error``, not raised."""
    from ..core.config import ConfigError, parse_override
    from ..ident import IdentError, experiments, identify, load_ident_data, to_params

    root = root or Path(__file__).resolve().parents[2]
    files = [str(root / p) for p in SENSOR_FILES]
    res = PlantResult(plant)
    plant_keys = plant.config_overrides()
    workdir = Path(workdir) / ("plant_%d_%d" % (plant.seed, plant.index))
    shutil.rmtree(workdir, ignore_errors=True)
    workdir.mkdir(parents=True)
    try:
        ctrl = {**plant_keys, **WITHOUT_MODEL}
        bags = []
        for name in EXPERIMENT_NAMES:
            bag = workdir / name
            experiments.offline_bag(name, bag, files, ctrl)
            bags.append(bag)
        ident = identify(load_ident_data(bags))
        res.not_identified = list(ident.not_identified)
        res.warnings = list(ident.warnings)
        for e in ident.estimates():
            if e.name in TRUTH_KEYS:
                res.estimates[e.name] = (
                    float(e.value),
                    float(e.ci95),
                    float(plant_keys[TRUTH_KEYS[e.name]]),
                    float(e.ci95_fit),
                )
        written = to_params(ident).items()
        res.written = {k: (v.item() if hasattr(v, "item") else v) for k, v in written}
        res.peak_without_m = _peak_m(files, ctrl)
        res.peak_with_m = _peak_m(files, {**ctrl, **res.written})
        truth = dict(parse_override(o) for o in true_model(_config(files, ctrl)))
        res.peak_true_m = _peak_m(files, {**ctrl, **truth})
        truth.pop("estimator.mass_kg")
        res.peak_true_est_default_m = _peak_m(files, {**ctrl, **truth})
    except (ConfigError, IdentError, ValueError) as exc:
        res.error = "%s: %s" % (type(exc).__name__, exc)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    return res


def summarise(results: Sequence[PlantResult]) -> Dict[str, Any]:
    """Per parameter: plants where it was identified, coverage of the 95 % interval, median
    |relative error| and median |error| / half-width; tracking ratios with/without."""
    params: Dict[str, Any] = {}
    for name in TRUTH_KEYS:
        rows = [r.estimates[name] for r in results if name in r.estimates]
        if not rows:
            params[name] = {"identified": 0}
            continue
        inside = [abs(v - t) <= c for v, c, t, _ in rows]
        rel = [abs(v - t) / abs(t) if t else abs(v - t) for v, c, t, _ in rows]
        ratio = [abs(v - t) / c if c > 0 else math.inf for v, c, t, _ in rows]
        params[name] = {
            "identified": len(rows),
            "coverage": sum(inside) / len(rows),
            "median_rel_error": statistics.median(rel),
            "median_error_per_halfwidth": statistics.median(ratio),
        }
    done = [r for r in results if not r.error]
    ratios = [r.peak_with_m / r.peak_without_m for r in done if r.peak_without_m > 0]
    return {
        "plants": len(results),
        "failed": [(r.plant.index, r.error) for r in results if r.error],
        "warned": [(r.plant.index, w) for r in results for w in r.warnings],
        "parameters": params,
        "tracking": {
            "worse_by_more_than_5_pct": [
                r.plant.index for r in done if r.peak_with_m > 1.05 * r.peak_without_m
            ],
            "median_improvement": (1.0 / statistics.median(ratios)) if ratios else math.nan,
            "worst_ratio_with_over_without": max(ratios) if ratios else math.nan,
        },
    }


#: Quantile of :func:`structure_needed` that ``STRUCTURE_CI95`` is set to: with it, over seeds
#: 1-5 left out one at a time, every parameter's held-out coverage was at least 93 %.
STRUCTURE_QUANTILE = 0.97


def structure_needed(
    results: Sequence[PlantResult], q: float = STRUCTURE_QUANTILE
) -> Dict[str, float]:
    """Per parameter, the ``q`` quantile of the half-width its fit's own interval lacked to
    contain the truth (in quadrature; relative to the value or absolute, as
    :data:`~pneumatic_cascade.ident.fit.STRUCTURE_CI95` states it): what recalibrates it."""
    from ..ident.fit import STRUCTURE_CI95, structure_half_width

    out = {}
    for name, (kind, _size) in STRUCTURE_CI95.items():
        need = []
        for r in results:
            if name not in r.estimates:
                continue
            v, c, t, own = r.estimates[name]
            own = c if math.isnan(own) else own
            e = abs(v - t)
            x = math.sqrt(e * e - own * own) if e > own else 0.0
            need.append(x / structure_half_width(kind, 1.0, v))  # in the term's own measure
        if need:
            out[name] = float(np.quantile(need, q))
    return out


def held_out_coverage(
    by_seed: Dict[int, Sequence[PlantResult]], q: float = STRUCTURE_QUANTILE
) -> Dict[str, Dict[str, Any]]:
    """Leave one seed out: per parameter, the coverage on each seed's plants of the fits' own
    intervals widened by the structure term :func:`structure_needed` gives from the other
    seeds, and pooled over all seeds (``{"per_seed": {seed: (share, n)}, "pooled": (share,
    n)}``)."""
    from ..ident.fit import STRUCTURE_CI95, structure_half_width

    out: Dict[str, Dict[str, Any]] = {}
    for name, (kind, _size) in STRUCTURE_CI95.items():
        per, hits, total = {}, 0, 0
        for seed, results in by_seed.items():
            train = [r for k, rs in by_seed.items() if k != seed for r in rs]
            extra = structure_needed(train, q).get(name)
            rows = [r.estimates[name] for r in results if name in r.estimates]
            if extra is None or not rows:
                continue
            ok = 0
            for v, c, t, own in rows:
                own = c if math.isnan(own) else own
                ok += abs(v - t) <= math.hypot(own, structure_half_width(kind, extra, v))
            per[seed] = (ok / len(rows), len(rows))
            hits, total = hits + ok, total + len(rows)
        out[name] = {"per_seed": per, "pooled": (hits / total if total else math.nan, total)}
    return out


def format_summary(summary: Dict[str, Any]) -> str:
    lines = [
        "%-7s %10s %9s %14s %17s"
        % ("param", "identified", "coverage", "median |rel|", "median |e|/ci95")
    ]
    for name, p in summary["parameters"].items():
        if not p["identified"]:
            lines.append("%-7s %10d" % (name, 0))
            continue
        lines.append(
            "%-7s %10d %8.0f%% %13.2f%% %17.2f"
            % (
                name,
                p["identified"],
                100 * p["coverage"],
                100 * p["median_rel_error"],
                p["median_error_per_halfwidth"],
            )
        )
    t = summary["tracking"]
    lines.append(
        "tracking: median improvement %.2fx, worst with/without %.2f, worse by > 5 %%: %s"
        % (
            t["median_improvement"],
            t["worst_ratio_with_over_without"],
            t["worse_by_more_than_5_pct"] or "none",
        )  # fmt: skip
    )
    for i, err in summary["failed"]:
        lines.append("plant %d failed: %s" % (i, err))
    for i, w in summary.get("warned", ()):
        lines.append("plant %d warning: %s" % (i, w))
    return "\n".join(lines)
