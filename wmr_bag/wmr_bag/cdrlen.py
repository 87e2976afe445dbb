"""Exact length of a CDR payload from its ``ros2msg`` definition (standard library only).

``rclpy.serialization.serialize_message`` (rmw_fastrtps' ``rmw_serialize``) returns its
*estimated* size, which for each empty sequence of 8-byte elements is 4 bytes too long, so
its output can carry trailing padding that strict readers (rosbags: "CDR message size
mismatch") reject; what arrives over DDS is exact. The writer trims such payloads to the
length this module measures. It walks the payload with the layout of the definition, without
decoding values, so the writer needs neither rosbags nor numpy (the full decoder, for reading,
is :mod:`.cdr`).

Layout (XCDR1 as used by ROS 2): a 4-byte encapsulation header, then the fields in order;
each primitive is aligned to its size (at most 8) counted from the end of the header; a
string is a ``uint32`` length (including the terminating NUL) and its bytes; a sequence a
``uint32`` count and its elements; a fixed array its elements only; a message without fields
is one ``uint8`` (rosidl's ``structure_needs_at_least_one_member``).
"""

from __future__ import annotations

import re
import struct

from wmr_bag import msgdefs

#: Size [bytes] (and alignment) of each primitive type of the ``.msg`` language.
PRIMITIVE_SIZES = {
    'bool': 1, 'byte': 1, 'char': 1, 'int8': 1, 'uint8': 1, 'int16': 2, 'uint16': 2,
    'int32': 4, 'uint32': 4, 'float32': 4, 'int64': 8, 'uint64': 8, 'float64': 8,
}

_FIELD = re.compile(r'^([A-Za-z0-9_/]+)(?:<=\d+)?(\[(?:<=)?(\d*)\])?$')

# A field: (base type, kind, fixed length) with kind '' (scalar), 'seq' or 'array'.
_Field = tuple[str, str, int]


class CdrLength:
    """Measure CDR payloads of types given by complete ``ros2msg`` definitions."""

    def __init__(self) -> None:
        self._structs: dict[str, list[_Field]] = {}

    def register(self, msgtype: str, definition: str) -> None:
        """Parse a complete definition (with its ``MSG:`` sections) of ``pkg/msg/Type``.

        Raises
        ------
        ValueError
            For a field line or a type name that cannot be parsed, or a ``wstring``.
        """
        package, _, name = msgdefs.split_type_name(msgtype)
        sections = definition.split(msgdefs.SEPARATOR)
        self._parse(f'{package}/{name}', package, sections[0])
        for section in sections[1:]:
            lines = section.strip('\n').split('\n', 1)
            header = lines[0].strip()
            if not header.startswith('MSG:'):
                raise ValueError(f'{msgtype}: section without a MSG: line ({header!r})')
            dep_package, _, dep_name = msgdefs.split_type_name(header[4:].strip())
            self._parse(f'{dep_package}/{dep_name}', dep_package,
                        lines[1] if len(lines) > 1 else '')

    def known(self, msgtype: str) -> bool:
        """Tell whether ``msgtype`` was registered."""
        package, _, name = msgdefs.split_type_name(msgtype)
        return f'{package}/{name}' in self._structs

    def _parse(self, key: str, package: str, text: str) -> None:
        fields: list[_Field] = []
        for raw in text.splitlines():
            line = raw.split('#', 1)[0].strip()
            if not line:
                continue
            tokens = line.split()
            if len(tokens) < 2 or '=' in tokens[1] or (len(tokens) > 2
                                                       and tokens[2].startswith('=')):
                if len(tokens) >= 2:
                    continue                      # a constant: not serialised
                raise ValueError(f'{key}: cannot parse the field line {raw!r}')
            match = _FIELD.match(tokens[0])
            if not match:
                raise ValueError(f'{key}: cannot parse the field type {tokens[0]!r}')
            base, brackets, size = match.groups()
            if base == 'wstring':
                raise ValueError(f'{key}: wstring fields are not measured')
            if base not in PRIMITIVE_SIZES and base != 'string':
                if base == 'Header':
                    base = 'std_msgs/Header'
                elif '/' not in base:
                    base = f'{package}/{base}'
                dep_package, _, dep_name = msgdefs.split_type_name(base)
                base = f'{dep_package}/{dep_name}'
            kind = '' if not brackets else ('array' if size and '<=' not in brackets
                                            else 'seq')
            fields.append((base, kind, int(size) if kind == 'array' else 0))
        self._structs.setdefault(key, fields)

    def length(self, data: bytes | memoryview, msgtype: str) -> int:
        """Return the exact length [bytes] of the CDR payload at the start of ``data``.

        Raises
        ------
        ValueError
            When the type is not registered, the header is not CDR, or the payload is
            shorter than its layout.
        """
        package, _, name = msgdefs.split_type_name(msgtype)
        key = f'{package}/{name}'
        if key not in self._structs:
            raise ValueError(f'type {msgtype!r} is not registered')
        view = memoryview(data)
        if len(view) < 4 or bytes(view[:2]) not in (b'\x00\x00', b'\x00\x01'):
            raise ValueError(f'{msgtype!r}: not a CDR payload')
        endian = '<' if view[1] else '>'
        body = view[4:]
        try:
            end = self._walk(body, 0, key, endian, 0)
        except struct.error:
            raise ValueError(f'{msgtype!r}: payload of {len(view)} bytes is truncated') from None
        if end > len(body):
            raise ValueError(f'{msgtype!r}: payload of {len(view)} bytes is truncated')
        return end + 4

    def _walk(self, body: memoryview, pos: int, key: str, endian: str, depth: int) -> int:
        if depth > 64:
            raise ValueError(f'{key}: nesting deeper than 64')
        fields = self._structs.get(key)
        if fields is None:
            raise ValueError(f'no definition of {key!r} in the registered text')
        if not fields:
            return pos + 1                        # structure_needs_at_least_one_member
        for base, kind, size in fields:
            if kind == 'seq':
                pos = _align(pos, 4)
                (count,) = struct.unpack_from(endian + 'I', body, pos)
                pos += 4
            else:
                count = 1 if kind == '' else size
            if base in PRIMITIVE_SIZES:
                if count:
                    width = PRIMITIVE_SIZES[base]
                    pos = _align(pos, width) + width * count
            elif base == 'string':
                for _ in range(count):
                    pos = _align(pos, 4)
                    (length,) = struct.unpack_from(endian + 'I', body, pos)
                    pos += 4 + length
            else:
                for _ in range(count):
                    pos = self._walk(body, pos, base, endian, depth + 1)
            if pos > len(body):
                raise struct.error('past the end')
        return pos


def _align(pos: int, width: int) -> int:
    return pos + (-pos % width)
