"""The pneumatic-cascade command line: outputs, and one clear line (no traceback) on user errors."""

import json
import subprocess
import sys

import pytest

from pneumatic_cascade.cli import main


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "pneumatic_cascade.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.parametrize(
    "args,words",
    [
        (["simulate", "--set", "plant.mass_kg=-3"], "plant.mass_kg"),
        (["simulate", "--set", "plant.colour=red"], "unknown config key 'plant.colour'"),
        (["simulate", "--config", "/nonexistent.yaml"], "/nonexistent.yaml"),
        (["simulate", "--set", "trajectory.amplitude_m=0.7"], "leaves the stroke"),
        (["simulate", "--set", "trajectory.omega_rad_s=20.0"], "axis limit"),
        (["simulate", "--mass", "abc"], "--mass"),
        (["simulate", "--model", "/nonexistent_model.yaml"], "/nonexistent_model.yaml"),
        (["sweep", "--masses", "1,x"], "--masses"),
        (["sweep", "--variant", "fancy"], "--variant"),
        (["fly"], "invalid choice"),
    ],
)
def test_user_errors_are_one_clear_line(args, words):
    r = _cli(*args)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert words in r.stderr
    assert len([ln for ln in r.stderr.splitlines() if "error" in ln]) == 1


def test_bad_yaml_file(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("/**:\n  ros__parameters:\n    controller:\n      kd_n_s_per_m: -5.0\n")
    r = _cli("simulate", "--config", str(f))
    assert r.returncode == 2 and "controller.kd_n_s_per_m" in r.stderr and "-5.0" in r.stderr
    assert "Traceback" not in r.stderr


def test_simulate_writes_time_series_and_summary(tmp_path, capsys):
    rc = main(["simulate", "--mass", "3", "--duration", "1.0", "--out", str(tmp_path), "-q"])
    assert rc == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["config"]["plant.mass_kg"] == 3.0
    header = (tmp_path / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert {"t_s", "y_m", "yd_m", "p1_pa", "p2_pa", "voltage_v", "p_delta_err_pa"} <= set(header)
    rows = (tmp_path / "timeseries.csv").read_text().splitlines()
    assert len(rows) == 1001
    out = capsys.readouterr().out
    assert "peak |e|" in out and "warning" not in out


def test_simulate_model_is_loaded_after_the_default_files(tmp_path):
    """``simulate --model FILE`` as ``up --model``: the default files keep their gains, the
    model file's keys come after them (and after --config files), --set last."""
    model = tmp_path / "identified.yaml"
    model.write_text(
        "/**:\n  ros__parameters:\n    model:\n      mass_kg: 2.5\n"
        "      mass_feedforward: true\n    controller:\n      kd_n_s_per_m: 900.0\n"
    )
    out = tmp_path / "out"
    args = ["simulate", "--duration", "0.2", "--out", str(out), "-q", "--model", str(model)]
    assert main(args) == 0
    c = json.loads((out / "summary.json").read_text())["config"]
    assert c["model.mass_kg"] == 2.5 and c["model.mass_feedforward"] is True
    assert c["controller.kd_n_s_per_m"] == 900.0 and c["controller.lambda_per_s"] == 60.0
    assert main([*args, "--set", "controller.kd_n_s_per_m=700"]) == 0
    c = json.loads((out / "summary.json").read_text())["config"]
    assert c["controller.kd_n_s_per_m"] == 700.0


def test_sweep_json_records_and_figures(tmp_path, capsys):
    j = tmp_path / "sweep.json"
    rc = main(
        [
            "sweep",
            "--masses",
            "3,10",
            "--out",
            str(tmp_path),
            "--json",
            str(j),
            "-q",
            "--duration",
            "8.3",
            "--jobs",
            "2",
        ]
    )
    assert rc == 0
    recs = json.loads(j.read_text())
    assert [r["mass_kg"] for r in recs] == [3.0, 10.0]
    for r in recs:
        assert {
            "mass_kg",
            "peak_error_m",
            "rms_error_m",
            "valve_saturated_fraction",
            "window_s",
        } <= set(r)
        assert 0 < r["rms_error_m"] <= r["peak_error_m"] < 2e-3
    for name in ("fig4_positions_tuned.png", "fig5_errors_tuned.png"):
        assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    out = capsys.readouterr().out
    assert "steady-state window: t in [2.00, 8.28] s" in out
