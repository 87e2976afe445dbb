"""The raw Odometry reader against rclpy's own serialization (the oracle), and bad bytes."""

import math

from hypothesis import given, settings, strategies as st
from nav_msgs.msg import Odometry
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from wmr_common.odometry_cdr import OdometryCdrError, planar_pose_from_odometry_cdr

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
frames = st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=0x24f), max_size=13)


def _odometry(frame, child, sec, nanosec, x, y, yaw):
    msg = Odometry()
    msg.header.frame_id, msg.child_frame_id = frame, child
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
    msg.pose.pose.position.z = 7.0
    msg.pose.pose.orientation.z = math.sin(0.5 * yaw)
    msg.pose.pose.orientation.w = math.cos(0.5 * yaw)
    msg.pose.covariance[0] = 1e-4
    msg.twist.twist.linear.x = 0.5
    return msg


@settings(max_examples=300, deadline=None)
@given(frame=frames, child=frames, sec=st.integers(0, 2 ** 31 - 1),
       nanosec=st.integers(0, 999_999_999), x=finite, y=finite,
       yaw=st.floats(-3.1, 3.1))
def test_reads_what_rclpy_wrote(frame, child, sec, nanosec, x, y, yaw):
    raw = serialize_message(_odometry(frame, child, sec, nanosec, x, y, yaw))
    stamp, rx, ry, ryaw = planar_pose_from_odometry_cdr(raw)
    assert stamp == sec * 1_000_000_000 + nanosec
    assert (rx, ry) == (x, y)
    assert ryaw == pytest.approx(yaw, abs=1e-12)


def test_big_endian_encapsulation():
    # The same message written big endian by hand: header 00 00, every field swapped.
    import struct
    body = struct.pack('>iI', 3, 4) + struct.pack('>I', 5) + b'odom\0'
    body += b'\0' * (-len(body) % 4) + struct.pack('>I', 1) + b'\0'
    body += b'\0' * (-len(body) % 8) + struct.pack('>7d', 1.5, -2.5, 0.0, 0.0, 0.0,
                                                   math.sin(0.25), math.cos(0.25))
    assert planar_pose_from_odometry_cdr(b'\0\0\0\0' + body) == \
        (3_000_000_004, 1.5, -2.5, pytest.approx(0.5))


@pytest.mark.parametrize('cut', [0, 3, 4, 10, 20, 40])
def test_truncated_bytes_are_refused_with_the_field(cut):
    raw = serialize_message(_odometry('odom', 'base_link', 1, 2, 3.0, 4.0, 0.1))
    with pytest.raises(OdometryCdrError):
        planar_pose_from_odometry_cdr(raw[:cut])


def test_unknown_encapsulation_and_absurd_lengths_are_refused():
    raw = bytearray(serialize_message(_odometry('odom', 'base', 1, 2, 3.0, 4.0, 0.1)))
    with pytest.raises(OdometryCdrError, match='encapsulation'):
        planar_pose_from_odometry_cdr(b'\x00\x03' + bytes(raw[2:]))   # PL_CDR_LE
    raw[12:16] = (10 ** 6).to_bytes(4, 'little')                       # frame_id length
    with pytest.raises(OdometryCdrError, match='frame_id'):
        planar_pose_from_odometry_cdr(bytes(raw))


@settings(max_examples=200, deadline=None)
@given(frame=frames, child=frames, stamp=st.integers(0, 2 ** 62), x=finite, y=finite,
       yaw=st.floats(-10.0, 10.0), v=finite, omega=finite,
       var=st.floats(0.0, 1.0))
def test_template_gives_the_filled_message(frame, child, stamp, x, y, yaw, v, omega, var):
    from wmr_common.conversions import fill_odometry, odometry_message
    from wmr_common.odometry_cdr import OdometryCdrTemplate

    stamp = stamp % (2 ** 31 * 1_000_000_000)
    msg = odometry_message(frame, child, (var, var, var / 2), (var, 2 * var))
    template = OdometryCdrTemplate(serialize_message(msg))
    for _ in range(2):                                  # re-filled in place
        raw = template.fill(stamp, x, y, yaw, v, omega)
        expected = fill_odometry(msg, stamp, (x, y, yaw), (v, omega))
        # Every field equal (the bytes may differ in CDR padding, which rclpy leaves unset).
        assert deserialize_message(raw, Odometry) == expected
        assert len(raw) == len(serialize_message(expected))
        stamp, x, y = stamp + 10_000_000, y, x


def test_template_refuses_bytes_that_are_not_odometry():
    from wmr_common.odometry_cdr import OdometryCdrTemplate
    raw = serialize_message(_odometry('odom', 'base_link', 1, 2, 3.0, 4.0, 0.1))
    with pytest.raises(OdometryCdrError):
        OdometryCdrTemplate(raw[:120])
    with pytest.raises(OdometryCdrError, match='encapsulation'):
        OdometryCdrTemplate(b'\x01\x01' + raw[2:])
