"""Configuration schema: defaults = shipped files, validation names the key and the value."""

import dataclasses
import math

import pytest

from pneumatic_cascade.core.config import (
    DEFAULT_FILES,
    ROS_FILES,
    AxisConfig,
    ConfigError,
    coerce,
    config_dir,
    default_paths,
    load_config,
    parse_override,
    read_params_file,
    schema,
)


def test_shipped_files_equal_the_schema_defaults():
    assert load_config(default_paths()) == AxisConfig()


def test_paper_preset_is_the_papers_gains():
    c = load_config([*default_paths(), config_dir() / "controller_paper.yaml"]).controller
    assert (c.kd_n_s_per_m, c.lambda_per_s, c.k_pa_per_s, c.boundary_layer_pa) == (
        1500.0,
        50.0,
        5000.0,
        0.0,
    )
    assert c.mass_estimate_kg == 0.3 and c.acceleration_source == "measured"


def test_friction_default_at_least_the_working_set():
    f = AxisConfig().friction
    assert f.enabled and f.coulomb_n >= 30 and f.static_n >= 40 and f.sigma2_n_s_per_m >= 60


def test_every_parameter_documents_its_unit():
    for key, f in schema().items():
        assert f.metadata["unit"] and f.metadata["doc"], key


@pytest.mark.parametrize(
    "key,value,words",
    [
        ("plant.mass_kg", 0.0, "must be >= 1e-3 kg"),
        ("plant.mass_kg", -1.0, "must be >= 1e-3 kg"),
        ("cylinder.dead_volume_1_m3", 0.0, "must be >= 1e-9 m^3"),
        ("cylinder.stroke_m", 0.0, "must be >= 1e-3 m"),
        ("gas.supply_pressure_pa", 9.0e4, "supply must be above the atmosphere"),
        ("controller.kd_n_s_per_m", 0.0, "must be > 0"),
        ("controller.lambda_per_s", -5.0, "must be > 0"),
        ("controller.k_pa_per_s", 0.0, "must be > 0"),
        ("plant.mass_kg", "heavy", "must be a number"),
        ("plant.mass_kg", float("nan"), "must be finite"),
        ("friction.enabled", 1, "true or false"),
        ("controller.acceleration_source", "guess", "must be one of"),
        ("valve.polarity", 2, "must be one of"),
        ("friction.static_n", 10.0, "friction.coulomb_n"),
    ],
)
def test_bad_values_name_key_and_value(key, value, words):
    with pytest.raises(ConfigError) as err:
        load_config((), {key: value})
    msg = str(err.value)
    assert key in msg and words in msg
    shown = {repr(value), str(value)}
    if isinstance(value, float):
        shown.add(repr(float(value)))
    assert any(t in msg for t in shown), msg


def test_unknown_key_is_an_error(tmp_path):
    with pytest.raises(ConfigError, match="unknown config key 'plant.mas_kg'"):
        load_config((), {"plant.mas_kg": 1.0})
    f = tmp_path / "x.yaml"
    f.write_text("/**:\n  ros__parameters:\n    controler:\n      kd_n_s_per_m: 1.0\n")
    with pytest.raises(ConfigError, match="controler.kd_n_s_per_m"):
        load_config([f])


def test_missing_value_is_an_error(tmp_path):
    f = tmp_path / "x.yaml"
    f.write_text("/**:\n  ros__parameters:\n    plant:\n      mass_kg:\n")
    with pytest.raises(ConfigError, match="'plant.mass_kg' has no value"):
        load_config([f])


def test_not_a_params_file(tmp_path):
    f = tmp_path / "x.yaml"
    f.write_text("plant:\n  mass_kg: 3.0\n")
    with pytest.raises(ConfigError, match="ros__parameters"):
        read_params_file(f)
    f.write_text("/**: [\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        read_params_file(f)


def test_ros_number_rules_and_node_sections(tmp_path):
    f = tmp_path / "x.yaml"
    f.write_text(
        "/**:\n  ros__parameters:\n    gas:\n      supply_pressure_pa: 6e5\n"
        "cascade_controller:\n  ros__parameters:\n    controller:\n      kd_n_s_per_m: 900.0\n"
        "    use_sim_time: false\n"
    )
    cfg = load_config([f])
    assert cfg.gas.supply_pressure_pa == 6e5 and cfg.controller.kd_n_s_per_m == 900.0


def test_later_sources_win_and_overrides_parse():
    cfg = load_config(default_paths(), ["plant.mass_kg=3", "controller.boundary_layer_pa=1e4"])
    assert cfg.plant.mass_kg == 3.0 and cfg.controller.boundary_layer_pa == 1e4
    assert parse_override("trajectory.type=point_to_point") == ("trajectory.type", "point_to_point")
    with pytest.raises(ConfigError, match="section.key=value"):
        parse_override("plant.mass_kg")


def test_params_yaml_round_trip(tmp_path):
    cfg = AxisConfig().replace(**{"plant.mass_kg": 10.0})
    f = tmp_path / "all.yaml"
    f.write_text(cfg.to_params_yaml())
    assert load_config([f]) == cfg
    assert dataclasses.asdict(cfg)["plant"]["mass_kg"] == 10.0


# ------------------------------------------------------------------------------------- bounds
_NUMBERS = [
    k for k, f in schema().items() if type(f.default) in (int, float) and not f.metadata["choices"]
]


def test_every_number_has_a_bounded_interval_with_a_reason():
    """A number without an upper bound (or without the reason for it) fails this test: a new
    field must say where its values stop being physical."""
    assert "controller.kd_n_s_per_m" in _NUMBERS and "trajectory.preview_points" in _NUMBERS
    missing = [
        k
        for k in _NUMBERS
        if schema()[k].metadata["bounds"] is None
        or not math.isfinite(schema()[k].metadata["bounds"].hi)
        or not schema()[k].metadata["why"]
    ]
    assert missing == []


@pytest.mark.parametrize("key", _NUMBERS)
def test_each_bound_is_enforced_where_it_is_written(key):
    """Just beyond either end: refused, naming key, value, the interval and its reason; at a
    closed end: accepted; an open end itself: refused."""
    f = schema()[key]
    b = f.metadata["bounds"]
    is_int = type(f.default) is int
    for end, is_open, outward in ((b.lo, b.lo_open, -math.inf), (b.hi, b.hi_open, math.inf)):
        beyond = end + (1 if outward > 0 else -1) if is_int else math.nextafter(end, outward)
        bad = [beyond] + ([end] if is_open else [])
        for value in bad:
            with pytest.raises(ConfigError) as err:
                coerce(key, value)
            msg = str(err.value)
            assert f"'{key}'" in msg and repr(value) in msg, msg
            assert b.text in msg and b.why in msg, msg
        if not is_open:
            assert coerce(key, end) == end


@pytest.mark.parametrize(
    "key,bound",
    [("controller.kd_n_s_per_m", "<= 1e7 N s/m"), ("controller.lambda_per_s", "<= 1e4 1/s")],
)
def test_absurd_gain_is_refused_naming_key_value_and_bound(key, bound):
    with pytest.raises(ConfigError) as err:
        load_config(default_paths(), {key: 1e30})
    msg = str(err.value)
    assert f"config key '{key}' = 1e+30: must be {bound}" in msg, msg
    assert schema()[key].metadata["why"] in msg, msg


@pytest.mark.parametrize(
    "files",
    [
        DEFAULT_FILES,
        ROS_FILES,
        *[DEFAULT_FILES + (p.name,) for p in sorted(config_dir().glob("controller_*.yaml"))],
        *[(p.name,) for p in sorted(config_dir().glob("*.yaml"))],
    ],
    ids=lambda files: "+".join(files),
)
def test_every_shipped_config_file_loads(files):
    cfg = load_config([config_dir() / n for n in files])
    assert cfg.controller.kd_n_s_per_m > 0


@pytest.mark.parametrize(
    "overrides,words",
    [
        ({"controller.kd_n_s_per_m": 40000.0}, "K_D·T_s/M̂ = 133.3"),  # 40000 * 1e-3 / 0.3
        ({"controller.control_rate_hz": 10.0}, "K_D·T_s/M̂ = 500"),  # the same gain, slower
        ({"controller.lambda_per_s": 2000.0}, "λ·T_s = 2"),
        ({"controller.kp_pressure_per_s": 2500.0}, "kp·T_s = 2.5"),
        ({"controller.sensor_timeout_s": 5e-4}, "one control period T_s = 0.001 s"),
        ({"controller.reference_timeout_s": 5e-4}, "one control period T_s = 0.001 s"),
        ({"simulator.command_timeout_s": 5e-4}, "one control period T_s = 0.001 s"),
        ({"valve.null_voltage_v": 0.0}, "strictly inside"),
        ({"valve.null_voltage_v": 10.0}, "strictly inside"),
    ],
)
def test_sampled_loop_and_valve_cross_rules(overrides, words):
    with pytest.raises(ConfigError) as err:
        load_config(default_paths(), overrides)
    key, value = next(iter(overrides.items()))
    msg = str(err.value)
    assert words in msg and (key in msg or "controller.kd_n_s_per_m" in msg), msg
    assert repr(value) in msg, msg
    # at the limit itself: accepted
    if key == "controller.kd_n_s_per_m":
        assert load_config(default_paths(), {key: 30000.0}).controller.kd_n_s_per_m == 30000.0
    if key == "controller.lambda_per_s":
        assert load_config(default_paths(), {key: 1000.0}).controller.lambda_per_s == 1000.0
