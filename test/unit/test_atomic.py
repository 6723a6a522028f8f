"""Atomic outputs: all or nothing, and the permissions a plain write would give."""

import os
import stat

import pytest

from bodyfit_ros.atomic import atomic_directory, write_text_atomic


@pytest.fixture(params=[0o022, 0o077])
def umask(request):
    """Run the test under a given umask, restored afterwards."""
    old = os.umask(request.param)
    yield request.param
    os.umask(old)


def _mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


def test_written_file_has_the_umask_permissions(tmp_path, umask):
    out = write_text_atomic(tmp_path / 'a.txt', 'hello')
    assert out.read_text() == 'hello'
    assert _mode(out) == 0o666 & ~umask
    assert [p.name for p in tmp_path.iterdir()] == ['a.txt']


def test_directory_has_the_umask_permissions(tmp_path, umask):
    with atomic_directory(tmp_path / 'out') as tmp:
        (tmp / 'x').write_text('1')
    assert (tmp_path / 'out' / 'x').read_text() == '1'
    assert _mode(tmp_path / 'out') == 0o777 & ~umask


def test_failed_build_leaves_the_old_directory_and_no_partial(tmp_path):
    with atomic_directory(tmp_path / 'out') as tmp:
        (tmp / 'x').write_text('old')
    with pytest.raises(RuntimeError), atomic_directory(tmp_path / 'out', overwrite=True) as tmp:
        (tmp / 'x').write_text('new')
        raise RuntimeError('interrupted')
    assert (tmp_path / 'out' / 'x').read_text() == 'old'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['out']


def test_existing_directory_is_refused_without_overwrite(tmp_path):
    (tmp_path / 'out').mkdir()
    with pytest.raises(FileExistsError), atomic_directory(tmp_path / 'out'):
        pytest.fail('the body must not run')
