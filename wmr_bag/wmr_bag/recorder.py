"""Record topics of a live ROS 2 graph into a rosbag2 MCAP bag (``bag.py record``).

Topics are chosen by name, by regular expression, or all; their types are resolved by name at
run time (``pkg/msg/Type`` -> the installed Python message class) and each is subscribed with
``raw=True``, so the serialised CDR payload goes into the bag exactly as it came off the wire.
The subscription QoS is adapted to the publishers, as rosbag2 does: reliable only if every
publisher is reliable, transient-local if every publisher is (so latched topics such as
``plan`` and ``wmr/trajectory`` deliver their last message); the publishers' QoS is stored as
``offered_qos_profiles``. The graph is polled, so topics that appear later are recorded too.

Selection follows Jazzy's ``ros2 bag record`` (``rosbag2_transport/topic_filter.cpp``): a topic
is taken if it is listed (``--topics`` or positionally), or ``--all`` is given, or the
``-e/--regex`` expression is *found* in its fully qualified name (``std::regex_search``, here
:func:`re.search`: ``-e odom`` takes ``/robot1/odom``; anchor with ``^...$`` for a whole-name
match); then it is dropped if ``--exclude-regex`` is found in its name. Hidden topics (a name
part starting with ``_``) are taken only when listed by name. ``--qos-profile-overrides-path``
gives the subscription QoS of named topics (a YAML mapping topic -> profile, as rosbag2's).

Throughput. A callback also takes what else is queued on its topic (``take_messages``, up to
:data:`DRAIN_BATCH`): one executor wait per message limited the recorder to about 5000
messages/s, less than a lockstep run publishes. On SIGINT/SIGTERM (or ``--duration``) the
recorder first writes every message its readers still hold (:meth:`Recorder.drain`), then
finalises the bag.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import pathlib
import re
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
from wmr_bag.errors import BagError, BagReadError, MessageDefinitionError
from wmr_bag.streams import SimClock, StreamLoop
from wmr_bag.writer import BagWriter
from wmr_common.direct_take import take_messages


def import_message_type(type_name: str) -> Any:
    """Return the Python class of 'pkg/msg/Type' (also 'pkg/Type').

    Raises
    ------
    MessageDefinitionError
        When the package or the type is not installed.
    """
    parts = type_name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise MessageDefinitionError(f'type name {type_name!r} is not pkg/msg/Type')
    package, kind, name = parts
    try:
        module = importlib.import_module(f'{package}.{kind}')
        return getattr(module, name)
    except (ImportError, AttributeError) as err:
        raise MessageDefinitionError(f'message type {type_name!r} is not installed '
                                     f'({type(err).__name__}: {err})') from None


def qos_to_dict(profile: QoSProfile) -> dict[str, Any]:
    """Convert an rclpy QoS profile to rosbag2's v9 ``offered_qos_profiles`` entry."""
    return qos_mod.normalize_profile({
        'history': int(profile.history), 'depth': int(profile.depth),
        'reliability': int(profile.reliability), 'durability': int(profile.durability),
        'deadline': profile.deadline.nanoseconds, 'lifespan': profile.lifespan.nanoseconds,
        'liveliness': int(profile.liveliness),
        'liveliness_lease_duration': profile.liveliness_lease_duration.nanoseconds,
        'avoid_ros_namespace_conventions': bool(profile.avoid_ros_namespace_conventions),
    })


def subscription_qos(offered: list[dict[str, Any]], depth: int | None = None) -> QoSProfile:
    """Return a subscription QoS compatible with every offered profile (rosbag2's rule).

    ``depth`` default: :func:`.qos.recording_depth` (at least 1000 for a reliable stream).
    """
    reliable = bool(offered) and all(p['reliability'] == 'reliable' for p in offered)
    latched = bool(offered) and all(p['durability'] == 'transient_local' for p in offered)
    if depth is None:
        depth = qos_mod.recording_depth(offered, reliable)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def profile_to_qos(profile: dict[str, Any]) -> QoSProfile:
    """Return the rclpy QoS of a v9 profile dict (a QoS override of rosbag2's YAML form)."""
    from rclpy.duration import Duration
    from rclpy.qos import LivelinessPolicy
    history = (HistoryPolicy.KEEP_ALL if profile['history'] == 'keep_all'
               else HistoryPolicy.KEEP_LAST)
    qos = QoSProfile(
        history=history, depth=max(1, int(profile['depth'])),
        reliability={'best_effort': ReliabilityPolicy.BEST_EFFORT}.get(
            profile['reliability'], ReliabilityPolicy.RELIABLE),
        durability={'transient_local': DurabilityPolicy.TRANSIENT_LOCAL}.get(
            profile['durability'], DurabilityPolicy.VOLATILE),
        liveliness={'manual_by_topic': LivelinessPolicy.MANUAL_BY_TOPIC}.get(
            profile['liveliness'], LivelinessPolicy.AUTOMATIC))
    for key in ('deadline', 'lifespan', 'liveliness_lease_duration'):
        nanoseconds = qos_mod.duration_ns(profile[key])
        if 0 < nanoseconds < qos_mod.INFINITE_NS:
            setattr(qos, key, Duration(nanoseconds=nanoseconds))
    return qos


def load_qos_overrides(path: str) -> dict[str, dict[str, Any]]:
    """Read a ``--qos-profile-overrides-path`` YAML file: topic -> v9 QoS profile dict.

    Raises
    ------
    BagReadError
        When the file cannot be read, is not YAML, or is not a mapping of mappings.
    """
    import yaml
    try:
        with open(path, encoding='utf-8') as stream:
            data = yaml.safe_load(stream)
    except OSError as err:
        raise BagReadError(f'cannot read the QoS overrides {path}: {err.strerror}') from None
    except yaml.YAMLError as err:
        first = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise BagReadError(f'QoS overrides {path} is not valid YAML: {first}') from None
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise BagReadError(f'QoS overrides {path} must map topic names to QoS profiles '
                           '(e.g. "/odom: {reliability: best_effort, depth: 10}")')
    return {str(topic): qos_mod.normalize_profile(p) for topic, p in data.items()}


#: Messages a subscription callback takes from its queue beyond the one it was called with,
#: at most, before the other topics are served.
DRAIN_BATCH = 256


class Recorder:
    """Subscribe to the selected topics of ``node``'s graph and write them to ``writer``.

    Parameters
    ----------
    node : rclpy.node.Node
        Node that owns the subscriptions (its clock stamps the log times).
    writer : BagWriter
        Open writer (created with ``exact_cdr=False``: wire payloads are exact).
    topics : iterable of str
        Topic names; relative names are resolved in the node's namespace.
    regex : str, optional
        Also record every topic in whose full name this expression is found (``re.search``).
    all_topics : bool
        Record every topic (hidden ones, with a path part starting '_', excepted).
    exclude : str, optional
        Do not record topics in whose full name this expression is found (``re.search``).
    qos_overrides : dict, optional
        Topic name -> subscription QoS profile (v9 dict, :func:`.qos.normalize_profile`);
        relative names are resolved in the node's namespace.
    sinks : iterable, optional
        More consumers of every recorded message beside ``writer`` (e.g. a
        :class:`.live.LiveView`), with the writer's ``add_topic(name, type, offered)`` and
        ``write(name, data, log_ns, publish_ns)``: one subscription feeds them all.
    discovery_period : float
        How often the graph is polled for new topics [s].
    on_problem : callable, optional
        Called with a text for each topic that cannot be recorded (default: node warning).
    callback_group : rclpy.callback_groups.CallbackGroup, optional
        Group of the recording subscriptions (default: the node's), e.g. a
        :class:`.streams.StreamLoop`'s, which serves them instead of an executor.
    now : callable, optional
        Log time [ns] of a message received now (default: the node's clock), e.g.
        :meth:`.streams.SimClock.now`.
    status_path : path, optional
        Keep this JSON file up to date (checked every 0.1 s, replaced atomically on a
        change) with each recorded topic's count of *matched* publishers
        (``{"topics": {name: count}}``): what a supervisor waits for before it starts
        publishers whose first messages must be in the bag (the graph shows a subscription
        before DDS has matched it with every publisher).
    """

    def __init__(self, node: Node, writer: BagWriter, topics: Iterable[str] = (),
                 regex: str | None = None, all_topics: bool = False,
                 exclude: str | None = None, discovery_period: float = 0.5,
                 on_problem: Callable[[str], None] | None = None,
                 qos_overrides: dict[str, dict[str, Any]] | None = None,
                 sinks: Iterable[Any] = (), callback_group: Any = None,
                 now: Callable[[], int] | None = None,
                 status_path: os.PathLike | str | None = None) -> None:
        self.node = node
        self.writer = writer
        self.sinks = list(sinks)
        self.names = {node.resolve_topic_name(t) for t in topics}
        self.regex = re.compile(regex) if regex else None
        self.exclude = re.compile(exclude) if exclude else None
        self.all_topics = all_topics
        self.qos_overrides = {node.resolve_topic_name(t): qos_mod.normalize_profile(p)
                              for t, p in (qos_overrides or {}).items()}
        self.subscriptions: dict[str, Any] = {}
        self._record: dict[str, Callable[[bytes, dict], None]] = {}
        self.counts: dict[str, int] = {}
        self.failed: dict[str, str] = {}
        self._on_problem = on_problem or (lambda text: node.get_logger().warning(text))
        self.callback_group = callback_group
        if now is None:
            clock = node.get_clock()

            def now() -> int:
                return clock.now().nanoseconds
        self._now = now
        self._timer = node.create_timer(discovery_period, self.discover)
        self.status_path = None if status_path is None else pathlib.Path(status_path)
        self._status: dict[str, int] | None = None
        self._status_timer = (None if self.status_path is None else
                              node.create_timer(0.1, self.write_status))
        self.discover()

    def matched(self) -> dict[str, int]:
        """Return each recorded topic's number of matched publishers (DDS, not the graph)."""
        return {name: sub.get_publisher_count() for name, sub in self.subscriptions.items()}

    def write_status(self) -> None:
        """Replace the status file (``status_path``) if the matched counts changed."""
        if self.status_path is None:
            return
        status = self.matched()
        if status == self._status:
            return
        tmp = self.status_path.with_name(self.status_path.name + '.tmp')
        try:
            tmp.write_text(json.dumps({'topics': status}, sort_keys=True))
            os.replace(tmp, self.status_path)
        except OSError as err:      # the recording goes on; say it once
            self._on_problem(f'cannot write the status file {self.status_path}: {err}')
            self.status_path = None
            return
        self._status = status

    def selected(self, name: str) -> bool:
        """Return True if a topic is to be recorded."""
        if self.exclude is not None and self.exclude.search(name):
            return False
        if name in self.names:
            return True
        if any(part.startswith('_') for part in name.split('/')):
            return False
        return self.all_topics or (self.regex is not None and bool(self.regex.search(name)))

    def discover(self) -> None:
        """Subscribe to selected topics that have publishers and are not recorded yet."""
        for name, types in self.node.get_topic_names_and_types():
            if name in self.subscriptions or name in self.failed or not self.selected(name):
                continue
            infos = self.node.get_publishers_info_by_topic(name)
            if not infos:
                continue            # only subscribers so far: wait for a publisher
            if len(types) != 1:
                self._fail(name, f'topic {name} has several types {types}; not recorded')
                continue
            self._subscribe(name, types[0], [qos_to_dict(i.qos_profile) for i in infos])

    def _fail(self, name: str, text: str) -> None:
        self.failed[name] = text
        self._on_problem(text)

    def _subscribe(self, name: str, type_name: str, offered: list[dict[str, Any]]) -> None:
        try:
            msg_class = import_message_type(type_name)
            self.writer.add_topic(name, type_name, offered)
        except MessageDefinitionError as err:
            self._fail(name, f'topic {name} skipped: {err}')
            return
        sinks = []
        for sink in self.sinks:
            try:
                sink.add_topic(name, type_name, offered)
                sinks.append(sink)
            except Exception as err:  # a live view must never stop the recording
                self._on_problem(f'topic {name} not sent to {type(sink).__name__}: {err}')
        self.counts[name] = 0
        writer, now, counts = self.writer, self._now, self.counts

        def record(data: bytes, info: dict) -> None:
            stamp = now()
            published = info.get('source_timestamp') or stamp
            writer.write(name, data, stamp, published)
            counts[name] += 1
            for sink in sinks:
                try:
                    sink.write(name, data, stamp, published)
                except Exception:  # noqa: BLE001 - the bag comes first; a sink may fail
                    pass

        def callback(data: bytes, info: dict) -> None:
            record(data, info)
            # Take what else is queued on this topic now: one executor wait per message
            # (rebuilding the wait set) is what limited the recorder to ~5000 messages/s.
            take_messages(subscription, record, DRAIN_BATCH, with_info=True)

        override = self.qos_overrides.get(name)
        subscription = self.node.create_subscription(
            msg_class, name, callback,
            subscription_qos(offered) if override is None else profile_to_qos(override),
            callback_group=self.callback_group, raw=True)
        self.subscriptions[name] = subscription
        self._record[name] = record
        latched = all(p['durability'] == 'transient_local' for p in offered)
        self.node.get_logger().info(
            f'recording {name} [{type_name}]' + (' (transient-local)' if latched else ''))

    def drain(self, quiet: float = 0.2, limit: float = 10.0) -> int:
        """Record what the subscriptions still hold; return how many messages that was.

        Called on stop (the runner stops the recorder last): every message DDS delivered
        to the recorder's readers and not taken yet is written, until none arrived for
        ``quiet`` seconds (or ``limit`` seconds passed).
        """
        taken, idle_since = 0, time.monotonic()
        end = idle_since + limit
        while time.monotonic() < end:
            batch = sum(take_messages(self.subscriptions[name], record, with_info=True)
                        for name, record in self._record.items())
            taken += batch
            now = time.monotonic()
            if batch:
                idle_since = now
            elif now - idle_since >= quiet:
                break
            else:
                time.sleep(0.02)
        return taken

    def close(self) -> None:
        """Stop recording: destroy the subscriptions and the discovery timer."""
        self.node.destroy_timer(self._timer)
        if self._status_timer is not None:
            self.node.destroy_timer(self._status_timer)
        for sub in self.subscriptions.values():
            self.node.destroy_subscription(sub)
        self.subscriptions.clear()
        self._record.clear()


def build_parser(parser: argparse.ArgumentParser | None = None) -> argparse.ArgumentParser:
    """Add the ``record`` options to ``parser`` (or a new one); Jazzy's names."""
    parser = parser or argparse.ArgumentParser(prog='bag.py record')
    parser.add_argument('topics', nargs='*', metavar='TOPIC',
                        help='topics to record, as with --topics (the positional form)')
    parser.add_argument('--topics', nargs='+', default=[], dest='topic_list', metavar='TOPIC',
                        help='topics to record (relative names are resolved in the node '
                        'namespace, e.g. with --ros-args -r __ns:=/robot1)')
    parser.add_argument('-o', '--output', required=True, help='bag directory to create')
    parser.add_argument('-a', '--all', action='store_true', dest='all_topics',
                        help='record every (non-hidden) topic')
    parser.add_argument('-e', '--regex', help='also record topics in whose full name this '
                        'regular expression is found (as Jazzy: a search, not a whole-name '
                        "match; anchor with '^...$')")
    parser.add_argument('--exclude-regex', dest='exclude', metavar='REGEX',
                        help='do not record topics in whose name this expression is found')
    parser.add_argument('-x', '--exclude', dest='exclude_deprecated', metavar='REGEX',
                        help='deprecated alias of --exclude-regex')
    parser.add_argument('--qos-profile-overrides-path', metavar='YAML',
                        help='subscription QoS of given topics (rosbag2 format: '
                        '"/odom: {reliability: best_effort, depth: 10}")')
    parser.add_argument('-b', '--max-bag-size', type=int, default=0, metavar='BYTES',
                        help='split into a new file at this size (default 0: never)')
    parser.add_argument('-d', '--max-bag-duration', type=float, default=0.0,
                        metavar='SECONDS',
                        help='split into a new file after this long (default 0: never)')
    parser.add_argument('--flush-interval', type=float, default=1.0, metavar='SECONDS',
                        help='longest time between flushes to disk; a kill -9 loses at most '
                        'about this much (default 1.0)')
    parser.add_argument('--duration', type=float, default=0.0, metavar='SECONDS',
                        help='stop after this long (default 0: until SIGINT/SIGTERM)')
    parser.add_argument('--discovery-period', type=float, default=0.5, metavar='SECONDS',
                        help='how often to look for new topics (default 0.5)')
    parser.add_argument('--status-file', metavar='FILE',
                        help='keep FILE (JSON) up to date with each recorded topic\'s number '
                        'of matched publishers (for a supervisor that waits for the match)')
    parser.add_argument('--use-sim-time', action='store_true',
                        help='stamp log times with /clock instead of the system clock')
    parser.add_argument('--foxglove', type=int, nargs='?', const=8765, default=None,
                        metavar='PORT', help='also serve the recorded topics live over the '
                        'Foxglove WebSocket protocol on 127.0.0.1:PORT (default 8765; needs '
                        'foxglove-sdk)')
    return parser


def run(options: argparse.Namespace, ros_args: list[str] | None = None) -> int:
    """Record until SIGINT/SIGTERM or ``options.duration``; finalise the bag; exit code."""
    topics = list(options.topics) + list(getattr(options, 'topic_list', []) or [])
    if getattr(options, 'exclude_deprecated', None):
        print('bag.py record: -x/--exclude is deprecated; use --exclude-regex', file=sys.stderr)
        options.exclude = options.exclude or options.exclude_deprecated
    if not (topics or options.all_topics or options.regex):
        print('bag.py record: give topics (--topics or positional), --regex or --all',
              file=sys.stderr)
        return 2
    try:
        for name, expression in (('--regex', options.regex),
                                 ('--exclude-regex', options.exclude)):
            if expression:
                re.compile(expression)
    except re.error as err:
        print(f'bag.py record: {name} {expression!r} is not a regular expression: {err}',
              file=sys.stderr)
        return 2
    overrides = None
    if getattr(options, 'qos_profile_overrides_path', None):
        try:
            overrides = load_qos_overrides(options.qos_profile_overrides_path)
        except BagReadError as err:
            print(f'bag.py record: {err}', file=sys.stderr)
            return 2
    for flag, value in (('--max-bag-size', options.max_bag_size),
                        ('--max-bag-duration', options.max_bag_duration),
                        ('--duration', options.duration)):
        if value < 0:
            print(f'bag.py record: {flag} must be >= 0, got {value}', file=sys.stderr)
            return 2
    if not options.flush_interval > 0:
        print(f'bag.py record: --flush-interval must be > 0, got {options.flush_interval}',
              file=sys.stderr)
        return 2
    stop = {'signal': None}

    def on_signal(signum, _frame):
        stop['signal'] = signum

    live = None
    if getattr(options, 'foxglove', None) is not None:
        from wmr_bag.live import LiveView, LiveViewError
        try:
            live = LiveView(options.foxglove, name=f'wmr bag.py record {options.output}')
        except LiveViewError as err:
            print(f'bag.py record: {err}', file=sys.stderr)
            return 2
        print(f'bag.py record: live view on ws://127.0.0.1:{live.port} (Foxglove: open '
              'connection, Foxglove WebSocket)', file=sys.stderr, flush=True)
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    context = rclpy.Context()
    rclpy.init(args=['bag_record'] + (ros_args or []), context=context,
               signal_handler_options=SignalHandlerOptions.NO)
    node = writer = recorder = None
    code = 0
    try:
        try:
            writer = BagWriter(options.output, flush_interval=options.flush_interval,
                               max_bag_size=options.max_bag_size,
                               max_bag_duration=options.max_bag_duration, exact_cdr=False)
        except (BagError, ValueError) as err:
            print(f'bag.py record: {err}', file=sys.stderr)
            return 2 if getattr(err, 'errno', None) == 17 else 1   # existing bag: bad input
        # The recorded topics are served by a StreamLoop (wmr_bag.streams: 0.4 of a core
        # where the executor took 1.07, 8 robots), and so is /clock with --use-sim-time: the node
        # itself stays on the system clock (its discovery timer never waits for /clock).
        node = Node('wmr_bag_recorder', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        loop = StreamLoop(node, executor)
        sim_clock = SimClock(loop) if options.use_sim_time else None
        recorder = Recorder(node, writer, topics, options.regex, options.all_topics,
                            options.exclude, options.discovery_period,
                            qos_overrides=overrides, sinks=[live] if live else [],
                            callback_group=loop.group,
                            now=sim_clock.now if sim_clock is not None else None,
                            status_path=getattr(options, 'status_file', None))
        node.get_logger().info(f'recording into {options.output}')
        end = time.monotonic() + options.duration if options.duration > 0 else None
        while stop['signal'] is None and (end is None or time.monotonic() < end):
            loop.spin_once(0.05)
    except BagError as err:
        print(f'bag.py record: {err}', file=sys.stderr)
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if recorder is not None:
            try:
                if code == 0:      # not after a write failed (e.g. a full disk)
                    recorder.drain()
            except BagError as err:
                print(f'bag.py record: {err}', file=sys.stderr)
                code = 1
            except Exception as err:  # noqa: BLE001 - the bag is finalised regardless
                print(f'bag.py record: could not take the queued messages: {err}',
                      file=sys.stderr)
            recorder.close()
        if writer is not None:
            try:
                writer.close()
            except BagError as err:
                print(f'bag.py record: {err}', file=sys.stderr)
                code = 1
            else:
                total = writer.message_count
                print(f'bag.py record: wrote {total} messages on {len(writer.topics)} topics '
                      f'to {options.output}', file=sys.stderr)
        if live is not None:
            live.close()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    return code
