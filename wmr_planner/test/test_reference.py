"""Timed references: line, arc, polyline, CSV, arrays, and their sampling on the grid."""

import math

import numpy as np
import pytest

from wmr_common.unicycle import rollout
from wmr_planner.errors import PlanningError
from wmr_planner.reference import (ArcReference, LineReference, polyline_reference,
                                   SampledReference)


def test_line_is_feasible_and_exact_on_the_grid():
    ref = LineReference(start=(1.0, 2.0), heading=0.5, speed=0.4, duration=10.0)
    grid = ref.on_grid(50)
    np.testing.assert_allclose(grid.states[-1, :2], [1.0 + 4.0 * math.cos(0.5),
                                                     2.0 + 4.0 * math.sin(0.5)])
    # Assumption 1: rolling the reference controls out reproduces the reference states.
    np.testing.assert_allclose(rollout(grid.states[0], grid.controls, 0.2), grid.states,
                               atol=1e-12)


@pytest.mark.parametrize('direction', ['ccw', 'cw'])
def test_arc_is_feasible_and_on_its_circle(direction):
    ref = ArcReference(center=(1.0, -1.0), radius=2.0, start_angle=0.3, speed=0.5,
                       duration=12.0, direction=direction)
    grid = ref.on_grid(60)
    np.testing.assert_allclose(np.hypot(grid.states[:, 0] - 1.0, grid.states[:, 1] + 1.0), 2.0)
    np.testing.assert_allclose(rollout(grid.states[0], grid.controls, 0.2), grid.states,
                               atol=1e-12)
    sign = 1.0 if direction == 'ccw' else -1.0
    np.testing.assert_allclose(grid.controls[:, 1], sign * 0.25)
    assert math.isclose(ArcReference(radius=2.0, speed=0.5).duration, 8.0 * math.pi)


def test_polyline_is_timed_by_arc_length_with_segment_headings():
    ref = polyline_reference([[0, 0], [2, 0], [2, 0], [2, 1]], speed=0.5)
    assert math.isclose(ref.duration, 6.0)
    states, controls = ref.sample([1.0, 5.0, 6.0, 7.0])
    np.testing.assert_allclose(states[:, :2], [[0.5, 0], [2, 0.5], [2, 1], [2, 1]])
    np.testing.assert_allclose(states[:2, 2], [0.0, math.pi / 2])
    np.testing.assert_allclose(controls[:2, 0], 0.5)
    np.testing.assert_allclose(controls[3], 0.0)  # after the end
    assert not ref.omega_is_rate


def test_headings_are_unwrapped_along_a_full_turn():
    t = np.linspace(0.0, 20.0, 201)
    ref = SampledReference.from_arrays(t, np.cos(t), np.sin(t), theta=np.mod(t + math.pi / 2,
                                                                             2 * math.pi))
    grid = ref.on_grid(100)
    assert np.all(np.diff(grid.states[:, 2]) > 0.0), 'no 2 pi jump in theta_d'
    np.testing.assert_allclose(grid.controls[:, 1], 1.0, atol=1e-9)


def test_csv_reference(tmp_path):
    path = tmp_path / 'ref.csv'
    path.write_text('t, x, y, theta, v, omega\n0,0,0,0,0.5,0\n2,1,0,0,0.5,0\n4,2,0,0,0.5,0\n')
    ref = SampledReference.from_csv(path)
    assert ref.duration == 4.0
    np.testing.assert_allclose(ref.sample([3.0])[0], [[1.5, 0.0, 0.0]])
    bad = tmp_path / 'bad.csv'
    bad.write_text('time,x,y\n0,0,0\n')
    with pytest.raises(PlanningError, match="lacks column"):
        SampledReference.from_csv(bad)
    with pytest.raises(PlanningError, match='cannot read'):
        SampledReference.from_csv(tmp_path / 'none.csv')


@pytest.mark.parametrize('make, match', [
    (lambda: LineReference(speed=0.0), 'speed'),
    (lambda: LineReference(duration=-1.0), 'duration'),
    (lambda: ArcReference(radius=0.0), 'radius'),
    (lambda: ArcReference(direction='up'), 'direction'),
    (lambda: polyline_reference([[0, 0]], 0.5), 'points'),
    (lambda: polyline_reference([[0, 0], [0, 0]], 0.5), 'distinct'),
    (lambda: SampledReference([0, 0], [[0, 0], [1, 0]]), 'increasing'),
    (lambda: LineReference().on_grid(0), 'nodes'),
])
def test_invalid_references(make, match):
    with pytest.raises(PlanningError, match=match):
        make()
