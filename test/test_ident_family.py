"""Identification on plants that are not the controller's model (ROS-free, offline with the
sensor model): the errors-in-variables mass fit, and a slice of the seeded random family of
``make bench-ident`` (pneumatic_cascade.bench.ident_family)."""

from __future__ import annotations

import doctest
import math

import pytest

from pneumatic_cascade.bench import ident_family as fam
from pneumatic_cascade.core.config import config_dir
from pneumatic_cascade.ident import experiments, fit_mechanics, load_ident_data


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
        fam.PlantResult(plants[0], {"M": (1.1, 0.2, 1.0)}, peak_without_m=2e-3, peak_with_m=1e-3),
        fam.PlantResult(plants[1], {"M": (1.5, 0.2, 1.0)}, peak_without_m=2e-3, peak_with_m=3e-3),
        fam.PlantResult(plants[2], error="ExperimentError: x"),
    ]
    s = fam.summarise(rows)
    assert s["parameters"]["M"]["identified"] == 2
    assert s["parameters"]["M"]["coverage"] == 0.5
    assert s["parameters"]["C"] == {"identified": 0}
    assert s["tracking"]["worse_by_more_than_5_pct"] == [1]
    assert s["failed"] == [(2, "ExperimentError: x")]
    assert "M" in fam.format_summary(s)


@pytest.mark.parametrize("index", [2])
def test_family_slice(tmp_path, index):
    """One plant of ``make bench-ident`` (seed 1, 15 bit, 250 Hz spool, 2.6 kg): the mass inside
    its interval and the identified model not worse than none."""
    (plant,) = fam.random_plants(1, seed=1, first=index)
    res = fam.run_plant(plant, tmp_path)
    assert not res.error, res.error
    v, c, t = res.estimates["M"]
    assert abs(v - t) <= c and abs(v - t) / t < 0.05, (v, c, t)
    assert math.isfinite(res.peak_with_m)
    assert res.peak_with_m <= 1.05 * res.peak_without_m, (res.peak_with_m, res.peak_without_m)
    assert not any(tmp_path.iterdir()), "the plant's bags are removed"
