"""The interim `make demo` program: a real fit on a synthetic cloud of the model's skin."""

import os
import re
import subprocess
import sys

import pytest

from bodyfit_ros.tools import model_demo


def _run(*args):
    """The demo as the console script runs it: its own process, one BLAS thread."""
    env = {k: v for k, v in os.environ.items() if not k.endswith('_NUM_THREADS')}
    return subprocess.run([sys.executable, '-m', 'bodyfit_ros.tools.model_demo', *args],
                          capture_output=True, text=True, env=env, timeout=120)


def test_demo_recovers_shape_and_pose():
    result = _run('--seed', '0')
    assert result.returncode == 0, result.stderr
    out = result.stdout
    mpjpe = float(re.search(r'-> fit ([0-9.]+) mm', out).group(1))
    median_seg = float(re.search(r'median error ([0-9.]+) %', out).group(1))
    assert mpjpe < 20.0 and median_seg < 3.0, out
    assert 'l_thigh' in out and 'shoulder_width' in out


def test_demo_help_and_bad_options(capsys):
    with pytest.raises(SystemExit) as exit_info:
        model_demo.main(['--help'])
    assert exit_info.value.code == 0
    assert 'usage' in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_info:
        model_demo.main(['--points', '5'])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith('model_demo: error:') and '--points' in err


def test_demo_writes_its_outputs(tmp_path, capsys):
    from bodyfit_ros.model import load_body, mesh_report, read_ply
    out = tmp_path / 'demo'
    result = _run('--seed', '2', '--points', '800', '--max-evaluations', '20',
                  '--output', str(out))
    assert result.returncode == 0, result.stderr
    assert sorted(p.name for p in out.iterdir()) == ['body.ply', 'body.urdf', 'model.yaml',
                                                     'points.csv']
    body, shape = load_body(out / 'model.yaml')
    assert shape is not None and shape.shape == (body.n_shape,)
    verts, faces = read_ply(out / 'body.ply')
    assert mesh_report(faces, len(verts))['closed']
    with pytest.raises(SystemExit) as exit_info:       # refuses to overwrite by default
        model_demo.main(['--output', str(out)])
    assert exit_info.value.code == 2
    assert '--overwrite' in capsys.readouterr().err
