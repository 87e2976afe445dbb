"""Write rosbag2 bags: a directory with MCAP files (``ros2`` profile) and a v9 metadata.yaml.

Each file ``<bag>_<i>.mcap`` has the MCAP ``ros2`` profile: schemas encoded ``ros2msg`` with
every dependency embedded (:mod:`.msgdefs`), channels with message encoding ``cdr`` and the
channel metadata ``offered_qos_profiles`` (YAML) and ``topic_type_hash``, uncompressed chunks
with message indexes, and on finalisation a summary (schemas, channels, statistics, chunk
indexes) plus a ``rosbag2`` metadata record, as rosbag2's MCAP storage plugin writes them.

Durability: the open chunk is written out and the file flushed to the OS at most every
``flush_interval`` seconds (on a write, and by a background thread when no write comes), so
a process killed with SIGKILL loses at most about that much; :func:`.recover.recover` turns
such an unfinished directory into a readable bag. Write errors (disk full, read-only file
system) raise :class:`~.errors.BagWriteError` naming the file; what was flushed before stays.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import threading
import time
from typing import Any, Iterable

from mcap.writer import CompressionType, Writer as McapWriter

from wmr_bag import metadata as meta
from wmr_bag import msgdefs
from wmr_bag import qos as qos_mod
from wmr_bag.cdrlen import CdrLength
from wmr_bag.errors import BagWriteError

#: Library string in the MCAP header.
LIBRARY = 'wmr_bag'
#: Message encoding and schema encoding of the ros2 profile.
MESSAGE_ENCODING = 'cdr'
SCHEMA_ENCODING = 'ros2msg'


@dataclasses.dataclass
class _Topic:
    info: meta.TopicInfo
    definition: str
    schema_encoding: str
    channel_id: int = 0          # in the current file
    exact: bool = False          # trim payloads to their exact CDR length


@dataclasses.dataclass
class _File:
    info: meta.FileInfo
    path: pathlib.Path
    stream: Any = None
    mcap: McapWriter | None = None
    counts: dict[str, int] = dataclasses.field(default_factory=dict)
    bytes_pending: int = 0

    @property
    def writer(self) -> McapWriter:
        """Return the file's open MCAP writer."""
        if self.mcap is None:
            raise ValueError(f'{self.path} is finalised already')
        return self.mcap


def channel_metadata(info: meta.TopicInfo) -> dict[str, str]:
    """Return the MCAP channel metadata of the ros2 profile for a topic."""
    return {'offered_qos_profiles': qos_mod.dump_profiles(info.offered_qos_profiles),
            'topic_type_hash': info.type_description_hash}


class BagWriter:
    """Write serialised (CDR) messages into a new rosbag2 MCAP bag directory.

    Parameters
    ----------
    path : str or path-like
        Bag directory; created (with parents). It must not exist or be empty.
    flush_interval : float
        Longest time [s] between flushes of the open chunk to the file; > 0.
    max_bag_size : int
        Split to a new file once the current one reaches this size [bytes]; 0 = never.
    max_bag_duration : float
        Split to a new file when a message is this much later [s] than the first of the
        current file; 0 = never.
    ros_distro : str
        ``ros_distro`` of metadata.yaml.
    chunk_size : int
        Chunk size [bytes] beyond which a chunk is written regardless of time.
    flush_thread : bool
        Run a background thread that flushes when no write comes for ``flush_interval``.
    exact_cdr : bool
        Trim the trailing padding that ``rclpy.serialization.serialize_message`` can leave
        (see :mod:`.cdrlen`), so that strict readers decode every message. Costs one walk of
        each payload; the recorder, which stores exact payloads from the wire, turns it off.

    Raises
    ------
    ValueError
        For a non-positive ``flush_interval`` or negative split limits.
    BagWriteError
        When the directory exists and is not empty, or cannot be created.

    Examples
    --------
    >>> with BagWriter('/tmp/run1') as w:                                   # doctest: +SKIP
    ...     w.add_topic('/wmr/events', 'wmr_interfaces/msg/TriggerEvent')
    ...     w.write('/wmr/events', rclpy.serialization.serialize_message(ev), t_ns)
    """

    def __init__(self, path: str | os.PathLike, flush_interval: float = 1.0,
                 max_bag_size: int = 0, max_bag_duration: float = 0.0, *,
                 ros_distro: str = meta.ROS_DISTRO, chunk_size: int = 1 << 20,
                 flush_thread: bool = True, exact_cdr: bool = True) -> None:
        if not flush_interval > 0.0:
            raise ValueError(f'flush_interval must be > 0 [s], got {flush_interval!r}')
        if max_bag_size < 0:
            raise ValueError(f'max_bag_size must be >= 0 [bytes], got {max_bag_size!r}')
        if max_bag_duration < 0.0:
            raise ValueError(f'max_bag_duration must be >= 0 [s], got {max_bag_duration!r}')
        self.path = pathlib.Path(path)
        self.flush_interval = float(flush_interval)
        self.max_bag_size = int(max_bag_size)
        self.max_bag_duration_ns = int(round(float(max_bag_duration) * 1e9))
        self.ros_distro = ros_distro
        self.chunk_size = int(chunk_size)
        self._topics: dict[str, _Topic] = {}
        self._files: list[_File] = []
        self._lock = threading.RLock()
        self._error: BagWriteError | None = None
        self._closed = False
        self._last_flush = time.monotonic()
        self._dirty = False
        self._measure = CdrLength() if exact_cdr else None
        self._prepare_directory()
        self._open_file()
        self._stop = threading.Event()
        self._thread = None
        if flush_thread:
            self._thread = threading.Thread(target=self._flush_loop, name='bag-flush',
                                            daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ public API
    @property
    def files(self) -> list[pathlib.Path]:
        """Paths of the storage files written so far."""
        return [f.path for f in self._files]

    @property
    def topics(self) -> dict[str, meta.TopicInfo]:
        """The topics added so far (name -> info with the message count)."""
        return {name: t.info for name, t in self._topics.items()}

    @property
    def message_count(self) -> int:
        """Number of messages written so far."""
        return sum(f.info.message_count for f in self._files)

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has run."""
        return self._closed

    def add_topic(self, name: str, msgtype: str,
                  offered_qos_profiles: None | str | Iterable[dict[str, Any]] = None,
                  serialization_format: str = 'cdr', *, definition: str | None = None,
                  schema_encoding: str = SCHEMA_ENCODING,
                  type_description_hash: str | None = None) -> None:
        """Register a topic before writing to it (idempotent for the same type).

        Parameters
        ----------
        name : str
            Topic name as recorded (e.g. '/robot1/wmr/events').
        msgtype : str
            'pkg/msg/Type'; its complete definition is looked up in the installed ``.msg``
            files unless ``definition`` is given.
        offered_qos_profiles : None, YAML str or list of dict
            QoS of the publishers (rosbag2 v9 dicts, or v8 integer enums).
        serialization_format : str
            'cdr' (the only format of the ros2 profile).
        definition : str, optional
            Complete definition text to store instead of looking one up.
        schema_encoding : str
            'ros2msg' (default) or 'ros2idl' for ``definition``.
        type_description_hash : str, optional
            RIHS01 hash; looked up with the definition when None.

        Raises
        ------
        ValueError
            For an empty name, or a topic added before with another type.
        MessageDefinitionError
            When the type's definition (or a dependency's) is not installed.
        """
        if not name:
            raise ValueError('topic name must not be empty')
        msgtype = msgdefs.canonical_type_name(msgtype)
        with self._lock:
            self._check_open()
            if name in self._topics:
                known = self._topics[name].info.type
                if known != msgtype:
                    raise ValueError(f'topic {name!r} was added with type {known!r}, '
                                     f'not {msgtype!r}')
                return
            if definition is None:
                definition = msgdefs.full_text(msgtype)
                schema_encoding = SCHEMA_ENCODING
            if type_description_hash is None:
                type_description_hash = msgdefs.type_hash(msgtype)
            info = meta.TopicInfo(
                name=name, type=msgtype, serialization_format=serialization_format,
                offered_qos_profiles=qos_mod.normalize_profiles(offered_qos_profiles),
                type_description_hash=type_description_hash)
            topic = _Topic(info=info, definition=definition, schema_encoding=schema_encoding)
            if (self._measure is not None and serialization_format == 'cdr'
                    and schema_encoding == SCHEMA_ENCODING):
                try:
                    self._measure.register(msgtype, definition)
                    topic.exact = True
                except (ValueError, msgdefs.MessageDefinitionError):
                    topic.exact = False       # stored as given
            self._topics[name] = topic
            self._guard(self._register, self._files[-1], topic)

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """Write one serialised message.

        Parameters
        ----------
        topic : str
            A topic added with :meth:`add_topic`.
        data : bytes
            The CDR serialisation (e.g. ``rclpy.serialization.serialize_message`` or a raw
            subscription's payload), stored as is.
        log_time_ns : int
            Receive/log time [ns since the epoch of the clock used]; the bag's time axis.
        publish_time_ns : int, optional
            Publish time [ns]; defaults to ``log_time_ns``.

        Raises
        ------
        ValueError
            For a topic that was not added.
        BagWriteError
            When the file cannot be written (disk full, read-only, ...), and on every call
            after such a failure.
        """
        log_time_ns = int(log_time_ns)
        publish_time_ns = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        with self._lock:
            self._check_open()
            entry = self._topics.get(topic)
            if entry is None:
                raise ValueError(f'topic {topic!r} was not added to the bag {self.path}')
            current = self._files[-1]
            if (self.max_bag_duration_ns and current.info.message_count
                    and log_time_ns - current.info.start_ns >= self.max_bag_duration_ns):
                self._guard(self._split)
                current = self._files[-1]
            data = bytes(data)
            if entry.exact:
                data = self._trim(entry, data)
            self._guard(self._add_message, current, entry, data, log_time_ns,
                        publish_time_ns)
            if self.max_bag_size and self._file_size(current) >= self.max_bag_size:
                self._guard(self._split)
            elif time.monotonic() - self._last_flush >= self.flush_interval:
                self._guard(self._flush)

    def flush(self) -> None:
        """Write the open chunk and flush the file to the operating system now."""
        with self._lock:
            self._check_open()
            self._guard(self._flush)

    def close(self) -> None:
        """Finalise the open file (summary, footer) and write metadata.yaml (idempotent).

        Raises
        ------
        BagWriteError
            When finalising fails or an earlier write failed; what was flushed stays on disk
            and ``bag.py recover`` makes it readable.
        """
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
            self._thread = None
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self._error is not None:
                self._abandon()
                raise BagWriteError(
                    self._error.errno,
                    f'{self._error.strerror}; the bag {self.path} was not finalised, '
                    f'recover what was written with: bag.py recover {self.path}')
            try:
                self._finish(self._files[-1])
                meta.write(self.path, self._metadata())
            except OSError as err:
                self._abandon()
                raise self._wrap(err, self._files[-1].path) from None

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort for forgotten writers
        try:
            if not self._closed and self._thread is not None:
                self._stop.set()
        except AttributeError:
            pass

    # ------------------------------------------------------------------ internals
    def _prepare_directory(self) -> None:
        path = self.path
        if path.exists():
            if not path.is_dir():
                raise BagWriteError(17, f'bag path {path} exists and is not a directory')
            if any(path.iterdir()):
                raise BagWriteError(17, f'bag directory {path} exists and is not empty; '
                                        'choose a new path')
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise self._wrap(err, path) from None

    @staticmethod
    def _wrap(err: OSError, path: pathlib.Path) -> BagWriteError:
        if isinstance(err, BagWriteError):
            return err
        return BagWriteError(err.errno, f'cannot write bag file {path}: '
                                        f'{err.strerror or err}')

    def _guard(self, func, *args) -> Any:
        try:
            return func(*args)
        except OSError as err:
            path = self._files[-1].path if self._files else self.path
            self._error = self._wrap(err, path)
            raise self._error from None

    def _check_open(self) -> None:
        if self._error is not None:
            raise self._error
        if self._closed:
            raise BagWriteError(9, f'bag {self.path} is closed')

    def _open_file(self) -> None:
        index = len(self._files)
        name = f'{self.path.name}_{index}.mcap'
        path = self.path / name
        try:
            stream = self._open_stream(path)
            writer = McapWriter(stream, chunk_size=self.chunk_size,
                                compression=CompressionType.NONE)
            writer.start(profile='ros2', library=LIBRARY)
            stream.flush()
        except OSError as err:
            raise self._wrap(err, path) from None
        current = _File(info=meta.FileInfo(path=name), path=path, stream=stream, mcap=writer)
        self._files.append(current)
        for topic in self._topics.values():
            self._register(current, topic)

    @staticmethod
    def _open_stream(path: pathlib.Path):
        return open(path, 'xb')

    def _register(self, current: _File, topic: _Topic) -> None:
        schema_id = current.writer.register_schema(
            name=topic.info.type, encoding=topic.schema_encoding,
            data=topic.definition.encode('utf-8'))
        topic.channel_id = current.writer.register_channel(
            topic=topic.info.name, message_encoding=MESSAGE_ENCODING, schema_id=schema_id,
            metadata=channel_metadata(topic.info))
        current.counts.setdefault(topic.info.name, 0)
        current.bytes_pending += len(topic.definition) + 200

    def _add_message(self, current: _File, topic: _Topic, data: bytes, log_time: int,
                     publish_time: int) -> None:
        sequence = current.counts.get(topic.info.name, 0)
        current.writer.add_message(channel_id=topic.channel_id, log_time=log_time, data=data,
                                   publish_time=publish_time, sequence=sequence & 0xFFFFFFFF)
        info = current.info
        if info.message_count == 0:
            info.start_ns = info.end_ns = log_time
        else:
            info.start_ns = min(info.start_ns, log_time)
            info.end_ns = max(info.end_ns, log_time)
        info.message_count += 1
        current.counts[topic.info.name] = sequence + 1
        topic.info.message_count += 1
        current.bytes_pending += len(data) + 31 + 16
        self._dirty = True

    def _trim(self, topic: _Topic, data: bytes) -> bytes:
        assert self._measure is not None         # topic.exact needs it
        try:
            length = self._measure.length(data, topic.info.type)
        except ValueError:
            return data
        # CDR pads to 4 bytes at most at the end; keep anything that is not padding.
        return data[:length] if length < len(data) else data

    def _file_size(self, current: _File) -> int:
        # What the file will take once finalised: written + buffered + the summary (schemas
        # and channels again, statistics, indexes) and the rosbag2 metadata record.
        overhead = 2000 + sum(len(t.definition) + 300 for t in self._topics.values())
        return current.stream.tell() + current.bytes_pending + overhead

    def _flush(self) -> None:
        current = self._files[-1]
        current.writer.flush()
        current.bytes_pending = 0
        self._last_flush = time.monotonic()
        self._dirty = False

    def _flush_loop(self) -> None:
        period = min(0.1, self.flush_interval / 4.0)
        while not self._stop.wait(period):
            with self._lock:
                if (self._closed or self._error is not None or not self._dirty
                        or time.monotonic() - self._last_flush < self.flush_interval):
                    continue
                try:
                    self._guard(self._flush)
                except OSError:
                    return

    def _file_metadata(self, current: _File) -> dict[str, Any]:
        topics = [dataclasses.replace(t.info, message_count=current.counts.get(name, 0))
                  for name, t in self._topics.items()]
        return meta.build([current.info], topics, self.ros_distro)

    def _finish(self, current: _File) -> None:
        current.writer.flush()
        current.writer.add_metadata('rosbag2', {
            'serialized_metadata': meta.dumps(
                self._file_metadata(current)['rosbag2_bagfile_information']),
            'ROS_DISTRO': self.ros_distro})
        current.writer.finish()
        current.stream.flush()
        os.fsync(current.stream.fileno())
        current.stream.close()
        current.mcap = None
        self._dirty = False

    def _split(self) -> None:
        self._finish(self._files[-1])
        self._open_file()
        self._last_flush = time.monotonic()

    def _abandon(self) -> None:
        for current in self._files:
            if current.stream is not None and not current.stream.closed:
                try:
                    current.stream.close()
                except OSError:
                    pass

    def _metadata(self) -> dict[str, Any]:
        return meta.build([f.info for f in self._files],
                          [t.info for t in self._topics.values()], self.ros_distro)
