"""A device that stops answering mid-motion, with real processes: ``up --hardware modbus`` runs the
paper scenario on the emulated I/O module, the module is stopped (SIGSTOP) for 200 ms while the
valve driver's transaction waits for its reply (``driver.timeout_s`` 0.5 s, so no I/O fault), and
an e-stop is called from this process meanwhile. The executor of the one process that also runs
the controller, the trajectory and the recorder must not wait on the blocked cycle: the e-stop
service answers at once, the controller's timer keeps its period, and the null is the first
thing the driver writes once the device answers (the run then ends latched: exit 3)."""

from __future__ import annotations

import os
import re
import signal
import sys
import time

import pytest
from ros_helpers import Listener, Proc, new_domain_id, ros_env

STALL_S = 0.2
pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _statuses(bag, node: str, after_ns: int = 0, until_ns: int = 2**63):
    """The ``{key: value}`` of each DiagnosticStatus of ``node`` logged in (after, until]."""
    out = []
    for _t, log_ns, _p, msg in bag.iter_messages(topics=["/diagnostics"], decode=True):
        for st in msg.status:
            if st.name == node and after_ns < log_ns <= until_ns:
                out.append({kv.key: kv.value for kv in st.values})
    return out


def _max(statuses, key: str) -> float:
    vals = [float(s[key]) for s in statuses if s.get(key, "nan") not in ("nan", "-")]
    return max(vals) if vals else float("nan")


def test_a_device_blocked_for_200_ms_stalls_neither_the_executor_nor_the_estop(tmp_path):
    from std_srvs.srv import Trigger

    bag = tmp_path / "bag"
    dom = new_domain_id()
    cmd = [sys.executable, "-m", "pneumatic_cascade.cli", "up", "--hardware", "modbus"]
    cmd += ["--duration", "6", "--bag", str(bag), "--summary"]
    cmd += ["--set", "driver.timeout_s=0.5", "--set", "controller.max_following_error_m=0"]
    up = Proc(cmd, ros_env(dom), prefix="up-stall-")
    lis = None
    try:
        emu = int(up.wait_for(r"started emulator \(pid (\d+)\)").group(1))
        up.wait_for(r"running for 6 s", timeout=90)
        lis = Listener(dom)
        estop = lis.node.create_client(Trigger, "/valve_driver/estop")
        assert estop.wait_for_service(timeout_sec=20)
        time.sleep(1.5)  # mid-motion
        os.kill(emu, signal.SIGSTOP)
        t_stop, wall_stop = time.monotonic(), time.time_ns()
        try:
            time.sleep(0.05)  # the driver's transaction now waits on the stopped device
            t0 = time.monotonic()
            res = lis.call(estop.call_async(Trigger.Request()), timeout=10)
            took = time.monotonic() - t0
            blocked = time.monotonic() - t_stop
        finally:
            time.sleep(max(0.0, STALL_S - (time.monotonic() - t_stop)))
            os.kill(emu, signal.SIGCONT)
        print(f"e-stop answered in {took * 1e3:.1f} ms with the device blocked {STALL_S:g} s")
        assert res.success and "latched" in res.message
        assert blocked < STALL_S, "the e-stop answer came only after the device answered"
        rc = up.p.wait(60)
    finally:
        if lis is not None:
            lis.close()
        up.kill()
    out = up.output()
    assert rc == 3, out  # the run ended latched by the e-stop
    assert re.search(r"valve_driver fault latched \(estop\)", out), out

    from pneumatic_cascade.bag import open_bag

    b = open_bag(bag)
    drv = _statuses(b, "valve_driver")
    # the controller's windows (1 s each) that hold the stall
    ctl = _statuses(b, "cascade_controller", wall_stop, wall_stop + 2_100_000_000)
    assert ctl
    cycle_max = _max(drv, "tick_period_max_ms")
    timer_max = _max(ctl, "timer_period_max_ms")
    latency = float(drv[-1]["estop_latency_ms"])
    print(f"driver cycle max {cycle_max:.1f} ms; controller timer max {timer_max:.1f} ms; ")
    print(f"e-stop request -> null written {latency:.1f} ms")
    assert cycle_max >= 0.75 * STALL_S * 1e3, "the device was not blocked: test premise"
    assert timer_max < 0.25 * STALL_S * 1e3, "the executor waited on the blocked cycle"
    assert latency < STALL_S * 1e3 + 50.0
    assert drv[-1]["fault"] == "estop" and drv[-1]["valve_written_v"] == "5"
