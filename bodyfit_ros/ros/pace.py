"""How a node keeps up with its input: the rate it achieves and the frames it drops.

Every node processes the latest input and drops what it could not take (drop-stale
workers, synchronizer overflow). :class:`Pace` turns that into what ``/diagnostics``
shows — frames per second achieved over a recent window and frames dropped — and one
throttled log line when frames are being dropped, so falling behind is never silent.
"""

import threading
import time
from collections import deque

#: Window over which the achieved rate is measured, seconds.
RATE_WINDOW_S = 5.0


class Pace:
    """Rate achieved and frames dropped by one node (thread safe).

    Parameters
    ----------
    log : ThrottledLog
        Where the "falling behind" line goes (once per its period).
    what : str
        What a frame is, for the log line (``'clouds'``, ``'stereo pairs'``).
    """

    def __init__(self, log, what: str = 'frames'):
        self.log = log
        self.what = what
        self._lock = threading.Lock()
        self._done: deque[float] = deque()
        self._dropped_reported = 0

    def frame_done(self, now: float | None = None) -> None:
        """Count one processed frame (monotonic time, seconds)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            self._done.append(now)
            while self._done and now - self._done[0] > RATE_WINDOW_S:
                self._done.popleft()

    @property
    def rate_hz(self) -> float:
        """Frames processed per second over the last :data:`RATE_WINDOW_S`."""
        with self._lock:
            if len(self._done) < 2:
                return 0.0
            span = self._done[-1] - self._done[0]
            return (len(self._done) - 1) / span if span > 0 else 0.0

    def check_dropped(self, dropped: int, detail: str = '') -> int:
        """Log (throttled) when the total of dropped frames grew; returns the growth.

        Parameters
        ----------
        dropped : int
            Frames dropped so far, all causes.
        detail : str
            Appended to the log line (e.g. the last fit time).
        """
        with self._lock:
            new = dropped - self._dropped_reported
            self._dropped_reported = max(dropped, self._dropped_reported)
        if new > 0:
            self.log.warning('falling_behind', f'falling behind: {dropped} {self.what} dropped '
                             f'so far, {self.rate_hz:.1f} processed per second'
                             + (f' ({detail})' if detail else ''))
        return max(new, 0)

    def values(self, dropped: int) -> dict:
        """The diagnostics values: ``rate_hz`` and ``frames_dropped``."""
        return {'rate_hz': f'{self.rate_hz:.2f}', 'frames_dropped': dropped}
