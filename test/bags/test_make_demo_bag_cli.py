"""make_demo_bag's command line: a small run, and bad input as one line with exit 2."""

import pytest
import yaml

from bodyfit_ros.tools.bagio import open_bag
from bodyfit_ros.tools.evaluate import read_keypoints_csv
from bodyfit_ros.tools.make_demo_bag import main

SMALL = ['--width', '64', '--height', '48', '--fps', '10', '--empty-frames', '1',
         '--motion', 'walk_turn:0.3,bend_squat:0.2:0.5']


def _run(args, capsys):
    with pytest.raises(SystemExit) as ex:
        main([str(a) for a in args])
    out = capsys.readouterr()
    return ex.value.code, out.out, out.err


def test_a_small_sequence(tmp_path, capsys):
    code, out, _ = _run(['--output', tmp_path / 'seq', *SMALL, '--contact-sheet',
                         tmp_path / 'sheet.png'], capsys)
    assert code == 0 and 'wrote' in out and (tmp_path / 'sheet.png').stat().st_size > 0
    with open_bag(tmp_path / 'seq' / 'stereo') as bag:
        pairs = list(bag.stereo_pairs())
    assert len(pairs) == 6 and pairs[0].left.shape == (48, 64, 3)
    truth = read_keypoints_csv(tmp_path / 'seq' / 'truth.csv')
    assert list(truth.frames) == [1, 2, 3, 4, 5]
    clicks = yaml.safe_load((tmp_path / 'seq' / 'clicks.yaml').read_text())
    assert clicks['frame'] == 1 and len(clicks['left']) == len(clicks['right']) == 15
    # An existing output is kept unless --overwrite is given.
    code, _, err = _run(['--output', tmp_path / 'seq', *SMALL], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and 'exists' in err
    code, _, _ = _run(['--output', tmp_path / 'seq', *SMALL, '--overwrite'], capsys)
    assert code == 0


@pytest.mark.parametrize('args, message', [
    (['--motion', 'dance:1'], 'bad --motion item'),
    (['--motion', 'arms:x'], 'bad --motion item'),
    (['--fps', '0'], 'fps must lie'),
    (['--width', '8'], 'image size'),
    (['--empty-frames', '2', '--max-frames', '2'], 'no frame with the person'),
])
def test_bad_arguments(tmp_path, capsys, args, message):
    code, _, err = _run(['--output', tmp_path / 'out', *args], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and message in lines[0], err
    assert not (tmp_path / 'out').exists()
