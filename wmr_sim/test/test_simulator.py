"""Tests of the simulator core: exact physics, eq. (6) limits, zero-order hold, noise."""

import math

from hypothesis import given, strategies as st
import numpy as np
import pytest

from wmr_common.unicycle import ActuatorLimits, CircleObstacle, step_exact
from wmr_sim.simulator import CommandStatus, Simulator, SimulatorConfig

LIMITS = ActuatorLimits(v_min=-0.2, v_max=1.0, omega_min=-1.5, omega_max=1.5)


def _rk4(state, controls, durations, h=1e-3):
    """Independent oracle: classical RK4 on eq. (1) with piecewise-constant controls.

    Each piece (v, omega) is held for its duration, integrated with steps of at most ``h``.
    """
    def f(z, v, w):
        return np.array([v * math.cos(z[2]), v * math.sin(z[2]), w])

    z = np.array(state, dtype=float)
    for (v, w), duration in zip(controls, durations):
        n = max(1, math.ceil(duration / h))
        dt = duration / n
        for _ in range(n):
            k1 = f(z, v, w)
            k2 = f(z + 0.5 * dt * k1, v, w)
            k3 = f(z + 0.5 * dt * k2, v, w)
            k4 = f(z + dt * k3, v, w)
            z = z + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return z


def _sim(**kwargs):
    obstacles = kwargs.pop('obstacles', ())
    kwargs.setdefault('limits', LIMITS)
    return Simulator(SimulatorConfig(**kwargs), obstacles)


# -- physics -------------------------------------------------------------------------------

@pytest.mark.parametrize('v, w', [(0.5, 0.0), (0.8, 1.2), (-0.2, -1.5), (1.0, 1e-9), (0.0, 0.7)])
def test_constant_command_matches_fine_rk4(v, w):
    sim = _sim(initial_state=(0.3, -0.1, 0.4))
    sim.set_command(v, w)
    sim.advance(400)                      # 2 s at dt = 5 ms
    expected = _rk4((0.3, -0.1, 0.4), [(v, w)], [2.0])
    assert np.allclose(sim.state, expected, atol=1e-9), (v, w, sim.state - expected)
    assert sim.time == pytest.approx(2.0)


def test_piecewise_commands_match_rk4_and_hold_between_commands():
    """A command takes effect at the next step and is held until the next command."""
    sim = _sim()
    pieces = [((0.6, 0.5), 130), ((1.0, -1.0), 57), ((-0.1, 1.4), 200), ((0.0, 0.0), 20)]
    for (v, w), steps in pieces:
        assert sim.set_command(v, w) is CommandStatus.ACCEPTED
        sim.advance(steps)
        assert sim.applied == (v, w)
    expected = _rk4((0, 0, 0), [p[0] for p in pieces], [p[1] * sim.dt for p in pieces])
    assert np.allclose(sim.state, expected, atol=1e-9)


@given(v=st.floats(-5, 5), w=st.floats(-5, 5), x=st.floats(-10, 10), th=st.floats(-4, 4),
       n=st.integers(1, 50))
def test_saturation_onto_eq6_and_exact_arc(v, w, x, th, n):
    sim = _sim(initial_state=(x, 0.0, th))
    status = sim.set_command(v, w)
    sim.advance(n)
    u = np.clip([v, w], LIMITS.lower, LIMITS.upper)
    assert sim.applied == tuple(u)
    assert LIMITS.contains(sim.applied)
    assert status is (CommandStatus.ACCEPTED if np.allclose(u, [v, w], atol=0, rtol=0)
                      else CommandStatus.SATURATED)
    assert sim.command == (v, w)          # what was asked is kept; the clip is at the robot
    assert np.allclose(sim.state, step_exact([x, 0.0, th], u[0], u[1], n * sim.dt), atol=1e-9)


def test_acceleration_limits_ramp_and_stay_in_box():
    a_v, a_w = 2.0, 5.0
    sim = _sim(accel_v_max=a_v, accel_omega_max=a_w)
    sim.set_command(3.0, -4.0)            # clipped to (1.0, -1.5), reached by ramps
    applied = []
    for _ in range(200):
        sim.step()
        applied.append(sim.applied)
    applied = np.array(applied)
    dv = np.diff(np.vstack([[0.0, 0.0], applied]), axis=0)
    assert np.all(np.abs(dv[:, 0]) <= a_v * sim.dt + 1e-12)
    assert np.all(np.abs(dv[:, 1]) <= a_w * sim.dt + 1e-12)
    assert np.all(applied >= LIMITS.lower) and np.all(applied <= LIMITS.upper)
    # 1.0 m/s at 2 m/s^2 takes 0.5 s = 100 steps; 1.5 rad/s at 5 rad/s^2 takes 60 steps.
    assert np.allclose(applied[99], [1.0, -1.5]) and applied[98, 0] < 1.0
    assert applied[59, 1] == pytest.approx(-1.5) and applied[58, 1] > -1.5
    # The ramp is integrated exactly step by step (piecewise constant on each step).
    expected = _rk4((0, 0, 0), applied, [sim.dt] * len(applied))
    assert np.allclose(sim.state, expected, atol=1e-9)
    # Braking is rate limited too.
    sim.set_command(0.0, 0.0)
    sim.step()
    assert sim.applied == pytest.approx((1.0 - a_v * sim.dt, -1.5 + a_w * sim.dt))


# -- zero-order hold, bad input, timeout -----------------------------------------------------

@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_non_finite_command_is_rejected_and_last_good_kept(bad):
    sim = _sim()
    sim.set_command(0.5, 0.2)
    sim.advance(3)
    assert sim.set_command(bad, 0.1) is CommandStatus.REJECTED
    assert sim.set_command(0.1, bad) is CommandStatus.REJECTED
    sim.advance(7)
    assert sim.command == (0.5, 0.2) and sim.applied == (0.5, 0.2)
    assert np.allclose(sim.state, step_exact([0, 0, 0], 0.5, 0.2, 10 * sim.dt), atol=1e-12)
    assert np.all(np.isfinite(sim.state))


def test_command_held_indefinitely_without_timeout():
    sim = _sim()
    sim.set_command(0.4, 0.0)
    sim.advance(4000)                     # 20 s, no new command
    assert sim.applied == (0.4, 0.0) and not sim.timed_out
    assert sim.state[0] == pytest.approx(8.0)


def test_timeout_stops_after_exactly_the_timeout_and_next_command_resumes():
    sim = _sim(command_timeout=0.1)      # 20 steps of 5 ms
    sim.advance(5)                        # no command yet: nothing to time out
    assert not sim.timed_out
    sim.set_command(0.5, 0.0)
    results = [sim.step() for _ in range(25)]
    fired = [k for k, r in enumerate(results) if r.timed_out]
    assert fired == [20]                  # reported once, at the step 0.1 s after the command
    assert sim.timed_out and sim.applied == (0.0, 0.0)
    assert sim.state[0] == pytest.approx(0.5 * 20 * sim.dt)
    # A rejected command does not refresh the timeout; a good one does.
    assert sim.set_command(math.nan, 0.0) is CommandStatus.REJECTED
    sim.step()
    assert sim.timed_out and sim.applied == (0.0, 0.0)
    sim.set_command(0.2, 0.0)
    sim.step()
    assert not sim.timed_out and sim.applied == (0.2, 0.0)


def test_reset_restores_initial_pose_and_keeps_time():
    sim = _sim(initial_state=(1.0, 2.0, 0.5), obstacles=[[1.5, 2.0, 0.2]])
    sim.set_command(0.5, 1.0)
    sim.advance(100)
    assert sim.collision_count >= 1
    sim.reset()
    assert np.array_equal(sim.state, [1.0, 2.0, 0.5])
    assert sim.command == (0.0, 0.0) and sim.applied == (0.0, 0.0)
    assert sim.collision_count == 0 and sim.steps == 100 and sim.obstacles
    sim.advance(10)
    assert np.array_equal(sim.state, [1.0, 2.0, 0.5])


# -- noise and disturbance -------------------------------------------------------------------

def _odometry_run(seed, steps=300, **kwargs):
    sim = _sim(seed=seed, **kwargs)
    sim.set_command(0.7, 0.3)
    out = []
    for _ in range(steps):
        sim.step()
        pose, twist = sim.odometry()
        out.append(np.concatenate([pose, twist, sim.state]))
    return np.array(out)


NOISY = dict(noise_std_xy=0.01, noise_std_theta=0.02, noise_std_v=0.03, noise_std_omega=0.04,
             disturbance_std_v=0.05, disturbance_std_omega=0.1, disturbance_bias_v=0.01)


def test_seeded_noise_is_reproducible_and_seed_dependent():
    a = _odometry_run(7, **NOISY)
    b = _odometry_run(7, **NOISY)
    c = _odometry_run(8, **NOISY)
    assert np.array_equal(a, b)
    assert not np.allclose(a[:, :5], c[:, :5])      # odometry noise differs
    assert not np.allclose(a[:, 5:], c[:, 5:])      # the disturbed true path differs


def test_noise_off_by_default_and_reset_replays_the_streams():
    clean = _odometry_run(0)
    assert np.array_equal(clean[:, :3], clean[:, 5:])          # odometry pose == truth
    assert np.all(clean[:, 3:5] == [0.7, 0.3])
    sim = _sim(seed=3, **NOISY)
    first = []
    for _ in range(2):
        sim.set_command(0.7, 0.3)
        run = []
        for _ in range(50):
            sim.step()
            run.append(np.concatenate(sim.odometry()))
        first.append(np.array(run))
        sim.reset()
    assert np.array_equal(first[0], first[1])
    unseeded = _sim(seed=None, noise_std_xy=0.01)
    unseeded.set_command(0.5, 0.0)
    unseeded.advance(3)
    r1 = np.concatenate(unseeded.odometry())
    unseeded.reset()
    unseeded.set_command(0.5, 0.0)
    unseeded.advance(3)
    assert np.array_equal(r1, np.concatenate(unseeded.odometry()))


def test_noise_and_disturbance_statistics():
    sim = _sim(seed=11, noise_std_xy=0.02, noise_std_theta=0.01, noise_std_v=0.05,
               noise_std_omega=0.03, disturbance_std_v=0.1, disturbance_bias_omega=0.2)
    sim.set_command(0.5, 0.0)
    samples, velocity = [], []
    for _ in range(20000):
        sim.step()
        pose, twist = sim.odometry()
        samples.append(np.concatenate([pose - sim.state, twist - sim.applied]))
        velocity.append(np.array(sim.velocity) - sim.applied)
    err = np.array(samples)
    assert np.allclose(err.std(axis=0), [0.02, 0.02, 0.01, 0.05, 0.03], rtol=0.05)
    assert np.allclose(err.mean(axis=0), 0.0, atol=3e-3)
    d = np.array(velocity)
    assert d[:, 0].std() == pytest.approx(0.1, rel=0.05) and abs(d[:, 0].mean()) < 3e-3
    assert np.allclose(d[:, 1], 0.2)                         # bias only, exactly
    assert sim.applied == (0.5, 0.0)                         # odometry twist base: no disturbance


# -- collisions ------------------------------------------------------------------------------

def test_collision_counts_onsets_not_steps_in_contact():
    obstacle = CircleObstacle(2.0, 0.0, 0.5)
    sim = _sim(robot_radius=0.2, obstacles=[obstacle])
    sim.set_command(1.0, 0.0)
    onsets = []
    for _ in range(800):                  # 4 m: through the obstacle and out again
        for c in sim.step().collisions:
            onsets.append(c)
    assert sim.collision_count == 1 and len(onsets) == 1
    c = onsets[0]
    assert c.obstacle == obstacle and c.depth > 0.0
    # Onset at the first step with |p - c| < R + r, i.e. x > 2 - 0.7 = 1.3 m.
    assert 1.3 < c.position[0] <= 1.3 + 1.0 * sim.dt + 1e-12
    assert c.time == pytest.approx(c.position[0] / 1.0, abs=1e-9)
    assert not sim.contacts
    sim.set_command(-0.2, 0.0)            # back in: a second onset
    sim.advance(8 * 200)                 # x: 4.0 -> 2.4 m, into the disc again
    assert sim.collision_count == 2


def test_collision_edge_cases():
    # Exactly touching (gap 0) is not a collision; every obstacle onset counts.
    touching = _sim(robot_radius=0.25, obstacles=[[1.0, 0.0, 0.75]])
    touching.advance(5)
    assert touching.collision_count == 0 and touching.gaps()[0] == 0.0
    pair = _sim(robot_radius=0.1, obstacles=[[1.0, 0.0, 0.3], [1.5, 0.0, 0.3]])
    pair.set_command(1.0, 0.0)
    pair.advance(400)
    assert pair.collision_count == 2
    # Starting inside an obstacle counts once; re-sending the same set does not recount.
    inside = _sim(obstacles=[[0.0, 0.0, 1.0]])
    inside.advance(3)
    assert inside.collision_count == 1
    inside.set_obstacles([CircleObstacle(0.0, 0.0, 1.0)])
    inside.advance(3)
    assert inside.collision_count == 1
    inside.set_obstacles(np.array([[0.0, 0.0, 1.0], [0.2, 0.0, 0.1]]))
    inside.advance(1)
    assert inside.collision_count == 2
    inside.set_obstacles([])
    inside.advance(1)
    assert not inside.contacts and inside.collision_count == 2


def test_collision_fast_path_equals_the_array_check():
    """The plain-float pre-screen never changes a contact: random walks among moving discs."""
    rng = np.random.default_rng(14)
    for trial in range(20):
        rows = np.column_stack([rng.uniform(-1.5, 1.5, (4, 2)), rng.uniform(0.1, 0.6, 4)])
        vel = rng.uniform(-0.5, 0.5, (4, 2)) * (trial % 2)
        sim = _sim(robot_radius=0.2, obstacles=rows, seed=trial, disturbance_std_omega=2.0,
                   disturbance_at_rest=True)
        sim.set_obstacles(rows, velocities=vel, time=0.0)
        contacts, onsets, expected = set(), 0, 0
        for k in range(600):
            if k % 50 == 0:
                sim.set_command(rng.uniform(-0.2, 1.0), rng.uniform(-1.5, 1.5))
            onsets += len(sim.step().collisions)
            # Independent oracle from the true pose and the centres at this time.
            centres = rows[:, :2] + vel * sim.time
            gap = np.hypot(*(centres - sim.state[:2]).T) - (rows[:, 2] + 0.2)
            now = {j for j in range(4) if gap[j] < 0.0}
            assert {sim.obstacles.index(o) for o in sim.contacts} == now, (trial, k)
            expected += len(now - contacts)
            contacts = now
        assert onsets == expected == sim.collision_count
    # 1e-12 m either side of touching: decided by the exact (array) check, not the margin.
    for offset, count in ((-1e-12, 0), (1e-12, 1)):
        sim = _sim(robot_radius=0.25, initial_state=(offset, 0.0, 0.0),
                   obstacles=[[1.0, 0.0, 0.75]])
        sim.advance(2)
        assert sim.collision_count == count and (sim.gaps()[0] < 0.0) == bool(count)


# -- validation ------------------------------------------------------------------------------

@pytest.mark.parametrize('kwargs, match', [
    (dict(dt=0.0), 'dt'), (dict(dt=math.nan), 'dt'), (dict(robot_radius=-0.1), 'robot_radius'),
    (dict(noise_std_xy=-1.0), 'noise_std_xy'), (dict(command_timeout=math.inf), 'timeout'),
    (dict(initial_state=(0.0, 1.0)), 'initial_state'), (dict(seed=-3), 'seed'),
    (dict(disturbance_bias_v=math.nan), 'disturbance_bias_v'), (dict(limits=(0, 1)), 'limits'),
])
def test_config_rejects_invalid_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SimulatorConfig(**kwargs)


def test_obstacles_and_reconfigure_validate():
    with pytest.raises(ValueError, match='shape'):
        Simulator(obstacles=np.zeros((2, 2)))
    with pytest.raises(ValueError, match='radius'):
        Simulator(obstacles=[[0.0, 0.0, -1.0]])
    sim = Simulator()
    with pytest.raises(ValueError, match='dt'):
        sim.reconfigure(SimulatorConfig(dt=0.01))
    sim.set_command(2.0, 0.0)
    sim.step()
    sim.reconfigure(SimulatorConfig(limits=ActuatorLimits(v_min=-0.2, v_max=0.5)))
    sim.step()
    assert sim.applied == (0.5, 0.0)


def test_moving_obstacle_hits_a_robot_standing_where_it_passes():
    """A disc moving at 1 m/s along y crosses a robot at rest: contact when |p - c| < R + r."""
    sim = Simulator(SimulatorConfig(dt=0.01, robot_radius=0.2))
    # At t = 0.5 s the obstacle is at (0, -2); it moves +y at 1 m/s, R = 0.3.
    sim.advance(50)
    sim.set_obstacles([CircleObstacle(0.0, -2.0, 0.3)], velocities=[[0.0, 1.0]], time=0.5)
    hits = []
    for _ in range(400):
        hits += sim.step().collisions
    # Independent oracle: the centre reaches y = -(R + r) = -0.5 after 1.5 s, at t = 2.0 s.
    assert len(hits) == 1 and sim.collision_count == 1
    assert hits[0].time == pytest.approx(2.0 + 0.01, abs=0.011)
    assert hits[0].centre[1] == pytest.approx(-0.5, abs=0.011)
    assert sim.obstacle_centres(4.5) == pytest.approx(np.array([[0.0, 2.0]]))
    # A still copy of the same obstacle at its old place does not collide.
    still = Simulator(SimulatorConfig(dt=0.01, robot_radius=0.2), [CircleObstacle(0.0, -2.0, 0.3)])
    assert not any(r.collisions for r in still.advance(400))


def test_obstacle_velocities_are_checked():
    sim = Simulator()
    with pytest.raises(ValueError, match='velocities'):
        sim.set_obstacles([CircleObstacle(1.0, 1.0, 0.3)], velocities=[[0.0, 1.0], [1.0, 0.0]])
    with pytest.raises(ValueError, match='velocities'):
        sim.set_obstacles([CircleObstacle(1.0, 1.0, 0.3)], velocities=[[math.nan, 1.0]])


def test_robot_contact_onsets_are_counted_once_per_contact():
    sim = Simulator(SimulatorConfig(dt=0.01, robot_radius=0.2))
    sim.set_command(1.0, 0.0)
    # The other robot (r = 0.25) stands at x = 1.003: contact once |dx| < 0.45, first at
    # x = 0.56 (the steps are 1 cm).
    sim.set_other_robots({'robot2': (1.003, 0.0, 0.25)})
    contacts = [c for r in sim.advance(100) for c in r.robot_contacts]
    assert len(contacts) == 1 and sim.robot_collision_count == 1
    assert contacts[0].other == 'robot2' and contacts[0].position[0] == pytest.approx(0.56)
    assert contacts[0].depth == pytest.approx(0.45 - 0.443)
    # Still overlapping while driving through: no new onset; leaving and coming back: one more.
    sim.set_other_robots({'robot2': (5.0, 0.0, 0.25)})
    sim.advance(10)
    sim.set_other_robots({'robot2': (float(sim.state[0]) + 0.1, 0.0, 0.25)})
    assert sim.step().robot_contacts and sim.robot_collision_count == 2
    assert sim.collision_count == 0                      # obstacle collisions apart


def test_disturbance_is_clipped_to_its_bound_and_idle_at_rest():
    sim = _sim(seed=5, disturbance_bias_omega=0.2, disturbance_std_omega=0.5,
               disturbance_std_v=0.3, disturbance_bound_v=0.1, disturbance_bound_omega=0.4,
               noise_std_xy=0.05, noise_std_theta=0.05, noise_bound_xy=0.02,
               noise_bound_theta=0.03)
    for _ in range(400):                                      # at rest: nothing moves it
        sim.step()
    assert np.array_equal(sim.state, [0.0, 0.0, 0.0])
    sim.set_command(0.5, 0.0)
    d, err = [], []
    for _ in range(4000):
        sim.step()
        d.append(np.array(sim.velocity) - sim.applied)
        err.append(sim.odometry()[0] - sim.state)
    d, err = np.array(d), np.array(err)
    assert np.max(np.abs(d[:, 0])) <= 0.1 + 1e-12 and np.max(np.abs(d[:, 1])) <= 0.4 + 1e-12
    assert np.max(np.abs(d[:, 1])) == pytest.approx(0.4)     # the bound is reached
    assert np.max(np.hypot(err[:, 0], err[:, 1])) <= 0.02 + 1e-12
    assert np.max(np.abs(err[:, 2])) <= 0.03 + 1e-12
    spinning = _sim(seed=5, disturbance_bias_omega=0.2, disturbance_at_rest=True)
    spinning.advance(200)
    assert spinning.state[2] == pytest.approx(0.2 * 200 * spinning.dt)
