"""``main()`` of a node process, after ros2/demos: init, nodes, spin, a clean stop on SIGINT and
SIGTERM (exit 0), a configuration error as one line naming key and value (exit 2), destroy,
shutdown. :func:`run_nodes` runs several nodes on one EventsExecutor (the ``axis_container``);
the loop waits on a stop Future with a timeout (``spin()`` without one dispatched no timers and
ignored signals on the rclpy wheels)."""

from __future__ import annotations

import gc
import sys
from typing import Any, Callable, List, Optional, Sequence

from ..core.config import ConfigError

#: Exit code of a node that refused its configuration.
EXIT_CONFIG_ERROR = 2


_FATAL: List[BaseException] = []


_STOP_FUTURE: List[Any] = []


def fail_process(exc: BaseException) -> None:
    """End the process' spin loop with ``exc`` (re-raised by :func:`run_nodes`)."""
    _FATAL.append(exc)
    if _STOP_FUTURE and not _STOP_FUTURE[0].done():
        _STOP_FUTURE[0].set_result("error")


def install_stop_handlers():
    """SIGINT and SIGTERM complete the returned Future (no exception inside a callback).

    A Python signal handler runs only when the main thread executes Python, and the main thread
    of a node spins in the EventsExecutor's C++ loop until a callback is due: with the periodic
    work in a :class:`SteadyLoop` thread that can be a second (the 1 Hz diagnostics). So the
    signal also goes through ``signal.set_wakeup_fd`` to a small thread that completes the
    Future at once (completing it from another thread wakes the executor); the handler stays
    for the same effect where that thread cannot be started.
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
            for fd in _WAKEUP_WRITE_FD:  # a previous call's pipe: its watcher sees EOF, ends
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
    whatever callback runs (the EventsExecutor then logs a FATAL exception); instead the signal
    completes a Future, the spin loop returns, ``node.stop()`` (if any) still has a valid
    context, and the node is destroyed.
    """
    return run_nodes([factory], name, args)


def run_nodes(
    factories: Sequence[Callable[[], Any]],
    name: str,
    args=None,
    before_last: Optional[Callable[[List[Any], Any, Any], None]] = None,
) -> int:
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
