"""End to end over loopback, every program its own process, as a user runs them.

``play_bag bags/demo/stereo`` (1× rate, as ``ros2 bag play``) → ``stereo_node`` →
``silhouette_node`` → ``tracker_node`` (three processes in namespace ``/stereo``, the
bag's, the tracker initialised from ``bags/demo/clicks.yaml`` by its
``init.clicks_file`` parameter) → ``topic_echo.py`` (the ``ros2 topic echo`` role) in
another process; and the same with the one-process ``pipeline`` instead of the three
nodes. ``track_bag`` tracks the same bag offline. The echo must receive ``joint_states``
and ``keypoints`` for at least 95 % of the frames track_bag tracks (44 of the bag's 48
pairs: the first four show the empty scene the silhouettes learn, the clicks are on pair
4), and the keypoints of every frame both tracked must agree with track_bag's within
5 mm (mean over the 15 keypoints, per frame, matched by stamp).

The configuration that makes "every frame" meaningful at 1×: on this 2-core machine the
tracker takes longer than the bag's 0.1 s frame period (0.2-0.6 s measured, loaded), so
with the default latest-wins hand-off it serves only a part of the frames (that is the
live design: bounded latency, stale frames dropped). Here the nodes subscribe reliably
and hand frames to their workers through a queue as long as the bag
(``-p worker.queue_depth:=64``, ``qos.subscriber.depth:=64``), the synchronizers buffer
as much (``sync.queue_size:=64``: the silhouettes run up to seconds ahead of the cloud;
``disparity.sync_queue_size:=64``: silhouette_node holds the images until their
disparity comes, which on a fresh start can be more than a second late),
the tracker does not take that lead for a bag restart (``sync.time_jump_s:=0``) and waits
for late silhouettes (``silhouettes.timeout_s``), so every frame is tracked and the
tracker catches up after the bag ends: the test proves the path and the agreement, not
the rate (bench/bench_latency.py measures that).
"""

import time

import numpy as np
import pytest
from nodes_util import REPO, Echo, NodeProcess, track_bag_keypoints, wait_until

from bodyfit_ros.keypoints import KEYPOINT_NAMES

pytestmark = [pytest.mark.ros, pytest.mark.slow]

BAG = REPO / 'bags' / 'demo'
NAMESPACE = '/stereo'
#: Fraction of track_bag's frames the echo must receive joint_states and keypoints for.
COVERAGE = 0.95
#: Largest per-frame mean keypoint difference to track_bag's, millimetres.
AGREEMENT_MM = 5.0
#: The nodes' queues, messages: longer than the bag, so no frame is dropped (see above).
QUEUE = 64
#: How long the tracker may go without a new output before the run is over, seconds.
QUIET_S = 20.0
#: Longest run after the bag ended, seconds (a stalled pipeline fails here).
CATCH_UP_S = 600.0

ROS_ARGS = ['-r', f'__ns:={NAMESPACE}',
            '-p', 'qos.subscriber.reliability:=reliable',
            '-p', f'qos.subscriber.depth:={QUEUE}',
            '-p', f'worker.queue_depth:={QUEUE}',
            '-p', f'sync.queue_size:={QUEUE}',
            '-p', f'disparity.sync_queue_size:={QUEUE}',
            '-p', 'sync.time_jump_s:=0.0',
            '-p', f'silhouettes.timeout_s:={QUIET_S:.1f}',
            '-p', f'init.clicks_file:={BAG / "clicks.yaml"}']


@pytest.fixture(scope='module')
def offline(tmp_path_factory):
    """track_bag's keypoints of the whole demo bag, by stamp."""
    keypoints = track_bag_keypoints(BAG / 'stereo', BAG / 'clicks.yaml',
                                    tmp_path_factory.mktemp('track_bag') / 'out')
    assert len(keypoints) == 44
    return keypoints


def play_live(executables: list[str]) -> tuple[list[dict], list[dict], list[dict], str]:
    """Play the demo bag at 1× into the executables; what the echo received.

    Returns the echoed joint states, keypoints and left silhouettes (a topic the
    pipeline's nodes exchange in-process), and the nodes' lines that say how they started
    (the silhouette method chosen, the tracker's initialisation).
    """
    joints_topic, keypoints_topic = f'{NAMESPACE}/joint_states', f'{NAMESPACE}/keypoints'
    silhouette_topic = f'{NAMESPACE}/left/silhouette'
    echo = Echo(f'JointState:{joints_topic}', f'MarkerArray:{keypoints_topic}',
                f'Image:{silhouette_topic}')
    nodes = [NodeProcess(name, ROS_ARGS) for name in executables]
    player = None
    try:
        for node in nodes:
            assert node.wait_output('tracker_node:' if node.name == 'tracker_node' else
                                    'Fast DDS profile', 120), node.output()[-3000:]
        # --delay: after every topic has a subscriber, time for the other nodes'
        # subscriptions to match too (a fresh clone's failure: the tracker's camera_info
        # subscription matched after the first pairs were played, so the clicked pair's
        # cloud came "before any camera_info" and the track started two frames late).
        player = NodeProcess('play_bag', args=[str(BAG / 'stereo'), '--wait-subscribers',
                                               '60', '--delay', '5',
                                               '--depth', str(QUEUE)])
        assert player.process.wait(180) == 0, player.output()[-3000:]

        def quiet() -> bool:
            count = len(echo.messages())
            time.sleep(QUIET_S)
            return len(echo.messages()) == count

        assert wait_until(quiet, CATCH_UP_S, period_s=0.0), [n.output()[-3000:] for n in nodes]
    finally:
        if player is not None:
            player.stop()
        codes = [node.stop() for node in nodes]
        echo_code = echo.stop()
    assert codes == [0] * len(nodes), [n.output()[-3000:] for n in nodes]
    assert echo_code == 0, echo.text()[-2000:]
    started = '\n'.join(line for node in nodes for line in node.output().splitlines()
                        if any(text in line for text in ('method auto', 'initialis',
                                                         'arrived before any', 'dropped')))
    return (echo.messages(joints_topic), echo.messages(keypoints_topic),
            echo.messages(silhouette_topic), started)


def keypoints_by_stamp(messages: list[dict]) -> dict:
    """Echoed keypoint marker arrays → stamp (ns) → keypoints, shape (15, 3), metres."""
    out = {}
    for msg in messages:
        if msg['count']:
            by_name = dict(zip(msg['ns'], msg['positions'], strict=True))
            out[msg['stamps_ns'][0]] = np.array([by_name[n] for n in KEYPOINT_NAMES])
    return out


def check_against_offline(offline: dict, joints: list[dict], keypoints: list[dict],
                          started: str = '') -> None:
    live = keypoints_by_stamp(keypoints)
    joint_stamps = {msg['stamp_ns'] for msg in joints}
    both = sorted(set(offline) & set(live) & joint_stamps)
    assert len(both) >= COVERAGE * len(offline), (
        f'{len(both)} of {len(offline)} frames received; joint_states for '
        f'{len(joint_stamps)}, keypoints for {len(live)}')
    differences_mm = np.array([1e3 * np.mean(np.linalg.norm(live[s] - offline[s], axis=1))
                               for s in both])
    assert np.max(differences_mm) <= AGREEMENT_MM, f'{differences_mm.round(1)}\n{started}'


@pytest.mark.parametrize('executables', [
    ['stereo_node', 'silhouette_node', 'tracker_node'],
    ['pipeline'],
], ids=['three_nodes', 'pipeline'])
def test_bag_at_1x_to_echo_matches_track_bag(offline, executables):
    joints, keypoints, silhouettes, started = play_live(executables)
    check_against_offline(offline, joints, keypoints, started)
    # what the nodes exchange is still on DDS for other processes (pipeline: forwarded
    # by the in-process publisher once a remote subscriber matched)
    assert set(offline) <= {msg['stamp_ns'] for msg in silhouettes}, len(silhouettes)
