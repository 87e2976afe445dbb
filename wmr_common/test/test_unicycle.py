"""Tests of the exact unicycle step of eq. (1) and of timed trajectories."""

from hypothesis import given, strategies as st
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from wmr_common.unicycle import (ActuatorLimits, CircleObstacle, clearance, rollout, step_exact,
                                 step_exact_scalar, TimedTrajectory, wrap_angle)


def _rk45(state, v, omega, dt):
    """Independent oracle: integrate eq. (1) numerically to tight tolerance."""
    def f(_t, z):
        return [v * np.cos(z[2]), v * np.sin(z[2]), omega]
    return solve_ivp(f, (0.0, dt), state, rtol=1e-12, atol=1e-12).y[:, -1]


@given(x=st.floats(-10, 10), y=st.floats(-10, 10), th=st.floats(-4, 4),
       v=st.floats(-2, 2), w=st.floats(-3, 3), dt=st.floats(0.0, 2.0))
def test_exact_step_matches_numerical_integration(x, y, th, v, w, dt):
    exact = step_exact([x, y, th], v, w, dt)
    assert np.allclose(exact, _rk45([x, y, th], v, w, dt), atol=1e-8)


@pytest.mark.parametrize('w', [0.0, 1e-12, 1e-7, -3e-5, 2e-4])
def test_straight_line_limit_is_continuous(w):
    exact = step_exact([1.0, 2.0, 0.3], 0.8, w, 1.5)
    assert np.allclose(exact, _rk45([1.0, 2.0, 0.3], 0.8, w, 1.5), atol=1e-10)


def test_rollout_equals_repeated_steps():
    rng = np.random.default_rng(0)
    controls = rng.uniform([-0.2, -1.5], [1.0, 1.5], size=(50, 2))
    dts = rng.uniform(0.01, 0.3, size=50)
    states = rollout([0.5, -0.2, 0.1], controls, dts)
    s = np.array([0.5, -0.2, 0.1])
    for k in range(50):
        s = step_exact(s, controls[k, 0], controls[k, 1], dts[k])
        assert np.allclose(states[k + 1], s, atol=1e-12)


def test_wrap_angle_range():
    a = np.linspace(-20, 20, 1001)
    w = wrap_angle(a)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    assert np.allclose(np.cos(w), np.cos(a)) and np.allclose(np.sin(w), np.sin(a))
    assert wrap_angle(-np.pi) == pytest.approx(np.pi)


def test_trajectory_sample_is_exact_arc_and_ends_at_rest():
    t = np.linspace(0.0, 4.0, 9)
    controls = np.column_stack([np.full(8, 0.5), np.linspace(-1, 1, 8)])
    traj = TimedTrajectory.from_rollout(t, [0.0, 0.0, 0.0], controls)
    state, control = traj.sample(1.3)
    k = 2  # 1.3 lies in [1.0, 1.5)
    assert np.allclose(state, step_exact(traj.states[k], *controls[k], 0.3))
    assert np.allclose(control, controls[k])
    end_state, end_control = traj.sample(10.0)
    assert np.allclose(end_state, traj.states[-1]) and np.all(end_control == 0.0)
    times, dense = traj.dense(10)
    assert times.shape == (81,) and np.allclose(dense[-1], traj.states[-1])
    assert np.allclose(dense[::10], traj.states)


def test_trajectory_rejects_bad_input():
    with pytest.raises(ValueError, match='strictly increasing'):
        TimedTrajectory(np.array([0.0, 0.0]), np.zeros((2, 3)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match='NaN'):
        TimedTrajectory(np.array([0.0, 1.0]), np.full((2, 3), np.nan), np.zeros((1, 2)))
    with pytest.raises(ValueError, match='controls must have shape'):
        TimedTrajectory(np.array([0.0, 1.0]), np.zeros((2, 3)), np.zeros((2, 2)))


def test_limits_and_obstacles_validate():
    with pytest.raises(ValueError, match='v_min'):
        ActuatorLimits(v_min=1.0, v_max=0.5)
    with pytest.raises(ValueError, match='radius'):
        CircleObstacle(0.0, 0.0, 0.0)
    lim = ActuatorLimits()
    assert np.allclose(lim.clip([[5.0, -9.0]]), [[1.0, -1.5]])
    assert clearance([[3.0, 4.0]], [CircleObstacle(0.0, 0.0, 1.0)], 0.5)[0] == pytest.approx(3.5)
    assert np.isinf(clearance(np.zeros((4, 2)), [])).all()


def test_scalar_sample_equals_array_sample():
    rng = np.random.default_rng(3)
    t = np.cumsum(np.r_[0.0, rng.uniform(0.05, 0.4, 40)])
    controls = np.column_stack([rng.uniform(-0.2, 1.0, 40), rng.uniform(-1.5, 1.5, 40)])
    controls[5, 1] = 0.0
    controls[6, 1] = 1e-7
    traj = TimedTrajectory.from_rollout(t, [0.3, -0.1, 2.0], controls)
    times = np.r_[-1.0, t, rng.uniform(t[0], t[-1], 300), t[-1] + 2.0]
    for time in times:
        state, control = traj.sample(time)
        fast_state, fast_control = traj.sample_scalar(float(time))
        assert np.allclose(fast_state, state, atol=1e-12, rtol=0), time
        assert np.array_equal(fast_control, control), time


def test_scalar_step_equals_array_step():
    """step_exact_scalar is step_exact in floats: random inputs, both sides of the series."""
    rng = np.random.default_rng(14)
    n = 2000
    states = np.column_stack([rng.uniform(-50, 50, n), rng.uniform(-50, 50, n),
                              rng.uniform(-20, 20, n)])
    v = rng.uniform(-2.0, 2.0, n)
    omega = rng.uniform(-3.0, 3.0, n)
    dt = rng.uniform(0.0, 2.0, n)
    omega[:200] = 0.0                          # straight lines
    omega[200:400] *= 1e-5                     # |omega dt| below _SMALL_TURN: the series
    dt[400:450] = 0.0
    omega[450:500] = 1e-4 / dt[450:500] * rng.choice([-1.0, 1.0], 50)  # at the switch
    array = step_exact(states, v, omega, dt)
    for k in range(n):
        fast = step_exact_scalar(*(float(a) for a in states[k]), float(v[k]), float(omega[k]),
                                 float(dt[k]))
        assert all(isinstance(a, float) for a in fast)
        # Same operations in the same order: equal up to libm vs numpy sin/cos round-off.
        assert np.allclose(fast, array[k], rtol=1e-14, atol=1e-13), k
        assert fast[2] == array[k, 2], k         # theta + omega dt: one IEEE operation each
