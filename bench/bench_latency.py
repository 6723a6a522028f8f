"""End-to-end latency image → points2 across processes at the camera rate.

Run: .venv/bin/python bench/bench_latency.py [--seconds 10] [--rate 30] [--sizes 320x240,640x480]

This process publishes raw rgb8 pairs (+ camera infos) stamped with the wall-clock time of
publication at ``--rate`` Hz; ``stereo_node`` runs in its own process (shipped Fast DDS
profile); this process receives ``points2`` and records, per cloud, receive time minus the
stamp: the whole path (serialisation, transport, synchronisation, rectification, SGBM,
points, cloud message, transport back). Frames the node skips (latest wins) are counted.
"""

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / 'test' / 'ros'))


def run(width, height, seconds, rate_hz, node_args=(), verbose=False):
    from nodes_util import NodeProcess, TestNode, wait_until
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2

    from bodyfit_ros.ros import conversions as conv
    from bodyfit_ros.vision.camera import StereoCameraModel
    from bodyfit_ros.vision.scenes import make_rig, render_pair

    rig = StereoCameraModel(*make_rig(width, height, distortion=(-0.06, 0.015, 0, 0, 0)))
    scene = render_pair(rig, noise_sigma=2.0)
    latencies = []
    with NodeProcess('stereo_node', ['-r', '__ns:=/lat', *node_args]) as proc, \
            TestNode('lat') as t:
        pubs = {k: t.publisher(Image if 'image' in k else CameraInfo, f'/lat/{k}')
                for k in ('left/image_raw', 'right/image_raw', 'left/camera_info',
                          'right/camera_info')}

        def on_cloud(msg):
            latencies.append((time.time_ns() - conv.stamp_to_ns(msg)) / 1e6)

        from bodyfit_ros.ros.qos import make_qos
        t.node.create_subscription(PointCloud2, '/lat/points2', on_cloud,
                                   make_qos('reliable', 10))
        assert t.wait_for_subscribers(pubs.values()), proc.output()
        assert wait_until(lambda: t.node.count_publishers('/lat/points2'), 20)
        infos = [conv.calibration_to_camera_info(c) for c in (rig.left.calibration,
                                                              rig.right.calibration)]
        lmsg = conv.numpy_to_image(scene['left'], 'rgb8', frame_id='left')
        rmsg = conv.numpy_to_image(scene['right'], 'rgb8', frame_id='right')
        for msg, topic in zip(infos, ('left/camera_info', 'right/camera_info'), strict=True):
            pubs[topic].publish(msg)

        def publish_pair():
            stamp = conv.ns_to_stamp(time.time_ns())
            lmsg.header.stamp = rmsg.header.stamp = stamp
            pubs['left/image_raw'].publish(serialize_message(lmsg))
            pubs['right/image_raw'].publish(serialize_message(rmsg))

        def publish_infos():
            for msg, topic in zip(infos, ('left/camera_info', 'right/camera_info'),
                                  strict=True):
                pubs[topic].publish(msg)

        # warm-up: 1 s at the rate with infos on every frame (discovery may eat the first)
        t0 = time.monotonic()
        for k in range(int(rate_hz)):
            publish_infos()
            publish_pair()
            time.sleep(max(0.0, t0 + (k + 1) / rate_hz - time.monotonic()))
        time.sleep(0.3)
        latencies.clear()
        sent = 0
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            if sent % int(rate_hz) == 0:
                publish_infos()
            publish_pair()
            sent += 1
            time.sleep(max(0.0, t0 + sent / rate_hz - time.monotonic()))
        time.sleep(0.5)
        if verbose:
            print(proc.output()[-2000:])
    lat = np.array(latencies)
    return sent, lat


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--rate', type=float, default=30.0)
    parser.add_argument('--sizes', default='320x240,640x480')
    parser.add_argument('--verbose', action='store_true', help="print the node's log")
    parser.add_argument('--param', action='append', default=[],
                        help='node parameter NAME:=VALUE (repeatable)')
    args = parser.parse_args()
    node_args = [a for p in args.param for a in ('-p', p)]
    os.environ.setdefault('ROS_DOMAIN_ID', str(150 + os.getpid() % 50))
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    print(f'cpus {os.cpu_count()}, load average {os.getloadavg()[0]:.2f}')
    for size in args.sizes.split(','):
        w, h = (int(v) for v in size.split('x'))
        sent, lat = run(w, h, args.seconds, args.rate, node_args, args.verbose)
        if len(lat) == 0:
            print(f'{size}: no points2 received')
            continue
        print(f'{size} at {args.rate:g} Hz: {len(lat)}/{sent} pairs served '
              f'({100 * len(lat) / max(1, sent):.0f} %), latency image → points2 p50 '
              f'{np.percentile(lat, 50):.1f} ms, p95 {np.percentile(lat, 95):.1f} ms, '
              f'max {lat.max():.1f} ms', flush=True)


if __name__ == '__main__':
    main()
