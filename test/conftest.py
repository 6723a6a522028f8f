"""Shared test set-up: an isolated ROS 2 domain per test process, and common paths."""

import os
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
