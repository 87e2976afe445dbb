"""bag.py play: --ros-args -r __ns:=, --start-paused with ~/resume, exit codes of bad input."""

import pathlib
import signal
import subprocess
import sys
import time

from rclpy.serialization import serialize_message
from std_msgs.msg import String

from wmr_bag.player import output_name
from wmr_bag.writer import BagWriter

BAG_PY = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'bag.py'
T0 = 1_000_000_000_000


def _bag(path, count=10, period=0.02, **kwargs):
    with BagWriter(path, **kwargs) as writer:
        for topic in ('/odom', '/clock_like', '/robot9/x'):
            writer.add_topic(topic, 'std_msgs/msg/String')
        for k in range(count):
            for topic in ('/odom', '/clock_like', '/robot9/x'):
                writer.write(topic, serialize_message(String(data=f'{topic} {k}')),
                             T0 + int(k * period * 1e9))
    return path


def test_output_names():
    assert output_name('/odom', '/') == '/odom'
    assert output_name('/odom', '/robot1') == 'odom'
    assert output_name('/robot9/x', '/robot1') == 'robot9/x'
    assert output_name('/clock', '/robot1') == '/clock'


class _Listener:
    def __init__(self, context, topics):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.node = rclpy.create_node('play_cli_listener', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.got = {t: [] for t in topics}
        self.published = {t: [] for t in topics}    # DDS source stamps [ns, system clock]
        for topic in topics:
            self.node.create_subscription(String, topic,
                                          lambda m, info, t=topic: self._on(t, m, info), 50)

    def _on(self, topic, msg, info):
        self.got[topic].append((time.monotonic(), msg.data))
        self.published[topic].append(info['source_timestamp'])

    def spin(self, seconds, until=lambda: False):
        end = time.monotonic() + seconds
        while time.monotonic() < end and not until():
            self.executor.spin_once(timeout_sec=0.01)

    def close(self):
        self.node.destroy_node()


def _play(bag, *args):
    return subprocess.Popen([sys.executable, str(BAG_PY), 'play', str(bag), *args],
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_namespace_re_resolves_recorded_names(rclpy_context, tmp_path):
    bag = _bag(tmp_path / 'bag')
    listener = _Listener(rclpy_context, ['/robot1/odom', '/odom', '/robot1/robot9/x'])
    proc = _play(bag, '--topics', '/odom', '/robot9/x', '--wait-for-subscribers', '20',
                 '--ros-args', '-r', '__ns:=/robot1')
    try:
        listener.spin(40.0, until=lambda: len(listener.got['/robot1/odom']) == 10
                      and len(listener.got['/robot1/robot9/x']) == 10)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        listener.close()
    assert proc.returncode == 0, err
    assert [d for _, d in listener.got['/robot1/odom']] == [f'/odom {k}' for k in range(10)]
    assert len(listener.got['/robot1/robot9/x']) == 10
    assert listener.got['/odom'] == []


def test_start_paused_waits_for_the_resume_service(rclpy_context, tmp_path):
    from std_srvs.srv import Trigger
    bag = _bag(tmp_path / 'bag')
    listener = _Listener(rclpy_context, ['/odom'])
    client = listener.node.create_client(Trigger, '/wmr_bag_player/resume')
    # The resume service comes up once the player's publisher has matched this listener.
    proc = _play(bag, '--topics', '/odom', '-p', '--wait-for-subscribers', '20')
    try:
        assert client.wait_for_service(timeout_sec=30.0), proc.stderr
        # Paused: nothing is published before the resume. Judged on the publication stamps
        # (the player's clock, this machine's), not on what arrives in a waiting time.
        resumed_ns = time.time_ns()
        future = client.call_async(Trigger.Request())
        listener.spin(10.0, until=future.done)
        assert future.done() and future.result().success
        listener.spin(20.0, until=lambda: len(listener.got['/odom']) == 10)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        listener.close()
    assert proc.returncode == 0, err
    assert 'paused' in err and '/wmr_bag_player/resume' in err
    assert [d for _, d in listener.got['/odom']] == [f'/odom {k}' for k in range(10)]
    assert min(listener.published['/odom']) > resumed_ns, 'published before the resume'


def test_bad_play_input_is_exit_2_with_one_line(tmp_path):
    bag = _bag(tmp_path / 'bag')                  # lasts 0.18 s
    cases = [
        ([str(bag), '--start-offset', '5'], 'past the end'),
        ([str(tmp_path / 'missing')], 'does not exist'),
        ([str(bag), '--topics', '/nope'], '/nope'),
        ([str(bag), '--remap', 'a=b'], "'old:=new'"),
        ([str(bag), '--rate', '0'], '--rate'),
    ]
    for args, text in cases:
        result = subprocess.run([sys.executable, str(BAG_PY), 'play', *args],
                                capture_output=True, text=True, timeout=60)
        assert result.returncode == 2 and text in result.stderr, (args, result.stderr)
        assert len(result.stderr.strip().splitlines()) == 1, result.stderr


def test_split_bag_plays_whole_and_sigint_is_130(rclpy_context, tmp_path):
    bag = _bag(tmp_path / 'split', count=40, period=0.05, max_bag_duration=0.5)
    assert len(list(bag.glob('split_*.mcap'))) == 4
    listener = _Listener(rclpy_context, ['/odom'])
    proc = _play(bag, '--topics', '/odom', '--wait-for-subscribers', '20')
    try:
        listener.spin(40.0, until=lambda: len(listener.got['/odom']) == 40)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        listener.close()
    assert proc.returncode == 0, err
    assert [d for _, d in listener.got['/odom']] == [f'/odom {k}' for k in range(40)]
    # SIGINT while the replay waits for its second message (30 s later): once the first has
    # arrived, the player is in its replay loop whatever the machine's load.
    long_bag = _bag(tmp_path / 'long', count=3, period=30.0)
    listener = _Listener(rclpy_context, ['/odom'])
    proc = _play(long_bag, '--topics', '/odom', '--wait-for-subscribers', '60')
    try:
        listener.spin(60.0, until=lambda: listener.got['/odom'])
        assert [d for _, d in listener.got['/odom']] == ['/odom 0']
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        listener.close()
    assert proc.returncode == 130, err
