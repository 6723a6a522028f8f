"""Live and offline are one program: the three nodes over DDS give track_bag's keypoints.

The demo bag's first frames are played, pair by pair, into ``stereo_node →
silhouette_node → tracker_node`` (separate processes, loopback DDS, all defaults but
reliable subscriptions and no silhouette timeout, the same clicks file), each pair only
after the tracker answered the previous one, so nothing is dropped; ``track_bag`` tracks
the same frames offline. Both must track the same frames and their keypoints must agree
per frame to well under a millimetre (median ≤ 1 mm, 95th percentile ≤ 5 mm: what
rounding in a chaotic fit may leave).
"""

import time

import numpy as np
import pytest
from nodes_util import REPO, NodeProcess, TestNode, track_bag_keypoints, wait_until

from bodyfit_ros.keypoints import KEYPOINT_NAMES
from bodyfit_ros.tools.bagio import StereoTopics, open_bag

pytestmark = [pytest.mark.ros, pytest.mark.slow]

BAG = REPO / 'bags' / 'demo'
FRAMES = 14                  # pairs played: 4 before the clicked pair (frame 4), 10 tracked
NAMESPACE = '/stereo'
#: How long a pair that the tracker only waits on (no output) is given, seconds.
QUIET_WAIT_S = 1.5
#: How long the tracker may take for a tracked pair, seconds.
FRAME_TIMEOUT_S = 60.0


def recorded_pairs():
    """The bag's first FRAMES stereo pairs as wire bytes, with their stamps."""
    topics = StereoTopics.under(NAMESPACE)
    wanted = set(topics.as_tuple())
    messages = []
    with open_bag(BAG / 'stereo') as bag:
        for topic, msgtype, _, data in bag.raw_messages(sorted(wanted)):
            messages.append((topic, msgtype, data))
    pairs, current = [], {}
    for topic, msgtype, data in messages:
        current[topic] = (msgtype, data)
        if len(current) == 4:
            pairs.append(dict(current))
            current = {}
        if len(pairs) == FRAMES:
            break
    return topics, pairs


def test_three_nodes_over_dds_give_track_bags_keypoints(tmp_path):
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import CameraInfo, Image
    from visualization_msgs.msg import MarkerArray

    from bodyfit_ros.ros.conversions import stamp_to_ns

    offline = track_bag_keypoints(BAG / 'stereo', BAG / 'clicks.yaml', tmp_path / 'offline',
                                  stop=FRAMES)
    assert len(offline) == FRAMES - 4

    topics, pairs = recorded_pairs()
    assert len(pairs) == FRAMES
    # Reliable subscriptions: under load a best-effort image lost by silhouette_node shifts
    # its background learning by a frame, which is a dropped frame, not a difference of
    # the two programs (what this test measures).
    remap = ['-r', f'__ns:={NAMESPACE}', '-p', 'qos.subscriber.reliability:=reliable']
    # The tracker waits for every cloud's silhouettes: under load a silhouette later than
    # silhouettes.timeout_s (1 s) would have that frame tracked on points only -- a
    # timeout, not a difference of the two programs.
    nodes = [NodeProcess('stereo_node', remap),
             NodeProcess('silhouette_node', remap),
             NodeProcess('tracker_node', remap + ['-p', f'init.clicks_file:={BAG}/clicks.yaml',
                                                  '-p', 'silhouettes.timeout_s:=0.0'])]
    try:
        with TestNode('player') as test:
            received = test.collect(MarkerArray, f'{NAMESPACE}/keypoints')
            types = {'sensor_msgs/msg/Image': Image, 'sensor_msgs/msg/CameraInfo': CameraInfo}
            pubs = {topic: test.publisher(types[msgtype], topic)
                    for topic, (msgtype, _) in pairs[0].items()}
            # Every node's subscriptions matched, not just the first one's: the images go
            # to stereo_node and silhouette_node, the camera infos to all three (a pair
            # played before silhouette_node matched was a lead-in pair it never saw).
            images = [pubs[topics.left_image], pubs[topics.right_image]]
            infos = [pubs[topics.left_info], pubs[topics.right_info]]
            assert test.wait_for_subscribers(images, 60.0, count=2), \
                [n.output()[-2000:] for n in nodes]
            assert test.wait_for_subscribers(infos, 60.0, count=3), \
                [n.output()[-2000:] for n in nodes]
            # The tracker subscribes to the silhouettes and points2 too: wait for the graph.
            assert wait_until(lambda: test.node.count_publishers(
                f'{NAMESPACE}/keypoints') > 0, 60.0)
            time.sleep(2.0)
            infos = (topics.left_info, topics.right_info)
            for pair in pairs:
                msgs = {t: deserialize_message(data, types[mt]) for t, (mt, data) in
                        pair.items()}
                stamp = stamp_to_ns(msgs[topics.left_image])
                for topic in infos:                    # calibration before the images
                    pubs[topic].publish(msgs[topic])
                time.sleep(0.05)
                for topic in (topics.left_image, topics.right_image):
                    pubs[topic].publish(msgs[topic])
                if stamp in offline:
                    assert wait_until(lambda s=stamp: any(
                        stamp_to_ns(m.markers[0]) == s for m in received if m.markers),
                        FRAME_TIMEOUT_S), (stamp, nodes[2].output()[-3000:])
                else:
                    time.sleep(QUIET_WAIT_S)
            time.sleep(0.5)
    finally:
        codes = [n.stop() for n in nodes]
    assert codes == [0, 0, 0], [n.output()[-2000:] for n in nodes]

    live = {}
    for msg in received:
        if msg.markers:
            by_name = {m.ns: (m.pose.position.x, m.pose.position.y, m.pose.position.z)
                       for m in msg.markers}
            live[stamp_to_ns(msg.markers[0])] = np.array([by_name[n] for n in KEYPOINT_NAMES])
    # What the nodes said about the path each frame took, for a failure's message.
    said = '\n'.join(line for node in nodes for line in node.output().splitlines()
                     if any(text in line for text in ('WARN', 'ERROR', 'method auto',
                                                      'initialis', 'track started')))
    assert sorted(live) == sorted(offline), f'live and offline tracked different frames\n{said}'
    differences_mm = np.array([1e3 * np.mean(np.linalg.norm(live[s] - offline[s], axis=1))
                               for s in sorted(offline)])
    assert np.median(differences_mm) <= 1.0, f'{differences_mm}\n{said}'
    assert np.percentile(differences_mm, 95) <= 5.0, f'{differences_mm}\n{said}'
