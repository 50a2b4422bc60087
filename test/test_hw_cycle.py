"""The valve driver's hand-offs between the executor and its I/O cycle, ROS-free
(:class:`~pneumatic_cascade.hardware.driver.OperatorRequests`,
:class:`~pneumatic_cascade.core.handoff.CycleLink`): a cycle whose I/O blocks for 200 ms keeps
neither an operator request nor a snapshot request waiting, the e-stop's null is the first write
after the blocked one, and requests queued behind each other are answered and applied in order."""

from __future__ import annotations

import threading
import time

from pneumatic_cascade.core.config import AxisConfig
from pneumatic_cascade.core.handoff import CycleLink, DeferredLog
from pneumatic_cascade.hardware import driver as D
from pneumatic_cascade.runtime.steady_loop import SteadyLoop

NULL = 5.0
STALL_S = 0.2


class BlockingDevice:
    """A device whose cycle blocks for :data:`STALL_S` once ``stall`` is set (a reply that takes
    200 ms); writes recorded with their steady times."""

    description = "blocking"

    def __init__(self):
        self.written = []  # (steady ns, U)
        self.stall = threading.Event()
        self.stalling = threading.Event()
        self.acquired_ns = 0

    def open(self):
        pass

    def write(self, u):
        self.written.append((time.monotonic_ns(), u))

    def cycle(self, u):
        self.write(u)
        if self.stall.is_set():
            self.stall.clear()
            self.stalling.set()
            time.sleep(STALL_S)
            self.stalling.clear()
        self.acquired_ns = time.monotonic_ns()
        return 0.5, 4e5, 4e5

    def close(self):
        pass

    def health(self):
        return {}


class Rig:
    """A DriverCore on the blocking device, cycled at 1 kHz by its own thread as the node does:
    requests drained first, the view published and a snapshot offered last."""

    def __init__(self):
        self.hw = BlockingDevice()
        self.core = D.DriverCore(AxisConfig(), self.hw, time.monotonic_ns)
        assert self.core.connect()
        self.link = CycleLink()
        self.log = DeferredLog()
        self.req = D.OperatorRequests(self.link, self.log, time.monotonic_ns)
        self.req.reset(self.core)
        self.link.running = True
        self.loop = SteadyLoop(0.001, self._tick, name="test_cycle", run_late=True)

    def _tick(self):
        self.link.drain()
        self.core.cycle(time.monotonic_ns())
        self.req.publish_view(self.core)
        self.link.offer(lambda: self.core.cycles)

    def wait(self, cond, timeout=5.0):
        end = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < end, "timed out"
            time.sleep(0.001)

    def request(self, kind):
        t0 = time.perf_counter()
        out = self.req.request(self.core, kind, True)
        return out, time.perf_counter() - t0

    def close(self):
        self.loop.join()
        self.link.running = False
        self.link.drain()


def test_requests_never_wait_on_a_blocked_cycle():
    rig = Rig()
    try:
        rig.wait(lambda: rig.core.sample is not None)
        (ok, msg), _took = rig.request(D.ENABLE)
        assert ok and "enabled" in msg
        rig.wait(lambda: rig.core.enabled)
        rig.hw.stall.set()
        rig.wait(rig.hw.stalling.is_set)
        (ok, msg), took = rig.request(D.ESTOP)
        assert ok and "latched" in msg
        t_call = time.monotonic_ns()
        rig.link.want_snapshot()
        # the answers come while the cycle is blocked (the old lock made them wait ~200 ms)
        assert took < 0.05 and rig.hw.stalling.is_set()
        assert rig.link.take_snapshot() is None  # built by the cycle, once it runs again
        rig.wait(lambda: rig.core.fault == D.ESTOP)
        after = [(t, u) for t, u in rig.hw.written if t > t_call]
        assert after and after[0][1] == NULL  # the first write after the blocked cycle: null
        assert rig.req.estop_latency_ms < STALL_S * 1e3 + 50
        rig.wait(lambda: rig.link.take_snapshot() is not None)
    finally:
        rig.close()


def test_queued_requests_are_answered_on_the_predicted_state_and_applied_in_order():
    rig = Rig()
    try:
        rig.wait(lambda: rig.core.sample is not None)
        rig.hw.stall.set()
        rig.wait(rig.hw.stalling.is_set)
        # all made while the cycle is blocked: each answer sees the ones before it
        assert rig.request(D.ESTOP)[0][0]
        (ok, msg), _ = rig.request(D.ENABLE)
        assert not ok and "reset first" in msg  # the queued e-stop latches first
        assert rig.request(D.RESET)[0][0]
        (ok, msg), _ = rig.request(D.ENABLE)
        assert ok and msg.startswith("enabled")
        assert rig.hw.stalling.is_set()
        rig.wait(lambda: rig.core.enabled)
        assert rig.core.fault == ""
        # reset queued before an e-stop: the e-stop stays latched
        rig.hw.stall.set()
        rig.wait(rig.hw.stalling.is_set)
        assert rig.request(D.RESET)[0][0]
        assert rig.request(D.ESTOP)[0][0]
        rig.wait(lambda: rig.core.fault == D.ESTOP)
        time.sleep(0.01)
        assert rig.core.fault == D.ESTOP and not rig.core.enabled
    finally:
        rig.close()


def test_a_request_the_cycle_refuses_after_the_answer_is_logged():
    """A fault the cycle latches between the answer and the application wins: logged, null."""
    rig = Rig()
    try:
        rig.wait(lambda: rig.core.sample is not None)
        rig.hw.stall.set()
        rig.wait(rig.hw.stalling.is_set)
        rig.link.post(lambda: rig.core.latch("sensor_frozen", "test fault"))  # the cycle's own
        assert rig.request(D.ENABLE)[0][0]  # the published view has no fault yet
        rig.wait(lambda: rig.req._applied > 0)
        lines = []

        class Sink:
            def info(self, text):
                lines.append(text)

            warning = error = info

        rig.log.flush(Sink())
        assert any("enable refused at the I/O cycle" in t and "reset first" in t for t in lines)
        assert not rig.core.enabled and rig.hw.written[-1][1] == NULL
    finally:
        rig.close()


def test_decide_is_the_one_rule():
    v = D.OperatorView("", "", True, True, False, "")
    ok, msg, after = D.decide(v, D.ENABLE, False)
    assert not ok and "not active" in msg and after == v
    ok, _msg, after = D.decide(v, D.ENABLE, True)
    assert ok and after.enabled
    ok, _msg, after = D.decide(after, D.ESTOP, True)
    assert ok and after.fault == D.ESTOP and not after.enabled
    ok, msg, _ = D.decide(after, D.ENABLE, True)
    assert not ok and "reset first" in msg
    lost = v._replace(fault=D.CONNECTION_LOST, connected=False, last_error="refused")
    ok, msg, _ = D.decide(lost, D.RESET, True)
    assert not ok and "still not connected (refused)" in msg
    ok, msg, _ = D.decide(v._replace(has_sample=False), D.ENABLE, True)
    assert not ok and "no sensor sample" in msg


def test_handoff_docstring_examples():
    import doctest

    from pneumatic_cascade.core import handoff

    assert doctest.testmod(handoff).failed == 0
