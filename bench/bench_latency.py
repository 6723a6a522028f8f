"""End-to-end latency across processes at the camera rate: image → points2, image → joint_states.

Run: .venv/bin/python bench/bench_latency.py [--chain stereo,three,pipeline] [--seconds 10]
     [--rate 30] [--fps 10,15] [--sizes 320x240,640x480] [--sequence-s 8] [--play-s 40]

``stereo``: this process publishes raw rgb8 pairs (+ camera infos) stamped with the
wall-clock time of publication at ``--rate`` Hz; ``stereo_node`` runs in its own process
(shipped Fast DDS profile); this process receives ``points2`` and records, per cloud,
receive time minus the stamp: the whole path (serialisation, transport, synchronisation,
rectification, SGBM, points, cloud message, transport back). Frames the node skips
(latest wins) are counted.

``three`` / ``pipeline``: the whole live chain on a rendered person. ``make_demo_bag``
renders a sequence at the size (``walk_wave`` for ``--sequence-s`` s after 4 empty frames,
at each ``--fps`` rate, default 10, cached in ``out/bench_latency/``); this process plays
it at its own rate (as ``play_bag`` does: the stored bytes, reliable), once and then its
person frames back and forth (restamped, so stamps only grow and the motion stays continuous) for
``--play-s`` s, into ``stereo_node →
silhouette_node → tracker_node`` (three processes) or the one-process ``pipeline``, all
with their defaults (latest wins) and the bag's ``clicks.yaml`` as
``init.clicks_file``, and receives ``joint_states``. Latency = receive time of a frame's
``joint_states`` minus the time this process published the last message of that pair
(one monotonic clock), over the served frames but the first (the initialisation from
the clicks); served = frames from the clicked one on that got a ``joint_states``.
"""

import argparse
import os
import struct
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


def demo_bag(width, height, seconds, verbose=False, fps=10.0):
    """A rendered sequence at ``width``×``height`` and ``fps`` (made once, then reused)."""
    import subprocess

    name = f'demo_{width}x{height}_{seconds:g}s' + ('' if fps == 10.0 else f'_{fps:g}fps')
    out = REPO / 'out' / 'bench_latency' / name
    if not (out / 'stereo' / 'metadata.yaml').is_file():
        env = {k: v for k, v in os.environ.items() if k != '_ROS_WHEELS_BOOTSTRAP_COMPLETE'}
        env.setdefault('PYTHONPATH', str(REPO))
        subprocess.run([sys.executable, '-m', 'bodyfit_ros.tools.make_demo_bag',
                        '--output', str(out), '--overwrite', '--width', str(width),
                        '--height', str(height), '--motion', f'walk_wave:{seconds:g}',
                        '--fps', f'{fps:g}'],
                       check=True, env=env, capture_output=not verbose)
    return out


def recorded_pairs(bag_dir):
    """The bag's messages grouped by log time: ``[(stamp_ns, [(topic, msgtype, data)])]``."""
    from bodyfit_ros.tools.bagio import open_bag

    pairs = []
    with open_bag(bag_dir / 'stereo') as bag:
        for topic, msgtype, stamp, data in bag.raw_messages():
            if not pairs or pairs[-1][0] != stamp:
                pairs.append((stamp, []))
            pairs[-1][1].append((topic, msgtype, data))
    return pairs


def restamp(data: bytes, stamp_ns: int) -> bytes:
    """CDR bytes of a message whose first field is a ``std_msgs/Header``, new stamp."""
    assert data[1] == 1, 'little-endian CDR expected'
    return data[:4] + struct.pack('<iI', stamp_ns // 10**9, stamp_ns % 10**9) + data[12:]


def schedule(pairs, clicked_ns, play_s):
    """The pairs to play: the bag once, then its person frames back and forth.

    Played back and forth (reversed every other pass) the motion stays continuous; every
    pair gets the stamp of its slot, ``first + slot × period``, so stamps only grow and
    the first pass keeps the bag's stamps (the clicks file's ``stamp_ns`` still names
    the clicked pair).

    Returns
    -------
    list of (stamp_ns, messages)
    """
    stamps = [stamp for stamp, _ in pairs]
    period = int(np.median(np.diff(stamps)))
    person = [p for p in pairs if p[0] >= clicked_ns]
    order = list(pairs)
    forward = False
    while len(order) * period < play_s * 1e9:
        order += person[1:] if forward else person[-2::-1]
        forward = not forward
    return [(stamps[0] + k * period, [(t, m, restamp(d, stamps[0] + k * period))
                                      for t, m, d in msgs])
            for k, (_, msgs) in enumerate(order)]


def run_tracked(width, height, executables, sequence_s, play_s, node_args=(),
                verbose=False, fps=10.0):
    """Play a rendered person into the live chain; per-frame latency to joint_states.

    Returns
    -------
    served : int
        Frames from the clicked one on with a ``joint_states``.
    frames : int
        Frames from the clicked one on that were played.
    latencies_ms : ndarray
        Receive time of ``joint_states`` minus publish time of its pair, ms, in stamp
        order, the first (the initialisation) left out.
    """
    import yaml
    from nodes_util import NodeProcess, TestNode, wait_until
    from sensor_msgs.msg import JointState

    from bodyfit_ros.ros import conversions as conv
    from bodyfit_ros.ros.qos import make_qos
    from bodyfit_ros.tools.play_bag import message_class

    bag = demo_bag(width, height, sequence_s, verbose, fps)
    clicked_ns = int(yaml.safe_load((bag / 'clicks.yaml').read_text())['stamp_ns'])
    pairs = schedule(recorded_pairs(bag), clicked_ns, play_s)
    ros_args = ['-r', '__ns:=/stereo', '-p',
                f'init.clicks_file:={bag / "clicks.yaml"}', *node_args]
    published, received = {}, {}
    nodes = [NodeProcess(name, ros_args) for name in executables]
    try:
        with TestNode('latency_player') as t:
            types = {topic: msgtype for _, msgs in pairs[:1] for topic, msgtype, _ in msgs}
            pubs = {topic: t.publisher(message_class(msgtype), topic)
                    for topic, msgtype in types.items()}

            def on_joints(msg):
                received.setdefault(conv.stamp_to_ns(msg), time.monotonic())

            t.node.create_subscription(JointState, '/stereo/joint_states', on_joints,
                                       make_qos('reliable', 50))
            assert t.wait_for_subscribers(pubs.values(), 180), [n.output() for n in nodes]
            assert wait_until(lambda: t.node.count_publishers('/stereo/joint_states'), 180)
            for node in nodes:    # the tracker's numba kernels load at start-up
                assert node.wait_output('Fast DDS profile', 180), node.output()
            time.sleep(3.0)
            t0 = time.monotonic()
            first = pairs[0][0]
            for stamp, msgs in pairs:
                time.sleep(max(0.0, t0 + (stamp - first) / 1e9 - time.monotonic()))
                for topic, _, data in msgs:
                    pubs[topic].publish(data)
                published[stamp] = time.monotonic()

            def quiet():
                count = len(received)
                time.sleep(5.0)
                return len(received) == count

            wait_until(quiet, 120, period_s=0.0)
    finally:
        for node in nodes:
            node.stop()
            if verbose:
                print(node.output()[-3000:])
    tracked = sorted(s for s in published if s >= clicked_ns)
    served = [s for s in tracked if s in received]
    lat = np.array([1e3 * (received[s] - published[s]) for s in served[1:]])
    return len(served), len(tracked), lat


def report(label, served, total, lat, what):
    if len(lat) == 0:
        print(f'{label}: {served}/{total} frames served: no {what} to time'
              f'{" (the first, the initialisation, is left out)" if served else ""}',
              flush=True)
        return
    print(f'{label}: {served}/{total} frames served ({100 * served / max(1, total):.0f} %), '
          f'latency image → {what} p50 {np.percentile(lat, 50):.1f} ms, '
          f'p95 {np.percentile(lat, 95):.1f} ms, max {lat.max():.1f} ms', flush=True)


CHAINS = {'three': ['stereo_node', 'silhouette_node', 'tracker_node'],
          'pipeline': ['pipeline']}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--chain', default='stereo,three,pipeline',
                        help='comma list of stereo (image → points2, stereo_node alone), '
                             'three (the three nodes) and pipeline (image → joint_states)')
    parser.add_argument('--seconds', type=float, default=10.0,
                        help='stereo chain: seconds of publishing')
    parser.add_argument('--rate', type=float, default=30.0, help='stereo chain: pairs/s')
    parser.add_argument('--sequence-s', type=float, default=8.0,
                        help='tracked chains: seconds of walking in the rendered sequence')
    parser.add_argument('--play-s', type=float, default=40.0,
                        help='tracked chains: seconds of playing (the sequence back and '
                             'forth)')
    parser.add_argument('--fps', default='10',
                        help='tracked chains: comma list of camera rates, frames/s (each '
                             'a sequence rendered at that rate and played at it)')
    parser.add_argument('--sizes', default='320x240,640x480')
    parser.add_argument('--verbose', action='store_true', help="print the nodes' logs")
    parser.add_argument('--param', action='append', default=[],
                        help='node parameter NAME:=VALUE (repeatable)')
    args = parser.parse_args()
    node_args = [a for p in args.param for a in ('-p', p)]
    os.environ.setdefault('ROS_DOMAIN_ID', str(150 + os.getpid() % 50))
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    print(f'cpus {os.cpu_count()}, load average {os.getloadavg()[0]:.2f}')
    for chain in args.chain.split(','):
        for size in args.sizes.split(','):
            w, h = (int(v) for v in size.split('x'))
            if chain == 'stereo':
                sent, lat = run(w, h, args.seconds, args.rate, node_args, args.verbose)
                report(f'stereo_node {size} at {args.rate:g} Hz', len(lat), sent, lat,
                       'points2')
                print(f'  (load average {os.getloadavg()[0]:.2f})', flush=True)
                continue
            for fps in (float(f) for f in args.fps.split(',')):
                served, total, lat = run_tracked(w, h, CHAINS[chain], args.sequence_s,
                                                 args.play_s, node_args, args.verbose, fps)
                report(f'{chain} {size} at {fps:g} Hz', served, total, lat, 'joint_states')
                print(f'  (load average {os.getloadavg()[0]:.2f})', flush=True)


if __name__ == '__main__':
    main()
