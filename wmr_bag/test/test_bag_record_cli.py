"""bag.py record's Jazzy options: --topics and positional, regex search, QoS overrides, -b/-d."""

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

from mcap.reader import make_reader
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import get_typestore, Stores
from std_msgs.msg import String
import yaml

from wmr_bag.reader import BagReader
from wmr_bag.recorder import load_qos_overrides, Recorder

BAG_PY = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'bag.py'


def _spin_until(executor, predicate, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        executor.spin_once(timeout_sec=0.02)
    return predicate()


class _FakeWriter:
    def __init__(self):
        self.topics = {}

    def add_topic(self, name, msgtype, offered):
        self.topics[name] = msgtype


def test_selection_is_jazzys_search_and_exclude(rclpy_context):
    import rclpy
    node = rclpy.create_node('sel', namespace='/robot1', context=rclpy_context)
    try:
        rec = Recorder(node, _FakeWriter(), topics=['odom', '/_hidden/x'], regex='wmr/e',
                       exclude='critic$')
        assert rec.selected('/robot1/odom')               # relative name, resolved
        assert not rec.selected('/odom')
        assert rec.selected('/robot1/wmr/events')         # found, not a whole-name match
        assert rec.selected('/robot2/wmr/events_extra')
        assert not rec.selected('/robot1/wmr/critic')     # excluded although listed by regex
        assert rec.selected('/_hidden/x')                 # hidden, but listed by name
        assert not rec.selected('/_hidden/wmr/events')    # hidden: not by regex
        rec.close()
        anchored = Recorder(node, _FakeWriter(), regex='^/odom$', all_topics=False)
        assert anchored.selected('/odom') and not anchored.selected('/robot1/odom')
        anchored.close()
        every = Recorder(node, _FakeWriter(), all_topics=True, exclude='^/rosout')
        assert every.selected('/a/b') and not every.selected('/rosout')
        assert not every.selected('/a/_b')
        every.close()
    finally:
        node.destroy_node()


def test_qos_overrides_file(tmp_path):
    path = tmp_path / 'qos.yaml'
    path.write_text('/odom:\n  reliability: best_effort\n  depth: 3\n'
                    'plan: {durability: transient_local, history: keep_last, depth: 1}\n')
    got = load_qos_overrides(str(path))
    assert got['/odom']['reliability'] == 'best_effort' and got['/odom']['depth'] == 3
    assert got['plan']['durability'] == 'transient_local'
    path.write_text('- just a list\n')
    with pytest.raises(ValueError, match='must map topic names'):
        load_qos_overrides(str(path))


def _record(bag, *args):
    # The form: ``bag.py record --topics /a /b -o DIR`` (options after the topics).
    return subprocess.Popen([sys.executable, str(BAG_PY), 'record', *args, '-o', str(bag),
                             '--discovery-period', '0.1'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_topics_option_positional_form_overrides_and_split(rclpy_context, tmp_path):
    """--topics /a /b and the positional form record the same; -d splits; all readers agree."""
    import rclpy
    from rclpy.duration import Duration
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import ReliabilityPolicy
    node = rclpy.create_node('cli_publishers', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    pubs = {name: node.create_publisher(String, name, 50) for name in ('/a', '/b', '/c')}
    qos_file = tmp_path / 'qos.yaml'
    qos_file.write_text('/a: {reliability: best_effort, depth: 7}\n')
    procs = {
        'opt': _record(tmp_path / 'opt', '-d', '1', '--qos-profile-overrides-path',
                       str(qos_file), '--topics', '/a', '/b'),
        'pos': _record(tmp_path / 'pos', '/a', '/b', '-x', '^/c$'),
    }
    try:
        assert _spin_until(executor, lambda: all(
            pubs[t].get_subscription_count() == 2 for t in ('/a', '/b')), 30.0), \
            'recorders did not subscribe'
        assert pubs['/c'].get_subscription_count() == 0
        subs = node.get_subscriptions_info_by_topic('/a')
        assert sorted(s.qos_profile.reliability for s in subs) == sorted(
            [ReliabilityPolicy.BEST_EFFORT, ReliabilityPolicy.RELIABLE])
        for k in range(30):                                  # 3 s at 10 Hz
            for name, pub in pubs.items():
                pub.publish(String(data=f'{name} {k}'))
            _spin_until(executor, lambda: False, 0.1)
        # Every sample in the reliable readers once acknowledged (the best-effort reader of
        # /a got it in the same writes); the recorders drain their readers on SIGINT.
        for pub in pubs.values():
            assert pub.wait_for_all_acked(Duration(seconds=30.0))
    finally:
        results = {}
        for key, proc in procs.items():
            proc.send_signal(signal.SIGINT)
            results[key] = proc.communicate(timeout=30)
            results[key] = (proc.returncode, *results[key])
    for key, (code, _, err) in results.items():
        assert code == 0, err
    assert 'deprecated' in results['pos'][2]
    sent = {f'/a {k}' for k in range(30)} | {f'/b {k}' for k in range(30)}
    for key in ('opt', 'pos'):
        reader = BagReader(tmp_path / key)
        assert sorted(reader.topics) == ['/a', '/b']
        got = {reader.decode(m).data for m in reader.messages()}
        assert got == sent, key
    # -d 1 over about 3 s: several files, listed in metadata.yaml as rosbag2 does.
    info = yaml.safe_load((tmp_path / 'opt' / 'metadata.yaml').read_text())
    info = info['rosbag2_bagfile_information']
    names = [f'opt_{i}.mcap' for i in range(len(info['files']))]
    assert info['relative_file_paths'] == names
    assert [f['path'] for f in info['files']] == names
    assert sum(f['message_count'] for f in info['files']) == info['message_count'] == 60
    log_times = []
    for name in names:
        with open(tmp_path / 'opt' / name, 'rb') as stream:
            log_times.append([m.log_time for _, _, m in make_reader(stream).iter_messages(
                log_time_order=False)])
    assert sum(map(len, log_times)) == 60
    # The files are where the split rule puts them on the log times (the recorder's clock
    # when it took each message; how they spread is this machine's scheduling): a new file
    # at the first message 1 s or more after the current file's first.
    expected, start = [], None
    for t in [t for times in log_times for t in times]:
        if start is None or t - start >= 1_000_000_000:
            expected.append([])
            start = t
        expected[-1].append(t)
    assert log_times == expected
    # The 30 rounds take 3 s or more: their log times span 1 s and more unless the recorder
    # was not scheduled for 2 s of it.
    assert len(names) >= 2
    with AnyReader([tmp_path / 'opt'], default_typestore=get_typestore(Stores.EMPTY)) as r:
        got = {r.deserialize(raw, c.msgtype).data for c, _, raw in r.messages()}
    assert got == sent
    out = subprocess.run([sys.executable, str(BAG_PY), 'info', str(tmp_path / 'opt'), '--json'],
                         capture_output=True, text=True, timeout=60, check=True)
    facts = json.loads(out.stdout)
    assert facts['files'] == names and facts['message_count'] == 60


def test_bad_record_input_is_exit_2(tmp_path):
    (tmp_path / 'full').mkdir()
    (tmp_path / 'full' / 'x').write_text('x')
    cases = [
        (['-o', str(tmp_path / 'full'), '/a', '--duration', '0.1'], 'not empty'),
        (['-o', str(tmp_path / 'r'), '-e', '(unclosed'], 'not a regular expression'),
        (['-o', str(tmp_path / 'q'), '/a', '--qos-profile-overrides-path',
          str(tmp_path / 'missing.yaml')], 'missing.yaml'),
        (['-o', str(tmp_path / 'b'), '/a', '-b', '-5'], '--max-bag-size'),
        (['-o', str(tmp_path / 'n')], '--topics'),
    ]
    for args, text in cases:
        result = subprocess.run([sys.executable, str(BAG_PY), 'record', *args],
                                capture_output=True, text=True, timeout=60,
                                env=dict(os.environ))
        assert result.returncode == 2 and text in result.stderr, (args, result.stderr)
        assert len(result.stderr.strip().splitlines()) == 1, result.stderr
