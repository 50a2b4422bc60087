"""Subscriptions taken without a callback: raw rcl handles and polled queues drained by the
node when it needs the messages (one wake-up per sample instead of one per message)."""

from __future__ import annotations

import time


def rcl_subscription(node, msg_class, topic: str, qos):
    """An rcl subscription of ``node`` that no executor sees: the caller takes its messages itself
    (``take_message(msg_class, raw=True) -> (bytes, info dict) or None``; ``info`` has
    ``source_timestamp`` and ``received_timestamp``). This is what ``Node.create_subscription``
    creates inside its Subscription wrapper (rclpy 7.x); AttributeError, TypeError or ImportError
    on an rclpy whose internals differ. Destroy with ``destroy_when_not_in_use()``."""
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.type_support import check_is_valid_msg_type

    check_is_valid_msg_type(msg_class)  # loads the type support
    with node.handle:
        return _rclpy.Subscription(node.handle, msg_class, topic, qos.get_c_qos_profile())


class PolledSubscription:
    """A raw subscription whose messages the node takes when it needs them.

    No executor dispatches it, so an arriving message costs no wake-up of the node's Python thread
    and no callback (the DDS receive thread only queues it). The reader-side queue is the QoS
    ``depth`` (keep last). Used for inputs that are read at a moment of the node's choosing: the
    controller reads the pressures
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
                msg_class, topic, lambda data: q.append((data, time.time_ns())), qos, raw=True
            )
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
        message, or None (the number lets :class:`~pneumatic_cascade.core.commander.CommandGate`
        see a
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
        """The rcl subscription (``get_publisher_count``, ``get_topic_name``)."""
        return self._raw if self._raw is not None else self._sub.handle

    def destroy(self) -> None:
        if self._raw is not None:
            self._raw.destroy_when_not_in_use()
            self._raw = None
        if self._sub is not None:
            self._node.destroy_subscription(self._sub)
            self._sub = None
