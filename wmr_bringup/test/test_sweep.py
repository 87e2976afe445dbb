"""The sweep tool (issue 14 item 3) on the local engines: keys, bad input, tables, figures.

Oracles: the ideal closed loop of :func:`wmr_bringup.closed_loop.run_closed_loop` (exact
unicycle at the controller tick, no simulator) for the figures of a noise-free run; an
aggregation of results.csv written here for aggregates.csv; the same sweep with another worker
count for reproducibility.
"""

import csv
import json
import math
import pathlib

import numpy as np
import pytest

from wmr_bringup import sweep
from wmr_bringup import sweep_spec as spec
from wmr_bringup.closed_loop import run_closed_loop
from wmr_etc_controller.config import ControllerConfig
from wmr_etc_controller.controller import EtcController
from wmr_planner.scenario import load_scenario

REPO = pathlib.Path(__file__).resolve().parents[2]
FIG1 = REPO / 'bringup_scripts' / 'scenarios' / 'fig1.yaml'


def _sweep(tmp_path, name, *options):
    out = tmp_path / name
    code = sweep.main([str(FIG1), '--out', str(out), *options])
    return code, out


def _table(out):
    with open(out / 'results.csv', newline='') as stream:
        return list(csv.DictReader(stream))


def _without_wall(rows):
    return [{k: v for k, v in r.items() if k not in sweep.WALL_COLUMNS} for r in rows]


# -- keys and options ----------------------------------------------------------------------

def test_keys_parse_into_fields_and_indices():
    assert spec.parse_key('obstacles[0].x').path == ('obstacles', 0, 'x')
    assert spec.parse_key('controller.Q[1]').node_section == ('controller', 'Q')
    assert spec.parse_key('robots[1].sim.seed').node_section == ('sim', 'seed')
    assert spec.parse_key('planner.margin').node_section is None
    for bad in ('', 'obstacles[x]', '.alpha', 'controller..alpha', 'a[0', '0abc'):
        with pytest.raises(spec.SweepInputError):
            spec.parse_key(bad)


def test_grid_rows_and_seeds_are_reproducible():
    grid = spec.parse_grid('controller.alpha=1:2:3')
    vary = spec.parse_vary('obstacles[0].y=0.1:0.3')
    rows = spec.make_rows(2, 7, [grid, vary])
    assert [r.run for r in rows] == list(range(6))
    assert [r.values['controller.alpha'] for r in rows] == [1.0, 1.0, 1.5, 1.5, 2.0, 2.0]
    assert [r.grid_point for r in rows] == [0, 0, 1, 1, 2, 2]
    ys = [r.values['obstacles[0].y'] for r in rows]
    assert all(0.1 <= y <= 0.3 for y in ys) and len(set(ys)) == 6
    assert spec.make_rows(2, 7, [grid, vary]) == rows
    other = spec.make_rows(2, 8, [grid, vary])
    assert [r.seed for r in other] != [r.seed for r in rows]


@pytest.mark.parametrize('options, words', [
    (['--set', 'controller.alhpa=2'], ["'alhpa' is not a controller_node parameter"]),
    (['--vary', 'obstacles[3].x=1:2'], ['index 3 out of range']),
    (['--vary', 'controller.alpha=2:1'], ['lo < hi']),
    (['--grid', 'controller.alpha=1:2:1'], ['n must be >= 2']),
    (['--grid', 'controller.alpha=1:2:x'], ['not a whole number']),
    (['--vary', 'controller.alpha1=-1:0.5'], ['alpha1', 'out of range']),
    (['--set', 'planner.foo=1'], ['planner', 'foo']),
    (['--vary', 'sim.noise_std_xy=a:1'], ["lo 'a' is not a number"]),
    (['--set', 'controller.alpha=1', '--vary', 'controller.alpha=1:2'], ['already given']),
    (['--runs', '0'], ['--runs must be >= 1']),
    (['--address', 'auto'], ['--address needs --engine ray']),
    (['--set', 'controller.mode=fancy'], ['mode']),
])
def test_bad_input_exits_2_with_one_line_and_touches_nothing(tmp_path, capsys, options, words):
    code, out = _sweep(tmp_path, 'bad', *options)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1, err
    assert err.startswith('sweep: ')
    for word in words:
        assert word in err, err
    assert not out.exists()


# -- runs ----------------------------------------------------------------------------------

def test_noise_free_row_matches_the_ideal_closed_loop(tmp_path):
    code, out = _sweep(tmp_path, 'one', '--runs', '1', '--workers', '1')
    assert code == 0
    (row,) = _table(out)
    scenario = load_scenario(FIG1)
    plan = scenario.plan().trajectory
    lim = scenario.limits
    controller = EtcController(ControllerConfig(v_min=lim.v_min, v_max=lim.v_max,
                                                omega_min=lim.omega_min,
                                                omega_max=lim.omega_max))
    ideal = run_closed_loop(controller, plan, plan.states[0], 0.01)
    # The sweep's run has one more tick, at the end of the trajectory, with the 'end' event.
    assert int(row['ticks']) == len(ideal.t) + 1
    assert int(row['events']) == len(ideal.events) + 1
    assert float(row['rms_tracking_error']) == pytest.approx(ideal.rms_position_error(),
                                                             rel=2e-3)
    assert float(row['update_reduction']) == pytest.approx(
        1.0 - (len(ideal.events) + 1) / (len(ideal.t) + 1), abs=1e-12)
    assert int(row['collisions']) == 0
    assert float(row['min_h_cbf']) == pytest.approx(
        min(e.h_cbf for e in ideal.events), abs=1e-3)
    clearance = np.hypot(ideal.poses[:, 0] - 5.0, ideal.poses[:, 1] - 0.1) - 0.7
    assert float(row['min_obstacle_clearance']) == pytest.approx(clearance.min(), abs=1e-3)
    summary = json.loads((out / 'runs' / 'run_000000.json').read_text())
    assert summary['completed'] and summary['error'] is None
    assert summary['rms_tracking_error'] == float(row['rms_tracking_error'])


def test_same_seed_same_table_with_any_worker_count(tmp_path):
    options = ['--runs', '3', '--seed', '11', '--set', 'sim.noise_std_xy=0.003',
               '--vary', 'controller.alpha=1.1:1.6']
    code1, one = _sweep(tmp_path, 'serial', *options, '--workers', '1')
    code2, two = _sweep(tmp_path, 'pool', *options, '--workers', '2')
    assert code1 == code2 == 0
    serial, pool = _table(one), _table(two)
    assert _without_wall(serial) == _without_wall(pool)
    assert {r['worker'] for r in pool} != {r['worker'] for r in serial}
    # Noise on: each row's seed gives its own run.
    assert len({r['rms_tracking_error'] for r in serial}) == 3
    assert len({r['seed'] for r in serial}) == 3
    code3, other = _sweep(tmp_path, 'other', *options[:2], '--seed', '12', *options[4:],
                          '--workers', '1')
    assert code3 == 0
    assert [r['seed'] for r in _table(other)] != [r['seed'] for r in serial]


def _aggregate_oracle(rows, key, values):
    out = []
    for x in values:
        group = [r for r in rows if math.isclose(float(r[key]), x) and not r['error']]
        out.append((x, len(group),
                    sum(int(r['collisions']) > 0 for r in group) / len(group),
                    float(np.mean([float(r['update_reduction']) for r in group]))))
    return out


def test_grid_disturbance_degrades_tracking_and_aggregates_match(tmp_path):
    code, out = _sweep(tmp_path, 'grid', '--runs', '1', '--workers', '2',
                       '--grid', 'sim.disturbance_bias_omega=0:0.3:2',
                       '--grid', 'obstacles[0].y=0.1:0.2:2')
    assert code == 0
    rows = _table(out)
    assert len(rows) == 4
    info = json.loads((out / 'sweep.json').read_text())
    assert info['layouts'] == 2            # two obstacle positions, two plans
    by = {(float(r['sim.disturbance_bias_omega']), float(r['obstacles[0].y'])): r
          for r in rows}
    for y in (0.1, 0.2):
        calm, pushed = by[(0.0, y)], by[(0.3, y)]
        assert float(pushed['rms_tracking_error']) > float(calm['rms_tracking_error'])
        assert calm['plan_cost'] == pushed['plan_cost']
    assert by[(0.0, 0.1)]['plan_cost'] != by[(0.0, 0.2)]['plan_cost']
    with open(out / 'aggregates.csv', newline='') as stream:
        aggregates = list(csv.DictReader(stream))
    for key, values in (('sim.disturbance_bias_omega', (0.0, 0.3)),
                        ('obstacles[0].y', (0.1, 0.2))):
        written = [a for a in aggregates if a['key'] == key]
        for a, (x, runs, share, reduction) in zip(written, _aggregate_oracle(rows, key, values)):
            assert float(a['x']) == pytest.approx(x)
            assert int(a['runs']) == runs == 2
            assert float(a['collision_share']) == pytest.approx(share)
            assert float(a['mean_update_reduction']) == pytest.approx(reduction, abs=1e-12)
    assert (out / 'sweep.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_rows_that_cannot_run_are_kept_with_their_error(tmp_path, capsys):
    # The corners (x = -3 and 3) are valid; x = 0 puts the start inside the obstacle.
    code, out = _sweep(tmp_path, 'holes', '--runs', '1', '--workers', '1',
                       '--grid', 'obstacles[0].x=-3:3:3')
    assert code == 1
    rows = _table(out)
    assert [float(r['obstacles[0].x']) for r in rows] == [-3.0, 0.0, 3.0]
    assert rows[1]['error'] and 'obstacle' in rows[1]['error']
    assert rows[1]['rms_tracking_error'] == ''
    assert not rows[0]['error'] and not rows[2]['error']
    assert float(rows[0]['rms_tracking_error']) < 0.01
    summary = json.loads((out / 'runs' / 'run_000001.json').read_text())
    assert summary['error'] == rows[1]['error']
