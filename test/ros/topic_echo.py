"""A ``ros2 topic echo``-style subscriber process for the loopback tests (no ROS CLI here).

Usage::

    python topic_echo.py [--transient-local] [--best-effort] TYPE:TOPIC [TYPE:TOPIC ...]

TYPE is one of ``JointState``, ``MarkerArray``, ``String``, ``DiagnosticArray``,
``Image`` (summarized: stamp, frame, encoding, size and the nonzero pixels' bounding box).
Prints ``ready`` once subscribed, then one JSON line per message received, with the
topic, the type and a summary of the message (stamps in integer ns). Runs until SIGINT.
"""

import argparse
import json
import signal
import sys


def summarize(kind: str, msg) -> dict:
    """The parts of a message the tests check, as JSON-able values."""
    from bodyfit_ros.ros.conversions import stamp_to_ns

    if kind == 'JointState':
        return {'stamp_ns': stamp_to_ns(msg), 'frame_id': msg.header.frame_id,
                'names': list(msg.name), 'position': [float(p) for p in msg.position]}
    if kind == 'MarkerArray':
        return {'count': len(msg.markers),
                'stamps_ns': sorted({stamp_to_ns(m) for m in msg.markers}),
                'frame_ids': sorted({m.header.frame_id for m in msg.markers}),
                'ns': [m.ns for m in msg.markers], 'ids': [m.id for m in msg.markers],
                'types': sorted({m.type for m in msg.markers}),
                'positions': [[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                              for m in msg.markers],
                'scales': [[m.scale.x, m.scale.y, m.scale.z] for m in msg.markers],
                'orientations': [[m.pose.orientation.x, m.pose.orientation.y,
                                  m.pose.orientation.z, m.pose.orientation.w]
                                 for m in msg.markers]}
    if kind == 'String':
        return {'data': msg.data}
    if kind == 'Image':
        import numpy as np

        pixels = np.frombuffer(bytes(msg.data), np.uint8)
        rows = pixels.reshape(msg.height, msg.step) if msg.height else pixels
        on_rows, on_cols = np.nonzero(rows)
        box = ([int(on_cols.min()), int(on_rows.min()), int(on_cols.max()),
                int(on_rows.max())] if len(on_rows) else [])
        return {'stamp_ns': stamp_to_ns(msg), 'frame_id': msg.header.frame_id,
                'encoding': msg.encoding, 'width': msg.width, 'height': msg.height,
                'values': sorted({int(v) for v in np.unique(pixels)}),
                'nonzero': int(np.count_nonzero(pixels)), 'box': box}
    if kind == 'DiagnosticArray':
        return {'status': [{'name': s.name, 'level': s.level[0], 'message': s.message,
                            'values': {kv.key: kv.value for kv in s.values}}
                           for s in msg.status]}
    raise SystemExit(f'topic_echo: unknown type {kind!r}')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('specs', nargs='+', help='TYPE:TOPIC')
    parser.add_argument('--transient-local', action='store_true')
    parser.add_argument('--best-effort', action='store_true')
    args = parser.parse_args()

    from bodyfit_ros.ros.fastdds import use_large_message_profile

    use_large_message_profile()
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from sensor_msgs.msg import Image, JointState
    from std_msgs.msg import String
    from visualization_msgs.msg import MarkerArray

    from bodyfit_ros.ros.qos import make_qos

    types = {'JointState': JointState, 'MarkerArray': MarkerArray, 'String': String,
             'DiagnosticArray': DiagnosticArray, 'Image': Image}
    qos = make_qos('best_effort' if args.best_effort else 'reliable', 100,
                   'transient_local' if args.transient_local else 'volatile')
    from rclpy.signals import SignalHandlerOptions

    # Our own SIGINT handling (a flag checked between spins): stopping never depends on
    # where in rclpy the signal lands.
    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(True))
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('topic_echo')
    for spec in args.specs:
        kind, _, topic = spec.partition(':')
        if kind not in types or not topic:
            raise SystemExit(f'topic_echo: bad spec {spec!r} (TYPE:TOPIC)')

        def on_message(msg, kind=kind, topic=topic):
            line = {'topic': topic, 'type': kind, **summarize(kind, msg)}
            print(json.dumps(line), flush=True)

        node.create_subscription(types[kind], topic, on_message, qos)
    print('ready', flush=True)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop:
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    sys.exit(0)


if __name__ == '__main__':
    main()
