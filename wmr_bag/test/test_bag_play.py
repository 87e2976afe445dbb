"""The player: timing at rate 1 and 2, latched topics for late joiners, offset, remap, /clock.

The replay schedule is asserted on a virtual clock (the player's ``time`` replaced by one
that advances only when the player reads or sleeps), where a preempted publication can be
made to happen on purpose; the real-time tests assert what a replay delivers, not how
punctually (that is a benchmark, test/bench/bench_realtime.py section 3).
"""

import pathlib
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from wmr_bag import player as player_module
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

    def start(self, player, publisher_names, timeout=30.0, spin=None):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(player.publishers[n].get_subscription_count() for n in publisher_names):
                break
            self.executor.spin_once(timeout_sec=0.02)
        else:
            raise AssertionError('listener never matched the player')
        self.thread = threading.Thread(
            target=lambda: setattr(self, 'stats', player.play(spin=spin)))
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
                             '/timed', '--rate', str(rate), '--wait-for-subscribers', '60'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        harness.listen('/timed', TriggerEvent, _reliable())
        harness.spin(120.0, until=lambda: len(harness.received['/timed']) == len(GAPS) + 1)
        _, err = proc.communicate(timeout=60)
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


@pytest.mark.parametrize('rate', [1.0, 2.0])
def test_bag_py_play_replays_every_message_in_order(rclpy_context, tmp_path, rate):
    """``bag.py play`` in its own process: every message, in order, published in order.

    Real time because it is the command line replaying over DDS to another process. How
    punctually it keeps the gaps on a shared machine is measured by bench_realtime.py
    (section 3); the schedule itself is asserted on a virtual clock below.
    """
    sent, arrived = _replay_and_listen(rclpy_context, _bag(tmp_path / 'bag'), rate)
    assert np.all(np.diff(sent) >= 0.0) and np.all(np.diff(arrived) >= 0.0)


class _VirtualTime:
    """Stands in for the ``time`` module of wmr_bag.player: a clock that only the player moves.

    Each reading advances it by ``step`` (the cost of a look at the clock, so that polling
    ends), each sleep by the time slept. ``stall(seconds)`` moves it on at once, as when the
    process was not scheduled for that long.
    """

    def __init__(self, start=1000.0, step=10e-6):
        self.ns = int(start * 1e9)
        self.step_ns = int(step * 1e9)

    def monotonic_ns(self):
        self.ns += self.step_ns
        return self.ns

    def monotonic(self):
        return self.monotonic_ns() * 1e-9

    def sleep(self, seconds):
        assert seconds >= 0.0
        self.ns += int(seconds * 1e9)

    def stall(self, seconds):
        self.ns += int(seconds * 1e9)


class _Recording:
    """A publisher stand-in that records the virtual time of each publication."""

    def __init__(self, clock, on_publish=None):
        self.clock, self.on_publish, self.published = clock, on_publish, []

    def publish(self, data):
        self.published.append((self.clock.ns * 1e-9, data))
        if self.on_publish is not None:
            self.on_publish(len(self.published) - 1)


@pytest.mark.parametrize('rate', [1.0, 2.0, 0.5])
def test_schedule_keeps_the_gaps_and_a_late_message_shifts_none_after_it(
        rclpy_context, tmp_path, monkeypatch, rate):
    """On a virtual clock: each message at its bag time / rate from the start, exactly.

    The process is made to stall 0.15 s of bag time (scaled) just after message 2: messages 3
    and 4, due within the stall, go out at once when it ends, and every later message is on
    its own schedule again (the player schedules against the start, not the last message).
    /clock (50 Hz) carries the bag time at the moment it is published.
    """
    import rclpy

    clock = _VirtualTime()
    monkeypatch.setattr(player_module, 'time', clock)
    node = rclpy.create_node('bag_test_virtual_player', context=rclpy_context)
    try:
        player = Player(node, BagReader(_bag(tmp_path / 'bag')), rate=rate,
                        topics=['/timed'], clock_hz=50.0)
        stall = 0.15 / rate
        timed = _Recording(clock, lambda k: clock.stall(stall) if k == 2 else None)
        clocks = _Recording(clock)
        player.publishers['/timed'] = timed
        player._clock_pub = clocks
        stats = player.play()
    finally:
        node.destroy_node()
    assert stats.published == {'/timed': len(GAPS) + 1} and stats.loops == 1
    times = np.array([t for t, _ in timed.published])
    due = np.concatenate([[0.0], np.cumsum(GAPS)]) / rate
    late = times - times[0] - due
    stalled_until = times[2] + stall
    for k in range(len(due)):
        if k in (3, 4):                   # due during the stall: at its end
            assert due[k] + times[0] < stalled_until
            assert 0.0 <= times[k] - stalled_until < 1e-4, (k, times[k] - stalled_until)
        else:                             # on time, to a few clock readings (10 us each)
            assert abs(late[k]) < 1e-4, (k, late)
    assert [deserialize_message(data, TriggerEvent).index
            for _, data in timed.published] == list(range(len(GAPS) + 1))
    # /clock: every 20 ms of virtual wall time (one stall aside), with the bag time of then.
    wall = np.array([t for t, _ in clocks.published])
    bag_s = np.array([m.clock.sec + 1e-9 * m.clock.nanosec for _, m in clocks.published])
    assert bag_s[0] == pytest.approx(T0 * 1e-9, abs=1e-4)
    assert np.allclose(bag_s - bag_s[0], (wall - wall[0]) * rate, atol=1e-4)
    gaps = np.diff(wall)
    assert np.all(gaps >= 0.02 - 1e-9)
    assert np.count_nonzero(gaps > 0.02 + 1e-3) <= 1       # the stall


def test_latched_topic_reaches_a_late_subscriber(rclpy_context, tmp_path):
    reader = BagReader(_bag(tmp_path / 'bag', tick_period=0.05, tick_count=40))   # 2 s
    assert reader.topics['/latched'].offered_qos_profiles[0]['durability'] == 'transient_local'
    harness = _Harness(rclpy_context)
    # The player, once it has published what is due at t = 0 (the latched message and tick 0),
    # waits here until the late joiner below has the latched message: the replay is then
    # still going on whatever the machine's load (it catches up on the ticks afterwards).
    waiting, joined = threading.Event(), threading.Event()

    def hold(seconds):
        waiting.set()
        if not joined.wait(60.0):
            raise AssertionError('the late joiner never got the latched message')
        time.sleep(seconds)
    try:
        player = Player(harness.player_node, reader, topics=['/latched', '/tick'])
        harness.listen('/tick', String, _reliable())
        harness.start(player, ['/tick'], spin=hold)
        assert waiting.wait(60.0)         # the latched message was published at t = 0
        assert '/latched' not in harness.received
        # Two late joiners: the transient-local one gets the latched message, the volatile
        # one gets nothing that was published before it joined.
        harness.listen('/latched', Trajectory, _reliable(depth=1, latched=True))
        harness.node.create_subscription(
            Trajectory, '/latched',
            lambda m: harness.received.setdefault('/latched_volatile', []).append(m),
            _reliable())
        harness.spin(60.0, until=lambda: harness.received.get('/latched'))
        latched_at = time.monotonic()
        joined.set()
        harness.spin(60.0, until=lambda: len(harness.received['/tick']) == 40)
    finally:
        joined.set()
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
        harness.spin(until=lambda: len(harness.received.get('/clock', [])) >= 10)
        # Nothing can come on the original name: the player has no publisher there (the
        # graph of this process, against the remapped name's publisher).
        assert (harness.node.count_publishers('/renamed'),
                harness.node.count_publishers('/tick')) == (1, 0)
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
    # That the clock runs with the replay (bag time = wall time x rate) is asserted on a
    # virtual clock (test_schedule_keeps_the_gaps_...): received here, its pace is this
    # process's scheduling.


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
