"""Complete ``ros2msg`` message definitions from the installed ``.msg`` files (no rclpy).

A bag's schema must describe a type fully, so that tools which do not have the type installed
(rosbags, Foxglove) can decode it: the top-level ``.msg`` text comes first, then each
dependency once, depth first, each preceded by a line of 80 ``=`` and a ``MSG: pkg/Type``
line (rosbag2's ``LocalMessageDefinitionSource`` and its ``message_definition_encoding.md``).

Share directories are found through the ament index: every prefix in ``AMENT_PREFIX_PATH``
(via ``ament_index_python``), then the running interpreter's prefix (a virtual environment
with the ROS 2 wheels installs ``share/ament_index`` there but sets no ``AMENT_PREFIX_PATH``).
"""

from __future__ import annotations

import functools
import json
import os
import pathlib
import re
import sys

from wmr_bag.errors import MessageDefinitionError

#: Line that separates the definitions of a complete ``ros2msg`` text.
SEPARATOR = '=' * 80

#: Built-in field types of the ``.msg`` language (no definition file).
PRIMITIVE_TYPES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring',
})

_NAME = r'[A-Za-z][A-Za-z0-9_]*'
_TYPE_NAME = re.compile(rf'^({_NAME})/(?:({_NAME})/)?({_NAME})$')
# A field line: optional indentation, a type (pkg/Type, Type or a primitive, possibly bounded
# as in string<=10), optional array suffix, then white space and the field name.
_FIELD_TYPE = re.compile(r'^\s*([A-Za-z0-9_/]+)(?:<=\d+)?(?:\[[^\]]*\])?\s+\S', re.MULTILINE)


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """Split ``pkg/msg/Type`` or ``pkg/Type`` into (package, interface kind, type).

    Raises
    ------
    MessageDefinitionError
        When ``type_name`` is not of either form.
    """
    match = _TYPE_NAME.match(type_name.strip())
    if not match:
        raise MessageDefinitionError(
            f"type name {type_name!r} is not of the form 'pkg/msg/Type' or 'pkg/Type'")
    package, kind, name = match.groups()
    return package, kind or 'msg', name


def _prefixes() -> list[pathlib.Path]:
    prefixes = [pathlib.Path(p) for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
                if p]
    prefixes.append(pathlib.Path(sys.prefix))
    return prefixes


@functools.lru_cache(maxsize=None)
def share_directory(package: str) -> pathlib.Path:
    """Return the ``share/<package>`` directory of an installed ROS package.

    Raises
    ------
    MessageDefinitionError
        When no prefix of the ament index has the package.
    """
    if os.environ.get('AMENT_PREFIX_PATH'):
        try:
            from ament_index_python.packages import (PackageNotFoundError,
                                                     get_package_share_directory)
            try:
                return pathlib.Path(get_package_share_directory(package))
            except PackageNotFoundError:
                pass
        except ImportError:  # pragma: no cover - ament_index_python is part of every install
            pass
    for prefix in _prefixes():
        marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / package
        if marker.exists():
            return prefix / 'share' / package
    searched = ', '.join(str(p) for p in _prefixes())
    raise MessageDefinitionError(f'package {package!r} is not in the ament index '
                                 f'(searched the prefixes {searched})')


def _definition_file(package: str, kind: str, name: str, suffix: str) -> pathlib.Path:
    return share_directory(package) / kind / f'{name}{suffix}'


@functools.lru_cache(maxsize=None)
def message_text(type_name: str) -> str:
    """Return the text of the ``.msg`` file of one type (no dependencies).

    Raises
    ------
    MessageDefinitionError
        When the package or its ``.msg`` file is not installed.
    """
    package, kind, name = split_type_name(type_name)
    path = _definition_file(package, kind, name, '.msg')
    try:
        return path.read_text(encoding='utf-8')
    except OSError as err:
        raise MessageDefinitionError(
            f'no definition of {type_name!r}: cannot read {path} ({err.strerror})') from None


def dependencies(text: str, package: str) -> list[str]:
    """Return the non-primitive field types of a ``.msg`` text as ``pkg/Type``, sorted.

    A type without a package (``CircleObstacle[] obstacles`` inside ``wmr_interfaces``) is
    taken from ``package``, as ``rosidl`` does.
    """
    found = set()
    for line in text.splitlines():
        line = line.split('#', 1)[0]
        match = _FIELD_TYPE.match(line)
        if not match:
            continue
        field_type = match.group(1)
        if field_type in PRIMITIVE_TYPES:
            continue
        found.add(field_type if '/' in field_type else f'{package}/{field_type}')
    return sorted(found)


@functools.lru_cache(maxsize=None)
def full_text(type_name: str) -> str:
    """Return the complete ``ros2msg`` definition of a type, every dependency embedded.

    Parameters
    ----------
    type_name : str
        ``'pkg/msg/Type'`` (or ``'pkg/Type'``), e.g. ``'wmr_interfaces/msg/TriggerEvent'``.

    Returns
    -------
    str
        The type's ``.msg`` text, then, for each dependency (recursively, each once, depth
        first in sorted order), a line of 80 ``=``, a line ``MSG: pkg/Type`` and its text.

    Raises
    ------
    MessageDefinitionError
        When the type or one of its dependencies has no installed ``.msg`` file.
    """
    seen: set[str] = set()

    def expand(name: str, depth: int) -> str:
        if depth > 32:
            raise MessageDefinitionError(f'definition of {type_name!r} nests deeper than 32')
        package, kind, short = split_type_name(name)
        text = message_text(f'{package}/{kind}/{short}')
        for dep in dependencies(text, package):
            dep_package, _, dep_short = split_type_name(dep)
            key = f'{dep_package}/{dep_short}'
            if key in seen:
                continue
            seen.add(key)
            text += f'\n{SEPARATOR}\nMSG: {key}\n' + expand(key, depth + 1)
        return text

    try:
        return expand(type_name, 0)
    except MessageDefinitionError as err:
        if str(err).startswith('no definition') and type_name not in str(err):
            raise MessageDefinitionError(f'{err} (needed by {type_name!r})') from None
        raise


@functools.lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """Return the ``RIHS01_...`` type description hash of an installed type, or ''.

    Read from the ``.json`` type description that rosidl installs next to the ``.msg``
    (what rosbag2 stores as ``type_description_hash``). '' when it is not available.
    """
    try:
        package, kind, name = split_type_name(type_name)
        path = _definition_file(package, kind, name, '.json')
        data = json.loads(path.read_text(encoding='utf-8'))
        canonical = f'{package}/{kind}/{name}'
        for entry in data.get('type_hashes', []):
            if entry.get('type_name') == canonical:
                return str(entry.get('hash_string', ''))
    except (MessageDefinitionError, OSError, ValueError, AttributeError):
        pass
    return ''


def canonical_type_name(type_name: str) -> str:
    """Return ``pkg/msg/Type`` for ``pkg/Type`` or ``pkg/msg/Type``."""
    package, kind, name = split_type_name(type_name)
    return f'{package}/{kind}/{name}'
