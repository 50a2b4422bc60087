"""The calibration procedure (pneumatic_cascade.hardware.calibration) and ``pneumatic-cascade
calibrate`` against an in-process Modbus emulator whose true axis differs from the nominal config
(transducer zero offsets, an off valve null, a position offset), and on the sim backend with a
simulated clock (reversed polarity, Ctrl-C). ROS-free; a 0.3 m stroke keeps the moves short.

Tolerances: the emulator's ADC step is 30.5 Pa (pressure) and 30.5 µm (position) and its DAC
step 0.31 mV; a mean of readings is within one step of the truth, so pressure offsets are checked
to 100 Pa and the ends to 0.2 mm (the end-stop compression at the 80 N force limit is 8 µm). The
null bisection stops at a 4 mV bracket and each drift sign is taken over 0.13 s, resolving a few
mV with these ADC steps: checked to 20 mV (the nominal null is off by 150 mV).
"""

import socket
import time

import pytest

from pneumatic_cascade.cli import main
from pneumatic_cascade.core.config import ConfigError, config_dir, default_paths, load_config
from pneumatic_cascade.hardware.calibration import (
    CalibrationRefused,
    CalibrationSettings,
    calibrate,
    params_yaml,
    parse_steps,
    write_params,
)
from pneumatic_cascade.hardware.emulator import Emulator
from pneumatic_cascade.hardware.iomap import RegisterMap
from pneumatic_cascade.hardware.modbus import ModbusHardware
from pneumatic_cascade.hardware.sim import SimHardware

MAP = config_dir() / "io_generic16.yaml"
FILES = [*default_paths(), MAP]
SHORT = {
    "cylinder.stroke_m": 0.3,
    "plant.initial_position_m": 0.15,
    "driver.soft_limit_max_m": 0.29,
    "trajectory.center_m": 0.15,
    "trajectory.amplitude_m": 0.1,
    "trajectory.start_m": 0.1,
    "trajectory.goal_m": 0.2,
}
TRUE = {
    "valve.null_voltage_v": 5.15,
    "simulator.pressure1_bias_pa": 3000.0,
    "simulator.pressure2_bias_pa": -2000.0,
    "simulator.position_bias_m": 0.004,
}
NOMINAL_NULL_V = 5.0
DAC_V = 10.0 / 32767


def nominal(**over):
    return load_config(FILES, {**SHORT, **over})


def true_axis(**over):
    return nominal(**{**TRUE, **over})


def client(emu, **over):
    cfg = nominal(
        **{"driver.backend": "modbus_tcp", "driver.port": emu.port, "driver.timeout_s": 0.2}
    )
    hw = ModbusHardware(cfg)
    hw.open()
    return cfg, hw


def vent(emu, hw, seconds=0.6):
    """Supply off and the chambers exhausted (the emulator vents them through the valve)."""
    emu.set_supply(False)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        hw.cycle(5.8)
        time.sleep(0.002)
    hw.write(NOMINAL_NULL_V)


class FakeClock:
    """Simulated time for the sim backend: sleep advances it (the test runs faster than real
    time)."""

    def __init__(self):
        self.t = 0
        self.sleeps = 0

    def now(self):
        return self.t

    def sleep(self, s):
        self.sleeps += 1
        self.t += int(s * 1e9)


def set_supply(hw, cfg, on):
    """The emulator's supply switch, on the sim backend's plant."""
    p = hw.sampler.plant
    p._p_s = p.valve.p_s = cfg.gas.supply_pressure_pa if on else cfg.gas.atmosphere_pressure_pa


# --------------------------------------------------------------------------- emulator
def test_full_procedure_on_the_emulator(tmp_path):
    true = true_axis()
    with Emulator(true, port=0) as emu:
        cfg, hw = client(emu)

        def before(step):
            if step == "pressure-zero":
                vent(emu, hw)
            elif step == "null-polarity":
                emu.set_supply(True)

        res = calibrate(hw, cfg, before_step=before)
        u_end, applied = emu.u_v, emu.sampler.u
        hw.close()
    assert [s.name for s in res.steps] == ["safe-state", "pressure-zero", "null-polarity", "ends"]
    # the axis drifted into the lower end at the nominal null before it came to rest
    assert res.rest_position_m < 0.01
    assert res.pressure1_offset_pa == pytest.approx(3000.0, abs=100.0)
    assert res.pressure2_offset_pa == pytest.approx(-2000.0, abs=100.0)
    assert res.polarity == 1
    assert res.null_voltage_v == pytest.approx(5.15, abs=0.02)
    assert abs(res.residual_drift_m_s) < 2e-3
    assert res.lower_end_m == pytest.approx(0.004, abs=2e-4)
    assert res.upper_end_m == pytest.approx(0.304, abs=2e-4)
    assert res.stroke_m == pytest.approx(0.3, abs=2e-4)
    # valve at the measured null afterwards (one DAC step)
    assert u_end == pytest.approx(res.null_voltage_v, abs=DAC_V)
    assert applied == pytest.approx(res.null_voltage_v, abs=DAC_V)
    # the params file loads after the map and gives the values back
    out = write_params(res, tmp_path / "calibration.yaml")
    text = out.read_text()
    assert text.startswith("# Axis calibration by pneumatic-cascade calibrate")
    assert "ros__parameters" in text and "pressure-zero: p1 at atmosphere" in text
    got = load_config([*FILES, out], SHORT)
    assert got.valve.null_voltage_v == pytest.approx(res.null_voltage_v, abs=1e-5)
    assert got.valve.polarity == 1
    for key, value in res.keys.items():
        sec, name = key.split(".")
        assert getattr(getattr(got, sec), name) == pytest.approx(value, abs=1e-6), key
    # the corrected maps: the ends read 0 and the stroke, the chambers at atmosphere read p_atm
    old, new = RegisterMap(cfg), RegisterMap(got)
    for y_old, want in ((res.lower_end_m, 0.0), (res.upper_end_m, 0.3)):
        raw = old.position.to_raw(y_old)
        assert new.position.to_si(raw) == pytest.approx(want, abs=1e-6)  # 0.1 µm rounding
    atm = cfg.gas.atmosphere_pressure_pa
    for c_old, c_new, off in (
        (old.pressure1, new.pressure1, 3000.0),
        (old.pressure2, new.pressure2, -2000.0),
    ):
        raw = c_old.to_raw(atm + off)  # what the biased sensor reads at atmosphere
        assert c_new.to_si(raw) == pytest.approx(atm, abs=100.0)
    # the corrected config is a valid axis
    assert res.corrected(cfg).valve.polarity == 1


def test_pressure_zero_refuses_with_the_supply_on():
    with Emulator(true_axis(**{"valve.null_voltage_v": NOMINAL_NULL_V}), port=0) as emu:
        cfg, hw = client(emu)
        with pytest.raises(CalibrationRefused) as exc:
            calibrate(hw, cfg, ["pressure-zero"])
        u_end = emu.u_v
        hw.close()
    e = exc.value
    assert e.step == "pressure-zero"
    assert "not vented" in e.reason and "p1 = 4.0" in e.reason and "p2 = 3.9" in e.reason
    assert "\n" not in str(e)
    assert u_end == pytest.approx(NOMINAL_NULL_V, abs=DAC_V)


def test_null_polarity_refuses_with_the_supply_off():
    with Emulator(true_axis(), port=0) as emu:
        cfg, hw = client(emu)
        vent(emu, hw)
        with pytest.raises(CalibrationRefused) as exc:
            calibrate(hw, cfg, ["null-polarity"])
        u_end = emu.u_v
        hw.close()
    assert exc.value.step == "null-polarity"
    assert "no supply pressure" in exc.value.reason and "turn the supply on" in exc.value.reason
    assert u_end == pytest.approx(NOMINAL_NULL_V, abs=DAC_V)


def test_sensor_out_of_range_refuses():
    with Emulator(true_axis(), port=0) as emu:
        cfg, hw = client(emu)
        emu.set_fault("position_out_of_range")
        with pytest.raises(CalibrationRefused) as exc:
            calibrate(hw, cfg, ["ends"])
        u_end = emu.u_v
        hw.close()
    assert exc.value.step == "safe-state"
    assert "io_position reads" in exc.value.reason and "plausible range" in exc.value.reason
    assert u_end == pytest.approx(NOMINAL_NULL_V, abs=DAC_V)


# --------------------------------------------------------------------------- sim backend
@pytest.mark.parametrize("polarity", [1, -1])
def test_null_polarity_and_ends_on_the_sim_backend(polarity):
    clock = FakeClock()
    true = true_axis(**{"valve.polarity": polarity})
    hw = SimHardware(true, clock.now)
    hw.open()
    res = calibrate(hw, nominal(), ["null-polarity", "ends"], clock_ns=clock.now, sleep=clock.sleep)
    assert res.polarity == polarity
    assert res.null_voltage_v == pytest.approx(5.15, abs=0.02)
    assert res.stroke_m == pytest.approx(0.3, abs=2e-4)
    assert hw.sampler.u == pytest.approx(res.null_voltage_v)
    assert clock.t < 20e9  # simulated seconds


def test_pressure_zero_on_the_sim_backend():
    clock = FakeClock()
    true = true_axis()
    hw = SimHardware(true, clock.now)
    hw.open()
    set_supply(hw, true, False)
    for _ in range(300):  # exhaust the chambers through the valve
        clock.sleep(0.002)
        hw.cycle(5.8)
    res = calibrate(hw, nominal(), ["pressure-zero"], clock_ns=clock.now, sleep=clock.sleep)
    assert res.pressure1_offset_pa == pytest.approx(3000.0, abs=1.0)
    assert res.pressure2_offset_pa == pytest.approx(-2000.0, abs=1.0)
    assert "io_position.value_1_m" not in res.keys and "valve.polarity" not in res.keys
    assert "io_pressure1:" in params_yaml(res)


def test_valve_at_null_after_ctrl_c():
    clock = FakeClock()
    true = true_axis(**{"valve.null_voltage_v": NOMINAL_NULL_V})
    hw = SimHardware(true, clock.now)
    hw.open()
    written = []
    write = hw.write
    hw.write = lambda u: (written.append(u), write(u))

    def sleep(s):
        clock.sleep(s)
        if clock.sleeps == 400:  # 1.6 s into the run: inside null-polarity
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        calibrate(hw, nominal(), ["null-polarity"], clock_ns=clock.now, sleep=sleep)
    assert written[-1] == NOMINAL_NULL_V
    clock.sleep(0.01)
    hw.sampler.advance(clock.now(), hw._pend)  # the plant holds what was written last
    assert hw.sampler.u == NOMINAL_NULL_V


def test_bad_settings_and_steps():
    with pytest.raises(ConfigError, match="'force_limit_n' = -1"):
        CalibrationSettings(force_limit_n=-1)
    with pytest.raises(ConfigError, match="unknown step 'zero'"):
        parse_steps("safe-state,zero")
    assert parse_steps("ends,pressure-zero") == ("safe-state", "pressure-zero", "ends")


# --------------------------------------------------------------------------- CLI
def _cli(*extra):
    sets = [a for k, v in SHORT.items() for a in ("--set", f"{k}={v}")]
    return ["calibrate", "--map", str(MAP), *sets, "--no-prompt", *extra]


def test_cli_null_polarity(tmp_path, capsys):
    out = tmp_path / "cal.yaml"
    # watchdog off: u_end is the voltage calibrate leaves written, however long main() takes
    # after its last write to report and write the file
    with Emulator(true_axis(), port=0, watchdog_s=0.0) as emu:
        args = _cli("--steps", "null-polarity", "--out", str(out), "--port", str(emu.port))
        code = main(args)
        u_end = emu.u_v
    text = capsys.readouterr().out
    assert code == 0, text
    assert "null-polarity" in text and "null voltage" in text and f"wrote {out}" in text
    cfg = load_config([*FILES, out], SHORT)
    assert cfg.valve.null_voltage_v == pytest.approx(5.15, abs=0.02)
    assert u_end == pytest.approx(cfg.valve.null_voltage_v, abs=1e-4)


def test_cli_refusal_is_one_line(tmp_path, capsys):
    with Emulator(true_axis(**{"valve.null_voltage_v": NOMINAL_NULL_V}), port=0) as emu:
        args = _cli("--steps", "pressure-zero", "--out", str(tmp_path / "x.yaml"))
        code = main([*args, "--host", "127.0.0.1", "--port", str(emu.port)])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith("pneumatic-cascade: error: calibrate: pressure-zero: the chambers")
    assert "\n" not in err
    assert not (tmp_path / "x.yaml").exists()


def test_cli_unreachable_device_and_missing_serial_port(tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = str(tmp_path / "x.yaml")
    assert main(_cli("--out", out, "--port", str(port), "--set", "driver.timeout_s=0.2")) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("pneumatic-cascade: error: calibrate: cannot open the I/O device")
    assert f"127.0.0.1:{port}" in err and "\n" not in err
    rtu = ["--set", "driver.backend=modbus_rtu", "--set", "driver.serial_port=/dev/nope0"]
    assert main(_cli("--out", out, *rtu)) == 2
    err = capsys.readouterr().err.strip()
    assert "serial port '/dev/nope0' does not exist" in err and "\n" not in err
    assert (
        main(_cli("--out", out, "--set", "driver.backend=sim", "--steps", "safe-state,zeros")) == 2
    )
    assert "unknown step 'zeros'" in capsys.readouterr().err
