"""System tests: whole scenarios through ``run_scenario.py`` (real processes, real DDS).

Each scenario runs once per module (a module-scoped fixture in a leased ROS domain) and the
tests check the recorded bag, read independently of the project's bag code (rosbags and the
mcap library): no collision and a clearance computed from the ground truth and the scenario
file, the lane kept (min h_cbf > 0 and the ground truth within r_hw of the planned path),
final error below 5 cm, commands only at events (one cmd_vel per TriggerEvent, the same
values, in order) and at least 90 % fewer than odometry samples, the bag readable by both
libraries, and summary.json consistent with figures recomputed from the bag.

In lockstep (``--lockstep``: the sim's clock advances one odometry period only when the
controller has answered the sample and its commands reached the sim), so that the figures do
not depend on how loaded the machine is and a run takes a fraction of its 20 s: three_obstacles,
two robots (lockstep for N robots, issue 23), the moving obstacle; those in one process
(``--single-process``: in lockstep the layout does not change a run). Fig. 1 runs at real time
(wall clock, as ``make demo`` runs it): that run is what tests the pacing, a real-time run of
the processes completing with the same figures (see the ``run`` fixture). The Ctrl-C test in
test_system_faults.py runs on sim time.
"""

import json
import math
import pathlib
import sys

import numpy as np
import pytest
import yaml

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from system_support import (domain_environ, first_publish_by_stamp,  # noqa: E402
                            publish_times, read_bag, read_bag_mcap, run_scenario, SCENARIOS,
                            stamp)

LANE_HALF_WIDTH = 0.4          # controller_node default (the scenarios do not override it)
FINAL_ERROR_LIMIT = 0.05       # [m]
# What a run of a shipped scenario without perception publishes (so its bag holds).
RUN_TOPICS = ('odom', 'cmd_vel', 'plan', 'tf', 'sim/ground_truth', 'sim/collisions',
              'sim/robot_collisions', 'sim/obstacles', 'wmr/trajectory', 'wmr/events',
              'wmr/critic', 'wmr/controller_state', 'wmr/obstacle_markers',
              'wmr/planner_status')


class Run:
    """One finished run: its output, exit code, decoded bag and summary."""

    def __init__(self, name, out, code, proc, domain_id, lockstep):
        self.name = name
        self.lockstep = lockstep
        self.out = out
        self.code = code
        self.proc = proc
        self.domain_id = domain_id
        self.scenario = yaml.safe_load((SCENARIOS / f'{name}.yaml').read_text())
        self.bag = read_bag(out / 'bag') if (out / 'bag' / 'metadata.yaml').exists() else {}
        summary = out / 'summary.json'
        self.summary = json.loads(summary.read_text()) if summary.exists() else {}
        self.cache = {}


#: The module's runs: (scenario, lockstep).
RUNS = {'fig1': False, 'three_obstacles': True}


@pytest.fixture(scope='module', params=list(RUNS))
def run(request, tmp_path_factory):
    """One run of the scenario, shared by the module's tests.

    Fig. 1 at real time: what only real time shows is the pacing, the nodes on the wall
    clock (the sim stepping its physics on time, the controller answering each sample before
    the next, as ``make demo`` runs them), and this run is the suite's one real-time run of a
    shipped scenario to its end. three_obstacles in lockstep (the same checks, a different
    path; lockstep because no check here is about time) and in one process (in lockstep the
    layout does not change a run: see ``test_two_robots_each_in_its_namespace``).
    """
    lockstep = RUNS[request.param]
    out = tmp_path_factory.mktemp(request.param) / 'run'
    with domain_environ() as (domain_id, env):
        code, proc = run_scenario([str(SCENARIOS / f'{request.param}.yaml'), '--out', str(out)]
                                  + (['--lockstep', '--single-process'] if lockstep else []), env,
                                  timeout=240.0,
                                  figure=not lockstep)
    print(f'{request.param}: run_scenario took {proc.wall:.1f} s wall')
    return Run(request.param, out, code, proc, domain_id, lockstep)


def _messages(run, topic):
    return [msg for _, msg in run.bag.get(topic, [])]


def _trajectory(run):
    (traj,) = _messages(run, '/wmr/trajectory')
    return traj


def _t0(run):
    """Return t0 from the bag alone, checked against the controller's own view.

    Every event is stamped with the odometry sample it was computed at, so its stamp is an
    odometry stamp, ``stamp - time`` is the same t0 for all of them (the run's common start,
    not necessarily an odometry stamp), and that sample's position minus zeta'_d(time) is the
    event's tracking_error.
    """
    if 't0' in run.cache:
        return run.cache['t0']
    events = [e for e in _messages(run, '/wmr/events') if e.reason != 'stop']
    odom = sorted(_messages(run, '/odom'), key=lambda m: stamp(m.header))
    odom_t = np.array([stamp(m.header) for m in odom])
    stamps = np.array([stamp(e.header) for e in events])
    times = np.array([e.time for e in events])
    origins = stamps - times
    # Stamps near 1.8e9 s carry ~0.2 us of float rounding.
    assert np.ptp(origins) < 1e-6, f'stamp - time differs between events by {np.ptp(origins)}'
    k = np.clip(np.searchsorted(odom_t, stamps), 1, odom_t.size - 1)
    k = np.where(np.abs(odom_t[k - 1] - stamps) < np.abs(odom_t[k] - stamps), k - 1, k)
    off = np.abs(odom_t[k] - stamps)
    assert np.max(off) < 1e-6, f'an event not stamped with an odometry sample ({np.max(off)} s)'
    pose = np.array([[odom[j].pose.pose.position.x, odom[j].pose.pose.position.y] for j in k])
    mismatch = np.max(np.abs(pose - _planned_xy(run, times) - np.array(
        [e.tracking_error[:2] for e in events])))
    assert mismatch < 1e-6, f'event errors differ from their samples by {mismatch} m'
    run.cache['t0'] = float(np.min(origins))
    return run.cache['t0']


def _window(run, topic):
    """Return the samples of an odometry topic in the tracking window: tau (K,), poses (K, 3)."""
    traj = _trajectory(run)
    t0, end = _t0(run), float(traj.t[-1])
    rows = []
    for msg in _messages(run, topic):
        tau = stamp(msg.header) - t0
        if -1e-6 <= tau <= end + 1e-6:
            q = msg.pose.pose.orientation
            rows.append((tau, msg.pose.pose.position.x, msg.pose.pose.position.y,
                         math.atan2(2.0 * q.w * q.z, 1.0 - 2.0 * q.z * q.z)))
    arr = np.array(rows)
    return arr[:, 0], arr[:, 1:]


def _planned_xy(run, tau):
    """zeta'_d(tau) positions: the exact arc of eq. (1) from the node before each tau.

    Written out here (not wmr_common.unicycle) so that the check is independent of the code that
    computed the summary.
    """
    traj = _trajectory(run)
    t = np.asarray(traj.t)
    k = np.clip(np.searchsorted(t, tau, side='right') - 1, 0, t.size - 2)
    dt = np.clip(tau, t[0], t[-1]) - t[k]
    x, y, theta = (np.asarray(a)[k] for a in (traj.x, traj.y, traj.theta))
    v, omega = np.asarray(traj.v)[k], np.asarray(traj.omega)[k]
    turn = omega * dt
    small = np.abs(turn) < 1e-9
    safe = np.where(small, 1.0, omega)
    ds = np.where(small, v * dt * np.cos(theta + 0.5 * turn),
                  v / safe * (np.sin(theta + turn) - np.sin(theta)))
    dc = np.where(small, v * dt * np.sin(theta + 0.5 * turn),
                  -v / safe * (np.cos(theta + turn) - np.cos(theta)))
    return np.column_stack([x + ds, y + dc])


def _distance_to_polyline(points, vertices):
    """Distance of each point (K, 2) to a polyline through vertices (M, 2)."""
    a, b = vertices[:-1], vertices[1:]
    ab = b - a
    length2 = np.maximum(np.sum(ab * ab, axis=1), 1e-18)
    ap = points[:, None, :] - a[None, :, :]
    s = np.clip(np.sum(ap * ab[None], axis=2) / length2[None], 0.0, 1.0)
    nearest = a[None] + s[..., None] * ab[None]
    return np.min(np.linalg.norm(points[:, None, :] - nearest, axis=2), axis=1)


def _clearance(run):
    """Return min |p - c| - (R + r) over the ground truth, obstacles and r of the scenario."""
    truth = np.array([[m.pose.pose.position.x, m.pose.pose.position.y]
                      for m in _messages(run, '/sim/ground_truth')])
    r = float(run.scenario['robot']['radius'])
    gaps = [np.min(np.hypot(truth[:, 0] - o['x'], truth[:, 1] - o['y'])) - o['radius'] - r
            for o in run.scenario['obstacles']]
    return float(min(gaps))


def test_sim_obstacles_are_the_scenario_obstacles(run):
    """The simulator latches the obstacles it simulates: the scenario's, still."""
    (msg,) = _messages(run, '/sim/obstacles')
    assert [(o.x, o.y, o.radius, o.vx, o.vy) for o in msg.obstacles] == [
        (o['x'], o['y'], o['radius'], 0.0, 0.0) for o in run.scenario['obstacles']]


def test_run_completes_cleanly(run):
    assert run.code == 0, run.proc.output
    assert run.summary['completed'] is True
    states = [m.data for m in _messages(run, '/wmr/controller_state')]
    assert states[-1] == 'done' and 'tracking' in states, states
    if run.lockstep:        # one process: every node's lines in one log, under its name
        log = (run.out / 'logs' / 'nodes.log').read_text()
        for node in ('sim_node', 'controller_node', 'planner_node'):
            assert f'[{node}]' in log, node
    else:
        for node in ('sim_node', 'controller_node', 'planner_node'):
            assert (run.out / 'logs' / f'{run.name}.{node}.log').stat().st_size > 0
    assert (run.out / 'logs' / 'recorder.log').exists()
    for log in (run.out / 'logs').iterdir():
        assert 'Traceback' not in log.read_text(errors='replace'), log.read_text()
    if run.lockstep:        # drawn in the real-time run only (system_support: --no-figure)
        assert run.summary['figure'] is None and not (run.out / 'figure.png').exists()
    else:
        assert (run.out / 'figure.png').stat().st_size > 10_000
        assert run.summary['figure'] == str(run.out / 'figure.png')
    assert f'ROS_DOMAIN_ID={run.domain_id}' in run.proc.stdout.text


def test_no_collision(run):
    collisions = [int(m.data) for m in _messages(run, '/sim/collisions')]
    assert collisions and max(collisions) == 0
    assert _clearance(run) > 0.0


def test_lane_kept(run):
    events = _messages(run, '/wmr/events')
    assert min(float(e.h_cbf) for e in events) > 0.0
    # Independently: the robot (ground truth) stays within r_hw of the planned path.
    traj = _trajectory(run)
    _, truth = _window(run, '/sim/ground_truth')
    vertices = np.column_stack([traj.x, traj.y])
    assert np.max(_distance_to_polyline(truth[:, :2], vertices)) < LANE_HALF_WIDTH


def test_final_error_below_5cm(run):
    traj = _trajectory(run)
    # After the 'end' event the robot has stopped: its last pose against zeta'_d(T).
    last = _messages(run, '/sim/ground_truth')[-1].pose.pose.position
    assert math.hypot(last.x - traj.x[-1], last.y - traj.y[-1]) < FINAL_ERROR_LIMIT
    assert run.summary['final_tracking_error'] < FINAL_ERROR_LIMIT


def test_commands_only_at_events(run):
    commands = run.bag['/cmd_vel']
    events = run.bag['/wmr/events']
    assert len(commands) == len(events) > 2
    assert [e.reason for _, e in events][0] == 'first'
    assert [e.reason for _, e in events][-1] == 'end'
    assert [int(e.index) for _, e in events] == list(range(len(events)))
    sent = publish_times(run.out / 'bag', ('/cmd_vel', '/wmr/events'))
    assert [t for t, _ in sent['/cmd_vel']] == [t for t, _ in commands]
    assert [t for t, _ in sent['/wmr/events']] == [t for t, _ in events]
    for (_, cmd), (_, event) in zip(commands, events):
        assert (cmd.linear.x, cmd.angular.z) == (event.v, event.omega)
    ticks, _ = _window(run, '/odom')
    assert len(commands) <= 0.1 * ticks.size, (len(commands), ticks.size)
    # Sent at the event: each command was published in its event's tick, before the event
    # that reports it (controller_node._publish sends the command, then the event) and after
    # the previous event, by the DDS source stamps of both. An order, not a threshold (it was
    # |command - event| < 0.5 s of wall time, which a descheduled controller could break, and
    # which a command one event late, 0.36 s apart on average, mostly passed): one sent late
    # by any time, after its event, fails it. The recorder's delay is left out.
    command_sent = [t for _, t in sent['/cmd_vel']]
    event_sent = [t for _, t in sent['/wmr/events']]
    out_of_order = [k for k in range(len(command_sent))
                    if not (k == 0 or event_sent[k - 1] <= command_sent[k])
                    or not command_sent[k] <= event_sent[k]]
    assert not out_of_order, [(k, command_sent[k], event_sent[k]) for k in out_of_order[:3]]
    if run.lockstep:
        _assert_sent_at_their_samples_in_lockstep(run, sent)
        return
    for (t_cmd, _), (_, event) in zip(commands, events):
        # Recorded no earlier than its sample's stamp (one odometry period of rounding).
        assert -0.011 <= t_cmd * 1e-9 - stamp(event.header)


def _assert_sent_at_their_samples_in_lockstep(run, sent):
    """In lockstep: each command and its event were sent between their sample and the next.

    The real-time run's form (the command recorded no earlier than its sample's stamp) says
    nothing here: the recorder logs on the system clock, the stamps are sim time. What lockstep
    gives instead, with no threshold: the sim publishes the next sample only after the
    controller acknowledged this one, after publishing the command and the event it caused,
    and after the command reached the sim. So by the DDS source stamps (one machine clock),
    the sample at the event's stamp was published first, the command and the event after it,
    and the next sample after both. An event stamped with a sample it was not computed at, or
    a command sent late (a tick later), fails it.
    """
    from nav_msgs.msg import Odometry

    odom = first_publish_by_stamp(run.out / 'bag', '/odom', Odometry)
    stamps = sorted(odom)
    following = dict(zip(stamps[:-1], stamps[1:]))
    without_next = 0
    for (_, event), (_, cmd_sent), (_, event_sent) in zip(
            run.bag['/wmr/events'], sent['/cmd_vel'], sent['/wmr/events']):
        key = event.header.stamp.sec * 1_000_000_000 + event.header.stamp.nanosec
        assert key in odom, f'event {event.index} not stamped with an odometry sample'
        assert odom[key] <= min(cmd_sent, event_sent), (event.index, odom[key], cmd_sent)
        if key in following:
            assert max(cmd_sent, event_sent) <= odom[following[key]], \
                (event.index, cmd_sent, event_sent, odom[following[key]])
        else:
            without_next += 1
    assert without_next <= 1          # only the last event's sample may be the bag's last


def test_bag_readable_with_rosbags_and_mcap(run):
    from geometry_msgs.msg import Twist
    from wmr_interfaces.msg import TriggerEvent

    meta = yaml.safe_load((run.out / 'bag' / 'metadata.yaml').read_text())
    info = meta['rosbag2_bagfile_information']
    assert info['storage_identifier'] == 'mcap'
    declared = {t['topic_metadata']['name']: t['message_count']
                for t in info['topics_with_message_count']}
    assert set(declared) == {f'/{t}' for t in RUN_TOPICS}
    assert {t: len(rows) for t, rows in run.bag.items()} == declared
    counts, decoded, profile = read_bag_mcap(
        run.out / 'bag', {'/cmd_vel': Twist, '/wmr/events': TriggerEvent})
    assert profile == 'ros2'
    assert counts == declared
    assert [(m.linear.x, m.angular.z) for m in decoded['/cmd_vel']] == \
        [(m.linear.x, m.angular.z) for m in _messages(run, '/cmd_vel')]
    assert [m.reason for m in decoded['/wmr/events']] == \
        [m.reason for m in _messages(run, '/wmr/events')]


def test_summary_consistent_with_bag(run):
    s = run.summary
    traj = _trajectory(run)
    end = float(traj.t[-1])
    events = _messages(run, '/wmr/events')
    in_window = [e for e in events if float(e.time) <= end + 1e-6]
    tau, odom = _window(run, '/odom')
    assert s['ticks'] == tau.size
    assert s['events'] == len(in_window)
    assert s['update_reduction'] == pytest.approx(1.0 - len(in_window) / tau.size)
    assert s['update_reduction'] >= 0.9
    assert s['min_h_cbf'] == pytest.approx(min(float(e.h_cbf) for e in in_window))
    assert s['collisions'] == 0
    assert s['min_obstacle_clearance'] == pytest.approx(_clearance(run), abs=1e-9)
    error = np.linalg.norm(odom[:, :2] - _planned_xy(run, tau), axis=1)
    assert s['final_tracking_error'] == pytest.approx(error[-1], abs=1e-6)
    assert s['rms_tracking_error'] == pytest.approx(np.sqrt(np.mean(error ** 2)), abs=1e-6)
    assert s['max_tracking_error'] == pytest.approx(error.max(), abs=1e-6)
    assert s['events_by_reason'] == {r: sum(e.reason == r for e in in_window)
                                     for r in {e.reason for e in in_window}}


def _layout_fields():
    """(topic, field path) of everything the shipped Foxglove layout shows."""
    import re
    layout = json.loads((pathlib.Path(__file__).resolve().parents[1] / 'bringup_scripts'
                         / 'foxglove' / 'wmr_layout.json').read_text())
    fields = []
    for panel, config in layout['configById'].items():
        for name in (config.get('topics') or {}):
            fields.append((name, ''))
        for item in config.get('paths') or []:
            match = re.match(r'^(/[^.]+)\.?(.*)$', item['value'])
            fields.append((match.group(1), match.group(2)))
    assert fields and {'3D', 'Plot'} <= {p.split('!')[0] for p in layout['configById']}
    return fields


def test_tf_recorded_and_equal_to_the_odometry(run):
    """run_scenario records the simulator's tf: odom -> base_link at each odometry pose."""
    odom = {round(stamp(m.header) * 1e9): m.pose.pose for m in _messages(run, '/odom')}
    tfs = _messages(run, '/tf')
    assert len(tfs) >= 0.95 * len(odom) > 1000
    matched = 0
    for msg in tfs:
        (tf,) = msg.transforms
        assert (tf.header.frame_id, tf.child_frame_id) == ('odom', 'base_link')
        pose = odom.get(round(stamp(tf.header) * 1e9))
        if pose is None:
            continue
        assert tf.transform.translation.x == pose.position.x
        assert tf.transform.translation.y == pose.position.y
        assert tf.transform.rotation.z == pose.orientation.z
        assert tf.transform.rotation.w == pose.orientation.w
        matched += 1
    assert matched >= 0.95 * len(tfs)


def test_foxglove_layout_names_only_what_the_bag_has(run):
    import re
    for topic, field in _layout_fields():
        assert run.bag.get(topic), f'layout names {topic}, which the bag has not'
        msg = run.bag[topic][-1][1]
        for part in [p for p in field.split('.') if p]:
            name, index = re.match(r'^(\w+)(?:\[(\d+)\])?$', part).groups()
            msg = getattr(msg, name)              # AttributeError: a field that does not exist
            if index is not None:
                assert int(index) < len(msg), f'{topic}.{field}: {len(msg)} elements'
                msg = msg[int(index)]


def test_two_robots_each_in_its_namespace(tmp_path):
    """--robots 2 in one process: own topics per namespace, each robot completes its path.

    In lockstep (for N robots: one clock, advanced when both controllers answered): which
    robot tracks how well does not depend on the load (at sim time without lockstep a
    lagging follower tracked worse, 8 cm final error at K = 2 with a busy process besides).
    In one process (``--single-process``, the container: issue 14 item 2), which is this
    suite's end-to-end run of that layout; in lockstep the layout does not change a run (the
    processes and one-process runs of ``test_system_lockstep_multi.py`` are identical message
    for message), so the namespaces of a run with processes are those of its crossing_lanes
    run with processes.
    """
    out = tmp_path / 'two'
    with domain_environ() as (domain_id, env):
        code, proc = run_scenario([str(SCENARIOS / 'fig1.yaml'), '--out', str(out),
                                   '--robots', '2', '--lockstep', '--single-process'], env,
                                  timeout=240.0, figure=True)
    print(f'two robots: run_scenario took {proc.wall:.1f} s wall')
    assert code == 0, proc.output
    bag = read_bag(out / 'bag')
    assert set(bag) == {f'/robot{k}/{t}' for k in (1, 2) for t in RUN_TOPICS}
    summary = json.loads((out / 'summary.json').read_text())
    ends = {}
    for k in (1, 2):
        ns = f'/robot{k}'
        assert [m.data for _, m in bag[f'{ns}/wmr/controller_state']][-1] == 'done'
        assert len(bag[f'{ns}/cmd_vel']) == len(bag[f'{ns}/wmr/events']) > 2
        # The plan in force at the end (robot2 may replan against robot1's plan, issue 12).
        _, traj = bag[f'{ns}/wmr/trajectory'][-1]
        # Each robot its own reference: copies 3 m apart (--spacing default).
        assert traj.y_ref[0] == pytest.approx(3.0 * (k - 1))
        last = bag[f'{ns}/sim/ground_truth'][-1][1].pose.pose.position
        ends[k] = (last.x, last.y)
        assert math.hypot(last.x - traj.x[-1], last.y - traj.y[-1]) < FINAL_ERROR_LIMIT
        # Both on the one clock, tracking at the same time: the same odometry stamps (at
        # real time this was: both stamps on the wall clock, their first within 5 s).
        stamps = [{round(stamp(m.header) * 1e9) for _, m in bag[f'/robot{j}/odom']}
                  for j in (1, k)]
        assert len(stamps[0] & stamps[1]) >= 2000 and len(stamps[0] ^ stamps[1]) <= 2, \
            sorted(stamps[0] ^ stamps[1])[:10]
        s = summary['robots'][f'robot{k}']
        assert s['namespace'] == ns and s['collisions'] == 0
        # 3 m apart: never in contact; each simulator checked against the other robot.
        assert s['robot_collisions'] == 0
        assert [m.data for _, m in bag[f'{ns}/sim/robot_collisions']][-1] == 0
        assert s['final_tracking_error'] < FINAL_ERROR_LIMIT
        assert s['update_reduction'] >= 0.9
        # The figures of Fig. 1 (a run with processes: about 50 events in 2001 samples,
        # millimetre tracking).
        assert s['ticks'] >= 1990 and 30 <= s['events'] <= 80, (s['ticks'], s['events'])
        assert s['rms_tracking_error'] < 0.01 and s['min_h_cbf'] > 0.0
    assert summary['completed']
    assert ends[2][1] - ends[1][1] == pytest.approx(3.0, abs=0.05)
    # One common start (issue 12): each trajectory's time 0 is the first odometry sample at
    # or after the runner's start time, so the two lie within one odometry period (10 ms;
    # each robot starting on receipt of its own plan, they were 0.16 s apart).
    from wmr_bag.summary import load_run
    t0 = [load_run(out / 'bag', f'/robot{k}').t0 for k in (1, 2)]
    assert abs(t0[1] - t0[0]) <= 0.0101, t0
    assert (out / 'figure.png').exists() and (out / 'figure_robot2.png').exists()
    # One process for all nodes (each robot's planner, controller and sim), one for the
    # recorder; each node's lines in the one log under its name.
    assert sorted(p.name for p in (out / 'logs').glob('*.log')) == ['nodes.log', 'recorder.log']
    log = (out / 'logs' / 'nodes.log').read_text()
    assert 'container: 4 node(s) on one executor' in log, log[-2000:]
    for k in (1, 2):
        for node in ('sim_node', 'controller_node', 'planner_node'):
            assert f'[robot{k}.{node}]' in log, (k, node)


def test_simulator_moves_the_obstacles_and_checks_their_true_positions(tmp_path):
    """Issue 12: the simulator moves scenario obstacles and checks their true positions.

    The robot drives a straight line to (4, 0) in 8 s and stops there. An obstacle starts at
    (4, -4.65), far from the line, and moves +y at 0.5 m/s from reference time 0 (the common
    start, the controller's t0): it reaches the robot at rest at t = 8.3 s, after the plan
    ends (so the planner has nothing to avoid; the controller's filter is off, or it would
    move the robot at rest off it). The simulator's
    ``sim/obstacles`` says so: stamped at t0 (within one odometry period). Checked from the
    bag alone: against the obstacle's true (moving) centre the robot's disc is hit and the
    simulator counted it, and summary.json's clearance is that gap; against its start position
    the robot was never near it (a simulator with still obstacles would have counted nothing).
    In lockstep: the obstacle moves on sim time; nothing here is about wall time. In one
    process, as the module's other lockstep runs.
    """
    from system_support import write_scenario

    scenario = {
        'name': 'moving', 'frame_id': 'odom',
        'reference': {'type': 'line', 'start': [0.0, 0.0], 'heading': 0.0, 'speed': 0.5,
                      'duration': 8.0},
        'obstacles': [{'x': 4.0, 'y': -4.65, 'radius': 0.3, 'vx': 0.0, 'vy': 0.5}],
        'robot': {'radius': 0.2},
        'planner': {'margin': 0.1, 'nodes': 40},
        # Without the filter: with it the controller moves the robot at rest off the closing
        # obstacle (test_controller_liveness), and this test is about the simulator's truth.
        'controller': {'safety_filter': False},
    }
    path = write_scenario(tmp_path / 'moving.yaml', scenario)
    out = tmp_path / 'run'
    with domain_environ() as (_, env):
        code, proc = run_scenario([str(path), '--out', str(out), '--lockstep',
                                   '--single-process'], env,
                                  timeout=240.0)
    assert code == 0, proc.output
    bag = read_bag(out / 'bag')
    # Reference time 0 from the controller's events (stamp - time bounds t0 from above).
    t_ref0 = stamp(bag['/sim/obstacles'][-1][1].header)
    bound = min(stamp(m.header) - m.time for _, m in bag['/wmr/events'])
    assert -0.03 <= t_ref0 - bound <= 1e-6, (t_ref0, bound)
    truth = np.array([[stamp(m.header), m.pose.pose.position.x, m.pose.pose.position.y]
                      for _, m in bag['/sim/ground_truth']])
    since = np.clip(truth[:, 0] - t_ref0, 0.0, None)
    centre_y = -4.65 + 0.5 * since
    gap = np.hypot(truth[:, 1] - 4.0, truth[:, 2] - centre_y) - (0.3 + 0.2)
    still_gap = np.hypot(truth[:, 1] - 4.0, truth[:, 2] + 4.65) - 0.5
    collisions = [m.data for _, m in bag['/sim/collisions']][-1]
    assert still_gap.min() > 1.0                      # never near the start position
    hit = truth[gap < 0.0, 0]
    assert hit.size > 0, 'the sim stopped before the obstacle arrived'
    # The contact began when the true centre reached the disc: 8.3 s after reference time 0.
    assert hit[0] - t_ref0 == pytest.approx(8.3, abs=0.15)
    assert collisions == 1, collisions
    # The simulator's sim/obstacles: the obstacle with its velocity, (x, y) at its stamp; the
    # summary's clearance is against it where it is at each sample (here: the hit).
    sim_msg = bag['/sim/obstacles'][-1][1]           # the last: still ones before the start
    (o,) = sim_msg.obstacles
    assert (o.x, o.y, o.radius, o.vx, o.vy) == (4.0, -4.65, 0.3, 0.0, 0.5)
    age = truth[:, 0] - stamp(sim_msg.header)
    true_gap = np.hypot(truth[:, 1] - 4.0, truth[:, 2] - (-4.65 + 0.5 * age)) - 0.5
    summary = json.loads((out / 'summary.json').read_text())
    assert true_gap.min() < 0.0
    assert summary['min_obstacle_clearance'] == pytest.approx(true_gap.min(), abs=1e-6)
