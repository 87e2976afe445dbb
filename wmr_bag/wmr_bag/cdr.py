"""Decode CDR messages from the definitions stored in a bag (rosbags typesys, no rclpy).

Also measures the exact length of a CDR payload. ``rclpy.serialization.serialize_message``
(rmw_fastrtps' ``rmw_serialize``) returns its *estimated* size, which for each empty sequence
of 8-byte elements is 4 bytes too long, so its output can carry trailing padding that strict
readers (rosbags: "CDR message size mismatch") reject; what arrives over DDS is exact. The
writer trims such payloads with :meth:`CdrDecoder.length`.
"""

from __future__ import annotations

import struct
from typing import Any

from rosbags.typesys import get_types_from_idl, get_types_from_msg
from rosbags.typesys import get_typestore, Stores

from wmr_bag import msgdefs
from wmr_bag.errors import BagReadError, MessageDefinitionError


class CdrDecoder:
    """A rosbags type store filled from ``ros2msg``/``ros2idl`` definitions as needed."""

    def __init__(self) -> None:
        self._store = get_typestore(Stores.EMPTY)
        self._known: set[str] = set()
        self._failed: dict[str, str] = {}

    def register(self, msgtype: str, definition: str | None = None,
                 encoding: str = 'ros2msg') -> bool:
        """Make a type decodable; True on success (False and :meth:`why` otherwise).

        Parameters
        ----------
        msgtype : str
            'pkg/msg/Type'.
        definition : str, optional
            Complete definition (e.g. a bag's schema); when None the installed ``.msg``
            files are used.
        encoding : str
            'ros2msg' or 'ros2idl'.
        """
        try:
            msgtype = msgdefs.canonical_type_name(msgtype)
        except MessageDefinitionError as err:
            self._failed[msgtype] = str(err)
            return False
        if msgtype in self._known:
            return True
        try:
            if definition is None or not definition.strip():
                definition = msgdefs.full_text(msgtype)
                encoding = 'ros2msg'
            if encoding == 'ros2idl':
                types = get_types_from_idl(definition)
            elif encoding == 'ros2msg':
                types = get_types_from_msg(definition, msgtype)
            else:
                raise BagReadError(f'schema encoding {encoding!r} is not ros2msg/ros2idl')
            new = {k: v for k, v in types.items() if k not in self._store.fielddefs}
            if new:
                self._store.register(new)
            self._store.get_msgdef(msgtype)
        except Exception as err:  # rosbags raises several types for bad definitions
            self._failed[msgtype] = f'{type(err).__name__}: {err}'
            return False
        self._known.add(msgtype)
        self._failed.pop(msgtype, None)
        return True

    def why(self, msgtype: str) -> str:
        """Why :meth:`register` failed for a type ('' if it did not)."""
        return self._failed.get(msgtype, '')

    def _parse(self, data: bytes | memoryview, msgtype: str) -> tuple[Any, int]:
        msgtype = msgdefs.canonical_type_name(msgtype)
        if msgtype not in self._known and not self.register(msgtype):
            raise BagReadError(f'cannot decode {msgtype!r}: {self.why(msgtype)}')
        if len(data) < 4 or bytes(data[:2]) not in (b'\x00\x00', b'\x00\x01'):
            raise BagReadError(f'{msgtype!r}: not a CDR payload (encapsulation '
                               f'{bytes(data[:4])!r})')
        msgdef = self._store.get_msgdef(msgtype)
        func = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
        try:
            message, pos = func(memoryview(data)[4:], 0, msgdef.cls, self._store)
        except (struct.error, UnicodeDecodeError, ValueError, IndexError) as err:
            raise BagReadError(f'cannot decode {msgtype!r}: {err}') from None
        if pos + 4 > len(data):
            raise BagReadError(f'{msgtype!r}: payload of {len(data)} bytes is truncated')
        return message, pos + 4

    def decode(self, data: bytes | memoryview, msgtype: str) -> Any:
        """Deserialise a CDR payload into a rosbags message object (trailing padding ok).

        Raises
        ------
        BagReadError
            When the type is unknown or the payload does not parse.
        """
        return self._parse(data, msgtype)[0]

    def length(self, data: bytes | memoryview, msgtype: str) -> int:
        """Return the exact length [bytes] of the CDR payload at the start of ``data``."""
        return self._parse(data, msgtype)[1]
