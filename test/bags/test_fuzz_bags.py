"""Malformed bags into every bag tool: no crash, no hang, one clear error, nothing written.

A small valid sequence (bag, truth.csv, shape.yaml) is written once; each example copies
it and breaks the copy in one way hypothesis draws:

- bytes of the storage file (MCAP, or sqlite3 after a conversion): truncated, overwritten,
  a length field set to a huge value, a run of zeros;
- metadata.yaml: truncated, garbled, or one value of the wrong type or out of range;
- the layout: an empty directory, no storage file, an empty or random storage file;
- the messages, rewritten one by one: images with inconsistent header fields, camera infos
  with absurd or non-finite matrices, CDR bytes that do not decode, a topic of another
  type, stamps and frame ids that do not fit, messages left out.

``track_bag``, ``refine_shape`` and ``play_bag`` then run in this process on the copy.
Each must exit 0 or exit 2 with exactly one ``<tool>: error: ...`` line on stderr (no
traceback); on exit 2 no output exists; the input is never modified; Python allocations
of a refused bag stay below :data:`PEAK_BYTES` (sizes are checked against the payload
before anything is allocated), of a bag read through below :data:`PEAK_BYTES_RUN`. A
hang fails the test through pytest-timeout. ``evaluate`` gets malformed
truth and prediction files the same way.
"""

import contextlib
import hashlib
import io
import shutil
import tracemalloc

import numpy as np
import pytest
import yaml
from fuzz_messages import (
    FRAME_IDS,
    MATRIX_VALUES,
    UINT32,
    counted,
    fuzz_settings,
    image_fields,
    rosbags_camera_info,
    rosbags_image,
)
from hypothesis import given
from hypothesis import strategies as st
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import StoragePlugin

from bodyfit_ros.synth import MotionSegment, SequenceConfig, StereoRigConfig
from bodyfit_ros.tools import evaluate, play_bag, refine_shape, track_bag
from bodyfit_ros.tools.bagio import CAMERA_INFO, IMAGE, BagWriter, open_bag, typestore
from bodyfit_ros.tools.cli import run_tool
from bodyfit_ros.tools.make_demo_bag import write_sequence

pytestmark = pytest.mark.timeout(300)

CONFIG = SequenceConfig(motion=(MotionSegment('stand', 0.2),), empty_frames=1, fps=10.0,
                        rig=StereoRigConfig(width_px=96, height_px=72), seed=3)
#: Largest Python allocation a tool may make on a malformed 50 kB bag it refuses, bytes.
PEAK_BYTES = 64 * 2**20
#: ... and on one it reads through (a break that leaves the bag valid, or damage the tool
#: survives): the tracker's, batch fit's and report's working set, 181 MB measured for
#: refine_shape on the intact bag.
PEAK_BYTES_RUN = 512 * 2**20

FUZZ = fuzz_settings(12)       # each bag runs three tools
FUZZ_FILES = fuzz_settings(30)  # evaluate alone: cheap


@pytest.fixture(scope='module')
def sequence(tmp_path_factory):
    out = tmp_path_factory.mktemp('fuzz') / 'seq'
    write_sequence(CONFIG, out, compression_level=1)
    return out


# -- breaking a copy ------------------------------------------------------------------------
FRACTIONS = st.floats(0.0, 1.0)
BYTE_EDITS = st.one_of(
    st.tuples(st.just('truncate'), FRACTIONS),
    st.tuples(st.just('overwrite'), FRACTIONS, st.binary(min_size=1, max_size=16)),
    st.tuples(st.just('uint64'), FRACTIONS,
              st.sampled_from([UINT32, 2**31, 2**63 - 1, 2**64 - 1, 2**40])),
    st.tuples(st.just('zeros'), FRACTIONS, st.integers(1, 4096)))


def _edit_bytes(data: bytes, edit) -> bytes:
    kind, fraction, *rest = edit
    pos = min(int(fraction * len(data)), max(len(data) - 1, 0))
    d = bytearray(data)
    if kind == 'truncate':
        return bytes(d[:pos])
    if kind == 'overwrite':
        d[pos:pos + len(rest[0])] = rest[0]
    elif kind == 'uint64':
        d[pos:pos + 8] = int(rest[0]).to_bytes(8, 'little')
    else:
        d[pos:pos + rest[0]] = bytes(min(rest[0], len(d) - pos))
    return bytes(d)


METADATA_KEYS = ['version', 'storage_identifier', 'message_count', 'relative_file_paths',
                 'files', 'duration', 'starting_time', 'compression_format',
                 'compression_mode', 'topics_with_message_count', 'topic.type', 'topic.name',
                 'topic.message_count', 'topic.serialization_format', 'file.path',
                 'file.message_count']
METADATA_VALUES = st.one_of(
    st.sampled_from([None, -1, 0, 2**70, 'x', '', [], {}, 1.5, 'sensor_msgs/msg/Nope',
                     'std_msgs/msg/String', 'sensor_msgs/msg/CameraInfo', 'zstd', 'lz4',
                     'sqlite3', 'FILE', '../x.mcap', '/stereo/left/image_raw', 'yaml']),
    st.integers(-5, 20))


def _edit_metadata(path, edit) -> None:
    kind, *rest = edit
    if kind == 'text':
        path.write_bytes(_edit_bytes(path.read_bytes(), rest[0]))
        return
    key, value = rest
    doc = yaml.safe_load(path.read_text())
    info = doc['rosbag2_bagfile_information']
    if key.startswith('topic.'):
        target = (info['topics_with_message_count'][0] if key == 'topic.message_count'
                  else info['topics_with_message_count'][0]['topic_metadata'])
        target[key.split('.', 1)[1]] = value
    elif key.startswith('file.'):
        info['files'][0][key.split('.', 1)[1]] = value
    elif value is None:
        info.pop(key, None)
    else:
        info[key] = value
    path.write_text(yaml.safe_dump(doc))


@st.composite
def camera_info_edits(draw, width, height):
    """A camera info near the real one: some entries replaced, sizes kept or not."""
    entries = draw(st.lists(st.tuples(st.sampled_from(['k', 'p', 'd', 'r']),
                                      st.integers(0, 11), MATRIX_VALUES), max_size=4))
    size = draw(st.one_of(st.just((width, height)),
                          st.tuples(st.sampled_from([0, 1, 32, 640, 2**15, UINT32]),
                                    st.sampled_from([0, 1, 24, 480, 2**15, UINT32]))))
    return dict(entries=entries, size=size,
                distortion_model=draw(st.sampled_from(['plumb_bob', 'rational_polynomial',
                                                       'equidistant', '', 'x'])),
                d_length=draw(st.sampled_from([None, 0, 4, 5, 8, 14, 20])))


MESSAGE_EDITS = st.one_of(
    st.tuples(st.just('image'), image_fields(), FRAME_IDS),
    st.tuples(st.just('image_size'), st.sampled_from(['mono8', 'rgb8', 'mono16', 'bgra8',
                                                      '32FC1']),
              st.integers(1, 80), st.integers(1, 60)),
    st.tuples(st.just('camera_info'), camera_info_edits(96, 72)),
    st.tuples(st.just('cdr'), st.one_of(st.binary(max_size=64),
                                        st.tuples(st.just('cut'), FRACTIONS))),
    st.tuples(st.just('stamp'), st.sampled_from([0, 1, 2**31 * 10**9 - 1, 10**18 - 7,
                                                 1_699_999_999_000_000_000])),
    st.tuples(st.just('frame_id'), FRAME_IDS),
    st.tuples(st.just('drop')),
    st.tuples(st.just('retype'), st.sampled_from(['std_msgs/msg/String', CAMERA_INFO,
                                                  IMAGE, 'sensor_msgs/msg/JointState'])))


def _edit_camera_info(msg, edit):
    spec = dict(width=edit['size'][0], height=edit['size'][1],
                distortion_model=edit['distortion_model'], d=list(msg.d), k=list(msg.k),
                r=list(msg.r), p=list(msg.p), binning_x=0, binning_y=0, roi=(0, 0, 0, 0))
    if edit['d_length'] is not None:
        spec['d'] = (spec['d'] + [0.0] * 20)[:edit['d_length']]
    for name, index, value in edit['entries']:
        if spec[name]:
            spec[name][index % len(spec[name])] = value
    return rosbags_camera_info(spec, msg.header.frame_id, _stamp(msg))


def _stamp(msg) -> int:
    return int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)


def _rewrite(source, target, edits) -> None:
    """Copy the bag message by message, applying ``edits`` (``(message index, edit)``)."""
    store = typestore()
    with open_bag(source) as bag:
        records = list(bag.raw_messages())
    chosen = {i % len(records): edit for i, edit in edits}
    # a retyped topic: all its messages declared as another type (their bytes kept, or a
    # String's)
    retyped = {records[i][0]: edit[1] for i, edit in chosen.items() if edit[0] == 'retype'}
    with BagWriter(target, compress=False) as out:
        for i, (topic, msgtype, log_time, data) in enumerate(records):
            if topic in retyped:
                msgtype = retyped[topic]
                if msgtype == 'std_msgs/msg/String':
                    data = store.serialize_cdr(store.types[msgtype](data='x'), msgtype)
                out.write_raw(topic, msgtype, log_time, data)
                continue
            edit = chosen.get(i)
            if edit is None:
                out.write_raw(topic, msgtype, log_time, data)
                continue
            kind, *rest = edit
            msg = store.deserialize_cdr(data, msgtype)
            if kind == 'drop':
                continue
            if kind == 'cdr':
                raw = rest[0]
                data = raw if isinstance(raw, bytes) else data[:int(raw[1] * len(data))]
            elif msgtype == IMAGE and kind in ('image', 'image_size', 'stamp', 'frame_id'):
                if kind == 'image':
                    msg = rosbags_image(rest[0], rest[1], _stamp(msg))
                elif kind == 'image_size':
                    encoding, width, height = rest
                    dtype, channels = {'mono8': (np.uint8, 1), 'rgb8': (np.uint8, 3),
                                       'mono16': (np.uint16, 1), 'bgra8': (np.uint8, 4),
                                       '32FC1': (np.float32, 1)}[encoding]
                    pixels = np.ones((height, width, channels), dtype).tobytes()
                    msg = rosbags_image(dict(height=height, width=width, encoding=encoding,
                                             is_bigendian=0, data=pixels,
                                             step=width * channels * np.dtype(dtype).itemsize),
                                        msg.header.frame_id, _stamp(msg))
                elif kind == 'stamp':
                    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(rest[0], 10**9)
                else:
                    msg.header.frame_id = rest[0]
                data = store.serialize_cdr(msg, msgtype)
            elif msgtype == CAMERA_INFO and kind in ('camera_info', 'frame_id', 'stamp'):
                if kind == 'camera_info':
                    msg = _edit_camera_info(msg, rest[0])
                elif kind == 'frame_id':
                    msg.header.frame_id = rest[0]
                else:
                    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(rest[0], 10**9)
                data = store.serialize_cdr(msg, msgtype)
            out.write_raw(topic, msgtype, log_time, data)


def _to_sqlite(source, target) -> None:
    with open_bag(source) as bag:
        topics, records = bag.topics, list(bag.raw_messages())
    writer = Writer(target, version=8, storage_plugin=StoragePlugin.SQLITE3)
    writer.open()
    conns = {name: writer.add_connection(name, info.msgtype, typestore=typestore())
             for name, info in topics.items()}
    for topic, _, log_time, data in records:
        writer.write(conns[topic], log_time, data)
    writer.close()


BAG_BREAKS = st.one_of(
    st.tuples(st.just('storage'), st.sampled_from(['mcap', 'sqlite3']), BYTE_EDITS),
    st.tuples(st.just('metadata'), st.one_of(
        st.tuples(st.just('text'), BYTE_EDITS),
        st.tuples(st.just('value'), st.sampled_from(METADATA_KEYS), METADATA_VALUES))),
    st.tuples(st.just('layout'), st.sampled_from(['empty_dir', 'no_storage', 'empty_storage',
                                                  'random_storage', 'no_metadata',
                                                  'empty_mcap_file', 'bare_mcap_file'])),
    st.tuples(st.just('messages'), st.lists(st.tuples(st.integers(0, 11), MESSAGE_EDITS),
                                            min_size=1, max_size=3)))


def _break(sequence, work, how):
    """A broken copy of the sequence's bag under ``work``; returns its path."""
    source = sequence / 'stereo'
    bag = work / 'bag'
    kind, *rest = how
    if kind == 'messages':
        _rewrite(source, bag, rest[0])
        return bag
    if kind == 'storage' and rest[0] == 'sqlite3':
        _to_sqlite(source, bag)
    else:
        shutil.copytree(source, bag)
    storage = next(p for p in bag.iterdir() if p.suffix in ('.mcap', '.db3'))
    if kind == 'storage':
        storage.write_bytes(_edit_bytes(storage.read_bytes(), rest[1]))
    elif kind == 'metadata':
        _edit_metadata(bag / 'metadata.yaml', rest[0])
    elif rest[0] == 'empty_dir':
        shutil.rmtree(bag)
        bag.mkdir()
    elif rest[0] == 'no_storage':
        storage.unlink()
    elif rest[0] == 'empty_storage':
        storage.write_bytes(b'')
    elif rest[0] == 'random_storage':
        storage.write_bytes(np.random.default_rng(1).bytes(4096))
    elif rest[0] == 'no_metadata':
        (bag / 'metadata.yaml').unlink()
    elif rest[0] == 'empty_mcap_file':
        bare = work / 'empty.mcap'
        bare.write_bytes(b'')
        return bare
    else:
        bare = work / 'bare.mcap'
        bare.write_bytes(_edit_bytes(storage.read_bytes(), ('truncate', 0.6)))
        return bare
    return bag


def _digest(path):
    files = sorted(path.rglob('*')) if path.is_dir() else [path]
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in files if p.is_file()}


#: Each tool with its options: one background frame, so the later pairs reach the stereo
#: matcher and the fit.
TOOLS = {
    'track_bag': (track_bag._main, ['--output', '{out}', '-q', '--background-frames', '1']),
    'refine_shape': (refine_shape._main, ['--output', '{out}', '-q', '--background-frames',
                                          '1', '--refine-iterations', '2', '--sheet-frames',
                                          '1']),
    'play_bag': (play_bag._main, ['--delay', '0', '--rate', '20']),
}


def run_in_process(name, main, argv):
    """``(status, stderr, peak Python allocation)`` of one tool run in this process."""
    err = io.StringIO()
    tracemalloc.start()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            status = run_tool(name, main, [str(a) for a in argv])
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    return status, err.getvalue(), peak


def check_outcome(name, status, stderr, peak, output=None):
    """Exit 0, or exit 2 with one line and no output; bounded allocation."""
    assert status in (0, 2), f'{name} exited {status}: {stderr}'
    assert 'Traceback' not in stderr, stderr
    limit = PEAK_BYTES if status == 2 else PEAK_BYTES_RUN
    assert peak < limit, f'{name} allocated {peak} bytes (exit {status})'
    if status == 2:
        lines = [line for line in stderr.splitlines()
                 if line.startswith(f'{name}: error:')]
        assert len(lines) == 1 and lines[0].strip() != f'{name}: error:', stderr
        # play_bag's node may log before the error; nothing else is an error line
        assert len(stderr.strip().splitlines()) == 1 or name == 'play_bag', stderr
        assert output is None or not output.exists()


@FUZZ
@given(how=BAG_BREAKS)
@counted
def test_malformed_bags_give_one_clear_error_in_every_tool(sequence, tmp_path_factory, how):
    work = tmp_path_factory.mktemp('case')
    bag = _break(sequence, work, how)
    before = _digest(bag)
    for name, (main, extra) in TOOLS.items():
        out = work / f'out-{name}'
        argv = [bag, *(a.replace('{out}', str(out)) for a in extra)]
        status, stderr, peak = run_in_process(name, main, argv)
        check_outcome(name, status, stderr, peak, out if '{out}' in extra else None)
        assert _digest(bag) == before, f'{name} modified its input'
    shutil.rmtree(work, ignore_errors=True)


# -- evaluate (and --truth of the bag tools): malformed truth and prediction files ----------
TEXT_EDITS = st.one_of(
    st.tuples(st.just('bytes'), BYTE_EDITS),
    st.tuples(st.just('line'), FRACTIONS, st.sampled_from([
        '', ',,,,,', 'frame,stamp_ns,name,x,y,z', '0,1,head,nan,0,0', '0,1,head,inf,0,0',
        '0,1,head,1e309,0,0', '0,-1,head,0,0,0', '0,99999999999999999999999,head,0,0,0',
        'x,y,z', '0,1,nobody,0,0,0', '0,1,head,0,0', '\x00\x01', 'segment_lengths_m: 3',
        'segment_lengths_m: {upper_arm_l: -1}', 'segment_lengths_m: {upper_arm_l: x}',
        'segment_lengths_m: {nope: 1}', '- [', '{'])),
    st.tuples(st.just('empty')))


def _edit_text(path, edit) -> None:
    kind, *rest = edit
    if kind == 'empty':
        path.write_bytes(b'')
    elif kind == 'bytes':
        path.write_bytes(_edit_bytes(path.read_bytes(), rest[0]))
    else:
        lines = path.read_text().splitlines()
        at = int(rest[0] * len(lines))
        lines[at:at + 1] = [rest[1]]
        path.write_text('\n'.join(lines) + '\n')


@FUZZ_FILES
@given(which=st.sampled_from(['truth.csv', 'pred', 'shape.yaml']), edit=TEXT_EDITS)
@counted
def test_malformed_truth_and_predictions_give_one_clear_error(sequence, tmp_path_factory,
                                                              which, edit):
    work = tmp_path_factory.mktemp('eval')
    truth = work / 'truth'
    truth.mkdir()
    for name in ('truth.csv', 'shape.yaml'):
        shutil.copy(sequence / name, truth / name)
    pred = work / 'pred.csv'
    shutil.copy(sequence / 'truth.csv', pred)
    target = pred if which == 'pred' else truth / which
    _edit_text(target, edit)
    status, stderr, peak = run_in_process('evaluate', evaluate._main, [truth, pred])
    check_outcome('evaluate', status, stderr, peak)
    shutil.rmtree(work, ignore_errors=True)
