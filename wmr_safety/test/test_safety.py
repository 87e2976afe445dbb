"""The safety filter: barrier derivatives, the exact QP, infeasibility, forward invariance."""

import dataclasses
import math

from hypothesis import given, settings, strategies as st
import numpy as np
import pytest
from scipy.optimize import minimize

from wmr_common.lane import LanePath
from wmr_common.references import line_reference
from wmr_common.unicycle import ActuatorLimits, step_exact
from wmr_safety.safety import FilterResult, SafetyConfig, SafetyFilter

LIMITS = ActuatorLimits(-0.2, 1.0, -1.5, 1.5)


def _filter(**changes):
    cfg = SafetyConfig(limits=LIMITS, disturbance_bound_v=0.0, disturbance_bound_omega=0.0,
                       odom_error_xy=0.0, odom_error_theta=0.0, **changes)
    return SafetyFilter(cfg)


def _obstacle_h(pose, obstacle, cfg):
    # Independent oracle: the barrier of the look-ahead point from its definition.
    x, y, th = pose
    qx, qy = x + cfg.look_ahead * math.cos(th), y + cfg.look_ahead * math.sin(th)
    return (math.hypot(qx - obstacle[0], qy - obstacle[1])
            - (obstacle[2] + cfg.robot_radius + cfg.safety_margin + cfg.look_ahead))


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-1.0, 1.0), y=st.floats(-1.0, 1.0), th=st.floats(-3.0, 3.0),
       v=st.floats(-0.2, 1.0), w=st.floats(-1.5, 1.5))
def test_row_is_the_time_derivative_of_the_obstacle_barrier(x, y, th, v, w):
    # With no margins and k_alpha = 1: b = -h, so a^T u = h' must match a finite difference.
    obstacle = (1.5, 0.4, 0.3)
    filt = _filter(cbf_rate=1.0, sampling_period=1e-12)
    filt.set_obstacles([obstacle])
    h = filt.build(x, y, th)
    if not filt.constraints:           # far away: the row is skipped as never active
        return
    a_v, a_w, b, _ = filt.constraints[0]
    assert h == pytest.approx(_obstacle_h((x, y, th), obstacle, filt.config), abs=1e-12)
    assert b == pytest.approx(-h, abs=1e-9)
    dt = 1e-6
    after = step_exact([x, y, th], v, w, dt)
    fd = (_obstacle_h(after, obstacle, filt.config) - h) / dt
    assert a_v * v + a_w * w == pytest.approx(fd, abs=1e-4)


def test_lane_rows_are_the_derivative_of_the_lane_barrier():
    lane_half = 0.4
    filt = _filter(cbf_rate=1.0, sampling_period=1e-12, lane_half_width=lane_half)
    traj = line_reference(0.5, 10.0)
    filt.set_lane(LanePath(traj))
    pose, u, dt = (2.0, 0.1, 0.3), (0.7, -0.4), 1e-6
    filt.build(*pose, time=4.0)
    rows = filt.constraints
    assert len(rows) == 2
    after = step_exact(pose, *u, dt)
    q_y = pose[1] + 0.05 * math.sin(pose[2])
    q_y1 = after[1] + 0.05 * math.sin(after[2])
    for a_v, a_w, b, name in rows:
        # oracle: on the line y = 0, d(q) = q_y; h_left = (r - l) - d, h_right = (r - l) + d
        sign = -1.0 if name == 'lane left' else 1.0
        assert name in ('lane left', 'lane right')
        assert b == pytest.approx(-(lane_half - 0.05 + sign * q_y), abs=1e-9)
        assert a_v * u[0] + a_w * u[1] == pytest.approx(sign * (q_y1 - q_y) / dt, abs=1e-4)


def _oracle_qp(rows, nominal, weights, v_bounds=(LIMITS.v_min, LIMITS.v_max)):
    cons = [{'type': 'ineq', 'fun': lambda u, a=a: a[0] * u[0] + a[1] * u[1] - a[2]}
            for a in rows]
    bounds = [v_bounds, (LIMITS.omega_min, LIMITS.omega_max)]
    best = None
    for start in ([0.0, 0.0], [0.9, 1.4], [0.9, -1.4], [-0.1, 0.0], list(nominal)):
        start = [min(max(start[0], v_bounds[0]), v_bounds[1]), start[1]]
        res = minimize(lambda u: weights[0] * (u[0] - nominal[0]) ** 2
                       + weights[1] * (u[1] - nominal[1]) ** 2, start, method='SLSQP',
                       bounds=bounds, constraints=cons, options={'ftol': 1e-12, 'maxiter': 200})
        feasible = all(c['fun'](res.x) >= -1e-7 for c in cons) and (
            v_bounds[0] - 1e-9 <= res.x[0] <= v_bounds[1] + 1e-9)
        if feasible and (best is None or res.fun < best.fun):
            best = res
    return best


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_qp_matches_a_generic_solver(seed):
    # Issue 22: the filter takes the nearest input certified by either the full box's margins
    # or the slow box's (|v| <= slow_speed, smaller margins); the oracle is SLSQP on both.
    rng = np.random.default_rng(seed)
    filt = _filter(hold_margin=0.0)
    obstacles = [(rng.uniform(-0.6, 1.2), rng.uniform(-0.8, 0.8), rng.uniform(0.05, 0.3))
                 for _ in range(5)]
    filt.set_obstacles(obstacles)
    pose = (0.0, 0.0, rng.uniform(-math.pi, math.pi))
    filt.build(*pose)
    nominal = (rng.uniform(-0.2, 1.0), rng.uniform(-1.5, 1.5))
    result = filt.solve(*nominal)
    w = filt.config.weights
    full = _oracle_qp([(a, b, c) for a, b, c, _ in filt.constraints], nominal, w)
    slow_v = (max(LIMITS.v_min, -filt.config.slow_speed), filt.config.slow_speed)
    slow = _oracle_qp([(a, b, c) for a, b, c, _ in filt.slow_constraints], nominal, w, slow_v)
    costs = [o.fun for o in (full, slow) if o is not None]
    if not costs:
        assert not result.feasible
        return
    assert result.feasible
    assert filt.slack(result.v, result.omega) >= -1e-6
    cost = w[0] * (result.v - nominal[0]) ** 2 + w[1] * (result.omega - nominal[1]) ** 2
    assert cost == pytest.approx(min(costs), abs=1e-6)


def test_nominal_inside_is_untouched_and_outside_is_projected():
    filt = _filter(cbf_rate=1.0)
    filt.set_obstacles([(1.0, 0.0, 0.3)])
    filt.build(0.0, 0.0, 0.0)
    away = filt.solve(-0.1, 0.0)
    assert not away.modified and (away.v, away.omega) == (-0.1, 0.0)
    ahead = filt.solve(1.0, 0.0)        # straight at it: h' = -1 < -h = -0.38
    assert ahead.modified and ahead.feasible and filt.slack(ahead.v, ahead.omega) >= -1e-9
    assert ahead.active == 'obstacle 0'


def test_infeasible_brakes_and_turns_away():
    # Inside the inflated disc of an obstacle ahead-left: no input satisfies h' >= k |h|.
    filt = _filter(hold_margin=0.0)
    filt.set_obstacles([(0.3, 0.25, 0.2)])
    h = filt.build(0.0, 0.0, 0.0)
    assert h < 0.0
    result = filt.solve(0.8, 0.0)
    # Issue 22: it used to brake to v = 0 although reversing raises h; now the escape (the
    # max-min LP over the whole box) reverses, and turns right, away from the obstacle.
    assert not result.feasible and result.mode == 'escape' and not result.kept
    assert result.outside == ('obstacle 0',) and result.unsafe_start
    assert result.v < 0.0
    assert result.omega < 0.0          # turns right, away from the obstacle on the left
    a_v, a_w, _, _ = filt.constraints[0]
    assert a_v * result.v + a_w * result.omega > 0.0      # h rises


def _uniform(rng, bound):
    return rng.uniform(-bound, bound) if bound > 0.0 else 0.0


@pytest.mark.parametrize('seed', range(6))
def test_filter_keeps_the_true_state_safe_under_bounded_disturbance_and_noise(seed):
    """Forward invariance (module docstring) under bounded disturbance and odometry error.

    A nominal drives straight into an obstacle and out of the lane; the disturbance and the
    odometry error are drawn inside their declared bounds.
    """
    rng = np.random.default_rng(seed)
    cfg = SafetyConfig(limits=LIMITS, disturbance_bound_v=0.1, disturbance_bound_omega=0.4,
                       odom_error_xy=0.01, odom_error_theta=0.02, sampling_period=0.02,
                       lane_half_width=0.4)
    filt = SafetyFilter(cfg)
    obstacle = (3.0, rng.uniform(-0.2, 0.2), 0.3)
    filt.set_obstacles([obstacle])
    traj = line_reference(0.5, 20.0)
    filt.set_lane(LanePath(traj))
    pose = np.array([0.0, rng.uniform(-0.2, 0.2), rng.uniform(-0.5, 0.5)])
    bias = (_uniform(rng, 0.05), _uniform(rng, 0.2))
    held = None
    worst_gap, worst_lane = math.inf, math.inf
    for k in range(600):
        meas = pose + [_uniform(rng, 0.01 / math.sqrt(2)), _uniform(rng, 0.01 / math.sqrt(2)),
                       _uniform(rng, 0.02)]
        filt.build(*meas, time=0.01 * k)
        nominal = (0.9, 0.8 * math.sin(0.02 * k))       # ignores lane and obstacle
        if held is None or filt.slack(*held) < 0.0 or k % 7 == 0:
            result = filt.solve(*nominal)
            held = (result.v, result.omega)
        for _ in range(4):                              # 4 physics steps of 5 ms per tick
            dv = bias[0] + _uniform(rng, 0.05)
            dw = bias[1] + _uniform(rng, 0.2)
            pose = step_exact(pose, held[0] + dv, held[1] + dw, 0.005)
            gap = math.hypot(pose[0] - obstacle[0], pose[1] - obstacle[1]) - obstacle[2] - 0.2
            worst_gap = min(worst_gap, gap)
            worst_lane = min(worst_lane, 0.4 - abs(pose[1]))
    assert worst_gap >= cfg.safety_margin - 1e-3
    assert worst_lane >= -1e-3


def test_a_solve_result_is_the_dataclass_with_every_field_set():
    """``solve``'s results set every field of :class:`FilterResult` (not through __init__).

    Oracle: the dataclass's own constructor on the same values, and its field list. Catches
    a field of FilterResult left out of the filter's fast construction (it would be missing,
    or its class default instead of the value), and a result that is not the frozen dataclass.
    """
    filt = SafetyFilter(SafetyConfig())
    filt.set_obstacles([(0.6, 0.0, 0.2)])
    filt.set_lane(LanePath(line_reference(0.5, 10.0)))
    filt.build(0.0, 0.0, 0.0)
    for nominal in ((0.0, 0.0), (1.0, 0.0), (0.5, 2.0)):
        result = filt.solve(*nominal)
        assert type(result) is FilterResult
        assert set(vars(result)) == set(f.name for f in dataclasses.fields(FilterResult))
        assert result == FilterResult(*dataclasses.astuple(result))
        assert result.min_h == filt.min_h and result.kept == (not filt.outside)
        with pytest.raises(dataclasses.FrozenInstanceError):
            result.v = 0.0                                        # type: ignore[misc]
