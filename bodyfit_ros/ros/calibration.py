"""A node's stereo calibration from its two camera_info topics (one helper, three nodes).

stereo_node, silhouette_node and tracker_node all keep the latest ``left/camera_info``
and ``right/camera_info`` and build the :class:`~bodyfit_ros.vision.camera.StereoCameraModel`
of the pair when a frame needs it. :class:`StereoCalibration` does that once for all of
them, with the same error messages everywhere.

A calibration that changes mid-stream (a new calibration taken, a camera re-configured)
is taken as it comes: the next frame uses a stereo model built from the new pair, so
its rectification maps are rebuilt (they are cached per calibration), and
:meth:`StereoCalibration.update` says what changed so the node logs one line.
Identical repeats of a camera_info cost nothing (``CameraInfoCache`` keeps one object
per distinct message).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from bodyfit_ros.errors import CalibrationError
from bodyfit_ros.ros.msgconv import CameraInfoCache
from bodyfit_ros.vision.camera import StereoCameraModel, StereoModelCache

SIDES = ('left', 'right')

#: How long stereo_node's worker holds a pair that arrived before the first camera_info
#: of a camera, seconds: a bag's first pair and its camera_infos are published together
#: (infos first), but which subscription's callback runs first is chance, and a dropped
#: first pair shortens an empty lead-in the silhouettes and the floor learn from.
FIRST_INFO_WAIT_S = 1.0


@dataclass(frozen=True)
class InfoUpdate:
    """What one camera_info message changed.

    Attributes
    ----------
    rejected : str or None
        Why the message was refused, the first time it is (repeats: None).
    changed : str or None
        A one-line account of a valid calibration replacing another one (None: first,
        unchanged or rejected).
    """

    rejected: str | None = None
    changed: str | None = None


def calibration_differences(old, new) -> list[str]:
    """What differs between two calibrations (size, K, D, R, P, model, frame); [] = equal."""
    parts = []
    if (old.width, old.height) != (new.width, new.height):
        parts.append(f'size {old.width}x{old.height} -> {new.width}x{new.height}')
    for name in ('K', 'D', 'R', 'P'):
        a, b = np.asarray(getattr(old, name)), np.asarray(getattr(new, name))
        if a.shape != b.shape or not np.array_equal(a, b):
            parts.append(name)
    if old.distortion_model != new.distortion_model:
        parts.append(f'distortion {old.distortion_model!r} -> {new.distortion_model!r}')
    if old.frame_id != new.frame_id:
        parts.append(f'frame {old.frame_id!r} -> {new.frame_id!r}')
    return parts


def calibration_difference(old, new) -> str:
    """:func:`calibration_differences` in a few words (``'nothing'`` when equal)."""
    return ', '.join(calibration_differences(old, new)) or 'nothing'


class StereoCalibration:
    """The latest valid calibration of both cameras and their stereo model (thread safe).

    Parameters
    ----------
    topic_of : callable
        ``topic_of(side)`` → the resolved camera_info topic name, for messages.
    """

    def __init__(self, topic_of: Callable[[str], str] = lambda side: f'{side}/camera_info'):
        self.infos = {side: CameraInfoCache() for side in SIDES}
        self._models = StereoModelCache()
        self._topic_of = topic_of
        self._last_valid = dict.fromkeys(SIDES)   # across a rejected message in between
        self._arrived = threading.Condition()

    def update(self, side: str, msg) -> InfoUpdate:
        """Take one camera_info message of ``side`` (``'left'`` or ``'right'``)."""
        cache = self.infos[side]
        before = self._last_valid[side]
        rejected = cache.update_reporting(msg)
        after = cache.calibration
        changed = None
        if before is not None and after is not None and after is not before:
            differences = calibration_differences(before, after)
            if not differences:             # valid again after a rejected message
                cache.calibration = after = before      # the same maps serve it
            else:
                changed = (f'{self._topic_of(side)} changed mid-stream '
                           f'({", ".join(differences)}): new calibration, '
                           'rectification rebuilt from the next frame')
        if after is not None:
            self._last_valid[side] = after
        with self._arrived:
            self._arrived.notify_all()
        return InfoUpdate(rejected, changed)

    def stereo(self, what: str = 'frame', wait_s: float = 0.0) -> StereoCameraModel:
        """The stereo model of the latest calibrations.

        Parameters
        ----------
        what : str
            What needs it, for the message (``'image'``, ``'cloud'``, ``'disparity'``).
        wait_s : float
            While a camera has sent no camera_info yet, wait up to this long for it
            (from a worker thread, never an executor callback), seconds.

        Raises
        ------
        CalibrationError
            ``'<what> arrived before any <topic>'`` or ``'<topic> is invalid: <why>'``,
            or the pair does not make a stereo rig.
        """
        if wait_s > 0:
            with self._arrived:
                self._arrived.wait_for(lambda: all(self.infos[side].received
                                                   for side in SIDES), timeout=wait_s)
        for side in SIDES:
            cache = self.infos[side]
            if cache.calibration is None:
                topic = self._topic_of(side)
                if cache.received == 0:
                    raise CalibrationError(f'{what} arrived before any {topic}')
                raise CalibrationError(f'{topic} is invalid: {cache.error}')
        return self._models.get(self.infos['left'].calibration,
                                self.infos['right'].calibration)
