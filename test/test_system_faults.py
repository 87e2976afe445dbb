"""System tests of faults: real node processes over real DDS in the test's own ROS domain.

- The planner stopped after publishing. Transient-local ("latched") data lives in the
  publisher's history, so once the planner process is gone DDS has nothing to give a new
  subscriber - the test asserts that too, so nobody relies on it. What does hold, and is
  tested: the controller that received the trajectory before the stop keeps tracking and
  completes; the recorder captured the latched plan; and ``bag.py play`` re-offers it latched,
  so a late joiner of the replay (subscribed after the replay published) still gets it.
- Odometry cut (a relay in the test forwards the sim's odom to the controller, then holds
  it until the controller has stopped the robot): the controller stops the robot (zero
  command, reason 'stop'), then resumes (reason 'resume') and completes.
- A flood of commands on cmd_vel from an outsider process (20 000 at up to 5000/s): the sim
  stays real time (100 Hz odometry on one grid: no time dropped, never ahead of the wall
  clock, no re-anchoring).
- A malformed scenario, a missing file, bad arguments: exit code 2, a message naming the
  field and the file, nothing started, a previous run's output untouched.
- Ctrl-C (SIGINT) to run_scenario mid-run: exit 130, the bag finalised and readable, no
  process of the run left. A node dying (kill -9 of the sim): exit 1 naming the node, the rest
  stopped.

Not in lockstep: a fault is a process doing something (stopping, dying, flooding, being
interrupted) while the others run on their own clocks; each test that starts nodes says why
it runs at real time. Waits are for what the test needs (the graph, the bag on disk, a state):
no fixed sleep decides an outcome; the runs stopped mid-run are 300 s long, beyond every wait.
"""

import json
import math
import os
import pathlib
import signal
import subprocess
import sys
import time

from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry, Path
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
import yaml

from wmr_interfaces.msg import Trajectory, TriggerEvent

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from system_support import (BAG_SCRIPT, domain_processes,  # noqa: E402, I100
                            messages_on_disk, read_bag, read_bag_mcap, ros_args,
                            run_scenario, ScenarioProcess, SCENARIOS, SHORT_SCENARIO, stamp,
                            Supervisor, wait_until, Watcher, write_scenario)

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
VOLATILE_LATCH_READER = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                   durability=DurabilityPolicy.VOLATILE)
RELIABLE = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
SIM_PARAMS = {'initial_pose': [0.0, 0.0, 0.0], 'robot_radius': 0.2,
              'obstacles': [1.5, 0.55, 0.2]}


class Peer:
    """The test's own node: subscriptions that record, bounded spinning."""

    def __init__(self, context, name='system_test_peer'):
        self.node = rclpy.create_node(name, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.received: dict[str, list] = {}

    def record(self, msg_type, topic, qos, key=None):
        rows = self.received.setdefault(key or topic, [])
        return self.node.create_subscription(
            msg_type, topic, lambda m: rows.append((time.time(), m)), qos)

    def messages(self, key):
        return [m for _, m in self.received.get(key, [])]

    def states(self):
        return [m.data for m in self.messages('wmr/controller_state')]

    def spin_until(self, condition, timeout):
        end = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > end:
                return False
            self.executor.spin_once(timeout_sec=0.01)
        return True

    def spin_for(self, seconds):
        self.spin_until(lambda: False, seconds)

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()


def _at_most_every(period, condition):
    """``condition`` evaluated at most once per ``period`` seconds (its last answer between).

    For a wait condition that reads the bag, in a loop that spins every 10 ms: evaluated at
    every spin it took this process's CPU from the nodes under test.
    """
    last = {'at': -float('inf'), 'value': False}

    def throttled():
        if not last['value'] and time.monotonic() - last['at'] >= period:
            last['value'] = bool(condition())
            last['at'] = time.monotonic()
        return last['value']
    return throttled


def _fail_on_exit(supervisor):
    failed = supervisor.failed()
    assert not failed, '; '.join(f'{c.name} exited {c.returncode}:\n{c.log_tail()}'
                                 for c in failed)


def _start_robot(supervisor, tmp_path, controller_remaps=None):
    supervisor.python('sim_node', 'wmr_sim.sim_node', ros_args(params=SIM_PARAMS))
    supervisor.python('controller_node', 'wmr_etc_controller.controller_node', ros_args(
        params={'bag_path': str(tmp_path / 'controller_bag')}, remaps=controller_remaps))


# -- (a) the planner stopped after publishing ------------------------------------------------

def test_planner_stopped_after_publishing(rclpy_context, tmp_path):
    """The planner's process stops after publishing; the others run on (see the module doc).

    Real time: what it tests is a node's process ending while the others run (what DDS still
    holds of its latched data, and that the controller that has the trajectory completes).
    No outcome waits on a fixed time: each step waits for what it needs (the graph, the
    recorder's copy of the plan, the controller's state).
    """
    scenario = write_scenario(tmp_path / 'short.yaml', SHORT_SCENARIO)
    supervisor = Supervisor(tmp_path / 'logs')
    peer = Peer(rclpy_context)
    try:
        _start_robot(supervisor, tmp_path)
        supervisor.start('recorder', [sys.executable, str(BAG_SCRIPT), 'record', '-o',
                                      str(tmp_path / 'bag'), 'plan', 'wmr/trajectory',
                                      'wmr/controller_state', 'sim/ground_truth',
                                      '--flush-interval', '0.2'])
        peer.record(String, 'wmr/controller_state', LATCHED)
        peer.record(Trajectory, 'wmr/trajectory', LATCHED)
        graph = peer.node
        # Controller and recorder up (the recorder subscribes to a topic once it sees it).
        assert peer.spin_until(lambda: graph.count_subscribers('/wmr/trajectory') >= 2
                               and graph.count_subscribers('/odom') >= 1
                               and graph.count_subscribers('/sim/ground_truth') >= 1, 60.0), \
            '\n'.join(c.log_tail() for c in supervisor.children)
        planner = supervisor.python('planner_node', 'wmr_planner.planner_node', ros_args(
            params={'scenario_file': str(scenario)}))
        assert peer.spin_until(lambda: peer.messages('wmr/trajectory'), 60.0), \
            planner.log_tail()
        planned = peer.messages('wmr/trajectory')[0]
        assert planned.success
        assert peer.spin_until(lambda: 'tracking' in peer.states()
                               and graph.count_subscribers('/plan') >= 1
                               and graph.count_subscribers('/wmr/trajectory') >= 3, 10.0), \
            peer.states()
        # Until the recorder has written both latched messages to its unfinished bag, not for
        # a fixed second: a slow match would have left the bag without one (the graph shows
        # the recorder's reader before DDS has matched it; waiting for the plan alone once
        # left the bag without the trajectory, 2026-12-24 at load 5).

        def both_on_disk():
            counts = messages_on_disk(tmp_path / 'bag')
            return counts.get('/plan') and counts.get('/wmr/trajectory')
        assert peer.spin_until(_at_most_every(0.2, both_on_disk), 60.0), \
            f'the recorder has not both: {messages_on_disk(tmp_path / "bag")}'

        # Stop the planner: a clean exit; its latched topics are gone from the graph.
        assert supervisor.stop(planner) == 0, planner.log_tail()
        assert peer.spin_until(lambda: graph.count_publishers('/wmr/trajectory') == 0
                               and graph.count_publishers('/plan') == 0, 10.0)
        late = peer.record(Path, 'plan', LATCHED, key='late plan, planner gone')
        peer.spin_for(1.5)
        assert peer.messages('late plan, planner gone') == []   # no publisher, no history
        peer.node.destroy_subscription(late)

        # The controller that joined before the stop keeps tracking and completes.
        assert peer.spin_until(lambda: peer.states()[-1] == 'done',
                               float(planned.t[-1]) + 20.0), peer.messages(
                                   'wmr/controller_state')
        _fail_on_exit(supervisor)
        recorder = supervisor.children[-2]
        assert recorder.name == 'recorder'
        assert supervisor.stop(recorder) == 0, recorder.log_tail()
        bag = read_bag(tmp_path / 'bag')
        last = bag['/sim/ground_truth'][-1][1].pose.pose.position
        assert math.hypot(last.x - planned.x[-1], last.y - planned.y[-1]) < 0.05
        (_, recorded_plan), = bag['/plan']
        assert len(recorded_plan.poses) == len(planned.t)

        # Replay: a late joiner of the replay still gets the latched plan and trajectory.
        early_plan = peer.record(Path, 'plan', VOLATILE_LATCH_READER, key='early plan')
        early_traj = peer.record(Trajectory, 'wmr/trajectory', VOLATILE_LATCH_READER,
                                 key='early trajectory')
        player = supervisor.start('player', [
            sys.executable, str(BAG_SCRIPT), 'play', str(tmp_path / 'bag'), '--topics',
            '/plan', '/wmr/trajectory', '--wait-for-subscribers', '30', '--keep-alive', '30'])
        # The volatile readers see only live messages: once both have, the replay published.
        assert peer.spin_until(lambda: peer.messages('early plan')
                               and peer.messages('early trajectory'), 40.0), player.log_tail()
        peer.node.destroy_subscription(early_plan)
        peer.node.destroy_subscription(early_traj)
        peer.record(Path, 'plan', LATCHED, key='late plan')
        peer.record(Trajectory, 'wmr/trajectory', LATCHED, key='late trajectory')
        assert peer.spin_until(lambda: peer.messages('late plan')
                               and peer.messages('late trajectory'), 10.0), player.log_tail()
        (replayed,) = peer.messages('late trajectory')
        assert list(replayed.t) == list(planned.t) and list(replayed.x) == list(planned.x)
        (plan,) = peer.messages('late plan')
        assert [p.pose.position.y for p in plan.poses] == list(planned.y)
        assert player.running         # it was the replay's history, not a new publication
    finally:
        peer.close()
        supervisor.stop_all()


# -- (b) odometry cut for 1 s ----------------------------------------------------------------

#: The odometry relay of the cut, a process of its own: in the test's process it shared one
#: executor with the recorders, and a test process the machine kept waiting (load 14) relayed
#: late. Modes (``relay_mode``, latched): ``on`` relays every sample, ``cut`` none, ``gate``
#: exactly one and then none until the controller's ``resume`` event, when it turns ``on`` by
#: itself. It writes one line per relayed sample (``forward <wall> <sec> <nanosec> <mode>``)
#: and per mode (``mode <wall> <mode>``) to the file it is given.
RELAY = '''
import sys, time
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from nav_msgs.msg import Odometry
from std_msgs.msg import String
from wmr_interfaces.msg import TriggerEvent
rclpy.init()
node = rclpy.create_node('odometry_relay')
reliable = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
out = open(sys.argv[1], 'a', buffering=1)
pub = node.create_publisher(Odometry, 'odom_relay', reliable)
state = {'mode': 'on', 'given': False}

def set_mode(mode):
    state['mode'] = mode
    out.write(f'mode {time.time()!r} {mode}\\n')

def odom(msg):
    mode = state['mode']
    if mode == 'on' or (mode == 'gate' and not state['given']):
        pub.publish(msg)
        state['given'] = state['given'] or mode == 'gate'
        out.write(f'forward {time.time()!r} {msg.header.stamp.sec} {msg.header.stamp.nanosec}'
                  f' {mode}\\n')

def event(msg):
    if msg.reason == 'resume' and state['mode'] == 'gate':
        set_mode('on')

node.create_subscription(Odometry, 'odom', odom, reliable)
node.create_subscription(String, 'relay_mode', lambda m: set_mode(m.data), latched)
node.create_subscription(TriggerEvent, 'wmr/events', event, reliable)
print('relay ready', flush=True)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
node.destroy_node()
rclpy.try_shutdown()
'''


def _relay_log(path):
    """Read the relay's lines: ([(wall, stamp, mode) per relayed sample], [(wall, mode)])."""
    forwarded, modes = [], []
    for line in path.read_text().splitlines():
        words = line.split()
        if words[0] == 'forward':
            forwarded.append((float(words[1]), int(words[2]) + 1e-9 * int(words[3]), words[4]))
        elif words[0] == 'mode':
            modes.append((float(words[1]), words[2]))
    return forwarded, modes


def test_odometry_cut_stops_then_resumes(rclpy_context, tmp_path):
    """Odometry held back: the controller stops the robot, then resumes on the next sample.

    Real time because the stop is the controller's odom_timeout on its clock (0.5 s without
    a sample). The cut lasts until the stop has come and the sim has stood still for 0.5 s,
    so no outcome depends on how fast the controller noticed.
    """
    scenario = write_scenario(tmp_path / 'short.yaml', SHORT_SCENARIO)
    supervisor = Supervisor(tmp_path / 'logs')
    peer = Peer(rclpy_context)
    # After the cut the relay gives the controller one sample and then nothing until the
    # controller's resume event is here: the controller takes odometry best effort with a
    # depth of 5 (SensorDataQoS), so a stream of samples into a controller the machine keeps
    # waiting would drop the first ones, and which sample it resumed on would be luck.
    relay_log = tmp_path / 'relay.txt'
    mode_pub = peer.node.create_publisher(String, 'relay_mode', LATCHED)

    def relay_mode(mode):
        msg = String()
        msg.data = mode
        mode_pub.publish(msg)

    try:
        _start_robot(supervisor, tmp_path, controller_remaps={'odom': 'odom_relay'})
        relay = supervisor.start('relay', [sys.executable, '-c', RELAY, str(relay_log)])
        peer.record(String, 'wmr/controller_state', LATCHED)
        peer.record(TriggerEvent, 'wmr/events', RELIABLE)
        peer.record(Twist, 'cmd_vel', RELIABLE)
        peer.record(Odometry, 'sim/ground_truth', RELIABLE)
        graph = peer.node
        assert peer.spin_until(lambda: graph.count_subscribers('/odom_relay') >= 1
                               and graph.count_publishers('/odom_relay') >= 1
                               and graph.count_subscribers('/relay_mode') >= 1
                               and graph.count_subscribers('/wmr/trajectory') >= 1
                               and graph.count_subscribers('/cmd_vel') >= 2
                               and graph.count_publishers('/odom') >= 1, 60.0), \
            relay.log_tail()
        supervisor.python('planner_node', 'wmr_planner.planner_node', ros_args(
            params={'scenario_file': str(scenario)}))
        assert peer.spin_until(lambda: peer.messages('wmr/events'), 60.0), \
            supervisor.children[-1].log_tail()
        peer.spin_for(1.5)
        _fail_on_exit(supervisor)

        # Cut the odometry until the controller has stopped the robot and the sim has then
        # stood for 0.5 s (50 ground-truth samples): as long as that takes on the machine
        # (about 1 s when idle), not a fixed second that a starved controller could use up.
        relay_mode('cut')

        # Incremental (each call looks at the new messages only): a predicate that rescans
        # every message each spin slows this process down.
        held = {'stop': None, 'events': 0, 'truth': 0, 'count': 0}

        def stopped_and_held():
            events, truth = peer.received['wmr/events'], peer.received['sim/ground_truth']
            if held['stop'] is None:
                for _, e in events[held['events']:]:
                    if e.reason == 'stop':
                        held['stop'] = stamp(e.header)
                        break
                held['events'] = len(events)
                if held['stop'] is None:
                    return False
            for _, m in truth[held['truth']:]:
                held['count'] += stamp(m.header) > held['stop'] + 0.02
            held['truth'] = len(truth)
            return held['count'] >= 50
        assert peer.spin_until(stopped_and_held, 60.0), peer.states()
        relay_mode('gate')
        resumed_at = time.time()
        assert peer.spin_until(lambda: any(e.reason == 'resume'
                                           for _, e in peer.received['wmr/events']), 30.0), \
            f'no resume on the one fresh sample: {relay_log.read_text()[-500:]} {peer.states()}'
        assert peer.spin_until(lambda: peer.states()[-1] == 'done',
                               60.0), peer.states()
        peer.spin_for(0.3)
        _fail_on_exit(supervisor)
    finally:
        peer.close()
        supervisor.stop_all()

    forwarded, modes = _relay_log(relay_log)
    assert [mode for _, mode in modes] == ['cut', 'gate', 'on'], modes
    cut_at = modes[0][0]
    last_forwarded = [s for w, s, mode in forwarded if mode == 'on' and w < cut_at][-1]
    gated = [s for _, s, mode in forwarded if mode == 'gate']

    events = peer.received['wmr/events']
    reasons = [e.reason for _, e in events]
    assert reasons.count('stop') == 1 and reasons.count('resume') == 1, reasons
    k = reasons.index('stop')
    (t_stop, stop), (t_resume, resume) = events[k], events[k + 1]
    assert resume.reason == 'resume'
    # The stop came during the cut, after odom_timeout (0.5 s) without a sample.
    assert cut_at < t_stop < resumed_at
    assert stamp(stop.header) - last_forwarded >= 0.5 - 1e-6
    assert (stop.v, stop.omega) == (0.0, 0.0)
    # The resume came on the one sample relayed after the cut, with a driving command. An
    # event's time is its sample's stamp minus t0 and its header carries that stamp (a stop,
    # with no sample, is stamped when sent: later), so t0 = min(stamp - time) and the resume
    # sample's stamp is min(stamp - time) + resume.time (to 0.1 ms: event times are float32;
    # samples are 10 ms apart).
    t0_bound = min(stamp(e.header) - e.time for _, e in events)
    resumed_on = t0_bound + resume.time
    assert len(gated) == 1                      # the one sample given after the cut
    print(f'resumed on the sample {resumed_on - gated[0]:.5f} s from the one given')
    assert abs(resumed_on - gated[0]) < 1e-4, 'not resumed on the fresh sample'
    assert t_resume >= resumed_at and resume.v > 0.1
    # Commands only at events: one zero command for the stop, then driving again.
    commands = [(c.linear.x, c.angular.z) for c in peer.messages('cmd_vel')]
    assert commands == [(e.v, e.omega) for _, e in events]
    states = peer.states()
    fault = [s for s in states if s.startswith('fault: stale odometry')]
    assert fault and states.index(fault[0]) < len(states) - 2 and states[-1] == 'done'
    assert states[states.index(fault[0]) + 1] == 'tracking'
    # The sim stood still while stopped (it applied the zero command).
    truth = [(stamp(m.header), m.twist.twist.linear.x, m.pose.pose.position.x)
             for m in peer.messages('sim/ground_truth')]
    held = [row for row in truth if stamp(stop.header) + 0.02 < row[0]
            < stamp(resume.header) - 0.02]
    assert len(held) > 20
    assert all(v == 0.0 for _, v, _ in held) and len({x for _, _, x in held}) == 1
    # Tracking resumed: the error left by the stop shrinks by the end.
    error_at_resume = math.hypot(*resume.tracking_error[:2])
    end_event = events[-1][1]
    assert end_event.reason == 'end'
    assert error_at_resume > 0.1
    assert math.hypot(*end_event.tracking_error[:2]) < 0.5 * error_at_resume


# -- (c) a flood of commands from an outsider ------------------------------------------------

FLOOD = '''
import sys, time
import rclpy
from geometry_msgs.msg import Twist
from rclpy.qos import QoSProfile, ReliabilityPolicy
rclpy.init()
node = rclpy.create_node('outsider')
pub = node.create_publisher(Twist, 'cmd_vel', QoSProfile(
    depth=10, reliability=ReliabilityPolicy.RELIABLE))
end = time.monotonic() + 60.0
while pub.get_subscription_count() < 1 and time.monotonic() < end:
    time.sleep(0.01)
msg = Twist()
msg.linear.x = 0.3
count, start, wall = 0, time.monotonic(), time.time()
total = int(sys.argv[1])              # commands to send
rate = float(sys.argv[2])             # at most this many per second; 0: as fast as possible
while count < total:
    pub.publish(msg)
    count += 1
    if rate and count % 50 == 0:      # bursts of 50, paced to the rate
        time.sleep(max(0.0, start + count / rate - time.monotonic()))
print(count, time.monotonic() - start, wall, time.time(), flush=True)
node.destroy_node()
rclpy.shutdown()
'''


# 50 times the odometry rate. An outsider publishing as fast as it can (45-75k commands/s, a
# whole core) leaves the sim's physics thread starved of CPU on a 2-core machine: in about 2
# of 5 runs of 4 s the physics stalled 0.3-0.8 s and the sim dropped that time (its warning
# 'physics is ... off the node clock'); at 5000/s no run did (see the report of issue 7).
FLOOD_RATE = 5000.0
# The flood is a number of commands (4 s at FLOOD_RATE), so that a slow machine floods for
# longer, never for less.
FLOOD_COUNT = 20000


def test_command_flood_keeps_sim_real_time(rclpy_context, tmp_path):
    """An outsider floods cmd_vel at up to FLOOD_RATE: the sim keeps 100 Hz odometry.

    Real time because what it tests is the sim keeping wall-clock time while another process
    competes for the CPU. What is asserted holds on a loaded machine too: the odometry over
    the flood's span is on one 10 ms grid, none stamped ahead of the wall clock, and the sim
    never re-anchored (it re-anchors when it falls 1 s behind the clock, so its stamps
    cannot drift). How late the samples arrive, and how many this reader lost, is printed,
    not asserted (a benchmark: bench_sim.py, section 4).
    """
    supervisor = Supervisor(tmp_path / 'logs')
    peer = Peer(rclpy_context)
    odom = []
    peer.node.create_subscription(
        Odometry, 'odom', lambda m: odom.append((time.time(), stamp(m.header),
                                                 m.pose.pose.position.x,
                                                 m.twist.twist.linear.x)),
        QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    try:
        supervisor.python('sim_node', 'wmr_sim.sim_node', ros_args(params=SIM_PARAMS))
        assert peer.spin_until(lambda: len(odom) > 10, 60.0), supervisor.children[0].log_tail()
        outsider = subprocess.Popen([sys.executable, '-c', FLOOD, str(FLOOD_COUNT),
                                     str(FLOOD_RATE)],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            # The flood starts once the outsider sees the sim: when commands take effect.
            assert peer.spin_until(lambda: odom[-1][3] > 0.0, 60.0)
            # All of it: until the outsider is done and the odometry is past its end.
            assert peer.spin_until(lambda: outsider.poll() is not None, 120.0)
            out, err = outsider.communicate(timeout=30.0)
            assert outsider.returncode == 0, err
            flood_end = float(out.split()[3])
            assert peer.spin_until(lambda: odom[-1][1] > flood_end + 0.1, 30.0)
        finally:
            if outsider.poll() is None:
                outsider.kill()
                outsider.wait()
        _fail_on_exit(supervisor)
    finally:
        peer.close()
        supervisor.stop_all()
    sim_log = supervisor.children[0].log_path.read_text()

    sent, duration, flood_start, flood_end = out.split()
    flood_start, flood_end = float(flood_start), float(flood_end)
    assert int(sent) == FLOOD_COUNT
    rate = FLOOD_COUNT / float(duration)
    wall, stamps, x, v = (np.array(col) for col in zip(*odom))
    # From before the flood to after it, every sample on the 10 ms grid of the first: the
    # sim never dropped time (it re-anchors at the clock when it falls 1 s behind, and then
    # says so, below). This reader may lose samples when the flood starves this process
    # (the sim's publisher keeps its last 10, as a base driver does): counted, not failed.
    assert stamps[0] < flood_start and stamps[-1] > flood_end
    ticks = (stamps - stamps[0]) / 0.01
    assert np.all(np.diff(stamps) > 0) and np.allclose(ticks, np.round(ticks), atol=1e-3)
    lost = int(round(ticks[-1])) + 1 - len(stamps)
    # No sample shows a state ahead of the wall clock (a step is run once its time has come).
    lag = wall - stamps
    assert np.all(lag >= 0.0), np.min(lag)
    # The sim itself reports falling behind its clock (and re-anchoring): it did not.
    assert 'off the node clock' not in sim_log
    during = (stamps >= flood_start) & (stamps <= flood_end)
    print(f'flood {rate:.0f} commands/s for {float(duration):.2f} s; odometry arrived with lag '
          f'p50 {1e3 * np.median(lag[during]):.1f} ms, max {1e3 * np.max(lag[during]):.1f} ms; '
          f'{lost} of {len(stamps) + lost} samples lost by this reader')
    # The commands were applied all along, and the kinematics hold (x advances at 0.3 m/s).
    moving = np.arange(len(v)) >= np.argmax(v > 0.0)
    assert np.all(v[moving] == pytest.approx(0.3))
    span = stamps[moving][-1] - stamps[moving][0]
    assert x[moving][-1] - x[moving][0] == pytest.approx(0.3 * span, rel=1e-6)


# -- (d) bad input: clear errors, nothing started --------------------------------------------

def _bad_fig1(tmp_path, edit):
    data = yaml.safe_load((SCENARIOS / 'fig1.yaml').read_text())
    edit(data)
    return write_scenario(tmp_path / 'bad.yaml', data)


def _negative_radius(data):
    data['obstacles'][0]['radius'] = -0.5


def _unknown_field(data):
    data['referenc'] = data.pop('reference')


def _speed_text(data):
    data['reference']['speed'] = 'fast'


@pytest.mark.parametrize('case, edit, field', [
    ('negative obstacle radius', _negative_radius, 'obstacles[0].radius'),
    ('misspelt top-level field', _unknown_field, 'referenc'),
    ('text where a number belongs', _speed_text, 'reference.speed'),
    ('missing file', None, '<file>'),
])
def test_bad_scenario_is_refused_before_anything_starts(ros_domain, tmp_path, case,
                                                        edit, field):
    scenario = (tmp_path / 'missing.yaml' if edit is None else _bad_fig1(tmp_path, edit))
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'summary.json').write_text('{"previous": true}\n')   # a previous run's result
    proc = ScenarioProcess([str(scenario), '--out', str(out)])
    watcher = Watcher(ros_domain, exclude=(proc.proc.pid,))
    watcher.start()
    code = proc.wait(timeout=60.0)
    seen = watcher.stop()
    assert code == 2, proc.output
    message = proc.stderr.text
    assert str(scenario) in message and field in message, message
    assert len(message.strip().splitlines()) == 1, message     # one line, no traceback
    assert seen == {}, seen                                     # no child process at all
    assert sorted(p.name for p in out.iterdir()) == ['summary.json']
    assert json.loads((out / 'summary.json').read_text()) == {'previous': True}


def test_out_onto_an_existing_run_is_refused_without_overwrite(ros_domain, tmp_path):
    out = tmp_path / 'out'
    (out / 'plots').mkdir(parents=True)
    (out / 'summary.json').write_text('{"previous": true}\n')
    proc = ScenarioProcess([str(SCENARIOS / 'fig1.yaml'), '--out', str(out)])
    watcher = Watcher(ros_domain, exclude=(proc.proc.pid,))
    watcher.start()
    code = proc.wait(timeout=60.0)
    seen = watcher.stop()
    assert code == 2, proc.output
    message = proc.stderr.text.strip()
    assert len(message.splitlines()) == 1 and '--overwrite' in message, message
    assert seen == {}, seen
    assert sorted(p.name for p in out.iterdir()) == ['plots', 'summary.json']
    assert json.loads((out / 'summary.json').read_text()) == {'previous': True}


def test_intruder_is_reported_and_strict_fails_the_run(ros_domain, tmp_path):
    """A stray sim_node (another terminal, same ROS_DOMAIN_ID) joins a run: a problem.

    With --strict the run exits 1; the headline and summary.json name the intruder.

    Real time: the stray is another terminal's sim, on the wall clock, like the run's. In
    lockstep its wall-clock odometry would enter the run's sim-time stream, another case
    (tried: the intruder is named too, besides an odometry gap of 1.8e9 s, and the run took
    longer, 85 s against 33 s at real time, at load 14).
    """
    scenario = write_scenario(tmp_path / 'short.yaml', SHORT_SCENARIO)
    out = tmp_path / 'out'
    stray = subprocess.Popen([sys.executable, '-m', 'wmr_sim.sim_node'], env=dict(os.environ),
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        code, proc = run_scenario([str(scenario), '--out', str(out), '--strict'],
                                  timeout=150.0)
    finally:
        stray.send_signal(signal.SIGINT)
        stray.wait(timeout=20.0)
    assert code == 1, proc.output
    assert '--strict' in proc.stderr.text, proc.output
    summary = json.loads((out / 'summary.json').read_text())
    intruders = [p for p in summary['problems'] if p.startswith('intruder:')]
    assert any('/odom' in p for p in intruders), summary['problems']
    assert summary['completed'] is True          # the run itself completed
    assert any(line.startswith('  problem: intruder:') for line in
               proc.stdout.text.splitlines()), proc.output


@pytest.mark.parametrize('args, text', [
    (['--real-time-factor', '0'], '--real-time-factor'),
    (['--robots', '0'], '--robots'),
    (['--robots', '3'], 'robots'),
])
def test_bad_arguments_exit_2(ros_domain, tmp_path, args, text):
    scenario = SCENARIOS / ('crossing_lanes.yaml' if args == ['--robots', '3'] else 'fig1.yaml')
    code, proc = run_scenario([str(scenario), '--out', str(tmp_path / 'out'), *args],
                              timeout=60.0)
    assert code == 2, proc.output
    assert text in proc.stderr.text
    assert not (tmp_path / 'out').exists()


# -- (e) Ctrl-C and a node dying mid-run -----------------------------------------------------

#: A 300 s line (SHORT_SCENARIO's, longer): a run the tests below stop mid-run. Its end is
#: 150 s of wall time away at --real-time-factor 2, beyond every wait of these tests (tracking
#: seen: 60 s; the stop: 60 s): whatever the load, the run is stopped before its end, never
#: by the luck of a fast machine (fig1's 10 s at factor 2 once ended before the SIGINT's
#: stop reached the controller, on a machine at load 5).
LONG_SCENARIO = dict(SHORT_SCENARIO, name='long',
                     reference=dict(SHORT_SCENARIO['reference'], duration=300.0))


def _start_long(ros_domain, tmp_path, out, *args):
    """Start the long run; return once it tracks and its bag holds an event and 100 samples.

    Waited for in the bag (what the recorder wrote to disk), not for a fixed time after
    'tracking': the controller is then mid-run, whatever the machine's load.
    """
    scenario = write_scenario(tmp_path / 'long.yaml', LONG_SCENARIO)
    proc = ScenarioProcess([str(scenario), '--out', str(out), *args])
    watcher = Watcher(ros_domain, exclude=(proc.proc.pid,))
    watcher.start()

    def tracking():
        counts = messages_on_disk(out / 'bag')
        return counts.get('/wmr/events', 0) >= 1 and counts.get('/odom', 0) > 100
    if not (proc.stdout.wait_for('run_scenario: tracking', 90.0)
            and wait_until(tracking, 60.0, period=0.2)):
        proc.kill()
        watcher.stop()
        raise AssertionError(f'not tracking:\n{proc.output}')
    return proc, watcher


def _assert_nothing_left(ros_domain, out, watcher, proc):
    seen = watcher.stop()
    names = ' '.join(seen.values())
    # The watcher did see the run's processes (so an empty list below means they are gone).
    for module in ('wmr_sim.sim_node', 'wmr_etc_controller.controller_node',
                   'wmr_planner.planner_node', 'bag.py record'):
        assert module in names, seen
    left = domain_processes(ros_domain)
    assert left == {}, left
    assert not [c for c in (pathlib.Path(f'/proc/{p}/cmdline') for p in seen)
                if c.exists() and str(out) in c.read_bytes().decode(errors='replace')]


def _assert_bag_finalised(out):
    assert (out / 'bag' / 'metadata.yaml').exists()
    bag = read_bag(out / 'bag')
    meta = yaml.safe_load((out / 'bag' / 'metadata.yaml').read_text())
    declared = {t['topic_metadata']['name']: t['message_count']
                for t in meta['rosbag2_bagfile_information']['topics_with_message_count']}
    declared = {t: n for t, n in declared.items() if n}
    assert {t: len(rows) for t, rows in bag.items()} == declared
    counts, _, profile = read_bag_mcap(out / 'bag')
    assert counts == declared and profile == 'ros2'
    return bag


def test_ctrl_c_mid_run_finalises_the_bag(ros_domain, tmp_path):
    """Ctrl-C to run_scenario while its nodes run: the bag finalised, nothing left.

    Not in lockstep: what it tests is a signal arriving while every process runs on its own
    (the stop of each child, the recorder last). On sim time (the recorder stamps with
    /clock): the sim-time path of run_scenario.
    """
    out = tmp_path / 'run'
    proc, watcher = _start_long(ros_domain, tmp_path, out, '--real-time-factor', '2')
    try:
        sent = time.monotonic()
        proc.signal(signal.SIGINT)
        code = proc.wait(timeout=60.0)
        print(f'stopped {time.monotonic() - sent:.1f} s after SIGINT')
    finally:
        proc.kill()
    assert code == 130, proc.output
    assert 'interrupted' in proc.stderr.text
    assert 'when stopped' not in proc.stderr.text           # every node exited cleanly
    for log in (out / 'logs').iterdir():
        assert 'Traceback' not in log.read_text(errors='replace'), log.read_text()
    _assert_nothing_left(ros_domain, out, watcher, proc)
    bag = _assert_bag_finalised(out)
    assert len(bag['/odom']) > 100 and len(bag['/wmr/events']) >= 2
    assert len(bag['/cmd_vel']) == len(bag['/wmr/events'])
    # The controller was mid-run: its shutdown stopped the robot (a last 'stop' event).
    assert bag['/wmr/events'][-1][1].reason == 'stop'
    assert (out / 'controller_bags' / 'long' / 'metadata.yaml').exists()
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['completed'] is False and summary['exit_code'] == 130
    # Marked INCOMPLETE (headline and problems); undefined figures print n/a, never nan.
    assert summary['problems'][0].startswith('INCOMPLETE')
    headline = [line for line in proc.stdout.text.splitlines() if line.startswith('  long:')]
    assert len(headline) == 1 and 'INCOMPLETE' in headline[0], proc.output
    assert 'nan' not in headline[0], headline
    # Sim time: stamps and bag times count from the sim's start, not the epoch.
    assert stamp(bag['/odom'][-1][1].header) < 600.0 and bag['/odom'][-1][0] < 600e9


def test_node_dying_stops_the_run(ros_domain, tmp_path):
    """The sim killed (kill -9) mid-run: exit 1 naming it, the rest stopped, the bag final.

    Real time: what it tests is a node dying while the others run.
    """
    out = tmp_path / 'run'
    proc, watcher = _start_long(ros_domain, tmp_path, out)
    try:
        (sim,) = [pid for pid, cmd in domain_processes(ros_domain).items()
                  if 'wmr_sim.sim_node' in cmd]
        os.kill(sim, signal.SIGKILL)
        code = proc.wait(timeout=60.0)
    finally:
        proc.kill()
    assert code == 1, proc.output
    assert 'long.sim_node exited with code -9' in proc.stderr.text, proc.output
    _assert_nothing_left(ros_domain, out, watcher, proc)
    _assert_bag_finalised(out)


def test_run_scenario_killed_leaves_no_orphans(ros_domain, tmp_path):
    """Kill run_scenario itself (kill -9): its children get SIGTERM and shut down cleanly.

    SIGTERM comes from the supervisor's pdeathsig; the controller stops the robot and
    finalises its bag, the recorder its bag. Real time: what it tests is the runner dying
    while its nodes run.
    """
    out = tmp_path / 'run'
    proc, watcher = _start_long(ros_domain, tmp_path, out)
    try:
        proc.proc.kill()
        proc.wait(timeout=10.0)
        assert wait_until(lambda: not domain_processes(ros_domain), 20.0), \
            domain_processes(ros_domain)
    finally:
        proc.kill()
        for pid in domain_processes(ros_domain):
            os.kill(pid, signal.SIGKILL)
    _assert_nothing_left(ros_domain, out, watcher, proc)
    _assert_bag_finalised(out)
    controller_bag = read_bag(out / 'controller_bags' / 'long')
    assert controller_bag['/wmr/events'][-1][1].reason == 'stop'
    assert controller_bag['/cmd_vel'][-1][1].linear.x == 0.0
