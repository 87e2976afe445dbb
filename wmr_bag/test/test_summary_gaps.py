"""summary.stamp_gaps: gaps longer than 2 ticks are problems; regular or jittery stamps are not."""

import numpy as np

from wmr_bag.summary import stamp_gaps


def test_a_stall_of_34_ticks_is_one_problem_with_its_length():
    t = 100.0 + 0.01 * np.arange(300)
    stalled = np.concatenate([t[:50], t[84:]])          # 0.34 s without a sample
    lines = stamp_gaps(stalled, 'physics (sim/ground_truth)')
    assert len(lines) == 1
    assert lines[0].startswith('physics (sim/ground_truth) gap of 0.350 s (35 ticks of 10 ms)')
    assert '0.490 s after its first sample' in lines[0]


def test_regular_jittery_and_two_tick_gaps_are_no_problem():
    t = 0.01 * np.arange(500)
    assert stamp_gaps(t, 'odometry') == []
    rng = np.random.default_rng(1)
    assert stamp_gaps(t + rng.uniform(-0.002, 0.002, t.size), 'odometry') == []
    assert stamp_gaps(np.delete(t, [100]), 'odometry') == []           # one missed sample
    assert len(stamp_gaps(np.delete(t, [100, 101]), 'odometry')) == 1   # three ticks apart
    assert stamp_gaps(t[:2], 'odometry') == []
