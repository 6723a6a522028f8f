"""Evaluator known answers, file handling and the command line."""

import json

import numpy as np
import pytest

from bodyfit_ros.errors import EvaluationError
from bodyfit_ros.keypoints import KEYPOINT_INDEX, KEYPOINT_NAMES, SEGMENTS
from bodyfit_ros.synth import MotionSegment, SequenceConfig, StereoRenderer, segment_lengths
from bodyfit_ros.tools.evaluate import (
    KeypointTable,
    evaluate_keypoints,
    main,
    procrustes_align,
    read_keypoints_csv,
    read_shape_yaml,
    write_keypoints_csv,
)
from bodyfit_ros.tools.make_demo_bag import shape_yaml_text, truth_csv_text

CONFIG = SequenceConfig(motion=(MotionSegment('walk_turn', 1.0),
                                MotionSegment('bend_squat', 1.0)), empty_frames=2, fps=10.0)


@pytest.fixture(scope='module')
def truth():
    renderer = StereoRenderer(CONFIG)
    rows = [(i, renderer.stamp_ns(i), renderer.skeleton(i).keypoints())
            for i in range(CONFIG.empty_frames, CONFIG.frame_count)]
    return KeypointTable.from_arrays([r[1] for r in rows], np.array([r[2] for r in rows]),
                                     [r[0] for r in rows])


@pytest.fixture()
def truth_dir(tmp_path, truth):
    rows = zip(truth.frames, truth.stamps, truth.points, strict=True)
    (tmp_path / 'truth.csv').write_text(truth_csv_text(rows))
    (tmp_path / 'shape.yaml').write_text(shape_yaml_text(CONFIG.body))
    return tmp_path


def _with(table, points=None, keep=None):
    keep = slice(None) if keep is None else keep
    pts = table.points if points is None else points
    return KeypointTable.from_arrays(table.stamps[keep], pts[keep], table.frames[keep])


def test_truth_against_itself_is_zero(truth):
    res = evaluate_keypoints(truth, truth)
    assert res.mpjpe_mm == pytest.approx(0.0, abs=1e-9)
    assert res.pa_mpjpe_mm == pytest.approx(0.0, abs=1e-5)
    assert res.limb_length_error_pct == pytest.approx(0.0, abs=1e-9)
    assert res.coverage_pct == 100.0 and res.matched_frames == len(truth)
    assert res.unmatched_predictions == 0 and res.frame_index_mismatches == 0


def test_a_known_offset_gives_that_offset(truth):
    offset = np.array([0.03, -0.04, 0.0])  # 50 mm
    res = evaluate_keypoints(truth, _with(truth, truth.points + offset))
    assert res.mpjpe_mm == pytest.approx(50.0)
    assert all(v == pytest.approx(50.0) for v in res.per_keypoint_mm.values())
    # A translation changes no length and Procrustes removes it.
    assert res.pa_mpjpe_mm == pytest.approx(0.0, abs=1e-5)
    assert res.limb_length_error_pct == pytest.approx(0.0, abs=1e-9)


def test_one_keypoint_off_shows_in_its_own_error(truth):
    pts = truth.points.copy()
    pts[:, KEYPOINT_INDEX['l_wrist'], 2] += 0.15
    res = evaluate_keypoints(truth, _with(truth, pts))
    assert res.per_keypoint_mm['l_wrist'] == pytest.approx(150.0)
    assert res.per_keypoint_mm['r_wrist'] == pytest.approx(0.0)
    assert res.mpjpe_mm == pytest.approx(150.0 / len(KEYPOINT_NAMES))
    assert res.segment_errors_pct['l_forearm'] > 0 and res.segment_errors_pct['r_forearm'] == 0


def test_procrustes_removes_a_similarity_transform(truth):
    rng = np.random.default_rng(1)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    moved = 1.1 * truth.points @ R.T + np.array([0.5, -0.2, 1.0])
    res = evaluate_keypoints(truth, _with(truth, moved))
    assert res.mpjpe_mm > 100.0
    assert res.pa_mpjpe_mm == pytest.approx(0.0, abs=1e-6)
    # Scaled by 1.1: every length is 10 % too long.
    assert res.limb_length_error_pct == pytest.approx(10.0)
    # Noise is not removed: PA-MPJPE stays near the noise level.
    noisy = truth.points + rng.normal(0.0, 0.01, truth.points.shape)
    res = evaluate_keypoints(truth, _with(truth, noisy))
    assert 8.0 < res.pa_mpjpe_mm < res.mpjpe_mm < 20.0


def test_procrustes_excludes_reflections():
    pts = np.random.default_rng(2).normal(size=(15, 3))
    mirrored = pts * np.array([-1.0, 1.0, 1.0])
    aligned = procrustes_align(mirrored, pts)
    assert np.abs(aligned - pts).max() > 0.1


def test_missing_frames_lower_the_coverage(truth):
    keep = np.arange(len(truth)) % 4 != 0
    res = evaluate_keypoints(truth, _with(truth, keep=keep))
    assert res.matched_frames == keep.sum()
    assert res.coverage_pct == pytest.approx(100.0 * keep.sum() / len(truth))
    assert res.mpjpe_mm == pytest.approx(0.0, abs=1e-9)


def test_missing_keypoints_and_extra_frames(truth):
    pts = truth.points.copy()
    pts[:, KEYPOINT_INDEX['head']] = np.nan
    extra = KeypointTable.from_arrays(
        np.append(truth.stamps, truth.stamps[-1] + 10**9),
        np.concatenate([pts, pts[-1:]]), np.append(truth.frames, 999))
    res = evaluate_keypoints(truth, extra)
    assert np.isnan(res.per_keypoint_mm['head']) and res.mpjpe_mm == pytest.approx(0.0)
    assert res.unmatched_predictions == 1 and res.coverage_pct == 100.0
    assert 'neck_head' not in res.segment_errors_pct


def test_limb_lengths_use_the_shape_file(truth, truth_dir):
    lengths = read_shape_yaml(truth_dir / 'shape.yaml')
    assert lengths == pytest.approx(segment_lengths(CONFIG.body), abs=1e-6)
    wrong = dict(lengths, l_thigh=lengths['l_thigh'] * 1.25)
    res = evaluate_keypoints(truth, truth, segment_truth=wrong)
    assert res.segment_errors_pct['l_thigh'] == pytest.approx(20.0, abs=1e-3)
    assert res.limb_length_error_pct == pytest.approx(20.0 / len(SEGMENTS), abs=1e-3)


def test_csv_round_trip(tmp_path, truth):
    path = write_keypoints_csv(tmp_path / 'keypoints.csv', truth)
    back = read_keypoints_csv(path)
    assert np.array_equal(back.stamps, truth.stamps)
    assert np.array_equal(back.frames, truth.frames)
    assert np.abs(back.points - truth.points).max() < 1e-6
    assert path.read_text().splitlines()[0] == 'frame,stamp_ns,name,x,y,z'


def test_cli_report_ends_with_one_summary_line(tmp_path, truth, truth_dir, capsys):
    pred = truth.points + np.array([0.0, 0.0, 0.02])
    write_keypoints_csv(tmp_path / 'pred.csv', _with(truth, pred, keep=slice(0, -2)))
    with pytest.raises(SystemExit) as ex:
        main([str(truth_dir), str(tmp_path / 'pred.csv')])
    assert ex.value.code == 0
    out = capsys.readouterr().out.strip().splitlines()
    n = len(truth)
    assert out[-1] == (f'summary: MPJPE 20.0 mm, PA-MPJPE 0.0 mm, limb-length error 0.0 %, '
                       f'coverage {100.0 * (n - 2) / n:.1f} % ({n - 2}/{n} frames)')
    assert sum(line.startswith('summary:') for line in out) == 1
    write_keypoints_csv(tmp_path / 'keypoints.csv', _with(truth, pred, keep=slice(0, -2)))
    with pytest.raises(SystemExit):
        main([str(truth_dir / 'truth.csv'), str(tmp_path), '--json'])
    doc = json.loads(capsys.readouterr().out)
    assert doc['mpjpe_mm'] == pytest.approx(20.0) and doc['matched_frames'] == n - 2


@pytest.mark.parametrize('text, message', [
    ('a,b,c\n1,2,3\n', 'header must contain'),
    ('frame,stamp_ns,name,x,y,z\n0,5,nose,1,2,3\n', "unknown keypoint name 'nose'"),
    ('frame,stamp_ns,name,x,y,z\n0,5,head,1,two,3\n', 'cannot parse'),
    ('frame,stamp_ns,name,x,y,z\n0,5,head,1,nan,3\n', 'non-finite'),
    ('frame,stamp_ns,name,x,y,z\n0,5,head,1,2,3\n0,5,head,1,2,3\n', 'given twice'),
    ('frame,stamp_ns,name,x,y,z\n0,5,head,1,2,3\n1,5,neck,1,2,3\n', 'has frame'),
])
def test_malformed_predictions_exit_2_with_one_line(tmp_path, truth_dir, capsys, text,
                                                    message):
    (tmp_path / 'bad.csv').write_text(text)
    with pytest.raises(SystemExit) as ex:
        main([str(truth_dir), str(tmp_path / 'bad.csv')])
    assert ex.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith('evaluate: error:') and message in err[0]


def test_mismatched_and_missing_files_exit_2(tmp_path, truth, truth_dir, capsys):
    other = KeypointTable.from_arrays(truth.stamps + 12345, truth.points, truth.frames)
    write_keypoints_csv(tmp_path / 'other.csv', other)
    (tmp_path / 'empty.csv').write_text('frame,stamp_ns,name,x,y,z\n')
    for args, message in (([truth_dir, tmp_path / 'other.csv'], 'no predicted frame pairs'),
                          ([truth_dir, tmp_path / 'empty.csv'], 'no predicted frames'),
                          ([truth_dir, tmp_path / 'missing.csv'], 'no such file'),
                          ([tmp_path / 'nowhere', tmp_path / 'other.csv'], 'no such truth'),
                          ([tmp_path / 'other.csv', tmp_path / 'other.csv'], 'segment_lengths_m')):
        if message == 'segment_lengths_m':
            (tmp_path / 'shape.yaml').write_text('segment_lengths_m: [1, 2]\n')
        with pytest.raises(SystemExit) as ex:
            main([str(a) for a in args])
        assert ex.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], err


def test_incomplete_truth_is_rejected(truth):
    pts = truth.points.copy()
    pts[0, 0] = np.nan
    with pytest.raises(EvaluationError, match='all 15 keypoints'):
        evaluate_keypoints(_with(truth, pts), truth)
