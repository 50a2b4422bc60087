"""Identification from recorded runs (pneumatic_cascade.ident, ROS-free).

Data: offline closed-loop runs with realistic sensors (config/sensors_realistic.yaml: 20 µm
position noise, 30.5 µm quantum, 500 Pa pressure noise, 30.5 Pa quantum), written as bags of
what the sensors gave (a twin of the run's sensor model, same seed). The plant's valve differs
from the data sheet the identification starts from (the package defaults): the fits must find
the plant's values, not their start.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from pneumatic_cascade.bag.offline import OfflineBagWriter
from pneumatic_cascade.core.config import AxisConfig, config_dir, default_paths, load_config
from pneumatic_cascade.core.simulation import simulate
from pneumatic_cascade.ident import (
    IdentError,
    command_delay_samples,
    fit_mechanics,
    fit_presliding,
    fit_valve,
    identify,
    load_ident_data,
    to_params,
)
from pneumatic_cascade.ident.fit import (
    COMPENSATED_KD_N_S_PER_M,
    curvature_kernel,
    increment_kernel,
)

SENSORS = config_dir() / "sensors_realistic.yaml"
START_NS = 1_700_000_000_000_000_000

#: the plant's valve (the identification starts from the defaults: 2.75e-8, 0.3, 5 V, 0 V)
PLANT_VALVE = {
    "valve.sonic_conductance_m3_per_s_pa": 2.4e-8,
    "valve.critical_ratio": 0.34,
    "valve.null_voltage_v": 5.08,
    "valve.dead_zone_v": 0.15,
}
#: the plant's friction (LuGre defaults of docs/MODEL.md §4.2)
TRUE_FRICTION = {"F_C": 30.0, "F_S": 40.0, "v_s": 0.02, "sigma2": 60.0, "sigma0": 1.0e6}
#: 10 kg with a velocity sensor (1 mm/s noise): the slow sinusoids slide steadily
HEAVY = {
    "plant.mass_kg": 10.0,
    "estimator.mass_kg": 10.0,
    "estimator.velocity_source": "sensor",
    "simulator.velocity_noise_m_s": 0.001,
}


def write_run(path, overrides, sensors=True, skip_ticks=()):
    """Simulate ``overrides`` over the default axis (+ realistic sensors) into a bag at ``path``
    holding the sensed samples; ticks in ``skip_ticks`` are not written (missing samples)."""
    cfg = load_config([*default_paths(), *([SENSORS] if sensors else [])], overrides)
    writer = OfflineBagWriter(path, cfg, START_NS)
    k = [0]

    def on_tick(t, sample, ctrl, ref):
        if k[0] not in skip_ticks:
            writer.on_tick(t, sample, ctrl, ref)
        k[0] += 1

    try:
        simulate(cfg, on_tick=on_tick)
    finally:
        writer.close()
    return cfg


def nominal(cfg: AxisConfig) -> AxisConfig:
    """``cfg`` with the data-sheet valve (the defaults): what the identification starts from."""
    return dataclasses.replace(cfg, valve=AxisConfig().valve)


def rel(a, b):
    return abs(a - b) / abs(b)


def table(result, truth):
    """'name identified true error' lines (for the failure message and the report)."""
    return "\n".join(
        "%-7s %.6g  true %.6g  %+.2f %%" % (n, result.value(n), t, 100 * (result.value(n) / t - 1))
        for n, t in truth.items()
        if result.get(n) is not None
    )


# ------------------------------------------------------------------------------ data sets


@pytest.fixture(scope="module")
def heavy_runs(tmp_path_factory):
    """10 kg, four sinusoids from 0.01 to 1.2 m/s (slow ones for the Stribeck curve, fast ones
    for the mass), the plant valve of PLANT_VALVE."""
    d = tmp_path_factory.mktemp("heavy")
    runs = {
        "slow": {"simulation.duration_s": 12.0, "trajectory.amplitude_m": 0.05,
                 "trajectory.omega_rad_s": 0.2},
        "mid": {"simulation.duration_s": 8.0, "trajectory.amplitude_m": 0.1,
                "trajectory.omega_rad_s": 0.4},
        "wide": {"simulation.duration_s": 6.0, "trajectory.amplitude_m": 0.3,
                 "trajectory.omega_rad_s": 1.0},
        "fast": {"simulation.duration_s": 6.0, "trajectory.amplitude_m": 0.4,
                 "trajectory.omega_rad_s": 3.0},
    }  # fmt: skip
    paths, cfg = [], None
    for name, ov in runs.items():
        cfg = write_run(d / name, {**HEAVY, **PLANT_VALVE, **ov})
        paths.append(d / name)
    return paths, cfg


@pytest.fixture(scope="module")
def fast_light(tmp_path_factory):
    """1 kg with the Kalman velocity, one fast sinusoid only (0.4 m at 3 rad/s)."""
    p = tmp_path_factory.mktemp("fast") / "fast"
    cfg = write_run(
        p,
        {
            "plant.mass_kg": 1.0,
            "estimator.mass_kg": 1.0,
            **PLANT_VALVE,
            "simulation.duration_s": 5.0,
            "trajectory.amplitude_m": 0.4,
            "trajectory.omega_rad_s": 3.0,
        },
    )
    return p, cfg


# ------------------------------------------------------------------------------ filters, data


def test_savgol_kernels_are_sums_of_increments():
    """The derivative filters the fits compare with the model: the same value from samples and
    from increments (first) or second differences (second), for any signal."""
    rng = np.random.default_rng(3)
    x = rng.normal(size=400).cumsum()
    for w in (9, 41):
        d, e = increment_kernel(w, 1e-3)
        a = np.correlate(x, d, "valid")
        b = np.correlate(np.diff(x), e, "valid")
        assert np.allclose(a, b, rtol=0, atol=1e-9 * np.abs(a).max())
        assert e.sum() * 1e-3 == pytest.approx(1.0)
        d2, f = curvature_kernel(w, 1e-3)
        a = np.correlate(x, d2, "valid")
        b = np.correlate(np.diff(x, 2), f, "valid")
        assert np.allclose(a, b, rtol=0, atol=1e-9 * np.abs(a).max())
        assert f.sum() * 1e-6 == pytest.approx(1.0)


def test_command_delay_follows_the_recorded_config():
    cfg = AxisConfig()
    assert command_delay_samples(cfg, True, 1e-3)[0] == 0
    late = cfg.replace(**{"simulation.command_delay_s": 0.002})
    assert command_delay_samples(late, True, 1e-3)[0] == 2
    nxt = cfg.replace(**{"simulator.actuation": "next_sample"})
    assert command_delay_samples(nxt, False, 1e-3)[0] == 1
    rec = cfg.replace(**{"simulator.actuation": "on_receive"})
    assert command_delay_samples(rec, False, 1e-3, latency_s=0.3e-3)[0] == 0
    assert command_delay_samples(rec, False, 1e-3, latency_s=1.2e-3)[0] == 1


def test_segments_split_at_a_long_gap_and_between_bags(tmp_path):
    """A single missing sample is filled on the grid; more than FILL_MAX_SAMPLES in a row
    split the segment."""
    from pneumatic_cascade.ident.data import FILL_MAX_SAMPLES

    ov = {"simulation.duration_s": 1.0, "simulation.sensor_model": False}
    gap = tuple(range(400, 401 + FILL_MAX_SAMPLES))
    write_run(tmp_path / "a", ov, sensors=False, skip_ticks=gap)
    write_run(tmp_path / "b", ov, sensors=False)
    write_run(tmp_path / "one", ov, sensors=False, skip_ticks=(400,))
    assert [s.stop - s.start for s in load_ident_data([tmp_path / "one"]).segments()] == [1000]
    d = load_ident_data([tmp_path / "a", tmp_path / "b"])
    assert [s.stop - s.start for s in d.segments()] == [400, 600 - len(gap), 1000]
    assert len(d.segment_labels) == 3 and d.sources == (str(tmp_path / "a"), str(tmp_path / "b"))
    assert d.delay_samples == (0, 0) and d.start_ns == (START_NS, START_NS)
    # the applied voltage is the command of the same sample (offline, no delay) ...
    assert np.all(np.isfinite(d.u_v))
    # ... or, overridden, of the sample before: unknown on the first sample of each segment
    d1 = load_ident_data([tmp_path / "b"], delay_samples=1)
    assert np.isnan(d1.u_v[0]) and np.array_equal(d1.u_v[1:], d.u_v[-1000:-1])


def test_bag_without_motion_is_a_user_error(tmp_path):
    """The axis held at rest with ideal sensors: the valve never leaves the null."""
    write_run(
        tmp_path / "rest",
        {"simulation.duration_s": 1.0, "simulation.sensor_model": False,
         "trajectory.type": "filtered_step", "trajectory.goal_m": 0.5},
        sensors=False,
    )  # fmt: skip
    d = load_ident_data([tmp_path / "rest"])
    with pytest.raises(IdentError, match="no motion in .*rest.*nothing to identify"):
        identify(d)


def test_axis_at_rest_names_what_is_missing(tmp_path):
    """Held at rest with noisy sensors: the valve dithers (its map is identified), but nothing
    slides: the friction fit names every parameter it cannot identify, and why."""
    write_run(
        tmp_path / "rest",
        {"simulation.duration_s": 2.0, "trajectory.type": "filtered_step",
         "trajectory.goal_m": 0.5, **PLANT_VALVE},
    )  # fmt: skip
    d = load_ident_data([tmp_path / "rest"])
    ident = identify(dataclasses.replace(d, config=nominal(d.config)))
    msgs = ident.not_identified
    assert any(
        m.startswith("friction: only 0 samples of steady sliding")
        and "mass, Coulomb force, static force, Stribeck velocity and viscous coefficient not "
        "identifiable"
        in m
        for m in msgs
    ), msgs
    assert any(m.startswith("presliding:") and "sigma0" in m for m in msgs), msgs
    assert not ident.mechanics.estimates and not ident.presliding.estimates
    params = to_params(ident)
    assert not any(k.startswith(("model.coulomb", "model.mass", "estimator")) for k in params)


# ------------------------------------------------------------------------------ accuracy


def test_valve_and_friction_of_a_heavy_axis(heavy_runs):
    """10 kg, four sinusoids: valve within 10 %, mass within 10 %, Stribeck friction within
    15 % of the plant's; σ0 is not identifiable from closed-loop data with 20 µm of noise."""
    paths, cfg = heavy_runs
    d = load_ident_data(paths, config=nominal(cfg))
    ident = identify(d)
    v, m, p = ident.valve, ident.mechanics, ident.presliding
    truth_v = {"C": 2.4e-8, "b": 0.34, "U0": 5.08, "u_dz": 0.15}
    print("\n" + table(v, truth_v))
    for n, t in truth_v.items():
        assert v.get(n) is not None, v.not_identified
        assert rel(v.value(n), t) < 0.10, table(v, truth_v)
        # the interval is honest: it holds the truth (or the error is tiny)
        assert abs(v.value(n) - t) < max(3 * v.get(n).ci95, 0.01 * t), table(v, truth_v)
    truth_m = {"M": 10.0, **{k: TRUE_FRICTION[k] for k in ("F_C", "F_S", "v_s", "sigma2")}}
    print(table(m, truth_m))
    assert rel(m.value("M"), 10.0) < 0.10, table(m, truth_m)
    for n in ("F_C", "F_S", "v_s", "sigma2"):
        assert rel(m.value(n), TRUE_FRICTION[n]) < 0.15, table(m, truth_m)
    assert abs(m.value("F_0")) < 1.0
    assert v.rms_residual < 0.1 and m.rms_residual < 2.0  # g/s, N
    assert p.get("sigma0") is None
    assert any("sigma0 not identifiable" in s for s in p.not_identified), p.not_identified
    params = to_params(ident)
    assert params["model.friction_compensation"] == "stribeck"
    assert params["model.valve_map"] == "identified"
    assert params["estimator.mass_kg"] == params["model.mass_kg"] == m.value("M")
    assert "model.sigma0_n_per_m" not in params
    # the per-edge conductance curve follows the global map where it has samples
    c = v.curve
    ok = np.isfinite(c.conductance)
    assert ok.sum() >= 10
    model = np.repeat(c.model[:, None], 4, axis=1)
    near = np.abs(c.conductance - model) <= 3 * c.ci95 + 0.1 * model
    assert near[ok].mean() > 0.8
    # each bin at its samples' mean voltage, the model averaged over them: next to the dead
    # zone (the bin just below the null) the model at the bin centre misstated it by 67 %
    off_centre = np.abs((c.u_v - 0.125) / 0.25 - np.round((c.u_v - 0.125) / 0.25))
    assert off_centre.max() > 0.05
    below = np.flatnonzero((c.u_v > 4.7) & (c.u_v < 5.0) & ok.any(axis=1))
    assert below.size == 1
    worst = np.nanmax(np.abs(c.conductance[below[0]] - c.model[below[0]])) / c.model[below[0]]
    assert worst < 0.3, worst


def test_fast_motion_only(fast_light):
    """1 kg, Kalman velocity, one fast sinusoid: valve, mass, Coulomb and viscous friction, but
    the Stribeck hump is named as missing (no constant-velocity pass below 0.02 m/s)."""
    path, cfg = fast_light
    d = load_ident_data([path], config=nominal(cfg))
    v = fit_valve(d)
    for n, t in {"C": 2.4e-8, "b": 0.34, "U0": 5.08, "u_dz": 0.15}.items():
        assert rel(v.value(n), t) < 0.10, (n, v.value(n))
    m = fit_mechanics(d)
    assert rel(m.value("M"), 1.0) < 0.10
    assert rel(m.value("F_C"), 30.0) < 0.15 and rel(m.value("sigma2"), 60.0) < 0.15
    assert m.get("F_S") is None and m.get("v_s") is None
    assert any(
        s.startswith("friction: no constant-velocity passes below 0.02 m/s")
        and s.endswith("static force and Stribeck velocity not identifiable")
        for s in m.not_identified
    ), m.not_identified
    p = fit_presliding(d, m)
    assert p.not_identified == [
        "presliding: the steady-state friction fit did not identify F_S, v_s: bristle "
        "stiffness sigma0 and damping sigma1 not identifiable"
    ]
    params = to_params(identify(d))
    # Coulomb + viscous compensation without the hump, with the compensated loop's K_D
    assert params["model.friction_compensation"] == "stribeck"
    assert params["model.static_n"] == params["model.coulomb_n"]
    assert params["model.coulomb_n"] == pytest.approx(m.value("F_C"))
    assert params["controller.kd_n_s_per_m"] == COMPENSATED_KD_N_S_PER_M


def test_wrong_command_delay_shows_in_the_valve_residual(fast_light):
    """The voltage applied one sample late does not explain the flows as well: the delay the
    config gives (0 offline) is the right one."""
    path, cfg = fast_light
    right = fit_valve(load_ident_data([path], config=nominal(cfg)))
    wrong = fit_valve(load_ident_data([path], delay_samples=1, config=nominal(cfg)))
    assert wrong.rms_residual > 2 * right.rms_residual


def test_offline_command_delay_is_taken_from_the_config(tmp_path):
    """simulation.command_delay_s = 1 ms: the offline loop applies each command one sample
    after its own; the recorded config says so, and the valve map comes out right."""
    cfg = write_run(
        tmp_path / "late",
        {"simulation.command_delay_s": 0.001, "simulation.duration_s": 3.0,
         "trajectory.amplitude_m": 0.4, "trajectory.omega_rad_s": 3.0, **PLANT_VALVE},
    )  # fmt: skip
    d = load_ident_data([tmp_path / "late"], config=nominal(cfg))
    assert d.delay_samples == (1,)
    assert "simulation.command_delay_s = 0.001 s" in d.notes[0]
    v = fit_valve(d)
    assert rel(v.value("C"), 2.4e-8) < 0.10 and rel(v.value("U0"), 5.08) < 0.01
    as_if_none = fit_valve(load_ident_data([tmp_path / "late"], 0, nominal(cfg)))
    assert as_if_none.rms_residual > 2 * v.rms_residual


def test_valve_without_subsonic_openings_names_the_critical_ratio(tmp_path):
    """A 20 bar supply, chambers from 4 bar: the edges are choked (p/p_s < b, p_atm/p < b) on
    all but a few samples, so the critical ratio is named as not identifiable."""
    cfg = write_run(
        tmp_path / "choked",
        {"simulation.duration_s": 0.5, "gas.supply_pressure_pa": 2.0e6,
         "trajectory.type": "filtered_step", "trajectory.goal_m": 0.5, **PLANT_VALVE},
    )  # fmt: skip
    d = load_ident_data([tmp_path / "choked"], config=nominal(cfg))
    assert d.p1_pa.max() < 0.6 * cfg.gas.supply_pressure_pa
    v = fit_valve(d)
    assert any(
        s.startswith("valve: ") and s.endswith("in the subsonic range (pressure ratio "
                                               "0.35-0.95): critical ratio not identifiable")
        for s in v.not_identified
    ), v.not_identified  # fmt: skip
    assert v.get("b") is None and v.assumed["b"] == 0.3
    assert any("held at its nominal value" in n and "critical ratio" in n for n in v.notes)


def test_identified_params_load_as_a_config(heavy_runs, tmp_path):
    """to_params gives keys of the schema with valid values: a params file of them loads."""
    import yaml

    paths, cfg = heavy_runs
    d = load_ident_data(paths[-1:], config=nominal(cfg))
    params = to_params(identify(d))
    nested = {}
    for k, val in params.items():
        sec, name = k.split(".", 1)
        nested.setdefault(sec, {})[name] = val
    f = tmp_path / "identified.yaml"
    f.write_text(yaml.safe_dump({"/**": {"ros__parameters": nested}}))
    loaded = load_config([f])
    assert loaded.model.mass_kg == pytest.approx(params["model.mass_kg"])
    assert loaded.model.valve_map == "identified"
    assert math.isclose(loaded.estimator.mass_kg, params["estimator.mass_kg"])


# ------------------------------------------------------------------------------ experiments

try:  # the identification experiments (another module of this package)
    from pneumatic_cascade.ident import experiments
except ImportError:  # pragma: no cover - not built yet
    experiments = None

needs_experiments = pytest.mark.skipif(
    experiments is None, reason="pneumatic_cascade.ident.experiments not available"
)


@pytest.fixture(scope="module")
def stribeck_bag(tmp_path_factory):
    if experiments is None:
        pytest.skip("pneumatic_cascade.ident.experiments not available")
    p = tmp_path_factory.mktemp("exp") / "stribeck"
    experiments.offline_bag("stribeck", p, [SENSORS], HEAVY)
    return p


@needs_experiments
def test_stribeck_experiment(stribeck_bag):
    """The experiment's constant-velocity passes at 10 kg: the Stribeck curve within 15 %."""
    d = load_ident_data([stribeck_bag])
    m = fit_mechanics(d)
    truth = {"M": 10.0, **{k: TRUE_FRICTION[k] for k in ("F_C", "F_S", "v_s", "sigma2")}}
    print("\n" + table(m, truth))
    assert rel(m.value("M"), 10.0) < 0.10
    for n in ("F_C", "F_S", "v_s", "sigma2"):
        assert rel(m.value(n), TRUE_FRICTION[n]) < 0.15, table(m, truth)


@needs_experiments
@pytest.mark.slow
def test_presliding_experiment(stribeck_bag, tmp_path):
    """The experiment's slow reversals: σ0 within 15 % where the position is exact (ideal
    sensors); with 20 µm of noise the micro-motions of the closed loop are below the
    resolution, and the fit says so instead of reporting a number."""
    m = fit_mechanics(load_ident_data([stribeck_bag]))
    clean = experiments.offline_bag("presliding", tmp_path / "clean", [], HEAVY)
    p = fit_presliding(load_ident_data([clean]), m)
    print("\nsigma0 %.4g (true 1e6)" % (p.value("sigma0") or math.nan), p.not_identified)
    assert rel(p.value("sigma0"), TRUE_FRICTION["sigma0"]) < 0.15
    noisy = experiments.offline_bag("presliding", tmp_path / "noisy", [SENSORS], HEAVY)
    p = fit_presliding(load_ident_data([noisy]), m)
    assert p.get("sigma0") is None
    assert any(s.startswith("presliding: ") and "sigma0 not identifiable" in s
               for s in p.not_identified), p.not_identified  # fmt: skip


@needs_experiments
def test_valve_experiment(tmp_path):
    """The experiment's open-loop valve steps at 1 kg: the valve map within 10 %."""
    p = experiments.offline_bag("valve", tmp_path / "valve", [SENSORS], PLANT_VALVE)
    d = load_ident_data([p])
    v = fit_valve(dataclasses.replace(d, config=nominal(d.config)))
    truth = {"C": 2.4e-8, "b": 0.34, "U0": 5.08, "u_dz": 0.15}
    print("\n" + table(v, truth), v.not_identified)
    for n, t in truth.items():
        assert rel(v.value(n), t) < 0.10, table(v, truth)


def test_short_gaps_are_filled_on_the_grid_and_long_ones_split():
    """A sampling side that catches up publishes only its newest sample: up to FILL_MAX_SAMPLES
    missing in a row are filled (sensors linearly, the valve with the command in force)."""
    import numpy as np

    from pneumatic_cascade.ident.data import FILL_MAX_SAMPLES, _on_grid

    T = 1_000_000
    k = np.array([0, 1, 2, 5, 6, 7 + FILL_MAX_SAMPLES + 1, 7 + FILL_MAX_SAMPLES + 2])
    stamp = 10 * T + k * T
    y = k * 1e-3
    u = 5.0 + 0.1 * k
    grid, (yg,), ug = _on_grid(stamp, 1e-3, (y,), u)
    assert grid.size == k[-1] + 1 and np.all(np.diff(grid) == T)
    assert np.allclose(yg[:7], np.arange(7) * 1e-3)  # the 2-sample gap: linear
    assert np.isnan(yg[7 : 7 + FILL_MAX_SAMPLES + 1]).all()  # the long gap stays a gap
    assert np.allclose(ug[3:5], u[2])  # the valve held the last command


def test_a_gap_start_state_the_data_does_not_fix_is_held_not_blamed_on_sigma0():
    """A segment's bristle start state (after a gap) that no sample depends on has an infinite
    interval: the presliding fit holds that state at 0 and goes on fitting σ0 (it once held σ0
    instead, and then failed with ``KeyError: 'sigma0'`` on a bag with dropped samples)."""
    from pneumatic_cascade.ident.fit import _fit_dropping, _Param, _presliding_unresolved

    x = np.linspace(0.0, 1.0, 200)
    noise = 1e-3 * np.random.default_rng(1).standard_normal(x.size)
    target = 2.0e6 * x + noise * 1e6

    def residual(th):  # z0 has no effect on any sample
        return (th["sigma0"] * x - target) * 1e-6

    params = [
        _Param("sigma0", "N/m", 1e6, 1e3, 1e9, 1e6, 0.0, "model.sigma0_n_per_m", limit_rel=0.25),
        _Param("z0", "-", 0.0, -1.0, 1.0, 1.0, math.inf),
    ]
    sol, fixed, msgs = _fit_dropping(residual, params, {}, 1, _presliding_unresolved)
    assert fixed == {"z0": 0.0}
    assert msgs == [
        "presliding: the bristle state where a segment starts after a gap (z0) is not "
        "determined by its samples: held at 0"
    ]
    assert sol.values["sigma0"] == pytest.approx(2.0e6, rel=1e-2)
    assert math.isfinite(sol.ci95["sigma0"])
