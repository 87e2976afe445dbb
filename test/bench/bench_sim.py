"""Benchmark of the simulated robot (wmr_sim): step cost, largest real-time factor, many robots.

Run: ``.venv/bin/python test/bench/bench_sim.py [--quick] [--factors 1,5,10,...]
[--robots 1,2,4,8] [--seconds 3] [--sections 1,2,3,4]``. Prints four tables:

1. Cost of one physics step of the core (``Simulator.step``) and of the odometry sample the
   node publishes, in microseconds (in this process, best of several repeats).
2. Largest real-time factor of one robot at 200 Hz physics and 100 Hz odometry on one core:
   the node runs as a separate process pinned with ``taskset -c 0`` with ``publish_clock``
   and increasing ``real_time_factor``; this process (pinned to the other core) subscribes
   ``/clock`` and ``odom`` as a controller would, and measures the achieved sim/wall ratio,
   the odometry rate in sim time and the node's CPU use.
3. Several robots, each a sim_node process in its own namespace (``__ns:=/robotN``), at real
   time (node clock): odometry rate, stamp age at reception and CPU per robot.
4. One robot at real time while an outsider floods ``cmd_vel``: odometry rate and stamp age
   with and without the flood.

Figures depend on the machine and on what else runs on it; no assertion is made.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import subprocess
import sys
import time
import timeit

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / 'wmr_sim'))

from wmr_common.ros_isolation import script_environ  # noqa: E402
from wmr_common.unicycle import step_exact  # noqa: E402
from wmr_sim.simulator import Simulator, SimulatorConfig  # noqa: E402

CLK_TCK = os.sysconf('SC_CLK_TCK')


def _best_us(fn, number=5000, repeat=5):
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def bench_step_cost():
    """Rows (case, microseconds) for the core step and the odometry sample."""
    rows = []
    state = np.array([0.0, 0.0, 0.1])
    rows.append(('unicycle.step_exact, one state', _best_us(
        lambda: step_exact(state, 0.5, 0.3, 0.005))))
    plain = Simulator(SimulatorConfig())
    plain.set_command(0.5, 0.3)
    rows.append(('Simulator.step, no obstacle', _best_us(plain.step)))
    three = Simulator(SimulatorConfig(), [[50, 0.1, 0.5], [60, -0.3, 0.5], [90, 0.4, 0.4]])
    three.set_command(0.5, 0.3)
    rows.append(('Simulator.step, 3 obstacles', _best_us(three.step)))
    full = Simulator(SimulatorConfig(accel_v_max=1.0, accel_omega_max=2.0, noise_std_xy=0.01,
                                     disturbance_std_v=0.02, disturbance_bias_omega=0.01),
                     [[50, 0.1, 0.5], [60, -0.3, 0.5], [90, 0.4, 0.4]])
    full.set_command(0.5, 0.3)
    rows.append(('Simulator.step, 3 obstacles + accel + disturbance', _best_us(full.step)))
    rows.append(('Simulator.odometry (noise on)', _best_us(full.odometry)))

    from wmr_common import conversions
    msg = conversions.odometry_message('odom', 'base_link')
    pose, twist = full.odometry()
    rows.append(('fill an Odometry message', _best_us(
        lambda: conversions.fill_odometry(msg, 123456789, pose, twist))))
    return rows


def _cpu_seconds(pid):
    try:
        with open(f'/proc/{pid}/stat') as f:
            fields = f.read().rsplit(')', 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / CLK_TCK
    except (OSError, IndexError):
        return float('nan')


def _start_sim(args, env, cpu=None, log=None):
    cmd = [sys.executable, '-m', 'wmr_sim.sim_node', '--ros-args'] + args
    if cpu is not None:
        cmd = ['taskset', '-c', str(cpu)] + cmd
    return subprocess.Popen(cmd, env=env, stdout=log or subprocess.DEVNULL,
                            stderr=subprocess.STDOUT)


def _stop(proc):
    if proc.poll() is None:
        proc.send_signal(2)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class _Probe:
    """A measuring node: latest /clock and odometry stamps per namespace."""

    def __init__(self, namespaces, clock=False):
        import rclpy
        from nav_msgs.msg import Odometry
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('bench_sim_probe', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.clock = []
        self.odom = {ns: [] for ns in namespaces}
        best_effort = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
        if clock:
            self.node.create_subscription(
                Clock, '/clock', lambda m: self.clock.append(
                    (time.monotonic(), m.clock.sec + m.clock.nanosec * 1e-9)), best_effort)
        for ns in namespaces:
            topic = f'{ns}/odom' if ns else 'odom'
            self.node.create_subscription(
                Odometry, topic, lambda m, ns=ns: self.odom[ns].append(
                    (time.time(), m.header.stamp.sec + m.header.stamp.nanosec * 1e-9)),
                QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE))

    def spin(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.005)

    def clear(self):
        self.clock.clear()
        for v in self.odom.values():
            v.clear()

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def bench_real_time_factor(factors, seconds, env):
    """Rows per requested factor K: achieved ratio, odometry rate in sim time, CPU."""
    os.sched_setaffinity(0, {1})
    rows = []
    for k in factors:
        proc = _start_sim(['-p', 'publish_clock:=true', '-p', f'real_time_factor:={k}'],
                          env, cpu=0)
        probe = _Probe([''], clock=True)
        try:
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline and not (probe.clock and probe.odom['']):
                probe.spin(0.1)           # start-up and discovery
            probe.spin(0.5)
            probe.clear()
            cpu0 = _cpu_seconds(proc.pid)
            w0 = time.monotonic()
            probe.spin(seconds)
            wall = time.monotonic() - w0
            cpu = (_cpu_seconds(proc.pid) - cpu0) / wall
            if len(probe.clock) < 2:
                rows.append((k, float('nan'), '-', 0.0, cpu))
                continue
            (wa, sa), (wb, sb) = probe.clock[0], probe.clock[-1]
            achieved = (sb - sa) / (wb - wa)
            stamps = np.array([s for _, s in probe.odom['']])
            # Odometry stays on the 10 ms grid of sim time (100 Hz in sim time), whatever the
            # wall rate; the probe may not take every sample at large K (share received).
            diffs = np.diff(stamps) / 0.01
            on_grid = bool(np.all(np.abs(diffs - np.round(diffs)) < 1e-4) and np.all(diffs > 0))
            span = stamps[-1] - stamps[0] if stamps.size > 1 else float('nan')
            received = stamps.size / (span / 0.01 + 1) if stamps.size > 1 else 0.0
            rate_sim = 'yes' if on_grid else 'NO'
            rows.append((k, achieved, rate_sim, received, cpu))
        finally:
            probe.close()
            _stop(proc)
    os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))
    return rows


def bench_robots(counts, seconds, env):
    """Rows per robot count N at real time: odom rate, stamp age, gaps, CPU per robot."""
    rows = []
    for n in counts:
        names = [f'/robot{i + 1}' for i in range(n)]
        procs = [_start_sim(['-r', f'__ns:={ns}'], env) for ns in names]
        probe = _Probe(names)
        try:
            deadline = time.monotonic() + 10.0 + n
            while time.monotonic() < deadline and not all(probe.odom.values()):
                probe.spin(0.1)           # start-up and discovery of every robot
            probe.spin(0.5)
            probe.clear()
            cpu0 = [_cpu_seconds(p.pid) for p in procs]
            w0 = time.monotonic()
            probe.spin(seconds)
            wall = time.monotonic() - w0
            cpu = [(_cpu_seconds(p.pid) - c) / wall for p, c in zip(procs, cpu0)]
            rates, ages, gaps = [], [], 0
            for ns in names:
                samples = np.array(probe.odom[ns])
                if samples.shape[0] < 2:
                    rates.append(0.0)
                    continue
                rates.append(samples.shape[0] / wall)
                ages.extend(samples[:, 0] - samples[:, 1])
                gaps += int(np.sum(np.diff(samples[:, 1]) > 0.015))
            ages = np.array(ages) * 1e3 if ages else np.array([np.nan])
            rows.append((n, min(rates), float(np.median(ages)), float(np.percentile(ages, 99)),
                         gaps, float(np.mean(cpu)), float(np.sum(cpu))))
        finally:
            probe.close()
            for p in procs:
                _stop(p)
    return rows


_FLOOD = """
import sys, time, rclpy
from geometry_msgs.msg import Twist
from rclpy.qos import QoSProfile, ReliabilityPolicy
rclpy.init()
node = rclpy.create_node('bench_flood')
pub = node.create_publisher(Twist, 'cmd_vel', QoSProfile(depth=10,
                            reliability=ReliabilityPolicy.RELIABLE))
msg = Twist()
msg.linear.x = 0.3
end = time.monotonic() + float(sys.argv[1])
count = 0
while time.monotonic() < end:
    pub.publish(msg)
    count += 1
print(count)
"""


def bench_flood(seconds, env):
    """One robot at real time while another process floods cmd_vel as fast as it can."""
    proc = _start_sim([], env, cpu=0)
    probe = _Probe([''])
    try:
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not probe.odom['']:
            probe.spin(0.1)
        rows = []
        for label, flood in (('no flood', False), ('cmd_vel flood', True)):
            probe.clear()
            flooder = None
            if flood:
                flooder = subprocess.Popen([sys.executable, '-c', _FLOOD, str(seconds + 1.0)],
                                           env=env, stdout=subprocess.PIPE, text=True)
                probe.spin(0.5)
                probe.clear()
            cpu0 = _cpu_seconds(proc.pid)
            w0 = time.monotonic()
            probe.spin(seconds)
            wall = time.monotonic() - w0
            cpu = (_cpu_seconds(proc.pid) - cpu0) / wall
            sent = float('nan')
            if flooder is not None:
                out, _ = flooder.communicate(timeout=30)
                sent = int(out.strip() or 0) / (seconds + 1.0)
            samples = np.array(probe.odom[''])
            ages = (samples[:, 0] - samples[:, 1]) * 1e3
            gaps = int(np.sum(np.diff(samples[:, 1]) > 0.015))
            rows.append((label, sent, samples.shape[0] / wall, float(np.median(ages)),
                         float(np.percentile(ages, 99)), gaps, cpu))
        return rows
    finally:
        probe.close()
        _stop(proc)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--factors', default='1,5,10,20,40,60,80,120,1000',
                        help='real-time factors to try (comma separated)')
    parser.add_argument('--robots', default='1,2,4,8', help='robot counts at real time')
    parser.add_argument('--seconds', type=float, default=3.0, help='measuring window [s]')
    parser.add_argument('--quick', action='store_true', help='few factors and robot counts')
    parser.add_argument('--sections', default='1,2,3,4', help='which tables to print')
    args = parser.parse_args(argv)
    seconds = args.seconds
    if args.quick:
        args.factors, args.robots, seconds = '1,10,1000', '1,4', 2.0
    env = dict(os.environ)
    domain_id, lease = script_environ(env)
    os.environ.update(env)
    print(f'bench_sim: ROS_DOMAIN_ID {domain_id}, {os.cpu_count()} cores, load '
          f'{open("/proc/loadavg").read().split()[:3]}')

    sections = {int(a) for a in args.sections.split(',')}
    if 1 in sections:
        _print_step_cost()
    if 2 in sections:
        _print_factors([float(f) for f in args.factors.split(',')], seconds, env)
    if 3 in sections:
        _print_robots([int(n) for n in args.robots.split(',')], seconds, env)
    if 4 in sections:
        _print_flood(seconds, env)
    if lease is not None:
        lease.release()
    return 0


def _print_step_cost():
    print('\n1. Step cost (in-process, best of 5)')
    print(f'| {"case":50s} | {"us":>7s} |')
    print(f'|{"-" * 52}|{"-" * 9}|')
    for case, us in bench_step_cost():
        print(f'| {case:50s} | {us:7.1f} |')


def _print_factors(factors, seconds, env):
    print(f'\n2. One robot, 200 Hz physics, 100 Hz odometry, sim process on core 0 '
          f'({seconds:g} s windows)')
    print('| requested K | achieved sim/wall | odom on 10 ms sim grid | odom taken by probe '
          '| sim CPU [core] |')
    print('|---:|---:|---:|---:|---:|')
    best = 0.0
    for k, achieved, rate, received, cpu in bench_real_time_factor(factors, seconds, env):
        if achieved >= 0.95 * k:
            best = max(best, k)
        print(f'| {k:g} | {achieved:.2f} | {rate} | {received:.0%} | {cpu:.2f} |')
    print(f'largest requested K reached within 5%: {best:g}')


def _print_robots(counts, seconds, env):
    print(f'\n3. Robots in separate namespaces at real time ({seconds:g} s windows)')
    print('| robots | min odom rate [Hz] | stamp age median [ms] | p99 [ms] | gaps > 15 ms '
          '| CPU per robot [core] | CPU total [core] |')
    print('|---:|---:|---:|---:|---:|---:|---:|')
    for n, rate, age, age99, gaps, cpu, total in bench_robots(counts, seconds, env):
        print(f'| {n} | {rate:.1f} | {age:.2f} | {age99:.2f} | {gaps} | {cpu:.3f} '
              f'| {total:.2f} |')


def _print_flood(seconds, env):
    print(f'\n4. Command flood: sim on core 0 at real time, an outsider publishing cmd_vel '
          f'as fast as it can ({seconds:g} s windows)')
    print('| case | cmd_vel sent [msg/s] | odom rate [Hz] | stamp age median [ms] | p99 [ms] '
          '| gaps > 15 ms | sim CPU [core] |')
    print('|---|---:|---:|---:|---:|---:|---:|')
    for label, sent, rate, age, age99, gaps, cpu in bench_flood(seconds, env):
        print(f'| {label} | {sent:.0f} | {rate:.1f} | {age:.2f} | {age99:.2f} | {gaps} '
              f'| {cpu:.2f} |')


if __name__ == '__main__':
    sys.exit(main())
