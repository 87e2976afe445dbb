"""rosbag2 ``metadata.yaml`` (version 9) of a bag directory: build, write and read.

Layout (rosbag2 ``rosbag2_storage/yaml.hpp``, Jazzy)::

    rosbag2_bagfile_information:
      version: 9
      storage_identifier: mcap
      duration: {nanoseconds: N}
      starting_time: {nanoseconds_since_epoch: N}
      message_count: N
      topics_with_message_count:
        - topic_metadata: {name, type, serialization_format,
                           offered_qos_profiles: [ {history, depth, ...} ],
                           type_description_hash}
          message_count: N
      compression_format: ''
      compression_mode: ''
      relative_file_paths: [bag_0.mcap, ...]
      files: [{path, starting_time, duration, message_count}, ...]
      custom_data: ~
      ros_distro: jazzy
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
from typing import Any, Iterable

import yaml

from wmr_bag import qos as qos_mod
from wmr_bag.errors import BagReadError, BagWriteError

METADATA_FILE = 'metadata.yaml'
VERSION = 9
ROS_DISTRO = 'jazzy'


@dataclasses.dataclass
class TopicInfo:
    """One topic of a bag: name, type, format, QoS offered by its publishers and count."""

    name: str
    type: str
    serialization_format: str = 'cdr'
    offered_qos_profiles: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    type_description_hash: str = ''
    message_count: int = 0

    def as_metadata(self) -> dict[str, Any]:
        """Return the ``topics_with_message_count`` entry of metadata.yaml."""
        return {
            'topic_metadata': {
                'name': self.name,
                'type': self.type,
                'serialization_format': self.serialization_format,
                'offered_qos_profiles': [dict(p) for p in self.offered_qos_profiles],
                'type_description_hash': self.type_description_hash,
            },
            'message_count': int(self.message_count),
        }


@dataclasses.dataclass
class FileInfo:
    """One storage file of a bag: relative path, first and last log time [ns], count."""

    path: str
    start_ns: int = 0
    end_ns: int = 0
    message_count: int = 0

    @property
    def duration_ns(self) -> int:
        """Last minus first log time [ns] (0 for an empty file)."""
        return max(0, self.end_ns - self.start_ns) if self.message_count else 0

    def as_metadata(self) -> dict[str, Any]:
        """Return the ``files`` entry of metadata.yaml."""
        return {
            'path': self.path,
            'starting_time': {'nanoseconds_since_epoch': int(self.start_ns)},
            'duration': {'nanoseconds': int(self.duration_ns)},
            'message_count': int(self.message_count),
        }


def build(files: Iterable[FileInfo], topics: Iterable[TopicInfo],
          ros_distro: str = ROS_DISTRO,
          custom_data: dict[str, str] | None = None) -> dict[str, Any]:
    """Return the metadata mapping (with its ``rosbag2_bagfile_information`` root)."""
    files = list(files)
    topics = list(topics)
    counted = [f for f in files if f.message_count]
    start = min((f.start_ns for f in counted), default=0)
    end = max((f.end_ns for f in counted), default=0)
    info = {
        'version': VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': int(max(0, end - start))},
        'starting_time': {'nanoseconds_since_epoch': int(start)},
        'message_count': int(sum(f.message_count for f in files)),
        'topics_with_message_count': [t.as_metadata() for t in topics],
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [f.path for f in files],
        'files': [f.as_metadata() for f in files],
        'custom_data': dict(custom_data) if custom_data else None,
        'ros_distro': ros_distro,
    }
    return {'rosbag2_bagfile_information': info}


def dumps(metadata: dict[str, Any]) -> str:
    """Serialise metadata as YAML in rosbag2's key order."""
    return yaml.safe_dump(metadata, sort_keys=False, default_flow_style=False)


def write(directory: pathlib.Path | str, metadata: dict[str, Any]) -> pathlib.Path:
    """Write ``metadata.yaml`` atomically (temporary file, then rename).

    Raises
    ------
    BagWriteError
        When the file cannot be written (the message names it and the cause).
    """
    path = pathlib.Path(directory) / METADATA_FILE
    tmp = path.with_name(METADATA_FILE + '.tmp')
    try:
        with open(tmp, 'w', encoding='utf-8') as stream:
            stream.write(dumps(metadata))
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp, path)
    except OSError as err:
        raise BagWriteError(err.errno, f'cannot write {path}: {err.strerror}') from None
    return path


def read(directory: pathlib.Path | str) -> tuple[list[FileInfo], list[TopicInfo], dict]:
    """Read ``metadata.yaml`` of a bag directory (versions 4 to 9).

    Returns
    -------
    files, topics, info
        The files and topics it lists, and the raw ``rosbag2_bagfile_information`` mapping.

    Raises
    ------
    BagReadError
        When the file is missing, is not YAML, or lacks a required key.
    """
    path = pathlib.Path(directory) / METADATA_FILE
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except OSError as err:
        raise BagReadError(f'cannot read {path}: {err.strerror}') from None
    except yaml.YAMLError as err:
        raise BagReadError(f'{path} is not valid YAML: {err}') from None
    try:
        info = data['rosbag2_bagfile_information']
        version = int(info['version'])
        if version > VERSION:
            raise BagReadError(f'{path}: metadata version {version} is newer than {VERSION}')
        topics = []
        for entry in info.get('topics_with_message_count') or []:
            meta = entry['topic_metadata']
            topics.append(TopicInfo(
                name=meta['name'], type=meta['type'],
                serialization_format=meta.get('serialization_format', 'cdr'),
                offered_qos_profiles=qos_mod.normalize_profiles(
                    meta.get('offered_qos_profiles')),
                type_description_hash=meta.get('type_description_hash', '') or '',
                message_count=int(entry.get('message_count', 0))))
        files = []
        for entry in info.get('files') or []:
            start = int(entry['starting_time']['nanoseconds_since_epoch'])
            files.append(FileInfo(path=str(entry['path']), start_ns=start,
                                  end_ns=start + int(entry['duration']['nanoseconds']),
                                  message_count=int(entry['message_count'])))
        if not files:
            files = [FileInfo(path=str(p)) for p in info.get('relative_file_paths') or []]
    except (KeyError, TypeError, ValueError) as err:
        if isinstance(err, BagReadError):
            raise
        raise BagReadError(f'{path}: malformed metadata ({type(err).__name__}: {err})') from None
    return files, topics, info
