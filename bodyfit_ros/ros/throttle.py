"""Throttled, keyed logging: one line per problem per period, never a flood.

A node meeting the same bad input at 30 Hz logs it once per ``period_s`` per key and says
how many repeats it suppressed. Kept free of rclpy (any ``log(message)`` callable works),
so it is testable with a fake clock.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable


class ThrottledLog:
    """Log a message for a key at most once per period.

    Parameters
    ----------
    logger : object
        Anything with ``debug``, ``info``, ``warning`` and ``error`` methods taking one
        string (an rclpy ``RcutilsLogger``, a ``logging.Logger``).
    period_s : float
        Minimum time between two lines of the same key, seconds.
    clock : callable
        Monotonic time in seconds (injectable for tests).
    """

    def __init__(self, logger, period_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic):
        self.logger = logger
        self.period_s = float(period_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def log(self, level: str, key: str, message: str) -> bool:
        """Log ``message`` at ``level`` unless ``key`` was logged within the period.

        Parameters
        ----------
        level : {'debug', 'info', 'warning', 'error'}
        key : str
            Identifies the problem (e.g. ``'encoding'``); keys are throttled independently.
        message : str

        Returns
        -------
        bool
            True when a line was written.
        """
        now = self._clock()
        with self._lock:
            last = self._last.get(key)
            if last is not None and now - last < self.period_s:
                self._suppressed[key] = self._suppressed.get(key, 0) + 1
                return False
            suppressed = self._suppressed.pop(key, 0)
            self._last[key] = now
        if suppressed:
            message = f'{message} [{suppressed} similar message(s) suppressed]'
        # One call site per severity: rclpy's logger refuses a call site whose severity
        # changes between calls.
        if level == 'error':
            self.logger.error(message)
        elif level == 'warning':
            self.logger.warning(message)
        elif level == 'info':
            self.logger.info(message)
        else:
            self.logger.debug(message)
        return True

    def warning(self, key: str, message: str) -> bool:
        """``log('warning', key, message)``."""
        return self.log('warning', key, message)

    def error(self, key: str, message: str) -> bool:
        """``log('error', key, message)``."""
        return self.log('error', key, message)

    def info(self, key: str, message: str) -> bool:
        """``log('info', key, message)``."""
        return self.log('info', key, message)
