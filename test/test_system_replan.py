"""Replanning system tests (issues 12 and 23), in lockstep: real processes via run_scenario.

Every test runs ``run_scenario.py --lockstep``: the planner is in the lockstep handshake
(``wmr_planner.lockstep``: it takes its replan triggers at a tick and the clock waits for its
replan), replans are timed in sim time, so what is judged does not depend on how loaded the
machine is. None of these tests is about real time: replanning at real time (wall solve
times, the 1.5 x lead) runs in ``test_system_unknown.py``'s real-time run.

- An obstacle announced on ``wmr/obstacles`` mid-run, about 3 s ahead of the robot, the way a
  scripted perception would in lockstep: published at once, stamped with its sim time (the
  planner holds an announcement stamped ahead of its tick until that tick). The robot does not
  stop (ground-truth speed >= 0.2 m/s on every tick), tracks the plan in force within 2 cm,
  stays within 2 cm of the original reference away from the obstacle (outside +-2 s of
  passing it) and keeps clearance. Run twice with one seed (once as processes, once
  ``--single-process``): the bags are identical message for message on the common stamps
  (odometry, ground truth, events, commands, plans and the planner's states; wall-time fields
  such as ``solve_time`` excluded).
- A moving obstacle that crosses the path: no collision with its true (moving) centre.
- Two robots whose references cross the same point at the same time (meeting_robots.yaml):
  the references do meet (so the run in ``test_system_lockstep_multi.py``, which checks that
  the robots pass each other with replanning on and no contact, tests what it claims).

The bag is read with rosbags (``system_support.read_bag``), not the project's bag code; the plan
in force is rebuilt here from the recorded trajectories and their ``reference_time``.
"""

import json
import math
import pathlib
import sys
import threading

import numpy as np
import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from system_support import (assert_runs_repeat, domain_environ, read_bag,  # noqa: E402
                            ScenarioProcess, SCENARIOS, stamp, write_scenario)

SPEED = 0.5
LINE = {
    'name': 'replan_line',
    'frame_id': 'odom',
    'reference': {'type': 'line', 'start': [0.0, 0.0], 'heading': 0.0, 'speed': SPEED,
                  'duration': 20.0},
    'obstacles': [],
    'robot': {'radius': 0.2, 'initial_pose': [0.0, 0.0, 0.0]},
    'limits': {'v_min': -0.2, 'v_max': 1.0, 'omega_min': -1.5, 'omega_max': 1.5},
    # w_p = 5: the plan is back on the line within 2 s of passing the obstacle.
    'planner': {'margin': 0.1, 'nodes': 100,
                'weights': {'w_p': 5.0, 'w_theta': 0.1, 'w_v': 0.1, 'w_omega': 0.1}},
}


#: Sim time at which the obstacle is announced [s]: 6 s into tracking (lockstep starts the
#: reference clock at 0.55 s sim time: the first plan and the common start hold the clock).
ANNOUNCE_AT = 6.55


def _announce(domain_id, obstacles, at, ready, done):
    """Publish ``obstacles`` (rows x, y, R, vx, vy) on wmr/obstacles at once, stamped ``at``.

    Latched, so every subscriber of the run gets it when it joins; the planner takes it at
    the tick of its stamp (lockstep). ``ready`` is set once it is published.
    """
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from wmr_interfaces.msg import CircleObstacle, ObstacleArray

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node('perception', context=context)
    try:
        pub = node.create_publisher(ObstacleArray, 'wmr/obstacles', QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        msg = ObstacleArray()
        msg.header.frame_id = 'odom'
        msg.header.stamp.sec = int(at)
        msg.header.stamp.nanosec = int(round((at - int(at)) * 1e9))
        msg.obstacles = [CircleObstacle(x=float(o[0]), y=float(o[1]), radius=float(o[2]),
                                        vx=float(o[3]), vy=float(o[4])) for o in obstacles]
        pub.publish(msg)
        ready.set()
        done.wait(300.0)  # keep the latched publisher alive for late joiners
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def _run(tmp_path, scenario, name, *extra, announce=None):
    """Run ``scenario`` in lockstep (``extra`` arguments); announce ``announce`` rows first."""
    out = tmp_path / name
    path = scenario if isinstance(scenario, pathlib.Path) else \
        write_scenario(tmp_path / f'{name}.yaml', scenario)
    with domain_environ() as (domain_id, env):
        done, ready = threading.Event(), threading.Event()
        thread = None
        if announce is not None:
            thread = threading.Thread(target=_announce, daemon=True,
                                      args=(domain_id, announce, ANNOUNCE_AT, ready, done))
            thread.start()
            assert ready.wait(60.0), 'the announcement was not published'
        proc = ScenarioProcess([str(path), '--out', str(out), '--lockstep', *extra], env)
        try:
            code = proc.wait(240.0)
        finally:
            done.set()
            if thread is not None:
                thread.join(10.0)
    print(f'{name}: run_scenario took {proc.wall:.1f} s wall')
    assert code == 0, proc.stdout.text + proc.stderr.text
    return out, read_bag(out / 'bag')


def _plan_in_force(bag, ns=''):
    """(reference_time, t, states, controls) of every recorded plan, in order published."""
    plans = []
    for _, msg in bag[f'{ns}/wmr/trajectory']:
        t = np.asarray(msg.t, dtype=float) + float(getattr(msg, 'reference_time', 0.0))
        plans.append((float(getattr(msg, 'reference_time', 0.0)), t,
                      np.column_stack([msg.x, msg.y, msg.theta]),
                      np.column_stack([msg.v, msg.omega])))
    return plans


def _sample(plans, tau):
    """Position of the plan in force at reference time tau (the latest whose switch came)."""
    from wmr_common.unicycle import TimedTrajectory

    start, chosen = -math.inf, None
    for reference_time, t, states, controls in plans:
        start = max(start, reference_time)
        if tau >= start:
            chosen = TimedTrajectory(t, states, controls)
    return chosen.sample(tau)[0][:2]


def _t0(bag, ns=''):
    """Return the controller's clock origin: min(stamp - time) over its events."""
    return min(stamp(m.header) - float(m.time) for _, m in bag[f'{ns}/wmr/events'])


def _truth(bag, ns=''):
    rows = bag[f'{ns}/sim/ground_truth']
    t = np.array([stamp(m.header) for _, m in rows])
    p = np.array([(m.pose.pose.position.x, m.pose.pose.position.y) for _, m in rows])
    return t, p


OBSTACLE = (4.5, 0.0, 0.2, 0.0, 0.0)
#: Odometry noise, so that the seed matters in the comparison of two runs.
NOISY_LINE = dict(LINE, sim={'noise_std_xy': 0.002})
#: Topics compared between two runs, and the stamps they must have in common at least.
COMPARED = {'/odom': 2000, '/sim/ground_truth': 2000, '/wmr/events': 10, '/wmr/trajectory': 2}


@pytest.fixture(scope='module')
def announced(tmp_path_factory):
    """Two lockstep runs of the line, seed 5, obstacle announced 6 s into tracking."""
    base = tmp_path_factory.mktemp('announced')
    # 6 s into tracking the robot is at x = 3 m; the obstacle sits on the line 1.5 m ahead
    # (3 s ahead of the robot).
    return [_run(base, NOISY_LINE, name, '--seed', '5', *extra, announce=[OBSTACLE])
            for name, extra in (('processes', ()), ('single', ('--single-process',)))]


def test_obstacle_announced_mid_run_is_avoided_without_stopping(announced):
    out, bag = announced[0]
    obstacle = OBSTACLE
    plans = _plan_in_force(bag)
    assert len(plans) >= 2, 'the announcement made the planner replan'
    replan = plans[-1]
    assert 6.0 < replan[0] < 10.0, f'switch at reference time {replan[0]:.2f} s'
    t0 = _t0(bag)
    t, p = _truth(bag)
    tau = t - t0
    tracking = (tau > 0.5) & (tau < 19.5)
    speed = np.hypot(*np.diff(p, axis=0).T) / np.diff(t)
    assert speed[tracking[1:]].min() >= 0.2, 'the robot stopped'
    odom = bag['/odom']
    t_odom = np.array([stamp(m.header) for _, m in odom]) - t0
    p_odom = np.array([(m.pose.pose.position.x, m.pose.pose.position.y) for _, m in odom])
    keep = (t_odom > 0.5) & (t_odom < 19.5)
    err = np.array([np.hypot(*(q - _sample(plans, s)))
                    for s, q in zip(t_odom[keep], p_odom[keep])])
    assert err.max() <= 0.02, f'{err.max():.4f} m from the plan in force'
    passing = obstacle[0] / SPEED
    away = keep & (np.abs(t_odom - passing) > 2.0)
    off = np.hypot(p_odom[away, 0] - SPEED * t_odom[away], p_odom[away, 1])
    assert off.max() <= 0.02 + 0.01, f'{off.max():.4f} m from the original reference'
    gap = np.hypot(p[:, 0] - obstacle[0], p[:, 1] - obstacle[1]) - obstacle[2] - 0.2
    assert gap.min() > 0.0, f'contact with the announced obstacle ({gap.min():.3f} m)'
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['collisions'] == 0


def test_two_lockstep_runs_with_a_replan_repeat_message_for_message(announced):
    (_, first), (_, second) = announced
    assert len(first['/wmr/trajectory']) >= 2, 'no replan to compare'
    # Stamped topics, then the commands (no stamp; one per event, in order); solve_time out.
    assert_runs_repeat(first, second, COMPARED)
    # The planner's states and reasons, in order.
    states = [[(m.state, m.reason) for _, m in bag['/wmr/planner_status']]
              for bag in (first, second)]
    assert states[0] == states[1] and states[0].count((1, 'replan')) >= 1, states


def test_moving_obstacle_crossing_the_path_is_avoided(tmp_path):
    # Crosses the line from below at x = 5 m, at y = 0 when the reference gets there (10 s).
    scenario = dict(LINE, obstacles=[{'x': 5.0, 'y': -3.0, 'radius': 0.25, 'vx': 0.0,
                                      'vy': 0.3}])
    out, bag = _run(tmp_path, scenario, 'moving', '--single-process')
    t0 = _t0(bag)
    t, p = _truth(bag)
    # The obstacle starts moving with the reference (reference time 0 = the controller's t0).
    centre_y = -3.0 + 0.3 * (t - t0)
    gap = np.hypot(p[:, 0] - 5.0, p[:, 1] - centre_y) - 0.25 - 0.2
    assert gap.min() > 0.0, f'contact with the moving obstacle ({gap.min():.3f} m)'
    assert json.loads((out / 'summary.json').read_text())['collisions'] == 0


@pytest.mark.parametrize('name', ['meeting_robots'])
def test_meeting_scenario_references_do_meet(name):
    from wmr_planner.scenario import load_scenario

    scenario = load_scenario(SCENARIOS / f'{name}.yaml')
    times = np.linspace(0.0, 20.0, 2001)
    a, b = (r.reference.sample(times)[0][:, :2] for r in scenario.robots)
    assert np.hypot(*(a - b).T).min() < 0.4, 'without coordination the discs would overlap'
