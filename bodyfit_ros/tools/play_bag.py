"""play_bag: publish a rosbag2 bag's messages on their topics in (scaled) real time.

For machines without the ROS 2 CLI (``ros2 bag play``). The stored CDR bytes are
published as they are (``Publisher.publish(bytes)``), so nothing is re-serialized and any
message type whose Python package is installed can be played. Messages go out in log-time
order, message ``i`` at ``t0 + (log_time_i - begin) / rate`` on the monotonic clock, where
``begin`` is the first played message's log time plus ``--start-offset``.

Bags other tools wrote play too: rosbag2 directories with sqlite3 or MCAP storage
(``ros2 bag record``, rosbags), uncompressed or zstd-compressed per file or per message,
and single ``.mcap`` files with zstd, lz4 or no chunk compression (the ``mcap`` writer,
Foxglove): :mod:`bodyfit_ros.tools.bagio` reads them all.

Options as ``ros2 bag play``'s where they exist:

- ``--clock [HZ]`` publishes ``/clock`` (rosgraph_msgs/Clock) at HZ (40 without a value,
  the default of ``ros2 bag play --clock``) in real time, carrying the bag's time
  ``begin + rate * (now - t0)``, for nodes started with ``-p use_sim_time:=true``. Ticks
  fall on the bag's time grid ``begin + k * rate / HZ`` and are interleaved with the
  messages in time order (one thread), plus one final tick at the last message's time.
  The publisher is reliable with depth 1, so it matches the best-effort subscription of
  rclpy's and rclcpp's time source as well as reliable ones.
- ``--start-offset SEC`` starts SEC seconds (of bag time) after the first message.
- ``--remap FROM:=TO`` (``-m``) publishes bag topic FROM as TO; the ``--ros-args -r``
  rules apply after these, as to any node.

Examples::

    play_bag bags/demo/stereo
    play_bag bags/demo/stereo --rate 0.5 --loop --topics /stereo/left/image_raw
    play_bag bags/demo/stereo --clock --start-offset 1.5
    play_bag bags/demo/stereo --remap /stereo/left/image_raw:=/cam/left/image_raw
    play_bag bags/demo/stereo --ros-args -r /stereo/left/image_raw:=/cam/left/image_raw
"""

import argparse
import importlib
import sys
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

from bodyfit_ros.errors import BagFormatError, InputError
from bodyfit_ros.tools.cli import run_tool

#: ``--clock`` without a value: ``ros2 bag play``'s default frequency, Hz.
DEFAULT_CLOCK_HZ = 40.0
CLOCK_TOPIC = '/clock'


def message_class(msgtype: str):
    """The rclpy message class of ``'pkg/msg/Name'``.

    Raises
    ------
    BagFormatError
        The type's Python package is not installed.
    """
    pkg, _, name = msgtype.replace('/msg/', '/').partition('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.msg'), name)
    except (ImportError, AttributeError, ValueError) as err:
        raise BagFormatError(f'message type {msgtype!r} is not available in this ROS '
                             f'installation') from err


def parse_remaps(rules: Iterable[str], topics: Iterable[str]) -> dict[str, str]:
    """``{bag topic: published name}`` from ``FROM:=TO`` rules.

    Parameters
    ----------
    rules : iterable of str
        ``FROM:=TO``; FROM is a played topic of the bag (the leading ``/`` may be
        omitted), TO a valid ROS topic name (relative names resolve in the node's
        namespace, as for any publisher).
    topics : iterable of str
        The played topics.

    Raises
    ------
    InputError
        A rule without ``:=``, a FROM that is not a played topic or is given twice, or an
        invalid TO.
    """
    from rclpy.exceptions import InvalidTopicNameException
    from rclpy.validate_topic_name import validate_topic_name

    played = set(topics)
    remaps: dict[str, str] = {}
    for rule in rules:
        source, sep, target = rule.partition(':=')
        if not sep or not source or not target:
            raise InputError(f'--remap {rule!r}: expected FROM:=TO')
        source = source if source.startswith('/') else '/' + source
        if source not in played:
            raise InputError(f'--remap {rule!r}: {source} is not a played topic (played: '
                             f'{", ".join(sorted(played))})')
        if source in remaps:
            raise InputError(f'--remap: {source} is remapped twice')
        try:
            validate_topic_name(target)
        except InvalidTopicNameException as err:
            raise InputError(f'--remap {rule!r}: {str(err).splitlines()[0]}') from None
        remaps[source] = target
    return remaps


def playback_events(records: Iterable[tuple[str, bytes, int]], begin_ns: int, rate: float,
                    clock_hz: float = 0.0) -> Iterator[tuple[float, str, object]]:
    """The player's schedule: messages and clock ticks in time order.

    Parameters
    ----------
    records : iterable of (topic, data, log_time_ns)
        In log-time order, none before ``begin_ns``.
    begin_ns : int
        Bag time at the start of playing, ns.
    rate : float
        Playback speed factor (> 0).
    clock_hz : float
        Clock ticks per real second (0 = none).

    Yields
    ------
    offset_s : float
        Real seconds after the start: ``(bag_time - begin) / rate``.
    kind : {'message', 'clock'}
    payload : (topic, data) or int
        The message, or the clock's bag time in ns.
    """
    step_ns = 1e9 * rate / clock_hz if clock_hz > 0 else None
    tick = 0
    last = None
    for topic, data, stamp in records:
        while step_ns is not None and begin_ns + round(tick * step_ns) <= stamp:
            at = begin_ns + round(tick * step_ns)
            yield (at - begin_ns) / 1e9 / rate, 'clock', at
            tick += 1
        yield (stamp - begin_ns) / 1e9 / rate, 'message', (topic, data)
        last = stamp
    if step_ns is not None and last is not None:
        yield (last - begin_ns) / 1e9 / rate, 'clock', last


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(
        prog='play_bag',
        description='Publish the messages of a rosbag2 bag (directory with sqlite3 or MCAP '
                    'storage, or a .mcap file; compressed or not) on their topics in scaled '
                    'real time, with rclpy (no ROS 2 CLI needed). ROS arguments '
                    '(--ros-args -r ...) go after the options.')
    p.add_argument('bag', type=Path, help='rosbag2 directory, .mcap or .db3 file')
    p.add_argument('--rate', '-r', type=float, default=1.0,
                   help='playback speed factor (default 1.0)')
    p.add_argument('--loop', '-l', action='store_true',
                   help='play again and again until Ctrl-C')
    p.add_argument('--topics', nargs='+', default=None, metavar='TOPIC',
                   help='play only these topics (default: all)')
    p.add_argument('--remap', '-m', nargs='+', action='extend', default=[],
                   metavar='FROM:=TO', help='publish bag topic FROM as TO')
    p.add_argument('--clock', type=float, nargs='?', const=DEFAULT_CLOCK_HZ, default=None,
                   metavar='HZ', help='publish /clock (rosgraph_msgs/Clock) with the bag\'s '
                   f'time at HZ (default {DEFAULT_CLOCK_HZ:g} when given without a value), '
                   'for nodes with use_sim_time')
    p.add_argument('--start-offset', type=float, default=0.0, metavar='SEC',
                   help='start this many seconds of bag time after the first message')
    p.add_argument('--delay', type=float, default=0.5,
                   help='seconds to wait after creating the publishers (default 0.5)')
    p.add_argument('--wait-subscribers', type=float, default=0.0, metavar='TIMEOUT_S',
                   help='before playing, wait up to this long until every publisher (and '
                        '/clock\'s) has a subscriber (default 0: do not wait)')
    p.add_argument('--reliability', choices=('reliable', 'best_effort'), default='reliable',
                   help='publisher QoS reliability (default reliable)')
    p.add_argument('--depth', type=int, default=10, help='publisher queue depth (default 10)')
    return p


def _check_options(args) -> None:
    if not args.rate > 0 or args.rate == float('inf'):
        raise InputError(f'--rate must be positive and finite, got {args.rate}')
    if args.depth < 1:
        raise InputError(f'--depth must be >= 1, got {args.depth}')
    if args.clock is not None and not 0 < args.clock < float('inf'):
        raise InputError(f'--clock must be a positive frequency in Hz, got {args.clock}')
    if not 0 <= args.start_offset < float('inf'):
        raise InputError(f'--start-offset must be >= 0 seconds, got {args.start_offset}')


def _main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = []
    if '--ros-args' in argv:
        cut = argv.index('--ros-args')
        argv, ros_args = argv[:cut], argv[cut:]
    args = build_parser().parse_args(argv)
    _check_options(args)
    args.clock = args.clock or 0.0   # 0 = no /clock

    from bodyfit_ros.tools.bagio import open_bag

    with open_bag(args.bag) as bag:
        topics = bag.topics
        chosen = list(topics) if args.topics is None else args.topics
        missing = [t for t in chosen if t not in topics]
        if missing:
            raise BagFormatError(f'bag {args.bag} lacks topic(s) {", ".join(missing)}; it has '
                                 f'{", ".join(sorted(topics))}')
        classes = {t: message_class(topics[t].msgtype) for t in chosen}
        first_ns = bag.first_log_time(chosen)
    if first_ns is None:
        raise BagFormatError(f'bag {args.bag} has no messages on {", ".join(chosen)}')
    remaps = parse_remaps(args.remap, chosen)
    if args.clock and CLOCK_TOPIC in {remaps.get(t, t) for t in chosen}:
        raise InputError(f'the played topics include {CLOCK_TOPIC}: leave it out (--topics) '
                         'or play without --clock')
    begin_ns = first_ns + round(args.start_offset * 1e9)
    with open_bag(args.bag) as bag:
        count = bag.count_messages(chosen, start_ns=begin_ns)
    if count == 0:
        raise BagFormatError(f'bag {args.bag} has no messages on {", ".join(chosen)} after '
                             f'--start-offset {args.start_offset:g} s')
    return _play(args, ros_args, classes, remaps, begin_ns, count)


def _records(path, topics, begin_ns):
    """``(topic, data, log_time_ns)`` of one pass over the bag from ``begin_ns``, streamed."""
    from bodyfit_ros.tools.bagio import open_bag

    with open_bag(path) as bag:
        for topic, _, stamp, data in bag.raw_messages(topics, start_ns=begin_ns):
            yield topic, data, stamp


def _play(args, ros_args, classes, remaps, begin_ns, count) -> int:
    try:
        from bodyfit_ros.ros.fastdds import use_large_message_profile
        use_large_message_profile()
    except ImportError:  # the profile helper is optional for playing
        pass
    import rclpy
    from builtin_interfaces.msg import Time
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    rclpy.init(args=['play_bag', *ros_args])
    node = rclpy.create_node('play_bag')
    published = ticks = 0
    start = time.monotonic()
    try:
        reliability = (ReliabilityPolicy.RELIABLE if args.reliability == 'reliable'
                       else ReliabilityPolicy.BEST_EFFORT)
        qos = QoSProfile(depth=args.depth, reliability=reliability)
        pubs = {t: node.create_publisher(cls, remaps.get(t, t), qos)
                for t, cls in classes.items()}
        clock_pub = (node.create_publisher(
            Clock, CLOCK_TOPIC, QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
            if args.clock else None)
        renamed = ''.join(f'; {t} as {p.topic_name}' for t, p in pubs.items()
                          if p.topic_name != t)
        node.get_logger().info(
            f'playing {count} messages on {len(pubs)} topics from {args.bag} at rate '
            f'{args.rate:g}' + (f' from {args.start_offset:g} s' if args.start_offset else '')
            + (f', {CLOCK_TOPIC} at {args.clock:g} Hz' if clock_pub else '') + renamed)
        if args.wait_subscribers > 0:
            deadline = time.monotonic() + args.wait_subscribers
            while (rclpy.ok() and time.monotonic() < deadline
                   and not all(p.get_subscription_count() > 0
                               for p in [*pubs.values(), *([clock_pub] if clock_pub else [])])):
                time.sleep(0.02)
        time.sleep(max(args.delay, 0.0))
        while rclpy.ok():
            t0 = time.monotonic()
            for offset, kind, payload in playback_events(
                    # from the start: None, so a damaged bag is told (bagio counts)
                    _records(args.bag, list(classes),
                             begin_ns if args.start_offset else None), begin_ns, args.rate,
                    args.clock):
                wait = t0 + offset - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                if not rclpy.ok():
                    break
                if kind == 'clock':
                    clock_pub.publish(Clock(clock=Time(sec=payload // 1_000_000_000,
                                                       nanosec=payload % 1_000_000_000)))
                    ticks += 1
                else:
                    topic, data = payload
                    pubs[topic].publish(data)
                    published += 1
            if not args.loop:
                break
        # Let reliable transport deliver the last messages before the node goes away.
        time.sleep(0.2)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print(f'play_bag: published {published} messages'
          + (f' and {ticks} clock ticks' if args.clock else '')
          + f' in {time.monotonic() - start:.1f} s', file=sys.stderr)
    return 0


def main(argv=None) -> None:
    """Console-script entry point."""
    sys.exit(run_tool('play_bag', _main, argv))


if __name__ == '__main__':
    main()
