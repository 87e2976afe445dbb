"""The stamp and planar pose of a serialized ``nav_msgs/Odometry``, read without decoding it.

A node that only needs a stamp and a pose (the simulator's robot contacts, the planner's
replan state, the controller's samples) subscribes raw and reads those fields from the CDR
bytes: deserializing the Python message costs about 37 us a sample on the 2-core machine
(seven nested messages, two 36-element covariances), this about 1.5 us. With N robots every
simulator reads the other N - 1 robots' ground truth at 100 Hz (5600 samples/s for 8).
:class:`OdometryCdrTemplate` goes the other way for the simulator's publishers (0.55 us
against 11 us to fill and serialize a message).

The layout (OMG CDR, XCDR1 as ROS 2's middlewares write it; alignment counted from the end
of the 4-byte encapsulation header)::

    int32 sec, uint32 nanosec            header.stamp
    uint32 n, n bytes (NUL included)     header.frame_id
    (align 4) uint32 n, n bytes          child_frame_id
    (align 8) float64 x, y, z            pose.pose.position
    float64 qx, qy, qz, qw               pose.pose.orientation
    ...                                  covariance, twist (not read)

No ROS import: the bytes are all it needs.
"""

from __future__ import annotations

import math
import struct

__all__ = ['OdometryCdrError', 'OdometryCdrTemplate', 'planar_pose_from_odometry_cdr',
           'pose_from_odometry_cdr']

#: Encapsulation kinds (the second byte of the header): plain CDR, big or little endian.
_ENDIAN = {0x00: '>', 0x01: '<'}
_NS_PER_S = 1_000_000_000


class OdometryCdrError(ValueError):
    """The bytes are not a plain-CDR ``nav_msgs/Odometry``; the message says what is wrong."""


def _string_end(data: bytes | memoryview, offset: int, endian: str, what: str) -> int:
    """Return the offset after the CDR string at ``offset`` (aligned to 4 first)."""
    offset += -offset % 4
    if offset + 4 > len(data):
        raise OdometryCdrError(f'{what}: truncated at its length ({len(data)} bytes)')
    (length,) = struct.unpack_from(endian + 'I', data, offset)
    end = offset + 4 + length
    if length < 1 or end > len(data):
        raise OdometryCdrError(f'{what}: length {length} does not fit the {len(data)} bytes')
    return end


def _pose_offset(raw: bytes | bytearray | memoryview) -> tuple[str, int]:
    """Return the byte order and the offset of ``pose.pose.position.x`` in ``raw``."""
    if len(raw) < 4 or raw[0] != 0x00 or raw[1] not in _ENDIAN:
        head = bytes(raw[:4]).hex()
        raise OdometryCdrError(f'not plain CDR (encapsulation header {head!r})')
    endian = _ENDIAN[raw[1]]
    data = memoryview(raw)[4:]
    if len(data) < 8:
        raise OdometryCdrError(f'header.stamp: truncated ({len(data)} bytes)')
    offset = _string_end(data, 8, endian, 'header.frame_id')
    offset = _string_end(data, offset, endian, 'child_frame_id')
    offset += -offset % 8
    if offset + 56 > len(data):
        raise OdometryCdrError(f'pose: truncated ({len(data)} bytes)')
    return endian, 4 + offset


def pose_from_odometry_cdr(raw: bytes | bytearray | memoryview
                           ) -> tuple[int, float, float, float, float, float, float]:
    """Return ``(stamp_ns, x, y, qx, qy, qz, qw)`` of a serialized Odometry [ns, m, m, -].

    The stamp, ``pose.pose.position.x``, ``.y`` and the orientation quaternion. Raises
    :class:`OdometryCdrError` for bytes that are not one (too short, an unknown
    encapsulation, string lengths that do not fit); the values themselves are not checked
    (NaN passes, as with the decoded message).
    """
    endian, offset = _pose_offset(raw)
    sec, nanosec = struct.unpack_from(endian + 'iI', raw, 4)
    x, y, _, qx, qy, qz, qw = struct.unpack_from(endian + '7d', raw, offset)
    return sec * _NS_PER_S + nanosec, x, y, qx, qy, qz, qw


def planar_pose_from_odometry_cdr(raw: bytes | bytearray | memoryview
                                  ) -> tuple[int, float, float, float]:
    """Return ``(stamp_ns, x, y, yaw)`` of a serialized Odometry [ns, m, m, rad].

    ``yaw`` is the heading of the orientation quaternion (as
    :func:`wmr_common.conversions.quaternion_to_yaw`); errors as
    :func:`pose_from_odometry_cdr`.
    """
    stamp, x, y, qx, qy, qz, qw = pose_from_odometry_cdr(raw)
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return stamp, x, y, yaw


class OdometryCdrTemplate:
    """A serialized Odometry whose stamp, planar pose and twist are rewritten in place.

    Made from the bytes of a message serialized once (its frames, covariances and every other
    field stay as they were); :meth:`fill` writes ``header.stamp``, ``pose.pose.position.x``,
    ``.y``, the orientation of heading ``yaw`` (``z = sin(yaw / 2)``, ``w = cos(yaw / 2)``,
    x = y = 0), ``twist.twist.linear.x = v`` and ``angular.z = omega``, exactly as
    :func:`wmr_common.conversions.fill_odometry` fills a message, and returns bytes that
    deserialize to that message (tested; CDR padding may differ from rclpy's, which leaves
    it unset). Publishing them skips building and converting the
    Python message (the simulator publishes two per sample per robot).
    """

    def __init__(self, raw: bytes | bytearray) -> None:
        self._endian, self._pose = _pose_offset(raw)
        # position (3), orientation (4), covariance (36), then twist linear (3), angular (3).
        self._twist = self._pose + 8 * (7 + 36)
        if self._twist + 48 > len(raw):
            raise OdometryCdrError(f'twist: truncated ({len(raw)} bytes)')
        self._buffer = bytearray(raw)
        self._stamp = struct.Struct(self._endian + 'iI')
        self._pose_fmt = struct.Struct(self._endian + '2d24x2d')   # x, y; z, qx, qy; qz, qw
        self._twist_fmt = struct.Struct(self._endian + 'd32xd')

    def fill(self, stamp_ns: int, x: float, y: float, yaw: float, v: float,
             omega: float) -> bytes:
        """Return the serialized message with these values (see the class docstring)."""
        sec, nanosec = divmod(int(stamp_ns), _NS_PER_S)
        buffer = self._buffer
        self._stamp.pack_into(buffer, 4, sec, nanosec)
        half = 0.5 * float(yaw)
        self._pose_fmt.pack_into(buffer, self._pose, float(x), float(y), math.sin(half),
                                 math.cos(half))
        self._twist_fmt.pack_into(buffer, self._twist, float(v), float(omega))
        return bytes(buffer)
