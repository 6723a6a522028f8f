"""StereoCalibration: the three nodes' camera_info handling, a calibration changing mid-stream."""

import dataclasses

import numpy as np
import pytest

from bodyfit_ros.errors import CalibrationError
from bodyfit_ros.ros import conversions as conv
from bodyfit_ros.ros.calibration import StereoCalibration, calibration_difference
from bodyfit_ros.synth.config import StereoRigConfig
from bodyfit_ros.synth.render import build_rig


@pytest.fixture(scope='module')
def pair():
    return tuple(camera.calibration for camera in build_rig(StereoRigConfig()))


def test_frames_before_the_infos_and_after_an_invalid_one_are_refused(pair):
    left, right = pair
    cal = StereoCalibration()
    with pytest.raises(CalibrationError, match='cloud arrived before any left/camera_info'):
        cal.stereo('cloud')
    assert cal.update('left', conv.calibration_to_camera_info(left)).rejected is None
    bad = conv.calibration_to_camera_info(right)
    bad.k[0] = -1.0
    update = cal.update('right', bad)
    assert update.rejected and update.changed is None
    assert cal.update('right', bad).rejected is None           # reported once
    with pytest.raises(CalibrationError, match='right/camera_info is invalid'):
        cal.stereo()
    cal.update('right', conv.calibration_to_camera_info(right))
    assert cal.stereo().size == (left.width, left.height)


def test_a_calibration_changing_mid_stream_is_said_and_used(pair):
    left, right = pair
    cal = StereoCalibration(lambda side: f'/cam/{side}/camera_info')
    for side, c in (('left', left), ('right', right)):
        assert cal.update(side, conv.calibration_to_camera_info(c)).changed is None
    first = cal.stereo()
    # repeats (other stamps) change nothing and keep the same model (maps not rebuilt)
    assert cal.update('left', conv.calibration_to_camera_info(left, stamp=5)).changed is None
    assert cal.stereo() is first
    K = left.K.copy()
    K[0, 0] *= 1.1
    changed = dataclasses.replace(left, K=K)
    update = cal.update('left', conv.calibration_to_camera_info(changed))
    assert update.rejected is None
    assert update.changed.startswith('/cam/left/camera_info changed mid-stream (K)')
    second = cal.stereo()
    assert second is not first
    np.testing.assert_allclose(second.left.calibration.K, K)
    # a rejected message between two valid ones: the change is still said ...
    bad = conv.calibration_to_camera_info(left)
    bad.width = 0
    assert cal.update('left', bad).rejected
    assert 'changed mid-stream (K)' in cal.update(
        'left', conv.calibration_to_camera_info(left)).changed
    third = cal.stereo()
    # ... and the same calibration again after a rejected one is no change (same model)
    assert cal.update('left', bad).rejected
    assert cal.update('left', conv.calibration_to_camera_info(left)).changed is None
    assert cal.stereo() is third


def test_calibration_difference_names_what_differs(pair):
    left, _ = pair
    half = dataclasses.replace(left, width=left.width // 2, height=left.height // 2,
                               frame_id='other')
    text = calibration_difference(left, half)
    assert text == (f'size {left.width}x{left.height} -> {left.width // 2}x'
                    f"{left.height // 2}, frame '{left.frame_id}' -> 'other'")
    assert calibration_difference(left, left) == 'nothing'


def test_a_frame_waits_for_infos_that_come_just_after_it(pair):
    import threading
    import time

    left, right = pair
    cal = StereoCalibration()
    infos = [conv.calibration_to_camera_info(c) for c in (left, right)]

    def publish_late():
        time.sleep(0.2)
        for side, info in zip(('left', 'right'), infos, strict=True):
            cal.update(side, info)

    late = threading.Thread(target=publish_late)
    late.start()
    started = time.monotonic()
    model = cal.stereo('image', wait_s=5.0)       # the pair arrived first
    late.join()
    assert model.size == (left.width, left.height)
    assert time.monotonic() - started < 5.0        # it went on as soon as both came
    # infos that never come: the same error as without waiting, after the wait
    alone = StereoCalibration()
    alone.update('left', infos[0])
    with pytest.raises(CalibrationError, match='image arrived before any right/camera_info'):
        alone.stereo('image', wait_s=0.05)
