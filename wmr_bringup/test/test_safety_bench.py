"""A small fixed-seed subset of bench_safety.py: the safety claim under bounded disturbance."""

from wmr_bringup.safety_bench import (aggregate, draw_scenario, excluded, filter_timings,
                                      run_one, VARIANTS)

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
