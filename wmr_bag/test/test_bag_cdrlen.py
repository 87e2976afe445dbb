"""The writer's CDR length walk against rosbags' decoder; the writer imports only mcap."""

import functools
import json
import subprocess
import sys

from geometry_msgs.msg import PoseStamped
from hypothesis import given, settings, strategies as st
from nav_msgs.msg import Odometry, Path
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from wmr_bag import msgdefs
from wmr_bag.cdr import CdrDecoder
from wmr_bag.cdrlen import CdrLength
from wmr_interfaces.msg import CircleObstacle, CriticState, Trajectory, TriggerEvent

FLOATS = st.floats(-1e6, 1e6, allow_nan=False)
LISTS = st.lists(FLOATS, max_size=4)
TEXT = st.text(alphabet='abc xyz_/', max_size=9)


def _measure(msgtype):
    measure = CdrLength()
    measure.register(msgtype, msgdefs.full_text(msgtype))
    return measure


@functools.lru_cache(maxsize=None)
def _oracle():
    """One rosbags-based decoder for every example (making one takes about 40 ms)."""
    return CdrDecoder()


@settings(max_examples=60, deadline=None)
@given(t=LISTS, x=LISTS, omega=LISTS, status=TEXT, frame=TEXT, n_obstacles=st.integers(0, 3),
       success=st.booleans(), iterations=st.integers(-5, 10**6))
def test_trajectory_length_equals_the_decoders(t, x, omega, status, frame, n_obstacles,
                                               success, iterations):
    msg = Trajectory(t=t, x=x, omega=omega, status=status, success=success,
                     iterations=iterations,
                     obstacles=[CircleObstacle(x=1.0 * k, y=2.0, radius=0.5)
                                for k in range(n_obstacles)])
    msg.header.frame_id = frame
    data = serialize_message(msg)
    oracle = _oracle().length(data, 'wmr_interfaces/msg/Trajectory')
    got = _measure('wmr_interfaces/msg/Trajectory').length(data, 'wmr_interfaces/msg/Trajectory')
    assert got == oracle
    assert deserialize_message(data[:got], Trajectory) == msg


@settings(max_examples=40, deadline=None)
@given(weights=LISTS, reason=TEXT, error=st.lists(FLOATS, max_size=3), n_poses=st.integers(0, 3),
       frame=TEXT)
def test_other_types_lengths_equal_the_decoders(weights, reason, error, n_poses, frame):
    ev = TriggerEvent(index=3, reason=reason)
    ev.tracking_error = error
    path = Path(poses=[PoseStamped() for _ in range(n_poses)])
    path.header.frame_id = frame
    odom = Odometry(child_frame_id=frame)
    for msgtype, msg in [('wmr_interfaces/msg/TriggerEvent', ev),
                         ('wmr_interfaces/msg/CriticState', CriticState(weights=weights)),
                         ('nav_msgs/msg/Path', path), ('nav_msgs/msg/Odometry', odom)]:
        data = serialize_message(msg)
        assert _measure(msgtype).length(data, msgtype) == _oracle().length(data, msgtype)


def test_constants_bounds_arrays_and_empty_messages():
    text = ('int32 A=5\nstring B = "x#y"\nstring<=4 name\nuint8[3] fixed\n'
            'float64[<=2] bounded\nEmpty e\n'
            f'{msgdefs.SEPARATOR}\nMSG: p/Empty\n# nothing\n')
    measure = CdrLength()
    measure.register('p/msg/T', text)
    # name: 4 + 3 bytes ('ab\0'); fixed: 3 bytes -> 10; bounded: align 12, count 2 -> 16,
    # two float64 at 16 -> 32; e: one byte -> 33 (+ 4 header = 37), padding after it ignored.
    body = (b'\x03\x00\x00\x00ab\x00' + b'\x01\x02\x03' + b'\x00\x00' + b'\x02\x00\x00\x00'
            + bytes(16) + b'\x00')
    assert measure.length(b'\x00\x01\x00\x00' + body + b'\x00\x00\x00', 'p/msg/T') == 37
    with pytest.raises(ValueError, match='truncated'):
        measure.length(b'\x00\x01\x00\x00' + body[:20], 'p/msg/T')
    with pytest.raises(ValueError, match='not registered'):
        measure.length(b'\x00\x01\x00\x00', 'p/msg/Other')


def test_writer_imports_neither_rosbags_nor_matplotlib_nor_numpy():
    code = ('import json, sys\nimport wmr_bag.writer\n'
            'print(json.dumps(sorted(m for m in sys.modules if m.split(".")[0] in '
            '("rosbags", "matplotlib", "numpy", "rclpy"))))')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True, timeout=60)
    assert json.loads(out.stdout) == []
