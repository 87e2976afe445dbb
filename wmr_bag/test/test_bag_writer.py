"""BagWriter, recover and BagReader without a ROS graph (rclpy only for serialisation)."""

import os
import pathlib
import signal
import subprocess
import sys
import warnings

from geometry_msgs.msg import Twist
from mcap.reader import make_reader
from nav_msgs.msg import Odometry
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores
import yaml

from wmr_bag import msgdefs
from wmr_bag.errors import BagReadError, BagWriteError, MessageDefinitionError
from wmr_bag.reader import BagReader, BagWarning
from wmr_bag.recover import recover
from wmr_bag.writer import BagWriter
from wmr_interfaces.msg import CircleObstacle, CriticState, Trajectory, TriggerEvent

LATCHED = [{'history': 'keep_last', 'depth': 1, 'reliability': 'reliable',
            'durability': 'transient_local'}]


def _messages():
    """(topic, type, message, log time) of several types, the project's own included."""
    out = []
    for k in range(5):
        ev = TriggerEvent(index=k, time=0.1 * k, reason='trigger', h_cbf=0.3 - 0.01 * k)
        ev.tracking_error = [0.01 * k, -0.02, 0.003]
        out.append(('/wmr/events', 'wmr_interfaces/msg/TriggerEvent', ev, 10**9 + k * 10**8))
    traj = Trajectory(t=[0.0, 0.5, 1.0], x=[0.0, 0.25, 0.5], y=[0.0, 0.0, 0.0],
                      theta=[0.0, 0.0, 0.0], v=[0.5, 0.5], omega=[0.0, 0.0],
                      obstacles=[CircleObstacle(x=5.0, y=0.1, radius=0.5)], robot_radius=0.2,
                      margin=0.1, status='ok', success=True)
    out.append(('/wmr/trajectory', 'wmr_interfaces/msg/Trajectory', traj, 10**9))
    out.append(('/wmr/trajectory_empty', 'wmr_interfaces/msg/Trajectory', Trajectory(),
                10**9 + 1))
    out.append(('/wmr/critic', 'wmr_interfaces/msg/CriticState',
                CriticState(event_index=3, weights=[1.0, 2.0, 3.0]), 10**9 + 3 * 10**8))
    odom = Odometry()
    odom.header.frame_id = 'odom'
    odom.pose.pose.position.x = 1.5
    odom.pose.covariance[0] = 0.01
    out.append(('/odom', 'nav_msgs/msg/Odometry', odom, 10**9 + 2 * 10**8))
    out.append(('/cmd_vel', 'geometry_msgs/msg/Twist', Twist(), 10**9 + 4 * 10**8))
    return out


def _write(path, items, **kwargs):
    with BagWriter(path, **kwargs) as writer:
        for topic, msgtype, _, _ in items:
            writer.add_topic(topic, msgtype, LATCHED if 'trajectory' in topic else None)
        for topic, _, msg, stamp in items:
            writer.write(topic, serialize_message(msg), stamp)
    return path


def test_full_text_embeds_every_dependency_once():
    text = msgdefs.full_text('wmr_interfaces/msg/Trajectory')
    headers = [line for line in text.splitlines() if line.startswith('MSG: ')]
    assert headers == ['MSG: std_msgs/Header', 'MSG: builtin_interfaces/Time',
                       'MSG: wmr_interfaces/CircleObstacle']
    assert text.count('=' * 80 + '\nMSG: ') == 3
    assert text.startswith(msgdefs.message_text('wmr_interfaces/msg/Trajectory'))
    odom = msgdefs.full_text('nav_msgs/Odometry')
    names = [line[5:] for line in odom.splitlines() if line.startswith('MSG: ')]
    assert len(names) == len(set(names))
    assert {'geometry_msgs/Pose', 'geometry_msgs/Point', 'std_msgs/Header'} <= set(names)


def test_unknown_type_is_a_clear_error():
    with pytest.raises(MessageDefinitionError, match='no_such_pkg'):
        msgdefs.full_text('no_such_pkg/msg/Thing')
    with pytest.raises(MessageDefinitionError, match='not of the form'):
        msgdefs.full_text('Thing')


def test_metadata_is_rosbag2_v9(tmp_path):
    items = _messages()
    bag = _write(tmp_path / 'run', items)
    assert sorted(os.listdir(bag)) == ['metadata.yaml', 'run_0.mcap']
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['ros_distro'] == 'jazzy'
    assert info['relative_file_paths'] == ['run_0.mcap']
    assert info['message_count'] == len(items)
    stamps = [s for *_, s in items]
    assert info['starting_time']['nanoseconds_since_epoch'] == min(stamps)
    assert info['duration']['nanoseconds'] == max(stamps) - min(stamps)
    assert info['files'][0]['message_count'] == len(items)
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert topics['/wmr/events']['message_count'] == 5
    traj = topics['/wmr/trajectory']['topic_metadata']
    assert traj['type'] == 'wmr_interfaces/msg/Trajectory'
    assert traj['offered_qos_profiles'][0]['durability'] == 'transient_local'
    assert traj['type_description_hash'].startswith('RIHS01_')


def test_round_trip_rosbags_and_mcap(tmp_path):
    items = _messages()
    bag = _write(tmp_path / 'run', items)
    by_topic = {}
    for topic, msgtype, msg, stamp in items:
        by_topic.setdefault(topic, []).append((msgtype, msg, stamp))

    # rosbags, with an empty type store: types come from the bag's embedded definitions.
    seen = {}
    with AnyReader([bag], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        for conn, stamp, raw in reader.messages():
            decoded = reader.deserialize(raw, conn.msgtype)
            seen.setdefault(conn.topic, []).append((stamp, decoded, bytes(raw)))
    assert qos['/wmr/trajectory'][0].durability.name == 'TRANSIENT_LOCAL'
    assert set(seen) == set(by_topic)
    for topic, expected in by_topic.items():
        assert [s for _, _, s in expected] == [s for s, _, _ in seen[topic]]
        for (msgtype, msg, _), (_, decoded, raw) in zip(expected, seen[topic]):
            # The payload decodes to the very message that was written, with rclpy too.
            assert deserialize_message(raw, type(msg)) == msg
    ev = seen['/wmr/events'][2][1]
    assert (ev.index, ev.reason, list(ev.tracking_error)) == (2, 'trigger', [0.02, -0.02, 0.003])
    traj = seen['/wmr/trajectory'][0][1]
    assert list(traj.x) == [0.0, 0.25, 0.5] and traj.obstacles[0].radius == 0.5

    # mcap library: ros2 profile, cdr channels, ros2msg schemas, summary present.
    with open(bag / 'run_0.mcap', 'rb') as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary.statistics.message_count == len(items)
        for channel in summary.channels.values():
            assert channel.message_encoding == 'cdr'
            assert 'offered_qos_profiles' in channel.metadata
            schema = summary.schemas[channel.schema_id]
            assert schema.encoding == 'ros2msg'
            assert schema.data.decode() == msgdefs.full_text(schema.name)
        got = [(c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages()]
    for topic, msgtype, msg, stamp in items:
        assert any(t == topic and s == stamp and deserialize_message(d, type(msg)) == msg
                   for t, s, d in got), topic


def test_split_by_size_and_duration(tmp_path):
    odom = serialize_message(Odometry())
    with BagWriter(tmp_path / 'size', max_bag_size=20_000) as writer:
        writer.add_topic('/odom', 'nav_msgs/msg/Odometry')
        for k in range(200):
            writer.write('/odom', odom, 10**9 + k * 10**7)
    files = sorted(os.listdir(tmp_path / 'size'))
    assert len(files) > 3 and 'size_0.mcap' in files and 'size_1.mcap' in files
    for name in files:
        if name.endswith('.mcap'):
            assert os.path.getsize(tmp_path / 'size' / name) < 20_000 + 4000
    with BagWriter(tmp_path / 'dur', max_bag_duration=0.5) as writer:
        writer.add_topic('/odom', 'nav_msgs/msg/Odometry')
        for k in range(200):                       # 2 s at 100 Hz
            writer.write('/odom', odom, 10**9 + k * 10**7)
    info = yaml.safe_load((tmp_path / 'dur' / 'metadata.yaml').read_text())
    files = info['rosbag2_bagfile_information']['files']
    assert [f['path'] for f in files] == [f'dur_{i}.mcap' for i in range(4)]
    assert [f['message_count'] for f in files] == [50, 50, 50, 50]
    for bag in ('size', 'dur'):
        with AnyReader([tmp_path / bag], default_typestore=get_typestore(Stores.EMPTY)) as r:
            stamps = [s for _, s, _ in r.messages()]
        assert stamps == [10**9 + k * 10**7 for k in range(200)], bag


def test_existing_directory_and_bad_arguments(tmp_path):
    (tmp_path / 'full').mkdir()
    (tmp_path / 'full' / 'x').write_text('x')
    with pytest.raises(BagWriteError, match='not empty'):
        BagWriter(tmp_path / 'full')
    (tmp_path / 'empty').mkdir()
    BagWriter(tmp_path / 'empty').close()                    # an empty directory is fine
    with pytest.raises(ValueError, match='flush_interval'):
        BagWriter(tmp_path / 'a', flush_interval=0.0)
    with BagWriter(tmp_path / 'b') as writer:
        writer.add_topic('/e', 'wmr_interfaces/msg/TriggerEvent')
        with pytest.raises(ValueError, match='/nope'):
            writer.write('/nope', b'', 0)
        with pytest.raises(ValueError, match='TriggerEvent'):
            writer.add_topic('/e', 'std_msgs/msg/String')


def test_disk_full_raises_and_keeps_what_was_flushed(tmp_path, monkeypatch):
    """Writes go to /dev/full after the header: ENOSPC becomes a BagWriteError naming the file.

    With a real file the first part is flushed; then the file system "fills up".
    """
    data = serialize_message(TriggerEvent(index=1))
    writer = BagWriter(tmp_path / 'bag', flush_interval=1e6, flush_thread=False)
    writer.add_topic('/e', 'wmr_interfaces/msg/TriggerEvent')
    for k in range(10):
        writer.write('/e', data, 10**9 + k)
    writer.flush()
    real = writer._files[-1].stream
    full = open('/dev/full', 'wb', buffering=0)
    monkeypatch.setattr(writer._files[-1], 'stream', _Tee(real, full))
    writer._files[-1].mcap._Writer__stream = writer._files[-1].stream
    with pytest.raises(BagWriteError) as err:
        for k in range(10, 20):
            writer.write('/e', data, 10**9 + k)
        writer.flush()
    assert 'bag_0.mcap' in str(err.value) and err.value.errno == 28
    with pytest.raises(BagWriteError):                     # stays failed
        writer.write('/e', data, 10**9 + 99)
    with pytest.raises(BagWriteError, match='recover'):
        writer.close()
    full.close()
    report = recover(tmp_path / 'bag')
    assert report.messages == 10
    with AnyReader([tmp_path / 'bag'], default_typestore=get_typestore(Stores.EMPTY)) as r:
        assert len(list(r.messages())) == 10


class _Tee:
    """A stream whose writes fail like a full disk (writes go to /dev/full)."""

    def __init__(self, real, full):
        self.real, self.full = real, full

    def write(self, data):
        return self.full.write(data)

    def flush(self):
        self.full.flush()

    def tell(self):
        return self.real.tell()

    def close(self):
        self.real.close()

    @property
    def closed(self):
        return self.real.closed


def test_read_only_target_is_a_clear_error(tmp_path, monkeypatch):
    def refuse(path):
        raise PermissionError(13, 'Read-only file system', str(path))
    monkeypatch.setattr(BagWriter, '_open_stream', staticmethod(refuse))
    with pytest.raises(BagWriteError, match='Read-only file system') as err:
        BagWriter(tmp_path / 'ro')
    assert str(tmp_path / 'ro') in str(err.value)


# The writer on a virtual clock (wmr_bag.writer's ``time`` replaced): a message every 5 ms of
# it, then the process kills itself with SIGKILL. Which messages were flushed by then is
# decided by the writer's flush rule alone, not by how the machine scheduled the process.
_KILL_SCRIPT = r'''
import os, signal, sys, types
from rclpy.serialization import serialize_message
from wmr_interfaces.msg import TriggerEvent
import wmr_bag.writer
clock = [1000.0]
wmr_bag.writer.time = types.SimpleNamespace(monotonic=lambda: clock[0])
w = wmr_bag.writer.BagWriter(sys.argv[1], flush_interval=float(sys.argv[2]))
w.add_topic('/e', 'wmr_interfaces/msg/TriggerEvent')
for k in range(int(sys.argv[3])):
    clock[0] += 0.005
    stamp = int(round(clock[0] * 1e9))
    w.write('/e', serialize_message(TriggerEvent(index=k)), stamp)
    print(k, stamp, flush=True)
print('KILL', int(round(clock[0] * 1e9)), flush=True)
os.kill(os.getpid(), signal.SIGKILL)
'''


def test_kill_9_then_recover_keeps_all_older_than_flush_interval(tmp_path):
    flush = 0.3
    bag = tmp_path / 'killed'
    proc = subprocess.Popen([sys.executable, '-c', _KILL_SCRIPT, str(bag), str(flush), '300'],
                            stdout=subprocess.PIPE, text=True)
    try:
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL, out
    *rows, kill = [line.split() for line in out.splitlines()]
    written = [(int(k), int(stamp)) for k, stamp in rows]
    assert kill[0] == 'KILL'
    kill_time = int(kill[1])
    assert len(written) >= 300, 'writer subprocess did not run'
    assert not (bag / 'metadata.yaml').exists()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        partial = BagReader(bag)
        assert not partial.finalised
    assert any('recover' in str(w.message) for w in caught)
    report = recover(bag)
    assert report.recovered_files == ['killed_0.mcap']
    got = {}
    with AnyReader([bag], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        for conn, stamp, raw in reader.messages():
            got[reader.deserialize(raw, conn.msgtype).index] = stamp
    # Flushed at the first write at least flush_interval after the last flush (one write
    # period, 5 ms, late at most): everything older than that at the kill is on disk.
    older = [k for k, stamp in written if stamp < kill_time - int(flush * 1e9) - 5 * 10**6]
    assert len(older) >= 300 - (flush + 0.005) / 0.005 - 1, len(older)
    missing = [k for k in older if k not in got]
    assert not missing, f'{len(missing)} messages older than the flush interval were lost'
    assert all(got[k] == stamp for k, stamp in written if k in got)


def test_truncated_file_gives_readable_prefix(tmp_path):
    data = serialize_message(TriggerEvent(index=7))
    with BagWriter(tmp_path / 'bag', chunk_size=2000) as writer:
        writer.add_topic('/e', 'wmr_interfaces/msg/TriggerEvent')
        for k in range(300):
            writer.write('/e', data, 10**9 + k)
    path = tmp_path / 'bag' / 'bag_0.mcap'
    whole = path.read_bytes()
    counts = []
    for cut in (len(whole) - 5, len(whole) // 2, len(whole) // 3, 200, 20):
        path.write_bytes(whole[:cut])
        problems = []
        reader = BagReader(tmp_path / 'bag', on_problem=problems.append)
        stamps = [m.log_time for m in reader.messages()]
        assert problems, cut
        assert stamps == [10**9 + k for k in range(len(stamps))], cut   # an intact prefix
        counts.append(len(stamps))
    assert counts[0] == 300 and 0 < counts[2] < counts[1] < 300 and counts[-1] == 0
    path.write_bytes(b'garbage' * 10)
    problems = []
    assert list(BagReader(tmp_path / 'bag', on_problem=problems.append).messages()) == []
    assert any('not an MCAP file' in p for p in problems)
    with pytest.raises(BagReadError, match='does not exist'):
        BagReader(tmp_path / 'nope')


def test_corrupted_chunk_is_skipped_with_a_warning(tmp_path):
    data = serialize_message(TriggerEvent(index=7))
    with BagWriter(tmp_path / 'bag', chunk_size=2000) as writer:
        writer.add_topic('/e', 'wmr_interfaces/msg/TriggerEvent')
        for k in range(300):
            writer.write('/e', data, 10**9 + k)
    path = tmp_path / 'bag' / 'bag_0.mcap'
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF                              # one flipped byte mid-file
    path.write_bytes(bytes(raw))
    with pytest.warns(BagWarning):
        stamps = [m.log_time for m in BagReader(tmp_path / 'bag').messages()]
    assert 200 < len(stamps) < 300


def test_unknown_type_is_skipped_with_a_warning(tmp_path):
    with BagWriter(tmp_path / 'bag') as writer:
        writer.add_topic('/odd', 'other_pkg/msg/Odd', definition='float64 x\nbad line here!\n')
        writer.add_topic('/e', 'wmr_interfaces/msg/TriggerEvent')
        writer.write('/odd', b'\x00\x01\x00\x00' + bytes(8), 10**9)
        writer.write('/e', serialize_message(TriggerEvent(index=4)), 10**9 + 1)
    problems = []
    reader = BagReader(tmp_path / 'bag', on_problem=problems.append)
    decoded = list(reader.decoded())
    assert [m.topic for m, _ in decoded] == ['/e'] and decoded[0][1].index == 4
    assert any('other_pkg/msg/Odd' in p for p in problems)


def test_exact_cdr_trims_serialize_message_padding(tmp_path):
    padded = serialize_message(Trajectory())
    _write(tmp_path / 'bag', [('/t', 'wmr_interfaces/msg/Trajectory', Trajectory(), 1)])
    stored = [m.data for m in BagReader(tmp_path / 'bag').messages()][0]
    assert len(stored) < len(padded)                       # rmw_serialize over-estimates
    assert deserialize_message(stored, Trajectory) == Trajectory()
    assert pathlib.Path(tmp_path / 'bag' / 'metadata.yaml').exists()
