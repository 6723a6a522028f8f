"""The numeric core must import without rclpy or any ROS message package."""

import subprocess
import sys

import pytest

CORE_MODULES = [
    'bodyfit_ros.errors',
    'bodyfit_ros.settings',
    'bodyfit_ros.params_file',
    'bodyfit_ros.model',
    'bodyfit_ros.fit',
    'bodyfit_ros.vision',
    'bodyfit_ros.synth',
]

PROBE = r'''
import importlib, pkgutil, sys
root = importlib.import_module(sys.argv[1])
names = [root.__name__]
if hasattr(root, '__path__'):
    names += [m.name for m in pkgutil.walk_packages(root.__path__, root.__name__ + '.')]
for name in names:
    importlib.import_module(name)
tops = {m.split('.')[0] for m in sys.modules}
bad = sorted(t for t in tops if t in ('rclpy', 'rosbags', 'mcap') or t.endswith('_msgs'))
print(' '.join(bad))
'''


@pytest.mark.parametrize('module', CORE_MODULES)
def test_core_module_imports_no_ros(module):
    result = subprocess.run([sys.executable, '-c', PROBE, module],
                            capture_output=True, text=True, check=True)
    assert result.stdout.strip() == '', f'{module} pulled in: {result.stdout.strip()}'
