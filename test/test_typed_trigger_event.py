"""Typed ``wmr/events`` subscriptions: what crashed the planner, and what did not (task N).

The planner died twice with rclpy's ``take_message`` error "Unable to convert call argument
'0' to Python object". These tests pin down the cause:

- No value the controller can publish makes a typed take fail: every field of
  ``wmr_interfaces/TriggerEvent`` is converted by the generated C code without a check that can
  fail (``PyFloat_FromDouble``, ``PyLong_FromUnsignedLong``, UTF-8 decoding with "replace"),
  so NaN, infinities, the largest index, empty and non-ASCII reasons all arrive.
- The error is pybind11's wording for *any* Python exception raised while rclpy converts the
  taken C message into its Python object (the message's ``__init__`` and setters run there):
  ``py::make_tuple`` finds the converted object NULL and throws a ``cast_error``, a
  ``RuntimeError`` without the original exception.
- The exception that gets there in a real run is the ``KeyboardInterrupt`` of a SIGINT landing
  while a typed take converts, with rclpy's default signal handlers, for any typed message
  (``nav_msgs/Odometry`` as well). Whether a given SIGINT lands there is a race inside rclpy
  (it may shut the context down first), so no test here depends on it happening; with signal
  handlers that only set a flag (as ``controller_node.main``) the take always completes and
  the node stops cleanly, and that is what is asserted.
"""

from __future__ import annotations

import math
import os
import pathlib
import signal
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

from wmr_etc_controller.conversions import event_message
from wmr_etc_controller.records import EventRecord, REASONS

SCENARIOS = pathlib.Path(__file__).resolve().parents[1] / 'bringup_scripts' / 'scenarios'
UINT32_MAX = 2 ** 32 - 1
FLOATS = (0.0, -0.0, 1e-300, -1e308, 1.7976931348623157e308, math.inf, -math.inf, math.nan)
BAD_TAKE = "Unable to convert call argument '0'"


def _records() -> list[EventRecord]:
    """Events with every reason and extreme values, numpy scalars where the controller has them."""
    reasons = list(REASONS) + ['infeasible', '', 'ümlaut-ß-→', 'r' * 5000]
    records = []
    for k, reason in enumerate(reasons):
        # Field j of event k takes FLOATS[k + j]: fields differ, every value reaches every field.
        x = [FLOATS[(k + j) % len(FLOATS)] for j in range(11)]
        records.append(EventRecord(
            index=np.int64(UINT32_MAX if k == 0 else k), stamp=1.0, time=np.float64(x[0]),
            inter_event_time=x[1], mismatch=np.float64(x[2]), threshold=x[3], reason=reason,
            tracking_error=(np.float64(x[4]), x[5], x[6]),
            h_cbf=x[7], v=np.float64(x[8]), omega=x[9], bellman_residual=x[10]))
    return records


def _same(a: float, b: float) -> bool:
    """Equal bit for bit in meaning: NaN equals NaN, -0.0 differs from 0.0."""
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


def test_typed_subscriptions_take_every_value_the_controller_can_send(rclpy_context):
    """Extreme events published from a thread, under load, arrive whole at typed subscribers."""
    from builtin_interfaces.msg import Time
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from wmr_interfaces.msg import TriggerEvent

    records = _records()
    rounds, subscribers = 10, 3
    qos = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)
    pub_node = rclpy.create_node('n_event_pub', context=rclpy_context)
    sub_node = rclpy.create_node('n_event_sub', context=rclpy_context)
    received: list[list[TriggerEvent]] = [[] for _ in range(subscribers)]
    for box in received:
        sub_node.create_subscription(TriggerEvent, 'wmr/events', box.append, qos)
    pub = pub_node.create_publisher(TriggerEvent, 'wmr/events', qos)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(sub_node)
    deadline = time.monotonic() + 10.0
    while pub.get_subscription_count() < subscribers and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    assert pub.get_subscription_count() == subscribers

    def publish() -> None:
        for r in range(rounds):
            for record in records:
                pub.publish(event_message(record, Time(sec=r, nanosec=UINT32_MAX % 10 ** 9),
                                          'map'))

    sender = threading.Thread(target=publish)
    sender.start()
    total = rounds * len(records)
    deadline = time.monotonic() + 30.0
    while (min(len(box) for box in received) < total and time.monotonic() < deadline):
        executor.spin_once(timeout_sec=0.1)
    sender.join()
    executor.shutdown()
    assert [len(box) for box in received] == [total] * subscribers
    for box in received:
        for i, msg in enumerate(box):
            record = records[i % len(records)]
            assert msg.header.stamp.sec == i // len(records)
            assert msg.header.frame_id == 'map'
            assert msg.index == int(record.index)
            assert msg.reason == record.reason
            for name in ('time', 'inter_event_time', 'mismatch', 'threshold', 'h_cbf', 'v',
                         'omega', 'bellman_residual'):
                assert _same(getattr(msg, name), float(getattr(record, name))), name
            for got, sent in zip(msg.tracking_error, record.tracking_error):
                assert _same(float(got), float(sent))


def test_an_exception_inside_the_typed_conversion_is_the_planners_error(rclpy_context,
                                                                        monkeypatch):
    """Any exception raised while a typed take builds the message becomes pybind11's error."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from wmr_interfaces.msg import TriggerEvent

    node = rclpy.create_node('n_event_conv', context=rclpy_context)
    got: list[TriggerEvent] = []
    node.create_subscription(TriggerEvent, 'wmr/events', got.append, 10)
    pub = node.create_publisher(TriggerEvent, 'wmr/events', 10)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    message = TriggerEvent(reason='trigger')
    original = TriggerEvent.__init__

    def interrupted(self, **kwargs):
        raise KeyboardInterrupt('a signal while the take converts')

    try:
        pub.publish(message)
        deadline = time.monotonic() + 5.0
        while not got and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert len(got) == 1          # the same subscription takes the message when nothing raises
        monkeypatch.setattr(TriggerEvent, '__init__', interrupted)
        pub.publish(message)
        with pytest.raises(RuntimeError, match=BAD_TAKE) as info:
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.1)
        # The KeyboardInterrupt is gone: neither cause nor context.
        assert info.value.__cause__ is None and info.value.__context__ is None
        monkeypatch.setattr(TriggerEvent, '__init__', original)
    finally:
        executor.shutdown()


def test_raw_decode_hides_the_same_interrupt_as_an_undecodable_event(monkeypatch):
    """The planner's raw path: deserialize_message turns it into a TypeError (not an interrupt).

    ``planner_node._decode_event`` catches ``Exception``: a signal landing there is logged as
    "an event that does not decode" and dropped, and the node relies on rclpy's own shutdown.
    """
    from rclpy.serialization import deserialize_message, serialize_message
    from wmr_interfaces.msg import TriggerEvent

    data = serialize_message(TriggerEvent(reason='trigger', index=7))
    assert deserialize_message(data, TriggerEvent).index == 7

    def interrupted(self, **kwargs):
        raise KeyboardInterrupt('a signal while the message is built')

    monkeypatch.setattr(TriggerEvent, '__init__', interrupted)
    with pytest.raises(TypeError, match='Unable to convert function return value'):
        deserialize_message(data, TriggerEvent)


# A node process; a real SIGINT is delivered inside the conversion of the first typed take
# (the message's __init__ signals its own process, then runs on: Python handles the signal
# there, as it does when the signal arrives during the take).
_NODE = textwrap.dedent('''
    import os, signal, sys, threading, time
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from nav_msgs.msg import Odometry
    from wmr_interfaces.msg import TriggerEvent
    cls = {'events': TriggerEvent, 'odom': Odometry}[sys.argv[1]]
    stop = []
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, lambda number, frame: stop.append(number))
    node = rclpy.create_node('n_sigint')
    got = []
    node.create_subscription(cls, 'wmr/x', got.append, 10)
    pub = node.create_publisher(cls, 'wmr/x', 10)
    message = cls()
    original = cls.__init__
    armed = [True]
    def init(self, **kwargs):
        if armed[0]:
            armed[0] = False
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)
        original(self, **kwargs)
    cls.__init__ = init
    threading.Timer(0.3, pub.publish, (message,)).start()
    outcome = 'timeout'
    try:
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        end = time.monotonic() + 10.0
        while not stop and rclpy.ok() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
        outcome = 'stopped' if stop else outcome
    except (KeyboardInterrupt, ExternalShutdownException) as exc:
        outcome = type(exc).__name__
    except Exception as exc:
        outcome = f'{type(exc).__name__}: {exc}'
    print('OUTCOME', outcome, 'TAKEN', len(got), flush=True)
    rclpy.try_shutdown()
''')


@pytest.mark.parametrize('topic', ['events', 'odom'])
def test_sigint_during_a_typed_take_with_flag_only_handlers(ros_domain, topic):
    """SIGINT inside a typed take with flag-only handlers (our fix): the take completes, then stop.

    With rclpy's default handlers the same injection *may* end in pybind11's RuntimeError: it
    does when the interrupt is raised inside the conversion, and rclpy may instead shut the
    context down first (then the take completes or the spin times out). That is an upstream
    race, so it is not asserted here; the mechanism itself is shown deterministically by
    ``test_an_exception_inside_the_typed_conversion_is_the_planners_error``.
    """
    out = subprocess.run([sys.executable, '-c', _NODE, topic], env=dict(os.environ),
                         capture_output=True, text=True, timeout=60)
    lines = [line for line in out.stdout.splitlines() if line.startswith('OUTCOME')]
    assert len(lines) == 1, out.stdout + out.stderr
    # The handler only notes the signal: the take completes, the loop sees the flag.
    assert lines[0] == 'OUTCOME stopped TAKEN 1'


# The real planner_node.main; the SIGINT lands inside its first typed take of an obstacle
# array (odometry it takes raw since 2026-12-15; obstacles from a second context of the same
# process, so the injection is in the planner's take only).
_PLANNER = textwrap.dedent('''
    import os, signal, sys, threading, time
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from wmr_interfaces.msg import ObstacleArray
    from wmr_planner import planner_node
    original = ObstacleArray.__init__
    armed = [False]
    def init(self, **kwargs):
        if armed[0] and threading.current_thread() is threading.main_thread():
            armed[0] = False
            print('INJECTED', file=sys.stderr, flush=True)
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)
        original(self, **kwargs)
    ObstacleArray.__init__ = init
    def obstacles():
        context = rclpy.Context()
        rclpy.init(context=context)
        node = rclpy.create_node('n_obstacles', context=context)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        pub = node.create_publisher(ObstacleArray, 'wmr/obstacles', latched)
        message = ObstacleArray()
        time.sleep(2.0)
        armed[0] = True
        for _ in range(500):
            pub.publish(message)
            time.sleep(0.02)
        rclpy.try_shutdown(context=context)
    threading.Thread(target=obstacles, daemon=True).start()
    sys.exit(planner_node.main([sys.argv[0], '--ros-args', '-p', 'scenario_file:=' + sys.argv[1]]))
''')


def test_planner_stops_cleanly_on_sigint_during_a_typed_take(ros_domain):
    """SIGINT inside one of the planner's typed takes: exit 0, no pybind11 error."""
    proc = subprocess.Popen([sys.executable, '-c', _PLANNER, str(SCENARIOS / 'fig1.yaml')],
                            env=dict(os.environ), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    try:
        _, err = proc.communicate(timeout=40)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
    assert 'INJECTED' in err, err            # the signal did land inside a typed take
    assert BAD_TAKE not in err, err
    assert proc.returncode == 0, err
