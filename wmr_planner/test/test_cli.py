"""The plan CLI: CSV per grid node (a roll-out), the one-line summary, exit codes."""

import csv
import os
import pathlib
import subprocess
import sys

import numpy as np

from wmr_common.unicycle import rollout

SCENARIOS = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'scenarios'


def _run(*args):
    # One BLAS thread, as planner_node runs (conftest.py): two only busy-wait on 2 cores.
    return subprocess.run([sys.executable, '-m', 'wmr_planner.plan', *map(str, args)],
                          capture_output=True, text=True, timeout=120,
                          env=dict(os.environ, OPENBLAS_NUM_THREADS='1'))


def test_plan_writes_the_rollout_and_a_summary(tmp_path):
    out = tmp_path / 'plan.csv'
    result = _run(SCENARIOS / 'fig1.yaml', '--out', out, '--nodes', 50)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert len(lines) == 1
    for word in ('cost=', 'solve_time=', 'min_clearance=', 'sides=[right]'):
        assert word in lines[0], lines[0]
    with open(out) as stream:
        rows = list(csv.reader(stream))
    assert rows[0] == ['t', 'x', 'y', 'theta', 'v', 'omega']
    data = np.array(rows[1:], dtype=float)
    assert data.shape == (51, 6)
    np.testing.assert_allclose(data[[0, -1], 0], [0.0, 20.0])
    np.testing.assert_allclose(data[-1, 4:], 0.0)  # the trajectory has ended
    # Each row's controls roll the previous state out to the next row (Lemma 1).
    states = rollout(data[0, 1:4], data[:-1, 4:], 0.4)
    np.testing.assert_allclose(states, data[:, 1:4], atol=1e-8)


def test_bad_scenario_exits_2_naming_field_and_file(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text((SCENARIOS / 'fig1.yaml').read_text().replace('radius: 0.5', 'radius: -1'))
    result = _run(bad)
    assert result.returncode == 2
    assert str(bad) in result.stderr and 'obstacles[0].radius' in result.stderr
    assert _run(tmp_path / 'missing.yaml').returncode == 2


def test_planning_failure_exits_1(tmp_path):
    text = (SCENARIOS / 'fig1.yaml').read_text()
    text = text.replace('v_min: -0.2', 'v_min: 0.4').replace('omega_min: -1.5',
                                                             'omega_min: -0.02')
    text = text.replace('omega_max: 1.5', 'omega_max: 0.02').replace(
        '{x: 5.0, y: 0.1, radius: 0.5}', '{x: 3.0, y: 0.0, radius: 1.5}')
    scenario = tmp_path / 'blocked.yaml'
    scenario.write_text(text)
    result = _run(scenario, '--nodes', 15)     # blocked on any grid (forward, |omega| <= 0.02)
    assert result.returncode == 1
    assert 'failed' in result.stderr and 'eq. (9)' in result.stderr


def test_out_into_a_missing_directory_creates_it(tmp_path):
    out = tmp_path / 'new' / 'deeper' / 'plan.csv'
    result = _run(SCENARIOS / 'fig1.yaml', '--out', out, '--nodes', 20)
    assert result.returncode == 0, result.stderr
    assert out.is_file() and out.read_text().startswith('t,x,y,theta,v,omega\n')


def test_out_that_is_a_directory_exits_2_with_one_line(tmp_path):
    result = _run(SCENARIOS / 'fig1.yaml', '--out', tmp_path, '--nodes', 20)
    assert result.returncode == 2
    assert result.stderr.count('\n') == 1 and 'is a directory' in result.stderr
