"""``pneumatic-cascade up``: the four ROS nodes of one axis, and a bag.

By default the four nodes run in one process (``nodes/axis_container.py``), so a participant
joining the domain cannot stall the loop (docs/decisions/composed-default.md); ``--no-composed``
runs four OS processes. ``up`` validates the configuration (``--config``, ``--set
section.key=value``, ``--mass``; a mistake is a one-line error, exit 2, before any process
starts), starts the nodes in :data:`NODES` order (docs/decisions/start-order.md) with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and one ``ROS_DOMAIN_ID`` (``--domain-id``, else
``$ROS_DOMAIN_ID``, else ``1 + pid % 100``), forwards their output prefixed ``[name]``, runs for
``--duration`` s once the controller reports "controller running", stops them in
:data:`STOP_ORDER` (SIGINT, SIGTERM, SIGKILL; children get SIGTERM through ``PR_SET_PDEATHSIG``
if the runner dies) and prints the bag (``--bag``, default ``runs/<timestamp>``), its faults
(:func:`pneumatic_cascade.analysis.faults.find_faults`) and with ``--summary`` its summary.

Exit code: 0 when every node exited with 0 and the bag was closed, 1 otherwise, 2 for a user error,
:data:`EXIT_TRIPPED` (3) when the axis ended latched (a transient safe-voltage span keeps 0).
:class:`Runner` is the same machinery as an API (tests, ``scripts/bench_ros.py``).
"""

from __future__ import annotations

import argparse
import datetime
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, TextIO, Tuple

from ..core.config import DEFAULT_MAP, ROS_FILES

#: The emulated I/O module of ``up --hardware modbus`` (``pneumatic-cascade emulate``): started
#: first, stopped last (it is the axis).
EMULATOR = "emulator"
#: With ``--hardware modbus`` the valve driver takes the simulator's place (same contract).
HARDWARE_NODES = {"sim": "plant_simulator", "modbus": "valve_driver"}
#: Node modules in start order (stopped in :data:`STOP_ORDER`), for ``--no-composed``. The
#: controller is started last, so that no participant joins while the loop runs: a joining
#: participant can block every send of a running process for a third of a second (Fast DDS opens
#: its shared-memory port under the participant's send lock; docs/decisions/composed-default.md).
NODES = ("bag_recorder", "plant_simulator", "trajectory_generator", "cascade_controller")
#: Stop order: the reference ends first (the controller then sees it run out and commands the
#: safe voltage), then the controller, the simulator, and the recorder last, so the bag holds
#: every node's last messages and the run ends where the reference ends. Nodes not named here
#: (the composed container) are stopped first, in reverse start order.
STOP_ORDER = (
    "trajectory_generator",
    "cascade_controller",
    "plant_simulator",
    "valve_driver",
    "bag_recorder",
    EMULATOR,
)
#: The one process of ``up --composed``: the four nodes on one executor (nodes/axis_container.py).
CONTAINER = "axis_container"
#: Log line (regular expression) a node prints when it is ready: the recorder's subscriptions
#: exist / the controller has valid inputs and computes.
READY_MARKERS = {
    "bag_recorder": r"\]: recording \d+ topics into ",
    "cascade_controller": r"controller running",
    CONTAINER: r"controller running",
    EMULATOR: r"emulate: listening on ",
}
_LISTENING = re.compile(r"emulate: listening on (\S+):(\d+)")
#: The controller's latched trip (logged once at ERROR): it will not report running until reset.
_TRIPPED = re.compile(r"following error .* beyond controller\.max_following_error_m")
#: Seconds to wait for the emulator to listen.
EMULATOR_READY_TIMEOUT_S = 30.0
#: Streams (contract names) each node publishes; before the controller (the last node) starts,
#: the runner waits until the recorder has received the simulator's streams, so that the bag holds
#: the loop from its first command on (DDS discovery between two processes can take seconds).
STREAMS = {
    "plant_simulator": ("joint_states", "chamber1/pressure", "chamber2/pressure"),
    "valve_driver": ("joint_states", "chamber1/pressure", "chamber2/pressure"),
    "cascade_controller": ("valve_command",),
    "trajectory_generator": ("reference",),
}
_FIRST_MESSAGE = re.compile(r"\]: first message on (\S+)")
#: Seconds to wait for the recorder to receive those streams.
STREAMS_TIMEOUT_S = 60.0
#: Niceness added to the recorder: on a saturated machine the 1 kHz loop gets the CPU first; the
#: recorder's deep DDS queues (1000 messages per topic) absorb its lag.
RECORDER_NICE = 10
#: ``--realtime`` (the default of ``up``; it keeps the loop's ticks under CPU load, see
#: docs/performance.md): SCHED_FIFO priority of each node of the control loop (as
#: ros2_control's controller manager runs its loop at SCHED_FIFO 50); the recorder keeps normal
#: scheduling. The controller is above the simulator: with the simulator above it, the simulator's
#: DDS receive thread, woken by the command publish, pre-empted the controller in the middle of
#: its computation (docs/performance.md). Linux throttles real-time threads to 95 % of each second
#: (``/proc/sys/kernel/sched_rt_runtime_us``), so a runaway node cannot lock the machine up.
REALTIME_PRIORITIES = {
    "plant_simulator": 55,
    "valve_driver": 55,
    "cascade_controller": 60,
    "trajectory_generator": 50,
    # the emulated I/O module stands in for a device with a CPU of its own: above the loop
    EMULATOR: 70,
}
#: SCHED_FIFO priority of the composed process (it runs the control loop).
CONTAINER_PRIORITY = REALTIME_PRIORITIES["cascade_controller"]
#: Seconds to wait for SIGINT, then SIGTERM to end a node before the next escalation.
SIGINT_WAIT_S = 5.0
SIGTERM_WAIT_S = 3.0
#: Seconds to wait for the recorder's start-up line / for the controller to run.
RECORDER_READY_TIMEOUT_S = 60.0
RUNNING_TIMEOUT_S = 60.0

_PR_SET_PDEATHSIG = 1
#: Exit code of ``up`` when the run was clean but the axis ended tripped (latched safe voltage).
EXIT_TRIPPED = 3


def default_domain_id() -> int:
    """A free-ish ROS domain id in 1..100 derived from the pid (never 0, the shared default)."""
    return 1 + os.getpid() % 100


def resolve_domain_id(option: Optional[int]) -> int:
    """``--domain-id``, else ``$ROS_DOMAIN_ID``, else :func:`default_domain_id`; checked 0..232."""
    from .errors import UserError

    if option is not None:
        value = option
    elif os.environ.get("ROS_DOMAIN_ID", "").strip():
        raw = os.environ["ROS_DOMAIN_ID"].strip()
        try:
            value = int(raw)
        except ValueError:
            raise UserError(f"ROS_DOMAIN_ID={raw!r} is not an integer") from None
    else:
        value = default_domain_id()
    if not 0 <= value <= 232:
        raise UserError(f"ROS domain id {value} outside 0..232")
    return value


def ros_param_value(value: Any) -> str:
    """A schema value as the YAML text of ``-p name:=value`` (typed as the schema types it)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        text = repr(value)
        if "e" in text and "." not in text.split("e")[0]:
            mant, exp = text.split("e")
            text = f"{mant}.0e{exp}"
        return text
    text = str(value).replace("'", "''")
    return f"'{text}'"


def default_bag_path(base: Path = Path("runs")) -> Path:
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    path = base / stamp
    k = 1
    while path.exists():
        path = base / f"{stamp}-{k}"
        k += 1
    return path


def _package_root() -> str:
    """The directory holding the ``pneumatic_cascade`` package the runner itself runs from."""
    return str(Path(__file__).resolve().parents[2])


def _preexec(nice: int = 0, rt_priority: int = 0):
    """A ``preexec_fn``: SIGTERM to the child when the runner dies (``PR_SET_PDEATHSIG``, Linux),
    ``nice`` added to the child's niceness, and with ``rt_priority`` > 0 the ``SCHED_FIFO`` policy
    at that priority (before ``exec``, so every thread the node creates inherits it; silently
    skipped where it is not permitted: :meth:`Runner._spawn` checks what the child got)."""
    try:
        import ctypes

        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        prctl = None
    if prctl is None and not nice and not rt_priority:
        return None

    def preexec():
        if prctl is not None:
            prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        if nice:
            try:
                os.nice(nice)
            except OSError:
                pass
        if rt_priority:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
            except OSError:
                pass

    return preexec


def signal_name(rc: Optional[int]) -> str:
    if rc is None:
        return "running"
    if rc < 0:
        try:
            return f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    return f"exit code {rc}"


@dataclass
class NodeProcess:
    """One node process of a run."""

    name: str
    argv: List[str]
    popen: subprocess.Popen
    started: float
    ready: threading.Event = field(default_factory=threading.Event)
    lines: deque = field(default_factory=lambda: deque(maxlen=50))
    thread: Optional[threading.Thread] = None
    stop_signal: Optional[str] = None  # the signal that ended it ("SIGINT", ...), None: by itself
    topics_seen: set = field(default_factory=set)  # recorder: topics with a first message
    trip_line: str = ""  # controller: its trip line, once logged

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def returncode(self) -> Optional[int]:
        return self.popen.poll()

    def cpu_seconds(self) -> Optional[float]:
        """CPU time (user + system, all threads) used so far, from ``/proc/<pid>/task/*/schedstat``
        (exact; ``stat`` utime/stime are tick-sampled); None if the process is gone."""
        return process_cpu_seconds(self.pid)


def process_schedstat(pid: int) -> Optional[Tuple[float, int]]:
    """(run time [s], times scheduled in) of all live threads of ``pid`` from schedstat; the
    second is the number of wake-ups (None if the process is gone)."""
    total = runs = 0
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return None
    for tid in tasks:
        try:
            with open(f"/proc/{pid}/task/{tid}/schedstat") as f:
                fields = f.read().split()
            total += int(fields[0])
            runs += int(fields[2])
        except (OSError, ValueError, IndexError):
            continue
    return total * 1e-9, runs


def process_cpu_seconds(pid: int) -> Optional[float]:
    """Run time of all live threads of ``pid`` [s] from schedstat (None if the process is gone)."""
    st = process_schedstat(pid)
    return None if st is None else st[0]


class Runner:
    """Start, supervise and stop the four node processes of one axis.

    :param config_files: params files given to every node (``--params-file``), in order.
    :param overrides: ``{"section.key": value}`` given to every node as ``-p`` (after the files).
    :param bag_path: the recorder's ``recorder.output_path``.
    :param domain_id: ``ROS_DOMAIN_ID`` of every process.
    :param output: where the children's output goes, prefixed ``[name]`` (None: discarded).
    :param nodes: the node modules to start, in start order (default :data:`NODES`).
    :param extra_ros_args: more ``--ros-args`` arguments for every node (e.g. ``-r __ns:=/axis2``).
    :param recorder_nice: niceness added to the recorder process (see :data:`RECORDER_NICE`).
    :param realtime: run the control-loop nodes with ``SCHED_FIFO`` at
        :data:`REALTIME_PRIORITIES` (needs CAP_SYS_NICE or an ``rtprio`` limit; where it is not
        permitted the nodes run with normal scheduling and one log line says so).
        :attr:`realtime_applied` lists the nodes that got it.
    :param composed: run the four nodes in one process (:data:`CONTAINER`, ``up --composed``)
        instead of ``nodes``; it gets the overrides, the recorder's output path and, with
        ``realtime``, :data:`CONTAINER_PRIORITY`.
    :param hardware: ``sim`` (plant_simulator) or ``modbus`` (valve_driver in its place).
    :param emulator_map: with ``modbus``: start ``pneumatic-cascade emulate --map`` this file
        first (on 127.0.0.1, a free port) and point the driver at it, enabled on start; None:
        the device the configuration names.
    """

    def __init__(
        self,
        config_files: Sequence[os.PathLike],
        overrides: Mapping[str, Any],
        bag_path: os.PathLike,
        domain_id: int,
        output: Optional[TextIO] = sys.stderr,
        nodes: Sequence[str] = NODES,
        extra_ros_args: Sequence[str] = (),
        log: Optional[Callable[[str], None]] = None,
        recorder_nice: int = RECORDER_NICE,
        realtime: bool = False,
        composed: bool = False,
        hardware: str = "sim",
        emulator_map: Optional[os.PathLike] = None,
    ):
        self.config_files = [str(Path(p).resolve()) for p in config_files]
        self.overrides = dict(overrides)
        self.bag_path = Path(bag_path).resolve()
        self.domain_id = int(domain_id)
        self.output = output
        self.composed = bool(composed)
        self.hardware = hardware
        if hardware != "sim" and tuple(nodes) == NODES:
            nodes = tuple(HARDWARE_NODES[hardware] if n == "plant_simulator" else n for n in nodes)
        self.node_names = (CONTAINER,) if self.composed else tuple(nodes)
        self.emulator_map = None if emulator_map is None else str(Path(emulator_map).resolve())
        if self.emulator_map is not None:
            self.node_names = (EMULATOR,) + self.node_names
        self.extra_ros_args = list(extra_ros_args)
        self._log = log or (
            lambda msg: print(f"pneumatic-cascade up: {msg}", file=sys.stderr, flush=True)
        )
        self.procs: List[NodeProcess] = []
        self.pgid: Optional[int] = None
        self._out_lock = threading.Lock()
        self.recorder_nice = int(recorder_nice)
        self.realtime = bool(realtime)
        self.realtime_applied: Dict[str, int] = {}
        self._preexec: Dict[tuple, Any] = {}
        self.running_since: Optional[float] = None

    # ------------------------------------------------------------------ process set-up
    def env(self) -> Dict[str, str]:
        env = dict(os.environ)
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        env["ROS_DOMAIN_ID"] = str(self.domain_id)
        env.pop("ROS_STATIC_PEERS", None)
        env["PYTHONUNBUFFERED"] = "1"
        env["RCUTILS_COLORIZED_OUTPUT"] = "0"
        root = _package_root()
        path = env.get("PYTHONPATH", "")
        env["PYTHONPATH"] = root + (os.pathsep + path if path else "")
        return env

    def argv(self, name: str) -> List[str]:
        if name == EMULATOR:
            args = [sys.executable, "-m", "pneumatic_cascade.cli", "emulate"]
            args += ["--map", self.emulator_map, "--host", "127.0.0.1", "--port", "0"]
            for f in self.config_files:
                args += ["--config", f]
            for key, value in self.overrides.items():
                args += ["--set", f"{key}={ros_param_value(value)}"]
            return args
        args = [sys.executable, "-m", f"pneumatic_cascade.nodes.{name}"]
        if name == CONTAINER and self.hardware != "sim":
            args += ["--sampling-node", HARDWARE_NODES[self.hardware]]
        args.append("--ros-args")
        values = dict(self.overrides)
        if name in ("bag_recorder", CONTAINER):
            values["recorder.output_path"] = str(self.bag_path)
        files = list(self.config_files)
        if values:
            # rcl (Jazzy) lets a second --params-file beat a -p override, so the overrides also go
            # into a last params file; the -p copies keep the command line readable.
            files.append(self._override_file(name, values))
        for f in files:
            args += ["--params-file", f]
        for key, value in values.items():
            args += ["-p", f"{key}:={ros_param_value(value)}"]
        return args + self.extra_ros_args

    def _override_file(self, name: str, values: Mapping[str, Any]) -> str:
        """A ``/**`` params file holding ``values`` (dotted keys nested), written once per node."""
        import tempfile

        import yaml

        if getattr(self, "_tmpdir", None) is None:
            self._tmpdir = tempfile.mkdtemp(prefix="pneumatic-cascade-up-")
        nested: Dict[str, Any] = {}
        for key, value in values.items():
            node = nested
            parts = key.split(".")
            for part in parts[:-1]:
                node = node.setdefault(part, {})
            node[parts[-1]] = value
        path = os.path.join(self._tmpdir, f"overrides_{name}.yaml")
        with open(path, "w") as f:
            yaml.safe_dump({"/**": {"ros__parameters": nested}}, f, sort_keys=False)
        return path

    def _spawn(self, name: str) -> NodeProcess:
        argv = self.argv(name)
        nice = self.recorder_nice if name == "bag_recorder" else 0
        prio = (
            (CONTAINER_PRIORITY if name == CONTAINER else REALTIME_PRIORITIES.get(name, 0))
            if self.realtime
            else 0
        )
        key = (nice, prio)
        if key not in self._preexec:
            self._preexec[key] = _preexec(nice, prio)
        popen = subprocess.Popen(
            argv,
            env=self.env(),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            errors="replace",
            bufsize=1,
            process_group=0 if self.pgid is None else self.pgid,
            preexec_fn=self._preexec[key],
        )
        if self.pgid is None:
            self.pgid = popen.pid
        if prio:
            self._check_realtime(name, popen.pid, prio)
        proc = NodeProcess(name=name, argv=argv, popen=popen, started=time.monotonic())
        proc.thread = threading.Thread(
            target=self._pump, args=(proc,), name=f"out-{name}", daemon=True
        )
        proc.thread.start()
        self.procs.append(proc)
        return proc

    def _check_realtime(self, name: str, pid: int, prio: int) -> None:
        try:
            got = (
                os.sched_getscheduler(pid) == os.SCHED_FIFO
                and os.sched_getparam(pid).sched_priority == prio
            )
        except OSError:
            got = False
        if got:
            self.realtime_applied[name] = prio
        elif not getattr(self, "_rt_warned", False):
            self._rt_warned = True
            self._log(
                "--realtime: SCHED_FIFO not permitted (needs CAP_SYS_NICE or an rtprio "
                "limit, see `ulimit -r`): the nodes run with normal scheduling"
            )

    def _pump(self, proc: NodeProcess) -> None:
        marker = READY_MARKERS.get(proc.name)
        marker = re.compile(marker) if marker else None
        for line in proc.popen.stdout:
            line = line.rstrip("\n")
            proc.lines.append(line)
            if marker is not None and not proc.ready.is_set() and marker.search(line):
                proc.ready.set()
            if proc.name in ("cascade_controller", CONTAINER) and _TRIPPED.search(line):
                proc.trip_line = line
            if proc.name == "bag_recorder":
                m = _FIRST_MESSAGE.search(line)
                if m:
                    proc.topics_seen.add(m.group(1))
            if self.output is not None:
                with self._out_lock:
                    try:
                        self.output.write(f"[{proc.name}] {line}\n")
                        self.output.flush()
                    except (OSError, ValueError):
                        pass
        proc.popen.stdout.close()

    def proc(self, name: str) -> NodeProcess:
        for p in self.procs:
            if p.name == name:
                return p
        raise KeyError(name)

    # ------------------------------------------------------------------ start and supervise
    def _wait_ready(
        self, proc: NodeProcess, timeout: float, stop: Optional[threading.Event]
    ) -> bool:
        """True when ``proc`` printed its ready line; False on timeout, exit, a trip or ``stop``."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if proc.ready.wait(0.05):
                return True
            if proc.returncode is not None or (stop is not None and stop.is_set()):
                return False
            if proc.trip_line:
                return False
        return False

    def start(
        self,
        stop: Optional[threading.Event] = None,
        recorder_timeout: float = RECORDER_READY_TIMEOUT_S,
        running_timeout: float = RUNNING_TIMEOUT_S,
    ) -> bool:
        """Start the nodes (the recorder first, until it is subscribed); True when the controller
        reports running. False if ``stop`` was set or a node exited while starting (see
        :meth:`failed`), or the recorder did not get ready; after a timeout for the recorder's
        streams or the controller it carries on (True) with a warning."""

        for name in self.node_names:
            if name == "cascade_controller":
                # the bag holds the loop from its start: the simulator's streams are recorded
                # (the trajectory streams once the controller is matched, see trajectory.
                # wait_for_controller)
                self._wait_streams(
                    [
                        p.name
                        for p in self.procs
                        if p.name not in ("bag_recorder", "trajectory_generator")
                    ],
                    stop,
                )
            if stop is not None and stop.is_set():
                return False
            proc = self._spawn(name)
            self._log(f"started {name} (pid {proc.pid})")
            if name == EMULATOR:
                if not self._wait_ready(proc, EMULATOR_READY_TIMEOUT_S, stop):
                    if proc.returncode is None and not (stop is not None and stop.is_set()):
                        self._log(
                            f"the emulator did not listen within {EMULATOR_READY_TIMEOUT_S:g} s"
                        )
                    return False
                m = next(filter(None, map(_LISTENING.search, list(proc.lines))))
                self.overrides.update(
                    {
                        "driver.backend": "modbus_tcp",
                        "driver.host": m.group(1),
                        "driver.port": int(m.group(2)),
                        "driver.enable_on_start": True,
                    }
                )
                self._log(
                    f"emulated I/O module on {m.group(1)}:{m.group(2)}; driver enabled on start"
                )
            if name == "bag_recorder":
                if not self._wait_ready(proc, recorder_timeout, stop):
                    if stop is not None and stop.is_set():
                        return False
                    if proc.returncode is None:
                        self._log(
                            f"bag_recorder did not report ready within {recorder_timeout:g} s"
                        )
                    return False
            if self.failed():
                return False
        ctrl = next((p for p in self.procs if p.name in ("cascade_controller", CONTAINER)), None)
        if ctrl is not None and not self._wait_ready(ctrl, running_timeout, stop):
            if (stop is not None and stop.is_set()) or self.failed():
                return False
            if ctrl.trip_line:
                self._log("cascade_controller tripped while starting; carrying on")
            else:
                self._log(
                    f"cascade_controller did not report running within {running_timeout:g} s; "
                    "carrying on"
                )
        self.running_since = time.monotonic()
        return True

    def _wait_streams(
        self,
        nodes: Sequence[str],
        stop: Optional[threading.Event],
        timeout: float = STREAMS_TIMEOUT_S,
    ) -> bool:
        """Wait until the recorder has a first message on every stream of ``nodes``."""
        try:
            rec = self.proc("bag_recorder")
        except KeyError:
            return False
        want = [t for n in nodes for t in STREAMS.get(n, ())]

        def missing():
            return [
                t
                for t in want
                if not any(s == "/" + t or s.endswith("/" + t) for s in rec.topics_seen)
            ]

        end = time.monotonic() + timeout
        while missing() and time.monotonic() < end:
            if (stop is not None and stop.is_set()) or self.failed():
                return False
            time.sleep(0.05)
        if missing():
            self._log(
                f"the recorder received no {', '.join(missing())} within {timeout:g} s; carrying on"
            )
            return False
        return True

    def failed(self) -> List[NodeProcess]:
        """Nodes that exited although nobody stopped them."""
        return [p for p in self.procs if p.stop_signal is None and p.returncode is not None]

    def run(
        self,
        duration: Optional[float],
        stop: threading.Event,
        on_poll: Optional[Callable[[float], None]] = None,
    ) -> bool:
        """Wait ``duration`` seconds (None: until ``stop``); False if a node exited by itself."""
        t0 = time.monotonic()
        while not stop.is_set():
            elapsed = time.monotonic() - t0
            if duration is not None and elapsed >= duration:
                break
            if self.failed():
                return False
            if on_poll is not None:
                on_poll(elapsed)
            stop.wait(0.1 if duration is None else min(0.1, max(0.0, duration - elapsed)))
        return not self.failed()

    # ------------------------------------------------------------------ stop
    def _end(self, proc: NodeProcess, sig: int, wait: Optional[float]) -> bool:
        if proc.returncode is not None:
            return True
        try:
            proc.popen.send_signal(sig)
        except ProcessLookupError:
            return True
        if proc.stop_signal is None or sig != signal.SIGINT:
            proc.stop_signal = signal.Signals(sig).name
        try:
            proc.popen.wait(wait)
            return True
        except subprocess.TimeoutExpired:
            return False

    def stop(
        self, sigint_wait: float = SIGINT_WAIT_S, sigterm_wait: float = SIGTERM_WAIT_S
    ) -> Dict[str, int]:
        """Stop the nodes in :data:`STOP_ORDER` (SIGINT, SIGTERM, SIGKILL); return exit codes."""

        def rank(proc):
            return STOP_ORDER.index(proc.name) if proc.name in STOP_ORDER else -1

        for proc in sorted(reversed(self.procs), key=rank):
            if proc.returncode is not None:
                continue
            self._log(f"stopping {proc.name}")
            if not self._end(proc, signal.SIGINT, sigint_wait):
                self._log(f"{proc.name} still running {sigint_wait:g} s after SIGINT: SIGTERM")
                if not self._end(proc, signal.SIGTERM, sigterm_wait):
                    self._log(
                        f"{proc.name} still running {sigterm_wait:g} s after SIGTERM: SIGKILL"
                    )
                    self._end(proc, signal.SIGKILL, None)
        for proc in self.procs:
            if proc.thread is not None:
                proc.thread.join(2.0)
        self.kill_leftovers()
        if getattr(self, "_tmpdir", None):
            import shutil

            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._tmpdir = None
        return {p.name: p.returncode for p in self.procs}

    def group_alive(self) -> bool:
        """True while any process of the run's process group exists."""
        if self.pgid is None:
            return False
        try:
            os.killpg(self.pgid, 0)
            return True
        except ProcessLookupError:
            return False
        except PermissionError:  # pragma: no cover - a foreign group reused the id
            return False

    def kill_leftovers(self) -> bool:
        """SIGKILL whatever is left in the process group; True if something had to be killed."""
        if not self.group_alive():
            return False
        self._log(f"processes left in group {self.pgid}: SIGKILL")
        try:
            os.killpg(self.pgid, signal.SIGKILL)
        except ProcessLookupError:
            return False
        end = time.monotonic() + 5.0
        while self.group_alive() and time.monotonic() < end:
            time.sleep(0.05)
        return True


# ---------------------------------------------------------------------------------------- CLI
def _bag_closed(path: Path) -> bool:
    """True for a bag that was finished (summary and footer; metadata.yaml for a directory)."""
    from ..bag import BagError, open_bag

    if path.suffix != ".mcap" and not (path / "metadata.yaml").is_file():
        return False
    try:
        return open_bag(path).has_summary
    except (BagError, OSError):
        return False


def _check_device(cfg) -> None:
    """The configured I/O device opens (one line, exit 2, before any node starts)."""
    from ..hardware.interface import HardwareError, make_backend
    from .errors import UserError

    hw = make_backend(cfg, time.monotonic_ns)
    try:
        hw.open()
    except HardwareError as exc:
        raise UserError(f"--hardware modbus: cannot open the I/O device: {exc}") from None
    finally:
        hw.close()


def refuse_existing_bag(bag: Path, overwrite: bool) -> None:
    """A user error for a bag path that exists (a file, or a non-empty directory), unless
    ``overwrite``."""
    from .errors import UserError

    if bag.exists() and (not bag.is_dir() or any(bag.iterdir())) and not overwrite:
        raise UserError(
            f"bag path '{bag}' exists already (choose another --bag or pass --overwrite)"
        )


def cmd_up(args) -> int:
    from ..core.config import coerce, config_dir, load_config, parse_override, ros_default_paths
    from .errors import UserError

    files = [Path(f) for f in args.config] if args.config else list(ros_default_paths())
    files += [Path(f) for f in args.model or ()]  # the identified model: after the gains
    for f in files:
        if not f.is_file():
            raise UserError(f"config file '{f}' not found")
    overrides: Dict[str, Any] = {}
    for text in args.set or ():
        key, value = parse_override(text)
        overrides[key] = value
    if args.mass is not None:
        overrides["plant.mass_kg"] = args.mass
    emulator_map = None
    if args.hardware == "modbus":
        io_map = Path(args.map) if args.map else config_dir() / DEFAULT_MAP
        if not io_map.is_file():
            raise UserError(f"register map '{io_map}' not found")
        files.insert(0, io_map)  # first: every --config file (a calibration) can override it
        if args.emulate:
            emulator_map = io_map
    elif args.map:
        raise UserError("--map needs --hardware modbus")
    cfg = load_config(files, overrides)  # ConfigError: one line, exit 2
    if args.hardware == "modbus" and not args.emulate:
        if cfg.driver.backend == "sim":
            raise UserError(
                "--hardware modbus --no-emulate: the config sets driver.backend = 'sim'; set "
                "modbus_tcp or modbus_rtu and the device (driver.host/port or driver.serial_port)"
            )
        _check_device(cfg)
    overrides = {k: coerce(k, v) for k, v in overrides.items()}
    if args.duration is not None and not args.duration > 0:
        raise UserError(f"--duration {args.duration:g}: must be > 0 s")
    if args.bag:
        bag = Path(args.bag)
    elif "recorder.output_path" in overrides:  # an explicit --set is an explicit wish
        bag = Path(str(overrides["recorder.output_path"]))
    else:
        bag = default_bag_path()
    overrides.pop("recorder.output_path", None)
    refuse_existing_bag(bag, args.overwrite)
    domain_id = resolve_domain_id(args.domain_id)

    stop = threading.Event()
    received: List[str] = []

    def on_signal(signum, _frame):
        received.append(signal.Signals(signum).name)
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    runner = Runner(
        files,
        overrides,
        bag,
        domain_id,
        output=None if args.quiet else sys.stderr,
        realtime=args.realtime,
        composed=args.composed,
        hardware=args.hardware,
        emulator_map=emulator_map,
    )
    log = runner._log
    log(
        f"ROS_DOMAIN_ID={domain_id}, bag {runner.bag_path}, config {', '.join(map(str, files))}"
        + (f", overrides {overrides}" if overrides else "")
    )
    codes: Dict[str, Optional[int]] = {}
    started = False
    try:
        started = runner.start(stop)
        if started:
            if runner.realtime_applied:
                log(
                    "SCHED_FIFO: "
                    + ", ".join(f"{n} {p}" for n, p in runner.realtime_applied.items())
                )
            log(f"running for {args.duration:g} s" if args.duration else "running until Ctrl-C")
            runner.run(args.duration, stop)
        if received:
            log(f"{received[0]} received: stopping")
    finally:
        failed = runner.failed()
        codes = runner.stop()
        for s, h in old.items():
            signal.signal(s, h)
    for p in failed:
        log(
            f"{p.name} exited by itself ({signal_name(p.returncode)}); its last output:\n    "
            + "\n    ".join(list(p.lines)[-10:])
        )
    for p in runner.procs:
        how = f" (after {p.stop_signal})" if p.stop_signal else ""
        log(f"{p.name}: {signal_name(p.returncode)}{how}")
    clean = (started or bool(received)) and not failed and all(rc == 0 for rc in codes.values())
    if runner.group_alive():
        log("WARNING: processes of the run are still alive")
        clean = False
    if _bag_closed(runner.bag_path):
        print(f"bag: {runner.bag_path}", flush=True)
    elif runner.bag_path.exists():
        print(f"bag (not closed cleanly): {runner.bag_path}", flush=True)
        clean = False
    else:
        print("no bag was written", flush=True)
        clean = False
    faults = None
    if runner.bag_path.exists():
        from ..analysis.faults import faults_of_bag, format_faults
        from ..analysis.summary import format_summary, summarize_run
        from ..bag import BagError

        try:
            if args.summary:
                s = summarize_run(runner.bag_path)
                faults = s["faults"]
                print(format_summary(s), flush=True)
            else:
                faults = faults_of_bag(runner.bag_path)
                for line in format_faults(faults):
                    print(line, flush=True)
        except (BagError, ValueError, OSError) as exc:
            log(f"cannot summarize the bag: {exc}")
            clean = False
    if not clean:
        return 1
    if faults is not None and (
        faults["tripped"] or faults.get("command_fault") or faults.get("driver_fault")
    ):
        log(f"the axis ended latched: exit code {EXIT_TRIPPED}")
        return EXIT_TRIPPED
    return 0


def register(subparsers) -> None:
    from .sim import add_model_arg

    p = subparsers.add_parser(
        "up",
        help="run the four ROS nodes (recorder, plant simulator or valve driver, trajectory, "
        "controller), by default in one process, and record a bag",
        description="Start bag_recorder, the valve side (plant_simulator; valve_driver with "
        "--hardware modbus), trajectory_generator and cascade_controller, by default in one "
        f"process ({CONTAINER}, one executor; --no-composed: one process per node), DDS on "
        "localhost only; run for --duration seconds or until Ctrl-C, stop them (trajectory "
        "first, recorder last) and leave a bag. "
        f"Exit code {EXIT_TRIPPED} when the axis ended latched (a controller trip, a refused "
        "commander, a valve driver fault; 1: a node failed, 2: a user error).",
    )
    p.add_argument(
        "--config",
        action="append",
        metavar="FILE",
        help="ROS params file for every node (repeatable, in order). Given, the --config "
        "files replace the default files (config/" + ", ".join(ROS_FILES) + "), so name "
        "each one the run needs; the --map file is loaded before them, the --model files "
        "after them",
    )
    add_model_arg(p)
    p.add_argument(
        "--set",
        action="append",
        metavar="SECTION.KEY=VALUE",
        help="override one parameter (repeatable; validated against the schema)",
    )
    p.add_argument("--mass", type=float, metavar="KG", help="shortcut for --set plant.mass_kg=KG")
    p.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="seconds to run once the controller runs (default: until Ctrl-C)",
    )
    p.add_argument(
        "--bag",
        metavar="PATH",
        help="bag directory (or .mcap file) to write (default: --set recorder.output_path "
        "if given, else runs/<timestamp>; recorder.output_path of the config files "
        "is not used)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing bag at --bag")
    p.add_argument(
        "--domain-id",
        type=int,
        metavar="N",
        help="ROS_DOMAIN_ID (default $ROS_DOMAIN_ID, else 1 + pid %% 100)",
    )
    p.add_argument("--summary", action="store_true", help="print the bag summary at the end")
    p.add_argument("--quiet", action="store_true", help="do not forward the nodes' output")
    p.add_argument(
        "--realtime",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="SCHED_FIFO where permitted (CAP_SYS_NICE or an rtprio limit), as "
        "ros2_control's controller manager does: the one process (the default layout) at "
        f"priority {CONTAINER_PRIORITY}; with --no-composed plant_simulator at "
        f"{REALTIME_PRIORITIES['plant_simulator']}, valve_driver at "
        f"{REALTIME_PRIORITIES['valve_driver']}, cascade_controller at "
        f"{REALTIME_PRIORITIES['cascade_controller']}, trajectory_generator at "
        f"{REALTIME_PRIORITIES['trajectory_generator']}, bag_recorder normal scheduling "
        f"(nice +{RECORDER_NICE}); the emulated I/O module (--hardware modbus --emulate) at "
        f"{REALTIME_PRIORITIES[EMULATOR]}. Where not permitted: normal scheduling, with a "
        "warning (default: on; --no-realtime: normal scheduling)",
    )
    p.add_argument(
        "--composed",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="run the four nodes in one process (axis_container, one executor): the "
        "loop's messages never cross a process, so a ROS tool that joins the "
        "domain cannot stall it (default; --no-composed: four processes, each "
        "node isolated, but a joining participant can stall the loop for about "
        "a third of a second, docs/decisions/composed-default.md)",
    )
    p.add_argument(
        "--hardware",
        choices=tuple(HARDWARE_NODES),
        default="sim",
        help="the valve side: sim = plant_simulator (default); modbus = valve_driver on a "
        "Modbus I/O device (with --emulate: the emulated module, started by up)",
    )
    p.add_argument(
        "--map",
        metavar="FILE",
        help=f"register map of the I/O device (--hardware modbus; default config/{DEFAULT_MAP})",
    )
    p.add_argument(
        "--emulate",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="--hardware modbus: start the emulated I/O module on 127.0.0.1 and enable the "
        "driver on start (default); --no-emulate: the device of the config (driver.*), "
        "enabled by a ~/enable call",
    )
    p.set_defaults(func=cmd_up)
