"""Issue 11 in the closed loop with the simulator core: bias, noise, lane and obstacle safety.

Every figure is taken from the simulator's ground truth (``SimulatedRun.truth``), not from the
controller's own view.
"""

import math

import numpy as np
import pytest

from wmr_bringup.closed_loop import line_reference, offset_start, run_simulated
from wmr_etc_controller.controller import ControllerConfig, EtcController
from wmr_sim.simulator import Simulator, SimulatorConfig

NO_OBSERVER = {'observer_gain': 0.0, 'bias_gain': 0.0}
NOISE = dict(disturbance_std_v=0.05, disturbance_std_omega=0.2, noise_std_xy=0.005,
             noise_std_theta=0.01)


def _run(traj, sim_kw, pose0=(0.0, 0.0, 0.0), obstacles=(), known=(), **ckw):
    ctrl = EtcController(ControllerConfig(**ckw))
    ctrl.set_obstacles('topic', known)
    sim = Simulator(SimulatorConfig(initial_state=tuple(pose0), **sim_kw), obstacles)
    run = run_simulated(ctrl, sim, traj)
    tt = run.odom_t - run.t0
    ref = np.array([traj.sample(min(t, traj.duration))[0] for t in tt])
    err = np.hypot(run.truth[:, 0] - ref[:, 0], run.truth[:, 1] - ref[:, 1])
    last = tt >= traj.duration - 5.0
    return ctrl, run, float(np.sqrt(np.mean(err[last] ** 2)))


def test_yaw_rate_bias_is_integrated_out():
    traj = line_reference(0.8, 15.0)
    bias = dict(disturbance_bias_omega=0.2, seed=2)
    _, _, rms = _run(traj, bias, lane_half_width=0.3)
    _, _, rms_off = _run(traj, bias, lane_half_width=0.3, **NO_OBSERVER)
    assert rms <= 0.02
    assert rms_off > 0.05            # without the bias estimate the offset stays


def test_no_chatter_under_odometry_noise():
    traj = line_reference(0.8, 15.0)
    sim = dict(disturbance_bias_omega=0.2, seed=4, **NOISE)
    ctrl, run, rms = _run(traj, sim, lane_half_width=0.3)
    reduction = 1.0 - len(run.events) / len(run.odom_t)
    assert reduction >= 0.90, ctrl.stats.reasons
    assert rms <= 0.02
    _, raw, _ = _run(traj, sim, lane_half_width=0.3, **NO_OBSERVER)
    assert 1.0 - len(raw.events) / len(raw.odom_t) < reduction


@pytest.mark.parametrize('mode', ['etc', 'periodic'])
def test_lane_is_kept_from_a_start_heading_out_of_it(mode):
    # The controller-only case: 0.3 m off the line, heading 1 rad out of a 0.4 m lane.
    traj = line_reference(0.8, 10.0)
    pose0 = offset_start(traj, 0.3, 1.0)
    _, run, _ = _run(traj, {}, pose0, lane_half_width=0.4, mode=mode)
    assert np.max(np.abs(run.truth[:, 1])) <= 0.4
    _, unsafe, _ = _run(traj, {}, pose0, lane_half_width=0.4, mode=mode, safety_filter=False)
    assert np.max(np.abs(unsafe.truth[:, 1])) > 0.4


def test_an_obstacle_the_plan_does_not_know_is_avoided():
    traj = line_reference(0.8, 12.0)
    obstacle = (5.0, 0.4, 0.3)           # 0.4 m from the line: the robot disc would hit it
    ctrl, run, _ = _run(traj, dict(disturbance_bias_omega=0.1, seed=1), obstacles=[obstacle],
                        known=[obstacle], lane_half_width=0.4)
    gap = np.hypot(run.truth[:, 0] - 5.0, run.truth[:, 1] - 0.4) - 0.3 - 0.2
    assert run.collisions == 0 and float(np.min(gap)) >= ctrl.config.safety_margin - 1e-3
    assert run.done and run.truth[-1, 0] > 9.0          # it went round, it did not stop
    _, blind, _ = _run(traj, dict(disturbance_bias_omega=0.1, seed=1), obstacles=[obstacle],
                       lane_half_width=0.4)
    assert blind.collisions >= 1
    assert math.isfinite(ctrl.safety_stats.min_h)
