"""System test: a world with obstacles nobody announced (issue 25 item 6), judged from the bag.

``bringup_scripts/scenarios/unknown_obstacles.yaml`` runs end to end through run_scenario: the
simulator has three ``known: false`` obstacles (one crossing the line), the planner and the
controller are told none of them, and each robot runs ``obstacle_tracker`` on the simulated
LiDAR. The robot must get through on what it perceives:

- no collision: the ground-truth disc is clear of every true obstacle (the scenario's circles,
  the crossing one moving from the controller's t0) at every sample, and ``sim/collisions``
  stays 0;
- the replans (lockstep only, see below): the first plan was made blind (no obstacle:
  nothing leaked to the planner), and each true obstacle
  entered a replan (a row of a recorded ``wmr/trajectory`` within 0.3 m of its true centre
  at that replan's reference time, not smaller than it by more than the tracker's noise)
  before the reference reaches it; at most 2 replans per second of
  reference (the tracker republishes on every scan: a replan on each would be 10 per second).

Three runs: one at real time (the planner replans as the tracks come), and two in
``--lockstep`` with one seed (as processes, and ``--single-process``), where replanning stays
on and every node that decides is in the handshake (issue 23 items 2 and 5): the planner
takes its triggers at a tick and the clock waits for its replan, timed in sim time; the sim
publishes the scan of a sample once the sample is done and the clock waits until
obstacle_tracker (``lockstep: true``; the sim's ``lockstep_tracker``) has reported that scan,
its tracks published, so the planner takes them at the next tick's trigger check and the
controller's filter (``use_scan``) the scan at the next sample, in every run alike
(``wmr_sim.lockstep_node``, ``wmr_planner.lockstep``). So in lockstep:

- the two runs are identical message for message on the common stamps: ``odom``,
  ``sim/ground_truth``, ``wmr/events``, ``scan``, ``wmr/perceived_obstacles``,
  ``wmr/trajectory`` (its wall-time ``solve_time`` excluded), ``cmd_vel`` in order, and the
  planner's states and messages in order (their ``solve_time=`` text excluded). Before the
  tracker joined the handshake the tick at which a track reached the planner varied, and so
  did the replans (once 64 against the bound of 60 below, under load);
- the robot arrives: the last ground-truth position is within 0.1 m of the reference's end
  and the controller is ``done`` (2026-12-24, load average 4-5: 0.3 mm, 20 replans, in both
  runs; the obstacles first replanned around at reference 0.31, 6.86 and 6.86 s, reached at
  6.68, 15.47 and 22.39 s);
- each obstacle is replanned around before the reference reaches it (below), in sim time,
  however loaded the machine.

Real time is what the first run tests: the safety filter must keep every true obstacle clear
while the tracker and the planner run on the machine's own clock, however slowly. Arrival
and the replans' timing at real time depend on the planner's wall solve times, so on the
machine's load (measured on 2 cores: 5 runs of 6 arrived within 5 s; the one under load
average 12, with 5-10 s solves, ended 0.25 m short of the goal): they are measured by hand
(``run_scenario.py bringup_scripts/scenarios/unknown_obstacles.yaml --out DIR``, its summary's
``final_goal_distance`` and replans), not asserted; arrival and the replans' timing are
asserted in lockstep.

The bag is read with rosbags (``system_support.read_bag``), not the project's bag code; the
true obstacles come from the scenario file, not from the simulator's messages.
"""

import json
import math
import pathlib
import re
import sys

import numpy as np
import pytest
import yaml

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from system_support import (assert_runs_repeat, domain_environ, read_bag,  # noqa: E402, I100
                            ScenarioProcess, SCENARIOS, stamp)

SCENARIO = SCENARIOS / 'unknown_obstacles.yaml'
SEEN_TOLERANCE = 0.3        # [m] a replan's row from the true centre
NOISE_SHRINK = 0.05         # [m] a replan's row may be this much smaller than the truth
REPLANS_PER_SECOND = 2.0
SEED = '5'                  # the lockstep runs' (one seed: the same sensor noise)
ARRIVAL = 0.1               # [m] the lockstep run's end from the reference's end


class Run:
    """One finished run: its mode, output, bag and the scenario."""

    def __init__(self, mode, out, bag):
        self.mode = mode
        self.out = out
        self.bag = bag
        self.scenario = yaml.safe_load(SCENARIO.read_text())
        self.summary = json.loads((out / 'summary.json').read_text())
        events = [m for _, m in bag['/wmr/events']]
        self.t0 = min(stamp(m.header) - float(m.time) for m in events)
        rows = bag['/sim/ground_truth']
        self.tau = np.array([stamp(m.header) for _, m in rows]) - self.t0
        self.p = np.array([(m.pose.pose.position.x, m.pose.pose.position.y) for _, m in rows])
        ref = self.scenario['reference']
        self.speed, self.duration = float(ref['speed']), float(ref['duration'])
        start = np.asarray(ref.get('start', [0.0, 0.0]), dtype=float)
        heading = float(ref.get('heading', 0.0))
        self.start = start
        self.direction = np.array([math.cos(heading), math.sin(heading)])
        self.goal = start + self.speed * self.duration * self.direction
        self.obstacles = [(float(o['x']), float(o['y']), float(o['radius']),
                           float(o.get('vx', 0.0)), float(o.get('vy', 0.0)))
                          for o in self.scenario['obstacles']]

    def centre(self, obstacle, tau):
        """Return the true centre of ``obstacle`` at reference time ``tau`` (moving from t0)."""
        x, y, _, vx, vy = obstacle
        return np.array([x + vx * tau, y + vy * tau])

    def plans(self):
        """(reference_time, obstacle rows [x, y, R]) of each recorded plan, in order."""
        return [(float(getattr(m, 'reference_time', 0.0)),
                 [(o.x, o.y, o.radius) for o in m.obstacles])
                for _, m in self.bag['/wmr/trajectory']]


def _run(tmp_path_factory, mode: str, extra: list[str]) -> Run:
    out = tmp_path_factory.mktemp(f'unknown_{mode}') / 'run'
    with domain_environ() as (_, env):
        proc = ScenarioProcess([str(SCENARIO), '--out', str(out), *extra], env)
        code = proc.wait(240.0)
    output = proc.stdout.text + proc.stderr.text
    print(f'unknown_obstacles ({mode}):\n{output}')
    assert code == 0, output
    return Run(mode, out, read_bag(out / 'bag'))


@pytest.fixture(scope='module', params=['real_time', 'lockstep'])
def run(request, tmp_path_factory):
    lockstep = request.param == 'lockstep'
    return _run(tmp_path_factory, request.param, ['--lockstep', '--seed', SEED] if lockstep
                else [])


@pytest.fixture(scope='module')
def lockstep_again(tmp_path_factory):
    """Run it again in lockstep with the same seed, in one process (``--single-process``)."""
    return _run(tmp_path_factory, 'lockstep_single',
                ['--lockstep', '--seed', SEED, '--single-process'])


def test_the_world_is_unannounced_and_perception_is_recorded(run):
    assert all(o.get('known') is False for o in run.scenario['obstacles'])

    def params(node):
        path = run.out / 'params' / f'unknown_obstacles_{node}.yaml'
        return yaml.safe_load(path.read_text())['/**']['ros__parameters']

    sim = params('sim_node')
    assert len(sim['obstacles']) == 3 * len(run.obstacles) and sim['publish_scan'] is True
    assert not any('obstacle' in key for key in params('planner_node'))
    assert not any('obstacle' in key for key in params('controller_node'))
    tracker = params('obstacle_tracker')
    # In lockstep the tracker is in the handshake: the sim's clock waits for its reports.
    lockstep = run.mode == 'lockstep'
    assert tracker.get('lockstep', False) is lockstep
    assert sim.get('lockstep_tracker', False) is lockstep
    assert len(run.bag['/scan']) > 100 and run.bag['/wmr/perceived_obstacles']
    # base_link -> base_scan, so that a viewer of the bag can place the scans.
    assert any(t.child_frame_id == 'base_scan' for _, m in run.bag['/tf_static']
               for t in m.transforms)
    # The first plan was made blind: no obstacle reached the planner but by perception.
    assert run.plans()[0] == (0.0, [])


def test_no_collision_with_any_true_obstacle(run):
    gaps = []
    for obstacle in run.obstacles:
        centres = np.array([run.centre(obstacle, s) for s in run.tau])
        gaps.append(np.hypot(*(run.p - centres).T) - obstacle[2]
                    - float(run.scenario['robot']['radius']))
    gap = np.min(gaps, axis=0)
    worst = int(np.argmin(gap))
    print(f'{run.mode}: min ground-truth gap {gap[worst]:.3f} m at tau {run.tau[worst]:.2f} s')
    assert gap[worst] > 0.0, f'contact: gap {gap[worst]:.3f} m at tau {run.tau[worst]:.2f} s'
    assert [m.data for _, m in run.bag['/sim/collisions']][-1] == 0
    assert run.summary['collisions'] == 0


@pytest.mark.parametrize('run', ['lockstep'], indirect=True)
def test_each_obstacle_is_replanned_around_before_the_reference_reaches_it(run):
    plans = run.plans()
    replans = [p for p in plans if p[0] > 0.0]
    print(f'{run.mode}: {len(replans)} replan(s) at reference times '
          + ', '.join(f'{t:.2f}' for t, _ in replans))
    for j, obstacle in enumerate(run.obstacles):
        first = None
        for reference_time, rows in replans:
            true = run.centre(obstacle, reference_time)
            if any(math.hypot(x - true[0], y - true[1]) <= SEEN_TOLERANCE
                   and r >= obstacle[2] - NOISE_SHRINK for x, y, r in rows):
                first = reference_time
                break
        assert first is not None, f'obstacle {j} never entered a replan'
        # When the reference's disc first touches the obstacle's (moving) disc.
        reach = float(run.scenario['robot']['radius']) + obstacle[2]
        times = np.arange(0.0, run.duration, 0.01)
        ref = run.start + np.outer(times * run.speed, run.direction)
        centres = np.array([run.centre(obstacle, s) for s in times])
        touching = np.flatnonzero(np.hypot(*(ref - centres).T) <= reach)
        deadline = times[touching[0]] if touching.size else run.duration
        print(f'obstacle {j}: first replanned around at {first:.2f} s, reference there at '
              f'{deadline:.2f} s')
        assert first < deadline, (j, first, deadline)
    assert len(replans) <= REPLANS_PER_SECOND * run.duration, len(replans)


def _planner_states(run: Run) -> list[tuple]:
    """Return the planner's states in order: stamp, state, reason, message (no wall times)."""
    return [(stamp(m.header), m.state, m.reason, re.sub(r'solve_time=\S+', '', m.message))
            for _, m in run.bag['/wmr/planner_status']]


@pytest.mark.parametrize('run', ['lockstep'], indirect=True)
def test_two_lockstep_runs_repeat_message_for_message(run, lockstep_again):
    first, second = run.bag, lockstep_again.bag
    # The whole 30 s at 100 Hz (odometry), 10 Hz (scans); every event, every plan (the first
    # and a replan around each of the 3 obstacles at least: a perceived change replans only
    # where it reaches the plan in force, wmr_planner.perceived); solve_time left out.
    assert_runs_repeat(first, second, {'/odom': 3000, '/sim/ground_truth': 3000,
                                       '/wmr/events': 10, '/scan': 300,
                                       '/wmr/perceived_obstacles': 300, '/wmr/trajectory': 4})
    assert _planner_states(run) == _planner_states(lockstep_again)
    print(f'lockstep twice: {len(first["/wmr/trajectory"]) - 1} replan(s) each, '
          f'{len(first["/wmr/events"])} events')


@pytest.mark.parametrize('run', ['lockstep'], indirect=True)
def test_the_lockstep_run_arrives(run):
    end = run.p[int(np.argmax(run.tau))]
    gap = float(np.hypot(*(end - run.goal)))
    print(f'lockstep: ended {gap * 1000:.1f} mm from the reference end')
    assert gap < ARRIVAL, f'ended {gap:.3f} m from the reference end {run.goal.tolist()}'
    assert [m.data for _, m in run.bag['/wmr/controller_state']][-1] == 'done'
    assert run.summary['completed'] is True
