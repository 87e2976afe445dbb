"""Tests of the lane safe set (15), the reciprocal barrier (16) and B_bound of (26)."""

import math

import numpy as np
import pytest

from wmr_etc_controller.barrier import LaneBarrier
from wmr_etc_controller.tracking import augmented_state


def _fd(f, x, h=1e-6):
    return (f(x + h) - f(x - h)) / (2.0 * h)


def test_h_cbf_is_lane_half_width_minus_cross_track_distance():
    bar = LaneBarrier(r_hw=0.4)
    # Reference heading pi/2: the normal eta points to -x, so a point at x = +0.3 is 0.3 off.
    z = augmented_state([0.3, 5.0, 1.0], [0.0, 2.0, math.pi / 2])
    assert bar.lateral_error(z) == pytest.approx(-0.3)
    assert bar.h_cbf_z(z) == pytest.approx(0.1)
    # Along-track offsets do not count.
    assert bar.h_cbf_z(augmented_state([0.0, 7.0, 0.0], [0.0, 2.0, math.pi / 2])) \
        == pytest.approx(0.4)


def test_schedule_vanishes_on_centre_line_and_is_one_on_edge():
    bar = LaneBarrier(r_hw=0.4, k_p=0.2, c=0.1)
    assert bar.schedule(0.4) == pytest.approx(0.0, abs=1e-15)
    assert bar.schedule(0.0) == pytest.approx(1.0)
    assert bar.barrier(0.4) == pytest.approx(0.0, abs=1e-15)   # B = 0 at zero error
    assert bar.bound(0.4) == pytest.approx(0.0, abs=1e-15)
    assert bar.barrier(0.0) == math.inf and bar.barrier(-0.1) == math.inf
    assert bar.barrier(1e-6) > 1e4                               # -> inf at the boundary
    assert bar.bound(0.0) == pytest.approx(1.0 / 0.1)           # regularised: s/(0 + c)
    assert math.isfinite(bar.barrier_cost(-0.5))


@pytest.mark.parametrize('h', [0.39, 0.3, 0.2, 0.05, 0.0, -0.02, -0.2])
def test_slopes_match_finite_differences(h):
    bar = LaneBarrier(r_hw=0.4, k_p=0.2, c=0.1)
    assert bar.schedule_slope(h) == pytest.approx(_fd(bar.schedule, h), rel=1e-6, abs=1e-8)
    assert bar.bound_slope(h) == pytest.approx(_fd(bar.bound, h), rel=1e-5, abs=1e-6)


@pytest.mark.parametrize('eps', [-0.5, -0.39, -0.1, -1e-3, 0.0, 1e-3, 0.2, 0.38, 0.45, 0.7])
def test_lateral_slope_matches_finite_differences(eps):
    bar = LaneBarrier(r_hw=0.4, c=0.1)
    fd = _fd(lambda e: bar.bound(bar.h_cbf(e)), eps) if eps != 0.0 else 0.0
    assert bar.lateral_slope(eps) == pytest.approx(fd, rel=1e-5, abs=1e-6)
    assert bar.lateral_slope(eps) == pytest.approx(bar.bound_and_lateral_slope(eps)[1], rel=1e-12)


def test_bound_is_smooth_across_the_centre_line_and_continuous_outside():
    bar = LaneBarrier(r_hw=0.4, c=0.1)
    # The slope vanishes linearly on the centre line (s is flat there): no kink from |.|.
    assert bar.bound_and_lateral_slope(0.0) == (0.0, 0.0)
    for eps in (1e-3, 1e-4, 1e-5):
        val_p, slope_p = bar.bound_and_lateral_slope(eps)
        val_m, slope_m = bar.bound_and_lateral_slope(-eps)
        assert val_p == pytest.approx(val_m) and val_p < 1e-4
        assert slope_p == pytest.approx(-slope_m) and 0.0 < slope_p <= 100.0 * eps
    # Linear continuation below h = -c/2 keeps pushing back into the lane.
    h_lo = -0.05
    assert bar.bound(h_lo - 1e-9) == pytest.approx(bar.bound(h_lo + 1e-9), abs=1e-6)
    assert bar.bound_slope(-1.0) == pytest.approx(bar.bound_slope(h_lo))
    assert bar.bound_slope(-1.0) < 0.0


def test_bound_gradient_in_z_matches_finite_differences():
    bar = LaneBarrier(r_hw=0.4, c=0.1)
    rng = np.random.default_rng(1)
    for _ in range(20):
        z = np.concatenate([rng.uniform(-0.35, 0.35, 2), rng.uniform(-1, 1, 1),
                            rng.uniform(-3, 3, 3)])
        grad = bar.bound_gradient_z(z)
        fd = np.array([(bar.bound_z(z + 1e-6 * np.eye(6)[i])
                        - bar.bound_z(z - 1e-6 * np.eye(6)[i])) / 2e-6 for i in range(6)])
        assert grad == pytest.approx(fd, rel=1e-5, abs=1e-6)


@pytest.mark.parametrize('kw,name', [({'r_hw': 0.0}, 'r_hw'), ({'k_p': -1.0}, 'k_p'),
                                     ({'c': math.nan}, 'c'), ({'h_floor_ratio': 1.0},
                                                              'h_floor_ratio')])
def test_invalid_parameters_are_rejected(kw, name):
    with pytest.raises(ValueError, match=name):
        LaneBarrier(**kw)
