"""Read rosbag2 MCAP bags (directories with metadata.yaml, unfinished ones, or one file).

:class:`BagReader` gives what ``ros2 bag info`` shows (topics, types, counts, QoS, start,
end, duration) and iterates the messages, raw or decoded from the bag's own schemas (no
rclpy, no installed types needed). Damage never crashes it: a truncated or corrupted file
yields its intact part, and each defect is reported once through ``on_problem`` (default:
:func:`warnings.warn` with :class:`BagWarning`) and kept in :attr:`BagReader.problems`. A
message whose type cannot be decoded is skipped with one warning per type.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
from typing import Any, Callable, Iterable, Iterator
import warnings

from wmr_bag import metadata as meta
from wmr_bag import qos as qos_mod
from wmr_bag.cdr import CdrDecoder
from wmr_bag.errors import BagReadError
from wmr_bag.recover import storage_files
from wmr_bag.scan import McapScan, read_summary


class BagWarning(UserWarning):
    """A defect in a bag that was worked around (the readable part is still returned)."""


@dataclasses.dataclass(frozen=True)
class BagMessage:
    """One message of a bag: topic, type, log and publish time [ns], CDR payload."""

    topic: str
    msgtype: str
    log_time: int
    publish_time: int
    data: bytes


def _warn(text: str) -> None:
    warnings.warn(text, BagWarning, stacklevel=3)


class BagReader:
    """Open a bag for reading.

    Parameters
    ----------
    path : str or path-like
        Bag directory (with or without metadata.yaml) or a single ``.mcap`` file.
    on_problem : callable, optional
        Called with a text for each defect found (default: ``warnings.warn``).

    Raises
    ------
    BagReadError
        When the path does not exist or holds no MCAP file.
    """

    def __init__(self, path: str | os.PathLike,
                 on_problem: Callable[[str], None] | None = None) -> None:
        self.path = pathlib.Path(path)
        self._on_problem = on_problem or _warn
        self.problems: list[str] = []
        self._reported: set[str] = set()
        self.topics: dict[str, meta.TopicInfo] = {}
        self.definitions: dict[str, tuple[str, str]] = {}   # type -> (encoding, text)
        self.finalised = True
        self.has_metadata = False
        self.files: list[pathlib.Path] = []
        self.file_infos: list[meta.FileInfo] = []
        self.ros_distro = ''
        if not self.path.exists():
            raise BagReadError(f'bag {self.path} does not exist')
        if self.path.is_file():
            self.directory = self.path.parent
            self.files = [self.path]
        else:
            self.directory = self.path
            if (self.path / meta.METADATA_FILE).exists():
                self._load_metadata()
            else:
                self.files = storage_files(self.path)
        if not self.files:
            raise BagReadError(f'{self.path} holds no .mcap file (and no metadata.yaml)')
        self._load_files()
        self._decoder = CdrDecoder()
        self._undecodable: set[str] = set()

    # ------------------------------------------------------------------ info
    @property
    def message_count(self) -> int:
        """Number of messages (from metadata, summaries or a scan)."""
        return sum(f.message_count for f in self.file_infos)

    @property
    def start_ns(self) -> int:
        """Log time of the first message [ns] (0 for an empty bag)."""
        return min((f.start_ns for f in self.file_infos if f.message_count), default=0)

    @property
    def end_ns(self) -> int:
        """Log time of the last message [ns] (0 for an empty bag)."""
        return max((f.end_ns for f in self.file_infos if f.message_count), default=0)

    @property
    def duration_ns(self) -> int:
        """End minus start [ns]."""
        return max(0, self.end_ns - self.start_ns)

    @property
    def size_bytes(self) -> int:
        """Total size of the storage files [bytes]."""
        return sum(p.stat().st_size for p in self.files if p.exists())

    def problem(self, text: str) -> None:
        """Report a defect once (through ``on_problem``) and remember it."""
        if text in self._reported:
            return
        self._reported.add(text)
        self.problems.append(text)
        self._on_problem(text)

    def _load_metadata(self) -> None:
        files, topics, info = meta.read(self.path)
        self.has_metadata = True
        self.ros_distro = str(info.get('ros_distro') or '')
        for topic in topics:
            self.topics[topic.name] = topic
        for entry in files:
            candidate = self.path / pathlib.PurePath(entry.path).name
            if not candidate.exists():
                self.problem(f'{candidate} listed in metadata.yaml is missing')
                continue
            self.files.append(candidate)

    def _load_files(self) -> None:
        infos = []
        topics_seen: dict[str, meta.TopicInfo] = {}
        for file in self.files:
            summary = read_summary(file)
            info = meta.FileInfo(path=file.name)
            per_channel: dict[int, int]
            stats = summary.statistics if summary is not None else None
            if summary is not None and stats is not None:
                info.message_count = stats.message_count
                info.start_ns = stats.message_start_time
                info.end_ns = stats.message_end_time
                schemas, channels = summary.schemas, summary.channels
                per_channel = stats.channel_message_counts
            else:               # unfinished, or finished without a statistics record: scan it
                self.finalised = False
                scan = McapScan(file)
                per_channel = {}
                for message in scan.messages():
                    per_channel[message.channel_id] = per_channel.get(message.channel_id, 0) + 1
                    if info.message_count == 0:
                        info.start_ns = info.end_ns = message.log_time
                    info.start_ns = min(info.start_ns, message.log_time)
                    info.end_ns = max(info.end_ns, message.log_time)
                    info.message_count += 1
                schemas, channels = scan.schemas, scan.channels
                for text in scan.problems:
                    self.problem(text)
                self.problem(f'{file.name} was not finalised (no summary): read by a scan; '
                             f'make it a complete bag with: bag.py recover {self.directory}')
            for cid, channel in channels.items():
                schema = schemas.get(channel.schema_id)
                msgtype = schema.name if schema is not None else ''
                if schema is not None and schema.name not in self.definitions:
                    self.definitions[schema.name] = (schema.encoding,
                                                     schema.data.decode('utf-8', 'replace'))
                topic = topics_seen.get(channel.topic)
                if topic is None:
                    try:
                        profiles = qos_mod.normalize_profiles(
                            channel.metadata.get('offered_qos_profiles'))
                    except BagReadError as err:
                        self.problem(f'{file.name}: topic {channel.topic}: {err}')
                        profiles = []
                    topic = meta.TopicInfo(
                        name=channel.topic, type=msgtype,
                        serialization_format=channel.message_encoding,
                        offered_qos_profiles=profiles,
                        type_description_hash=channel.metadata.get('topic_type_hash', ''))
                    topics_seen[channel.topic] = topic
                topic.message_count += per_channel.get(cid, 0)
            infos.append(info)
        self.file_infos = infos
        if not self.has_metadata or not self.finalised:
            # The files are the truth; metadata.yaml, if any, only adds QoS it may know better.
            for name, topic in topics_seen.items():
                old = self.topics.get(name)
                if old is not None and not topic.offered_qos_profiles:
                    topic.offered_qos_profiles = old.offered_qos_profiles
                self.topics[name] = topic
        else:
            for name, topic in topics_seen.items():
                self.topics.setdefault(name, topic)

    # ------------------------------------------------------------------ messages
    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[BagMessage]:
        """Yield messages in log-time order (per file; files in split order).

        Parameters
        ----------
        topics : iterable of str, optional
            Only these topics (all when None).
        start_ns, end_ns : int, optional
            Only messages with ``start_ns <= log_time <= end_ns``.
        """
        wanted = None if topics is None else set(topics)
        for file in self.files:
            scan = McapScan(file)
            batch = []
            for message in scan.messages():
                channel = scan.channels[message.channel_id]
                if wanted is not None and channel.topic not in wanted:
                    continue
                if start_ns is not None and message.log_time < start_ns:
                    continue
                if end_ns is not None and message.log_time > end_ns:
                    continue
                schema = scan.schemas.get(channel.schema_id)
                batch.append(BagMessage(channel.topic, schema.name if schema else '',
                                        message.log_time, message.publish_time,
                                        message.data))
            for text in scan.problems:
                if 'not finalised' not in text:
                    self.problem(text)
            batch.sort(key=lambda m: m.log_time)
            yield from batch

    def decode(self, message: BagMessage) -> Any:
        """Decode a message with the bag's schema for its type (rosbags message object).

        Returns None (after one warning per type) when the type cannot be decoded.
        """
        msgtype = message.msgtype
        if msgtype in self._undecodable:
            return None
        encoding, text = self.definitions.get(msgtype, ('ros2msg', ''))
        if not self._decoder.register(msgtype, text or None, encoding):
            self._undecodable.add(msgtype)
            self.problem(f'messages of type {msgtype!r} (topic {message.topic}) skipped: '
                         f'{self._decoder.why(msgtype)}')
            return None
        try:
            return self._decoder.decode(message.data, msgtype)
        except BagReadError as err:
            self.problem(f'a message on {message.topic} at {message.log_time} ns skipped: {err}')
            return None

    def decoded(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                end_ns: int | None = None) -> Iterator[tuple[BagMessage, Any]]:
        """Yield (message, decoded object) pairs, skipping what cannot be decoded."""
        for message in self.messages(topics, start_ns, end_ns):
            obj = self.decode(message)
            if obj is not None:
                yield message, obj
