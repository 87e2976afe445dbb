"""--random-obstacles: unannounced obstacles placed at random in each run (issue 25 item 2).

Oracles: the scenario loader (:func:`wmr_bringup.run_parameters.robot_runs`, read-only) on each
expanded row gives the simulator every random obstacle (with its velocity and appear time) and
the planner and the controller none of them, with the tracker on; the draws lie in the spec's
ranges and are a function of ``--seed`` alone (the same seed, the same obstacles; row seeds and
``--vary`` values unchanged by the option). The sweep's closed loop is as blind to them as the
planner: an unannounced obstacle on the path is hit (an old sweep gave the simulator's
obstacles to the safety filter, which then avoided it), and one that appears after the robot
passed is not, the clearance counted from its appearance only.
"""

import math
import pathlib

import numpy as np
import pytest
import yaml

from wmr_bringup import sweep, sweep_spec
from wmr_bringup.run_parameters import APPEAR_HOLD, robot_runs
from wmr_bringup.sweep_params import robot_setups
from wmr_bringup.sweep_run import plan_layout, PlanTask, run_robot, simulate_robot
from wmr_planner.scenario import parse_scenario

SCENARIOS = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'scenarios'
FIG1 = SCENARIOS / 'fig1.yaml'
SPEC = ('{count: [2, 4], radius: [0.15, 0.4], offset: 0.6, speed: [0.0, 0.2], '
        'appear_at: [0.0, 6.0]}')


def _prepare(tmp_path, *extra, seed=7, runs=6, scenario=FIG1):
    args = sweep.build_parser().parse_args(
        [str(scenario), '--runs', str(runs), '--seed', str(seed), '--out', str(tmp_path / 'o'),
         *extra])
    return sweep.prepare(args)


def _triples(flat):
    return [tuple(round(float(v), 9) for v in flat[i:i + 3]) for i in range(0, len(flat), 3)]


def _key(obstacle):
    return tuple(round(float(obstacle[k]), 9) for k in ('x', 'y', 'radius'))


def test_rows_expand_into_unannounced_obstacles_the_planner_and_controller_never_get(tmp_path):
    prepared = _prepare(tmp_path, '--random-obstacles', SPEC)
    assert not prepared.row_errors and len(prepared.tasks) == 6
    counts = set()
    for row in prepared.rows:
        drawn = row.values['random_obstacles']
        counts.add(len(drawn))
        assert 2 <= len(drawn) <= 4
        data = prepared.scenarios[row.run]
        assert data['obstacles'][0] == {'x': 5.0, 'y': 0.1, 'radius': 0.5}   # the file's
        assert data['obstacles'][1:] == drawn
        for o in drawn:
            assert o['known'] is False and 0.15 <= o['radius'] <= 0.4
            assert 0.0 <= math.hypot(o.get('vx', 0.0), o.get('vy', 0.0)) <= 0.2 + 1e-12
            assert 0.0 <= o['appear_at'] <= 6.0
            assert o.get('vx', 0.0) == pytest.approx(0.0, abs=1e-12)   # crossing the +x line
            # On its spot, when the reference (+x at 0.5 m/s from the origin) is there.
            t_c = (o['x']) / 0.5
            assert 0.2 * 20.0 - 1e-9 <= t_c <= 0.9 * 20.0 + 1e-9
            assert abs(o['y'] + o.get('vy', 0.0) * t_c) <= 0.6 + 1e-9
        # The loader, read-only: who gets which obstacles.
        scenario = parse_scenario(data, str(FIG1))
        (run,) = robot_runs(scenario, FIG1, tmp_path, False, 1.0)
        assert run.tracker_params is not None and run.sim_params['publish_scan'] is True
        assert _triples(run.sim_params['obstacles'])[1:] == [_key(o) for o in drawn]
        assert run.sim_params['obstacle_appear_at'][1:] == pytest.approx(
            [o['appear_at'] + APPEAR_HOLD for o in drawn])
        assert run.obstacle_velocities[2:] == pytest.approx(
            [v for o in drawn for v in (o.get('vx', 0.0), o.get('vy', 0.0))])
        planner_obstacles = [(o.x, o.y, o.radius) for o in scenario.obstacles]
        assert planner_obstacles == [(5.0, 0.1, 0.5)]
        assert not set(_triples(run.controller_params.get('obstacles', []))) & {
            _key(o) for o in drawn}
        assert 'obstacles' not in run.planner_params
        # The sweep's own set-up: the filter is given the announced obstacle only.
        (setup,) = prepared.tasks[[t.run for t in prepared.tasks].index(row.run)].setups
        assert setup.known == (True,) + (False,) * len(drawn)
        assert setup.appear[1:] == pytest.approx([o['appear_at'] for o in drawn])
    assert len(counts) > 1
    # Unannounced obstacles are no planning input: the rows share the one plan of fig1.
    assert len(prepared.plans) == 1


def test_the_draws_depend_on_the_seed_alone(tmp_path):
    first = _prepare(tmp_path, '--random-obstacles', SPEC)
    again = _prepare(tmp_path, '--random-obstacles', SPEC, '--vary', 'controller.alpha=1.1:2')
    other = _prepare(tmp_path, '--random-obstacles', SPEC, seed=8)
    plain = _prepare(tmp_path, '--vary', 'controller.alpha=1.1:2')
    draws = [[r.values['random_obstacles'] for r in p.rows] for p in (first, again, other)]
    assert draws[0] == draws[1] and draws[0] != draws[2]
    assert [r.seed for r in again.rows] == [r.seed for r in plain.rows]
    assert [r.values['controller.alpha'] for r in again.rows] == [
        r.values['controller.alpha'] for r in plain.rows]
    # Announced random obstacles are planning inputs: one layout per row.
    known = _prepare(tmp_path, '--random-obstacles', '{count: 1, known: true}', runs=3)
    assert len(known.plans) == 3 and all(
        r.values['random_obstacles'][0]['known'] is True for r in known.rows)


@pytest.mark.parametrize('text, words', [
    ('[1, 2]', 'expected a YAML mapping'),
    ('{radius: [0.1, 0.2]}', 'count is required'),
    ('{count: 0}', 'count must be >= 1'),
    ('{count: 1.5}', 'count must be whole numbers'),
    ('{count: [3, 1]}', 'count needs finite lo <= hi'),
    ('{count: 1, radius: [0, 0.3]}', 'radius must be > 0'),
    ('{count: 1, along: [0.5, 1.2]}', 'along must be >= 0 and <= 1'),
    ('{count: 1, offset: -1}', 'offset must be a number >= 0'),
    ('{count: 1, speed: [-0.1, 0.2]}', 'speed must be >= 0'),
    ('{count: 1, known: maybe}', 'known must be true or false'),
    ('{count: 1, known: true, appear_at: [0, 2]}', 'appear_at needs known: false'),
    ('{count: 1, appear_at: [.nan, 2]}', 'appear_at needs finite lo <= hi'),
    ('{count: 1, colour: red}', "unknown field(s) ['colour']"),
])
def test_bad_specs_are_one_line_errors_and_nothing_runs(tmp_path, capsys, text, words):
    with pytest.raises(sweep_spec.SweepInputError) as info:
        sweep_spec.parse_random_obstacles(text)
    assert words in str(info.value) and '\n' not in str(info.value)
    out = tmp_path / 'never'
    code = sweep.main([str(FIG1), '--runs', '2', '--random-obstacles', text, '--out', str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and words in err[0] and not out.exists()


def test_an_obstacle_that_cannot_be_placed_is_a_row_error():
    spec = sweep_spec.parse_random_obstacles('{count: 1, radius: 3.0, along: [0, 0.01]}')
    with pytest.raises(sweep_spec.SweepInputError, match='could not be placed clear'):
        spec.draw(sweep_spec.random_rng(0, 0), lambda t: (0.5 * t, 0.0, 0.0), 20.0,
                  [0.0, 0.0], 0.3)


def _blind_scenario(appear_at=None):
    data = yaml.safe_load(FIG1.read_text())
    obstacle = {'x': 5.0, 'y': 0.0, 'radius': 0.3, 'known': False}
    if appear_at is not None:
        obstacle['appear_at'] = appear_at
    data['obstacles'] = [obstacle]
    data['planner']['nodes'] = 60
    return data


def test_the_sweep_loop_is_blind_to_unannounced_obstacles():
    """On the straight plan (no known obstacle) the robot meets the unannounced one."""
    data = _blind_scenario()
    (setup,) = robot_setups(parse_scenario(data, str(FIG1)))
    outcome = plan_layout(PlanTask('blind', data, str(FIG1)))
    plan = outcome.plans[setup.name]
    assert np.allclose(plan.trajectory.states[:, 1], 0.0, atol=1e-6)   # planned through it
    run = simulate_robot(setup, plan)
    assert run.collisions >= 1
    summary = run_robot(setup, plan)
    assert summary['collisions'] >= 1 and summary['min_obstacle_clearance'] < 0.0


def test_an_obstacle_appearing_after_the_robot_passed_is_not_hit_and_counts_from_then():
    data = _blind_scenario(appear_at=14.0)        # the robot passes x = 5 at about 10 s
    (setup,) = robot_setups(parse_scenario(data, str(FIG1)))
    plan = plan_layout(PlanTask('late', data, str(FIG1))).plans[setup.name]
    run = simulate_robot(setup, plan)
    assert run.collisions == 0
    later = run.odom_t >= run.t0 + 14.0
    gaps = np.hypot(run.truth[later, 0] - 5.0, run.truth[later, 1]) - 0.3 - setup.robot_radius
    summary = run_robot(setup, plan)
    assert summary['collisions'] == 0
    assert summary['min_obstacle_clearance'] == pytest.approx(float(gaps.min()), abs=1e-9)
    assert float(gaps.min()) > 1.0


def test_a_sweep_with_random_obstacles_writes_them_and_says_its_runs_are_blind(tmp_path, capsys):
    import json
    out = tmp_path / 'sweep'
    code = sweep.main([str(FIG1), '--runs', '3', '--seed', '4', '--workers', '1',
                       '--set', 'planner.nodes=60', '--random-obstacles',
                       '{count: 2, speed: [0, 0.1]}', '--out', str(out)])
    printed = capsys.readouterr().out
    assert code == 0
    assert 'sweep: 3 run(s) have unannounced obstacles (known: false)' in printed
    info = json.loads((out / 'sweep.json').read_text())
    assert info['random_obstacles'] == '{count: 2, speed: [0, 0.1]}' and info['layouts'] == 1
    prepared = _prepare(tmp_path, '--set', 'planner.nodes=60', '--random-obstacles',
                        '{count: 2, speed: [0, 0.1]}', seed=4, runs=3)
    for row in prepared.rows:
        summary = json.loads((out / 'runs' / f'run_{row.run:06d}.json').read_text())
        assert summary['values']['random_obstacles'] == row.values['random_obstacles']
        assert len(summary['values']['random_obstacles']) == 2
