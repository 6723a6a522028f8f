"""play_bag: publish a rosbag2 bag's messages on their topics in (scaled) real time.

For machines without the ROS 2 CLI (``ros2 bag play``). The stored CDR bytes are
published as they are (``Publisher.publish(bytes)``), so nothing is re-serialized and any
message type whose Python package is installed can be played. Messages go out in log-time
order, message ``i`` at ``t0 + (log_time_i - log_time_0) / rate`` on the monotonic clock.

Examples::

    play_bag bags/demo/stereo
    play_bag bags/demo/stereo --rate 0.5 --loop --topics /stereo/left/image_raw
    play_bag bags/demo/stereo --ros-args -r /stereo/left/image_raw:=/cam/left/image_raw
"""

import argparse
import importlib
import sys
import time
from pathlib import Path

from bodyfit_ros.errors import BagFormatError, InputError
from bodyfit_ros.tools.cli import run_tool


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
    except (ImportError, AttributeError) as err:
        raise BagFormatError(f'message type {msgtype} is not available in this ROS '
                             f'installation') from err


def build_parser() -> argparse.ArgumentParser:
    """The command-line interface."""
    p = argparse.ArgumentParser(
        prog='play_bag',
        description='Publish the messages of a rosbag2 bag (directory or .mcap) on their '
                    'topics in scaled real time, with rclpy (no ROS 2 CLI needed). ROS '
                    'arguments (--ros-args -r ...) go after the options.')
    p.add_argument('bag', type=Path, help='rosbag2 directory or .mcap file')
    p.add_argument('--rate', type=float, default=1.0,
                   help='playback speed factor (default 1.0)')
    p.add_argument('--loop', action='store_true', help='play again and again until Ctrl-C')
    p.add_argument('--topics', nargs='+', default=None, metavar='TOPIC',
                   help='play only these topics (default: all)')
    p.add_argument('--delay', type=float, default=0.5,
                   help='seconds to wait after creating the publishers (default 0.5)')
    p.add_argument('--wait-subscribers', type=float, default=0.0, metavar='TIMEOUT_S',
                   help='before playing, wait up to this long until every publisher has '
                        'a subscriber (default 0: do not wait)')
    p.add_argument('--reliability', choices=('reliable', 'best_effort'), default='reliable',
                   help='publisher QoS reliability (default reliable)')
    p.add_argument('--depth', type=int, default=10, help='publisher queue depth (default 10)')
    return p


def _main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = []
    if '--ros-args' in argv:
        cut = argv.index('--ros-args')
        argv, ros_args = argv[:cut], argv[cut:]
    args = build_parser().parse_args(argv)
    if not args.rate > 0:
        raise InputError(f'--rate must be positive, got {args.rate}')
    if args.depth < 1:
        raise InputError(f'--depth must be >= 1, got {args.depth}')

    from bodyfit_ros.tools.bagio import open_bag

    with open_bag(args.bag) as bag:
        topics = bag.topics
        chosen = list(topics) if args.topics is None else args.topics
        missing = [t for t in chosen if t not in topics]
        if missing:
            raise BagFormatError(f'bag {args.bag} lacks topic(s) {", ".join(missing)}; it has '
                                 f'{", ".join(sorted(topics))}')
        classes = {t: message_class(topics[t].msgtype) for t in chosen}
        count = sum(topics[t].count for t in chosen)
    if count == 0:
        raise BagFormatError(f'bag {args.bag} has no messages on {", ".join(chosen)}')
    return _play(args, ros_args, classes, count)


def _records(path, topics, rate):
    """``(topic, data, offset_s)`` of one pass over the bag, streamed."""
    from bodyfit_ros.tools.bagio import open_bag

    with open_bag(path) as bag:
        first = None
        for topic, _, stamp, data in bag.raw_messages(topics):
            first = stamp if first is None else first
            yield topic, data, (stamp - first) / 1e9 / rate


def _play(args, ros_args, classes, count) -> int:
    try:
        from bodyfit_ros.ros.fastdds import use_large_message_profile
        use_large_message_profile()
    except ImportError:  # the profile helper is optional for playing
        pass
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    rclpy.init(args=['play_bag', *ros_args])
    node = rclpy.create_node('play_bag')
    published = 0
    start = time.monotonic()
    try:
        reliability = (ReliabilityPolicy.RELIABLE if args.reliability == 'reliable'
                       else ReliabilityPolicy.BEST_EFFORT)
        qos = QoSProfile(depth=args.depth, reliability=reliability)
        pubs = {t: node.create_publisher(cls, t, qos) for t, cls in classes.items()}
        node.get_logger().info(f'playing {count} messages on {len(pubs)} topics from '
                               f'{args.bag} at rate {args.rate:g}')
        if args.wait_subscribers > 0:
            deadline = time.monotonic() + args.wait_subscribers
            while (rclpy.ok() and time.monotonic() < deadline
                   and not all(p.get_subscription_count() > 0 for p in pubs.values())):
                time.sleep(0.02)
        time.sleep(max(args.delay, 0.0))
        while rclpy.ok():
            t0 = time.monotonic()
            for topic, data, offset in _records(args.bag, list(classes), args.rate):
                wait = t0 + offset - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                if not rclpy.ok():
                    break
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
    print(f'play_bag: published {published} messages in {time.monotonic() - start:.1f} s',
          file=sys.stderr)
    return 0


def main(argv=None) -> None:
    """Console-script entry point."""
    sys.exit(run_tool('play_bag', _main, argv))


if __name__ == '__main__':
    main()
