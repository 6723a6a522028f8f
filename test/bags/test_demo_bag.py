"""The bundled demo bag: readable by both readers, consistent truth, regenerable."""

from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from bodyfit_ros.keypoints import KEYPOINT_NAMES
from bodyfit_ros.synth import StereoRenderer
from bodyfit_ros.tools.bagio import open_bag
from bodyfit_ros.tools.evaluate import evaluate_keypoints, read_keypoints_csv, read_shape_yaml
from bodyfit_ros.tools.make_demo_bag import (
    build_parser,
    clicks_yaml_text,
    config_from_args,
    shape_yaml_text,
    truth_csv_text,
)

DEMO = Path(__file__).resolve().parents[2] / 'bags' / 'demo'


@pytest.fixture(scope='module')
def config():
    # The committed command: make_demo_bag --output bags/demo --seed 0
    return config_from_args(build_parser().parse_args(['--output', str(DEMO), '--seed', '0']))


@pytest.fixture(scope='module')
def renderer(config):
    return StereoRenderer(config)


@pytest.fixture(scope='module')
def pairs():
    with open_bag(DEMO / 'stereo') as bag:
        return list(bag.stereo_pairs())


def test_layout_and_size():
    files = sorted(str(p.relative_to(DEMO)) for p in DEMO.rglob('*') if p.is_file())
    assert files == ['clicks.yaml', 'shape.yaml', 'stereo/metadata.yaml',
                     'stereo/stereo.mcap', 'truth.csv']
    assert sum(p.stat().st_size for p in DEMO.rglob('*') if p.is_file()) <= 15_000_000
    info = yaml.safe_load((DEMO / 'stereo' / 'metadata.yaml').read_text())
    info = info['rosbag2_bagfile_information']
    assert info['version'] == 8 and info['storage_identifier'] == 'mcap'
    with open_bag(DEMO / 'stereo') as bag:
        topics = bag.topics
    assert set(topics) == {
        '/stereo/left/image_raw', '/stereo/right/image_raw', '/stereo/left/camera_info',
        '/stereo/right/camera_info'}


def test_rosbags_pairs_match_the_config(pairs, config, renderer):
    assert [p.index for p in pairs] == list(range(config.frame_count))
    assert [p.stamp_ns for p in pairs] == [renderer.stamp_ns(i) for i in range(len(pairs))]
    left, right = renderer.calibration
    for cal, got in ((left, pairs[0].left_info), (right, pairs[0].right_info)):
        assert np.array_equal(cal.P, got.P) and np.array_equal(cal.D, got.D)
    assert pairs[0].left.shape == (240, 320, 3)


def test_the_mcap_reader_decodes_the_whole_demo(pairs):
    counts = {}
    with open(DEMO / 'stereo' / 'stereo.mcap', 'rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        assert {c.compression for c in reader.get_summary().chunk_indexes} == {'zstd'}
        for _, channel, message, msg in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == '/stereo/right/image_raw':
                index = (message.log_time - pairs[0].stamp_ns) // 100_000_000
                assert bytes(msg.data) == pairs[index].right.tobytes()
    assert set(counts.values()) == {len(pairs)}


def test_truth_files_equal_a_fresh_regeneration(config, renderer):
    rows = [(i, renderer.stamp_ns(i), renderer.skeleton(i).keypoints())
            for i in range(config.empty_frames, config.frame_count)]
    assert (DEMO / 'truth.csv').read_text() == truth_csv_text(rows)
    assert (DEMO / 'shape.yaml').read_text() == shape_yaml_text(config.body)
    first, stamp, kp = rows[0]
    assert (DEMO / 'clicks.yaml').read_text() == clicks_yaml_text(renderer, first, stamp, kp,
                                                                  config.seed)


def test_images_equal_a_fresh_render_of_the_first_frames(pairs, renderer, config):
    for index in (0, config.empty_frames, config.empty_frames + 1):
        frame = renderer.render_frame(index)
        for got, want in ((pairs[index].left, frame.left_raw),
                          (pairs[index].right, frame.right_raw)):
            diff = np.abs(got.astype(int) - want.astype(int))
            # Same bytes on this machine; another CPU's SIMD math may move a rare pixel
            # value by one grey level (see bags/README.md).
            assert diff.max() <= 1 and np.mean(diff > 0) < 1e-3, index


def test_truth_clicks_and_shape_are_consistent(pairs, renderer, config):
    truth = read_keypoints_csv(DEMO / 'truth.csv')
    assert list(truth.frames) == list(range(config.empty_frames, config.frame_count))
    assert all(pairs[f].stamp_ns == s for f, s in zip(truth.frames, truth.stamps,
                                                       strict=True))
    lengths = read_shape_yaml(DEMO / 'shape.yaml')
    res = evaluate_keypoints(truth, truth, segment_truth=lengths)
    # Rigid segments match the shape file exactly; only the spine bends a little.
    assert res.limb_length_error_pct < 0.1
    clicks = yaml.safe_load((DEMO / 'clicks.yaml').read_text())
    assert clicks['frame'] == config.empty_frames == truth.frames[0]
    assert clicks['stamp_ns'] == truth.stamps[0]
    for side, cam in (('left', renderer.left_camera), ('right', renderer.right_camera)):
        assert list(clicks[side]) == list(KEYPOINT_NAMES)
        uv = np.array([clicks[side][n] for n in KEYPOINT_NAMES])
        err = np.linalg.norm(uv - cam.project(truth.points[0]), axis=1)
        assert 0.3 < np.median(err) < 5.0 and err.max() < 9.0
