"""Diagnostics on ``/diagnostics`` plus throttled logging of problems, in one helper.

A node calls :meth:`Diagnostics.problem` for every bad input (one throttled log line and a
WARN/ERROR status published at once, rate-limited) and :meth:`Diagnostics.ok` after every
good frame; a timer publishes the status periodically with the node's counters, so a
monitor sees both the problem and the recovery.
"""

from __future__ import annotations

import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from bodyfit_ros.ros.throttle import ThrottledLog

#: Status levels as ints (the message's ``level`` is a one-byte ``bytes``).
OK = DiagnosticStatus.OK[0]
WARN = DiagnosticStatus.WARN[0]
ERROR = DiagnosticStatus.ERROR[0]

_LEVEL_LOG = {OK: 'info', WARN: 'warning', ERROR: 'error'}


class Diagnostics:
    """One ``DiagnosticStatus`` for a node, published on ``/diagnostics``.

    Parameters
    ----------
    node : rclpy.node.Node
    name : str, optional
        Status name; defaults to ``'<node name>: <purpose>'`` style ``node.get_name()``.
    period_s : float
        Period of the status timer, seconds (0 = no timer).
    log_period_s : float
        Throttle period of the log lines, seconds.
    hold_s : float
        How long a problem keeps the status at its level after the last occurrence.
    """

    def __init__(self, node: Node, name: str | None = None, period_s: float = 1.0,
                 log_period_s: float = 5.0, hold_s: float = 2.0):
        self.node = node
        self.name = name or f'{node.get_namespace().rstrip("/")}/{node.get_name()}'
        self.hardware_id = node.get_fully_qualified_name()
        self.log = ThrottledLog(node.get_logger(), log_period_s)
        self.hold_s = float(hold_s)
        self._lock = threading.Lock()
        self._problems: dict[str, tuple[int, str, float]] = {}
        self._last_immediate: dict[str, float] = {}
        self._values: dict[str, str] = {}
        self._ok_message = 'waiting for data'
        self.problem_counts: dict[str, int] = {}
        self._pub = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._timer = node.create_timer(period_s, self.publish) if period_s > 0 else None

    def problem(self, key: str, message: str, level: int = WARN) -> None:
        """Report a problem: a throttled log line and a WARN/ERROR status.

        Parameters
        ----------
        key : str
            Kind of problem (``'encoding'``, ``'calibration'``, ``'sync'``, ...).
        message : str
            One line naming what is wrong.
        level : int
            ``WARN`` or ``ERROR``.
        """
        now = time.monotonic()
        self.log.log(_LEVEL_LOG.get(level, 'warning'), key, message)
        with self._lock:
            self._problems[key] = (int(level), message, now)
            self.problem_counts[key] = self.problem_counts.get(key, 0) + 1
            immediate = now - self._last_immediate.get(key, -1e9) >= 0.2
            if immediate:
                self._last_immediate[key] = now
        if immediate:
            self.publish()

    def guard(self, callback):
        """Wrap a subscription callback so an unexpected exception cannot stop the spin.

        The exception becomes an ERROR status and a throttled log line.
        """

        def guarded(*args):
            try:
                return callback(*args)
            except Exception as err:  # noqa: BLE001 - reported; the node keeps serving
                self.problem('internal', f'{getattr(callback, "__name__", "callback")} '
                             f'failed: {type(err).__name__}: {err}', ERROR)
                return None

        return guarded

    def ok(self, message: str = 'ok') -> None:
        """Record that a frame was served correctly."""
        with self._lock:
            self._ok_message = message

    def set_values(self, **values) -> None:
        """Key/values published with the status (counters, rates)."""
        with self._lock:
            self._values.update({k: str(v) for k, v in values.items()})

    def status(self) -> DiagnosticStatus:
        """The current status message."""
        now = time.monotonic()
        with self._lock:
            active = {k: p for k, p in self._problems.items() if now - p[2] <= self.hold_s}
            level = max([p[0] for p in active.values()], default=OK)
            if active:
                message = '; '.join(f'{k}: {p[1]}' for k, p in sorted(active.items()))
            else:
                message = self._ok_message
            values = dict(self._values)
            values.update({f'problems.{k}': str(v) for k, v in self.problem_counts.items()})
        return DiagnosticStatus(
            level=bytes([level]), name=self.name, message=message,
            hardware_id=self.hardware_id,
            values=[KeyValue(key=k, value=v) for k, v in sorted(values.items())])

    def publish(self) -> None:
        """Publish the status now."""
        array = DiagnosticArray()
        array.header.stamp = self.node.get_clock().now().to_msg()
        array.status = [self.status()]
        try:
            self._pub.publish(array)
        except Exception:  # noqa: BLE001 - during shutdown the context may be gone
            pass
