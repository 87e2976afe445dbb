"""Perceived obstacles beside announced ones (wmr_planner.perceived): merge and replan rule."""

import numpy as np
import pytest

from wmr_planner.perceived import material_change, merge, plan_gaps, plan_terms, propagate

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


def _line_plan(speed=0.5, duration=10.0, n=41):
    """Return a plan along +x from the origin at ``speed`` (reference time 0 at node time 0)."""
    from wmr_common.unicycle import TimedTrajectory
    t = np.linspace(0.0, duration, n)
    states = np.column_stack([speed * t, np.zeros(n), np.zeros(n)])
    controls = np.tile([speed, 0.0], (n - 1, 1))
    return TimedTrajectory(t, states, controls)


def test_plan_gaps_are_the_least_distance_of_the_rest_of_the_plan_to_each_moving_disc():
    plan = _line_plan()
    rows = [[3.0, 1.0, 0.3, 0.0, 0.0],          # still, 1 m beside the line
            [4.0, -2.0, 0.2, 0.0, 0.25],        # crossing: at y = 0 at t = 8 s, x = 4 m
            [0.5, 0.0, 0.1, 0.0, 0.0]]          # behind the robot at 6 s
    gaps = plan_gaps(plan, 0, 6 * S, rows, 0, 0.2)
    # Oracle: brute force on a fine grid of the rest (the line is exact: x = 0.5 t).
    t = np.linspace(6.0, 10.0, 4001)
    for j, (x, y, r, vx, vy) in enumerate(rows):
        d = np.hypot(0.5 * t - (x + vx * t), -(y + vy * t)) - r - 0.2
        assert gaps[j] == pytest.approx(d.min(), abs=2e-3)
    assert gaps[1] < 0.0 < gaps[0] and gaps[2] > 2.0   # the past of the plan does not count
    assert np.all(np.isinf(plan_gaps(plan, 0, 11 * S, rows, 0, 0.2)))   # the plan has ended


def test_material_change_with_gaps_ignores_jitter_away_from_the_plan_but_not_a_threat():
    plan = _line_plan()
    planned = [[6.0, 1.2, 0.3, 0.0, 0.1]]            # a track 1.2 m beside the line
    jitter = [[6.0, 1.2, 0.3, 0.0, 0.2]]             # its velocity changed by 0.1 m/s
    assert material_change(planned, 0, jitter, 0)    # without the plan: material
    gaps = plan_gaps(plan, 0, 0, jitter, 0, 0.2)
    assert gaps[0] > 0.2                             # (it passes behind the robot)
    assert not material_change(planned, 0, jitter, 0, gaps=gaps, margin=0.2)
    # A track heading for the line where the robot will be (both at x = 3 m at 6 s): material.
    threat = [[3.0, 1.2, 0.3, 0.0, -0.2]]
    gaps = plan_gaps(plan, 0, 0, threat, 0, 0.2)
    assert gaps[0] < 0.1
    assert material_change(planned, 0, threat, 0, gaps=gaps, margin=0.2)
    # First sight of a disc far from the plan: nothing to replan for.
    far = [[5.0, 3.0, 0.3, 0.0, 0.0]]
    assert not material_change(None, None, far, 0, gaps=plan_gaps(plan, 0, 0, far, 0, 0.2),
                               margin=0.2)
    with pytest.raises(ValueError, match='one value per obstacle row'):
        material_change(planned, 0, jitter, 0, gaps=[1.0, 2.0], margin=0.2)


def test_a_plan_short_of_the_goal_replans_when_what_kept_it_short_has_gone():
    from wmr_planner.reference import LineReference
    reference = LineReference((0.0, 0.0), 0.0, 0.5, 10.0)     # ends at (5, 0)
    short = _line_plan(duration=9.0, n=37)                     # ends at (4.5, 0)
    planned = [[5.3, 0.0, 0.4, 0.0, 0.0]]                      # on the goal
    terms = plan_terms(short, 0, 2 * S, [], 2 * S, 0.2, 0.2, reference)
    assert terms['short_of_goal']
    assert material_change(planned, S, [], 2 * S, **terms)      # it has gone
    assert material_change(planned, S, [[5.6, 0.0, 0.2, 0.0, 0.0]], 2 * S,
                           **plan_terms(short, 0, 2 * S, [[5.6, 0.0, 0.2, 0.0, 0.0]], 2 * S,
                                        0.2, 0.2, reference))   # shrunk and moved
    # A plan that reaches the goal keeps the old rule: gone is not material.
    full = _line_plan()
    terms = plan_terms(full, 0, 2 * S, [], 2 * S, 0.2, 0.2, reference)
    assert not terms['short_of_goal']
    assert not material_change(planned, S, [], 2 * S, **terms)
    # Still there (covered): not material even when short.
    same = [[5.31, 0.0, 0.4, 0.0, 0.0]]
    assert not material_change(planned, S, same, 2 * S,
                               **plan_terms(short, 0, 2 * S, same, 2 * S, 0.2, 0.2,
                                            reference))
