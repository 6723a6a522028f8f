"""play_bag's schedule: message and /clock tick times, a known answer (no ROS)."""

import pytest

from bodyfit_ros.errors import InputError
from bodyfit_ros.tools.play_bag import parse_remaps, playback_events

S = 1_000_000_000


def test_messages_and_ticks_interleave_on_the_bag_time_grid():
    records = [('/a', b'1', 10 * S), ('/b', b'2', 10 * S + S // 4), ('/a', b'3', 11 * S)]
    events = list(playback_events(records, begin_ns=10 * S, rate=2.0, clock_hz=4.0))
    # 4 ticks per real second at rate 2: one tick per 0.5 s of bag time
    assert events == [
        (0.0, 'clock', 10 * S), (0.0, 'message', ('/a', b'1')),
        (0.125, 'message', ('/b', b'2')),
        (0.25, 'clock', 10 * S + S // 2), (0.5, 'clock', 11 * S),
        (0.5, 'message', ('/a', b'3')), (0.5, 'clock', 11 * S)]


def test_without_clock_only_messages_from_the_offset():
    records = [('/a', b'x', 5 * S + S // 2)]
    assert list(playback_events(records, begin_ns=5 * S, rate=0.5)) == [
        (1.0, 'message', ('/a', b'x'))]


def test_remap_rules():
    assert parse_remaps(['a:=/b', '/c:=d'], ['/a', '/c']) == {'/a': '/b', '/c': 'd'}
    for rule in ('a', ':=b', 'a:=', '/x:=/y', 'a:=/b c'):
        with pytest.raises(InputError):
            parse_remaps([rule], ['/a'])
    with pytest.raises(InputError, match='twice'):
        parse_remaps(['a:=/b', '/a:=/c'], ['/a'])
