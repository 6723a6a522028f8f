"""Synchronizer semantics (exact, approximate, latest wins, drops) and the drop-stale worker."""

import threading
import time

import pytest

from bodyfit_ros.errors import InputError
from bodyfit_ros.ros.sync import LatestWorker, Synchronizer, TimeJump, describe_jump

MS = 1_000_000


def make(n=2, tol_ms=0.0, queue=8):
    sets, drops = [], []
    sync = Synchronizer(n, sets.append, tolerance_ns=int(tol_ms * MS), queue_size=queue,
                        on_drop=drops.append)
    return sync, sets, drops


def test_exact_mode_pairs_identical_stamps_only():
    sync, sets, drops = make()
    sync.add(0, 100 * MS, 'L100')
    sync.add(1, 101 * MS, 'R101')
    assert sets == []
    sync.add(1, 133 * MS, 'R133')
    sync.add(0, 133 * MS, 'L133')
    assert sets == [('L133', 'R133')]
    # the unmatched older ones were dropped when the newer set matched
    assert sorted(d.reason for d in drops) == ['unmatched', 'unmatched']
    assert sync.dropped['unmatched'] == 2 and sync.matched == 1


def test_approximate_mode_within_tolerance():
    sync, sets, _ = make(tol_ms=5)
    sync.add(0, 100 * MS, 'L')
    sync.add(1, 104 * MS, 'R')
    assert sets == [('L', 'R')]
    sync.add(0, 200 * MS, 'L2')
    sync.add(1, 206 * MS, 'R2')  # 6 ms apart: no set
    assert len(sets) == 1


def test_nearest_partner_is_chosen_and_order_is_kept():
    sync, sets, _ = make(n=3, tol_ms=10)
    sync.add(0, 100 * MS, 'a100')
    sync.add(1, 95 * MS, 'b95')
    sync.add(1, 103 * MS, 'b103')  # a100-b103 but input 2 missing
    sync.add(2, 101 * MS, 'c101')
    assert sets == [('a100', 'b103', 'c101')]


def test_latest_wins_after_a_backlog():
    sync, sets, drops = make(queue=10)
    for k in range(5):
        sync.add(0, k * 33 * MS, f'L{k}')
    sync.add(1, 4 * 33 * MS, 'R4')     # the newest left matches; older lefts are skipped
    assert sets == [('L4', 'R4')]
    assert [d.reason for d in drops] == ['unmatched'] * 4
    sync.add(1, 2 * 33 * MS, 'R2')      # older than the emitted set: out of order
    assert drops[-1].reason == 'out_of_order'


def test_duplicates_out_of_order_and_stale_are_dropped_with_reasons():
    sync, sets, drops = make()
    sync.add(0, 10 * MS, 'a')
    sync.add(0, 10 * MS, 'dup')
    sync.add(0, 5 * MS, 'old')
    assert [d.reason for d in drops] == ['duplicate', 'out_of_order']
    sync.add(1, 10 * MS, 'b')
    assert sets == [('a', 'b')]
    sync.add(0, 20 * MS, 'c')
    sync.add(1, 15 * MS, 'late')  # newer than input 1's last but not matching; kept
    sync.add(0, 30 * MS, 'd')
    sync.add(1, 30 * MS, 'e')
    assert sets[-1] == ('d', 'e')
    assert 'within the 0 ms tolerance' in drops[-1].describe(['left', 'right'])


def test_stale_message_older_than_the_last_set():
    sync, sets, drops = make(n=2, tol_ms=10)
    sync.add(0, 100 * MS, 'a')
    sync.add(1, 105 * MS, 'b')
    assert sets
    sync.add(0, 102 * MS, 'c')  # after input 0's last (100) but before the set's 105
    assert drops[-1].reason == 'stale'


def test_queue_overflow_bounds_memory():
    sync, _, drops = make(queue=3)
    for k in range(6):
        sync.add(0, k * MS, k)
    assert [d.reason for d in drops] == ['overflow'] * 3
    assert len(sync._stamps[0]) == 3


def test_callback_runs_outside_the_lock():
    seen = []

    def callback(msgs):
        # re-entrant use from the callback would deadlock if the lock were held
        seen.append(sync.add(0, 10**12, 'x'))

    sync = Synchronizer(2, callback)
    sync.add(0, 1, 'a')
    sync.add(1, 1, 'b')
    assert seen == [False]


def test_bad_arguments():
    with pytest.raises(InputError):
        Synchronizer(0, print)
    with pytest.raises(InputError):
        Synchronizer(2, print, tolerance_ns=-1)
    with pytest.raises(InputError):
        Synchronizer(2, print).input(2, int)


def test_latest_worker_drops_stale_items():
    gate = threading.Event()
    done = []

    def handler(item):
        gate.wait(5)
        done.append(item)

    worker = LatestWorker(handler)
    worker.submit(0)
    time.sleep(0.1)            # 0 is being processed (blocked on the gate)
    for k in range(1, 6):
        worker.submit(k)       # 1..4 are replaced by their successors
    gate.set()
    assert worker.wait_idle(5)
    worker.stop()
    assert done == [0, 5]
    assert worker.dropped == 4 and worker.processed == 2


def test_latest_worker_reports_errors_and_keeps_going():
    errors, done = [], []

    def handler(item):
        if item == 'bad':
            raise ValueError('boom')
        done.append(item)

    worker = LatestWorker(handler, on_error=errors.append)
    worker.submit('bad')
    worker.wait_idle()
    worker.submit('good')
    worker.wait_idle()
    worker.stop()
    assert done == ['good'] and isinstance(errors[0], ValueError)


# -- faults: a camera that stops, time jumping back ---------------------------------------
def test_silent_inputs_name_the_stopped_camera_only_while_the_other_goes_on():
    sync, sets, _ = make(queue=4)
    assert sync.silent_inputs(1.0) == [] and sync.arrival_ages() is None
    t0 = time.monotonic()
    sync.add(0, 100 * MS, 'L')
    sync.add(1, 100 * MS, 'R')
    assert sync.silent_inputs(1.0, now=t0 + 0.5) == []
    # the right camera stops, the left goes on: its images are dropped, never queued
    time.sleep(1.2)
    for k in range(1, 20):
        sync.add(0, (100 + 33 * k) * MS, f'L{k}')
    assert len(sets) == 1 and sum(sync.dropped.values()) >= 15
    now = time.monotonic()
    silent = sync.silent_inputs(1.0, now=now)
    assert [i for i, _ in silent] == [1] and silent[0][1] >= 1.2
    # nothing at all for longer than the timeout: the source stopped, no camera is named
    assert sync.silent_inputs(1.0, now=now + 5.0) == []
    # the camera comes back: pairs are served again at once
    sync.add(1, (100 + 33 * 19) * MS, 'R19')
    assert sets[-1] == ('L19', 'R19') and sync.silent_inputs(1.0) == []


def test_silent_inputs_count_a_camera_never_heard_from():
    sync, _, _ = make()
    t0 = time.monotonic()
    sync.add(0, 1 * MS, 'L')
    assert sync.silent_inputs(0.5, now=t0 + 0.1) == []
    time.sleep(1.2)
    sync.add(0, 2 * MS, 'L2')
    assert [i for i, _ in sync.silent_inputs(1.0, now=time.monotonic())] == [1]


def test_time_jump_is_seen_once_and_the_new_time_line_goes_on():
    jump = TimeJump(1.0)
    assert jump.check(10 * 10**9) is None
    assert jump.check(int(9.5 * 10**9)) is None          # out of order, not a jump
    assert jump.check(12 * 10**9) is None
    assert jump.check(1 * 10**9) == 12 * 10**9 and jump.jumps == 1
    assert jump.check(int(1.1 * 10**9)) is None          # the new line, not a second jump
    assert jump.check(int(0.5 * 10**9)) is None           # within the threshold
    never = TimeJump(0.0)
    assert never.check(10**12) is None and never.check(0) is None and never.jumps == 0
    line = describe_jump(12 * 10**9, 10**9, 'synchronizer')
    assert line == ('time jumped back from 12.000000 s to 1.000000 s (bag looped or '
                    'restarted?): synchronizer reset')


def test_latest_worker_with_a_depth_queues_in_order_and_drops_the_oldest_when_full():
    import threading

    started, gate, done = threading.Event(), threading.Event(), []

    def handler(item):
        started.set()
        gate.wait(5)
        done.append(item)

    worker = LatestWorker(handler, depth=3)
    worker.submit(0)
    assert started.wait(5)     # 0 is being processed (blocked on the gate)
    replaced = [worker.submit(k) for k in range(1, 6)]
    gate.set()
    assert worker.wait_idle(5)
    worker.stop()
    assert replaced == [False, False, False, True, True]
    assert done == [0, 3, 4, 5]      # 1 and 2, the oldest waiting, made room
    assert worker.dropped == 2 and worker.processed == 4


def test_time_jump_compares_each_input_with_its_own_history():
    jump = TimeJump(1.0)
    assert jump.check(10 * 10**9, 'left') is None
    assert jump.check(2 * 10**9, 'cloud') is None        # a slower input, far behind: no jump
    assert jump.check(3 * 10**9, 'cloud') is None
    assert jump.check(1 * 10**9, 'left') == 10 * 10**9   # its own history went back
    assert jump.jumps == 1
    assert jump.check(int(2.5 * 10**9), 'cloud') is None  # history forgotten at the jump
