"""``track_bag`` on a small rendered bag: outputs, evaluation, and bad input."""

import hashlib
import os
import subprocess
import sys
from pathlib import Path

from bodyfit_ros.tools.evaluate import read_keypoints_csv

TRACK_BAG = Path(sys.executable).with_name('track_bag')


def run(*args, **kw):
    env = {k: v for k, v in os.environ.items() if k != '_ROS_WHEELS_BOOTSTRAP_COMPLETE'}
    return subprocess.run([str(TRACK_BAG), *map(str, args)], capture_output=True, text=True,
                          timeout=300, env=env, **kw)


def digest(folder: Path) -> dict:
    return {p.relative_to(folder): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob('*')) if p.is_file()}


def test_tracks_the_bag_and_reports_against_truth(small_bag, tmp_path):
    before = digest(small_bag)
    out = tmp_path / 'out'
    result = run(small_bag / 'stereo', '--init-clicks', small_bag / 'clicks.yaml', '--output',
                 out, '--truth', small_bag, '-q')
    assert result.returncode == 0, result.stderr
    summary = result.stdout.strip().splitlines()[-1]
    assert summary.startswith('summary: MPJPE') and 'coverage 100.0 %' in summary
    table = read_keypoints_csv(out / 'keypoints.csv')
    truth = read_keypoints_csv(small_bag / 'truth.csv')
    assert list(table.stamps) == list(truth.stamps)
    assert list(table.frames) == list(truth.frames)
    track = (out / 'track.csv').read_text().splitlines()
    assert track[0].startswith('frame,stamp_ns,state')
    assert [row.split(',')[2] for row in track[1:3]] == ['waiting'] * 2
    assert track[3].split(',')[2] == 'initialized'
    assert digest(small_bag) == before, 'the input bag was modified'


def test_the_params_file_sets_the_tracker(small_bag, tmp_path):
    # Every frame after the clicked one has fewer stereo points than this file asks for:
    # the track coasts on its prediction instead of fitting.
    params = tmp_path / 'params.yaml'
    params.write_text('/**/tracker_node:\n  ros__parameters:\n'
                      '    tracker.min_points: 10000000\n')
    out = tmp_path / 'out'
    result = run(small_bag / 'stereo', '--init-clicks', small_bag / 'clicks.yaml', '--output',
                 out, '--params-file', params, '-q')
    assert result.returncode == 0, result.stderr
    states = [row.split(',')[2] for row in (out / 'track.csv').read_text().splitlines()[1:]]
    assert states[2] == 'initialized' and set(states[3:]) == {'lost'}

    params.write_text('/**/tracker_node:\n  ros__parameters:\n    tracker.no_such: 1\n')
    bad = run(small_bag / 'stereo', '--output', tmp_path / 'o', '--params-file', params)
    assert bad.returncode == 2 and 'no_such' in bad.stderr and 'Traceback' not in bad.stderr
    assert not (tmp_path / 'o').exists()


def test_bad_input_exits_2_with_one_line(small_bag, tmp_path):
    missing = run(tmp_path / 'nope', '--output', tmp_path / 'o1')
    assert missing.returncode == 2
    assert missing.stderr.strip().count('\n') == 0 and 'no such bag' in missing.stderr
    assert not (tmp_path / 'o1').exists()

    (tmp_path / 'clicks.yaml').write_text('frame: [')
    bad_clicks = run(small_bag / 'stereo', '--init-clicks', tmp_path / 'clicks.yaml',
                     '--output', tmp_path / 'o2')
    assert bad_clicks.returncode == 2 and 'not valid YAML' in bad_clicks.stderr
    assert 'Traceback' not in bad_clicks.stderr
    assert not (tmp_path / 'o2').exists()

    (tmp_path / 'taken').mkdir()
    exists = run(small_bag / 'stereo', '--output', tmp_path / 'taken', '--stop', '3')
    assert exists.returncode == 2 and 'output exists' in exists.stderr

    not_a_bag = tmp_path / 'junk'
    not_a_bag.mkdir()
    (not_a_bag / 'metadata.yaml').write_text('not: a bag\n')
    junk = run(not_a_bag, '--output', tmp_path / 'o3')
    assert junk.returncode == 2 and 'Traceback' not in junk.stderr
    assert len(junk.stderr.strip().splitlines()) == 1
