"""Fixtures for the fitter's tests."""

import pytest

from bodyfit_ros.model.default_body import default_body


@pytest.fixture(scope='session')
def body():
    return default_body()
