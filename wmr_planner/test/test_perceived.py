"""Perceived obstacles beside announced ones (wmr_planner.perceived): merge and replan rule."""

import numpy as np
import pytest

from wmr_planner.perceived import material_change, merge, propagate

S = 1_000_000_000  # 1 s [ns]


def test_merge_keeps_both_sources_at_one_stamp():
    announced = [[2.0, 0.0, 0.3, 0.1, 0.0]]          # at reference time 0 (origin 10 s)
    perceived = [[5.0, 1.0, 0.4, 0.0, -0.2]]         # at 13 s
    rows, stamp = merge(announced, None, perceived, 13 * S, 10 * S)
    assert stamp == 13 * S
    # The announced centre moved 3 s at 0.1 m/s; the perceived row is as published.
    np.testing.assert_allclose(rows, [[2.3, 0.0, 0.3, 0.1, 0.0], [5.0, 1.0, 0.4, 0.0, -0.2]])
    # Oracle: both rows put the centres where they are at any time t.
    for t in (10.0, 13.0, 20.0):
        at = rows[:, :2] + rows[:, 3:5] * (t - 13.0)
        np.testing.assert_allclose(at[0], [2.0 + 0.1 * (t - 10.0), 0.0])
        np.testing.assert_allclose(at[1], [5.0, 1.0 - 0.2 * (t - 13.0)])


def test_merge_without_perceived_rows_is_the_announced_world_unchanged():
    rows, stamp = merge([[1.0, 2.0, 0.5]], 7 * S, np.zeros((0, 5)), 9 * S, 0)
    np.testing.assert_allclose(rows, [[1.0, 2.0, 0.5, 0.0, 0.0]])
    assert stamp == 7 * S
    rows, stamp = merge([], None, [[1.0, 0.0, 0.2]], 4 * S, 0)
    np.testing.assert_allclose(rows, [[1.0, 0.0, 0.2, 0.0, 0.0]])
    assert stamp == 4 * S


def test_material_change_first_sight_growth_new_track_and_velocity():
    base = [[5.0, 0.0, 0.3, 0.0, 0.0]]
    assert material_change(None, None, base, S)              # first sight of anything
    assert not material_change(None, None, [], S)            # nothing seen
    # The same track again, a little noise: not material.
    assert not material_change(base, S, [[5.02, -0.01, 0.31, 0.01, 0.0]], 2 * S)
    # Grown by 0.15 m on the far side (a partial view filling in): material.
    assert material_change(base, S, [[5.1, 0.0, 0.35, 0.0, 0.0]], 2 * S)
    # Shrunk (inside the planned disc): not material.
    assert not material_change(base, S, [[5.0, 0.0, 0.2, 0.0, 0.0]], 2 * S)
    # A second track appears: material; one disappears: not.
    assert material_change(base, S, base + [[8.0, 1.0, 0.2, 0.0, 0.0]], 2 * S)
    assert not material_change(base + [[8.0, 1.0, 0.2, 0.0, 0.0]], S, base, 2 * S)
    # A moving track where the planned one was still: material (0.2 m/s x 2 s > 0.1 m).
    assert material_change(base, S, [[5.0, 0.0, 0.3, 0.0, 0.2]], 2 * S)


def test_material_change_follows_a_moving_track_along_its_prediction():
    planned = [[0.0, -3.0, 0.25, 0.0, 0.15]]
    # 4 s later, where the planned velocity put it: covered.
    assert not material_change(planned, 0, [[0.0, -2.4, 0.25, 0.0, 0.15]], 4 * S)
    # Where it was planned at the start (it stopped): 0.6 m off, material.
    assert material_change(planned, 0, [[0.0, -3.0, 0.25, 0.0, 0.0]], 4 * S)


def test_propagate_and_bad_rows():
    np.testing.assert_allclose(propagate([[1.0, 1.0, 0.1, -1.0, 2.0]], S, 3 * S),
                               [[-1.0, 5.0, 0.1, -1.0, 2.0]])
    with pytest.raises(ValueError, match='3 or 5 columns'):
        propagate([[1.0, 2.0, 3.0, 4.0]], 0, 0)
