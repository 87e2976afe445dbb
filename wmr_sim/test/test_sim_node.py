"""Node-level tests of sim_node with real rclpy in-process (private context, leased domain)."""

import math
import os
import subprocess
import sys
import time

from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
import numpy as np
import pytest
from rcl_interfaces.msg import Log
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import UInt32
from std_srvs.srv import Trigger

from wmr_common import conversions
from wmr_common.unicycle import step_exact, wrap_angle
from wmr_sim import pacing
from wmr_sim.sim_node import ParameterError, SimNode

RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
# rcl's own /rosout profile (reliable, transient local, 1000 deep): the node's log lines as
# messages. Read there, not from stderr: pytest's capfd reads and truncates a file that the
# sim's threads write to at the same time, and a line written in between is lost.
ROSOUT = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.TRANSIENT_LOCAL)


class Harness:
    """A sim node, a test node and one executor, all torn down by :meth:`close`."""

    def __init__(self, context, stamped=False, **params):
        self.context = context
        overrides = [Parameter(k, value=v) for k, v in params.items()]
        overrides.append(Parameter('enable_stamped_cmd_vel', value=stamped))
        self.stamped = stamped
        self.sim = SimNode(context=context, parameter_overrides=overrides)
        self.node = rclpy.create_node('sim_test_client', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.sim)
        self.executor.add_node(self.node)
        self.odom, self.truth, self.collisions, self.clock = [], [], [], []
        self.cmd = self.node.create_publisher(TwistStamped if stamped else Twist, 'cmd_vel',
                                              QoSProfile(depth=10,
                                                         reliability=ReliabilityPolicy.RELIABLE))
        self.node.create_subscription(Odometry, 'odom', self.odom.append, RELIABLE)
        self.node.create_subscription(Odometry, 'sim/ground_truth', self.truth.append, RELIABLE)
        self.node.create_subscription(UInt32, 'sim/collisions',
                                      lambda m: self.collisions.append(m.data), LATCHED)
        self.log = []                     # the sim's /rosout lines
        self.node.create_subscription(
            Log, '/rosout', lambda m: m.name == self.sim.get_name() and self.log.append(m.msg),
            ROSOUT)

    def logged(self, text):
        """How many of the sim's log lines so far contain ``text``."""
        return sum(text in line for line in self.log)

    def spin_until(self, predicate, timeout=30.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return predicate()

    def connect(self, truth=False):
        assert self.spin_until(lambda: self.cmd.get_subscription_count() > 0
                               and len(self.odom) > 0 and (len(self.truth) > 0 or not truth)), \
            'cmd_vel/odom never connected'

    def count(self, twist, since=0):
        """Odometry samples from index ``since`` on whose twist is ``twist``."""
        return sum(tuple(conversions.twist_from_odometry(m)) == twist for m in self.odom[since:])

    def send(self, v, omega):
        twist = Twist()
        twist.linear.x = float(v)
        twist.angular.z = float(omega)
        if self.stamped:
            msg = TwistStamped()
            msg.header.stamp = self.node.get_clock().now().to_msg()
            msg.twist = twist
            self.cmd.publish(msg)
        else:
            self.cmd.publish(twist)

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.sim.destroy_node()


@pytest.fixture
def harness(rclpy_context):
    made = []

    def make(**kwargs):
        h = Harness(rclpy_context, **kwargs)
        made.append(h)
        return h
    try:
        yield make
    finally:
        for h in made:
            h.close()


def _on_grid(stamps, period_ns):
    """Whether ``stamps`` increase and all lie on one grid of ``period_ns`` (one anchor).

    The sim's odometry publisher keeps its last 10 samples (reliable, as a base driver): a
    reader whose DDS threads are not scheduled for 10 periods loses the oldest, which is this
    test process's scheduling, not the sim's. Dropped or re-anchored physics time shows as
    stamps off the grid of the first (the node clock's anchor is where the clock was).
    """
    return bool(np.all(np.diff(stamps) > 0) and np.all((stamps - stamps[0]) % period_ns == 0))


def _samples(msgs):
    """Stamps [ns], poses (N, 3) and twists (N, 2) of odometry messages."""
    stamps = np.array([conversions.ns_from_time(m.header.stamp) for m in msgs])
    poses = np.array([conversions.pose_from_odometry(m) for m in msgs])
    twists = np.array([conversions.twist_from_odometry(m) for m in msgs])
    return stamps, poses, twists


def _pose_error(a, b):
    return max(abs(a[0] - b[0]), abs(a[1] - b[1]), abs(wrap_angle(a[2] - b[2])))


def _groups(twists):
    """Consecutive runs of equal twists: [(twist, count), ...]."""
    runs = []
    for tw in map(tuple, twists):
        if runs and runs[-1][0] == tw:
            runs[-1][1] += 1
        else:
            runs.append([tw, 1])
    return [(tw, n) for tw, n in runs]


@pytest.mark.parametrize('stamped, odom_rate', [(False, 200.0), (True, 100.0)])
def test_odometry_matches_exact_kinematics(harness, stamped, odom_rate):
    """Commands in, odometry out; poses equal the exact unicycle over the reported stamps.

    Each phase lasts until its samples have arrived (a wait on a condition; the timeouts only
    bound a hang), so a stall of this process under load cannot cut a phase short.
    """
    initial = [0.5, -0.3, 0.2]
    h = harness(stamped=stamped, initial_pose=initial, odom_rate=odom_rate)
    dt_ns = 5_000_000
    every = round(200.0 / odom_rate)
    per_second = round(odom_rate)
    h.connect(truth=True)
    h.odom.clear()                        # both readers from here, a few samples apart at most
    h.truth.clear()
    assert h.spin_until(lambda: len(h.odom) >= per_second // 5, timeout=30.0)    # 0.2 s
    h.send(0.6, 0.8)
    assert h.spin_until(lambda: h.count((0.6, 0.8)) >= per_second // 2, timeout=30.0)
    h.send(1.5, -2.0)                     # outside U_c: applied as (1.0, -1.5)
    assert h.spin_until(lambda: h.count((1.0, -1.5)) >= per_second // 2, timeout=30.0)
    for _ in range(3):
        h.send(math.nan, 0.3)             # rejected: the robot keeps (1.0, -1.5)
        h.send(0.2, math.inf)
    # Once the sim has rejected them (its error line), 0.6 s more of odometry.
    assert h.spin_until(lambda: h.logged('rejected non-finite cmd_vel'), timeout=30.0), h.log
    after = len(h.odom)
    assert h.spin_until(lambda: len(h.odom) - after >= 0.6 * per_second, timeout=30.0)
    stamps, poses, twists = _samples(h.odom)

    assert _on_grid(stamps, every * dt_ns), 'odometry not on its exact period grid'
    contiguous = bool(np.all(np.diff(stamps) == every * dt_ns))
    lost = round((stamps[-1] - stamps[0]) / (every * dt_ns)) + 1 - len(stamps)
    print(f'{len(stamps)} samples, {lost} lost by the reader')
    runs = _groups(twists)
    assert [tw for tw, _ in runs] == [(0.0, 0.0), (0.6, 0.8), (1.0, -1.5)], runs
    b_from = len(stamps) - runs[2][1]
    assert (stamps[-1] - stamps[b_from]) * 1e-9 > 0.6, \
        'the last good command was not kept after NaN'
    assert b_from < after, 'the rejected commands came after the last run'
    assert np.allclose(poses[0], initial, atol=1e-12)

    # Chain: each sample is the exact arc from the previous one over the stamp difference.
    # Where the command changed between two samples it took effect at one of the physics
    # steps between them (the middle step with odometry every 2 steps, any step of a
    # stretch the reader lost): one of those splits must match exactly.
    for k in range(1, len(stamps)):
        steps = round((stamps[k] - stamps[k - 1]) / dt_ns)
        span = steps * 0.005
        if tuple(twists[k]) == tuple(twists[k - 1]) or steps == 1:
            expected = [step_exact(poses[k - 1], *twists[k], span)]
        else:
            expected = [step_exact(step_exact(poses[k - 1], *twists[k - 1], j * 0.005),
                                   *twists[k], span - j * 0.005) for j in range(steps)]
        assert min(_pose_error(poses[k], e) for e in expected) < 1e-6, k
    # Whole run from the initial pose: at rest, then A for its measured duration, then B
    # (A's duration is its sample count where no sample of the reader's was lost).
    if every == 1 and contiguous:
        t_a = runs[1][1] * 0.005
        t_b = (stamps[-1] - stamps[runs[0][1] - 1]) * 1e-9 - t_a
        final = step_exact(step_exact(initial, 0.6, 0.8, t_a), 1.0, -1.5, t_b)
        assert _pose_error(poses[-1], final) < 1e-6
    # Noise is off: odometry equals the ground truth at the same stamps. The two readers were
    # cleared together and the spin may end a few samples apart: every sample of the window
    # both cover is in both, unless one of the readers lost it (see _on_grid).
    assert h.spin_until(lambda: h.truth and conversions.ns_from_time(
        h.truth[-1].header.stamp) >= stamps[-1], timeout=30.0)
    t_stamps, t_poses, _ = _samples(h.truth)
    common, i, j = np.intersect1d(stamps, t_stamps, return_indices=True)
    both = stamps[(stamps >= max(stamps[0], t_stamps[0]))
                  & (stamps <= min(stamps[-1], t_stamps[-1]))]
    period = every * dt_ns
    assert _on_grid(t_stamps, period) and (t_stamps[0] - stamps[0]) % period == 0
    assert len(stamps) // 2 < common.size <= both.size
    if contiguous and np.all(np.diff(t_stamps) == period):
        assert common.size == both.size
    assert np.array_equal(poses[i], t_poses[j])
    # Six bad commands, one throttled error line.
    assert h.logged('rejected non-finite cmd_vel') == 1, h.log


def test_reset_service_and_collisions_from_topic(harness):
    h = harness(initial_pose=[0.0, 0.0, 0.0], robot_radius=0.2, obstacles=[3.0, 3.0, 0.5])
    obstacles_pub = h.node.create_publisher(
        conversions.ObstacleArray, 'wmr/obstacles', LATCHED)
    client = h.node.create_client(Trigger, 'sim/reset')
    obstacles_pub.publish(conversions.obstacles_to_message([[0.6, 0.0, 0.2]]))
    h.connect()
    assert h.spin_until(lambda: len(h.sim.simulator.obstacles) == 1
                        and h.sim.simulator.obstacles[0].x == 0.6)
    assert h.spin_until(lambda: h.collisions) and h.collisions[-1] == 0   # latched count
    h.send(1.0, 0.0)                      # contact at x > 0.2: one onset, not one per step
    assert h.spin_until(lambda: h.collisions and h.collisions[-1] == 1)
    # Through the obstacle and out (x > 0.5 m after about 0.5 s at 1 m/s; a stall of the
    # process under load delays the odometry, so wait for it): still one onset.
    assert h.spin_until(lambda: conversions.pose_from_odometry(h.odom[-1])[0] > 0.5,
                        timeout=30.0), conversions.pose_from_odometry(h.odom[-1])
    # The sim's own count (read from it, not waited for on the topic): contact from x = 0.2 m,
    # so 60 physics steps and more in contact by now, and one onset.
    with h.sim._lock:
        assert h.sim.simulator.collision_count == 1

    assert client.wait_for_service(timeout_sec=5.0)
    future = client.call_async(Trigger.Request())
    assert h.spin_until(future.done)
    assert future.result().success and 'initial pose' in future.result().message
    h.odom.clear()                        # samples still in flight may predate the reset
    assert h.spin_until(lambda: h.odom and np.allclose(
        conversions.pose_from_odometry(h.odom[-1]), 0.0))
    first = len(h.odom) - 1
    assert h.spin_until(lambda: len(h.odom) - first >= 30, timeout=30.0)      # 0.3 s
    stamps, poses, twists = _samples(h.odom[first:])
    assert stamps.size >= 30 and np.all(np.diff(stamps) > 0)
    assert np.all(poses == 0.0) and np.all(twists == 0.0)     # at rest at the initial pose
    assert h.collisions[-1] == 0


def test_command_timeout_stops_the_robot(harness):
    h = harness(cmd_vel_timeout=0.2, odom_rate=200.0)
    h.connect()
    h.send(0.5, 0.0)
    # Until the robot moved and then stood for 0.2 s (40 samples) after its last motion.
    assert h.spin_until(lambda: h.count((0.5, 0.0)) > 0
                        and h.count((0.5, 0.0), since=len(h.odom) - 40) == 0, timeout=30.0)
    stamps, poses, twists = _samples(h.odom)
    moving = np.flatnonzero(twists[:, 0] > 0)
    assert moving.size == 40, moving.size   # exactly 0.2 s of motion at 5 ms steps
    assert np.all(twists[moving[-1] + 1:] == 0.0)
    assert poses[-1, 0] == pytest.approx(0.5 * 0.2, abs=1e-9)


def test_invalid_parameters_rejected_at_start_and_at_runtime(rclpy_context):
    with pytest.raises(ParameterError, match=r"'v_min'.*v_min < v_max"):
        SimNode(context=rclpy_context, parameter_overrides=[Parameter('v_min', value=2.0)])
    with pytest.raises(ParameterError, match=r"'odom_rate'.*whole number"):
        SimNode(context=rclpy_context, parameter_overrides=[Parameter('odom_rate', value=30.0)])
    with pytest.raises(ParameterError, match=r"'robot_radius'.*\[0, 100\]"):
        SimNode(context=rclpy_context,
                parameter_overrides=[Parameter('robot_radius', value=-1.0)])
    node = SimNode(context=rclpy_context, parameter_overrides=[
        Parameter('physics_rate', value=400), Parameter('initial_pose', value=[1, 2, 0])])
    try:
        assert node.simulator.dt == pytest.approx(0.0025)          # integer accepted as float
        assert node.simulator.config.initial_state == (1.0, 2.0, 0.0)
        bad = node.set_parameters([Parameter('v_max', value=-5.0)])[0]
        assert not bad.successful and 'v_min < v_max' in bad.reason
        ro = node.set_parameters([Parameter('physics_rate', value=100.0)])[0]
        assert not ro.successful
        ok = node.set_parameters([Parameter('v_max', value=0.5),
                                  Parameter('obstacles', value=[1.0, 1.0, 0.3])])
        assert all(r.successful for r in ok)
        assert node.simulator.config.limits.v_max == 0.5
        assert len(node.simulator.obstacles) == 1
    finally:
        node.destroy_node()


def test_invalid_parameter_stops_the_process(ros_domain):
    proc = subprocess.run(
        [sys.executable, '-m', 'wmr_sim.sim_node', '--ros-args', '-p', 'physics_rate:=-1'],
        capture_output=True, text=True, timeout=60, env=dict(os.environ))
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, out
    assert "'physics_rate'" in out and '[1, 10000]' in out, out
    assert 'Traceback' not in out and len(out.strip().splitlines()) == 1, out


def test_sim_time_runs_on_its_own_clock_at_the_factor(rclpy_context):
    """publish_clock: /clock, odometry stamps and a sim-time listener all follow the physics.

    Real time because the sim's own clock is paced on the wall clock. How fast sim time runs
    is the pacer's arithmetic (test_pacing.py, on clock readings given by hand); here the node
    is asserted to pace with the factor it was given and never to run ahead of it, which holds
    under any load. The achieved ratio on a machine is a benchmark (test/bench/bench_sim.py,
    section 2), not an assertion: a loaded machine slows sim time down by design.
    """
    before = time.monotonic()
    sim = SimNode(context=rclpy_context, parameter_overrides=[
        Parameter('publish_clock', value=True), Parameter('real_time_factor', value=5.0)])
    listener = rclpy.create_node('sim_time_listener', context=rclpy_context,
                                 parameter_overrides=[Parameter('use_sim_time', value=True)])
    executor = SingleThreadedExecutor(context=rclpy_context)
    clock = []
    odom = []
    try:
        listener.create_subscription(
            Clock, '/clock', lambda m: clock.append((time.monotonic(),
                                                     conversions.ns_from_time(m.clock))),
            QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
        listener.create_subscription(Odometry, 'odom', odom.append, RELIABLE)
        executor.add_node(sim)
        executor.add_node(listener)
        assert isinstance(sim._pacer, pacing.OwnClockPacer) and sim._pacer.factor == 5.0
        deadline = time.monotonic() + 60.0           # bounds a hang; 0.8 s when idle
        while time.monotonic() < deadline and not (clock and clock[-1][1] >= 4_000_000_000):
            executor.spin_once(timeout_sec=0.01)
        assert clock and clock[-1][1] >= 4_000_000_000, 'sim time did not reach 4 s'
        walls = np.array([c[0] for c in clock])
        sims = np.array([c[1] for c in clock]) * 1e-9
        assert np.all(np.diff(sims) > 0), '/clock is not monotonic'
        # Never ahead of the factor: sim time at reception <= 5 x the wall time since start.
        assert np.all(sims <= 5.0 * (walls - before) + 1e-9), np.max(sims - 5.0 * (walls - before))
        with sim._lock:
            now, sim_now, steps = time.monotonic(), sim.stamp_ns(), sim.simulator.steps
        assert sim_now * 1e-9 <= 5.0 * (now - before)
        assert sim_now == round(steps * 0.005 * 1e9)                   # sim time is the steps
        print(f'x{(sims[-1] - sims[0]) / (walls[-1] - walls[0]):.2f} of wall time')
        # A node on sim time follows the /clock the sim publishes, and the odometry gets
        # there too (its own subscriptions: they may be served later than this /clock one).
        while time.monotonic() < deadline and not (
                listener.get_clock().now().nanoseconds >= 3_900_000_000 and odom
                and conversions.ns_from_time(odom[-1].header.stamp) >= 3_900_000_000):
            executor.spin_once(timeout_sec=0.01)
        assert listener.get_clock().now().nanoseconds >= 3_900_000_000
        # Odometry is stamped in sim time at exactly 100 Hz of sim time.
        stamps = np.array([conversions.ns_from_time(m.header.stamp) for m in odom])
        assert _on_grid(stamps, 10_000_000) and stamps[-1] >= 3_900_000_000
    finally:
        executor.shutdown()
        listener.destroy_node()
        sim.destroy_node()


def test_follows_an_external_clock_with_use_sim_time(harness):
    """With use_sim_time the physics follows /clock from elsewhere (here: the test)."""
    h = harness(use_sim_time=True)
    clock_pub = h.node.create_publisher(Clock, '/clock', 10)
    t_ns = 100_000_000_000

    def advance(seconds):
        nonlocal t_ns
        for _ in range(round(seconds / 0.01)):
            t_ns += 10_000_000
            clock_pub.publish(conversions.clock_message(t_ns))
            for _ in range(3):
                h.executor.spin_once(timeout_sec=0.002)
    assert h.spin_until(lambda: clock_pub.get_subscription_count() > 0
                        and h.cmd.get_subscription_count() > 0)
    advance(0.2)
    h.send(0.5, 0.0)
    assert h.spin_until(lambda: h.sim.simulator.command == (0.5, 0.0))
    h.odom.clear()
    advance(1.0)
    assert h.spin_until(lambda: conversions.ns_from_time(h.odom[-1].header.stamp)
                        >= t_ns - 10_000_000, timeout=30.0), 'the sim did not catch up'
    stamps, poses, twists = _samples(h.odom)
    assert stamps.size > 50
    assert stamps[-1] <= t_ns                                       # on the external clock
    assert _on_grid(stamps, 10_000_000)
    moving = np.flatnonzero(twists[:, 0] == 0.5)
    assert moving.size > 50 and np.all(np.diff(moving) == 1)     # once applied, held
    for k in moving[1:]:
        expected = step_exact(poses[k - 1], 0.5, 0.0, (stamps[k] - stamps[k - 1]) * 1e-9)
        assert _pose_error(poses[k], expected) < 1e-9


_FLOODER = """
import sys, time
import rclpy
from geometry_msgs.msg import Twist
from rclpy.qos import QoSProfile, ReliabilityPolicy
rclpy.init()
node = rclpy.create_node('cmd_vel_flooder')
pub = node.create_publisher(Twist, 'cmd_vel', QoSProfile(depth=10,
                            reliability=ReliabilityPolicy.RELIABLE))
deadline = time.monotonic() + 60.0
while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
    time.sleep(0.01)
sent, count, rate = 0, int(sys.argv[1]), float(sys.argv[2])
msg = Twist()
start = time.monotonic()
while sent < count or sent % 5:       # end on 0.5 m/s
    msg.linear.x = 0.1 + 0.1 * (sent % 5)
    pub.publish(msg)
    sent += 1
    if sent % 50 == 0:                # bursts of 50, paced to the rate
        time.sleep(max(0.0, start + sent / rate - time.monotonic()))
time.sleep(0.5)
print(sent)
"""
#: 50 times the odometry rate, as test_system_faults' flood. As fast as it can (45-75k
#: commands/s) the flooder is a whole core of its own: on a 2-core machine that starves the
#: sim's physics thread of CPU whatever the sim does (issue 7: stalls of 0.3-0.8 s in 2 of 5
#: runs; here, two clones' make test side by side at load 7-8, the physics re-anchored),
#: which tests the machine, not the sim. At 5000/s the executor is still flooded.
FLOOD_RATE = 5000.0


def test_command_flood_does_not_stall_the_physics(harness):
    """An outsider floods cmd_vel (20 000 at FLOOD_RATE): odometry continuous, the last holds.

    Real time because what it tests is the physics thread keeping its wall-clock ticks while
    the executor is flooded. The flood is a number of commands, not a duration, so a slow
    machine floods for longer instead of less.
    """
    h = harness()
    h.connect()
    h.odom.clear()
    flooder = subprocess.Popen([sys.executable, '-c', _FLOODER, '20000', str(FLOOD_RATE)],
                               env=dict(os.environ),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120.0
        while flooder.poll() is None and time.monotonic() < deadline:
            h.executor.spin_once(timeout_sec=0.01)
        out, err = flooder.communicate(timeout=10.0)
    finally:
        if flooder.poll() is None:
            flooder.kill()
    assert flooder.returncode == 0, err
    sent = int(out.split()[-1])
    flood_end_ns = h.sim.get_clock().now().nanoseconds
    assert h.spin_until(lambda: bool(h.odom) and conversions.ns_from_time(
        h.odom[-1].header.stamp) >= flood_end_ns, timeout=30.0)
    assert h.spin_until(lambda: tuple(conversions.twist_from_odometry(h.odom[-1]))
                        == (0.5, 0.0), timeout=30.0)
    stamps, _, _ = _samples(h.odom)
    assert sent == 20000
    assert _on_grid(stamps, 10_000_000), 'the physics fell behind and re-anchored'
    assert h.sim.lag_events == 0 and h.sim.dropped_steps == 0


def test_parameter_file_lists_the_defaults():
    import yaml

    from wmr_common.parameters import DOUBLE_ARRAY
    from wmr_sim.sim_node import PARAMETERS
    path = os.path.join(os.path.dirname(__file__), '..', 'config', 'sim_node.yaml')
    with open(path) as f:
        listed = yaml.safe_load(f)['/**']['ros__parameters']
    declared = {p.name: p.default for p in PARAMETERS if p.default != DOUBLE_ARRAY}
    assert listed == declared


def test_overloaded_sim_time_slows_down_without_skipping_steps(rclpy_context):
    """At a factor the process cannot reach, sim time lags; every step is still taken.

    Real time because the own clock is paced on the wall clock. 1000 x real time is 200 000
    physics steps and 20 000 odometry messages a second, out of reach of any machine, so a lag
    event comes on every machine; the test waits for it (the timeout only bounds a hang). How
    far below the factor a machine stays is a benchmark (bench_sim.py --factors 1000).
    """
    before = time.monotonic()
    sim = SimNode(context=rclpy_context, parameter_overrides=[
        Parameter('publish_clock', value=True), Parameter('real_time_factor', value=1000.0)])
    try:
        start_steps = sim.simulator.steps
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and not (sim.lag_events > 0 and sim.simulator.steps
                                                   - start_steps >= 2000):
            time.sleep(0.01)
        with sim._lock:
            wall = time.monotonic() - before
            steps = sim.simulator.steps - start_steps
            stamp_ns = sim.stamp_ns()
            lag_events = sim.lag_events
        assert lag_events > 0 and steps >= 2000
        assert steps * 0.005 < 1000.0 * wall                  # slowed down below the factor
        # Sim time is exactly the physics steps taken: none skipped, none doubled.
        assert stamp_ns == round((start_steps + steps) * 0.005 * 1e9)
        print(f'x{steps * 0.005 / wall:.0f} of wall time at factor 1000')
    finally:
        sim.destroy_node()


def test_help_lists_parameters_and_exits_without_starting():
    proc = subprocess.run([sys.executable, '-m', 'wmr_sim.sim_node', '--help'],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert 'usage: sim_node' in proc.stdout
    assert 'physics_rate' in proc.stdout and 'default 200.0; in [1, 10000]' in proc.stdout
    assert 'sim ready' not in proc.stdout + proc.stderr


def test_misspelt_parameter_is_warned_with_the_closest_name(ros_domain):
    proc = subprocess.run(
        [sys.executable, '-m', 'wmr_sim.sim_node', '--ros-args', '-p', 'robot_radus:=0.3',
         '-p', 'physics_rate:=-1'],
        capture_output=True, text=True, timeout=60, env=dict(os.environ))
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, out
    assert "unknown parameter 'robot_radus' ignored; did you mean 'robot_radius'?" in out, out


def test_a_stalled_physics_thread_catches_up_on_the_system_clock(harness):
    """Regression (issue 16): a sim not scheduled for 0.4 s ran on; it did not stand still.

    Real time because the stall is one of the wall clock (the sim follows the system clock).
    The stall is made by holding the physics lock, so it always happens; it stays well under
    the 1 s the sim may fall behind before it re-anchors (a further 0.6 s of starvation of
    this process would be needed to reach it). The phases wait for their samples.
    """
    h = harness()
    h.connect()
    h.send(0.5, 0.0)
    assert h.spin_until(lambda: h.count((0.5, 0.0)) >= 30, timeout=30.0)
    with h.sim._lock:                    # the physics thread cannot run: a 0.4 s stall
        stall_from = h.sim.get_clock().now().nanoseconds
        time.sleep(0.4)
        stall_to = h.sim.get_clock().now().nanoseconds
    assert h.spin_until(lambda: conversions.ns_from_time(h.odom[-1].header.stamp)
                        >= stall_to + 300_000_000, timeout=30.0)
    stamps, poses, _ = _samples(h.odom)
    assert _on_grid(stamps, 10_000_000), "the physics re-anchored: time was dropped"
    assert h.sim.dropped_steps == 0 and h.sim.lag_events == 0
    assert h.sim.late_events >= 1
    # Moving at 0.5 m/s throughout: x grows by 0.5 m/s over the stamps, stall included. The
    # first moving interval may be partial (the command acts from the next physics step, which
    # can fall inside an odometry period), so the speed is measured from its end.
    moving = np.flatnonzero(np.diff(poses[:, 0]) > 0)
    first, last = moving[0] + 1, moving[-1] + 1
    speed = (poses[last, 0] - poses[first, 0]) / ((stamps[last] - stamps[first]) * 1e-9)
    assert speed == pytest.approx(0.5, rel=1e-6)
    # The measured stretch spans the stall: 0.3 s before it (less the partial first interval)
    # to 0.3 s after it.
    assert stamps[first] < stall_from - 200_000_000 and stamps[last] >= stall_to + 300_000_000


def test_two_sims_report_robot_contact_apart_from_obstacle_collisions(rclpy_context):
    """robot1 drives into robot2 standing 1 m ahead: each sim counts one robot collision."""
    sims = [SimNode(context=rclpy_context, namespace=f'robot{k}', parameter_overrides=[
        Parameter('initial_pose', value=pose), Parameter('other_robots', value=other),
        Parameter('other_robot_radii', value=[0.25])])
        for k, pose, other in ((1, [0.0, 0.0, 0.0], '/robot2'), (2, [1.0, 0.0, 0.0], '/robot1'))]
    node = rclpy.create_node('contact_test', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    for n in sims + [node]:
        executor.add_node(n)
    counts = {}
    try:
        for k in (1, 2):
            node.create_subscription(UInt32, f'/robot{k}/sim/robot_collisions',
                                     lambda m, k=k: counts.__setitem__(k, m.data), LATCHED)
        cmd = node.create_publisher(Twist, '/robot1/cmd_vel', 10)
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not (counts.get(1) and counts.get(2)):
            executor.spin_once(timeout_sec=0.01)
            if cmd.get_subscription_count():
                twist = Twist()
                twist.linear.x = 1.0
                cmd.publish(twist)
        assert counts == {1: 1, 2: 1}
        # In one process each sim reads the other's core (wmr_sim.peers), and takes no more
        # ground truth (with 8 robots that was 5600 callbacks a second).
        assert set(sims[0]._peers) == {'/robot2'} and set(sims[1]._peers) == {'/robot1'}
        assert node.count_subscribers('/robot1/sim/ground_truth') == 0
        assert node.count_subscribers('/robot2/sim/ground_truth') == 0
        # The discs touch at |dx| < r + r_i: 0.2 + 0.25 for robot1's check.
        x = float(sims[0].simulator.state[0])
        assert x > 1.0 - 0.45 - 0.05
        assert sims[0].simulator.collision_count == 0
    finally:
        executor.shutdown()
        for n in sims + [node]:
            n.destroy_node()


def test_another_robot_in_another_process_is_seen_through_its_ground_truth(rclpy_context):
    """A robot that is no sim of this process: its sim/ground_truth messages give its disc."""
    from nav_msgs.msg import Odometry

    from wmr_common.conversions import fill_odometry, odometry_message
    sim = SimNode(context=rclpy_context, namespace='robot1', parameter_overrides=[
        Parameter('other_robots', value='/robot9'), Parameter('other_robot_radii', value=[0.25])])
    node = rclpy.create_node('other_process', context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    for n in (sim, node):
        executor.add_node(n)
    counts = []
    try:
        assert not sim._peers
        node.create_subscription(UInt32, '/robot1/sim/robot_collisions',
                                 lambda m: counts.append(m.data), LATCHED)
        truth = node.create_publisher(Odometry, '/robot9/sim/ground_truth', 10)
        msg = odometry_message('odom', 'base_link')
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not (counts and counts[-1] == 1):
            executor.spin_once(timeout_sec=0.01)
            if truth.get_subscription_count():       # 0.3 m ahead: the discs overlap
                truth.publish(fill_odometry(msg, 1, (0.3, 0.0, 0.0), (0.0, 0.0)))
        assert counts and counts[-1] == 1
        assert sim.simulator.robot_collision_count == 1
    finally:
        executor.shutdown()
        for n in (sim, node):
            n.destroy_node()


def test_parameter_obstacles_move_from_their_stamp(rclpy_context):
    sim = SimNode(context=rclpy_context, parameter_overrides=[
        Parameter('obstacles', value=[0.0, -3.0, 0.3]),
        Parameter('obstacle_velocities', value=[0.0, 2.0])])
    try:
        deadline = time.monotonic() + 60.0          # until the sim ran 0.3 s (bounds a hang)
        while sim.simulator.time < 0.3 and time.monotonic() < deadline:
            time.sleep(0.01)
        with sim._lock:
            t = sim.simulator.time
            (cx, cy), = sim.simulator.obstacle_centres()
        assert t >= 0.3
        assert cx == 0.0 and cy == pytest.approx(-3.0 + 2.0 * t)
        bad = sim.set_parameters([Parameter('obstacle_velocities', value=[1.0])])[0]
        assert not bad.successful and '1 numbers for 1 obstacles' in bad.reason
    finally:
        sim.destroy_node()


def test_physics_thread_takes_commands_while_the_executor_is_busy(rclpy_context):
    """On a wall clock the physics thread takes cmd_vel itself, at each tick.

    The sim node is in no executor at all here (as when a shared executor is busy with other
    nodes' callbacks): the command still takes effect. How soon is a latency, measured by
    test/bench/bench_realtime.py (section 2), not asserted: the waits here only bound a hang.
    """
    sim = SimNode(context=rclpy_context)
    node = rclpy.create_node('sim_test_commander', context=rclpy_context)
    pub = node.create_publisher(Twist, 'cmd_vel',
                                QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
    try:
        deadline = time.monotonic() + 30.0
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert pub.get_subscription_count() == 1
        assert sim.simulator.command == (0.0, 0.0)
        steps_before = sim.simulator.steps
        twist = Twist()
        twist.linear.x, twist.angular.z = 0.3, -0.2
        sent = time.monotonic()
        pub.publish(twist)
        while sim.simulator.command != (0.3, -0.2) and time.monotonic() < sent + 30.0:
            time.sleep(0.001)
        assert sim.simulator.command == (0.3, -0.2), 'the command never reached the physics'
        while sim.simulator.state[0] == 0.0 and time.monotonic() < sent + 30.0:
            time.sleep(0.001)
        assert sim.simulator.steps > steps_before       # the physics kept running
        assert sim.simulator.state[0] > 0.0             # and drove with the command
    finally:
        node.destroy_node()
        sim.destroy_node()
