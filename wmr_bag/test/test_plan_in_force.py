"""summary.plan_in_force: the error of each tick is against the plan in force (issue 12)."""

import numpy as np

from wmr_bag.summary import plan_in_force
from wmr_common.unicycle import TimedTrajectory


def _plan(start, v, w, duration, nodes):
    return TimedTrajectory.from_rollout(np.linspace(0.0, duration, nodes + 1), start,
                                        np.tile([v, w], (nodes, 1)))


def test_each_time_samples_the_latest_plan_whose_switch_has_come():
    first = _plan([0.0, 0.0, 0.0], 0.5, 0.0, 10.0, 10)
    second = _plan([2.15, 0.0, 0.0], 0.5, 0.1, 5.0, 5)     # switch at 4.3 s, ends 9.3 s
    late = _plan([3.0, 0.3, 0.2], 0.4, -0.1, 6.0, 12)      # published later, says 4.0 s
    plans = [(0.0, first), (4.3, second), (4.0, late)]
    composite = plan_in_force(plans)
    times = np.linspace(0.0, 10.5, 211)
    got = composite.sample(times)[0]
    # Oracle, by the definition: plan i from s_i = max(r_i, s_{i-1}) on; the late one takes
    # force when it arrives after the second's switch (s = 4.3 s, sampled at its own times).
    for t, state in zip(times, got):
        if t < 4.3:
            want = first.sample(t)[0]
        else:
            want = late.sample(t - 4.0)[0]
        np.testing.assert_allclose(state, want, atol=1e-12, err_msg=f't = {t}')


def test_one_plan_is_that_plan_and_a_gap_holds_the_last_state():
    only = _plan([1.0, 2.0, 0.5], 0.3, 0.2, 4.0, 8)
    composite = plan_in_force([(0.0, only)])
    times = np.linspace(0.0, 4.0, 33)
    np.testing.assert_allclose(composite.sample(times)[0], only.sample(times)[0], atol=1e-12)
    short = _plan([0.0, 0.0, 0.0], 0.5, 0.0, 2.0, 4)        # a window that ends at 2 s
    after = _plan([1.2, 0.0, 0.0], 0.5, 0.0, 2.0, 4)        # the next plan from 3 s
    composite = plan_in_force([(0.0, short), (3.0, after)])
    np.testing.assert_allclose(composite.sample([2.5])[0][0], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(composite.sample([4.0])[0][0], [1.7, 0.0, 0.0], atol=1e-12)
