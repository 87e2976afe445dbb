"""The player: timing at rate 1 and 2, latched topics for late joiners, offset, remap, /clock."""

import pathlib
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from wmr_bag.player import parse_remaps, Player, progress_text
from wmr_bag.reader import BagReader
from wmr_bag.writer import BagWriter
from wmr_interfaces.msg import Trajectory, TriggerEvent

BAG_PY = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'bag.py'
# Irregular gaps [s] between consecutive messages of the timed topic.
GAPS = [0.05, 0.2, 0.1, 0.03, 0.25, 0.12, 0.08, 0.15]
T0 = 1_000_000_000_000
LATCHED = [{'history': 'keep_last', 'depth': 1, 'reliability': 'reliable',
            'durability': 'transient_local'}]


def _bag(path, tick_period=0.05, tick_count=30):
    with BagWriter(path) as writer:
        writer.add_topic('/timed', 'wmr_interfaces/msg/TriggerEvent')
        writer.add_topic('/latched', 'wmr_interfaces/msg/Trajectory', LATCHED)
        writer.add_topic('/tick', 'std_msgs/msg/String')
        writer.write('/latched', serialize_message(Trajectory(status='latched')), T0)
        stamp = T0
        for k, gap in enumerate([0.0] + GAPS):
            stamp += int(gap * 1e9)
            writer.write('/timed', serialize_message(TriggerEvent(index=k)), stamp)
        for k in range(tick_count):
            writer.write('/tick', serialize_message(String(data=str(k))),
                         T0 + int(k * tick_period * 1e9))
    return path


class _Harness:
    """A player node driven in a thread, and a listener node spun by the test."""

    def __init__(self, context):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.player_node = rclpy.create_node('bag_test_player', context=context)
        self.node = rclpy.create_node('bag_test_listener', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.received = {}
        self.sent = {}
        self.thread = None
        self.stats = None

    def listen(self, topic, msg_type, qos):
        log = self.received.setdefault(topic, [])
        sent = self.sent.setdefault(topic, [])

        def callback(msg, info):
            log.append((time.monotonic(), msg))
            sent.append(info['source_timestamp'] * 1e-9)       # DDS stamp at publication
        return self.node.create_subscription(msg_type, topic, callback, qos)

    def start(self, player, publisher_names, timeout=20.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(player.publishers[n].get_subscription_count() for n in publisher_names):
                break
            self.executor.spin_once(timeout_sec=0.02)
        else:
            raise AssertionError('listener never matched the player')
        self.thread = threading.Thread(target=lambda: setattr(self, 'stats', player.play()))
        self.thread.start()

    def spin(self, seconds=None, until=None):
        deadline = time.monotonic() + (seconds if seconds is not None else 30.0)
        while time.monotonic() < deadline:
            if until is not None and until():
                return
            self.executor.spin_once(timeout_sec=0.002)

    def close(self):
        if self.thread is not None:
            self.thread.join(timeout=30.0)
        self.player_node.destroy_node()
        self.node.destroy_node()


def _reliable(depth=50, latched=False):
    from rclpy.qos import DurabilityPolicy, QoSProfile
    return QoSProfile(depth=depth, durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                               else DurabilityPolicy.VOLATILE))


def _replay_and_listen(context, bag, rate):
    harness = _Harness(context)
    proc = subprocess.Popen([sys.executable, str(BAG_PY), 'play', str(bag), '--topics',
                             '/timed', '--rate', str(rate), '--wait-for-subscribers', '20'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        harness.listen('/timed', TriggerEvent, _reliable())
        harness.spin(30.0, until=lambda: len(harness.received['/timed']) == len(GAPS) + 1)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        harness.close()
    assert proc.returncode == 0, err
    assert f'published {len(GAPS) + 1} messages' in err
    got = harness.received['/timed']
    assert [m.index for _, m in got] == list(range(len(GAPS) + 1))
    return np.array(harness.sent['/timed']), np.array([t for t, _ in got])


def _timing_problem(sent, arrived, rate):
    """Return why the replay timing is off ('' when the gaps are kept)."""
    expected = np.array(GAPS) / rate
    published = np.diff(sent)
    error = np.abs(published - expected)
    context = f'rate {rate}: published gaps {np.round(published, 4)} vs {expected}'
    if np.median(error) >= 0.001:
        return 'median gap error >= 1 ms; ' + context
    if np.count_nonzero(error > 0.005) > 2 or error.max() >= 0.050:
        return 'gaps off by more than 5 ms; ' + context
    # Drift is a systematic slide of the schedule (each message later than the last), not one
    # late publication: compare how late the second half is with how late the first half is
    # (one preempted message, even the last, is a spoilt gap, counted above).
    lateness = (sent - sent[0]) - np.concatenate([[0.0], np.cumsum(expected)])
    half = lateness.size // 2
    if abs(np.median(lateness[half:]) - np.median(lateness[:half])) >= 0.005:
        return 'the replay drifted; ' + context
    if np.median(np.abs(np.diff(arrived) - expected)) >= 0.004:
        return f'arrival gaps {np.round(np.diff(arrived), 4)} vs {expected}'
    return ''


@pytest.mark.parametrize('rate', [1.0, 2.0])
def test_gaps_are_preserved_and_scaled(rclpy_context, tmp_path, rate):
    """``bag.py play`` in its own process; a listener here measures the gaps.

    Publication times are the DDS source timestamps; every gap must be kept within 5 ms (the
    player schedules against the start, so a late message does not shift later ones), with
    at most two gaps spoilt by one preempted publication, and no drift. Other processes share
    the 2 cores, so a measurement spoilt by preemption is repeated, up to 3 attempts.
    """
    bag = _bag(tmp_path / 'bag')
    problems = []
    for _ in range(3):
        problem = _timing_problem(*_replay_and_listen(rclpy_context, bag, rate), rate)
        if not problem:
            break
        problems.append(problem)
    else:
        raise AssertionError('\n'.join(problems))


def test_latched_topic_reaches_a_late_subscriber(rclpy_context, tmp_path):
    reader = BagReader(_bag(tmp_path / 'bag', tick_period=0.05, tick_count=40))   # 2 s
    assert reader.topics['/latched'].offered_qos_profiles[0]['durability'] == 'transient_local'
    harness = _Harness(rclpy_context)
    try:
        player = Player(harness.player_node, reader, topics=['/latched', '/tick'])
        harness.listen('/tick', String, _reliable())
        harness.start(player, ['/tick'])
        harness.spin(0.6)                 # the latched message was published at t = 0
        assert '/latched' not in harness.received
        # Two late joiners: the transient-local one gets the latched message, the volatile
        # one gets nothing that was published before it joined.
        harness.listen('/latched', Trajectory, _reliable(depth=1, latched=True))
        harness.node.create_subscription(
            Trajectory, '/latched',
            lambda m: harness.received.setdefault('/latched_volatile', []).append(m),
            _reliable())
        harness.spin(3.0, until=lambda: harness.received.get('/latched'))
        latched_at = time.monotonic()
        harness.spin(5.0, until=lambda: len(harness.received['/tick']) == 40)
    finally:
        harness.close()
    assert [m.status for _, m in harness.received['/latched']] == ['latched']
    assert not harness.received.get('/latched_volatile')
    assert [m.data for _, m in harness.received['/tick']] == [str(k) for k in range(40)]
    # It arrived while the replay was still going on (the player had not finished).
    assert latched_at < harness.received['/tick'][-1][0]


def test_offset_selection_remap_and_clock(rclpy_context, tmp_path):
    reader = BagReader(_bag(tmp_path / 'bag', tick_period=0.05, tick_count=20))
    harness = _Harness(rclpy_context)
    try:
        player = Player(harness.player_node, reader, rate=1.0, start_offset=0.5,
                        topics=['/tick'], remap=parse_remaps(['/tick:=/renamed']),
                        clock_hz=50.0)
        harness.listen('/renamed', String, _reliable())
        harness.listen('/tick', String, _reliable())
        harness.listen('/clock', Clock, _reliable(depth=100))
        harness.start(player, ['/tick'])
        harness.spin(until=lambda: len(harness.received.get('/renamed', [])) == 10)
        harness.spin(0.1)
    finally:
        harness.close()
    # Ticks at 0.50, 0.55, ... 0.95 s of the bag; nothing on the original name.
    assert [m.data for _, m in harness.received['/renamed']] == [str(k) for k in range(10, 20)]
    assert not harness.received.get('/tick')
    clocks = [(t, m.clock.sec + 1e-9 * m.clock.nanosec) for t, m in harness.received['/clock']]
    assert len(clocks) >= 10
    bag_times = np.array([c for _, c in clocks]) - T0 * 1e-9
    assert bag_times[0] >= 0.5 - 1e-6 and bag_times[-1] <= 1.0
    assert np.all(np.diff(bag_times) > 0)
    # The clock runs with the replay: bag time advances like the wall clock at rate 1.
    wall = np.array([t for t, _ in clocks])
    slope = np.polyfit(wall - wall[0], bag_times, 1)[0]
    assert abs(slope - 1.0) < 0.1


def test_bad_arguments(rclpy_context, tmp_path):
    import rclpy
    reader = BagReader(_bag(tmp_path / 'bag'))
    node = rclpy.create_node('bag_test_bad', context=rclpy_context)
    try:
        with pytest.raises(ValueError, match='rate'):
            Player(node, reader, rate=0.0)
        with pytest.raises(ValueError, match='/nope'):
            Player(node, reader, topics=['/nope'])
        with pytest.raises(ValueError, match="'old:=new'"):
            parse_remaps(['/a=/b'])
    finally:
        node.destroy_node()


def test_replay_reports_progress(rclpy_context, tmp_path):
    """Issue 16 item 11: play reports bag seconds played and to play, and messages so far."""
    import rclpy.node

    bag = _bag(tmp_path / 'bag', tick_period=0.1, tick_count=20)
    node = rclpy.node.Node('progress_player', context=rclpy_context)
    try:
        reports = []
        player = Player(node, BagReader(bag), rate=4.0, topics=['/tick'])
        stats = player.play(progress=lambda *report: reports.append(report))
    finally:
        node.destroy_node()
    assert stats.published == {'/tick': 20}
    # 1.9 s of bag at rate 4: about 0.5 s of wall time, so the first report and maybe one more.
    assert reports, 'no progress report'
    played, total, published = zip(*reports)
    assert all(t == pytest.approx(1.9) for t in total)
    assert list(played) == sorted(played) and list(published) == sorted(published)
    assert 1 <= published[0] <= 20 and played[0] == pytest.approx(0.1 * (published[0] - 1))
    assert progress_text(5.0, 20.0, 1234) == '5.0/20.0 s (15.0 s left), 1234 messages'
    assert progress_text(21.0, 20.0, 7) == '21.0/20.0 s (0.0 s left), 7 messages'
