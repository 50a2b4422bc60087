"""Shared helpers of the ROS nodes: schema parameters, loop statistics, diagnostics, ``main()``.

Parameters
    :class:`SchemaParams` declares the :func:`~pneumatic_cascade.config.schema` parameters of the
    sections a node uses (dotted names ``section.key``, the schema default, a ParameterDescriptor
    with the doc, unit and rule), builds the node's :class:`~pneumatic_cascade.config.AxisConfig`
    from them and keeps it current: a change is validated through the schema (``coerce`` and the
    cross checks of a rebuilt AxisConfig, plus a node-specific check) and rejected with the
    ConfigError text as ``SetParametersResult.reason``; an accepted change is handed to the
    node's ``apply`` callback after rclpy stored it. Values are dynamically typed at the ROS level
    and checked by the schema instead, so ``kd: 2000`` (an integer) is accepted and stored as
    2000.0 and a string gets the schema's message rather than rclpy's "Wrong parameter type".

Loop statistics
    :class:`RingStats` stores samples in a preallocated ``array('d')`` ring (hot path: one store);
    percentiles are computed only when diagnostics are published (about 1 Hz).

Executor and main()
    :func:`run_node` is the ``main()`` boilerplate of ros2/demos: init, node, spin,
    KeyboardInterrupt / ExternalShutdownException, destroy_node, try_shutdown; SIGINT and SIGTERM
    stop the node with exit code 0; a configuration error is logged as one line naming key and
    value and gives exit code 2. :func:`run_nodes` is the same for several nodes in one process
    (the ``axis_container``). The node(s) spin on the ``EventsExecutor``. On this machine (rclpy
    7.1.6 wheels) ``EventsExecutor.spin()`` without a timeout dispatched no timer callback at all,
    held the GIL and ignored SIGINT/SIGTERM; ``spin_until_future_complete(future,
    timeout_sec=...)`` works, so the loop is on that until a stop Future completes.
"""
from __future__ import annotations

import gc
import math
import struct
import sys
import time
from array import array
from typing import Any, Callable, Dict, Iterable, List, Optional, Sequence, Tuple

from ..config import SECTIONS, AxisConfig, ConfigError, coerce, schema

#: Exit code of a node that refused its configuration.
EXIT_CONFIG_ERROR = 2

_SCHEMA = schema()


# ---------------------------------------------------------------------------------------- params
def schema_keys(sections: Iterable[str], extra_keys: Iterable[str] = ()) -> List[str]:
    """The schema keys of ``sections`` (in schema order) plus ``extra_keys``."""
    sections = tuple(sections)
    keys = [k for k in _SCHEMA if k.split(".", 1)[0] in sections]
    for k in extra_keys:
        if k not in _SCHEMA:
            raise KeyError(f"{k!r} is not a schema key")
        if k not in keys:
            keys.append(k)
    return keys


def _valid_text(meta: Dict[str, Any]) -> str:
    """The valid values of a schema field: its interval with the unit, or its choices."""
    choices = meta.get("choices") or ()
    if choices:
        return "one of " + ", ".join(map(str, choices))
    bounds = meta.get("bounds")
    if bounds is not None:
        unit = meta.get("unit", "-")
        return bounds.text + ("" if unit == "-" else " " + unit)
    return {"node_name": "a ROS node name, relative or absolute"}.get(meta.get("check"), "")


def _rule_text(meta: Dict[str, Any]) -> str:
    """The valid values and why they end there, as ``ros2 param describe`` shows them."""
    valid, bounds = _valid_text(meta), meta.get("bounds")
    return f"{valid}: {bounds.why}" if bounds is not None else valid


def descriptor(key: str):
    """The ParameterDescriptor of schema key ``key``: doc, unit, default and the valid values in
    the description; the rule with its reason as ``additional_constraints``; a closed interval also
    as ``floating_point_range`` / ``integer_range`` (an open bound such as ``> 0`` has no range
    form, and a closed range would admit the bound itself)."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    f = _SCHEMA[key]
    meta = f.metadata
    unit = meta.get("unit", "-")
    valid = _valid_text(meta)
    ranges = {}
    bounds = meta.get("bounds")
    if bounds is not None and bounds.closed:
        if type(f.default) is float:
            ranges["floating_point_range"] = [FloatingPointRange(
                from_value=float(bounds.lo), to_value=float(bounds.hi), step=0.0)]
        elif type(f.default) is int:
            ranges["integer_range"] = [IntegerRange(
                from_value=int(bounds.lo), to_value=int(bounds.hi), step=0)]
    return ParameterDescriptor(
        description=f"{meta.get('doc', '')} [{unit}] (default {f.default!r})"
                    + (f"; valid: {valid}" if valid else ""),
        additional_constraints=_rule_text(meta),
        dynamic_typing=True,
        **ranges,
    )


def parameter_overrides(node) -> Dict[str, Any]:
    """``{name: value}`` of the node's parameter overrides (params files, ``-p``)."""
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    return {name: p.value for name, p in overrides.items()}


def check_unknown_overrides(node, sections: Iterable[str]) -> None:
    """Refuse an override of a key that looks like a schema key but is not one (a typo)."""
    sections = set(sections) | set(SECTIONS)
    for name in parameter_overrides(node):
        sec = name.split(".", 1)[0]
        if sec in sections and name not in _SCHEMA:
            raise ConfigError(f"unknown config key '{name}'")


class SchemaParams:
    """The schema parameters of one node and the AxisConfig built from them.

    ``validate(new_cfg, changed_keys)`` may raise ConfigError / ValueError to reject a change (its
    text becomes the reason); whatever it returns is passed on as ``prepared`` to
    ``apply(old_cfg, new_cfg, changed_keys, prepared)``, which runs after rclpy stored the values.
    Non-schema parameters (``use_sim_time``, node-only ones) are left alone.
    """

    def __init__(self, node, sections: Sequence[str], extra_keys: Sequence[str] = (),
                 validate: Optional[Callable] = None, apply: Optional[Callable] = None):
        self.node = node
        self.keys = schema_keys(sections, extra_keys)
        self.keyset = frozenset(self.keys)
        self._validate = validate
        self._apply = apply
        self._pending: Optional[Tuple[AxisConfig, frozenset, Any]] = None
        self._refused: Optional[Tuple[Any, str]] = None   # (swapped Parameter, reason): _pre_set
        check_unknown_overrides(node, sections)
        overrides = parameter_overrides(node)
        values = {}
        for key in self.keys:
            raw = overrides[key] if key in overrides else _SCHEMA[key].default
            values[key] = coerce(key, raw)               # ConfigError names key and value
        self.cfg = AxisConfig().replace(**values)        # + cross checks
        for key in self.keys:
            node.declare_parameter(key, values[key], descriptor(key), ignore_override=True)
        node.add_pre_set_parameters_callback(self._pre_set)
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)

    def value(self, key: str) -> Any:
        sec, name = key.split(".", 1)
        return getattr(getattr(self.cfg, sec), name)

    # rclpy callbacks ---------------------------------------------------------------------
    def _pre_set(self, params):
        """Integers for float keys become floats (``ros2 param set ... 2000`` is an integer), and
        integral floats for integer keys integers. A value the schema refuses is swapped for the
        value in force: rclpy checks a descriptor's range *before* the on-set callbacks and would
        refuse with its own "out of range" text; swapped, the set reaches :meth:`_on_set`, which
        refuses it with the schema's reason (key, value, bound and why)."""
        from rclpy.parameter import Parameter

        self._refused = None
        out = []
        for p in params:
            if p.name in self.keyset:
                kind, value = type(_SCHEMA[p.name].default), p.value
                if kind is float and isinstance(value, int) and not isinstance(value, bool):
                    p = Parameter(p.name, Parameter.Type.DOUBLE, float(value))
                elif kind is int and isinstance(value, float) and value.is_integer() \
                        and abs(value) < 2.0 ** 63:
                    p = Parameter(p.name, Parameter.Type.INTEGER, int(value))
                try:
                    coerce(p.name, p.value)
                except ConfigError as exc:
                    cur = self.node.get_parameter(p.name)
                    p = Parameter(p.name, cur.type_, cur.value)     # a fresh object, see _on_set
                    if self._refused is None:
                        self._refused = (p, str(exc))
            out.append(p)
        return out

    def _on_set(self, params):
        from rcl_interfaces.msg import SetParametersResult

        refused, self._refused = self._refused, None
        self._pending = None
        if refused is not None and any(p is refused[0] for p in params):
            return SetParametersResult(successful=False, reason=refused[1])
        changes = {p.name: p.value for p in params if p.name in self.keyset}
        if not changes:
            return SetParametersResult(successful=True)
        try:
            for key, value in changes.items():
                coerce(key, value)
            new_cfg = self.cfg.replace(**changes)
            keys = frozenset(changes)
            prepared = self._validate(new_cfg, keys) if self._validate else None
        except (ConfigError, ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self._pending = (new_cfg, keys, prepared)
        return SetParametersResult(successful=True)

    def _post_set(self, params):
        if self._pending is None:
            return
        new_cfg, keys, prepared = self._pending
        self._pending = None
        old, self.cfg = self.cfg, new_cfg
        if self._apply is not None:
            self._apply(old, new_cfg, keys, prepared)


def declare_node_param(node, name: str, default: Any, doc: str, read_only: bool = False,
                       choices: Sequence[Any] = ()) -> Any:
    """Declare a node-only (non-schema) parameter; return its value (choices checked)."""
    from rcl_interfaces.msg import ParameterDescriptor

    d = ParameterDescriptor(description=doc, read_only=read_only,
                            additional_constraints=("one of " + ", ".join(map(str, choices)))
                            if choices else "")
    value = node.declare_parameter(name, default, d).value
    if choices and value not in choices:
        raise ConfigError(f"parameter '{name}' = {value!r}: must be one of "
                          f"{', '.join(map(str, choices))}")
    return value


# ------------------------------------------------------------------------------------ statistics
class RingStats:
    """Samples (e.g. loop periods in ms) in a preallocated ring; summaries on demand.

    :meth:`add` is the hot path (one store, no allocation). :meth:`summary` sorts the samples of
    the current window (since the last summary, at most ``size`` of them) and resets the window.
    """

    __slots__ = ("buf", "size", "i", "window", "total", "max_all")

    def __init__(self, size: int = 4096):
        self.buf = array("d", bytes(8 * size))
        self.size = size
        self.i = 0
        self.window = 0
        self.total = 0
        self.max_all = 0.0

    def add(self, x: float) -> None:
        i = self.i
        self.buf[i] = x
        i += 1
        self.i = 0 if i == self.size else i
        self.window += 1

    def summary(self) -> Dict[str, float]:
        """``n, p50, p99, p999, max`` of the current window (NaN if empty); starts a new window."""
        n = min(self.window, self.size)
        self.total += self.window
        self.window = 0
        if n == 0:
            nan = float("nan")
            return {"n": 0, "p50": nan, "p99": nan, "p999": nan, "max": nan}
        i = self.i
        if n <= i:
            vals = sorted(self.buf[i - n:i])
        else:
            vals = sorted(self.buf[self.size - (n - i):] + self.buf[:i])
        top = vals[-1]
        if top > self.max_all:
            self.max_all = top
        return {"n": n, "p50": _pct(vals, 0.50), "p99": _pct(vals, 0.99),
                "p999": _pct(vals, 0.999), "max": top}


def _pct(sorted_vals, q: float) -> float:
    n = len(sorted_vals)
    return sorted_vals[min(n - 1, int(q * n))]


def stamp_ns(stamp) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def set_stamp(stamp, ns: int) -> None:
    """Set a builtin_interfaces/Time (or Duration) in place from integer nanoseconds."""
    sec, nsec = divmod(ns, 1_000_000_000)
    stamp.sec = sec
    stamp.nanosec = nsec


def finite(x: float) -> bool:
    return x - x == 0.0        # False for nan and +-inf, no function call


def make_now_ns(node) -> Callable[[], int]:
    """A fast ``now()`` of the node clock in integer ns: ``time.time_ns`` (the ROS clock *is* the
    system clock) unless ``use_sim_time`` is set at start-up, then the node clock (about 10 us a
    call here, against 0.2 us)."""
    try:
        sim = bool(node.get_parameter("use_sim_time").value)
    except Exception:  # noqa: BLE001 - not declared
        sim = False
    if not sim:
        return time.time_ns
    clock = node.get_clock()
    return lambda: clock.now().nanoseconds


# ----------------------------------------------------------------------------- raw CDR inputs
# The readers live in the one CDR codec, pneumatic_cascade.bag.cdr; re-exported for callers of
# this module.
from ..bag.cdr import read_fluid_pressure, read_joint_state, read_reference_points  # noqa: E402,F401


# ----------------------------------------------------------------------------------- logging
def rcl_subscription(node, msg_class, topic: str, qos):
    """An rcl subscription of ``node`` that no executor sees: the caller takes its messages itself
    (``take_message(msg_class, raw=True) -> (bytes, info dict) or None``; ``info`` has
    ``source_timestamp`` and ``received_timestamp``). This is what ``Node.create_subscription``
    creates inside its Subscription wrapper (rclpy 7.x); AttributeError, TypeError or ImportError
    on an rclpy whose internals differ. Destroy with ``destroy_when_not_in_use()``."""
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.type_support import check_is_valid_msg_type

    check_is_valid_msg_type(msg_class)             # loads the type support
    with node.handle:
        return _rclpy.Subscription(node.handle, msg_class, topic, qos.get_c_qos_profile())


class PolledSubscription:
    """A raw subscription whose messages the node takes when it needs them.

    No executor dispatches it, so an arriving message costs no wake-up of the node's Python thread
    and no callback (the DDS receive thread only queues it: the recorder's receive thread took
    7.7 % of a core for 6 000 polled messages/s here, about 13 us a message). The reader-side queue is the QoS ``depth`` (keep last). Used for
    inputs that are read at a moment of the node's choosing: the controller reads the pressures
    and the reference when a ``joint_states`` sample arrives; the trajectory generator reads the
    position when it starts a trajectory.

    :meth:`take` returns the oldest queued CDR message (bytes) or None; :meth:`take_timed` the
    message with its receive time (``received_timestamp`` of the middleware, system clock [ns]).
    With an rclpy whose internals differ (rclpy 7.x: ``_rclpy.Subscription(...).take_message(cls,
    raw)``) it falls back to an ordinary raw subscription that stores messages in a deque of
    ``depth`` with the system time of the callback as receive time (``polled`` is then False)."""

    def __init__(self, node, msg_class, topic: str, qos):
        self._node = node
        self._raw = None
        self._sub = None
        self._queue = None
        self._cls = msg_class
        try:
            self._raw = rcl_subscription(node, msg_class, topic, qos)
            self._take_message = self._raw.take_message
            self.polled = True
        except (AttributeError, TypeError, ImportError):
            from collections import deque
            q = self._queue = deque(maxlen=max(1, qos.depth))
            self._sub = node.create_subscription(
                msg_class, topic, lambda data: q.append((data, time.time_ns())), qos, raw=True)
            self.polled = False

    def take(self):
        """The oldest queued message as CDR bytes, or None."""
        if self._raw is not None:
            got = self._take_message(self._cls, True)
            return None if got is None else got[0]
        q = self._queue
        return q.popleft()[0] if q else None

    def take_timed(self):
        """``(CDR bytes, received_ns)`` of the oldest queued message, or None. ``received_ns`` is
        the system-clock time [ns] the middleware received it (rmw ``received_timestamp``)."""
        if self._raw is not None:
            got = self._take_message(self._cls, True)
            return None if got is None else (got[0], got[1]["received_timestamp"])
        q = self._queue
        return q.popleft() if q else None

    def take_sequenced(self):
        """``(CDR bytes, received_ns, publication sequence number or None)`` of the oldest queued
        message, or None (the number lets :class:`~pneumatic_cascade.commander.CommandGate` see a
        second writer; None on the fallback subscription)."""
        if self._raw is not None:
            got = self._take_message(self._cls, True)
            if got is None:
                return None
            info = got[1]
            return got[0], info["received_timestamp"], info.get("publication_sequence_number")
        q = self._queue
        return q.popleft() + (None,) if q else None

    @property
    def handle(self):
        """The rcl subscription (for event handlers, ``get_publisher_count``, ``get_topic_name``)."""
        return self._raw if self._raw is not None else self._sub.handle

    def destroy(self) -> None:
        if self._raw is not None:
            self._raw.destroy_when_not_in_use()
            self._raw = None
        if self._sub is not None:
            self._node.destroy_subscription(self._sub)
            self._sub = None


class LogThrottle:
    """At most one line per ``period_s`` and key; the decision is made before rclpy's logger is
    called (rclpy's ``throttle_duration_sec`` inspects the caller's frame and source file on every
    call, too slow for a condition that may flap at 1 kHz). Throttling is for repeating transient
    conditions; a latched fault (once until reset) goes through :meth:`latched`, never dropped."""

    def __init__(self, logger, period_s: float = 1.0):
        self.logger = logger
        self.period_ns = int(period_s * 1e9)
        self._next: Dict[str, int] = {}

    def _due(self, key: str) -> bool:
        now = time.monotonic_ns()
        if now < self._next.get(key, 0):
            return False
        self._next[key] = now + self.period_ns
        return True

    # one call site per severity: rclpy refuses a call site whose severity changes
    def info(self, key: str, text: str) -> None:
        if self._due(key):
            self.logger.info(text)

    def warn(self, key: str, text: str) -> None:
        if self._due(key):
            self.logger.warning(text)

    def error(self, key: str, text: str) -> None:
        if self._due(key):
            self.logger.error(text)

    def latched(self, text: str) -> None:
        """ERROR, unthrottled, keyed by nothing: the caller logs a latched fault once when it
        latches (not per tick), whatever other lines were throttled just before."""
        self.logger.error(text)


# ----------------------------------------------------------------------------------- diagnostics
def fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return f"{value:.6g}"
    return str(value)


def stats_items(prefix: str, s: Dict[str, float], unit: str = "ms") -> List[Tuple[str, str]]:
    return [(f"{prefix}_p50_{unit}", fmt(s["p50"])), (f"{prefix}_p99_{unit}", fmt(s["p99"])),
            (f"{prefix}_p99.9_{unit}", fmt(s["p999"])), (f"{prefix}_max_{unit}", fmt(s["max"])),
            (f"{prefix}_samples", str(s["n"]))]


class Diagnostics:
    """Publisher of one DiagnosticStatus per call on ``/diagnostics`` (topic contract QoS)."""

    OK, WARN, ERROR, STALE = 0, 1, 2, 3

    def __init__(self, node, hardware_id: str = "pneumatic_axis"):
        from diagnostic_msgs.msg import DiagnosticArray

        from ..topics import DIAGNOSTICS, qos_profile

        self.node = node
        self.hardware_id = hardware_id
        self.pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS.name,
                                         qos_profile(DIAGNOSTICS))
        self.name = node.get_fully_qualified_name().lstrip("/")

    def publish(self, level: int, message: str, items: Sequence[Tuple[str, Any]]) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        st = DiagnosticStatus(level=bytes([level]), name=self.name, message=message,
                              hardware_id=self.hardware_id,
                              values=[KeyValue(key=k, value=fmt(v)) for k, v in items])
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.node.get_clock().now().to_msg()
        self.pub.publish(arr)


def steady_clock():
    from rclpy.clock import Clock, ClockType

    return Clock(clock_type=ClockType.STEADY_TIME)


# -------------------------------------------------------------------------- real-time loop
class SteadyLoop:
    """Calls ``fn()`` every ``period_s`` from its own thread, on absolute steady-clock deadlines.

    The pattern of ros2_control's ``ros2_control_node``: the periodic work runs in a dedicated
    thread that sleeps until the next deadline (``clock_nanosleep`` on CLOCK_MONOTONIC inside
    :func:`time.sleep`) while the executor thread serves parameters, services and the 1 Hz
    diagnostics. An rclpy timer on the EventsExecutor is served by a timer thread of the executor
    (asio) that hands each expiry to the executor thread: two wake-ups per tick (both threads
    take CPU in ``/proc/<pid>/task`` here); this takes one. Measured here, one process alone at
    1 kHz: period p99 1.15 / 1.36 ms against 1.19 / 1.46 ms with the timer, CPU 7 / 5 % against
    11 / 9 % (two runs each). A missed deadline is skipped, not queued, as with an rclpy timer.
    The thread inherits the process' scheduling (SCHED_FIFO when started with ``--realtime``).

    ``fn`` runs with ``lock`` held; whatever else touches the state ``fn`` uses (parameter
    callbacks, lifecycle transitions) takes the same lock. An exception in ``fn`` stops the loop
    and is handed to ``on_error`` (``run_nodes`` then ends the process with it, as an exception
    in a timer callback would). Always on the steady clock: a simulated ``/clock`` does not drive
    it (a real-time loop, like a hardware sampler, runs on wall time).
    """

    def __init__(self, period_s: float, fn: Callable[[], None], lock, name: str = "loop",
                 on_error: Optional[Callable[[BaseException], None]] = None, *,
                 clock_ns: Callable[[], int] = time.monotonic_ns,
                 sleep: Callable[[float], None] = time.sleep):
        import threading

        self.period_ns = int(round(period_s * 1e9))
        self._clock_ns, self._sleep = clock_ns, sleep     # injectable for tests
        self._fn = fn
        self._lock = lock
        self._on_error = on_error or fail_process
        self._stop = threading.Event()
        self._next_ns = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def time_until_next_call(self) -> int:
        """Steady time [ns] until the next deadline (as ``rclpy.timer.Timer``)."""
        return self._next_ns - self._clock_ns()

    def cancel(self) -> None:
        """Stop the loop: ``fn`` is not called again once the caller holds ``lock`` or a running
        call has returned (safe to call with ``lock`` held, e.g. from a parameter callback)."""
        self._stop.set()

    def join(self, timeout: float = 2.0) -> None:
        """:meth:`cancel` and wait for the thread to end (not with ``lock`` held)."""
        import threading

        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout)

    def _run(self) -> None:
        period = self.period_ns
        mono, sleep, lock, fn, stopped = (self._clock_ns, self._sleep, self._lock, self._fn,
                                          self._stop.is_set)
        nxt = mono() + period
        self._next_ns = nxt
        try:
            while not stopped():
                d = nxt - mono()
                if d > 0:
                    sleep(d * 1e-9)
                self._next_ns = nxt + period   # as a timer's during its callback
                with lock:
                    if stopped():
                        break
                    fn()
                nxt += period
                now = mono()
                if now >= nxt:                 # missed deadlines are skipped, not queued
                    nxt += ((now - nxt) // period + 1) * period
        except BaseException as exc:  # noqa: BLE001 - handed to the process, not swallowed
            self._on_error(exc)


_FATAL: List[BaseException] = []
_STOP_FUTURE: List[Any] = []


def fail_process(exc: BaseException) -> None:
    """End the process' spin loop with ``exc`` (re-raised by :func:`run_nodes`)."""
    _FATAL.append(exc)
    if _STOP_FUTURE and not _STOP_FUTURE[0].done():
        _STOP_FUTURE[0].set_result("error")


# -------------------------------------------------------------------------------- spin and main
def install_stop_handlers():
    """SIGINT and SIGTERM complete the returned Future (no exception inside a callback).

    A Python signal handler runs only when the main thread executes Python, and the main thread
    of a node spins in the EventsExecutor's C++ loop until a callback is due: with the periodic
    work in a :class:`SteadyLoop` thread that can be a second (the 1 Hz diagnostics). So the
    signal also goes through ``signal.set_wakeup_fd`` to a small thread that completes the
    Future at once (completing it from another thread wakes the executor here: 0.000 s); the
    handler stays for the same effect where that thread cannot be started.
    """
    import os
    import signal
    import threading

    from rclpy.task import Future

    stop = Future()
    lock = threading.Lock()

    def complete(signum) -> None:
        with lock:
            if not stop.done():
                stop.set_result(signum)

    def handler(signum, _frame):
        complete(signum)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    if threading.current_thread() is threading.main_thread():
        r, w = os.pipe()
        os.set_blocking(w, False)
        try:
            signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        except (ValueError, OSError):
            os.close(r)
            os.close(w)
        else:
            for fd in _WAKEUP_WRITE_FD:    # a previous call's pipe: its watcher sees EOF, ends
                os.close(fd)
            _WAKEUP_WRITE_FD[:] = [w]

            def watch() -> None:
                try:
                    while True:
                        got = os.read(r, 16)
                        if not got:
                            return
                        for signum in got:
                            if signum in (signal.SIGINT, signal.SIGTERM):
                                complete(signum)
                except OSError:
                    return
                finally:
                    os.close(r)

            threading.Thread(target=watch, name="stop_signals", daemon=True).start()
    return stop


#: The write end of the signal wakeup pipe of the last :func:`install_stop_handlers` call.
_WAKEUP_WRITE_FD: List[int] = []


def run_node(factory: Callable[[], Any], name: str, args=None) -> int:
    """``main()`` of a node: returns 0 on a clean stop (SIGINT, SIGTERM), 2 on a config error.

    rclpy's own signal handlers are not installed: on SIGINT they raise KeyboardInterrupt inside
    whatever callback runs (the EventsExecutor then logs a FATAL exception); here the signal
    completes a Future, the spin loop returns, ``node.stop()`` (if any) still has a valid
    context, and the node is destroyed.
    """
    return run_nodes([factory], name, args)


def run_nodes(factories: Sequence[Callable[[], Any]], name: str, args=None,
              before_last: Optional[Callable[[List[Any], Any, Any], None]] = None) -> int:
    """``main()`` of a process of one or more nodes on one EventsExecutor (:func:`run_node` for
    one; the ``axis_container`` for several, as ros2/examples' ``composed.py``).

    The nodes are made in order (``node.start()`` called if it has one, then added to the
    executor); ``before_last(nodes, executor, stop)``, if given, runs before the last factory (it
    may spin the executor). On the way out the nodes are stopped (``node.stop()``) and destroyed
    in reverse order. Exit codes as :func:`run_node`.
    """
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental.events_executor import EventsExecutor
    from rclpy.signals import SignalHandlerOptions

    stop = install_stop_handlers()
    _STOP_FUTURE[:] = [stop]
    _FATAL.clear()
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # noqa: BLE001 - e.g. an unreadable --params-file (RCLError)
        print(f"[ERROR] [{name}]: cannot start: {exc}", file=sys.stderr)
        return EXIT_CONFIG_ERROR
    logger = rclpy.logging.get_logger(name)
    nodes: List[Any] = []
    rc = 0
    try:
        executor = EventsExecutor()
        for i, factory in enumerate(factories):
            if i == len(factories) - 1 and before_last is not None and i > 0:
                before_last(nodes, executor, stop)
                if stop.done() or not rclpy.ok():
                    break
            node = factory()
            nodes.append(node)
            start = getattr(node, "start", None)
            if start is not None:
                start()
            executor.add_node(node)
        # The start-up objects (rclpy, message modules, numpy) never become garbage: frozen, a
        # cyclic collection in the loop traverses only what was allocated since.
        gc.collect()
        gc.freeze()
        while not stop.done() and rclpy.ok():
            executor.spin_until_future_complete(stop, timeout_sec=3600.0)
        if _FATAL:
            raise _FATAL[0]
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ConfigError, ParameterException) as exc:
        logger.error(f"configuration error: {exc}")
        rc = EXIT_CONFIG_ERROR
    except Exception as exc:  # noqa: BLE001 - rclpy errors from a bad params file at node creation
        if type(exc).__name__ == "RCLError":
            logger.error(f"cannot start: {exc}")
            rc = EXIT_CONFIG_ERROR
        else:
            raise
    finally:
        for node in reversed(nodes):
            stop_node = getattr(node, "stop", None)
            if stop_node is not None:
                try:
                    stop_node()
                except Exception:  # noqa: BLE001 - best effort at shutdown
                    pass
            node.destroy_node()
        rclpy.try_shutdown()
    return rc


def monotonic_ns() -> int:
    return time.monotonic_ns()
