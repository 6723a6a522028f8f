"""rosbag2 (MCAP) bag input and output with ``rosbags``, as plain numpy records.

Reading: :func:`open_bag` opens a rosbag2 directory or a single ``.mcap`` file;
:meth:`BagReader.stereo_pairs` yields synchronized :class:`StereoPair` records (numpy
images, :class:`~bodyfit_ros.vision.calibration.CameraCalibration`, stamp, index of the
left image message), with no rosbags type leaking out. Writing: :class:`BagWriter` writes
Jazzy-compatible bags (metadata version 8, MCAP storage, indexed, zstd-compressed chunks)
of images, camera infos and joint states.

Message contents go through the one conversion layer, :mod:`bodyfit_ros.ros.msgconv`
(the nodes' too), with rosbags' typestore classes (:func:`message_types`) for writing: the
same encodings, channel rule (arrays are RGB) and checks as live.

Every failure is a :class:`~bodyfit_ros.errors.BagFormatError` (or the conversion layer's
:class:`~bodyfit_ros.errors.ImageError` / :class:`~bodyfit_ros.errors.CalibrationError` for
an unusable image or camera info) with one line naming what is wrong.
"""

import os
import shutil
import tempfile
from binascii import crc32
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Reader, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin
from rosbags.typesys import Stores, get_typestore

from bodyfit_ros.errors import BagFormatError, BodyfitError, InputError
from bodyfit_ros.ros import msgconv
from bodyfit_ros.ros.msgconv import (
    RAW_IMAGE_ENCODINGS,
    MessageTypes,
    camera_info_to_calibration,
    image_to_array,
    stamp_to_ns,
)
from bodyfit_ros.vision.calibration import CameraCalibration

IMAGE = 'sensor_msgs/msg/Image'
CAMERA_INFO = 'sensor_msgs/msg/CameraInfo'
JOINT_STATE = 'sensor_msgs/msg/JointState'

_TYPESTORE = None
_MESSAGE_TYPES = None


def typestore():
    """The shared ROS 2 Jazzy typestore of rosbags."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


def _uint8_field(data: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(data, dtype=np.uint8).reshape(-1)


def _float64_field(values: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(values, dtype=np.float64).reshape(-1)


def message_types() -> MessageTypes:
    """The typestore's classes for :mod:`~bodyfit_ros.ros.msgconv`'s message builders."""
    global _MESSAGE_TYPES
    if _MESSAGE_TYPES is None:
        t = typestore().types
        _MESSAGE_TYPES = MessageTypes(
            Time=t['builtin_interfaces/msg/Time'], Header=t['std_msgs/msg/Header'],
            Image=t[IMAGE], CameraInfo=t[CAMERA_INFO],
            RegionOfInterest=t['sensor_msgs/msg/RegionOfInterest'],
            PointCloud2=t['sensor_msgs/msg/PointCloud2'],
            PointField=t['sensor_msgs/msg/PointField'],
            DisparityImage=t['stereo_msgs/msg/DisparityImage'], JointState=t[JOINT_STATE],
            bytes_field=_uint8_field, floats_field=_float64_field)
    return _MESSAGE_TYPES


@dataclass(frozen=True)
class StereoTopics:
    """Names of the four topics of a stereo pair (the layout of ``bags/demo``)."""

    left_image: str = '/stereo/left/image_raw'
    right_image: str = '/stereo/right/image_raw'
    left_info: str = '/stereo/left/camera_info'
    right_info: str = '/stereo/right/camera_info'

    @classmethod
    def under(cls, namespace: str) -> 'StereoTopics':
        """The topics ``<namespace>/left/image_raw`` etc."""
        ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
        return cls(f'{ns}/left/image_raw', f'{ns}/right/image_raw',
                   f'{ns}/left/camera_info', f'{ns}/right/camera_info')

    def as_tuple(self) -> tuple[str, str, str, str]:
        """``(left_image, right_image, left_info, right_info)``."""
        return self.left_image, self.right_image, self.left_info, self.right_info


@dataclass(frozen=True)
class TopicInfo:
    """A topic of a bag: message type and message count."""

    name: str
    msgtype: str
    count: int


@dataclass(frozen=True, eq=False)
class StereoPair:
    """One synchronized stereo pair read from a bag.

    Attributes
    ----------
    index : int
        0-based index of the left image message on its topic (``frame`` of
        ``keypoints.csv``).
    stamp_ns : int
        Header stamp of the left image.
    left, right : ndarray, shape (H, W, 3) uint8 RGB, or (H, W) uint8 / uint16
        One of :data:`RAW_IMAGE_ENCODINGS` read by :func:`msgconv.image_to_array` (colour
        as RGB, mono8/8UC1 uint8, mono16/16UC1 uint16).
    left_info, right_info : CameraCalibration
        The latest camera info of each camera at that stamp.
    right_stamp_ns : int
        Header stamp of the right image (equal to ``stamp_ns`` up to the tolerance).
    """

    index: int
    stamp_ns: int
    left: np.ndarray
    right: np.ndarray
    left_info: CameraCalibration
    right_info: CameraCalibration
    right_stamp_ns: int


def resolve_bag_path(path: str | os.PathLike) -> Path:
    """The bag at ``path``, which may also be a directory holding exactly one bag.

    A rosbag2 directory or a ``.mcap`` file is returned as it is; a directory without
    metadata.yaml holding one rosbag2 directory gives that one (``bags/demo`` →
    ``bags/demo/stereo``).

    Raises
    ------
    BagFormatError
        Nothing is there, or the directory holds no (or several) bags.
    """
    path = Path(path)
    if not path.exists():
        raise BagFormatError(f'bag not found: {path}')
    if path.is_dir() and not (path / 'metadata.yaml').is_file():
        inner = sorted(d for d in path.iterdir() if (d / 'metadata.yaml').is_file())
        if len(inner) == 1:
            return inner[0]
        if len(inner) > 1:
            raise BagFormatError(f'{path} holds several bags: '
                                 f'{", ".join(d.name for d in inner)}; name one')
        files = sorted(path.glob('*.mcap')) + sorted(path.glob('*.db3'))
        if len(files) == 1:
            return files[0]
        raise BagFormatError(f'cannot open bag {path}: no metadata.yaml (not a rosbag2 '
                             f'directory)')
    return path


class BagReader:
    """An open rosbag2 bag: a directory with metadata.yaml or a bare ``.mcap`` file.

    The path is resolved with :func:`resolve_bag_path`.

    Use as a context manager, or call :meth:`close`.

    Parameters
    ----------
    path : path-like

    Raises
    ------
    BagFormatError
        The path does not exist or is not a readable rosbag2 bag.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = resolve_bag_path(path)
        try:
            self._reader = Reader(self.path)
            self._reader.open()
        except BodyfitError:
            raise
        except Exception as err:  # rosbags raises several types for broken bags
            raise BagFormatError(f'cannot open bag {self.path}: {err}') from err
        self._store = typestore()

    def __enter__(self) -> 'BagReader':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Close the bag."""
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """Topics of the bag by name."""
        try:
            return {str(name): TopicInfo(str(name), str(info.msgtype or ''),
                                         int(info.msgcount))
                    for name, info in self._reader.topics.items()}
        except Exception as err:  # metadata values of the wrong type (a name that is a number)
            raise BagFormatError(f'cannot list the topics of {self.path} (malformed '
                                 f'metadata?): {type(err).__name__}: {err}') from err

    def require_topics(self, names: Iterable[str], msgtype: str | None = None) -> None:
        """Raise :class:`BagFormatError` naming the topics that are missing (or mistyped)."""
        topics = self.topics
        missing = [n for n in names if n not in topics]
        if missing:
            raise BagFormatError(f'bag {self.path} lacks topic(s) {", ".join(missing)}; it has '
                                 f'{", ".join(sorted(topics)) or "no topics"}')
        if msgtype is not None:
            wrong = [n for n in names if topics[n].msgtype != msgtype]
            if wrong:
                raise BagFormatError(f'topic(s) {", ".join(wrong)} are not {msgtype} in '
                                     f'{self.path}')

    def raw_messages(self, topics: Sequence[str] | None = None, start_ns: int | None = None,
                     ) -> Iterator[tuple[str, str, int, bytes]]:
        """Stored messages in log-time order.

        Parameters
        ----------
        topics : sequence of str, optional
            Only these topics (default all; topics the bag lacks give nothing).
        start_ns : int, optional
            Only messages logged at or after this time, ns.

        Yields
        ------
        topic : str
        msgtype : str
        log_time_ns : int
        data : bytes
            The CDR bytes as stored.

        Raises
        ------
        BagFormatError
            The storage cannot be read, or (a pass from the start read to its end) it
            holds fewer messages than the bag's index lists: rosbags ends a damaged MCAP
            chunk or a truncated file silently, which would otherwise read as a shorter bag.
        """
        conns = [c for c in self._reader.connections if topics is None or c.topic in topics]
        if not conns:  # (rosbags reads every connection when given none)
            return
        read = 0
        try:
            for conn, timestamp, data in self._reader.messages(connections=conns,
                                                               start=start_ns):
                read += 1
                yield conn.topic, conn.msgtype, int(timestamp), bytes(data)
        except BodyfitError:
            raise
        except Exception as err:
            raise BagFormatError(f'cannot read messages of {self.path} (damaged or '
                                 f'truncated?): {type(err).__name__}: {err}') from err
        listed = sum(max(int(c.msgcount or 0), 0) for c in conns)
        if start_ns is None and read < listed:
            raise BagFormatError(f'{self.path} is damaged or truncated: {read} of the '
                                 f'{listed} messages its index lists could be read')

    def first_log_time(self, topics: Sequence[str] | None = None) -> int | None:
        """Log time of the first message on ``topics`` (default all), ns; None if none."""
        return next((stamp for _, _, stamp, _ in self.raw_messages(topics)), None)

    def count_messages(self, topics: Sequence[str] | None = None,
                       start_ns: int | None = None) -> int:
        """Messages on ``topics`` (default all) logged at or after ``start_ns``.

        Without ``start_ns`` the metadata's counts; with it the messages are read.
        """
        if start_ns is None:
            return sum(t.count for t in self.topics.values()
                       if topics is None or t.name in topics)
        return sum(1 for _ in self.raw_messages(topics, start_ns))

    def deserialize(self, data: bytes, msgtype: str):
        """CDR bytes → a rosbags message object."""
        try:
            return self._store.deserialize_cdr(data, msgtype)
        except Exception as err:
            raise BagFormatError(f'cannot deserialize a {msgtype} message: {err}') from err

    def messages(self, topics: Sequence[str] | None = None):
        """Deserialized messages: ``(topic, log_time_ns, message)`` in log-time order."""
        for topic, msgtype, timestamp, data in self.raw_messages(topics):
            yield topic, timestamp, self.deserialize(data, msgtype)

    def stereo_pairs(self, topics: StereoTopics = StereoTopics(), tolerance_ns: int = 0,
                     start: int = 0, stop: int | None = None) -> Iterator[StereoPair]:
        """Synchronized stereo pairs from the four topics.

        A left image is paired with the unpaired right image whose header stamp is
        closest to its own, if within ``tolerance_ns`` (greedily, in log-time order), and
        with the latest camera info of each camera received up to then. Images without a
        partner, and pairs before the first camera info of both cameras, are skipped (a
        left image's index is still counted).

        Parameters
        ----------
        topics : StereoTopics
        tolerance_ns : int
            Largest accepted stamp difference between the two images (0 = exact).
        start, stop : int
            Range of left-image indices to yield (``stop`` exclusive, ``None`` = to the
            end).

        Raises
        ------
        BagFormatError
            A topic is missing or has the wrong type, or no pair has camera info.
        ImageError
            An image has an encoding outside :data:`RAW_IMAGE_ENCODINGS` or sizes that
            do not fit its data.
        CalibrationError
            A camera info the conversion layer rejects (binning, region of interest,
            uncalibrated, ...).
        """
        self.require_topics((topics.left_image, topics.right_image), IMAGE)
        self.require_topics((topics.left_info, topics.right_info), CAMERA_INFO)
        info: dict[str, CameraCalibration] = {}
        lefts: list[tuple[int, int, object]] = []  # (index, stamp, msg) without a partner
        rights: list[tuple[int, object]] = []  # (stamp, msg) without a partner
        index = -1
        yielded = skipped = 0
        missing: list[str] = []  # camera infos absent at the first skipped pair
        horizon_ns = 2_000_000_000 + int(tolerance_ns)  # forget unpaired images after 2 s
        for topic, _t, msg in self.messages(topics.as_tuple()):
            if topic in (topics.left_info, topics.right_info):
                info[topic] = camera_info_to_calibration(msg)
                continue
            stamp = stamp_to_ns(msg.header.stamp)
            pair = None
            if topic == topics.left_image:
                index += 1
                if stop is not None and index >= stop:
                    if not lefts:
                        break
                    continue  # only the partners of waiting left images matter now
                if index < start:
                    continue
                match = min(rights, key=lambda r: abs(r[0] - stamp), default=None)
                if match is not None and abs(match[0] - stamp) <= tolerance_ns:
                    rights.remove(match)
                    pair = (index, stamp, msg, match)
                else:
                    lefts.append((index, stamp, msg))
            else:
                match = min(lefts, key=lambda x: abs(x[1] - stamp), default=None)
                if match is not None and abs(match[1] - stamp) <= tolerance_ns:
                    lefts.remove(match)
                    pair = (*match, (stamp, msg))
                else:
                    rights.append((stamp, msg))
            if pair is not None:
                if topics.left_info in info and topics.right_info in info:
                    yielded += 1
                    yield self._pair(*pair, info, topics)
                elif not skipped:
                    skipped = 1  # no calibration yet (recording started mid-stream)
                    missing = [n for n in (topics.left_info, topics.right_info)
                               if n not in info]
                if stop is not None and index >= stop and not lefts:
                    break
            lefts = [x for x in lefts if x[1] > stamp - horizon_ns]
            rights = [x for x in rights if x[0] > stamp - horizon_ns]
        if skipped and not yielded:
            raise BagFormatError(f'no stereo pair of {self.path} has camera info of both '
                                 f'cameras before it (missing {", ".join(missing)})')

    def _pair(self, li, ls, lmsg, right, info, topics):
        rs, rmsg = right
        return StereoPair(index=li, stamp_ns=ls,
                          left=image_to_array(lmsg, RAW_IMAGE_ENCODINGS),
                          right=image_to_array(rmsg, RAW_IMAGE_ENCODINGS),
                          left_info=info[topics.left_info],
                          right_info=info[topics.right_info], right_stamp_ns=rs)


def open_bag(path: str | os.PathLike) -> BagReader:
    """Open a rosbag2 directory or ``.mcap`` file for reading (see :class:`BagReader`)."""
    return BagReader(path)


class BagWriter:
    """Write a rosbag2 bag: metadata version 8, MCAP storage, indexed.

    The bag is built under a temporary name beside ``path`` and moved into place on
    :meth:`close`; an exception inside the ``with`` block leaves nothing at ``path``.

    Parameters
    ----------
    path : path-like
        The bag directory to create (must not exist); the MCAP file inside is
        ``<name>.mcap``.
    compress : bool
        zstd-compress the MCAP chunks (read transparently by rosbag2, rosbags, mcap).
    compression_level : int
        zstd level of the chunks (rosbags' own default is 3; 19 is ~12 % smaller on noisy
        images and deterministic too).
    """

    def __init__(self, path: str | os.PathLike, compress: bool = True,
                 compression_level: int = 3):
        self.path = Path(path)
        if self.path.exists():
            raise BagFormatError(f'output bag exists: {self.path}')
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = Path(tempfile.mkdtemp(prefix=f'.{self.path.name}.', suffix='.partial',
                                          dir=self.path.parent))
        self._store = typestore()
        self._types = message_types()
        self._writer = Writer(self._tmp / self.path.name, version=8,
                              storage_plugin=StoragePlugin.MCAP)
        if compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self._writer.open()
        if compress and compression_level != 3:
            _set_chunk_compression_level(self._writer, compression_level)
        self._chunk_crcs = _record_chunk_crcs(self._writer)
        self._connections: dict[str, object] = {}
        self._msgtypes: dict[str, str] = {}

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def _connection(self, topic: str, msgtype: str):
        conn = self._connections.get(topic)
        if conn is None:
            conn = self._writer.add_connection(topic, msgtype, typestore=self._store)
            self._connections[topic] = conn
            self._msgtypes[topic] = msgtype
        elif self._msgtypes[topic] != msgtype:
            raise BagFormatError(f'topic {topic} already holds {self._msgtypes[topic]}, not '
                                 f'{msgtype}')
        return conn

    def write_raw(self, topic: str, msgtype: str, log_time_ns: int, data: bytes) -> None:
        """Store already serialized CDR bytes."""
        self._writer.write(self._connection(topic, msgtype), int(log_time_ns), data)

    def write_message(self, topic: str, msgtype: str, log_time_ns: int, msg) -> None:
        """Serialize a rosbags message object and store it."""
        self.write_raw(topic, msgtype, log_time_ns, self._store.serialize_cdr(msg, msgtype))

    def write_image(self, topic: str, stamp_ns: int, image: np.ndarray, frame_id: str,
                    encoding: str | None = None) -> None:
        """Write a sensor_msgs/Image (:func:`msgconv.image_msg`).

        Parameters
        ----------
        image : ndarray, shape (H, W, 3) uint8 RGB or (H, W)
            Colour arrays are RGB for every colour encoding (``bgr8`` stores BGR bytes).
        encoding : str, optional
            Default ``rgb8`` for (H, W, 3), ``mono8`` for (H, W).
        """
        img = np.asarray(image)
        enc = encoding or ('rgb8' if img.ndim == 3 else 'mono8')
        msg = msgconv.image_msg(self._types, img, enc, int(stamp_ns), frame_id)
        self.write_message(topic, IMAGE, stamp_ns, msg)

    def write_camera_info(self, topic: str, stamp_ns: int, cal: CameraCalibration) -> None:
        """Write a sensor_msgs/CameraInfo with the full K, D, R, P of ``cal``."""
        msg = msgconv.camera_info_msg(self._types, cal, int(stamp_ns))
        self.write_message(topic, CAMERA_INFO, stamp_ns, msg)

    def write_stereo_pair(self, stamp_ns: int, left: np.ndarray, right: np.ndarray,
                          calibration: tuple[CameraCalibration, CameraCalibration],
                          topics: StereoTopics = StereoTopics()) -> None:
        """Write the four messages of one stereo pair, all with header stamp ``stamp_ns``."""
        left_cal, right_cal = calibration
        self.write_camera_info(topics.left_info, stamp_ns, left_cal)
        self.write_image(topics.left_image, stamp_ns, left, left_cal.frame_id)
        self.write_camera_info(topics.right_info, stamp_ns, right_cal)
        self.write_image(topics.right_image, stamp_ns, right, right_cal.frame_id)

    def write_joint_state(self, topic: str, stamp_ns: int, names: Sequence[str],
                          positions: Sequence[float], velocities: Sequence[float] = (),
                          efforts: Sequence[float] = (), frame_id: str = '') -> None:
        """Write a sensor_msgs/JointState (positions in radians or metres)."""
        try:
            msg = msgconv.joint_state_msg(self._types, int(stamp_ns), names, positions,
                                          velocities, efforts, frame_id)
        except InputError as err:
            raise BagFormatError(str(err)) from err
        self.write_message(topic, JOINT_STATE, stamp_ns, msg)

    def close(self) -> Path:
        """Finish the bag (index, metadata.yaml) and move it into place."""
        if self._writer is None:
            return self.path
        self._writer.close()
        self._writer = None
        _write_chunk_crcs(self._tmp / self.path.name / f'{self.path.name}.mcap',
                          self._chunk_crcs)
        os.replace(self._tmp / self.path.name, self.path)
        shutil.rmtree(self._tmp, ignore_errors=True)
        return self.path

    def abort(self) -> None:
        """Drop the partial bag."""
        if self._writer is not None:
            try:
                self._writer.close()
            except Exception:  # noqa: BLE001 - the bag is discarded anyway
                pass
            self._writer = None
        shutil.rmtree(self._tmp, ignore_errors=True)


def _set_chunk_compression_level(writer, level: int) -> None:
    # rosbags' MCAP storage compresses chunks with zstd.compress at the default level and
    # offers no option for it; its (pinned) McapWriter keeps the function in `compressor`.
    storage = getattr(writer, 'storage', None)
    if storage is None or not hasattr(storage, 'compressor'):
        raise BagFormatError('this rosbags version does not allow a chunk compression level')
    from rosbags.rosbag2.storage_mcap import zstd

    storage.compressor = lambda data: zstd.compress(data, level=int(level))


def _record_chunk_crcs(writer) -> list:
    """CRC-32 of every chunk's uncompressed records, in the order the writer closes them.

    rosbags' MCAP writer leaves each chunk's ``uncompressed_crc`` 0 ("not computed"), so a
    damaged chunk of stored images decodes to other pixels without a word (zstd stores
    noisy images as raw blocks). Its compressor sees each chunk's records: their CRC is
    taken there and written into the file by :func:`_write_chunk_crcs`.
    """
    storage = getattr(writer, 'storage', None)
    if storage is None or not hasattr(storage, 'compressor'):
        raise BagFormatError('this rosbags version does not allow chunk checksums')
    crcs: list[int] = []
    compress = storage.compressor

    def checksummed(data: bytes) -> bytes:
        crcs.append(crc32(data))
        return compress(data)

    storage.compressor = checksummed
    return crcs


#: MCAP: the file's magic, the chunk record's opcode, and where a chunk record's
#: ``uncompressed_crc`` lies after its opcode (1 byte) and length (8): start and end
#: time and uncompressed size (3 × 8 bytes).
_MCAP_MAGIC = b'\x89MCAP0\r\n'
_MCAP_CHUNK = 0x06
_CHUNK_CRC_OFFSET = 9 + 24


def _write_chunk_crcs(path: Path, crcs: Sequence[int]) -> None:
    """Write ``crcs`` into the chunk records of the MCAP file ``path``, in file order."""
    with open(path, 'r+b') as f:
        if f.read(len(_MCAP_MAGIC)) != _MCAP_MAGIC:
            raise BagFormatError(f'{path} is not an MCAP file')
        pos, chunk = len(_MCAP_MAGIC), 0
        while chunk < len(crcs):
            f.seek(pos)
            header = f.read(9)
            if len(header) < 9:
                break
            if header[0] == _MCAP_CHUNK:
                f.seek(pos + _CHUNK_CRC_OFFSET)
                f.write(int(crcs[chunk]).to_bytes(4, 'little'))
                chunk += 1
            pos += 9 + int.from_bytes(header[1:], 'little')
        if chunk != len(crcs):
            raise BagFormatError(f'{path}: {chunk} chunk records for {len(crcs)} chunks')


def write_joint_states(path: str | os.PathLike,
                       states: Iterable[tuple[int, Sequence[str], Sequence[float]]],
                       topic: str = '/joint_states', frame_id: str = '',
                       compress: bool = True) -> Path:
    """Write a bag of ``sensor_msgs/JointState``, one per ``(stamp_ns, names, positions)``.

    Returns
    -------
    pathlib.Path
        The bag directory.
    """
    with BagWriter(path, compress=compress) as bag:
        for stamp_ns, names, positions in states:
            bag.write_joint_state(topic, stamp_ns, names, positions, frame_id=frame_id)
    return Path(path)
