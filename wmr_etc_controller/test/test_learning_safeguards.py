"""Tests of the learning safeguards' interface (learning_safeguards.py, issue 26).

The safeguards through the learner (the region, the Lyapunov set, the rollback) are tested in
test_learning.py; these check the pieces the learner calls, against oracles written out here.
"""

import itertools
import math

import numpy as np
import pytest

from wmr_etc_controller.learning_safeguards import (keep_weights, region_mask, RollbackMonitor,
                                                    valid_runs)


def _rows(times, eps=(0.1, -0.2, 0.05)):
    """Tick rows ``(t, a, b, c, d, psi, vbar, wbar, s_v, s_w)`` with constant eps."""
    return np.array([[t, *eps, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0] for t in times])


def test_valid_runs_are_the_maximal_runs_of_at_least_two_valid_rows():
    rng = np.random.default_rng(3)
    for _ in range(50):
        ok = rng.random(12) < 0.6
        samples = np.arange(12.0)[:, None] * np.ones((1, 3))
        expected, i = [], 0
        for good, group in itertools.groupby(ok):
            n = len(list(group))
            if good and n >= 2:
                expected.append(list(range(i, i + n)))
            i += n
        runs = valid_runs(samples, ok)
        assert [list(r[:, 0].astype(int)) for r in runs] == expected
    whole = np.ones((4, 3))
    assert valid_runs(whole, np.ones(4, dtype=bool))[0] is whole   # no copy when all valid


def test_region_mask_bounds_heading_both_tanh_arguments_and_the_bilinear_term():
    c = np.array([0.1, 0.3, 0.1, 0.1, 0.1, -0.2, -0.3])
    x_v = np.array([0.5, 0.5, 0.9, 0.5, 0.5, 0.5, 0.5])
    x_w = np.array([0.5, 0.5, 0.5, 0.9, 0.5, 0.5, 0.5])
    bilinear = np.array([0.0, 0.0, 0.0, 0.0, 0.02, 0.01, 0.0])
    ok = region_mask(c, x_v, x_w, bilinear, 0.2, 0.8, 0.01)
    assert ok.tolist() == [True, False, False, False, False, True, False]  # bounds inclusive
    unbounded = region_mask(c, x_v, x_w, bilinear, 0.2, 0.8)
    assert unbounded.tolist() == [True, False, False, False, True, True, False]


def test_the_ball_guard_clips_radially_and_reports_the_drift():
    w0 = [1.0, -2.0, 0.5]
    w = [4.0, 2.0, 0.5]                                  # |W - W0| = 5
    moved, drift = keep_weights(w, None, w0, 2.0)
    assert moved and drift == 2.0
    assert w == pytest.approx([1.0 + 1.2, -2.0 + 1.6, 0.5])
    inside = [1.5, -2.0, 0.5]
    assert keep_weights(inside, None, w0, 2.0) == (False, pytest.approx(0.5))
    assert inside == [1.5, -2.0, 0.5]
    assert keep_weights([1e9, 0.0, 0.0], None, w0, math.inf)[0] is False


def test_the_monitor_judges_each_window_on_its_error_energy():
    q, eps = (1.0, 4.0, 2.0), (0.5, 0.0, 0.0)         # powers of two: exact arithmetic
    monitor = RollbackMonitor(1.0, q)
    # The first window only sets the good weights.
    assert monitor.collect([1.0, 2.0], 0.0, [_rows([0.0, 0.5], eps)]) is None
    assert monitor.collect([1.0, 2.0], 1.0, [_rows([0.5, 1.0], eps)]) is None
    assert monitor.good_weights == [1.0, 2.0]
    # The second: two runs of 0.5 s, error energy q . eps^2 * 1 s = 0.25.
    assert monitor.collect([3.0, 4.0], 1.5, [_rows([1.0, 1.5], eps)]) is None
    window, good = monitor.collect([3.0, 4.0], 2.0, [_rows([1.5, 2.0], eps)])
    assert len(window) == 2 and good == [1.0, 2.0]
    w = [3.0, 4.0]
    assert not monitor.judge(w, 0.375, 0.25)           # exactly (1 + rise) times: kept
    assert w == [3.0, 4.0] and monitor.good_weights == [3.0, 4.0]
    assert monitor.measure == 0.375 / 0.25
    with pytest.raises(ValueError, match='without a window'):
        monitor.judge(w, 1.0, 1.0)                      # one judgement per window
    window, good = monitor.collect([5.0, 6.0], 3.0, [_rows([2.0, 3.0], eps)])
    w = [5.0, 6.0]
    assert monitor.judge(w, 0.375 + 1e-9, 0.25)        # worse than (1 + rise): rolled back
    assert w == [3.0, 4.0] and monitor.good_weights == [3.0, 4.0]


def test_the_error_energy_is_the_trapezoid_of_eps_q_eps():
    monitor = RollbackMonitor(1.0, (1.0, 4.0, 2.0))
    rows = _rows([0.0, 0.5, 2.0])
    rows[:, 1:4] = [[0.0, 0.0, 0.0], [0.5, 0.25, 0.0], [1.0, 0.0, 0.5]]
    f = [0.0, 0.25 + 4 * 0.0625, 1.0 + 2 * 0.25]           # eps^T Q eps per row
    assert monitor.error_energy(rows) == pytest.approx(0.25 * (f[0] + f[1])
                                                       + 0.75 * (f[1] + f[2]))


def test_the_monitor_skips_windows_without_error_energy_and_can_be_off():
    monitor = RollbackMonitor(1.0, (1.0, 1.0, 1.0))
    monitor.collect([1.0], 0.0, [_rows([0.0, 0.5])])
    monitor.collect([1.0], 1.0, [_rows([0.5, 1.0])])
    assert monitor.collect([2.0], 2.0, [_rows([1.0, 2.0], eps=(0.0, 0.0, 0.0))]) is None
    assert monitor.good_weights == [1.0]               # nothing judged, nothing adopted
    window, good = monitor.collect([2.0], 3.0, [_rows([2.0, 3.0])])
    assert len(window) == 1 and good == [1.0]
    off = RollbackMonitor(0.0, (1.0, 1.0, 1.0))
    assert all(off.collect([1.0], t, [_rows([t, t + 1.0])]) is None for t in range(5))
    with pytest.raises(ValueError, match='monitor_window must be >= 0'):
        RollbackMonitor(-1.0, (1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match='monitor_window must be >= 0'):
        RollbackMonitor(math.nan, (1.0, 1.0, 1.0))
