"""A closed loop without ROS: the controller at every tick, the exact unicycle in between.

The plant holds the last command (zero-order hold, as a robot base does) and advances with
:func:`wmr_common.unicycle.step_exact` over each tick; the controller sees the exact pose at the
tick. Used by the tests and the benchmark; also handy for tuning.

:func:`run_simulated` closes the same loop through the simulator core that ``sim_node`` runs
(:class:`wmr_sim.simulator.Simulator`: the limits of eq. 6, rate limits, odometry noise, input
disturbance, collisions) with odometry every ``odom_every`` physics steps, as the nodes do; the
sweep tool (:mod:`wmr_bringup.sweep`) runs on it.

The whole stack with the planner replanning in the loop (announced obstacles, stalls, other
robots), run until arrival, is :mod:`wmr_bringup.replan_loop`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np
import numpy.typing as npt

from wmr_common.references import arc_reference, line_reference, offset_start  # noqa: F401
from wmr_common.unicycle import step_exact, TimedTrajectory
from wmr_etc_controller.controller import CriticRecord, EtcController, EventRecord
from wmr_sim.simulator import Simulator

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass
class ClosedLoopResult:
    """Per-tick history of a closed-loop run.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Tick times [s].
    poses : ndarray, shape (N, 3)
        Robot pose at each tick.
    commands : ndarray, shape (N, 2)
        Command applied from each tick to the next (held between events).
    errors : ndarray, shape (N, 3)
        Tracking error e of eq. (3) at each tick (nan after the end).
    h_cbf : ndarray, shape (N,)
        Eq. (15) at each tick.
    events : list of EventRecord
    critic : list of CriticRecord
    """

    t: FloatArray
    poses: FloatArray
    commands: FloatArray
    errors: FloatArray
    h_cbf: FloatArray
    events: list[EventRecord]
    critic: list[CriticRecord]

    @property
    def position_error(self) -> FloatArray:
        """``|e_p|`` at each tick [m]."""
        return np.hypot(self.errors[:, 0], self.errors[:, 1])

    def rms_position_error(self, last: float | None = None) -> float:
        """RMS of ``|e_p|`` over the run, or over its last ``last`` seconds [m]."""
        err = self.position_error
        mask = np.isfinite(err)
        if last is not None:
            mask &= self.t >= self.t[mask][-1] - last - 1e-9
        return float(np.sqrt(np.mean(err[mask] ** 2)))

    def final_position_error(self) -> float:
        """``|e_p|`` at the last tick with a reference [m]."""
        err = self.position_error
        return float(err[np.isfinite(err)][-1])


def run_closed_loop(controller: EtcController, trajectory: TimedTrajectory,
                    pose0: Sequence[float], dt: float = 0.01,
                    duration: float | None = None) -> ClosedLoopResult:
    """Run ``controller`` on ``trajectory`` from ``pose0`` with ticks every ``dt`` seconds.

    Parameters
    ----------
    controller : EtcController
        Configured; its trajectory is set here (t0 = 0).
    trajectory : TimedTrajectory
    pose0 : sequence of 3 floats
        Initial robot pose [m, m, rad].
    dt : float
        Tick [s].
    duration : float, optional
        Simulated time [s]; default: the trajectory's duration (the last tick is before the
        end, so no 'end' event).

    Returns
    -------
    ClosedLoopResult
    """
    if duration is None:
        duration = trajectory.duration
    n = int(math.floor(duration / dt + 1e-9))
    controller.set_trajectory(trajectory, 0.0)
    pose = np.asarray(pose0, dtype=float).copy()
    times = np.arange(n, dtype=np.float64) * dt
    poses = np.empty((n, 3))
    commands = np.empty((n, 2))
    errors = np.full((n, 3), np.nan)
    h = np.full(n, np.nan)
    events: list[EventRecord] = []
    critic: list[CriticRecord] = []
    u = (0.0, 0.0)
    for i in range(n):
        t = float(times[i])
        poses[i] = pose
        res = controller.step(t, (pose[0], pose[1], pose[2]))
        if res.command is not None:
            u = res.command
        if res.event is not None:
            events.append(res.event)
        if res.critic is not None:
            critic.append(res.critic)
        if res.tracking_error is not None:
            errors[i] = res.tracking_error
        h[i] = res.h_cbf
        commands[i] = u
        pose = step_exact(pose, u[0], u[1], dt)
    return ClosedLoopResult(times, poses, commands, errors, h, events, critic)


@dataclasses.dataclass
class SimulatedRun:
    """What the nodes of one robot would have published, from :func:`run_simulated`.

    Attributes
    ----------
    odom_t : ndarray, shape (K,)
        Stamps of the odometry samples [s] (simulation time).
    odom : ndarray, shape (K, 3)
        Odometry poses (true pose plus the configured noise) [m, m, rad].
    odom_u : ndarray, shape (K, 2)
        Odometry twists (applied command plus noise) [m/s, rad/s].
    truth : ndarray, shape (K, 3)
        Ground-truth poses at the same stamps.
    t0 : float
        Trajectory time 0: the stamp of the first odometry sample (start mode 'on_receipt').
    events : list of EventRecord
    critic : list of CriticRecord
    commands : int
        Commands the controller sent (what ``controller_node`` publishes on ``cmd_vel``).
    collisions : int
        Collision onsets counted by the simulator (``sim/collisions``).
    done : bool
        The controller reached the end of the trajectory (its 'end' event).
    """

    odom_t: FloatArray
    odom: FloatArray
    odom_u: FloatArray
    truth: FloatArray
    t0: float
    events: list[EventRecord]
    critic: list[CriticRecord]
    commands: int
    collisions: int
    done: bool


def run_simulated(controller: EtcController, simulator: Simulator,
                  trajectory: TimedTrajectory, odom_every: int = 2,
                  max_duration: float | None = None,
                  robot_radius: float = 0.0) -> SimulatedRun:
    """Run ``controller`` against ``simulator`` on ``trajectory`` until the controller is done.

    One tick per odometry sample, as ``sim_node`` and ``controller_node`` do it: the
    simulator's odometry at time t (:meth:`Simulator.odometry`, noise included) goes to
    :meth:`EtcController.step`; a command it returns is held by the simulator
    (:meth:`Simulator.set_command`, zero-order hold, eq. 6 applied there) from t on, and the
    simulator takes ``odom_every`` physics steps to the next sample. The trajectory starts at
    the first sample (t0 = its stamp).

    Parameters
    ----------
    controller : EtcController
        Configured, not yet tracking; its trajectory is set here.
    simulator : Simulator
        At the robot's start pose (its clock need not be at 0).
    trajectory : TimedTrajectory
        The planned zeta'_d with its controls.
    odom_every : int
        Physics steps per odometry sample (``physics_rate / odom_rate`` of sim_node).
    max_duration : float, optional
        Stop after this much simulated time even if the controller is not done [s]; default
        1.5 times the trajectory's duration plus 1 s.
    robot_radius : float
        The planner's robot radius, for the controller's safety filter (as
        ``controller_node`` passes the trajectory message's) [m]; 0: the configured one.

    Returns
    -------
    SimulatedRun
    """
    odom_every = int(odom_every)
    if odom_every < 1:
        raise ValueError(f'odom_every must be >= 1, got {odom_every}')
    if max_duration is None:
        max_duration = 1.5 * trajectory.duration + 1.0
    period = odom_every * simulator.dt
    limit = int(math.ceil(max_duration / period)) + 1
    t0 = simulator.time
    controller.set_trajectory(trajectory, t0, robot_radius)
    stamps = np.empty(limit)
    odom = np.empty((limit, 3))
    odom_u = np.empty((limit, 2))
    truth = np.empty((limit, 3))
    events: list[EventRecord] = []
    critic: list[CriticRecord] = []
    commands = 0
    k = 0
    while k < limit:
        t = simulator.time
        pose, twist = simulator.odometry()
        stamps[k] = t
        odom[k] = pose
        odom_u[k] = twist
        truth[k] = simulator.state
        k += 1
        res = controller.step(t, (float(pose[0]), float(pose[1]), float(pose[2])))
        if res.command is not None:
            simulator.set_command(res.command[0], res.command[1])
            commands += 1
        if res.event is not None:
            events.append(res.event)
        if res.critic is not None:
            critic.append(res.critic)
        if controller.state == 'done':
            break
        simulator.advance(odom_every)
    return SimulatedRun(stamps[:k], odom[:k], odom_u[:k], truth[:k], t0, events, critic,
                        commands, simulator.collision_count, controller.state == 'done')
