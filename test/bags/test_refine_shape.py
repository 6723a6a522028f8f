"""``refine_shape`` on a small rendered bag: every output exists and parses; bad input."""

import base64
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from bodyfit_ros.model.mesh import read_ply
from bodyfit_ros.tools.bagio import BagWriter, open_bag
from bodyfit_ros.tools.evaluate import read_keypoints_csv, read_shape_yaml

REPO = Path(__file__).resolve().parents[2]


def run(*args):
    env = {k: v for k, v in os.environ.items() if k != '_ROS_WHEELS_BOOTSTRAP_COMPLETE'}
    env['PYTHONPATH'] = os.pathsep.join([str(REPO), env.get('PYTHONPATH', '')]).rstrip(
        os.pathsep)
    return subprocess.run([sys.executable, '-m', 'bodyfit_ros.tools.refine_shape',
                           *map(str, args)], capture_output=True, text=True, timeout=600,
                          env=env)


@pytest.fixture(scope='module')
def refined(small_bag, tmp_path_factory):
    out = tmp_path_factory.mktemp('refined') / 'out'
    result = run(small_bag / 'stereo', '--init-clicks', small_bag / 'clicks.yaml', '--output',
                 out, '--truth', small_bag, '--background-frames', '2', '--sheet-frames', '2',
                 '--refine-iterations', '3')
    assert result.returncode == 0, result.stderr
    return out, result


def parse_bvh(text: str):
    """A tiny BVH reader: joint names, channel count, frame count, frame time, motion."""
    hierarchy, motion = text.split('MOTION', 1)
    joints = re.findall(r'^\s*(?:ROOT|JOINT)\s+(\S+)', hierarchy, flags=re.M)
    channels = sum(int(n) for n in re.findall(r'CHANNELS\s+(\d+)', hierarchy))
    assert hierarchy.strip().startswith('HIERARCHY')
    assert hierarchy.count('{') == hierarchy.count('}')
    lines = [line for line in motion.strip().splitlines() if line.strip()]
    frames = int(lines[0].split(':')[1])
    frame_time = float(lines[1].split(':')[1])
    values = np.array([[float(v) for v in line.split()] for line in lines[2:]])
    return joints, channels, frames, frame_time, values


def test_writes_every_output_and_they_parse(small_bag, refined):
    out, result = refined
    assert 'stage' not in result.stdout
    progress = result.stderr
    for stage in ('tracking', 'refining', 'writing'):
        assert f'refine_shape: {stage}' in progress
    assert 'tracking alone:  summary: MPJPE' in result.stdout
    assert 'after refinement: summary: MPJPE' in result.stdout

    table = read_keypoints_csv(out / 'keypoints.csv')
    truth = read_keypoints_csv(small_bag / 'truth.csv')
    assert list(table.stamps) == list(truth.stamps)
    assert list(table.frames) == list(truth.frames)

    model = yaml.safe_load((out / 'model.yaml').read_text())
    assert set(model['parts']['l_thigh']) == {'width', 'length'}
    assert set(read_shape_yaml(out / 'model.yaml')) == set(model['segment_lengths_m'])
    assert all(0.05 < v < 1.0 for v in model['segment_lengths_m'].values())

    with open_bag(out / 'refined') as bag:
        messages = list(bag.messages())
    assert [topic for topic, _, _ in messages] == ['/joint_states'] * len(table)
    assert [stamp for _, stamp, _ in messages] == list(table.stamps)
    names = list(messages[0][2].name)
    assert [msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            for _, _, msg in messages] == list(table.stamps)
    with open(out / 'refined' / 'refined.mcap', 'rb') as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        assert reader.get_summary().statistics.message_count == len(table)
        decoded = [(schema.name, msg) for schema, _, _, msg in reader.iter_decoded_messages()]
    assert {name for name, _ in decoded} == {'sensor_msgs/msg/JointState'}
    assert np.allclose(decoded[-1][1].position, messages[-1][2].position)

    urdf = ET.parse(out / 'body.urdf').getroot()
    assert [j.get('name') for j in urdf.iter('joint')] == names

    joints, channels, frames, frame_time, values = parse_bvh((out / 'motion.bvh').read_text())
    assert frames == len(table) and values.shape == (frames, channels)
    assert frame_time == pytest.approx(1 / 15, rel=1e-3)
    assert len(joints) >= 10 and np.all(np.isfinite(values))

    vertices, faces = read_ply(out / 'body.ply')
    assert len(vertices) > 1000 and faces.max() < len(vertices)

    page = (out / 'report.html').read_text()
    images = re.findall(r'src="([^"]+)"', page)
    assert len(images) == 4 and all(src.startswith('data:image/png;base64,') for src in images)
    assert base64.b64decode(images[-1].split(',', 1)[1])[:4] == b'\x89PNG'
    assert '<link' not in page and '<script' not in page and 'url(' not in page


def summaries(stdout: str) -> dict:
    """``{label: summary}`` of the evaluation lines ``label: summary: ...``."""
    return {line.split(' summary:')[0].strip(): line.split(' summary:')[1]
            for line in stdout.splitlines() if ' summary: ' in line}


def test_passes_2_tracks_again_with_the_refined_shape_and_refines_once_more(
        small_bag, refined, tmp_path):
    one_pass, one_result = refined
    out = tmp_path / 'two'
    result = run(small_bag / 'stereo', '--init-clicks', small_bag / 'clicks.yaml', '--output',
                 out, '--truth', small_bag, '--background-frames', '2', '--sheet-frames', '0',
                 '--refine-iterations', '3', '--passes', '2')
    assert result.returncode == 0, result.stderr
    assert 'again with the refined shape held (pass 2)' in result.stderr
    assert re.search(r'refining the shape and \d+ poses in one batch fit \(pass 2\)',
                     result.stderr)
    two, one = summaries(result.stdout), summaries(one_result.stdout)
    assert list(two) == ['tracking alone:', 'after round 1:', 'second track:',
                         'after refinement:']
    # The first pass is the one-pass run's: the same track and the same first round.
    assert two['tracking alone:'] == one['tracking alone:']
    assert two['after round 1:'] == one['after refinement:']
    assert (out / 'keypoints_tracked.csv').read_text() == \
        (one_pass / 'keypoints_tracked.csv').read_text()
    model = yaml.safe_load((out / 'model.yaml').read_text())
    model_one = yaml.safe_load((one_pass / 'model.yaml').read_text())
    assert model['tracked'] == model_one['tracked']        # the first track's shape
    assert model['parts'] != model_one['parts']            # refined once more
    table = read_keypoints_csv(out / 'keypoints.csv')
    assert list(table.stamps) == list(read_keypoints_csv(small_bag / 'truth.csv').stamps)


def test_passes_is_one_or_two():
    from bodyfit_ros.tools.refine_shape import DEFAULT_PASSES, build_parser

    def parse(*args):
        return build_parser().parse_args(['bag', '--output', 'out', *args])

    assert parse().passes == DEFAULT_PASSES
    assert parse('--passes', '2').passes == 2
    assert parse('--passes', '1').passes == 1
    with pytest.raises(SystemExit):
        parse('--passes', '3')


def test_no_refine_writes_the_track(small_bag, tmp_path):
    out = tmp_path / 'track'
    result = run(small_bag / 'stereo' / 'stereo.mcap', '--init-clicks',
                 small_bag / 'clicks.yaml', '--output', out, '--no-refine', '--quiet',
                 '--background-frames', '2', '--sheet-frames', '0')
    assert result.returncode == 0, result.stderr
    assert result.stderr == ''
    assert (out / 'keypoints.csv').read_text() == (out / 'keypoints_tracked.csv').read_text()


def test_bad_input_exits_2_with_one_line_and_no_output(small_bag, tmp_path):
    def one_line_error(result, text):
        assert result.returncode == 2, result.stderr
        assert len(result.stderr.strip().splitlines()) == 1 and text in result.stderr
        assert 'Traceback' not in result.stderr

    one_line_error(run(tmp_path / 'nope', '--output', tmp_path / 'o1'), 'no such bag')
    (tmp_path / 'clicks.yaml').write_text('frame: [')
    one_line_error(run(small_bag / 'stereo', '--init-clicks', tmp_path / 'clicks.yaml',
                       '--output', tmp_path / 'o2'), 'not valid YAML')
    (tmp_path / 'taken').mkdir()
    one_line_error(run(small_bag / 'stereo', '--output', tmp_path / 'taken'), 'output exists')
    (tmp_path / 'a_file').write_text('')
    one_line_error(run(small_bag / 'stereo', '--output', tmp_path / 'a_file' / 'out'),
                   'cannot write')
    one_line_error(run(small_bag / 'stereo', '--output', tmp_path / 'o3', '--namespace',
                       '/nowhere'), '/nowhere')
    empty = tmp_path / 'empty'
    with BagWriter(empty) as bag:
        bag.write_joint_state('/joint_states', 1, ['a'], [0.0])
    one_line_error(run(empty, '--output', tmp_path / 'o4'), 'error')
    one_line_error(run(small_bag / 'stereo', '--output', tmp_path / 'o5', '--no-refine',
                       '--passes', '2'), '--passes 2')
    for name in ('o1', 'o2', 'o3', 'o4', 'o5'):
        assert not (tmp_path / name).exists()
    assert not list(tmp_path.glob('.o*'))


def _copy_bag(source, target, keep=lambda topic: True):
    """A copy of ``source`` with only the topics ``keep`` accepts (wire bytes as stored)."""
    with open_bag(source) as bag, BagWriter(target, compress=False) as out:
        for topic, msgtype, stamp, data in bag.raw_messages():
            if keep(topic):
                out.write_raw(topic, msgtype, stamp, data)
    return target


def _clicks_file(path, small_bag, **changes):
    doc = yaml.safe_load((small_bag / 'clicks.yaml').read_text())
    for key, value in changes.items():
        if key == 'rename':
            old, new = value
            doc['left'][new] = doc['left'].pop(old)
        else:
            doc[key] = value
    path.write_text(yaml.safe_dump(doc))
    return path


def test_bad_bags_and_clicks_exit_2_with_one_line_and_no_output(small_bag, tmp_path):
    # The list: empty bag, missing topic, corrupt MCAP, missing camera_info,
    # unsupported encoding, clicks for a frame not in the bag or naming unknown keypoints.
    stereo = small_bag / 'stereo'
    cases = {}
    empty = tmp_path / 'empty'
    with BagWriter(empty):
        pass
    cases['empty'] = ([empty], 'it has no topics')
    no_right = _copy_bag(stereo, tmp_path / 'no_right',
                         lambda t: not t.startswith('/stereo/right'))
    # Names the missing topic and the topics the bag has.
    cases['missing topic'] = ([no_right], 'lacks topic(s) /stereo/right/image_raw; it has '
                              '/stereo/left/camera_info, /stereo/left/image_raw')
    no_info = _copy_bag(stereo, tmp_path / 'no_info', lambda t: not t.endswith('camera_info'))
    cases['no camera_info'] = ([no_info], 'camera_info')
    mcap = next(stereo.glob('*.mcap'))
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(mcap.read_bytes()[:mcap.stat().st_size // 2])
    cases['truncated mcap'] = ([cut], 'cut.mcap')
    corrupt = tmp_path / 'corrupt.mcap'
    data = bytearray(mcap.read_bytes())
    data[len(data) // 3:len(data) // 3 + 4096] = b'\xff' * 4096
    corrupt.write_bytes(bytes(data))
    cases['corrupt mcap'] = ([corrupt], 'corrupt.mcap')
    yuv = tmp_path / 'yuv'
    with open_bag(stereo) as bag, BagWriter(yuv, compress=False) as out:
        for topic, stamp, msg in bag.messages():
            msgtype = 'sensor_msgs/msg/CameraInfo'
            if topic.endswith('image_raw'):
                msgtype = 'sensor_msgs/msg/Image'
                msg.encoding, msg.step = 'yuv422', 2 * msg.width
                msg.data = msg.data[:2 * msg.width * msg.height]
            out.write_message(topic, msgtype, stamp, msg)
    cases['unsupported encoding'] = ([yuv], 'yuv422')
    late = _clicks_file(tmp_path / 'late.yaml', small_bag, frame=999,
                        stamp_ns=1_900_000_000_000_000_000)
    cases['clicks for a frame not in the bag'] = (
        [stereo, '--init-clicks', late], 'no stereo pair')
    unknown = _clicks_file(tmp_path / 'unknown.yaml', small_bag, rename=('l_wrist', 'nose'))
    cases['clicks naming unknown keypoints'] = (
        [stereo, '--init-clicks', unknown], 'unknown keypoint names in left: nose')
    wrong = []
    for k, (name, (args, text)) in enumerate(cases.items()):
        out = tmp_path / f'out{k}'
        result = run(*args, '--output', out, '--quiet')
        lines = result.stderr.strip().splitlines()
        if not (result.returncode == 2 and len(lines) == 1 and text in lines[0]
                and 'Traceback' not in result.stderr and result.stdout == ''
                and not out.exists()):
            wrong.append((name, result.returncode, result.stderr[-600:], out.exists()))
    assert not wrong
    assert not [p for p in tmp_path.iterdir() if p.name.startswith('.out')]
