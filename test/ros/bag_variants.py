"""Copies of one bag in the storage layouts and compressions other tools write.

``rosbags`` writes rosbag2 directories with sqlite3 or MCAP storage, uncompressed or
zstd-compressed per file or per message (and MCAP chunk compression, ``storage``); the
``mcap`` library's writer (Foxglove's, what ``mcap convert`` and most non-ROS recorders
use) writes a single ``.mcap`` file without metadata.yaml, chunks compressed with zstd,
lz4 or not at all. The messages are copied byte for byte, log times kept.
"""

from __future__ import annotations

from pathlib import Path

from rosbags.rosbag2 import Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode, StoragePlugin

from bodyfit_ros.tools.bagio import open_bag, typestore

#: Every layout :func:`write_variant` makes: rosbags directories, then bare mcap files.
VARIANTS = ('sqlite3-none', 'sqlite3-file', 'sqlite3-message', 'mcap-none', 'mcap-file',
            'mcap-message', 'mcap-storage', 'mcap_writer-none', 'mcap_writer-lz4',
            'mcap_writer-zstd')


def write_variant(source: Path, variant: str, out_dir: Path) -> Path:
    """Copy the bag at ``source`` as ``variant`` into ``out_dir``; returns the new bag."""
    with open_bag(source) as bag:
        topics = bag.topics
        messages = list(bag.raw_messages())
    writer_name, _, compression = variant.partition('-')
    if writer_name == 'mcap_writer':
        return _write_mcap_file(out_dir / f'{variant}.mcap', topics, messages, compression)
    path = out_dir / variant
    writer = Writer(path, version=8, storage_plugin=StoragePlugin[writer_name.upper()])
    if compression != 'none':
        writer.set_compression(CompressionMode[compression.upper()], CompressionFormat.ZSTD)
    writer.open()
    connections = {name: writer.add_connection(name, info.msgtype, typestore=typestore())
                   for name, info in topics.items()}
    for topic, _, log_time, data in messages:
        writer.write(connections[topic], log_time, data)
    writer.close()
    return path


def _write_mcap_file(path: Path, topics, messages, compression: str) -> Path:
    from mcap.writer import CompressionType
    from mcap.writer import Writer as McapWriter

    with path.open('wb') as stream:
        # small chunks, so a bag of a few messages still has several compressed chunks
        writer = McapWriter(stream, chunk_size=4096,
                            compression=CompressionType[compression.upper()])
        writer.start(profile='ros2', library='bodyfit_ros test')
        channels = {}
        for name, info in topics.items():
            definition, _ = typestore().generate_msgdef(info.msgtype, ros_version=2)
            schema = writer.register_schema(info.msgtype, 'ros2msg', definition.encode())
            channels[name] = writer.register_channel(name, 'cdr', schema)
        for sequence, (topic, _, log_time, data) in enumerate(messages):
            writer.add_message(channels[topic], log_time, data, log_time, sequence)
        writer.finish()
    return path
