"""Compiled kernels are cached where they can be: beside the sources, else per user.

An installed package (colcon, system, a read-only image) cannot hold numba's cache; the
kernels must then go to ``$XDG_CACHE_HOME/bodyfit_ros/numba`` and load from there on the
next start. The read-only package is a copy of ``bodyfit_ros`` bind-mounted read-only in a
private mount namespace (root cannot be kept out of a directory by its permissions).
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bodyfit_ros import compiled

REPO = Path(__file__).resolve().parents[2]

PROBE = '''
import bodyfit_ros.compiled as c
import bodyfit_ros.model
print(c.PACKAGE_DIR)
print(c.cache_directory())
'''


def test_the_policy_follows_the_environment_and_the_package_directory(monkeypatch, tmp_path):
    monkeypatch.setenv('NUMBA_CACHE_DIR', str(tmp_path / 'configured'))
    assert compiled.cache_directory() == tmp_path / 'configured'
    monkeypatch.delenv('NUMBA_CACHE_DIR')
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path / 'xdg'))
    monkeypatch.setattr(compiled, '_package_writable', lambda: False)
    assert compiled.cache_directory() == tmp_path / 'xdg' / 'bodyfit_ros' / 'numba'
    monkeypatch.setattr(compiled, '_package_writable', lambda: True)
    assert compiled.cache_directory() is None


def _can_mount_read_only() -> bool:
    if shutil.which('unshare') is None:
        return False
    probe = subprocess.run(['unshare', '-m', 'true'], capture_output=True)
    return probe.returncode == 0


@pytest.mark.slow
@pytest.mark.skipif(not _can_mount_read_only(), reason='no private mount namespace here')
def test_a_read_only_package_caches_its_kernels_in_the_user_cache(tmp_path):
    source = tmp_path / 'site'
    shutil.copytree(REPO / 'bodyfit_ros', source / 'bodyfit_ros',
                    ignore=shutil.ignore_patterns('__pycache__'))
    cache = tmp_path / 'xdg'
    env = {k: v for k, v in os.environ.items() if k != 'NUMBA_CACHE_DIR'}
    env.update(XDG_CACHE_HOME=str(cache), PYTHONPATH=str(source), PYTHONDONTWRITEBYTECODE='1')
    script = (f'mount --bind {source} {source} && mount -o remount,ro,bind {source} && '
              f'exec {sys.executable} -c "$PROBE"')

    def start() -> str:
        result = subprocess.run(['unshare', '-m', 'sh', '-c', script], capture_output=True,
                                text=True, timeout=600, env={**env, 'PROBE': PROBE},
                                cwd=tmp_path)
        assert result.returncode == 0, result.stderr[-3000:]
        package, where = result.stdout.strip().splitlines()[-2:]
        assert package == str(source / 'bodyfit_ros')
        return where

    where = start()
    assert where == str(cache / 'bodyfit_ros' / 'numba')
    indexes = sorted((cache / 'bodyfit_ros' / 'numba').rglob('*.nbi'))
    assert indexes, 'no kernel was cached in the user cache'
    assert not list(source.rglob('*.nbi')), 'the read-only package got cache files'
    stamps = {p: p.stat().st_mtime_ns for p in indexes}
    start()                                   # loads from the cache: nothing recompiled
    assert {p: p.stat().st_mtime_ns for p in indexes} == stamps
    assert sorted((cache / 'bodyfit_ros' / 'numba').rglob('*.nbi')) == indexes


def test_every_kernel_is_compiled_at_import_and_never_later():
    """Explicit signatures only: a call with other types fails instead of compiling."""
    import importlib

    from numba.core.registry import CPUDispatcher

    modules = ['bodyfit_ros.model.field_kernel', 'bodyfit_ros.model.kinematics_kernel',
               'bodyfit_ros.fit.rays', 'bodyfit_ros.fit.inside',
               'bodyfit_ros.fit.interpenetration']
    kernels = {f'{name}.{attr}': value for name in modules
               for attr, value in vars(importlib.import_module(name)).items()
               if isinstance(value, CPUDispatcher)}
    assert len(kernels) >= 10, sorted(kernels)
    for name, dispatcher in kernels.items():
        assert dispatcher.signatures, f'{name} has no compiled signature'
        assert not dispatcher._can_compile, f'{name} would compile on a later call'
