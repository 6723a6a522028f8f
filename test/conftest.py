"""Shared test set-up: an isolated ROS 2 domain per test process, and common paths."""

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# Every test process (pytest-xdist worker) talks on its own DDS domain and only over
# loopback, so parallel runs and other machines never see each other's traffic.
os.environ['ROS_DOMAIN_ID'] = str(100 + os.getpid() % 100)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('RCUTILS_LOGGING_BUFFERED_STREAM', '1')


@pytest.fixture(scope='session')
def repo_root() -> Path:
    """The repository's root directory."""
    return REPO


# -- the fuzz tests' case count (test/fuzz_messages.py) ------------------------------------
_FUZZ_COUNTS: dict[str, int] = {}


def _local_fuzz_counts() -> dict[str, int]:
    module = sys.modules.get('fuzz_messages')
    return {name: len(cases) for name, cases in getattr(module, 'CASES', {}).items()}


def pytest_sessionfinish(session):
    """An xdist worker hands its fuzz counts to the controller."""
    workeroutput = getattr(session.config, 'workeroutput', None)
    if workeroutput is not None:
        workeroutput['fuzz_cases'] = _local_fuzz_counts()


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    """The controller collects each worker's fuzz counts."""
    for name, count in getattr(node, 'workeroutput', {}).get('fuzz_cases', {}).items():
        _FUZZ_COUNTS[name] = _FUZZ_COUNTS.get(name, 0) + count


def pytest_terminal_summary(terminalreporter):
    """One line: how many distinct malformed inputs the fuzz tests tried."""
    counts = dict(_FUZZ_COUNTS)
    for name, count in _local_fuzz_counts().items():
        counts[name] = counts.get(name, 0) + count
    if counts:
        if terminalreporter.config.getoption('verbose') > 0:
            for name, count in sorted(counts.items()):
                terminalreporter.write_line(f'fuzz: {count:6d} {name}')
        terminalreporter.write_line(f'fuzz: {sum(counts.values())} distinct cases tried by '
                                    f'{len(counts)} fuzz tests')
