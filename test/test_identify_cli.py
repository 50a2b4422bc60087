"""``pneumatic-cascade identify``: the table, the params file, and the user's mistakes (one line,
exit code 2, no traceback). ROS-free."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_ident import PLANT_VALVE, write_run

from pneumatic_cascade.bag import BagWriter
from pneumatic_cascade.bag.cdr import JointState, encode_joint_state
from pneumatic_cascade.cli import main
from pneumatic_cascade.core import topics
from pneumatic_cascade.core.config import load_config, read_params_file

REPO = Path(__file__).resolve().parents[1]


def _cli(*args):
    """The tool in a subprocess (what a user runs): (exit code, stdout, stderr)."""
    r = subprocess.run(
        [sys.executable, "-m", "pneumatic_cascade.cli", "identify", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=str(REPO),
    )
    return r.returncode, r.stdout, r.stderr


@pytest.fixture(scope="module")
def fast_bag(tmp_path_factory):
    """1 kg, realistic sensors, one fast sinusoid of 4 s."""
    p = tmp_path_factory.mktemp("cli") / "fast"
    write_run(
        p,
        {"plant.mass_kg": 1.0, "estimator.mass_kg": 1.0, **PLANT_VALVE,
         "simulation.duration_s": 4.0, "trajectory.amplitude_m": 0.4,
         "trajectory.omega_rad_s": 3.0},
    )  # fmt: skip
    return p


def test_identify_writes_a_params_file_that_loads(fast_bag, tmp_path, capsys):
    out = tmp_path / "cfg" / "identified.yaml"
    assert main(["identify", str(fast_bag), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    for word in ("parameter", "95 % CI", "model.valve_sonic_conductance_m3_per_s_pa",
                 "residual RMS", "not identified:", "static force and Stribeck velocity not "
                 "identifiable", "conductance per metering edge", "params:"):  # fmt: skip
        assert word in text, word
    flat = read_params_file(out)
    # identified keys only: valve, mass, Coulomb and viscous (no Stribeck hump from fast runs:
    # F_S = F_C), and the compensated loop's K_D
    assert flat["model.valve_map"] == "identified"
    assert flat["estimator.mass_kg"] == flat["model.mass_kg"]
    assert abs(flat["model.mass_kg"] - 1.0) < 0.1
    assert abs(flat["model.valve_null_voltage_v"] - 5.08) < 0.05
    assert flat["model.static_n"] == flat["model.coulomb_n"]
    assert flat["model.friction_compensation"] == "stribeck"
    assert flat["controller.kd_n_s_per_m"] == 100.0
    assert not any(k.startswith(("plant.", "valve.", "friction.")) for k in flat)
    cfg = load_config([out])
    assert cfg.model.coulomb_n == pytest.approx(flat["model.coulomb_n"])
    head = out.read_text().split("/**:")[0]
    assert str(fast_bag) in head and "recorded from 2023-11-14" in head
    assert "Fit residuals (RMS):" in head and "Not identified" in head
    assert "controller.kd_n_s_per_m" in head
    assert all(line.startswith("#") for line in head.splitlines())


def test_only_mass_writes_the_payload_keys_alone(fast_bag, tmp_path, capsys):
    """A payload re-identified from an ordinary run: its mass, without the valve and friction
    keys that would replace the axis' own (identified from the experiments)."""
    out = tmp_path / "payload.yaml"
    assert main(["identify", str(fast_bag), "--out", str(out), "--only", "mass"]) == 0
    capsys.readouterr()
    flat = read_params_file(out)
    assert set(flat) == {"model.mass_kg", "model.mass_feedforward", "estimator.mass_kg"}
    assert flat["model.mass_feedforward"] is True and abs(flat["model.mass_kg"] - 1.0) < 0.1


def test_delay_override_is_reported(fast_bag, tmp_path, capsys):
    out = tmp_path / "late.yaml"
    assert main(["identify", str(fast_bag), "--out", str(out), "--delay-samples", "1"]) == 0
    text = capsys.readouterr().out
    assert "command delay 1 sample(s) (given; the config says 0)" in text
    assert "command delay 1 sample(s)" in out.read_text()


def test_no_such_bag(tmp_path):
    rc, out, err = _cli(tmp_path / "nothing", "--out", tmp_path / "x.yaml")
    assert rc == 2 and "Traceback" not in err
    assert err.strip().splitlines() == [
        f"pneumatic-cascade: error: no such bag: {tmp_path}/nothing"
    ]
    assert not (tmp_path / "x.yaml").exists()


def test_not_a_bag(tmp_path):
    f = tmp_path / "notes.mcap"
    f.write_text("not a bag\n")
    rc, out, err = _cli(f, "--out", tmp_path / "x.yaml")
    assert rc == 2 and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1 and str(f) in err


def test_cut_bag(fast_bag, tmp_path, capsys):
    """A bag cut at 60 % (recorder killed): refused with the repair hint; read as far as it
    goes with --allow-truncated."""
    cut = tmp_path / "cut"
    shutil.copytree(fast_bag, cut)
    mcap = next(cut.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[: int(len(data) * 0.6)])
    rc, out, err = _cli(cut, "--out", tmp_path / "x.yaml")
    assert rc == 2 and "Traceback" not in err
    assert "the bag is cut" in err and "pneumatic-cascade bag repair" in err
    assert "--allow-truncated" in err and len(err.strip().splitlines()) == 1
    assert main(["identify", str(cut), "--allow-truncated", "--out", str(tmp_path / "y.yaml")]) == 0
    assert "model.valve_map" in read_params_file(tmp_path / "y.yaml")
    # the file says where it came from: a cut bag, identified from the part read
    head = (tmp_path / "y.yaml").read_text().split("/**:")[0]
    assert "the bag is cut" in head and "identified from the part that was read" in head
    assert "the bag is cut" in capsys.readouterr().out


def test_no_motion(tmp_path):
    write_run(
        tmp_path / "rest",
        {"simulation.duration_s": 1.0, "simulation.sensor_model": False,
         "trajectory.type": "filtered_step", "trajectory.goal_m": 0.5},
        sensors=False,
    )  # fmt: skip
    rc, out, err = _cli(tmp_path / "rest", "--out", tmp_path / "x.yaml")
    assert rc == 2 and "Traceback" not in err
    assert err.startswith("pneumatic-cascade: error: no motion in ")
    assert "nothing to identify" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.yaml").exists()


def test_bag_without_config(tmp_path):
    """A bag of the contract topics without the configuration record: geometry unknown."""
    w = BagWriter(tmp_path / "bare", bag_dir=True, overwrite=True)
    w.add_topic("/joint_states", topics.JOINT_STATES.msg_type, "")
    for k in range(10):
        stamp = 1_000_000_000 + k * 1_000_000
        w.write(
            "/joint_states",
            encode_joint_state(JointState(stamp, ("axis",), (0.5,), (0.0,), (0.0,), "")),
            stamp,
        )
    w.close()
    rc, out, err = _cli(tmp_path / "bare", "--out", tmp_path / "x.yaml")
    assert rc == 2 and "Traceback" not in err
    assert "holds no run configuration" in err and len(err.strip().splitlines()) == 1


def test_bad_delay_option(fast_bag, tmp_path):
    rc, out, err = _cli(fast_bag, "--delay-samples", "-1")
    assert rc == 2 and "Traceback" not in err and "--delay-samples" in err
