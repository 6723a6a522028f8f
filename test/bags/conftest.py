"""Bag-test fixtures shared by the tools' tests."""

import pytest

from bodyfit_ros.synth import MotionSegment, SequenceConfig
from bodyfit_ros.tools.make_demo_bag import write_sequence


@pytest.fixture(scope='session')
def small_bag(tmp_path_factory):
    """A short rendered bag (2 empty frames, then a standing person) with truth and clicks."""
    out = tmp_path_factory.mktemp('bag') / 'seq'
    write_sequence(SequenceConfig(motion=(MotionSegment('stand', 0.35),), fps=15,
                                  empty_frames=2), out, compression_level=1)
    return out
