"""The valve driver on the emulated Modbus I/O module, in real processes: the faults a real I/O
link has, each latched and named at ERROR in ``/diagnostics`` with the valve at null within one
``simulator.command_timeout_s`` (read back from the emulated device's applied output); e-stop
latency at the device; null on SIGTERM; reconnect without re-energising.

The emulator runs as ``pneumatic-cascade emulate`` in its own process; faults are injected and the
applied valve voltage is read through its control registers (pneumatic_cascade.hardware.emulator).
Its output watchdog is 30 ms here: a device's own watchdog must lie below the command timeout
(50 ms) for a device that stops answering to reach null within it.
"""

from __future__ import annotations

import re
import signal
import sys
import time

import pytest
from ros_helpers import CONFIG, DEFAULT_PARAM_FILES, Proc, ros_env, start_driven_axis

from pneumatic_cascade.bag.cdr import read_joint_state
from pneumatic_cascade.core import topics as T
from pneumatic_cascade.hardware.emulator import (
    CONTROL_ADDRESS,
    CONTROL_FAULT,
    CONTROL_OUTPUT,
    FAULTS,
)

pytestmark = pytest.mark.ros
DRIVER = "valve_driver"
NULL_V = 5.0
TIMEOUT_S = 0.05  # simulator.command_timeout_s in config/axis.yaml
MAP = CONFIG / "io_generic16.yaml"
FILES = tuple(DEFAULT_PARAM_FILES) + (MAP,)


class Device:
    """``pneumatic-cascade emulate`` in its own process plus a Modbus client on its control
    registers (fault injection, the applied output)."""

    def __init__(self, domain_id: int, port: int = 0, watchdog_s: float = 0.03):
        argv = [sys.executable, "-m", "pneumatic_cascade.cli", "emulate", "--map", str(MAP)]
        argv += ["--port", str(port), "--watchdog", str(watchdog_s)]
        self.proc = Proc(argv, ros_env(domain_id), prefix="emulator-")
        m = self.proc.wait_for(r"listening on 127\.0\.0\.1:(\d+)", timeout=30)
        self.port = int(m.group(1))
        from pymodbus.client import ModbusTcpClient

        self.client = ModbusTcpClient("127.0.0.1", port=self.port, timeout=1.0, retries=1)
        assert self.client.connect()

    def fault(self, name: str) -> None:
        r = self.client.write_register(CONTROL_ADDRESS + CONTROL_FAULT, FAULTS.index(name))
        assert not r.isError(), r

    def output_v(self) -> float:
        r = self.client.read_holding_registers(CONTROL_ADDRESS + CONTROL_OUTPUT, count=1)
        assert not r.isError(), r
        return r.registers[0] * 1e-3

    def wait_null(self, since: float, timeout: float = 2.0) -> float:
        """Seconds from ``since`` until the applied output reads null (polled every ~1 ms)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if abs(self.output_v() - NULL_V) < 1e-3:
                return time.monotonic() - since
            time.sleep(0.0005)
        raise AssertionError(f"valve output not at null within {timeout} s: {self.output_v()} V")

    def close(self) -> None:
        self.client.close()
        self.proc.kill()


@pytest.fixture
def device(rig):
    d = Device(rig.domain_id)
    yield d
    d.close()


def start_axis(rig, device, **params):
    p = {"driver.backend": "modbus_tcp", "driver.port": device.port, **params}
    return start_driven_axis(rig, p, param_files=FILES)


def wait_fault(lis, code: str, since: float, timeout: float = 10.0):
    vals, st = lis.wait_diag(DRIVER, lambda v, s: v.get("fault") == code, timeout, since=since)
    assert st.level == b"\x02", (st.level, st.message)
    assert "fault latched" in st.message
    assert vals["output"] == "fault"
    return vals, st


@pytest.mark.parametrize(
    "fault,code",
    [
        ("mute", "io_timeout"),
        ("exception", "io_exception"),
        ("garbage", "io_garbage"),
        ("position_out_of_range", "sensor_out_of_range"),
        ("freeze", "sensor_frozen"),
    ],
)
def test_device_fault_nulls_the_valve_and_is_named(rig, device, fault, code):
    if fault == "freeze":
        rig.listener.subscribe(T.JOINT_STATES, parse=read_joint_state)
    start_axis(rig, device)
    if fault == "freeze":
        # frozen registers matter once the reference moves the axis; frozen mid-stroke, where the
        # law's rate-limited pressure loop opens the valve past driver.open_threshold_v (near a
        # stroke end its opening stays below it: not detected, README's fault table)
        time.sleep(3.0)

        def mid_stroke():
            last = rig.listener.latest("joint_states")  # (received, (stamp, n, y, ...))
            return last is not None and 0.35 < last[1][2] < 0.65

        rig.listener.wait_for(mid_stroke, 20, "the axis mid-stroke")
    t0 = time.monotonic()
    device.fault(fault)
    if fault == "freeze":  # detected once the controller opens the valve on the frozen position
        wait_fault(rig.listener, code, t0, timeout=30.0)
        t0 = time.monotonic()
    took = device.wait_null(t0)
    assert took < TIMEOUT_S, f"{fault}: valve at null after {took * 1e3:.1f} ms"
    vals, st = wait_fault(rig.listener, code, t0)
    print(f"{fault}: valve at null after {took * 1e3:.1f} ms; {st.message}")


def test_estop_while_moving_nulls_the_valve_at_the_device(rig, device):
    from std_srvs.srv import Trigger

    start_axis(rig, device)
    lis = rig.listener
    cli = lis.node.create_client(Trigger, f"/{DRIVER}/estop")
    assert cli.wait_for_service(timeout_sec=10)
    end = time.monotonic() + 5.0
    while abs(device.output_v() - NULL_V) < 0.01:  # moving: the valve away from null
        assert time.monotonic() < end, "the valve never left the null"
        time.sleep(0.001)
    t0 = time.monotonic()
    res = lis.call(cli.call_async(Trigger.Request()), timeout=5)
    t_reply = time.monotonic() - t0
    took = device.wait_null(t0)
    assert res.success and "latched" in res.message
    vals, _st = wait_fault(lis, "estop", t0)
    node_ms = float(vals["estop_latency_ms"])
    print(
        f"e-stop: valve at null at the device {took * 1e3:.2f} ms after the call "
        f"(reply after {t_reply * 1e3:.2f} ms; in the node {node_ms:.3f} ms)"
    )
    # the latency is a measurement (the service's DDS round trip stretches on a loaded machine,
    # docs/performance.md); the test holds the function: null at the device, from the service
    assert took < 1.0 and node_ms < 1e3


def test_killed_device_is_a_fault_and_its_return_does_not_re_energise(rig, device):
    from std_srvs.srv import SetBool, Trigger

    start_axis(rig, device, **{"driver.reconnect_period_s": 0.2})
    lis = rig.listener
    port = device.port
    device.close()  # kill -9 of the emulated module mid-run
    t0 = time.monotonic()
    vals, st = wait_fault(lis, "connection_lost", t0)
    assert vals["connected"] == "false"
    back = Device(rig.domain_id, port=port)
    try:
        vals, st = lis.wait_diag(
            DRIVER, lambda v, s: v["connected"] == "true", timeout=10, since=time.monotonic()
        )
        assert vals["output"] == "fault" and float(vals["valve_written_v"]) == NULL_V
        time.sleep(0.3)
        assert abs(back.output_v() - NULL_V) < 1e-3  # reconnected: still at null
        enable = lis.node.create_client(SetBool, f"/{DRIVER}/enable")
        reset = lis.node.create_client(Trigger, f"/{DRIVER}/reset")
        assert enable.wait_for_service(timeout_sec=10) and reset.wait_for_service(timeout_sec=10)
        r = lis.call(enable.call_async(SetBool.Request(data=True)))
        assert not r.success and "reset first" in r.message
        assert lis.call(reset.call_async(Trigger.Request())).success
        vals, _ = lis.wait_diag(DRIVER, lambda v, s: v["output"] == "disabled", timeout=5)
        time.sleep(0.3)
        assert abs(back.output_v() - NULL_V) < 1e-3  # reset alone does not energise
        assert lis.call(enable.call_async(SetBool.Request(data=True))).success
        lis.wait_diag(DRIVER, lambda v, s: v["output"] == "enabled", timeout=5)
    finally:
        back.close()


def test_sigterm_writes_null_before_the_driver_exits(rig):
    device = Device(rig.domain_id, watchdog_s=0.0)  # only the driver can null the output
    try:
        drv = start_axis(rig, device)
        assert drv.stop(signal.SIGTERM) == 0
        assert abs(device.output_v() - NULL_V) < 1e-3
    finally:
        device.close()


def test_unreachable_device_is_one_line_and_exit_2(rig):
    drv = rig.start(
        DRIVER,
        {"driver.backend": "modbus_tcp", "driver.port": 1, "driver.timeout_s": 0.2},
        param_files=FILES,
    )
    assert drv.wait(30) == 2
    errors = [ln for ln in drv.output().splitlines() if "ERROR" in ln]
    assert errors and re.search(r"cannot connect to 127\.0\.0\.1:1", errors[-1])
    assert "Traceback" not in drv.output()
