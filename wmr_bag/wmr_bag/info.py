"""``bag.py info``: what ``ros2 bag info`` prints, from a :class:`~.reader.BagReader`."""

from __future__ import annotations

import datetime
from typing import Any

from wmr_bag.reader import BagReader


def _size(num: float) -> str:
    for unit in ('B', 'KiB', 'MiB', 'GiB'):
        if num < 1024.0 or unit == 'GiB':
            return f'{num:.1f} {unit}' if unit != 'B' else f'{int(num)} B'
        num /= 1024.0
    return f'{num:.1f} GiB'  # pragma: no cover


def _stamp(ns: int) -> str:
    sec, nsec = divmod(int(ns), 1_000_000_000)
    when = datetime.datetime.fromtimestamp(sec, tz=datetime.timezone.utc)
    return f'{when:%b %d %Y %H:%M:%S}.{nsec:09d} UTC ({sec}.{nsec:09d})'


def info_dict(reader: BagReader) -> dict[str, Any]:
    """Return the bag's facts as a JSON-friendly mapping."""
    return {
        'path': str(reader.path),
        'files': [p.name for p in reader.files],
        'size_bytes': reader.size_bytes,
        'storage_identifier': 'mcap',
        'ros_distro': reader.ros_distro,
        'finalised': reader.finalised,
        'has_metadata': reader.has_metadata,
        'duration_ns': reader.duration_ns,
        'start_ns': reader.start_ns,
        'end_ns': reader.end_ns,
        'message_count': reader.message_count,
        'topics': [{'name': t.name, 'type': t.type, 'count': t.message_count,
                    'serialization_format': t.serialization_format,
                    'offered_qos_profiles': t.offered_qos_profiles}
                   for t in sorted(reader.topics.values(), key=lambda t: t.name)],
        'problems': list(reader.problems),
    }


def info_text(reader: BagReader, verbose: bool = False) -> str:
    """Return the ``ros2 bag info`` style report of a bag."""
    facts = info_dict(reader)
    lines = [
        f"Files:             {', '.join(facts['files'])}",
        f"Bag size:          {_size(facts['size_bytes'])}",
        'Storage id:        mcap',
        f"ROS Distro:        {facts['ros_distro'] or 'unknown'}",
        f"Duration:          {facts['duration_ns'] / 1e9:.9f}s",
        f"Start:             {_stamp(facts['start_ns'])}",
        f"End:               {_stamp(facts['end_ns'])}",
        f"Messages:          {facts['message_count']}",
    ]
    topics = facts['topics']
    width = max((len(t['name']) for t in topics), default=0)
    twidth = max((len(t['type']) for t in topics), default=0)
    for k, topic in enumerate(topics):
        head = 'Topic information: ' if k == 0 else ' ' * 19
        qos = topic['offered_qos_profiles']
        durability = ','.join(sorted({p['durability'] for p in qos})) or 'unknown'
        lines.append(f"{head}Topic: {topic['name']:<{width}} | Type: {topic['type']:<{twidth}}"
                     f" | Count: {topic['count']} | Serialization Format: "
                     f"{topic['serialization_format']}"
                     + (f' | Durability: {durability}' if verbose else ''))
    if not topics:
        lines.append('Topic information: ')
    if not facts['finalised']:
        lines.append('Status:            not finalised (recording interrupted); '
                     f'run: bag.py recover {reader.directory}')
    return '\n'.join(lines)
