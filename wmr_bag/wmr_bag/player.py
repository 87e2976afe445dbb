"""Replay a rosbag2 MCAP bag into a live ROS 2 graph (``bag.py play``).

Messages are published raw (their CDR payload as recorded) with the bag's original timing,
scaled by ``rate``; ``start_offset`` skips the beginning, ``loop`` repeats, topics can be
selected and remapped, and ``/clock`` (rosgraph_msgs/Clock) can be published with the bag's
time so that nodes with ``use_sim_time`` follow the replay. Each topic is re-published with
the QoS its recorded publishers offered (:func:`.qos.playback_profile`): transient-local
topics stay latched, so a subscriber that joins later still gets their last message.

Names: a bag stores fully qualified names. When the player's node has a namespace (``bag.py
play BAG --ros-args -r __ns:=/robot1``), every recorded name is taken relative to it
(``/odom`` is published on ``/robot1/odom``), except the graph-wide ``/clock``, ``/rosout``
and ``/parameter_events``; ``--remap OLD:=NEW`` and ``--ros-args -r`` rules apply on top.
``--start-paused`` creates the publishers, then waits for Enter (on a terminal) or a call of
the service ``~/resume`` (std_srvs/srv/Trigger) before the first message.
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import time
from typing import Any, Callable, Iterable

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from wmr_bag import qos as qos_mod
from wmr_bag.errors import BagError, MessageDefinitionError
from wmr_bag.reader import BagReader
from wmr_bag.recorder import import_message_type, load_qos_overrides, profile_to_qos

_RELIABILITY = {'reliable': ReliabilityPolicy.RELIABLE,
                'best_effort': ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {'transient_local': DurabilityPolicy.TRANSIENT_LOCAL,
               'volatile': DurabilityPolicy.VOLATILE}
#: Topics that stay graph-wide when the player runs in a namespace.
GLOBAL_TOPICS = frozenset({'/clock', '/rosout', '/parameter_events'})


def output_name(recorded: str, namespace: str) -> str:
    """Return the name to publish a recorded topic on from a node in ``namespace``.

    In the root namespace the recorded (fully qualified) name; otherwise the name made
    relative, so that rclpy resolves it under the namespace (graph-wide topics excepted).
    """
    if namespace in ('', '/') or recorded in GLOBAL_TOPICS or not recorded.startswith('/'):
        return recorded
    return recorded.lstrip('/')


def publisher_qos(offered: list[dict[str, Any]]) -> QoSProfile:
    """Return the rclpy QoS to re-publish a topic recorded with ``offered`` profiles."""
    chosen = qos_mod.playback_profile(offered)
    depth = int(chosen['depth'])
    if chosen['durability'] == 'volatile':
        depth = max(depth, 10)      # a queue, not a latch: room for bursts
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=_RELIABILITY[chosen['reliability']],
                      durability=_DURABILITY[chosen['durability']])


def parse_remaps(items: Iterable[str]) -> dict[str, str]:
    """Parse ``old:=new`` pairs.

    Raises
    ------
    ValueError
        For an item without ':='.
    """
    out = {}
    for item in items:
        if ':=' not in item:
            raise ValueError(f"remap must be 'old:=new', got {item!r}")
        old, new = item.split(':=', 1)
        out[old.strip()] = new.strip()
    return out


@dataclasses.dataclass
class PlayStats:
    """What a replay did: messages published per topic, loops, wall time [s]."""

    published: dict[str, int] = dataclasses.field(default_factory=dict)
    loops: int = 0
    wall_time: float = 0.0


class Player:
    """Publish the messages of a bag with their recorded timing.

    Parameters
    ----------
    node : rclpy.node.Node
        Node that owns the publishers.
    reader : BagReader
        The bag.
    rate : float
        Replay speed factor (2.0 = twice as fast); > 0.
    loop : bool
        Start again at the end (until stopped).
    start_offset : float
        Skip this much of the bag's beginning [s]; >= 0.
    topics : iterable of str, optional
        Replay only these recorded topics (all when None).
    remap : dict, optional
        Recorded topic name -> name to publish on.
    clock_hz : float
        Publish /clock at this rate [Hz] with the bag time; 0 = not at all.
    qos_overrides : dict, optional
        Recorded topic name -> publisher QoS profile (v9 dict) instead of the adapted one.
    on_problem : callable, optional
        Called with a text for each topic that cannot be replayed (default: node warning).

    Raises
    ------
    ValueError
        For a non-positive rate, a negative offset, or topics not in the bag.
    """

    def __init__(self, node: Node, reader: BagReader, rate: float = 1.0, loop: bool = False,
                 start_offset: float = 0.0, topics: Iterable[str] | None = None,
                 remap: dict[str, str] | None = None, clock_hz: float = 0.0,
                 on_problem: Callable[[str], None] | None = None,
                 qos_overrides: dict[str, dict[str, Any]] | None = None) -> None:
        if not rate > 0.0:
            raise ValueError(f'rate must be > 0, got {rate!r}')
        if start_offset < 0.0:
            raise ValueError(f'start_offset must be >= 0 [s], got {start_offset!r}')
        if clock_hz < 0.0:
            raise ValueError(f'clock_hz must be >= 0 [Hz], got {clock_hz!r}')
        self.node, self.reader = node, reader
        self.rate, self.loop, self.clock_hz = float(rate), bool(loop), float(clock_hz)
        self.start_offset_ns = int(round(start_offset * 1e9))
        self.remap = dict(remap or {})
        self._on_problem = on_problem or (lambda text: node.get_logger().warning(text))
        wanted = list(reader.topics) if topics is None else list(topics)
        unknown = [t for t in wanted if t not in reader.topics]
        if unknown:
            raise ValueError(f'topics {unknown} are not in the bag {reader.path} '
                             f'(it has {sorted(reader.topics)})')
        if clock_hz > 0.0 and '/clock' in wanted:
            wanted.remove('/clock')          # the player's own /clock replaces the recorded
        self.publishers: dict[str, Any] = {}
        namespace = node.get_namespace()
        overrides = qos_overrides or {}
        for name in wanted:
            info = reader.topics[name]
            try:
                msg_class = import_message_type(info.type)
            except MessageDefinitionError as err:
                self._on_problem(f'topic {name} not replayed: {err}')
                continue
            override = overrides.get(name)
            qos = (publisher_qos(info.offered_qos_profiles) if override is None
                   else profile_to_qos(override))
            target = self.remap.get(name) or output_name(name, namespace)
            self.publishers[name] = node.create_publisher(msg_class, target, qos)
        self._clock_pub = None
        if clock_hz > 0.0:
            from rosgraph_msgs.msg import Clock
            self._clock_class = Clock
            self._clock_pub = node.create_publisher(Clock, '/clock', 10)

    def _publish_clock(self, bag_ns: int) -> None:
        msg = self._clock_class()
        msg.clock.sec, msg.clock.nanosec = divmod(int(bag_ns), 1_000_000_000)
        self._clock_pub.publish(msg)

    def play(self, should_stop: Callable[[], bool] = lambda: False,
             spin: Callable[[float], None] | None = None,
             progress: Callable[[float, float, int], None] | None = None) -> PlayStats:
        """Publish the bag, blocking, to the end or until asked to stop; return the counts.

        ``spin(timeout)`` is called while waiting (e.g. an executor's ``spin_once``), so the
        node keeps serving discovery and services; by default the player just sleeps.
        ``progress(played, total, published)`` is called about every 0.5 s of wall time with
        the bag seconds played and to play (of this pass) and the messages published so far.
        """
        stats = PlayStats(published={name: 0 for name in self.publishers})
        start = self.reader.start_ns + self.start_offset_ns
        messages = [m for m in self.reader.messages(self.publishers, start_ns=start)]
        wall0 = time.monotonic()
        if not messages:
            return stats
        clock_period = 1.0 / self.clock_hz if self.clock_hz else None
        total_s = (messages[-1].log_time - start) * 1e-9
        next_report = time.monotonic()
        count = 0
        while True:
            origin = time.monotonic_ns()
            next_clock = 0.0
            bag0 = start
            for message in messages:
                target = origin + (message.log_time - bag0) / self.rate
                while True:
                    now = time.monotonic_ns()
                    if should_stop():
                        stats.wall_time = time.monotonic() - wall0
                        return stats
                    if clock_period is not None and now >= next_clock:
                        self._publish_clock(bag0 + (now - origin) * self.rate)
                        next_clock = now + clock_period * 1e9
                    remaining = (target - now) * 1e-9
                    if remaining <= 0.0:
                        break
                    wait = min(remaining, 0.05)
                    if clock_period is not None:
                        wait = min(wait, max(0.0, (next_clock - now) * 1e-9))
                    if wait > 0.002 and spin is not None:
                        spin(wait - 0.001)
                    elif wait > 0.0015:
                        time.sleep(wait - 0.001)
                    # the last millisecond is waited for by polling the clock
                self.publishers[message.topic].publish(message.data)
                stats.published[message.topic] += 1
                count += 1
                if progress is not None and time.monotonic() >= next_report:
                    next_report = time.monotonic() + 0.5
                    progress((message.log_time - bag0) * 1e-9, total_s, count)
            stats.loops += 1
            if not self.loop:
                break
        stats.wall_time = time.monotonic() - wall0
        return stats

    def wait_for_all_acked(self, timeout: float = 2.0) -> bool:
        """Wait until reliable subscribers acknowledged everything published [s] (or not)."""
        from rclpy.duration import Duration
        end = time.monotonic() + timeout
        done = True
        for pub in self.publishers.values():
            left = max(0.0, end - time.monotonic())
            done = pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and done
        return done


def progress_text(played: float, total: float, published: int) -> str:
    """Return the status line of a replay: ``5.0/20.0 s (15.0 s left), 1234 messages``."""
    left = max(0.0, total - played)
    return f'{played:.1f}/{total:.1f} s ({left:.1f} s left), {published} messages'


def play_progress_line(stream: Any) -> Callable[[float, float, int], None]:
    """Return a ``progress`` callback that rewrites one status line on ``stream``."""
    def report(played: float, total: float, published: int) -> None:
        stream.write('\rbag.py play: ' + progress_text(played, total, published) + '  ')
        stream.flush()
    return report


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    """Add the ``play`` options to ``parser`` (or a new one)."""
    parser = parser or argparse.ArgumentParser(prog='bag.py play')
    parser.add_argument('bag', help='bag directory (or .mcap file)')
    parser.add_argument('-r', '--rate', type=float, default=1.0,
                        help='speed factor (default 1.0; 2 = twice as fast)')
    parser.add_argument('-l', '--loop', action='store_true', help='repeat until stopped')
    parser.add_argument('--start-offset', type=float, default=0.0, metavar='SECONDS',
                        help='skip this much of the beginning (default 0)')
    parser.add_argument('-p', '--start-paused', action='store_true',
                        help='create the publishers, then wait for Enter (on a terminal) or '
                        'a call of the service ~/resume (std_srvs/srv/Trigger)')
    parser.add_argument('--qos-profile-overrides-path', metavar='YAML',
                        help='publisher QoS of given recorded topics (rosbag2 format)')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC',
                        help='replay only these recorded topics')
    parser.add_argument('--remap', nargs='+', default=[], metavar='OLD:=NEW',
                        help='publish recorded topic OLD on NEW')
    parser.add_argument('--clock', type=float, nargs='?', const=40.0, default=0.0,
                        metavar='HZ', help='publish /clock with the bag time (default 40 Hz '
                        'when given without a rate)')
    parser.add_argument('--delay', type=float, default=0.0, metavar='SECONDS',
                        help='wait this long after creating the publishers (discovery)')
    parser.add_argument('--wait-for-subscribers', type=float, default=0.0, metavar='SECONDS',
                        help='before playing, wait up to this long until every topic has a '
                        'subscriber (default 0: do not wait)')
    parser.add_argument('--keep-alive', type=float, default=0.0, metavar='SECONDS',
                        help='keep the publishers (and latched messages) this long after '
                        'the end')
    return parser


def _wait_for_resume(node: Node, spin: Callable[[float], None],
                     stopped: Callable[[], bool]) -> bool:
    """Block until Enter (on a terminal) or a ``~/resume`` call; False if stopped first."""
    import threading

    from std_srvs.srv import Trigger
    resumed = threading.Event()

    def on_resume(_request, response):
        resumed.set()
        response.success, response.message = True, 'resumed'
        return response

    service = node.create_service(Trigger, '~/resume', on_resume)
    how = f'call the service {service.service_name} (std_srvs/srv/Trigger)'
    if sys.stdin is not None and sys.stdin.isatty():
        how = 'press Enter, or ' + how

        def read_line() -> None:
            if sys.stdin.readline():
                resumed.set()
        threading.Thread(target=read_line, name='resume-on-enter', daemon=True).start()
    print(f'bag.py play: paused; to start, {how}', file=sys.stderr, flush=True)
    while not resumed.is_set() and not stopped():
        spin(0.05)
    spin(0.05)                  # let the service response go out
    node.destroy_service(service)
    return resumed.is_set()


def run(options: argparse.Namespace, ros_args: list[str] | None = None) -> int:
    """Replay a bag as the ``play`` command does; return the exit code.

    0 when the bag was played (also when stopped during ``--keep-alive``), 2 for bad input
    (missing or malformed bag, bad option, an offset past the end), 128 + signal number when
    stopped by SIGINT/SIGTERM before the end.
    """
    stop = {'signal': None}

    def on_signal(signum, _frame):
        stop['signal'] = signum

    try:
        if not options.rate > 0:
            raise ValueError(f'--rate must be > 0, got {options.rate}')
        if options.start_offset < 0:
            raise ValueError(f'--start-offset must be >= 0 [s], got {options.start_offset}')
        reader = BagReader(options.bag, on_problem=lambda t: print(f'warning: {t}',
                                                                   file=sys.stderr))
        remap = parse_remaps(options.remap)
        overrides = None
        if getattr(options, 'qos_profile_overrides_path', None):
            overrides = load_qos_overrides(options.qos_profile_overrides_path)
        duration = reader.duration_ns * 1e-9
        if options.start_offset > duration:
            raise ValueError(f'--start-offset {options.start_offset:g} s is past the end of '
                             f'the bag {options.bag} (it lasts {duration:.3f} s)')
    except (BagError, ValueError) as err:
        print(f'bag.py play: {err}', file=sys.stderr)
        return 2
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    context = rclpy.Context()
    rclpy.init(args=['bag_play'] + (ros_args or []), context=context,
               signal_handler_options=SignalHandlerOptions.NO)
    node = None
    code = 0
    try:
        node = Node('wmr_bag_player', context=context)
        try:
            player = Player(node, reader, options.rate, options.loop, options.start_offset,
                            options.topics, remap, options.clock, qos_overrides=overrides)
        except ValueError as err:
            print(f'bag.py play: {err}', file=sys.stderr)
            return 2
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)

        def spin(timeout: float) -> None:
            executor.spin_once(timeout_sec=timeout)

        def stopped() -> bool:
            return stop['signal'] is not None

        end = time.monotonic() + options.wait_for_subscribers
        while (not stopped() and time.monotonic() < end and not all(
                p.get_subscription_count() for p in player.publishers.values())):
            spin(0.02)
        end = time.monotonic() + options.delay
        while not stopped() and time.monotonic() < end:
            spin(0.05)
        if getattr(options, 'start_paused', False):
            _wait_for_resume(node, spin, stopped)
        report = play_progress_line(sys.stderr) if sys.stderr.isatty() else None
        stats = player.play(should_stop=stopped, progress=report)
        if report is not None:
            print(file=sys.stderr)
        cut_short = stopped()               # a signal during --keep-alive is not a cut
        # Do not exit (destroying the writers) before reliable readers got the last messages.
        player.wait_for_all_acked(timeout=2.0)
        end = time.monotonic() + options.keep_alive
        while not stopped() and time.monotonic() < end:
            spin(0.05)
        total = sum(stats.published.values())
        print(f'bag.py play: published {total} messages in {stats.wall_time:.3f} s',
              file=sys.stderr)
        if cut_short:
            code = 128 + int(stop['signal'])
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 128 + int(stop['signal'] or signal.SIGINT)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    return code
