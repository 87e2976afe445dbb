"""Summary and Fig. 1 plot of a run recorded from real publishers (synthetic run, /robot1)."""

import json
import math
import pathlib
import subprocess
import sys
import time

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
import numpy as np
import pytest
from std_msgs.msg import UInt32

from wmr_bag.recorder import Recorder
from wmr_bag.summary import load_run, summarize
from wmr_bag.writer import BagWriter
from wmr_common.conversions import time_from_ns
from wmr_common.unicycle import TimedTrajectory
from wmr_interfaces.msg import CircleObstacle, CriticState, Trajectory, TriggerEvent

BAG_PY = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'bag.py'
STAMP0 = 100.0          # stamp of tau = 0 [s]
R_HW = 0.3              # lane half-width [m]
OBSTACLE = (2.6, -0.9, 0.3)
ROBOT_RADIUS, MARGIN = 0.2, 0.1
DT = 0.05               # odometry period [s]


def _header(msg, stamp):
    time_from_ns(int(round(stamp * 1e9)), msg.header.stamp)
    msg.header.frame_id = 'odom'
    return msg


def _synthetic_run():
    """Planned trajectory, ticks with a known lateral offset d(tau), events, critic."""
    t = np.linspace(0.0, 10.0, 101)
    controls = np.column_stack([np.full(100, 0.5), 0.15 * np.sin(0.6 * t[:-1])])
    traj = TimedTrajectory.from_rollout(t, [0.0, 0.0, 0.0], controls)
    tau = np.round(np.arange(-10, 211) * DT, 9)          # ticks from -0.5 s to 10.5 s
    desired, _ = traj.sample(tau)
    d = 0.05 * np.sin(1.3 * tau) + 0.02                   # lateral offset [m]
    normal = np.column_stack([-np.sin(desired[:, 2]), np.cos(desired[:, 2])])
    pose = desired.copy()
    pose[:, :2] += d[:, None] * normal
    pose[:, 2] += 0.01
    in_window = (tau >= 0.0) & (tau <= 10.0)
    ticks = np.flatnonzero(in_window)
    event_ticks = list(ticks[::7]) + [ticks[-1]]
    return traj, tau, pose, d, in_window, event_ticks


def _record(context, bag):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile
    traj, tau, pose, d, in_window, event_ticks = _synthetic_run()
    latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    queue = QoSProfile(depth=1000)
    node = rclpy.create_node('fake_run', namespace='/robot1', context=context)
    rec_node = rclpy.create_node('bag_recorder_in_test', context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(rec_node)
    writer = BagWriter(bag, exact_cdr=False)
    recorder = None
    try:
        pubs = {
            'odom': node.create_publisher(Odometry, 'odom', queue),
            'truth': node.create_publisher(Odometry, 'sim/ground_truth', queue),
            'collisions': node.create_publisher(UInt32, 'sim/collisions', queue),
            'plan': node.create_publisher(Path, 'plan', latched),
            'traj': node.create_publisher(Trajectory, 'wmr/trajectory', latched),
            'events': node.create_publisher(TriggerEvent, 'wmr/events', queue),
            'critic': node.create_publisher(CriticState, 'wmr/critic', queue),
        }
        dense_t, dense = traj.dense(2)
        msg = Trajectory(t=list(traj.t), x=list(traj.states[:, 0]), y=list(traj.states[:, 1]),
                         theta=list(traj.states[:, 2]), v=list(traj.controls[:, 0]),
                         omega=list(traj.controls[:, 1]), x_ref=list(0.5 * traj.t),
                         y_ref=[0.0] * len(traj.t),
                         obstacles=[CircleObstacle(x=OBSTACLE[0], y=OBSTACLE[1],
                                                   radius=OBSTACLE[2])],
                         robot_radius=ROBOT_RADIUS, margin=MARGIN, success=True)
        pubs['traj'].publish(_header(msg, STAMP0))
        path = _header(Path(), STAMP0)
        for x, y, _ in dense:
            p = PoseStamped()
            p.pose.position.x, p.pose.position.y = float(x), float(y)
            path.poses.append(p)
        pubs['plan'].publish(path)
        recorder = Recorder(rec_node, writer, regex='/robot1/.*', discovery_period=0.1)
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and not all(
                p.get_subscription_count() for p in pubs.values()):
            executor.spin_once(timeout_sec=0.02)
        assert all(p.get_subscription_count() for p in pubs.values()), 'not subscribed'
        published_events = []
        previous_event = None
        for k in range(tau.size):
            stamp = STAMP0 + tau[k]
            odom = _header(Odometry(), stamp)
            odom.pose.pose.position.x, odom.pose.pose.position.y = pose[k, :2]
            odom.pose.pose.orientation.z = math.sin(pose[k, 2] / 2)
            odom.pose.pose.orientation.w = math.cos(pose[k, 2] / 2)
            odom.twist.twist.linear.x = 0.5
            pubs['odom'].publish(odom)
            pubs['truth'].publish(odom)
            if k in event_ticks:
                _, _, ref_theta = traj.sample(tau[k])[0]
                error = [float(pose[k, 0] - traj.sample(tau[k])[0][0]),
                         float(pose[k, 1] - traj.sample(tau[k])[0][1]), 0.01]
                index = len(published_events)
                ev = _header(TriggerEvent(index=index, time=float(tau[k]),
                                          inter_event_time=0.0 if previous_event is None
                                          else float(tau[k] - previous_event),
                                          reason='first' if index == 0 else (
                                              'end' if k == event_ticks[-1] else 'trigger'),
                                          h_cbf=float(R_HW - abs(d[k])), v=0.5,
                                          omega=0.01 * index), stamp)
                ev.tracking_error = error
                pubs['events'].publish(ev)
                pubs['critic'].publish(_header(CriticState(
                    event_index=index, weights=[1.0 + 0.01 * index, 0.5, -0.1 * index]), stamp))
                published_events.append(ev)
                previous_event = tau[k]
            if k % 50 == 0:
                pubs['collisions'].publish(UInt32(data=min(k // 100, 1)))
            executor.spin_once(timeout_sec=0.0)
            executor.spin_once(timeout_sec=0.001)
        expected = 2 * tau.size + len(published_events) * 2 + 2 + len(range(0, tau.size, 50))
        deadline = time.monotonic() + 60.0           # bounds a hang only
        while time.monotonic() < deadline and sum(recorder.counts.values()) < expected:
            executor.spin_once(timeout_sec=0.02)
        assert sum(recorder.counts.values()) == expected, recorder.counts
    finally:
        if recorder is not None:
            recorder.close()
        writer.close()
        node.destroy_node()
        rec_node.destroy_node()
    return traj, tau, pose, d, in_window, event_ticks, published_events


@pytest.fixture(scope='module')
def recorded_run(tmp_path_factory):
    """Record the synthetic run once for the module (its own domain and context)."""
    import rclpy
    from wmr_common.ros_isolation import isolated_environ, lease_domain_id
    import os
    saved = dict(os.environ)
    bag = tmp_path_factory.mktemp('plot') / 'run'
    with lease_domain_id() as lease:
        os.environ.update(isolated_environ(lease.domain_id))
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=lease.domain_id)
        try:
            facts = _record(context, bag)
        finally:
            rclpy.try_shutdown(context=context)
            os.environ.clear()
            os.environ.update(saved)
    return bag, facts


def test_summary_matches_independent_figures(recorded_run):
    bag, (traj, tau, pose, d, in_window, event_ticks, events) = recorded_run
    summary = summarize(load_run(bag, '/robot1'))
    ticks = int(np.count_nonzero(in_window))
    assert summary['ticks'] == ticks == 201
    assert summary['events'] == len(events) == len(event_ticks)
    assert summary['update_reduction'] == pytest.approx(1.0 - len(events) / ticks)
    # By construction the position error at a tick is the lateral offset d(tau).
    assert summary['rms_tracking_error'] == pytest.approx(
        math.sqrt(np.mean(d[in_window] ** 2)), rel=1e-6)
    assert summary['final_tracking_error'] == pytest.approx(abs(d[in_window][-1]), rel=1e-6)
    assert summary['rms_heading_error'] == pytest.approx(0.01, rel=1e-6)
    assert summary['min_h_cbf'] == pytest.approx(min(R_HW - abs(d[k]) for k in event_ticks))
    gap = np.hypot(pose[:, 0] - OBSTACLE[0], pose[:, 1] - OBSTACLE[1]) - OBSTACLE[2]
    assert summary['min_obstacle_clearance'] == pytest.approx(gap.min() - ROBOT_RADIUS)
    assert summary['collisions'] == 1
    assert summary['duration'] == pytest.approx(10.0)
    assert summary['lane_half_width'] == pytest.approx(R_HW, abs=1e-9)
    assert summary['lane_half_width_source'] == 'inferred'
    assert summary['events_by_reason'] == {'first': 1, 'end': 1, 'trigger': len(events) - 2}
    assert summary['max_inter_event_time'] == pytest.approx(
        max(np.diff([tau[k] for k in event_ticks])))
    # The Zeno figures are over trigger events (the first and the end event are exempt).
    gaps = np.diff([tau[k] for k in event_ticks])[:-1]
    assert summary['min_inter_event_time'] == pytest.approx(min(gaps))
    assert summary['one_tick_intervals'] == int(np.sum(np.diff(event_ticks)[:-1] == 1))
    assert summary['exempt_one_tick_intervals'] == int(np.diff(event_ticks)[-1] == 1)
    assert summarize(load_run(bag, '/robot1'), lane_half_width=0.25)['lane_half_width'] == 0.25


def test_other_namespace_has_nothing(recorded_run):
    bag, _ = recorded_run
    summary = summarize(load_run(bag, ''))
    assert summary['ticks'] == 0 and summary['events'] == 0
    assert summary['rms_tracking_error'] is None and summary['update_reduction'] is None


def test_plot_png_and_cli(recorded_run, tmp_path):
    """bag.py plot draws the figure and writes the summary it was drawn with.

    Drawn once, through the command line (bag.py plot calls plot_run): a drawing takes about
    10 s on a loaded 2-core machine, and the summary it returns is summarize()'s.
    """
    import matplotlib.image
    bag, _ = recorded_run
    out_png, out_json = tmp_path / 'cli.png', tmp_path / 'cli.json'
    result = subprocess.run([sys.executable, str(BAG_PY), 'plot', str(bag), '--namespace',
                             '/robot1', '-o', str(out_png), '--summary', str(out_json)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert out_png.stat().st_size > 20_000
    image = matplotlib.image.imread(out_png)
    assert image.shape[0] > 800 and image.shape[1] > 800
    assert image[..., :3].std() > 0.05                          # not a blank canvas
    summary = summarize(load_run(bag, '/robot1'))
    assert json.loads(out_json.read_text()) == json.loads(json.dumps(summary))
    info = subprocess.run([sys.executable, str(BAG_PY), 'info', str(bag)],
                          capture_output=True, text=True, timeout=60)
    assert info.returncode == 0
    assert 'Topic: /robot1/wmr/events' in info.stdout and 'Count: 221' in info.stdout
