"""Recover a bag whose recording was cut short (kill -9, power loss, full disk).

Such a directory has ``.mcap`` files without summary and footer, and no metadata.yaml. For
each unfinished file, :func:`recover` salvages every intact record (schemas, channels, chunks
whose CRC checks, messages) with :class:`~.scan.McapScan`, writes them into a new, finalised
file of the same name, and keeps the original as ``<name>.mcap.unfinished`` (unless
``keep_original`` is False). Finished files are left as they are. It then writes a v9
metadata.yaml describing all files, taking types, QoS and type hashes from the channels.

Everything the writer had flushed is recovered, i.e. all but at most the last
``flush_interval`` of a recording killed with SIGKILL.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import re

from mcap.writer import CompressionType, Writer as McapWriter

from wmr_bag import metadata as meta
from wmr_bag import qos as qos_mod
from wmr_bag.errors import BagReadError, BagWriteError
from wmr_bag.scan import McapScan, read_summary
from wmr_bag.writer import LIBRARY

UNFINISHED_SUFFIX = '.unfinished'


@dataclasses.dataclass
class RecoveryReport:
    """What :func:`recover` did."""

    path: pathlib.Path
    recovered_files: list[str] = dataclasses.field(default_factory=list)
    finished_files: list[str] = dataclasses.field(default_factory=list)
    messages: int = 0
    problems: list[str] = dataclasses.field(default_factory=list)
    metadata_written: bool = False

    def __str__(self) -> str:
        lines = [f'bag {self.path}: {self.messages} messages in '
                 f'{len(self.recovered_files) + len(self.finished_files)} file(s)']
        if self.recovered_files:
            lines.append('recovered: ' + ', '.join(self.recovered_files))
        if self.finished_files:
            lines.append('already finalised: ' + ', '.join(self.finished_files))
        lines += [f'note: {p}' for p in self.problems]
        if self.metadata_written:
            lines.append(f'wrote {self.path / meta.METADATA_FILE}')
        return '\n'.join(lines)


def _natural_key(path: pathlib.Path) -> tuple:
    return tuple(int(part) if part.isdigit() else part
                 for part in re.split(r'(\d+)', path.name))


def storage_files(directory: pathlib.Path) -> list[pathlib.Path]:
    """Return the ``.mcap`` files of a bag directory in split order (x_0, x_1, ... x_10)."""
    return sorted((p for p in directory.iterdir() if p.suffix == '.mcap' and p.is_file()),
                  key=_natural_key)


def _topic_from_channel(channel, schemas) -> meta.TopicInfo | None:
    schema = schemas.get(channel.schema_id)
    if schema is None:
        return None
    try:
        profiles = qos_mod.normalize_profiles(channel.metadata.get('offered_qos_profiles'))
    except BagReadError:
        profiles = []
    return meta.TopicInfo(name=channel.topic, type=schema.name,
                          serialization_format=channel.message_encoding,
                          offered_qos_profiles=profiles,
                          type_description_hash=channel.metadata.get('topic_type_hash', ''))


def _salvage(source: pathlib.Path, target: pathlib.Path, report: RecoveryReport):
    """Copy the intact records of ``source`` into a finalised ``target``; return stats."""
    scan = McapScan(source)
    info = meta.FileInfo(path=source.name)
    counts: dict[str, int] = {}
    topics: dict[str, meta.TopicInfo] = {}
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    with open(target, 'xb') as stream:
        writer = McapWriter(stream, compression=CompressionType.NONE)
        writer.start(profile='ros2', library=LIBRARY + ' (recovered)')
        for message in scan.messages():
            cid = message.channel_id
            if cid not in channel_map:
                channel = scan.channels[cid]
                schema = scan.schemas.get(channel.schema_id)
                if schema is None:
                    continue
                if schema.id not in schema_map:
                    schema_map[schema.id] = writer.register_schema(
                        schema.name, schema.encoding, schema.data)
                channel_map[cid] = writer.register_channel(
                    channel.topic, channel.message_encoding, schema_map[schema.id],
                    dict(channel.metadata))
                topic = _topic_from_channel(channel, scan.schemas)
                if topic is not None:
                    topics.setdefault(channel.topic, topic)
            writer.add_message(channel_map[cid], message.log_time, message.data,
                               message.publish_time, message.sequence)
            if info.message_count == 0:
                info.start_ns = info.end_ns = message.log_time
            info.start_ns = min(info.start_ns, message.log_time)
            info.end_ns = max(info.end_ns, message.log_time)
            info.message_count += 1
            name = scan.channels[cid].topic
            counts[name] = counts.get(name, 0) + 1
        # Channels that never got a message still describe a topic of the bag.
        for channel in scan.channels.values():
            if channel.topic not in topics:
                topic = _topic_from_channel(channel, scan.schemas)
                if topic is not None:
                    topics[channel.topic] = topic
        writer.add_metadata('rosbag2', {'ROS_DISTRO': meta.ROS_DISTRO})
        writer.finish()
        stream.flush()
        os.fsync(stream.fileno())
    report.problems += [p for p in scan.problems if 'not finalised' not in p]
    return info, topics, counts


def _finished_stats(path: pathlib.Path, summary):
    info = meta.FileInfo(path=path.name)
    stats = summary.statistics
    info.message_count = stats.message_count
    info.start_ns, info.end_ns = stats.message_start_time, stats.message_end_time
    topics: dict[str, meta.TopicInfo] = {}
    counts: dict[str, int] = {}
    for cid, channel in summary.channels.items():
        topic = _topic_from_channel(channel, summary.schemas)
        if topic is None:
            continue
        topics.setdefault(channel.topic, topic)
        counts[channel.topic] = (counts.get(channel.topic, 0)
                                 + stats.channel_message_counts.get(cid, 0))
    return info, topics, counts


def recover(path: str | os.PathLike, *, keep_original: bool = True,
            ros_distro: str = meta.ROS_DISTRO) -> RecoveryReport:
    """Make an interrupted bag directory readable; return what was done.

    Parameters
    ----------
    path : str or path-like
        Bag directory (or one ``.mcap`` file in it).
    keep_original : bool
        Keep each unfinished file as ``<name>.mcap.unfinished`` next to the recovered one.
    ros_distro : str
        ``ros_distro`` written to metadata.yaml.

    Raises
    ------
    BagReadError
        When ``path`` is not a directory holding ``.mcap`` files.
    BagWriteError
        When the recovered files or metadata.yaml cannot be written.
    """
    path = pathlib.Path(path)
    directory = path.parent if path.suffix == '.mcap' and path.is_file() else path
    if not directory.is_dir():
        raise BagReadError(f'bag directory {directory} does not exist')
    files = storage_files(directory)
    if not files:
        raise BagReadError(f'{directory} holds no .mcap file to recover')
    report = RecoveryReport(path=directory)
    all_infos: list[meta.FileInfo] = []
    all_topics: dict[str, meta.TopicInfo] = {}
    all_counts: dict[str, int] = {}
    for file in files:
        summary = read_summary(file)
        if summary is not None:
            info, topics, counts = _finished_stats(file, summary)
            report.finished_files.append(file.name)
        else:
            tmp = file.with_name(file.name + '.recovering')
            try:
                if tmp.exists():
                    tmp.unlink()
                info, topics, counts = _salvage(file, tmp, report)
                if keep_original:
                    os.replace(file, file.with_name(file.name + UNFINISHED_SUFFIX))
                os.replace(tmp, file)
            except OSError as err:
                raise BagWriteError(err.errno, f'cannot write the recovered {file}: '
                                               f'{err.strerror}') from None
            report.recovered_files.append(file.name)
        all_infos.append(info)
        for name, topic in topics.items():
            all_topics.setdefault(name, topic)
        for name, count in counts.items():
            all_counts[name] = all_counts.get(name, 0) + count
    for name, topic in all_topics.items():
        topic.message_count = all_counts.get(name, 0)
    report.messages = sum(i.message_count for i in all_infos)
    has_metadata = (directory / meta.METADATA_FILE).exists()
    if report.recovered_files or not has_metadata:
        meta.write(directory, meta.build(all_infos, all_topics.values(), ros_distro))
        report.metadata_written = True
    return report
