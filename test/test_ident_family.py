"""Identification on plants that are not the controller's model (ROS-free, offline with the
sensor model): the errors-in-variables mass fit, and a slice of the seeded random family of
``make bench-ident`` (pneumatic_cascade.bench.ident_family)."""

from __future__ import annotations

import doctest
import math

import numpy as np
import pytest

from pneumatic_cascade.bench import ident_family as fam
from pneumatic_cascade.core.config import config_dir
from pneumatic_cascade.ident import (
    FitResult,
    experiments,
    fit_mechanics,
    identify,
    load_ident_data,
)
from pneumatic_cascade.ident.fit import STRUCTURE_CI95, Estimate, with_structure_error


def test_doctests():
    assert doctest.testmod(fam).failed == 0


def test_pressure_noise_does_not_bias_the_mass(tmp_path):
    """Exact position, noisy pressures (500 Pa, realistic): the force of (6) is then the noisy
    side. Ordinary least squares on it gave M = 1.70 ± 0.12 kg for 1 kg (attenuation); the
    errors-in-variables weighting must put the truth inside the interval."""
    bag = tmp_path / "stribeck"
    experiments.offline_bag(
        "stribeck",
        bag,
        [config_dir() / "sensors_realistic.yaml"],
        {"simulator.position_noise_m": 0.0, "simulator.position_quantum_m": 0.0},
    )
    m = fit_mechanics(load_ident_data([bag])).get("M")
    assert m is not None
    assert abs(m.value - 1.0) <= m.ci95, (m.value, m.ci95)
    assert abs(m.value - 1.0) < 0.05


def test_random_plants_sample_inside_their_ranges():
    r = fam.Ranges()
    for p in fam.random_plants(30, seed=3):
        o = dict(p.overrides)
        assert r.mass_kg[0] <= o["plant.mass_kg"] <= r.mass_kg[1]
        assert r.position_bits[0] <= o["_position_bits"] <= r.position_bits[1]
        assert abs(o["valve.null_voltage_v"] - 5.0) <= r.null_offset_v[1]
        assert o["friction.static_n"] >= o["friction.coulomb_n"]
        assert "_position_bits" not in p.config_overrides()


def test_summary_counts_coverage_per_parameter():
    plants = fam.random_plants(3, seed=1)
    rows = [
        fam.PlantResult(
            plants[0], {"M": (1.1, 0.2, 1.0, 0.1)}, peak_without_m=2e-3, peak_with_m=1e-3
        ),
        fam.PlantResult(
            plants[1], {"M": (1.5, 0.2, 1.0, 0.1)}, peak_without_m=2e-3, peak_with_m=3e-3
        ),
        fam.PlantResult(plants[2], error="ExperimentError: x"),
    ]
    s = fam.summarise(rows)
    assert s["parameters"]["M"]["identified"] == 2
    assert s["parameters"]["M"]["coverage"] == 0.5
    assert s["parameters"]["C"] == {"identified": 0}
    assert s["tracking"]["worse_by_more_than_5_pct"] == [1]
    assert s["failed"] == [(2, "ExperimentError: x")]
    # M lacked sqrt(0.5² - 0.1²) of 1.5 on plant 1, nothing on plant 0: the maximum of the two
    assert fam.structure_needed(rows, q=1.0)["M"] == pytest.approx(math.sqrt(0.24) / 1.5)
    assert "M" in fam.format_summary(s)


@pytest.mark.parametrize("index", [2])
def test_family_slice(tmp_path, index):
    """One plant of ``make bench-ident`` (seed 1, 15 bit, 250 Hz spool, 2.6 kg): the mass inside
    its interval and the identified model not worse than none."""
    (plant,) = fam.random_plants(1, seed=1, first=index)
    res = fam.run_plant(plant, tmp_path)
    assert not res.error, res.error
    v, c, t, _ = res.estimates["M"]
    assert abs(v - t) <= c and abs(v - t) / t < 0.05, (v, c, t)
    outside = {n: e for n, e in res.estimates.items() if abs(e[0] - e[2]) > e[1]}
    assert not outside, outside
    assert math.isfinite(res.peak_with_m)
    assert res.peak_with_m <= 1.05 * res.peak_without_m, (res.peak_with_m, res.peak_without_m)
    assert not any(tmp_path.iterdir()), "the plant's bags are removed"


def test_the_structure_error_widens_each_interval_in_quadrature():
    fit = FitResult(
        "friction",
        [Estimate("M", 2.0, "kg", 0.03), Estimate("F_0", 1.0, "N", 0.5),
         Estimate("U0", 5.0, "V", float("inf"))],
    )  # fmt: skip
    m, f0, u0 = with_structure_error(fit).estimates
    kind, size = STRUCTURE_CI95["M"]
    assert kind == "rel" and m.ci95 == pytest.approx(math.hypot(0.03, size * 2.0))
    assert m.ci95_fit == 0.03
    assert f0.ci95 == 0.5 and math.isnan(f0.ci95_fit)  # no structure term: unchanged
    assert math.isinf(u0.ci95)  # an uninformed direction stays uninformed


def test_without_the_hump_slow_sliding_does_not_bias_the_mass(tmp_path):
    """Plant 19 of seed 1 (12 bit, 5.4 kg): the hump is not resolved at this resolution. Fitted
    as Coulomb + viscous on all sliding, the unmodelled hump of the slow passes gave M = 32 ± 7
    kg; on sliding at >= 0.1 m/s only (HUMP_FREE_M_S) M must be within 3 %."""
    (plant,) = fam.random_plants(1, seed=1, first=19)
    over = {**plant.config_overrides(), **fam.WITHOUT_MODEL}
    bags = []
    for name in ("valve", "stribeck"):
        bags.append(tmp_path / name)
        experiments.offline_bag(name, bags[-1], [config_dir() / "sensors_realistic.yaml"], over)
    fit = fit_mechanics(load_ident_data(bags))
    assert fit.get("F_S") is None  # the hump is not resolved
    m = fit.get("M")
    assert m is not None and abs(m.value / plant.get("plant.mass_kg") - 1.0) < 0.03, m


def test_bags_of_two_axes_are_flagged_and_each_bag_splits_back_out(tmp_path):
    """Stribeck bags of two plants (seed 1, plants 2 and 4: F_C 28 and 51 N, 2.6 and 8.4 kg)
    identified together: a warning naming the parameter and both bags. Before, such a pair gave
    friction and a valve map of neither axis without a word."""
    plants = fam.random_plants(5, seed=1)
    bags = []
    for i in (2, 4):
        bags.append(tmp_path / ("stribeck_%d" % i))
        over = {**plants[i].config_overrides(), **fam.WITHOUT_MODEL}
        experiments.offline_bag(
            "stribeck", bags[-1], [config_dir() / "sensors_realistic.yaml"], over
        )
    both = load_ident_data(bags)
    second = both.of_source(1)
    alone = load_ident_data(bags[1:])
    assert second.sources == alone.sources and len(second) == len(alone)
    assert second.segment_labels == alone.segment_labels
    assert np.array_equal(second.y_m, alone.y_m) and set(second.segment) == set(alone.segment)
    warnings = identify(both).warnings
    assert any("disagree as two axes would: F_C" in w for w in warnings), warnings
    assert all(str(bags[0]) in w and str(bags[1]) in w for w in warnings)
    assert identify(alone).warnings == []
