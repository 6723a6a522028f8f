"""rclpy messages ⇄ numpy for the nodes: :mod:`bodyfit_ros.ros.msgconv` bound to rclpy.

Every function here is the one conversion layer (:mod:`~bodyfit_ros.ros.msgconv`, shared
with the bag tools) with rclpy's message classes, :data:`RCLPY_TYPES`: the reading side is
re-exported as it is, the building side fixes the classes. The channel rule is the
layer's: colour arrays are RGB whatever the message's encoding (``bgr8`` reads as RGB, and
``numpy_to_image(rgb, 'bgr8')`` stores BGR bytes).

Byte fields are filled with ``array.array('B').frombytes(array)``, the fast path of rclpy's
``uint8[]`` setter (DESIGN.md §2); assigning a list or a memoryview is ~1000× slower.
"""

from __future__ import annotations

import array

import numpy as np
from builtin_interfaces.msg import Time
from sensor_msgs.msg import (
    CameraInfo,
    Image,
    JointState,
    PointCloud2,
    PointField,
    RegionOfInterest,
)
from std_msgs.msg import Header
from stereo_msgs.msg import DisparityImage

from bodyfit_ros.errors import ImageError
from bodyfit_ros.ros import msgconv
from bodyfit_ros.ros.msgconv import (
    IMAGE_ENCODINGS,
    RAW_IMAGE_ENCODINGS,
    CameraInfoCache,
    MessageTypes,
    camera_info_to_calibration,
    stamp_to_ns,
)
from bodyfit_ros.vision.calibration import CameraCalibration

__all__ = [
    'IMAGE_ENCODINGS', 'RAW_IMAGE_ENCODINGS', 'RCLPY_TYPES', 'CameraInfoCache',
    'calibration_to_camera_info', 'camera_info_to_calibration', 'disparity_to_msg',
    'image_to_numpy', 'make_header', 'msg_to_disparity', 'ns_to_stamp', 'numpy_to_image',
    'pointcloud2_to_numpy', 'points_to_pointcloud2', 'stamp_to_ns',
]

def _byte_array(data: np.ndarray) -> array.array:
    buffer = array.array('B')
    buffer.frombytes(data)
    return buffer


def _double_array(values: np.ndarray) -> array.array:
    buffer = array.array('d')
    buffer.frombytes(np.ascontiguousarray(values, dtype=np.float64).reshape(-1).view(np.uint8))
    return buffer


#: rclpy's message classes for :mod:`~bodyfit_ros.ros.msgconv`'s builders.
RCLPY_TYPES = MessageTypes(
    Time=Time, Header=Header, Image=Image, CameraInfo=CameraInfo,
    RegionOfInterest=RegionOfInterest, PointCloud2=PointCloud2, PointField=PointField,
    DisparityImage=DisparityImage, JointState=JointState, bytes_field=_byte_array,
    floats_field=_double_array)


# -- stamps -------------------------------------------------------------------------------
def ns_to_stamp(ns: int) -> Time:
    """Integer nanoseconds as a ``builtin_interfaces/Time`` (InputError below 0)."""
    return msgconv.time_msg(RCLPY_TYPES, int(ns))


def make_header(stamp, frame_id: str) -> Header:
    """A Header from a Time message or integer nanoseconds."""
    return msgconv.header_msg(RCLPY_TYPES, stamp, frame_id)


# -- Image --------------------------------------------------------------------------------
def mask_to_numpy(msg: Image, what: str = 'mask') -> np.ndarray:
    """A mono8 mask message (silhouette, model mask) as a uint8 (H, W) array.

    Raises
    ------
    ImageError
        Another encoding than ``mono8`` / ``8UC1``, or a malformed image.
    """
    if msg.encoding not in ('mono8', '8UC1'):
        raise ImageError(f'{what} encoding {msg.encoding!r} is not supported; supported: '
                         'mono8')
    return image_to_numpy(msg)


def image_to_numpy(msg: Image) -> np.ndarray:
    """The pixels of a ``sensor_msgs/Image``: :func:`msgconv.image_to_array` (RGB rule).

    Parameters
    ----------
    msg : sensor_msgs.msg.Image
        Any encoding of :data:`IMAGE_ENCODINGS`.

    Returns
    -------
    ndarray, shape (H, W) or (H, W, 3)
        uint8, uint16 or float32; colour images as RGB.

    Raises
    ------
    ImageError
        Unsupported encoding or sizes that do not fit the payload.
    """
    return msgconv.image_to_array(msg)


def numpy_to_image(pixels: np.ndarray, encoding: str, stamp=None,
                   frame_id: str = '') -> Image:
    """A ``sensor_msgs/Image`` from an array (:func:`msgconv.image_msg`).

    Parameters
    ----------
    pixels : ndarray, shape (H, W) or (H, W, 3)
        dtype per ``encoding``; colour arrays are RGB for every colour encoding.
    encoding : str
        One of :data:`IMAGE_ENCODINGS`.
    stamp : builtin_interfaces.msg.Time or int (ns), optional
    frame_id : str
    """
    return msgconv.image_msg(RCLPY_TYPES, pixels, encoding, stamp, frame_id)


# -- PointCloud2 ----------------------------------------------------------------------------
def points_to_pointcloud2(xyz: np.ndarray, rgb: np.ndarray | None = None, stamp=None,
                          frame_id: str = '', valid: np.ndarray | None = None) -> PointCloud2:
    """A ``sensor_msgs/PointCloud2`` (x, y, z float32, optional rgb): ``pointcloud2_msg``."""
    return msgconv.pointcloud2_msg(RCLPY_TYPES, xyz, rgb, stamp, frame_id, valid)


def pointcloud2_to_numpy(msg: PointCloud2, organized: bool = False,
                         remove_invalid: bool = False
                         ) -> tuple[np.ndarray, np.ndarray | None]:
    """``(xyz, rgb)`` of a ``sensor_msgs/PointCloud2``: ``msgconv.pointcloud2_to_arrays``."""
    return msgconv.pointcloud2_to_arrays(msg, organized, remove_invalid)


# -- DisparityImage -----------------------------------------------------------------------
def disparity_to_msg(disparity: np.ndarray, f_px: float, baseline_m: float,
                     min_disparity: float, max_disparity: float, delta_d: float,
                     valid_window: tuple[int, int, int, int], stamp=None,
                     frame_id: str = '') -> DisparityImage:
    """A ``stereo_msgs/DisparityImage`` (32FC1), see :func:`msgconv.disparity_msg`."""
    return msgconv.disparity_msg(RCLPY_TYPES, disparity, f_px, baseline_m, min_disparity,
                                 max_disparity, delta_d, valid_window, stamp, frame_id)


def msg_to_disparity(msg: DisparityImage) -> np.ndarray:
    """(H, W) float32 disparity, NaN invalid, see :func:`msgconv.disparity_msg_to_array`."""
    return msgconv.disparity_msg_to_array(msg)


# -- CameraInfo ----------------------------------------------------------------------------
def calibration_to_camera_info(calibration: CameraCalibration, stamp=None,
                               frame_id: str | None = None) -> CameraInfo:
    """A ``sensor_msgs/CameraInfo`` from a calibration, see :func:`msgconv.camera_info_msg`."""
    return msgconv.camera_info_msg(RCLPY_TYPES, calibration, stamp, frame_id)
