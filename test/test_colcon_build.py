"""The package builds with colcon and its executables run the way ``ros2 run`` starts them.

``ros2 run PKG EXE`` looks the package up in the ament index (through AMENT_PREFIX_PATH,
which ``install/setup.bash`` sets) and executes ``<prefix>/lib/PKG/EXE``. This test does
exactly that after a real ``colcon build`` into a temporary directory.
"""

import configparser
import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def declared_executables() -> list[str]:
    """Names of the console scripts setup.py declares."""
    text = (REPO / 'setup.py').read_text()
    block = text.split("'console_scripts': [", 1)[1].split(']', 1)[0]
    return sorted(line.split('=')[0].strip().strip("'") for line in block.splitlines()
                  if '=' in line)


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory) -> Path:
    work = tmp_path_factory.mktemp('colcon')
    env = dict(os.environ, PATH=f'{BIN}{os.pathsep}{os.environ["PATH"]}')
    result = subprocess.run(
        [str(BIN / 'colcon'), 'build', '--paths', str(REPO),
         '--build-base', str(work / 'build'), '--install-base', str(work / 'install'),
         '--event-handlers', 'console_direct-'],
        cwd=work, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    assert 'Summary: 1 package finished' in result.stdout
    return work / 'install'


def run_sourced(install: Path, command: str) -> subprocess.CompletedProcess:
    """Run a shell command after ``source install/setup.bash``, as a ROS user would."""
    script = f'source {shlex.quote(str(install / "setup.bash"))} && {command}'
    env = dict(os.environ, PATH=f'{BIN}{os.pathsep}{os.environ["PATH"]}')
    env.pop('AMENT_PREFIX_PATH', None)
    # Run outside the source tree, so that `python -c` cannot import it from the cwd.
    return subprocess.run(['bash', '-c', script], env=env, capture_output=True, text=True,
                          timeout=120, cwd=install.parent)


def test_setup_cfg_installs_scripts_into_lib_pkg():
    cfg = configparser.ConfigParser()
    cfg.read(REPO / 'setup.cfg')
    assert cfg['install']['install_scripts'] == '$base/lib/bodyfit_ros'
    assert cfg['develop']['script_dir'] == '$base/lib/bodyfit_ros'


def test_package_is_in_the_ament_index(colcon_install):
    result = run_sourced(colcon_install, (
        'python -c "from ament_index_python.packages import get_package_prefix, '
        'get_package_share_directory as s; '
        "print(get_package_prefix('bodyfit_ros')); print(s('bodyfit_ros'))\""))
    assert result.returncode == 0, result.stderr
    prefix, share = result.stdout.split()
    assert Path(prefix) == colcon_install / 'bodyfit_ros'
    assert (Path(share) / 'package.xml').is_file()
    assert (Path(share) / 'config' / 'bodyfit.yaml').is_file()
    assert (Path(share) / 'launch' / 'bodyfit.launch.py').is_file()   # ros2 launch finds it


def test_every_declared_executable_is_installed_and_runs(colcon_install):
    lib = colcon_install / 'bodyfit_ros' / 'lib' / 'bodyfit_ros'
    installed = sorted(p.name for p in lib.iterdir())
    assert installed == declared_executables()
    for exe in installed:
        # What `ros2 run bodyfit_ros EXE --help` executes, found via the ament index.
        result = run_sourced(colcon_install, (
            'prefix=$(python -c "from ament_index_python.packages import get_package_prefix;'
            " print(get_package_prefix('bodyfit_ros'))\") && "
            f'"$prefix/lib/bodyfit_ros/{exe}" --help'))
        assert result.returncode == 0, f'{exe}: {result.stderr}'
        assert 'usage' in result.stdout.lower(), f'{exe} printed no usage: {result.stdout}'
        # The installed code is what ran, not the source tree.
        assert str(colcon_install) in run_sourced(
            colcon_install,
            'python -c "import bodyfit_ros; print(bodyfit_ros.__file__)"').stdout
