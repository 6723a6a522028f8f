"""Fixtures for the fitter's tests."""

import pytest

from bodyfit_ros.model.default_body import default_body


@pytest.fixture(scope='session')
def body():
    return default_body()


@pytest.fixture(scope='session')
def rendered():
    """One rendered, tracked frame's terms (:func:`rendered_case.rendered_case`)."""
    from rendered_case import rendered_case
    return rendered_case()
