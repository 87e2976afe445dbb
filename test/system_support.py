"""Helpers of the system tests: run_scenario as a subprocess, bags read independently, /proc.

The system tests run real processes over real DDS in a leased ROS domain. Bags are read here
with rosbags and with the mcap library (decoded by rclpy), not with the project's own bag code,
so that the checks do not share its mistakes. Processes are found through ``/proc``: a child
of a test carries the test's ``ROS_DOMAIN_ID`` in its initial environment, which the pytest
process itself does not (the root conftest sets it after start-up), so "no process of this
domain is left" is an exact orphan check.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import signal
import subprocess
import sys
import threading
import time
from typing import Callable, Iterator

import yaml

ROOT = pathlib.Path(__file__).resolve().parents[1]
BRINGUP = ROOT / 'bringup_scripts'
RUN_SCENARIO = BRINGUP / 'run_scenario.py'
BAG_SCRIPT = BRINGUP / 'bag.py'
SCENARIOS = BRINGUP / 'scenarios'

from wmr_bringup.supervisor import ros_args, Supervisor  # noqa: E402,F401

#: A short straight scenario (6 s at 0.5 m/s; the obstacle is off the path, the plan straight).
SHORT_SCENARIO = {
    'name': 'short',
    'frame_id': 'odom',
    'reference': {'type': 'line', 'start': [0.0, 0.0], 'heading': 0.0, 'speed': 0.5,
                  'duration': 6.0},
    'obstacles': [{'x': 1.5, 'y': 0.55, 'radius': 0.2}],
    'robot': {'radius': 0.2, 'initial_pose': [0.0, 0.0, 0.0]},
    'limits': {'v_min': -0.2, 'v_max': 1.0, 'omega_min': -1.5, 'omega_max': 1.5},
    'planner': {'margin': 0.1, 'nodes': 30},
}


def write_scenario(path: pathlib.Path, data: dict) -> pathlib.Path:
    """Write a scenario mapping as YAML; return the path."""
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@contextlib.contextmanager
def domain_environ() -> Iterator[tuple[int, dict]]:
    """Lease a ROS domain for a module-scoped fixture; yield (domain id, environment)."""
    from wmr_common.ros_isolation import isolated_environ, lease_domain_id
    with lease_domain_id() as lease:
        env = isolated_environ(lease.domain_id)
        yield lease.domain_id, env


# -- processes ---------------------------------------------------------------------------------

def _environ_of(pid: int) -> bytes:
    try:
        return pathlib.Path(f'/proc/{pid}/environ').read_bytes()
    except OSError:
        return b''


def _cmdline_of(pid: int) -> str:
    try:
        raw = pathlib.Path(f'/proc/{pid}/cmdline').read_bytes()
    except OSError:
        return ''
    return raw.replace(b'\0', b' ').decode(errors='replace').strip()


def _is_zombie(pid: int) -> bool:
    try:
        stat = pathlib.Path(f'/proc/{pid}/stat').read_text()
    except OSError:
        return True
    return stat.rsplit(')', 1)[-1].split()[0] == 'Z'


def domain_processes(domain_id: int, exclude: tuple[int, ...] = ()) -> dict[int, str]:
    """Live processes started in ``domain_id`` (by their initial environment): pid -> cmdline."""
    needle = f'ROS_DOMAIN_ID={domain_id}'.encode()
    found = {}
    skip = {os.getpid(), *exclude}
    for entry in pathlib.Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) in skip:
            continue
        pid = int(entry.name)
        if needle in _environ_of(pid).split(b'\0') and not _is_zombie(pid):
            found[pid] = _cmdline_of(pid)
    return found


def processes_matching(*needles: str) -> dict[int, str]:
    """Live processes whose command line contains every one of ``needles``: pid -> cmdline."""
    found = {}
    for entry in pathlib.Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        cmdline = _cmdline_of(int(entry.name))
        if cmdline and all(n in cmdline for n in needles) and not _is_zombie(int(entry.name)):
            found[int(entry.name)] = cmdline
    return found


def wait_until(condition: Callable[[], bool], timeout: float, period: float = 0.1) -> bool:
    """Poll ``condition`` until it holds (True) or ``timeout`` seconds pass (False)."""
    end = time.monotonic() + timeout
    while True:
        if condition():
            return True
        if time.monotonic() > end:
            return False
        time.sleep(period)


class Watcher(threading.Thread):
    """Record every process of a domain seen while it runs (pid -> cmdline)."""

    def __init__(self, domain_id: int, exclude: tuple[int, ...] = (), period: float = 0.05):
        super().__init__(daemon=True)
        self.domain_id = domain_id
        self.exclude = exclude
        self.period = period
        self.seen: dict[int, str] = {}
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.is_set():
            for pid, cmdline in domain_processes(self.domain_id, self.exclude).items():
                # A process caught while it starts or exits has an empty cmdline (no mm yet,
                # or none any more); it must not overwrite what an earlier look saw (a planner
                # seen last mid-exit was once recorded as '' and "never seen").
                if cmdline or pid not in self.seen:
                    self.seen[pid] = cmdline
            self._halt.wait(self.period)

    def stop(self) -> dict[int, str]:
        self._halt.set()
        self.join(timeout=5.0)
        return self.seen


class LineReader(threading.Thread):
    """Collect a pipe's lines in a thread; wait for a line containing some text."""

    def __init__(self, stream) -> None:
        super().__init__(daemon=True)
        self.stream = stream
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self.start()

    def run(self) -> None:
        for line in self.stream:
            with self._cond:
                self.lines.append(line.rstrip('\n'))
                self._cond.notify_all()

    def wait_for(self, text: str, timeout: float) -> bool:
        end = time.monotonic() + timeout
        with self._cond:
            while not any(text in line for line in self.lines):
                left = end - time.monotonic()
                if left <= 0 or not self.is_alive():
                    return any(text in line for line in self.lines)
                self._cond.wait(min(left, 0.2))
            return True

    @property
    def text(self) -> str:
        with self._cond:
            return '\n'.join(self.lines)


class ScenarioProcess:
    """``run_scenario.py`` as a running subprocess with its stdout and stderr collected."""

    def __init__(self, args: list[str], env: dict | None = None, figure: bool = False) -> None:
        # No figure.png unless the test reads it (``figure``): 1.5 s of CPU a robot less, the
        # same summary.json (``--no-figure``).
        if not figure and args and not args[0].startswith('-') and '--no-figure' not in args:
            args = [args[0], '--no-figure', *args[1:]]
        self.started = time.monotonic()
        self.proc = subprocess.Popen([sys.executable, str(RUN_SCENARIO), *args],
                                     env=dict(os.environ if env is None else env),
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, cwd=ROOT)
        self.stdout = LineReader(self.proc.stdout)
        self.stderr = LineReader(self.proc.stderr)
        self.wall = None

    def wait(self, timeout: float) -> int:
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(f'run_scenario did not end within {timeout} s;\nstdout:\n'
                                 f'{self.stdout.text}\nstderr:\n{self.stderr.text}') from None
        self.stdout.join(5.0)
        self.stderr.join(5.0)
        self.wall = time.monotonic() - self.started
        return code

    def signal(self, signum: int) -> None:
        self.proc.send_signal(signum)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    @property
    def output(self) -> str:
        return f'stdout:\n{self.stdout.text}\nstderr:\n{self.stderr.text}'


def run_scenario(args: list[str], env: dict | None = None, timeout: float = 180.0,
                 figure: bool = False) -> tuple[int, ScenarioProcess]:
    """Run ``run_scenario.py args`` to its end; return (exit code, the process record)."""
    proc = ScenarioProcess(args, env, figure=figure)
    return proc.wait(timeout), proc


# -- bags, read independently --------------------------------------------------------------------

def read_bag(path: pathlib.Path) -> dict[str, list[tuple[int, object]]]:
    """Every message of a rosbag2 bag by topic, decoded by rosbags: topic -> [(log ns, msg)]."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import get_typestore, Stores

    out: dict[str, list[tuple[int, object]]] = {}
    with AnyReader([pathlib.Path(path)],
                   default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        for connection, log_ns, raw in reader.messages():
            out.setdefault(connection.topic, []).append(
                (log_ns, reader.deserialize(raw, connection.msgtype)))
    for rows in out.values():
        rows.sort(key=lambda row: row[0])
    return out


def publish_times(path: pathlib.Path, topics: tuple[str, ...]) -> dict[str, list[tuple[int, int]]]:
    """(log ns, publish ns) of each message of ``topics``, by topic in log order (mcap library).

    The publish time is the DDS source timestamp the recorder kept: when the publisher sent
    the message, whatever the recorder's own delay in taking it.
    """
    from mcap.reader import make_reader

    out: dict[str, list[tuple[int, int]]] = {t: [] for t in topics}
    for file in sorted(pathlib.Path(path).glob('*.mcap')):
        with open(file, 'rb') as stream:
            for _, channel, message in make_reader(stream).iter_messages(topics=list(topics)):
                out[channel.topic].append((message.log_time, message.publish_time))
    for rows in out.values():
        rows.sort()
    return out


def read_bag_mcap(path: pathlib.Path, decode: dict[str, type] | None = None
                  ) -> tuple[dict[str, int], dict[str, list], str]:
    """Read a bag's .mcap files with the mcap library.

    Returns (message count by topic, messages of the topics in ``decode`` deserialised by
    rclpy into the given types, the file header's profile).
    """
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message

    counts: dict[str, int] = {}
    decoded: dict[str, list] = {t: [] for t in (decode or {})}
    profile = ''
    for file in sorted(pathlib.Path(path).glob('*.mcap')):
        with open(file, 'rb') as stream:
            reader = make_reader(stream)
            profile = reader.get_header().profile
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                if decode and channel.topic in decode:
                    assert channel.message_encoding == 'cdr'
                    assert schema.encoding == 'ros2msg'
                    decoded[channel.topic].append(
                        deserialize_message(message.data, decode[channel.topic]))
    return counts, decoded, profile


def stamp(header) -> float:
    """Seconds of a header stamp."""
    return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)


def first_publish_by_stamp(path: pathlib.Path, topic: str, msg_type: type) -> dict[int, int]:
    """Header stamp [ns] -> the DDS publish time [ns] of its first message on ``topic``.

    Read with the mcap library and decoded by rclpy. A sample lockstep's sim published again
    (its repeat of a sample no controller answered yet) keeps its first publish time.
    """
    from mcap.reader import make_reader
    from rclpy.serialization import deserialize_message

    out: dict[int, int] = {}
    for file in sorted(pathlib.Path(path).glob('*.mcap')):
        with open(file, 'rb') as stream:
            for _, _, message in make_reader(stream).iter_messages(topics=[topic]):
                header = deserialize_message(message.data, msg_type).header
                key = header.stamp.sec * 1_000_000_000 + header.stamp.nanosec
                out[key] = min(out.get(key, message.publish_time), message.publish_time)
    return out


def messages_on_disk(bag: pathlib.Path) -> dict[str, int]:
    """Message count by topic of what a recording bag has written to disk so far (mcap).

    Reads the unfinished ``.mcap`` files as a stream up to their last complete record (the
    recorder writes its open chunk out at least every flush interval): no copy, no recovery,
    no deserialisation, so a wait loop can call it often on a loaded machine (a recovered
    copy read with rosbags took 6-25 s a call there).
    """
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    counts: dict[str, int] = {}
    for file in sorted(pathlib.Path(bag).glob('*.mcap')):
        topics: dict[int, str] = {}
        try:
            with open(file, 'rb') as stream:
                for record in StreamReader(stream).records:
                    if isinstance(record, Channel):
                        topics[record.id] = record.topic
                    elif isinstance(record, Message):
                        topic = topics.get(record.channel_id, '')
                        counts[topic] = counts.get(topic, 0) + 1
        except Exception:  # noqa: BLE001 - the file ends mid-record (it is being written)
            pass
    return counts


#: Wall-time fields (``Trajectory.solve_time``): left out when two runs are compared.
WALL_FIELDS = ('solve_time',)


def message_values(msg: object, exclude: tuple[str, ...] = WALL_FIELDS) -> object:
    """Return a message as nested plain values (arrays as lists), ``exclude`` fields left out."""
    if hasattr(msg, '__dataclass_fields__'):
        return {f: message_values(getattr(msg, f), exclude) for f in msg.__dataclass_fields__
                if f not in exclude}
    if hasattr(msg, 'tolist'):
        return msg.tolist()
    if isinstance(msg, (list, tuple)):
        return [message_values(m, exclude) for m in msg]
    return msg


def messages_by_stamp(rows: list, exclude: tuple[str, ...] = WALL_FIELDS) -> dict[int, object]:
    """Return messages (:func:`message_values`) by header stamp [ns], each stamp once.

    A sample published again (lockstep's repeat) must be the same message.
    """
    out: dict[int, object] = {}
    for _, msg in rows:
        key = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        value = message_values(msg, exclude)
        assert out.setdefault(key, value) == value, f'two different messages at stamp {key}'
    return out


def assert_runs_repeat(first: dict, second: dict, least: dict[str, int],
                       exclude: tuple[str, ...] = WALL_FIELDS, ns: str = '') -> None:
    """Assert that two lockstep runs' bags (:func:`read_bag`) repeat message for message.

    For each stamped topic of ``least`` (names under the robot's namespace ``ns``: '' or
    ``/robot1``), in order: at least ``least[topic]`` header stamps common to both runs (a
    bag's ends may differ), the same message at every common stamp (``exclude`` fields left
    out), and on ``wmr/events`` and ``wmr/trajectory`` the very same stamps. Then ``cmd_vel``
    (no stamp): one command per event of the first run, the same commands in the same order
    in both.
    """
    for name, count in least.items():
        topic = f'{ns}/{name.lstrip("/")}'
        a = messages_by_stamp(first[topic], exclude)
        b = messages_by_stamp(second[topic], exclude)
        common = sorted(set(a) & set(b))
        assert len(common) >= count, (topic, len(common))
        different = [s for s in common if a[s] != b[s]]
        assert not different, f'{topic}: {len(different)} of {len(common)} stamps differ, ' \
                              f'first at {different[0] * 1e-9:.3f} s'
        if topic in (f'{ns}/wmr/events', f'{ns}/wmr/trajectory'):
            assert set(a) == set(b), (topic, sorted(set(a) ^ set(b)))
    a_cmd = [message_values(m, exclude) for _, m in first[f'{ns}/cmd_vel']]
    b_cmd = [message_values(m, exclude) for _, m in second[f'{ns}/cmd_vel']]
    assert len(a_cmd) == len(first[f'{ns}/wmr/events']) and a_cmd == b_cmd
