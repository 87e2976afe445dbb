"""Tests of the tracking error, augmented state and input sets of eq. (3)-(6), (14), (18)."""

import math

from hypothesis import given, strategies as st
import numpy as np
import pytest
from scipy.integrate import quad

from wmr_common.unicycle import ActuatorLimits, step_exact, TimedTrajectory, wrap_angle
from wmr_etc_controller.tracking import (augmented_dynamics, augmented_state, input_cost,
                                         input_cost_scalar, mismatch_box,
                                         reference_dynamics, reference_frame_error,
                                         reference_frame_error_scalar,
                                         split_augmented_state, steady_input,
                                         tracking_error, trajectory_from_waypoints, ubar,
                                         wrap_scalar)

angles = st.floats(-20.0, 20.0)
coords = st.floats(-10.0, 10.0)


@given(a=angles)
def test_wrap_scalar_matches_shared_wrap(a):
    assert wrap_scalar(a) == pytest.approx(wrap_angle(a), abs=1e-12)
    assert -math.pi < wrap_scalar(a) <= math.pi


def test_tracking_error_wraps_heading():
    e = tracking_error([1.0, 2.0, 3.1], [0.5, 1.0, -3.1])
    assert e[:2] == pytest.approx([0.5, 1.0])
    assert e[2] == pytest.approx(6.2 - 2 * math.pi)


@given(x=coords, y=coords, th=angles, xd=coords, yd=coords, thd=angles)
def test_reference_frame_error_is_rotated_error(x, y, th, xd, yd, thd):
    eps = reference_frame_error([x, y, th], [xd, yd, thd])
    # Independent oracle: rebuild p - p_d from the reference-frame components.
    back = eps[0] * np.array([math.cos(thd), math.sin(thd)]) \
        + eps[1] * np.array([-math.sin(thd), math.cos(thd)])
    assert back == pytest.approx([x - xd, y - yd], abs=1e-9)
    assert reference_frame_error_scalar(x, y, th, xd, yd, thd) == pytest.approx(eps, abs=1e-12)


def test_augmented_state_round_trip():
    zeta, zeta_d = np.array([1.0, -2.0, 0.4]), np.array([0.5, 0.2, 0.1])
    z = augmented_state(zeta, zeta_d)
    assert z.shape == (6,)
    back, back_d = split_augmented_state(z)
    assert back == pytest.approx(zeta) and back_d == pytest.approx(zeta_d)


def test_augmented_dynamics_match_unicycle_motion():
    # Eq. (5): z' = F(z) + G(z) u_mm; compare with finite differences of exact motion.
    zeta, zeta_d = np.array([0.3, -0.1, 0.5]), np.array([0.0, 0.0, 0.2])
    u_steady, u_mm = np.array([0.6, 0.3]), np.array([-0.1, 0.4])
    dt = 1e-6
    zeta1 = step_exact(zeta, *(u_steady + u_mm), dt)
    zeta_d1 = step_exact(zeta_d, *u_steady, dt)
    fd = (augmented_state(zeta1, zeta_d1) - augmented_state(zeta, zeta_d)) / dt
    assert augmented_dynamics(augmented_state(zeta, zeta_d), u_mm, u_steady) \
        == pytest.approx(fd, abs=1e-5)


@given(th=angles, v=st.floats(-2, 2), w=st.floats(-3, 3))
def test_steady_input_recovers_feasible_reference_controls(th, v, w):
    zeta_d = np.array([1.0, 2.0, th])
    assert steady_input(zeta_d, reference_dynamics(zeta_d, [v, w])) \
        == pytest.approx([v, w], abs=1e-12)


def test_mismatch_box_is_shifted_input_box():
    lim = ActuatorLimits(-0.2, 1.0, -1.5, 1.5)
    lo, hi = mismatch_box(lim, [0.5, 0.3])
    assert lo == pytest.approx([-0.7, -1.8]) and hi == pytest.approx([0.5, 1.2])


def test_ubar_is_distance_to_nearer_limit_and_floored_on_a_limit():
    lim = ActuatorLimits(-0.2, 1.0, -1.5, 1.5)
    ub, floored = ubar(lim, [0.5, 0.3])
    assert ub == pytest.approx([0.5, 1.2]) and not floored
    ub, floored = ubar(lim, [1.0, 0.0], floor=1e-3)
    assert ub == pytest.approx([1e-3, 1.5]) and floored
    # Outside U_c the signed distance is negative: floored, not a wrong positive value.
    ub, floored = ubar(lim, [1.3, 0.0], floor=1e-3)
    assert ub[0] == pytest.approx(1e-3) and floored
    with pytest.raises(ValueError, match='floor'):
        ubar(lim, [0.5, 0.0], floor=0.0)


@pytest.mark.parametrize('frac', [-0.999, -0.7, -0.1, 0.0, 1e-4, 0.3, 0.9, 0.99999])
@pytest.mark.parametrize('ub,r', [(0.5, 1.0), (1.5, 0.3), (1e-3, 2.0)])
def test_input_cost_closed_form_matches_quadrature(frac, ub, r):
    u = frac * ub
    integral, _ = quad(lambda xi: ub * r * math.atanh(xi / ub), 0.0, u, limit=200,
                       epsabs=0.0, epsrel=1e-12)
    assert input_cost_scalar(u, ub, r) == pytest.approx(2.0 * integral, rel=1e-7, abs=1e-14)


def test_input_cost_is_quadratic_near_zero_and_bounded():
    ub, r = np.array([0.5, 1.5]), np.array([1.0, 2.0])
    u = np.array([1e-4, -2e-4])
    assert input_cost(u, ub, r) == pytest.approx(float(u @ np.diag(r) @ u), rel=1e-6)
    bound = 2.0 * math.log(2.0) * float(np.sum(r * ub ** 2))
    assert input_cost(ub * 0.999999, ub, r) < bound
    assert input_cost(ub, ub, r) == pytest.approx(bound)
    assert input_cost(ub * 3.0, ub, r) == pytest.approx(bound)


def test_controller_error_is_against_the_exact_arc_of_the_reference():
    # Oracle: a constant-control reference is a circle, in closed form; the controller's error
    # (eq. 3) at a time between nodes must be the pose minus that circle's point.
    from wmr_etc_controller.controller import ControllerConfig, EtcController
    v, w = 0.5, 0.4
    t = np.linspace(0.0, 2.0, 5)
    traj = TimedTrajectory.from_rollout(t, [0.0, 0.0, 0.0], [[v, w]] * 4)
    ctrl = EtcController(ControllerConfig())
    ctrl.set_trajectory(traj, 10.0)
    tau, pose = 0.77, (0.3, 0.2, 0.1)
    res = ctrl.step(10.0 + tau, pose)
    x_d, y_d, th_d = v / w * math.sin(w * tau), v / w * (1.0 - math.cos(w * tau)), w * tau
    assert res.tracking_error == pytest.approx(
        (pose[0] - x_d, pose[1] - y_d, pose[2] - th_d), abs=1e-9)


def test_trajectory_from_waypoints_reproduces_a_rollout():
    t = np.linspace(0.0, 8.0, 41)
    controls = np.column_stack([np.full(40, 0.5), 0.4 * np.sin(np.linspace(0, 6, 40))])
    ref = TimedTrajectory.from_rollout(t, [1.0, -1.0, 0.3], controls)
    traj = trajectory_from_waypoints(ref.states[:, :2], 0.5, theta0=0.3)
    assert traj.states == pytest.approx(ref.states, abs=1e-9)
    assert traj.t == pytest.approx(ref.t, abs=1e-9)
    assert traj.controls == pytest.approx(controls, abs=1e-9)


def test_trajectory_from_waypoints_hits_waypoints_and_rejects_bad_input():
    pts = [[0, 0], [1, 0], [1, 0], [2, 0.5], [3, 0.5]]
    traj = trajectory_from_waypoints(pts, 0.4)
    assert traj.states[:, :2] == pytest.approx(np.array([[0, 0], [1, 0], [2, 0.5], [3, 0.5]]),
                                               abs=1e-9)
    assert np.all(traj.controls[:, 0] == 0.4)
    with pytest.raises(ValueError, match='speed'):
        trajectory_from_waypoints(pts, 0.0)
    with pytest.raises(ValueError, match='distinct'):
        trajectory_from_waypoints([[1, 1], [1, 1]], 0.5)
    with pytest.raises(ValueError, match='behind'):
        trajectory_from_waypoints([[0, 0], [1, 0], [0, 0.01]], 0.5)
