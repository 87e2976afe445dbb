"""The live view (bag.py record --foxglove): a WebSocket client subscribes and decodes."""

import json
import pathlib
import socket
import struct
import subprocess
import sys
import time

from nav_msgs.msg import Odometry
import pytest
from rosbags.typesys import get_types_from_msg, get_typestore, Stores

from wmr_bag.reader import BagReader
from wmr_interfaces.msg import Trajectory, TriggerEvent

websockets_sync = pytest.importorskip('websockets.sync.client')
pytest.importorskip('foxglove')

BAG_PY = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'bag.py'
SUBPROTOCOL = 'foxglove.sdk.v1'   # foxglove-sdk 0.30's name of the ws-protocol


def _free_port():
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def _connect(port, timeout=30.0):
    deadline = time.monotonic() + timeout
    while True:
        try:
            return websockets_sync.connect(f'ws://127.0.0.1:{port}', subprotocols=[SUBPROTOCOL],
                                           open_timeout=5)
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def _decoder(channel):
    """Return a rosbags decoder built from the channel's own schema (not installed types)."""
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(channel['schema'], channel['schemaName']))
    return lambda data: store.deserialize_cdr(data, channel['schemaName'])


def test_client_subscribes_decodes_and_leaves_without_disturbing(rclpy_context, tmp_path):
    import rclpy
    from rclpy.duration import Duration
    from rclpy.executors import SingleThreadedExecutor
    node = rclpy.create_node('live_publishers', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    pub_odom = node.create_publisher(Odometry, 'odom', 50)
    pub_events = node.create_publisher(TriggerEvent, 'wmr/events', 50)
    port = _free_port()
    bag = tmp_path / 'bag'
    proc = subprocess.Popen([sys.executable, str(BAG_PY), 'record', '-o', str(bag), '/odom',
                             '/wmr/events', '--discovery-period', '0.1', '--foxglove',
                             str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    got = {'/odom': [], '/wmr/events': []}
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not (pub_odom.get_subscription_count()
                                                   and pub_events.get_subscription_count()):
            executor.spin_once(timeout_sec=0.05)
        assert pub_odom.get_subscription_count(), 'recorder did not subscribe'
        with _connect(port) as client:
            channels = {}
            while len(channels) < 2:
                message = json.loads(client.recv(timeout=10))
                if message['op'] == 'advertise':
                    channels.update({c['topic']: c for c in message['channels']})
            assert channels['/odom']['encoding'] == 'cdr'
            assert channels['/odom']['schemaEncoding'] == 'ros2msg'
            assert channels['/wmr/events']['schemaName'] == 'wmr_interfaces/msg/TriggerEvent'
            client.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                {'id': 1, 'channelId': channels['/odom']['id']},
                {'id': 2, 'channelId': channels['/wmr/events']['id']}]}))
            decode = {1: ('/odom', _decoder(channels['/odom'])),
                      2: ('/wmr/events', _decoder(channels['/wmr/events']))}

            def receive(timeout=30.0):
                data = client.recv(timeout=timeout)
                if isinstance(data, bytes) and data[0] == 0x01:
                    sub_id, _log_time = struct.unpack_from('<IQ', data, 1)
                    topic, decoder = decode[sub_id]
                    return topic, decoder(data[13:])
                return None, None

            # The subscriptions are in force once a probe came through on each channel
            # (probes every 50 ms until then; the timeout only bounds a hang).
            probed, deadline = set(), time.monotonic() + 60.0
            while probed != {'/odom', '/wmr/events'} and time.monotonic() < deadline:
                probe = Odometry()
                probe.pose.pose.position.x = -1.0
                pub_odom.publish(probe)
                pub_events.publish(TriggerEvent(index=1000, reason='probe'))
                executor.spin_once(timeout_sec=0.05)
                try:
                    while True:
                        topic, _ = receive(0.0)
                        if topic is None:
                            break
                        probed.add(topic)
                except TimeoutError:
                    pass
            assert probed == {'/odom', '/wmr/events'}, probed
            for k in range(20):
                odom = Odometry()
                odom.pose.pose.position.x = 0.1 * k
                pub_odom.publish(odom)
                pub_events.publish(TriggerEvent(index=k, reason='trigger'))
                executor.spin_once(timeout_sec=0.02)
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline and min(len(v) for v in got.values()) < 20:
                topic, message = receive()
                if topic == '/odom' and message.pose.pose.position.x != -1.0:
                    got[topic].append(message)
                elif topic == '/wmr/events' and message.reason != 'probe':
                    got[topic].append(message)
        # the client has left in the middle of the run
        for k in range(20, 30):
            pub_events.publish(TriggerEvent(index=k, reason='after'))
            executor.spin_once(timeout_sec=0.02)
        # In the recorder's reader once acknowledged (it drains that on SIGINT).
        assert pub_events.wait_for_all_acked(Duration(seconds=30.0))
        executor.spin_once(timeout_sec=0.05)
        assert proc.poll() is None, proc.stderr.read()
    finally:
        proc.send_signal(2)
        _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert [m.pose.pose.position.x for m in got['/odom']] == pytest.approx(
        [0.1 * k for k in range(20)])
    assert [m.index for m in got['/wmr/events']] == list(range(20))
    reader = BagReader(bag)
    events = [reader.decode(m) for m in reader.messages(['/wmr/events'])]
    assert [e.index for e in events if e.reason != 'probe'] == list(range(30))   # all of them


def test_port_in_use_is_exit_2_and_nothing_recorded(tmp_path):
    with socket.socket() as busy:
        busy.bind(('127.0.0.1', 0))
        busy.listen()
        port = busy.getsockname()[1]
        result = subprocess.run([sys.executable, str(BAG_PY), 'record', '-o',
                                 str(tmp_path / 'bag'), '/odom', '--foxglove', str(port)],
                                capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and 'in use' in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / 'bag').exists()


def test_late_client_gets_the_last_latched_message():
    from rclpy.serialization import serialize_message

    from wmr_bag import msgdefs
    from wmr_bag.cdrlen import CdrLength
    from wmr_bag.live import LiveView
    measure = CdrLength()                 # what arrives from DDS is exact: trim rclpy's padding
    measure.register('wmr_interfaces/msg/Trajectory',
                     msgdefs.full_text('wmr_interfaces/msg/Trajectory'))

    def wire(msg):
        data = serialize_message(msg)
        return data[:measure.length(data, 'wmr_interfaces/msg/Trajectory')]
    latched = [{'durability': 'transient_local', 'reliability': 'reliable', 'depth': 1}]
    view = LiveView(_free_port())
    try:
        view.add_topic('/wmr/trajectory', 'wmr_interfaces/msg/Trajectory', latched)
        view.add_topic('/odom', 'nav_msgs/msg/Odometry', [])
        view.write('/wmr/trajectory', wire(Trajectory(status='old')), 1)
        view.write('/wmr/trajectory', wire(Trajectory(status='plan')), 2)
        view.write('/odom', serialize_message(Odometry()), 3)        # volatile: not kept
        with _connect(view.port) as client:
            channels = {}
            while len(channels) < 2:
                message = json.loads(client.recv(timeout=10))
                if message['op'] == 'advertise':
                    channels.update({c['topic']: c for c in message['channels']})
            client.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                {'id': 7, 'channelId': channels['/wmr/trajectory']['id']},
                {'id': 8, 'channelId': channels['/odom']['id']}]}))
            decode = _decoder(channels['/wmr/trajectory'])
            received = []
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                try:
                    data = client.recv(timeout=0.5)
                except TimeoutError:
                    continue
                if isinstance(data, bytes) and data[0] == 0x01:
                    received.append((struct.unpack_from('<I', data, 1)[0], data[13:]))
    finally:
        view.close()
    assert [sub for sub, _ in received] == [7]
    assert decode(received[0][1]).status == 'plan'
