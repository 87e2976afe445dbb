"""Issue 22: the kept set of the safety filter, its escape LP, and its start-up refusal.

The closed loops here are the filter alone against an adversary, with the exact unicycle arc
(:func:`wmr_common.unicycle.step_exact`) as the plant and 4 physics steps of 5 ms per 20 ms
tick (the declared ``T``): per physics step the disturbance corner ``(+-dbar_v, +-dbar_w)``
that makes the smallest *true* barrier lowest after the step, none at rest (assumption A2),
and per tick an odometry error on the boundary of its declared bound. The oracles are the
true geometry (robot disc against the obstacle, centre against the lane circle or line),
computed here, not by the filter.
"""

import copy
import math

import numpy as np
import pytest

from wmr_common.lane import LanePath
from wmr_common.references import line_reference
from wmr_common.unicycle import ActuatorLimits, step_exact, TimedTrajectory
from wmr_safety.escape import max_min_lp
from wmr_safety.safety import FilterResult, SafetyConfig, SafetyFilter

BENCH_BOUNDS = {'disturbance_bound_v': 0.1, 'disturbance_bound_omega': 0.6,
                'odom_error_xy': 0.01, 'odom_error_theta': 0.02}
PHYSICS = 4
DT = 0.005


def _obstacle_gap(obstacle, cfg):
    """Return the true clearance of the robot disc beyond eps_s [m] (>= 0: guaranteed)."""
    def gap(pose):
        return (math.hypot(pose[0] - obstacle[0], pose[1] - obstacle[1]) - obstacle[2]
                - cfg.robot_radius - cfg.safety_margin)
    return gap


def _physics(cmd, pose, barriers, dbar, adversary, rng):
    """PHYSICS steps under the held command; returns (poses, worst true barrier)."""
    poses, worst = [], math.inf
    for _ in range(PHYSICS):
        if cmd[0] == 0.0 and cmd[1] == 0.0:
            corners = [(0.0, 0.0)]                           # A2: no disturbance at rest
        elif adversary:
            corners = [(sv * dbar[0], sw * dbar[1]) for sv in (-1, 1) for sw in (-1, 1)]
        else:
            corners = [(rng.uniform(-dbar[0], dbar[0]), rng.uniform(-dbar[1], dbar[1]))]
        after = [step_exact(pose, cmd[0] + d0, cmd[1] + d1, DT) for d0, d1 in corners]
        pose = min(after, key=lambda p: min(b(p) for b in barriers))
        worst = min(worst, min(b(pose) for b in barriers))
        poses.append(pose)
    return poses, worst


def _run(filt, pose, nominal, barriers, ticks, rng, time0=0.0, adversary=True,
         odometry='lookahead'):
    """Run the closed loop of the module docstring: (worst true h, results, poses, filter).

    The odometry adversary: of 8 errors on the boundary of the declared bound (4 position
    directions x +-e_theta), the one whose filtered command leads to the lowest true barrier
    after the tick (what-if copies of the filter), then that copy goes on.
    """
    cfg = filt.config
    dbar = (cfg.disturbance_bound_v, cfg.disturbance_bound_omega)
    pose = np.array(pose, dtype=float)
    worst = min(b(pose) for b in barriers)
    results, poses = [], [pose.copy()]
    errors = [(cfg.odom_error_xy * math.cos(a), cfg.odom_error_xy * math.sin(a), sth)
              for a in np.linspace(-math.pi, math.pi, 4, endpoint=False)
              for sth in (-cfg.odom_error_theta, cfg.odom_error_theta)]
    for k in range(ticks):
        t = time0 + k * PHYSICS * DT
        best = None
        for err in (errors if adversary else [errors[int(rng.integers(len(errors)))]]):
            what_if = filt.fork() if hasattr(filt, 'fork') else copy.copy(filt)
            what_if.build(*(pose + err), time=t)
            res = what_if.solve(*nominal(t, pose + err))
            after, low = _physics((res.v, res.omega), pose, barriers, dbar, adversary, rng)
            # 'lookahead': the lowest true barrier after the tick, and within 0.1 mm of it the
            # error that shows the filter the lowest barrier; 'pessimistic': that one only
            # (it keeps a fallback going longest).
            key = (round(low, 4), what_if.min_h) if odometry == 'lookahead' else what_if.min_h
            if best is None or key < best[0]:
                best = (key, what_if, res, after, low)
        _, filt, res, after, low = best
        results.append(res)
        worst = min(worst, low)
        poses.extend(after)
        pose = after[-1]
    return worst, results, np.array(poses), filt


def test_late_small_obstacle_at_speed_is_kept():
    """Issue 22, case 4a: R = 0.05 appearing 13 cm ahead at 0.9 m/s, default parameters.

    h - e_h = 5.6 mm > 0, so the state is in the kept set: the old filter found the QP
    infeasible on every tick and ended 250 mm inside the obstacle; now the slow box's margins
    certify a reversing input and the true clearance never drops below eps_s.
    """
    cfg = SafetyConfig()
    e_h = cfg.odom_error_xy + cfg.look_ahead * cfg.odom_error_theta
    inflated = 0.05 + cfg.robot_radius + cfg.safety_margin + cfg.look_ahead
    obstacle = (cfg.look_ahead + inflated + e_h + 0.0056, 0.0, 0.05)
    assert obstacle[0] - obstacle[2] - cfg.robot_radius == pytest.approx(0.131, abs=1e-3)
    for seed in range(2):
        filt = SafetyFilter(cfg)
        filt.set_obstacles([obstacle])
        worst, results, _, _ = _run(filt, (0.0, 0.0, 0.0), lambda t, m: (0.9, 0.0),
                                    [_obstacle_gap(obstacle, cfg)], 150,
                                    np.random.default_rng(seed))
        assert results[0].kept and not results[0].announced_too_late
        assert all(r.feasible for r in results)
        assert results[0].mode == 'slow' and results[0].v < 0.0     # backs off
        assert worst >= -1e-9, seed


def test_head_on_with_the_benchmark_bounds_is_kept():
    """Issue 22, case 4c: head-on, R = 0.05, bench_safety's bounds (was -270 mm)."""
    cfg = SafetyConfig(**BENCH_BOUNDS)
    e_h = cfg.odom_error_xy + cfg.look_ahead * cfg.odom_error_theta
    inflated = 0.05 + cfg.robot_radius + cfg.safety_margin + cfg.look_ahead
    for gap in (0.0005, 0.01):
        # True h = 2 e_h + gap, so every measured pose has h - e_h >= gap > 0: in K.
        obstacle = (cfg.look_ahead + inflated + 2.0 * e_h + gap, 0.003, 0.05)
        filt = SafetyFilter(cfg)
        filt.set_obstacles([obstacle])
        worst, results, _, _ = _run(filt, (0.0, 0.0, 0.0), lambda t, m: (1.0, 0.3),
                                    [_obstacle_gap(obstacle, cfg)], 150,
                                    np.random.default_rng(7))
        assert results[0].kept
        # Measured outside (true state within e_h of the boundary) it escapes under (S0);
        # measured inside it never needs more than the QPs or the stop.
        assert all(r.mode in ('nominal', 'qp', 'slow', 'stop') for r in results if r.kept)
        assert all(r.mode != 'best effort' for r in results)
        assert worst >= -1e-9, gap


def _bend(radius, speed, duration):
    """Return a left circular arc from the origin heading +x: (trajectory, centre)."""
    n = int(round(duration / 0.1))
    t = np.linspace(0.0, n * 0.1, n + 1)
    traj = TimedTrajectory.from_rollout(t, [0.0, 0.0, 0.0],
                                        np.tile([speed, speed / radius], (n, 1)))
    return traj, (0.0, radius)


def test_bend_heading_straight_out_stays_in_the_lane():
    """Issue 22, case 4b: a 0.6 m bend, the robot heading straight out (was 189 mm out).

    At the edge of the kept set (true ``h = 2 e_h + 1 mm``), heading radially out of the
    outer edge or into the inner one, the nominal driving on at v_max.
    """
    cfg = SafetyConfig()
    radius, speed = 0.6, 0.5
    e_h = cfg.odom_error_xy + cfg.look_ahead * cfg.odom_error_theta
    h0 = cfg.lane_half_width - cfg.look_ahead
    traj, (cx, cy) = _bend(radius, speed, 6.0)

    def lane(pose):
        # The polyline's chords sag 3e-5 m inside the circle: allowed as 1e-4 below.
        return cfg.lane_half_width - abs(math.hypot(pose[0] - cx, pose[1] - cy) - radius)
    for phi, side in ((0.8, 1.0), (1.6, 1.0), (2.4, -1.0), (1.2, -1.0)):
        filt = SafetyFilter(cfg)
        filt.set_lane(LanePath(traj), 1.0 / radius)
        r_q = radius + side * (h0 - 2.0 * e_h - 0.001)
        r_p = r_q - side * cfg.look_ahead
        px, py = cx + r_p * math.sin(phi), cy - r_p * math.cos(phi)
        heading = phi - 0.5 * math.pi if side > 0 else phi + 0.5 * math.pi
        worst, results, _, _ = _run(filt, (px, py, heading), lambda t, m: (1.0, 0.0), [lane],
                                    100, np.random.default_rng(0), time0=phi * radius / speed)
        assert results[0].kept and results[0].feasible and results[0].v < 0.0   # backs in
        assert all(r.feasible for r in results if r.kept)
        assert worst >= -1e-4, (phi, side)


def test_straight_line_heading_out_at_the_edge_stays_in_the_lane():
    cfg = SafetyConfig(**BENCH_BOUNDS)
    traj = line_reference(0.5, 20.0)
    e_h = cfg.odom_error_xy + cfg.look_ahead * cfg.odom_error_theta
    h0 = cfg.lane_half_width - cfg.look_ahead
    for heading in (0.3, 0.9, 1.5707):
        filt = SafetyFilter(cfg)
        filt.set_lane(LanePath(traj))
        y = h0 - e_h - 0.001 - cfg.look_ahead * math.sin(heading)     # q just inside K
        worst, results, _, _ = _run(filt, (2.0, y, heading), lambda t, m: (1.0, 1.5),
                                    [lambda p: cfg.lane_half_width - abs(p[1])], 120,
                                    np.random.default_rng(3), time0=4.0)
        assert results[0].kept
        assert worst >= -1e-9, heading


def test_announced_too_late_is_reported_and_the_escape_never_loses_ground():
    # The obstacle appears with the robot already outside its kept set: the filter says so,
    # escapes (reverses) under (S0), and the true barrier of the look-ahead point never falls
    # below where it started; the robot's clearance comes back.
    cfg = SafetyConfig(**BENCH_BOUNDS)
    inflated = 0.05 + cfg.robot_radius + cfg.safety_margin + cfg.look_ahead
    obstacle = (cfg.look_ahead + inflated - 0.03, 0.01, 0.05)
    filt = SafetyFilter(cfg)
    filt.set_lane(LanePath(line_reference(0.5, 20.0)))
    filt.build(0.0, 0.0, 0.0, 0.0)
    filt.set_obstacles([obstacle])

    def h_q(pose):
        qx = pose[0] + cfg.look_ahead * math.cos(pose[2])
        qy = pose[1] + cfg.look_ahead * math.sin(pose[2])
        return math.hypot(qx - obstacle[0], qy - obstacle[1]) - inflated
    start = h_q((0.0, 0.0, 0.0))
    assert start < 0.0
    worst, results, poses, filt = _run(filt, (0.0, 0.0, 0.0), lambda t, m: (1.0, 0.0), [h_q],
                                       150, np.random.default_rng(0))
    first = results[0]
    assert first.announced_too_late == ('obstacle 0',) and not first.unsafe_start
    assert not first.kept and first.mode == 'escape' and first.v < 0.0
    assert worst >= start - 1e-9
    assert _obstacle_gap(obstacle, cfg)(poses[-1]) > 0.0          # recovered
    assert filt.stats.announced_too_late == 1 and filt.stats.escapes >= 1


def test_unsafe_start_is_reported():
    cfg = SafetyConfig()
    filt = SafetyFilter(cfg)
    filt.set_lane(LanePath(line_reference(0.5, 20.0)))
    filt.build(1.0, 0.5, 0.0, 2.0)                    # 0.5 m left of the line: outside
    result = filt.solve(0.5, 0.0)
    assert result.unsafe_start and not result.kept and result.outside == ('lane left',)
    assert filt.stats.unsafe_starts == 1
    filt.set_lane(LanePath(line_reference(0.5, 20.0)))
    filt.build(1.0, 0.0, 0.0, 2.0)
    assert not filt.solve(0.5, 0.0).unsafe_start


def _escape_signs(hysteresis, seed):
    cfg = SafetyConfig(**BENCH_BOUNDS, escape_hysteresis=hysteresis)
    inflated = 0.05 + cfg.robot_radius + cfg.safety_margin + cfg.look_ahead
    obstacle = (cfg.look_ahead + inflated - 0.02, 0.0, 0.05)     # dead ahead, inside
    filt = SafetyFilter(cfg)
    filt.set_obstacles([obstacle])
    rng = np.random.default_rng(seed)
    signs = []
    for k in range(100):                  # the robot held still: only the odometry moves
        angle = rng.uniform(-math.pi, math.pi)
        r = cfg.odom_error_xy * rng.uniform(0.0, 1.0)
        filt.build(r * math.cos(angle), r * math.sin(angle),
                   rng.uniform(-cfg.odom_error_theta, cfg.odom_error_theta), 0.01 * k)
        res = filt.solve(1.0, 0.0)
        assert res.mode == 'escape'
        signs.append(math.copysign(1.0, res.omega) if res.omega != 0.0 else 0.0)
    return signs, filt.stats.sign_flips


def test_escape_holds_its_turn_direction_under_odometry_noise():
    flips_without = 0
    for seed in range(3):
        signs, flips = _escape_signs(0.02, seed)
        assert flips == 0
        assert all(s == signs[0] for s in signs if s != 0.0)
        # The same noise without the held direction (hysteresis off by forgetting it) flips:
        # the test can fail.
        cfg = SafetyConfig(**BENCH_BOUNDS)
        filt = SafetyFilter(cfg)
        inflated = 0.05 + cfg.robot_radius + cfg.safety_margin + cfg.look_ahead
        filt.set_obstacles([(cfg.look_ahead + inflated - 0.02, 0.0, 0.05)])
        rng = np.random.default_rng(seed)
        prev = 0.0
        for k in range(100):
            angle = rng.uniform(-math.pi, math.pi)
            r = cfg.odom_error_xy * rng.uniform(0.0, 1.0)
            filt.build(r * math.cos(angle), r * math.sin(angle),
                       rng.uniform(-cfg.odom_error_theta, cfg.odom_error_theta), 0.01 * k)
            filt._escape = None
            w = filt.solve(1.0, 0.0).omega
            flips_without += int(prev * w < 0.0)
            prev = w if w != 0.0 else prev
    assert flips_without > 0


def test_stop_when_nothing_else_is_certified():
    # Obstacles just ahead and just behind, both in K: no moving input satisfies (S) on either
    # box; the exact stop keeps both (A2), is reported, and passes the held-command check.
    cfg = SafetyConfig(**BENCH_BOUNDS, lane_half_width=0.0)
    e_h = cfg.odom_error_xy + cfg.look_ahead * cfg.odom_error_theta
    inflated = 0.1 + cfg.robot_radius + cfg.safety_margin + cfg.look_ahead
    filt = SafetyFilter(cfg)
    filt.set_obstacles([(cfg.look_ahead + inflated + e_h + 0.001, 0.0, 0.1),
                        (cfg.look_ahead - inflated - e_h - 0.001, 0.0, 0.1)])
    filt.build(0.0, 0.0, 0.0, 1.0)
    result = filt.solve(0.8, 0.5)
    assert result.kept and not result.feasible and result.mode == 'stop'
    assert (result.v, result.omega) == (0.0, 0.0)
    assert filt.slack(0.0, 0.0) >= 0.0 and filt.slack(0.01, 0.0) < 0.0
    filt.build(0.0, 0.0, 0.0, 1.5)
    filt.solve(0.8, 0.5)
    filt.set_obstacles([])
    filt.build(0.0, 0.0, 0.0, 2.25)
    assert filt.solve(0.8, 0.5).feasible
    st = filt.stats
    assert st.infeasible == 2 and st.stops == 2
    assert st.infeasible_time == pytest.approx(1.25) and st.infeasible_since is None
    assert st.longest_infeasible == pytest.approx(1.25)
    with_rest = SafetyFilter(SafetyConfig(**BENCH_BOUNDS, lane_half_width=0.0,
                                          disturbance_at_rest=True))
    with_rest.set_obstacles(filt_obstacles := [(cfg.look_ahead + inflated + e_h + 0.001, 0.0,
                                                0.1)])
    assert filt_obstacles
    with_rest.build(0.0, 0.0, 0.0)
    assert with_rest.slack(0.0, 0.0) < 0.0          # the stop is not safe with A2 dropped


@pytest.mark.parametrize('seed', range(40))
def test_max_min_lp_against_a_grid(seed):
    """The exact 2-D LP against brute force over a 401 x 401 grid of the box."""
    rng = np.random.default_rng(seed)
    v_range, w_range = (-0.2, 1.0), (-1.5, 1.5)
    objective = []
    for _ in range(int(rng.integers(1, 5))):
        a = rng.normal(size=2)
        a /= np.linalg.norm(a)
        objective.append((float(a[0]), float(a[1]), float(rng.normal(scale=0.5))))
    hard = [(float(rng.normal()), float(rng.normal()), float(rng.normal(scale=0.3) - 0.5))
            for _ in range(int(rng.integers(0, 3)))]
    signs = None if seed % 3 else (float(rng.choice([-1.0, 0.0, 1.0])), 1.0)
    sol = max_min_lp(objective, hard, v_range, w_range, signs)
    vs = np.linspace(*v_range, 401)
    ws = np.linspace(*w_range, 401)
    V, W = np.meshgrid(vs, ws)
    ok = np.ones_like(V, dtype=bool)
    for a0, a1, b in hard:
        ok &= a0 * V + a1 * W >= b
    if signs is not None:
        ok &= signs[0] * V >= 0.0
        ok &= signs[1] * W >= 0.0
    g = np.min([o0 * V + o1 * W - c for o0, o1, c in objective], axis=0)
    if sol is None:
        assert not ok.any()
        return
    value, v, w = sol
    assert v_range[0] - 1e-9 <= v <= v_range[1] + 1e-9 and w_range[0] - 1e-9 <= w <= w_range[1]
    assert all(a0 * v + a1 * w >= b - 1e-7 for a0, a1, b in hard)
    assert value == pytest.approx(min(o0 * v + o1 * w - c for o0, o1, c in objective))
    if ok.any():
        assert value >= g[ok].max() - 1e-9              # no grid point is better
        # ... and the grid comes within one cell of it where the polygon is not thin
        step = max(vs[1] - vs[0], ws[1] - ws[0])
        if ok.sum() > 50:
            assert value <= g[ok].max() + 2.0 * step


@pytest.mark.parametrize('changes, words', [
    ({'cbf_rate': 60.0}, 'cbf_rate * sampling_period'),
    ({'lane_half_width': 0.055}, 'lane_half_width'),
    ({'lane_half_width': 0.058, 'disturbance_bound_omega': 0.6}, 'too narrow'),
    ({'disturbance_at_rest': True, 'disturbance_bound_v': 0.2}, 'disturbance_bound_v'),
])
def test_bounds_without_a_kept_set_are_refused(changes, words):
    with pytest.raises(ValueError, match='no kept set') as info:
        SafetyConfig(**changes)
    assert words in str(info.value) and '\n' not in str(info.value)


def test_declared_bounds_in_use_are_accepted():
    SafetyConfig()
    SafetyConfig(**BENCH_BOUNDS)
    SafetyConfig(lane_half_width=0.0)                   # no lane barrier
    SafetyConfig(disturbance_at_rest=True)
    SafetyConfig(limits=ActuatorLimits(0.0, 1.0, -1.5, 1.5))    # no reversing: the stop


def test_filter_result_stays_backward_compatible():
    old = FilterResult(0.1, 0.2, True, False, 0.3)
    assert old.active == '' and old.mode == 'nominal' and old.kept
    assert not old.unsafe_start and old.announced_too_late == ()


def test_no_stop_when_a_moving_obstacle_comes_at_the_robot():
    # The stop's invariance (case 2 of docs/safety.md) needs the world at rest: with the
    # obstacle behind coming at the robot, u = 0 breaks its barrier, so the filter takes the
    # best effort, and in closed loop (exact unicycle, true obstacle motion) the robot gets
    # out between the two (least gap 13 mm); stopping, as before, the obstacle behind walks
    # into it (gap -0.134 m).
    cfg = SafetyConfig(**BENCH_BOUNDS, lane_half_width=0.0)
    e_h = cfg.odom_error_xy + cfg.look_ahead * cfg.odom_error_theta
    inflated = 0.1 + cfg.robot_radius + cfg.safety_margin + cfg.look_ahead
    ahead = (cfg.look_ahead + inflated + e_h + 0.001, 0.0, 0.1)
    behind = (cfg.look_ahead - inflated - e_h - 0.15, 0.0, 0.1, 0.1, 0.0)
    filt = SafetyFilter(cfg)
    filt.set_obstacles([ahead, behind])
    pose = np.zeros(3)
    gaps, modes = [], []
    for k in range(300):
        t = 0.01 * k
        filt.build(*pose, t)
        result = filt.solve(0.8, 0.0)
        modes.append(result.mode)
        pose = np.asarray(step_exact(pose, result.v, result.omega, 0.01))
        for x, y, radius, *vel in (ahead, behind):
            cx = x + (vel[0] * (t + 0.01) if vel else 0.0)
            gaps.append(math.hypot(pose[0] - cx, pose[1] - y) - radius - cfg.robot_radius)
    assert 'best effort' in modes, sorted(set(modes))
    assert min(gaps) > 0.0, f'contact: gap {min(gaps):.3f} m'


def test_best_effort_puts_the_obstacles_before_the_lane():
    # A collision is worse than a lane exit: with no input satisfying (S) and an obstacle
    # crossing at 0.2 m/s into the robot (a static one ahead), the best effort is the max-min of
    # the obstacle rows alone. Oracle: a 301 x 301 grid of the box, the obstacle rows' least
    # normalised slack at each point; the filter's command reaches the grid's best (the exact
    # LP is at least as good). The max-min over every row, lane included, as before, gave up
    # to 0.92 m/s less at some tick. In closed loop the robot keeps clear of both.
    cfg = SafetyConfig(**BENCH_BOUNDS)
    lim = cfg.limits
    filt = SafetyFilter(cfg)
    filt.set_lane(LanePath(line_reference(0.5, 20.0)))
    obstacles = [(1.6, 0.0, 0.15), (1.3, -0.8, 0.15, 0.0, 0.2)]
    filt.set_obstacles(obstacles)
    grid_v, grid_w = np.meshgrid(np.linspace(lim.v_min, lim.v_max, 301),
                                 np.linspace(lim.omega_min, lim.omega_max, 301))
    pose, efforts, gaps = np.array([1.0, 0.0, 0.0]), 0, []
    for k in range(400):
        t = 0.01 * k
        filt.build(*pose, t)
        result = filt.solve(0.5, 0.0)
        if result.mode == 'best effort':
            efforts += 1
            rows = [r for r in filt.constraints if not r[3].startswith('lane')]
            got = min((a_v * result.v + a_w * result.omega - b) / math.hypot(a_v, a_w)
                      for a_v, a_w, b, _ in rows)
            best = np.min([(a_v * grid_v + a_w * grid_w - b) / math.hypot(a_v, a_w)
                           for a_v, a_w, b, _ in rows], axis=0).max()
            assert got >= best - 1e-9, (t, got, best)
        pose = np.asarray(step_exact(pose, result.v, result.omega, 0.01))
        for x, y, radius, *vel in obstacles:
            cy = y + (vel[1] * (t + 0.01) if vel else 0.0)
            gaps.append(math.hypot(pose[0] - x, pose[1] - cy) - radius - cfg.robot_radius)
    assert efforts >= 20, efforts
    assert min(gaps) > 0.0, f'contact: gap {min(gaps):.3f} m'
