"""Benchmark of latencies the tests no longer assert: what real time looks like on a machine.

Run: ``.venv/bin/python test/bench/bench_realtime.py [--repeats 20] [--sections 1,2,3]``.
The unit tests assert the properties (issue 23: no test depends on scheduling luck); these
are the timings that used to be wall-clock assertions in them, measured here instead:

1. A waiting executor beside an untaken message (wmr_common.direct_take): CPU seconds of the
   executor's thread and rounds of its wait loop in ``spin_once(timeout_sec=0.5)``, with
   ``NO_EVENT_CALLBACKS`` and with rclpy's default event handlers (test_direct_take.py used to
   assert CPU < 10 % of the wall time).
2. How long a ``cmd_vel`` takes to reach the physics of a sim_node that is in no executor
   (its physics thread takes commands itself; test_sim_node.py used to assert < 0.5 s).
3. ``bag.py play`` in its own process: error of the published gaps (DDS source timestamps)
   against the bag's, at rates 1 and 2, and the drift between the first and second halves
   (test_bag_play.py used to assert a median < 1 ms and at most 2 gaps > 5 ms, in up to 3
   attempts).

Figures depend on the machine and on what else runs on it; no assertion is made. Sections
1 and 2 run in this process, section 3 starts ``bag.py play`` once per repeat and rate.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[2]
BAG_PY = REPO / 'bringup_scripts' / 'bag.py'
GAPS = [0.05, 0.2, 0.1, 0.03, 0.25, 0.12, 0.08, 0.15]

from wmr_common.ros_isolation import script_environ  # noqa: E402


def _spin_until(executor, predicate, timeout=30.0):
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.02)
    return predicate()


def bench_waiting_executor(context, repeats):
    """Rows (handlers, CPU s median, CPU s max, rounds median) over ``repeats`` waits."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.subscription import Subscription
    from std_msgs.msg import String

    from wmr_common.direct_take import DirectTakeGroup, NO_EVENT_CALLBACKS, take_messages

    class Counting(DirectTakeGroup):
        rounds = 0

        def can_execute(self, entity):
            if isinstance(entity, Subscription):
                Counting.rounds += 1
            return super().can_execute(entity)

    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    rows = []
    for label, callbacks in (('NO_EVENT_CALLBACKS', NO_EVENT_CALLBACKS),
                             ("rclpy's defaults", None)):
        node = rclpy.create_node('bench_direct_take', context=context)
        executor = SingleThreadedExecutor(context=context)
        probe_executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        probe_node = rclpy.create_node('bench_direct_take_probe', context=context)
        probe_executor.add_node(probe_node)
        kwargs = {} if callbacks is None else {'event_callbacks': callbacks}
        sub = node.create_subscription(String, 'bench_chatter', lambda m: None, reliable,
                                       callback_group=Counting(), **kwargs)
        probe = []
        probe_node.create_subscription(String, 'bench_chatter', probe.append, reliable)
        pub = node.create_publisher(String, 'bench_chatter', reliable)
        cpu, rounds = [], []
        try:
            _spin_until(probe_executor, lambda: pub.get_subscription_count() == 2)
            for _ in range(repeats):
                probe.clear()
                pub.publish(String(data='waiting'))
                _spin_until(probe_executor, lambda: probe)
                Counting.rounds = 0
                start = time.thread_time()
                executor.spin_once(timeout_sec=0.5)
                cpu.append(time.thread_time() - start)
                rounds.append(Counting.rounds)
                take_messages(sub, lambda m: None)
        finally:
            executor.shutdown()
            probe_executor.shutdown()
            probe_node.destroy_node()
            node.destroy_node()
        rows.append((label, float(np.median(cpu)), max(cpu), float(np.median(rounds))))
    return rows


def bench_command_latency(context, repeats):
    """Latencies [s] from publishing a cmd_vel to the sim's physics holding it."""
    import rclpy
    from geometry_msgs.msg import Twist
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from wmr_sim.sim_node import SimNode

    sim = SimNode(context=context)
    node = rclpy.create_node('bench_commander', context=context)
    pub = node.create_publisher(Twist, 'cmd_vel',
                                QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
    latencies = []
    try:
        deadline = time.monotonic() + 30.0
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        for k in range(repeats):
            twist = Twist()
            twist.linear.x = 0.01 * (k % 50 + 1)
            sent = time.monotonic()
            pub.publish(twist)
            while sim.simulator.command[0] != twist.linear.x and time.monotonic() < sent + 10:
                time.sleep(0.0005)
            latencies.append(time.monotonic() - sent)
            time.sleep(0.05)
    finally:
        node.destroy_node()
        sim.destroy_node()
    return np.array(latencies)


def _play_bag(path):
    from rclpy.serialization import serialize_message

    from wmr_bag.writer import BagWriter
    from wmr_interfaces.msg import TriggerEvent

    with BagWriter(path) as writer:
        writer.add_topic('/timed', 'wmr_interfaces/msg/TriggerEvent')
        stamp = 1_000_000_000_000
        for k, gap in enumerate([0.0] + GAPS):
            stamp += int(gap * 1e9)
            writer.write('/timed', serialize_message(TriggerEvent(index=k)), stamp)
    return path


def bench_replay_gaps(context, rate, repeats, bag):
    """Per replay: (median |gap error|, max |gap error|, gaps > 5 ms, drift) [s]."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile

    from wmr_interfaces.msg import TriggerEvent

    rows = []
    for _ in range(repeats):
        node = rclpy.create_node('bench_replay_listener', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        sent = []
        node.create_subscription(TriggerEvent, '/timed',
                                 lambda m, info: sent.append(info['source_timestamp'] * 1e-9),
                                 QoSProfile(depth=50))
        proc = subprocess.Popen([sys.executable, str(BAG_PY), 'play', str(bag), '--topics',
                                 '/timed', '--rate', str(rate), '--wait-for-subscribers', '60'],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        try:
            _spin_until(executor, lambda: len(sent) == len(GAPS) + 1, 120.0)
            proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
            executor.shutdown()
            node.destroy_node()
        if len(sent) != len(GAPS) + 1:
            rows.append((float('nan'),) * 4)
            continue
        sent = np.array(sent)
        expected = np.array(GAPS) / rate
        error = np.abs(np.diff(sent) - expected)
        lateness = (sent - sent[0]) - np.concatenate([[0.0], np.cumsum(expected)])
        half = lateness.size // 2
        drift = np.median(lateness[half:]) - np.median(lateness[:half])
        rows.append((float(np.median(error)), float(error.max()),
                     int(np.count_nonzero(error > 0.005)), float(drift)))
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--repeats', type=int, default=10, help='repeats per case')
    parser.add_argument('--sections', default='1,2,3', help='which tables to print')
    args = parser.parse_args(argv)
    env = dict(os.environ)
    domain_id, lease = script_environ(env)
    os.environ.update(env)
    print(f'bench_realtime: ROS_DOMAIN_ID {domain_id}, {os.cpu_count()} cores, load '
          f'{open("/proc/loadavg").read().split()[:3]}')
    import rclpy

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    sections = {int(a) for a in args.sections.split(',')}
    try:
        if 1 in sections:
            print(f'\n1. A waiting executor beside an untaken message '
                  f'(spin_once 0.5 s, {args.repeats} waits)')
            print('| event handlers | CPU median [s] | CPU max [s] | wait rounds (median) |')
            print('|---|---:|---:|---:|')
            for label, median, worst, rounds in bench_waiting_executor(context, args.repeats):
                print(f'| {label} | {median:.4f} | {worst:.4f} | {rounds:.0f} |')
        if 2 in sections:
            lat = bench_command_latency(context, args.repeats) * 1e3
            print(f'\n2. cmd_vel to the physics of a sim_node in no executor '
                  f'({args.repeats} commands)')
            print('| median [ms] | p90 [ms] | max [ms] |')
            print('|---:|---:|---:|')
            print(f'| {np.median(lat):.1f} | {np.percentile(lat, 90):.1f} | {lat.max():.1f} |')
        if 3 in sections:
            with tempfile.TemporaryDirectory() as tmp:
                bag = _play_bag(pathlib.Path(tmp) / 'bag')
                print(f'\n3. bag.py play, published gaps against the bag ({args.repeats} '
                      f'replays per rate)')
                print('| rate | median gap error [ms] (median of replays) | worst gap error '
                      '[ms] | replays with > 2 gaps off by 5 ms | worst drift [ms] |')
                print('|---:|---:|---:|---:|---:|')
                for rate in (1.0, 2.0):
                    rows = np.array(bench_replay_gaps(context, rate, args.repeats, bag))
                    print(f'| {rate:g} | {1e3 * np.nanmedian(rows[:, 0]):.2f} | '
                          f'{1e3 * np.nanmax(rows[:, 1]):.1f} | '
                          f'{int(np.sum(rows[:, 2] > 2))} | '
                          f'{1e3 * np.nanmax(np.abs(rows[:, 3])):.1f} |')
    finally:
        rclpy.try_shutdown(context=context)
        if lease is not None:
            lease.release()
    return 0


if __name__ == '__main__':
    sys.exit(main())
