"""Configuration schema: defaults = shipped files, validation names the key and the value."""
import dataclasses

import pytest

from pneumatic_cascade.config import (AxisConfig, ConfigError, config_dir, default_paths, load_config,
                                      parse_override, read_params_file, schema)


def test_shipped_files_equal_the_schema_defaults():
    assert load_config(default_paths()) == AxisConfig()


def test_paper_preset_is_the_papers_gains():
    c = load_config([*default_paths(), config_dir() / "controller_paper.yaml"]).controller
    assert (c.kd_n_s_per_m, c.lambda_per_s, c.k_pa_per_s, c.boundary_layer_pa) == (1500.0, 50.0, 5000.0, 0.0)
    assert c.mass_estimate_kg == 0.3 and c.acceleration_source == "measured"


def test_friction_default_at_least_the_working_set():
    f = AxisConfig().friction
    assert f.enabled and f.coulomb_n >= 30 and f.static_n >= 40 and f.sigma2_n_s_per_m >= 60


def test_every_parameter_documents_its_unit():
    for key, f in schema().items():
        assert f.metadata["unit"] and f.metadata["doc"], key


@pytest.mark.parametrize("key,value,words", [
    ("plant.mass_kg", 0.0, "must be > 0"),
    ("plant.mass_kg", -1.0, "must be > 0"),
    ("cylinder.dead_volume_1_m3", 0.0, "must be > 0"),
    ("cylinder.stroke_m", 0.0, "must be > 0"),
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
])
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
    f.write_text("/**:\n  ros__parameters:\n    gas:\n      supply_pressure_pa: 6e5\n"
                 "cascade_controller:\n  ros__parameters:\n    controller:\n      kd_n_s_per_m: 900.0\n"
                 "    use_sim_time: false\n")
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
