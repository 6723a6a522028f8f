"""Time synchronisation of N message streams, and a drop-stale worker.

``message_filters`` is not available here (DESIGN.md §2), so this module provides the two
pieces the nodes need. Neither imports rclpy: stamps are integer nanoseconds, messages are
opaque objects, so both are testable without ROS and reusable by every node.

Synchronizer semantics
----------------------
* Every input keeps its messages in stamp order in a bounded buffer (``queue_size`` per
  input; when full, the oldest is dropped with reason ``'overflow'``).
* Stamps must increase on each input: a stamp equal to the last one received on that input
  is dropped as ``'duplicate'``, an older one as ``'out_of_order'``. A message older than
  the newest set already emitted is dropped as ``'stale'``.
* Matching is tried when a message arrives, with that message as the pivot: every other
  input contributes its buffered message nearest in time (ties: the older one). The set
  matches when ``max(stamps) - min(stamps) <= tolerance_ns``; ``tolerance_ns = 0`` is the
  exact mode (identical stamps only).
* On a match the set is emitted and, on every input, the matched message and everything
  older is removed; older messages that never matched are counted as ``'unmatched'``.
  Because the newest arrival is the pivot, the newest complete set wins (latest wins): a
  consumer that falls behind skips sets instead of working through a backlog.
* The callback runs after the internal lock is released, in the thread that called
  :meth:`Synchronizer.add`; the synchronizer never blocks on it. Hand slow work to a
  :class:`LatestWorker` so the subscription callbacks return at once.
* An input that stops (a camera unplugged) while the others go on is visible through
  :meth:`Synchronizer.silent_inputs`; the others' messages do not pile up meanwhile (the
  bounded buffers drop the oldest), and matching resumes with the stopped input's next
  message.

Time jumping back
-----------------
A bag played in a loop restarts its stamps: every input then looks out of order for as
long as the first pass lasted. :class:`TimeJump` notices it (an input older than the
newest by more than a threshold); the node then calls :meth:`Synchronizer.reset` and
restarts whatever else it keyed on stamps.
"""

from __future__ import annotations

import bisect
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from bodyfit_ros.errors import InputError
from bodyfit_ros.settings import Param

#: Reasons a message can be dropped, the keys of :attr:`Synchronizer.dropped`.
DROP_REASONS = ('duplicate', 'out_of_order', 'stale', 'unmatched', 'overflow')


@dataclass(frozen=True)
class DropEvent:
    """One message dropped by the synchronizer.

    Attributes
    ----------
    reason : str
        One of :data:`DROP_REASONS`.
    input_index : int
        Which input it came in on.
    stamp_ns : int
        Its stamp.
    newest_ns : tuple of (int or None)
        The newest stamp received so far on every input, for diagnosis.
    tolerance_ns : int
        The synchronizer's tolerance.
    """

    reason: str
    input_index: int
    stamp_ns: int
    newest_ns: tuple
    tolerance_ns: int

    def describe(self, names: Sequence[str] | None = None) -> str:
        """A one-line explanation naming the inputs."""
        names = list(names or [f'input{i}' for i in range(len(self.newest_ns))])
        newest = ', '.join(f'{n} {s / 1e9:.6f} s' if s is not None else f'{n} none'
                           for n, s in zip(names, self.newest_ns, strict=False))
        what = {
            'duplicate': 'duplicate stamp',
            'out_of_order': 'stamp older than the previous one (out of order)',
            'stale': 'stamp older than the last synchronized set',
            'unmatched': f'no partner within the {self.tolerance_ns / 1e6:g} ms tolerance',
            'overflow': f'no partner within the {self.tolerance_ns / 1e6:g} ms tolerance '
                        '(queue full)',
        }[self.reason]
        return (f'dropped {names[self.input_index]} message at {self.stamp_ns / 1e9:.6f} s: '
                f'{what}; newest stamps: {newest}')


class Synchronizer:
    """Groups messages of N inputs whose stamps agree within a tolerance.

    Parameters
    ----------
    n_inputs : int
        Number of streams (>= 1).
    callback : callable
        ``callback(messages)`` with a tuple of N messages in input order.
    tolerance_ns : int
        Largest spread of stamps in a set, nanoseconds; 0 = exact stamps only.
    queue_size : int
        Buffered messages per input.
    on_drop : callable, optional
        ``on_drop(DropEvent)``, called outside the lock for every dropped message.

    See the module docstring for the exact semantics.
    """

    def __init__(self, n_inputs: int, callback: Callable[[tuple], None],
                 tolerance_ns: int = 0, queue_size: int = 8,
                 on_drop: Callable[[DropEvent], None] | None = None):
        if n_inputs < 1:
            raise InputError(f'n_inputs must be >= 1, got {n_inputs}')
        if tolerance_ns < 0:
            raise InputError(f'tolerance_ns must be >= 0, got {tolerance_ns}')
        if queue_size < 1:
            raise InputError(f'queue_size must be >= 1, got {queue_size}')
        self.n_inputs = int(n_inputs)
        self.tolerance_ns = int(tolerance_ns)
        self.queue_size = int(queue_size)
        self._callback = callback
        self._on_drop = on_drop
        self._lock = threading.Lock()
        self._stamps: list[list[int]] = [[] for _ in range(n_inputs)]
        self._msgs: list[list] = [[] for _ in range(n_inputs)]
        self._last_in: list[int | None] = [None] * n_inputs
        self._last_set_ns: int | None = None
        self._arrival: list[float | None] = [None] * n_inputs   # monotonic, seconds
        self._first_arrival: float | None = None
        #: Messages dropped so far, by reason.
        self.dropped: Counter = Counter()
        #: Sets emitted so far.
        self.matched = 0

    def reset(self) -> None:
        """Forget all buffered messages and stamp history (e.g. after a time jump)."""
        with self._lock:
            for i in range(self.n_inputs):
                self._stamps[i].clear()
                self._msgs[i].clear()
            self._last_in = [None] * self.n_inputs
            self._last_set_ns = None

    def arrival_ages(self, now: float | None = None) -> list[float] | None:
        """Seconds since each input's last message; None before any message.

        An input never heard from counts from the first message of any input.
        """
        now = time.monotonic() if now is None else now
        with self._lock:
            if self._first_arrival is None:
                return None
            return [now - (t if t is not None else self._first_arrival)
                    for t in self._arrival]

    def silent_inputs(self, silent_s: float, now: float | None = None
                      ) -> list[tuple[int, float]]:
        """Inputs that stopped while another one goes on.

        Parameters
        ----------
        silent_s : float
            An input counts as stopped after this long without a message, seconds.
        now : float, optional
            Monotonic time, seconds (default: now).

        Returns
        -------
        list of (int, float)
            ``(input index, seconds since its last message)`` for every input silent for
            more than ``silent_s`` while some other input had a message within
            ``silent_s``; an input never heard from is silent since the first message of
            any input. Empty when everything arrives, or nothing does.
        """
        ages = self.arrival_ages(now)
        if ages is None or min(ages) > silent_s:
            return []                          # all quiet: the source stopped, not a camera
        return [(i, age) for i, age in enumerate(ages) if age > silent_s]

    def input(self, index: int, stamp_of: Callable[[object], int]) -> Callable[[object], None]:
        """A subscription callback feeding input ``index``, ``stamp_of(msg)`` → ns."""
        if not 0 <= index < self.n_inputs:
            raise InputError(f'input index must be in [0, {self.n_inputs}), got {index}')
        return lambda msg: self.add(index, stamp_of(msg), msg)

    def add(self, index: int, stamp_ns: int, msg) -> bool:
        """Offer one message; emits a set (calling the callback) when it completes one.

        Parameters
        ----------
        index : int
            The input.
        stamp_ns : int
            The message's stamp in nanoseconds.
        msg : object
            The message (passed through untouched).

        Returns
        -------
        bool
            True when a set was emitted.
        """
        drops: list[DropEvent] = []
        ready = None
        stamp_ns = int(stamp_ns)
        with self._lock:
            self._arrival[index] = time.monotonic()
            if self._first_arrival is None:
                self._first_arrival = self._arrival[index]
            last = self._last_in[index]
            if last is not None and stamp_ns <= last:
                drops.append(self._drop('duplicate' if stamp_ns == last else 'out_of_order',
                                        index, stamp_ns))
            elif self._last_set_ns is not None and stamp_ns < self._last_set_ns:
                self._last_in[index] = stamp_ns
                drops.append(self._drop('stale', index, stamp_ns))
            else:
                self._last_in[index] = stamp_ns
                self._stamps[index].append(stamp_ns)
                self._msgs[index].append(msg)
                if len(self._stamps[index]) > self.queue_size:
                    old = self._stamps[index].pop(0)
                    self._msgs[index].pop(0)
                    drops.append(self._drop('overflow', index, old))
                ready = self._match(index, stamp_ns, drops)
        if self._on_drop is not None:
            for event in drops:
                self._on_drop(event)
        if ready is not None:
            self._callback(ready)
            return True
        return False

    def _drop(self, reason: str, index: int, stamp_ns: int) -> DropEvent:
        self.dropped[reason] += 1
        return DropEvent(reason, index, stamp_ns, tuple(self._last_in), self.tolerance_ns)

    def _match(self, pivot: int, pivot_ns: int, drops: list) -> tuple | None:
        chosen: list[int] = []
        for j in range(self.n_inputs):
            stamps = self._stamps[j]
            if not stamps:
                return None
            if j == pivot:
                chosen.append(len(stamps) - 1)
                continue
            k = bisect.bisect_left(stamps, pivot_ns)
            candidates = [c for c in (k - 1, k) if 0 <= c < len(stamps)]
            best = min(candidates, key=lambda c: (abs(stamps[c] - pivot_ns), stamps[c]))
            chosen.append(best)
        picked = [self._stamps[j][c] for j, c in enumerate(chosen)]
        if max(picked) - min(picked) > self.tolerance_ns:
            return None
        messages = []
        for j, c in enumerate(chosen):
            for k in range(c):
                drops.append(self._drop('unmatched', j, self._stamps[j][k]))
            messages.append(self._msgs[j][c])
            del self._stamps[j][:c + 1]
            del self._msgs[j][:c + 1]
        self._last_set_ns = max(picked)
        self.matched += 1
        return tuple(messages)


class TimeJump:
    """Notices time jumping back across a node's inputs (a bag looped or restarted).

    Thread safe: every subscription callback offers its message's stamp. Each input
    (``source``) is compared with its own newest stamp only: one input may run ahead of
    another (silhouettes ahead of the slower stereo cloud, by more than the threshold on a
    loaded machine), and that lead is no jump. After a jump every input's history is
    forgotten: the others follow on the new time line.

    Parameters
    ----------
    threshold_s : float
        A stamp older than its input's newest by more than this is a jump back, seconds;
        0 = never.
    """

    def __init__(self, threshold_s: float):
        self.threshold_s = float(threshold_s)
        self._lock = threading.Lock()
        self._newest: dict[str, int] = {}
        #: Jumps seen so far.
        self.jumps = 0

    def check(self, stamp_ns: int, source: str = '') -> int | None:
        """Offer one input's stamp (ns); its input's previous newest if time jumped back.

        None when it did not. After a jump the new stamp is the newest: the new time line
        goes on from it.
        """
        stamp_ns = int(stamp_ns)
        with self._lock:
            newest = self._newest.get(source)
            jumped = (newest is not None and self.threshold_s > 0
                      and stamp_ns < newest - self.threshold_s * 1e9)
            if jumped:
                self._newest = {}
                self.jumps += 1
            self._newest[source] = (stamp_ns if jumped or newest is None
                                    else max(newest, stamp_ns))
        return newest if jumped else None


def describe_jump(before_ns: int, stamp_ns: int, what: str) -> str:
    """The one log line of a time jump: from when to when, and what was reset."""
    return (f'time jumped back from {before_ns / 1e9:.6f} s to {stamp_ns / 1e9:.6f} s '
            f'(bag looped or restarted?): {what} reset')


#: The hand-off parameter every node declares (its workers' ``depth``).
WORKER_PARAMS = (
    Param('worker.queue_depth', 1, 'Frames that may wait for a node\'s worker: 1 = latest '
          'wins (a stale frame is dropped, latency stays bounded); more = a queue (no frame '
          'dropped while it is not full; latency grows while the node is slower than its '
          'input, e.g. a bag played to the end).', min=1, max=1000, read_only=True),
)


class LatestWorker:
    """A thread that processes only the newest submitted item (drop-stale, latest wins).

    ``submit`` never blocks: it replaces a pending, not yet started item (counted in
    :attr:`dropped`). The handler runs in the worker thread, outside the lock. With
    ``depth`` > 1 it is a bounded queue instead: up to ``depth`` items wait, in order, and
    only when it is full is the oldest dropped (nothing is lost while the worker keeps up
    on average; latency grows with the queue).

    Parameters
    ----------
    handler : callable
        ``handler(item)``.
    on_error : callable, optional
        ``on_error(exception)`` for exceptions the handler raises (the worker keeps going).
    name : str
        Thread name.
    depth : int
        Items that may wait (1 = latest wins).
    """

    def __init__(self, handler: Callable[[object], None],
                 on_error: Callable[[BaseException], None] | None = None,
                 name: str = 'latest-worker', depth: int = 1):
        self._handler = handler
        self._on_error = on_error
        self._cond = threading.Condition()
        self._waiting: deque = deque(maxlen=max(1, int(depth)))
        self._stop = False
        self._busy = False
        #: Items replaced before they were processed.
        self.dropped = 0
        #: Items processed.
        self.processed = 0
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def _has_pending(self) -> bool:
        return bool(self._waiting)

    def submit(self, item) -> bool:
        """Queue ``item``; returns True when it replaced an unprocessed item."""
        with self._cond:
            replaced = len(self._waiting) == self._waiting.maxlen
            if replaced:
                self.dropped += 1
            self._waiting.append(item)
            self._cond.notify()
        return replaced

    def wait_idle(self, timeout_s: float = 5.0) -> bool:
        """Wait until nothing is pending or running; True when idle."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._has_pending or self._busy:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._cond.wait(remaining)
        return True

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the thread after the item in progress (pending items are discarded)."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout_s)

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._has_pending and not self._stop:
                    self._cond.wait()
                if self._stop:
                    return
                item = self._waiting.popleft()
                self._busy = True
            try:
                self._handler(item)
            except Exception as err:  # noqa: BLE001 - reported, the worker keeps serving
                if self._on_error is not None:
                    self._on_error(err)
            finally:
                with self._cond:
                    self._busy = False
                    self.processed += 1
                    self._cond.notify_all()
