"""Helpers for the node tests: a private ROS domain on loopback, node processes, a listener node.

Every test gets its own ``ROS_DOMAIN_ID`` (:func:`new_domain_id`: one of :data:`DOMAIN_IDS`, held by
a file lock, so no other test of the run and no test run in parallel on the same host has it) and
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, so no DDS traffic leaves loopback and parallel runs do
not cross-talk (:func:`ros_env`: the environment of a started process). Nodes run as real processes
(``sys.executable -m pneumatic_cascade.nodes.<name>``); the test side is one rclpy node in its own
context, spun by an EventsExecutor in a background thread. Waiting is always for a condition with a
timeout, never a fixed sleep.
"""

from __future__ import annotations

import fcntl
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict, deque
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

REPO = Path(__file__).resolve().parent.parent
CONFIG = REPO / "config"
DEFAULT_PARAM_FILES = (CONFIG / "axis.yaml", CONFIG / "controller.yaml", CONFIG / "trajectory.yaml")

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

# ------------------------------------------------------------------------------- ROS domains
#: The test domains: 101..232, apart from ``pneumatic-cascade up``'s own default (1 + pid % 100,
#: runner.default_domain_id), so a system started on the same host without a domain meets no test;
#: 232 is the largest id of the DDS port mapping.
DOMAIN_IDS = tuple(range(101, 233))
#: An id is taken by holding an flock on its file: test runs in parallel on the same host (CI
#: jobs, two terminals) never hold the same id, and the kernel drops the lock of a process that
#: ended (a killed run leaves nothing taken).
DOMAIN_LOCK_DIR = Path(
    os.environ.get("PNEUMATIC_CASCADE_DOMAIN_LOCKS")
    or Path(tempfile.gettempdir()) / "pneumatic_cascade-ros-domains"
)

_held: Dict[int, int] = {}  # domain id -> fd of its lock file, in this process
_taken_by_test: List[int] = []  # ids of new_domain_id() not yet given back (release_test_domains)
_cursor = [os.getpid() % len(DOMAIN_IDS)]
_session: List[int] = []


def _try_take(domain: int) -> bool:
    if domain in _held:
        return False
    if not DOMAIN_LOCK_DIR.is_dir():
        DOMAIN_LOCK_DIR.mkdir(parents=True, exist_ok=True)
        try:
            DOMAIN_LOCK_DIR.chmod(0o1777)  # shared by every user's runs, like /tmp
        except OSError:
            pass
    try:
        fd = os.open(DOMAIN_LOCK_DIR / f"{domain}.lock", os.O_RDONLY | os.O_CREAT, 0o644)
    except OSError:  # another user's file we may not read
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:  # held by another process (or by this one)
        os.close(fd)
        return False
    _held[domain] = fd
    return True


def _take() -> int:
    n = len(DOMAIN_IDS)
    for step in range(n):
        i = (_cursor[0] + step) % n
        if _try_take(DOMAIN_IDS[i]):
            _cursor[0] = (i + 1) % n  # onwards: the next test gets the next free id
            return DOMAIN_IDS[i]
    raise RuntimeError(
        f"no free ROS domain id in {DOMAIN_IDS[0]}..{DOMAIN_IDS[-1]} "
        f"(all locked in {DOMAIN_LOCK_DIR})"
    )


def new_domain_id() -> int:
    """A ROS domain of its own for (a part of) one test.

    Distinct from every id another process holds (parallel test runs) and, within this run, from
    the ids of the tests before it (the ids are taken in turn from a per-run start; one comes back
    only after all of :data:`DOMAIN_IDS` were used). Held until the end of the test
    (conftest.py calls :func:`release_test_domains` after its teardown)."""
    d = _take()
    _taken_by_test.append(d)
    return d


def release_test_domains() -> None:
    """Give back the ids :func:`new_domain_id` handed out since the last call (other runs may take
    them; this run moves on to the next ids)."""
    while _taken_by_test:
        fd = _held.pop(_taken_by_test.pop(), None)
        if fd is not None:
            os.close(fd)


def session_domain_id() -> int:
    """The run's own domain, held for the whole run: conftest.py puts it in ``$ROS_DOMAIN_ID``, so
    a process a test starts without a domain of its own still meets no other run."""
    if not _session:
        _session.append(_take())
    return _session[0]


def ros_env(domain_id: int) -> Dict[str, str]:
    """The environment of a process started by a test: ``os.environ`` with the domain,
    ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, unbuffered Python and uncoloured ROS logs."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain_id)
    extra = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + extra)
    env.setdefault("PYTHONUNBUFFERED", "1")
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    return env


# ------------------------------------------------------------------------------- processes
class Proc:
    """A process (any command line) with its output in a temporary file, in its own session."""

    def __init__(self, argv, env, cwd=REPO, prefix: str = "proc-"):
        self.log = tempfile.NamedTemporaryFile(prefix=prefix, suffix=".log", delete=False)
        self.p = subprocess.Popen(
            argv,
            env=env,
            cwd=str(cwd),
            stdout=self.log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )

    def output(self) -> str:
        return Path(self.log.name).read_text(errors="replace")

    def wait_for(self, pattern: str, timeout: float = 60.0) -> re.Match:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = re.search(pattern, self.output())
            if m:
                return m
            if self.p.poll() is not None:
                m = re.search(pattern, self.output())
                if m:
                    return m
                raise AssertionError(
                    f"process exited ({self.p.returncode}) before {pattern!r}:\n{self.output()}"
                )
            time.sleep(0.05)
        raise AssertionError(f"timeout waiting for {pattern!r}:\n{self.output()}")

    def stop(self, sig=signal.SIGINT, timeout: float = 20.0) -> int:
        if self.p.poll() is None:
            self.p.send_signal(sig)
        try:
            return self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait(5)
            raise AssertionError(f"no exit within {timeout} s after {sig!r}:\n{self.output()}")

    def kill(self):
        if self.p.poll() is None:
            os.killpg(self.p.pid, signal.SIGKILL)
            self.p.wait(5)


class NodeProcess:
    """One node in its own process; output goes to a log file (read with :meth:`output`)."""

    def __init__(
        self,
        name: str,
        domain_id: int,
        params: Optional[Dict[str, object]] = None,
        param_files: Sequence[Path] = DEFAULT_PARAM_FILES,
        extra_args: Sequence[str] = (),
    ):
        self.name = name
        cmd = [sys.executable, "-m", f"pneumatic_cascade.nodes.{name}", "--ros-args"]
        for f in param_files:
            cmd += ["--params-file", str(f)]
        for k, v in (params or {}).items():
            cmd += ["-p", f"{k}:={_ros_value(v)}"]
        cmd += list(extra_args)
        self.cmd = cmd
        self.log = tempfile.NamedTemporaryFile(prefix=f"{name}-", suffix=".log", delete=False)
        self.proc = subprocess.Popen(
            cmd,
            cwd=str(REPO),
            env=ros_env(domain_id),
            stdout=self.log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        self.log.flush()
        return Path(self.log.name).read_text(errors="replace")

    def send(self, sig) -> None:
        if self.alive():
            self.proc.send_signal(sig)

    def stop(self, sig=signal.SIGINT, timeout: float = 15.0) -> int:
        """Send ``sig`` and wait; kill -9 after ``timeout``. Returns the exit code."""
        if self.alive():
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        return self.proc.returncode

    def kill9(self) -> None:
        if self.alive():
            self.proc.kill()
            self.proc.wait(5.0)

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout)

    def cpu_seconds(self) -> float:
        """utime + stime of the process so far (from /proc/<pid>/stat)."""
        fields = Path(f"/proc/{self.pid}/stat").read_text().rsplit(")", 1)[1].split()
        tck = os.sysconf("SC_CLK_TCK")
        return (int(fields[11]) + int(fields[12])) / tck


def _ros_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return str(v)


class Listener:
    """A test-side node: subscriptions that record messages, publishers, parameter clients."""

    def __init__(self, domain_id: int, name: str = "test_listener"):
        import rclpy
        from rclpy.context import Context
        from rclpy.experimental.events_executor import EventsExecutor
        from rclpy.node import Node
        from rclpy.task import Future

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = Node(name, context=self.context)
        # EventsExecutor: a fraction of the SingleThreadedExecutor's CPU for 1 kHz streams, so
        # the test process disturbs the nodes' timing less; spun with a stop Future (its
        # spin() without a timeout dispatches nothing, see pneumatic_cascade.runtime.process)
        self.executor = EventsExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = Future()
        self._lock = threading.Lock()
        self.msgs: Dict[str, deque] = defaultdict(lambda: deque(maxlen=20000))
        self.counts: Dict[str, int] = defaultdict(int)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        try:
            while not self._stop.done() and self.context.ok():
                self.executor.spin_until_future_complete(self._stop, timeout_sec=1.0)
        except Exception:  # noqa: BLE001 - test teardown (ExternalShutdownException, ...)
            pass

    # recording ---------------------------------------------------------------------------
    def subscribe(self, topic, key: Optional[str] = None, parse: Optional[Callable] = None):
        """Record every message of ``topic`` (a pneumatic_cascade.core.topics.Topic) as
        (t_recv, msg).

        With ``parse`` the subscription is raw and ``parse(cdr_bytes)`` is recorded instead of
        the message (cheap enough for a 1 kHz stream in this Python process)."""
        from pneumatic_cascade.core.topics import qos_profile

        key = key or topic.name
        cls = message_class(topic)

        def cb(msg, key=key):
            if parse is not None:
                msg = parse(msg)
            with self._lock:
                self.msgs[key].append((time.monotonic(), msg))
                self.counts[key] += 1

        return self.node.create_subscription(
            cls, topic.name, cb, qos_profile(topic), raw=parse is not None
        )

    def latest(self, key: str):
        with self._lock:
            q = self.msgs.get(key)
            return q[-1] if q else None

    def since(self, key: str, t: float) -> List:
        with self._lock:
            return [m for (tr, m) in self.msgs.get(key, ()) if tr >= t]

    def wait_for(self, predicate: Callable[[], object], timeout: float, what: str = "condition"):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            r = predicate()
            if r:
                return r
            time.sleep(0.02)
        raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")

    def wait_count(self, key: str, n: int = 1, timeout: float = 15.0) -> None:
        start = self.counts[key]
        self.wait_for(lambda: self.counts[key] >= start + n, timeout, f"{n} message(s) on {key}")

    # diagnostics -------------------------------------------------------------------------
    def diag(self, node_name: str, since: float = 0.0):
        """Newest DiagnosticStatus of ``node_name`` received at or after ``since`` (or None)."""
        with self._lock:
            items = list(self.msgs.get("/diagnostics", ()))
        for tr, arr in reversed(items):
            if tr < since:
                break
            for st in arr.status:
                if st.name == node_name:
                    return st
        return None

    def wait_diag(
        self,
        node_name: str,
        predicate: Callable[[dict, object], bool] = lambda v, s: True,
        timeout: float = 15.0,
        since: Optional[float] = None,
    ):
        """Wait for a diagnostics status of ``node_name`` (after ``since``) satisfying ``predicate``
        (called with the key/value dict and the status); returns (values, status). A STALE status
        without values ("real-time cycle stalled": the executor found no snapshot of the cycle)
        is passed over: it says only that the cycle is late, and has no keys to judge."""
        since = time.monotonic() if since is None else since
        found = {}

        def check():
            with self._lock:
                items = [(tr, a) for tr, a in self.msgs.get("/diagnostics", ()) if tr >= since]
            for _tr, arr in items:
                for st in arr.status:
                    if st.name == node_name:
                        if not st.values and st.level == b"\x03":
                            continue
                        vals = {kv.key: kv.value for kv in st.values}
                        if predicate(vals, st):
                            found["r"] = (vals, st)
                            return True
            return False

        self.wait_for(check, timeout, f"diagnostics of {node_name}")
        return found["r"]

    # graph -------------------------------------------------------------------------------
    def wait_publishers(self, topic_name: str, n: int = 1, timeout: float = 15.0) -> None:
        self.wait_for(
            lambda: self.node.count_publishers(topic_name) >= n,
            timeout,
            f"{n} publisher(s) on {topic_name}",
        )

    def wait_subscribers(self, topic_name: str, n: int = 1, timeout: float = 15.0) -> None:
        self.wait_for(
            lambda: self.node.count_subscribers(topic_name) >= n,
            timeout,
            f"{n} subscriber(s) on {topic_name}",
        )

    # parameters --------------------------------------------------------------------------
    def param_client(self, node_name: str):
        from rclpy.parameter_client import AsyncParameterClient

        return AsyncParameterClient(self.node, node_name)

    def call(self, future, timeout: float = 30.0):
        deadline = time.monotonic() + timeout
        while not future.done():
            if time.monotonic() > deadline:
                raise AssertionError("service call timed out")
            time.sleep(0.01)
        return future.result()

    def close(self) -> None:
        self._stop.set_result(True)
        self._thread.join(5.0)
        try:
            self.node.destroy_node()
        except Exception:  # noqa: BLE001
            pass
        self.context.try_shutdown()
        self._thread.join(3.0)


def message_class(topic):
    """The rclpy message class of a topics.Topic (``pkg/msg/Type``)."""
    import importlib

    pkg, _, name = topic.msg_type.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def diag_float(values: dict, key: str) -> float:
    return float(values[key])


class Rig:
    """One test's ROS world: a private domain, a listener node and the node processes started.

    ``close()`` stops every process still running (SIGINT, then kill -9) and returns their exit
    codes; it also prints the tail of each node's log, which pytest shows for a failing test.
    """

    def __init__(self):
        self.domain_id = new_domain_id()
        self.listener = Listener(self.domain_id)
        self.procs: List[NodeProcess] = []

    def start(self, name: str, params: Optional[Dict[str, object]] = None, **kw) -> NodeProcess:
        p = NodeProcess(name, self.domain_id, params=params, **kw)
        self.procs.append(p)
        return p

    def close(self) -> Dict[str, int]:
        codes = {}
        for p in self.procs:
            codes[p.name] = p.stop(signal.SIGINT)
        for p in self.procs:
            out = p.output()
            print(f"----- {p.name} (pid {p.pid}, exit {p.proc.returncode}) -----")
            print(out[-4000:])
        self.listener.close()
        return codes


def process_alive(pid: int) -> bool:
    """True for a live process (a zombie, exited but not yet reaped by its new parent, is dead)."""
    try:
        os.kill(pid, 0)
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (ProcessLookupError, FileNotFoundError):
        return False
    return state != "Z"


def group_alive(pgid: int) -> bool:
    """True while any process of the process group ``pgid`` exists."""
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def start_driven_axis(rig, params=None, param_files=DEFAULT_PARAM_FILES, timeout=40.0):
    """valve_driver (enabled on start), controller and trajectory in their own processes; returns
    the driver's NodeProcess once its output is enabled and off the null (the axis moving)."""
    from pneumatic_cascade.core import topics as T

    null_v = 5.0  # valve.null_voltage_v in config/axis.yaml
    lis = rig.listener
    lis.subscribe(T.DIAGNOSTICS)
    drv = rig.start(
        "valve_driver", {"driver.enable_on_start": True, **(params or {})}, param_files=param_files
    )
    rig.start("cascade_controller")
    rig.start("trajectory_generator")
    lis.wait_diag(
        "valve_driver",
        lambda v, s: (
            v.get("output") == "enabled" and abs(float(v["valve_written_v"]) - null_v) > 0.05
        ),
        timeout=timeout,
    )
    return drv
