"""The recorder (``bag.py record`` as a subprocess) against real rclpy publishers."""

import os
import pathlib
import signal
import subprocess
import sys
import time

from geometry_msgs.msg import PoseStamped, Twist
from mcap.reader import make_reader
from nav_msgs.msg import Odometry, Path
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores
from std_msgs.msg import String
import yaml

from wmr_bag.recover import recover
from wmr_interfaces.msg import CircleObstacle, CriticState, Trajectory, TriggerEvent

BAG_PY = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'bag.py'


def _qos(latched=False, best_effort=False):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(
        depth=1 if latched else 50,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE)


def _spin_until(executor, predicate, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=0.02)
    return predicate()


def _start_recorder(bag, *args):
    return subprocess.Popen([sys.executable, str(BAG_PY), 'record', '-o', str(bag), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _stop(proc, sig):
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return proc.returncode, out, err


def _sample_messages():
    odom = Odometry()
    odom.header.frame_id = 'odom'
    odom.pose.pose.position.x = 1.25
    path = Path()
    path.header.frame_id = 'odom'
    for k in range(3):
        pose = PoseStamped()
        pose.pose.position.x = 0.5 * k
        path.poses.append(pose)
    traj = Trajectory(t=[0.0, 1.0], x=[0.0, 0.5], y=[0.0, 0.0], theta=[0.0, 0.0], v=[0.5],
                      omega=[0.0], obstacles=[CircleObstacle(x=5.0, y=0.1, radius=0.5)],
                      robot_radius=0.2, margin=0.1, status='latched before the recorder')
    return odom, path, traj


def test_record_round_trip_from_real_publishers(rclpy_context, tmp_path):
    """Several types, volatile and latched, a late topic; read back identical two ways."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    node = rclpy.create_node('bag_test_publishers', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    bag = tmp_path / 'rec'
    proc = None
    try:
        odom, path, traj = _sample_messages()
        # Latched topics are published before the recorder exists.
        pub_traj = node.create_publisher(Trajectory, 'wmr/trajectory', _qos(latched=True))
        pub_plan = node.create_publisher(Path, 'plan', _qos(latched=True))
        pub_traj.publish(traj)
        pub_plan.publish(path)
        pub_events = node.create_publisher(TriggerEvent, 'wmr/events', _qos())
        pub_critic = node.create_publisher(CriticState, 'wmr/critic', _qos())
        pub_odom = node.create_publisher(Odometry, 'odom', _qos(best_effort=True))
        pub_cmd = node.create_publisher(Twist, 'cmd_vel', _qos())
        pub_ignored = node.create_publisher(String, 'ignored', _qos())
        proc = _start_recorder(bag, 'odom', 'cmd_vel', 'plan', '-e', '/wmr/.*|/late',
                               '--discovery-period', '0.2')
        volatile = (pub_events, pub_critic, pub_odom, pub_cmd)
        assert _spin_until(executor, lambda: all(p.get_subscription_count() for p in volatile),
                           20.0), 'recorder did not subscribe'
        assert pub_ignored.get_subscription_count() == 0
        sent = {'/wmr/events': [], '/wmr/critic': [], '/odom': [], '/cmd_vel': []}
        for k in range(20):
            ev = TriggerEvent(index=k, time=0.05 * k, reason='trigger', h_cbf=0.1 * k)
            ev.tracking_error = [0.001 * k, 0.0, -0.002 * k]
            cs = CriticState(event_index=k, weights=[float(k), 2.0 * k, -1.0])
            odom.pose.pose.position.y = 0.01 * k
            cmd = Twist()
            cmd.linear.x = 0.1 * k
            for pub, topic, msg in ((pub_events, '/wmr/events', ev),
                                    (pub_critic, '/wmr/critic', cs),
                                    (pub_odom, '/odom', odom), (pub_cmd, '/cmd_vel', cmd)):
                pub.publish(msg)
                sent[topic].append(deserialize_message(serialize_message(msg), type(msg)))
            executor.spin_once(timeout_sec=0.01)
        # A topic that appears while recording is discovered and recorded.
        pub_late = node.create_publisher(String, 'late', _qos())
        assert _spin_until(executor, lambda: pub_late.get_subscription_count() > 0, 20.0)
        for k in range(5):
            pub_late.publish(String(data=f'late {k}'))
        sent['/late'] = [String(data=f'late {k}') for k in range(5)]
        pub_ignored.publish(String(data='not recorded'))
        _spin_until(executor, lambda: False, 0.5)
        code, out, err = _stop(proc, signal.SIGTERM)
        assert code == 0, err
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        node.destroy_node()

    assert (bag / 'metadata.yaml').exists(), 'SIGTERM did not finalise the bag'
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert set(topics) == {'/odom', '/cmd_vel', '/plan', '/wmr/trajectory', '/wmr/events',
                           '/wmr/critic', '/late'}
    for name in ('/plan', '/wmr/trajectory'):
        assert topics[name]['message_count'] == 1
        assert (topics[name]['topic_metadata']['offered_qos_profiles'][0]['durability']
                == 'transient_local')
    assert (topics['/odom']['topic_metadata']['offered_qos_profiles'][0]['reliability']
            == 'best_effort')
    expected = dict(sent, **{'/plan': [path], '/wmr/trajectory': [traj]})
    classes = {'/wmr/events': TriggerEvent, '/wmr/critic': CriticState, '/odom': Odometry,
               '/cmd_vel': Twist, '/late': String, '/plan': Path, '/wmr/trajectory': Trajectory}

    got = {}
    with AnyReader([bag], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        for conn, _, raw in reader.messages():
            decoded = reader.deserialize(raw, conn.msgtype)      # strict CDR size check
            got.setdefault(conn.topic, []).append((decoded, deserialize_message(
                bytes(raw), classes[conn.topic])))
    for topic, messages in expected.items():
        assert [m for _, m in got[topic]] == messages, topic
    assert list(got['/wmr/trajectory'][0][0].x) == [0.0, 0.5]
    assert got['/wmr/trajectory'][0][0].status == 'latched before the recorder'
    assert [e.index for e, _ in got['/wmr/events']] == list(range(20))
    assert got['/late'][4][0].data == 'late 4'

    via_mcap = {}
    with open(bag / 'rec_0.mcap', 'rb') as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == 'ros2'
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            assert schema.encoding == 'ros2msg' and channel.message_encoding == 'cdr'
            via_mcap.setdefault(channel.topic, []).append(
                deserialize_message(message.data, classes[channel.topic]))
    assert via_mcap == {t: [m for _, m in v] for t, v in got.items()}


_PUBLISHER = r'''
import sys, time
import rclpy
from rclpy.qos import QoSProfile
from wmr_interfaces.msg import TriggerEvent
rclpy.init()
node = rclpy.create_node('bag_kill_publisher')
pub = node.create_publisher(TriggerEvent, 'wmr/events', QoSProfile(depth=100))
deadline = time.monotonic() + 20.0
while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
    time.sleep(0.02)
print('ready', flush=True)
for k in range(int(sys.argv[1])):
    pub.publish(TriggerEvent(index=k))
    time.sleep(0.01)
time.sleep(30)
'''


def _indices(bag):
    with AnyReader([bag], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        return [reader.deserialize(raw, c.msgtype).index for c, _, raw in reader.messages()]


def test_kill_9_of_the_recorder_then_recover(ros_domain, tmp_path):
    """What the recorder had flushed before a SIGKILL is recovered, in order, nothing lost.

    Real time because it is the recorder process under DDS traffic, killed from outside.
    Copies of the unfinished bag, recovered, show what is on disk while it records (polled:
    the flushes come at the flush interval of the recorder's own scheduling); the kill comes
    once one holds 100 messages, so the recovered bag must hold at least those. That a flush
    comes within the flush interval of a write is asserted on a virtual clock
    (test_bag_writer.py, test_kill_9_then_recover_...).
    """
    import shutil

    flush = 0.5
    bag = tmp_path / 'killed'
    recorder = _start_recorder(bag, 'wmr/events', '--flush-interval', str(flush),
                               '--discovery-period', '0.2')
    publisher = subprocess.Popen([sys.executable, '-c', _PUBLISHER, '100000'],
                                 stdout=subprocess.PIPE, text=True)
    flushed = []
    try:
        assert publisher.stdout.readline().strip() == 'ready'
        deadline = time.monotonic() + 60.0           # bounds a hang only
        for attempt in range(10 ** 6):
            assert time.monotonic() < deadline, f'on disk while recording: {len(flushed)}'
            time.sleep(0.2)
            if not list(bag.glob('*.mcap')):
                continue
            snapshot = tmp_path / f'snapshot{attempt}'
            shutil.copytree(bag, snapshot)
            recover(snapshot)
            flushed = _indices(snapshot)
            assert flushed == list(range(len(flushed)))   # a prefix, in order
            if len(flushed) >= 100:
                break
        recorder.kill()
        recorder.wait()
    finally:
        for proc in (recorder, publisher):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            for stream in (proc.stdout, proc.stderr):
                if stream is not None:
                    stream.close()
    assert recorder.returncode == -signal.SIGKILL
    assert not (bag / 'metadata.yaml').exists()
    report = recover(bag)
    assert report.recovered_files == ['killed_0.mcap']
    got = _indices(bag)
    # Every message sent up to the last one recovered, once, in order; at least what the
    # recorder had flushed before the kill.
    assert got == list(range(len(got))) and len(got) >= len(flushed) >= 100


def test_record_rejects_an_existing_bag_and_no_topics(tmp_path):
    (tmp_path / 'bag').mkdir()
    (tmp_path / 'bag' / 'x').write_text('x')
    env = dict(os.environ)
    result = subprocess.run([sys.executable, str(BAG_PY), 'record', '-o', str(tmp_path / 'bag'),
                             'odom', '--duration', '0.1'], capture_output=True, text=True,
                            env=env, timeout=60)
    assert result.returncode == 2 and 'not empty' in result.stderr
    result = subprocess.run([sys.executable, str(BAG_PY), 'record', '-o', str(tmp_path / 'b2')],
                            capture_output=True, text=True, env=env, timeout=60)
    assert result.returncode == 2 and '--all' in result.stderr


def test_every_subcommand_has_help(capsys, bag_main):
    # As a command once; the parser of every subcommand in-process (bag.py's main()).
    result = subprocess.run([sys.executable, str(BAG_PY), 'record', '--help'],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and 'bag.py record' in result.stdout
    for command in ('record', 'info', 'play', 'plot', 'recover'):
        assert bag_main([command, '--help']) == 0
        assert f'bag.py {command}' in capsys.readouterr().out


def test_full_disk_stops_the_recorder_with_a_clear_error(rclpy_context, tmp_path):
    """A file size limit (EFBIG, as a full disk gives ENOSPC) ends the recording cleanly."""
    import resource

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    limit = 64 * 1024

    def small_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    node = rclpy.create_node('bag_test_full_disk', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    bag = tmp_path / 'full'
    proc = subprocess.Popen([sys.executable, str(BAG_PY), 'record', '-o', str(bag),
                             'wmr/events', '--flush-interval', '0.1'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=small_files)
    try:
        pub = node.create_publisher(TriggerEvent, 'wmr/events', _qos())
        assert _spin_until(executor, lambda: pub.get_subscription_count() > 0, 20.0)
        sent = 0
        deadline = time.monotonic() + 20.0
        while proc.poll() is None and time.monotonic() < deadline:
            pub.publish(TriggerEvent(index=sent, reason='x' * 200))
            sent += 1
            executor.spin_once(timeout_sec=0.002)
        code, _, err = _stop(proc, signal.SIGTERM)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        node.destroy_node()
    assert code == 1, err
    assert 'File too large' in err and 'full_0.mcap' in err and 'recover' in err
    assert not (bag / 'metadata.yaml').exists()
    report = recover(bag)
    # Most of what fitted under the limit was flushed and is recovered, in order.
    with AnyReader([bag], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        got = [reader.deserialize(raw, c.msgtype).index for c, _, raw in reader.messages()]
    assert report.messages == len(got) > 100
    assert got == list(range(len(got)))
