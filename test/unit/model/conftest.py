"""Fixtures for the body model tests."""

import pytest

from bodyfit_ros.model import default_body


@pytest.fixture(scope='session')
def body():
    return default_body()
