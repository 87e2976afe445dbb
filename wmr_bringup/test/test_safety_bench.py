"""A small fixed-seed subset of bench_safety.py: the safety claim under bounded disturbance."""

import numpy as np
import pytest

from wmr_bringup.safety_bench import (aggregate, draw_scenario, excluded, filter_timings,
                                      planned_trajectory, PLANNER_MARGIN, ROBOT_RADIUS, run_one,
                                      VARIANTS)
from wmr_common.unicycle import CircleObstacle, clearance

SEEDS = range(8)


def test_filter_on_keeps_every_bounded_run_safe_and_filter_off_does_not():
    scenarios = [draw_scenario(s) for s in SEEDS]
    kept = [s for s in scenarios if not excluded(s)]
    assert len(kept) >= len(scenarios) - 1
    on = aggregate([run_one(s, VARIANTS['filter, guarded']) for s in kept])
    assert on['collisions'] == 0 and on['lane_exits'] == 0
    assert on['min_clearance'] >= 0.02 - 1e-3 and on['min_h_lane'] >= 0.0
    off = aggregate([run_one(s, VARIANTS['no filter, guarded']) for s in kept])
    assert off['collisions'] > 0          # the scenarios are ones where safety can fail


def test_scenarios_are_reproducible_and_varied():
    a, b = draw_scenario(3), draw_scenario(3)
    assert a == b
    kinds = {draw_scenario(s).kind for s in range(20)}
    assert kinds == {'straight', 'curved'}
    speeds = [draw_scenario(s).speed for s in range(20)]
    assert min(speeds) >= 0.3 and max(speeds) <= 0.9


def test_filter_cost_is_measured_with_lane_and_five_obstacles():
    timing = filter_timings(repeat=3)
    assert timing['rows'] == 7.0                   # 5 obstacles + both lane sides
    assert 0.0 < timing['check_us'] and 0.0 < timing['qp_us']


def test_runs_track_the_planners_path_round_the_layout():
    # Independent oracle: the clearance of the sampled path from the drawn obstacles.
    scen = draw_scenario(3)
    obstacles = [CircleObstacle(*o) for o in scen.obstacles]
    raw = scen.trajectory()
    t = np.linspace(0.0, raw.duration, 801)
    assert clearance(raw.sample(t)[0][:, :2], obstacles, ROBOT_RADIUS).min() < 0.0
    path, why = planned_trajectory(scen)
    assert path is not None and why == ''
    assert path.duration == pytest.approx(raw.duration)
    gap = clearance(path.sample(t)[0][:, :2], obstacles, ROBOT_RADIUS).min()
    assert gap >= PLANNER_MARGIN - 5e-3                       # eq. (9) with the margin
    assert planned_trajectory(scen)[0] is path                # cached: one plan per layout


def test_a_layout_the_planner_refuses_is_excluded_before_the_run():
    scen = draw_scenario(25)             # an obstacle's inflated disc covers the start
    assert 'planner refused' in excluded(scen)
    with pytest.raises(ValueError, match='seed 25: planner refused'):
        run_one(scen, VARIANTS['filter, guarded'])
