"""System tests: lockstep with several robots on one clock (issue 23 item 2).

``run_scenario.py --lockstep`` with a multi-robot scenario: the first robot's sim owns the
clock, the others follow it, and the clock advances only when every robot's controller has
acknowledged the sample and every robot's commands have reached its own sim. Judged from the
bags alone, read with rosbags (``system_support.read_bag``), not the project's bag code:

- crossing_lanes.yaml, one seed, run twice (once as processes, once ``--single-process``):
  the bags are identical message for message on the common stamps (``odom``, ``cmd_vel``,
  ``wmr/events``, ``sim/ground_truth`` and ``wmr/trajectory`` of both robots, wall-time fields
  such as ``solve_time`` aside: ``system_support.assert_runs_repeat``), and
  every robot's samples carry the same stamps (one clock, no robot ahead).
- ``--robots 3`` copies of a short one-robot scenario, ``--single-process``: every robot
  tracks its own copy to the end on the one clock.
- meeting_robots.yaml in lockstep with replanning on (the planners in the handshake, issue 23
  item 2: run_scenario no longer turns replan_on_change off), in one process (in lockstep the
  layout does not change a run: the crossing_lanes pair above): both robots arrive at their
  plans' ends, never closer than the two discs, pass each other on the same sides as at real
  time (robot2 swerves to +x and crosses robot1's line ahead of it: a real-time run, checked
  by hand, passed so too), and each robot's events are within 5 % of the ROS-free loop of the
  same scenario (``wmr_bringup.replan_loop``: the same cores in sim time, no DDS; 11 and 43).
  A real-time run is no oracle of the event count on a loaded machine: by hand, 2026-12-24 at
  load average 14, robot2 had 45 events (lockstep 43, 4.4 % off) but robot1 18 (lockstep 11):
  its physics ran 0.2-0.34 s late three times (the run's own problems), and the tracking
  errors that made gave 17 trigger events where lockstep (and the loop) has only the
  max_interval guard's.

Lockstep, not real time: the outcome does not depend on how the machine is loaded.
"""

import json
import math
import pathlib
import sys

import numpy as np
import yaml

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from system_support import (assert_runs_repeat, domain_environ,  # noqa: E402, I100
                            messages_by_stamp, read_bag, run_scenario, SCENARIOS,
                            SHORT_SCENARIO, stamp, write_scenario)

ROBOTS = ('/robot1', '/robot2')


def _run(tmp_path: pathlib.Path, scenario: str | pathlib.Path, name: str, *extra: str) -> dict:
    out = tmp_path / name
    with domain_environ() as (_, env):
        code, proc = run_scenario([str(SCENARIOS / scenario), '--out', str(out), '--lockstep',
                                   *extra], env, timeout=240.0)
    print(f'{scenario} {" ".join(extra)}: run_scenario took {proc.wall:.1f} s wall')
    assert code == 0, proc.output
    return read_bag(out / 'bag')


def _truth(bag: dict, ns: str) -> tuple[np.ndarray, np.ndarray]:
    rows = bag[f'{ns}/sim/ground_truth']
    t = np.array([stamp(m.header) for _, m in rows])
    p = np.array([[m.pose.pose.position.x, m.pose.pose.position.y] for _, m in rows])
    order = np.argsort(t, kind='stable')
    return t[order], p[order]


def test_crossing_lanes_in_lockstep_repeats_message_for_message(tmp_path):
    first = _run(tmp_path, 'crossing_lanes.yaml', 'processes', '--seed', '7')
    second = _run(tmp_path, 'crossing_lanes.yaml', 'single', '--seed', '7',
                  '--single-process')
    for ns in ROBOTS:     # the whole 20 s at 100 Hz at least (the bags' ends may differ)
        assert_runs_repeat(first, second, {'odom': 2000, 'sim/ground_truth': 2000,
                                           'wmr/events': 11, 'wmr/trajectory': 1}, ns=ns)
    # One clock: both robots' samples at the same stamps over the tracking.
    stamps = [set(messages_by_stamp(first[f'{ns}/odom'])) for ns in ROBOTS]
    shared = stamps[0] & stamps[1]
    assert len(shared) >= 2000 and len(stamps[0] ^ stamps[1]) <= 2, \
        sorted(stamps[0] ^ stamps[1])[:10]
    for ns in ROBOTS:       # the trajectories were tracked to their ends
        _, traj = first[f'{ns}/wmr/trajectory'][-1]
        _, p = _truth(first, ns)
        assert math.hypot(p[-1, 0] - traj.x[-1], p[-1, 1] - traj.y[-1]) < 0.05


def test_meeting_robots_in_lockstep_arrive_and_pass_as_at_real_time(tmp_path):
    bag = _run(tmp_path, 'meeting_robots.yaml', 'meeting', '--seed', '3', '--single-process')
    for ns in ROBOTS:         # replanning was on, in the handshake
        params = yaml.safe_load((tmp_path / 'meeting' / 'params' /
                                 f'{ns.strip("/")}_planner_node.yaml').read_text())
        values = params['/**']['ros__parameters']
        assert values['lockstep'] is True and values.get('replan_on_change', True) is True
    from wmr_bringup.replan_loop import run_replanning, scenario_robots
    robots, world = scenario_robots(SCENARIOS / 'meeting_robots.yaml')
    loop = {f'/{o.name}': len(o.events) for o in run_replanning(robots, world)}
    for ns in ROBOTS:
        events = len(bag[f'{ns}/wmr/events'])
        assert abs(events - loop[ns]) <= 0.05 * loop[ns] + 0.5, (ns, events, loop)
    truths = {ns: _truth(bag, ns) for ns in ROBOTS}
    for ns in ROBOTS:
        _, traj = bag[f'{ns}/wmr/trajectory'][-1]
        _, p = truths[ns]
        goal = math.hypot(p[-1, 0] - traj.x[-1], p[-1, 1] - traj.y[-1])
        assert goal < 0.05, f'{ns} ended {goal:.3f} m from its plan end'
        assert [m.data for _, m in bag[f'{ns}/wmr/controller_state']][-1] == 'done'
    (t1, p1), (t2, p2) = truths['/robot1'], truths['/robot2']
    # One clock: robot2's samples at robot1's stamps, no interpolation needed.
    common, i1, i2 = np.intersect1d(np.round(t1 * 1e9), np.round(t2 * 1e9),
                                    return_indices=True)
    assert len(common) >= 2000
    d = p2[i2] - p1[i1]
    apart = np.hypot(d[:, 0], d[:, 1])
    assert apart.min() > 0.4, f'robot discs overlap ({apart.min():.3f} m apart)'
    summary = json.loads((tmp_path / 'meeting' / 'summary.json').read_text())
    for name in ('robot1', 'robot2'):       # and the run's own account agrees
        assert summary['robots'][name]['robot_collisions'] == 0
        assert summary['robots'][name]['collisions'] == 0
    # Sides. robot1 runs along +x on y = 0, robot2 along +y near x = 5 and swerves to +x:
    # it crosses y = 0 ahead of robot1 (robot1 not yet at robot2's x), and at the closest
    # approach robot2 is ahead of robot1 (+x) and to its left (+y). So at real time too
    # (checked by hand: crossing at robot1 x 4.66 m, robot2 x 5.21 m; closest 0.50 m at
    # (+0.39, +0.32) m; lockstep: 4.67 m, 5.21 m, 0.50 m at (+0.46, +0.20) m).
    k = int(np.argmax(p2[i2, 1] >= 0.0))
    assert p2[i2[k], 1] >= 0.0 and p2[i2[k], 0] > p1[i1[k], 0] + 0.3, (p1[i1[k]], p2[i2[k]])
    closest = int(np.argmin(apart))
    assert d[closest, 0] > 0.0 and d[closest, 1] > 0.0, d[closest]


def test_three_copies_in_lockstep_in_one_process_track_on_one_clock(tmp_path):
    scenario = write_scenario(tmp_path / 'short.yaml', SHORT_SCENARIO)
    bag = _run(tmp_path, scenario, 'three', '--robots', '3', '--single-process')
    namespaces = [f'/robot{k}' for k in (1, 2, 3)]
    stamps = [set(messages_by_stamp(bag[f'{ns}/odom'])) for ns in namespaces]
    shared = stamps[0] & stamps[1] & stamps[2]
    assert len(shared) >= 600, [len(s) for s in stamps]          # 6 s at 100 Hz at least
    assert all(len(s - shared) <= 2 for s in stamps)
    for k, ns in enumerate(namespaces):
        assert [m.data for _, m in bag[f'{ns}/wmr/controller_state']][-1] == 'done'
        _, traj = bag[f'{ns}/wmr/trajectory'][-1]
        assert traj.y_ref[0] == 3.0 * k               # its own copy (--spacing 3 m)
        _, p = _truth(bag, ns)
        assert math.hypot(p[-1, 0] - traj.x[-1], p[-1, 1] - traj.y[-1]) < 0.05
