"""A simulated unicycle robot base: zero-order hold, actuator limits, noise, collisions.

The robot is the unicycle of eq. (1)-(2) of the paper, advanced on a fixed physics step ``dt``
by the exact arc of :func:`wmr_common.unicycle.step_exact` (its float twin
``step_exact_scalar``). Every command is projected onto the admissible input set U_c of
eq. (6) (and optionally rate limited) before it moves the robot, and it is held until the next
command arrives (zero-order hold: an event-triggered controller sends commands rarely). Plain
numpy, no rclpy: the node ``sim_node`` is a thin shell around :class:`Simulator`.

Per physics step k (length ``dt``)::

    u_target = clip(u_held, U_c)                                     eq. (6)
    u_applied[k] = u_applied[k-1] + clip(u_target - u_applied[k-1], -a dt, a dt)
    u_true[k] = u_applied[k] + d_bias + d_std * N(0, I)              input disturbance
    zeta[k+1] = step_exact(zeta[k], u_true[k], dt)                   eq. (1), exact arc

with ``a = (accel_v_max, accel_omega_max)`` (0 means no rate limit). The odometry is the
true state plus white Gaussian noise, and the applied twist plus white Gaussian noise; the
disturbance is not seen in the odometry twist (as wheel slip is not seen by encoders) but
moves the true pose, which the odometry pose observes.

Collisions: the robot disc of radius r overlaps obstacle j when
``|p - c_j| < R_j + r``; a collision is counted at its onset (the step at which the disc
starts to overlap that obstacle), not on every step in contact.

Reference: "Event-Triggered Optimal Control with Safety Guarantees for Obstacle-Avoidant
Navigation of Nonholonomic Robots", Section III, eq. (1), (2) and (6), and eq. (9) for the
obstacle model.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Iterable

import numpy as np
import numpy.typing as npt

from wmr_common.unicycle import ActuatorLimits, CircleObstacle, FloatArray, step_exact_scalar
from wmr_sim.results import (as_obstacles, Collision, CommandStatus,  # noqa: F401
                             QUIET as _QUIET, RobotContact, StepResult)

# Tolerance on times compared in units of the physics step [s] (float round-off of k * dt).
_TIME_EPS = 1e-9


def _check_finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f'{name} must be finite, got {value!r}')
    return value


def _check_non_negative(name: str, value: float) -> float:
    value = _check_finite(name, value)
    if value < 0.0:
        raise ValueError(f'{name} must be >= 0, got {value!r}')
    return value


@dataclasses.dataclass(frozen=True)
class SimulatorConfig:
    """Settings of :class:`Simulator` (all SI units; 0 switches an optional feature off).

    Attributes
    ----------
    dt : float
        Physics step [s], > 0.
    limits : ActuatorLimits
        The admissible input box U_c of eq. (6).
    robot_radius : float
        Radius r of the robot disc used for collisions [m], >= 0.
    initial_state : tuple of float
        ``(x, y, theta)`` at start and after :meth:`Simulator.reset` [m, m, rad].
    accel_v_max, accel_omega_max : float
        Largest rate of change of the applied v [m/s^2] and omega [rad/s^2]; 0 = unlimited.
    command_timeout : float
        Stop (command zero) when no good command arrived for this long [s]; 0 = off.
    noise_std_xy, noise_std_theta : float
        Standard deviation of the white noise on the odometry position [m] (each axis) and
        heading [rad].
    noise_std_v, noise_std_omega : float
        Standard deviation of the white noise on the odometry twist [m/s], [rad/s].
    disturbance_bias_v, disturbance_bias_omega : float
        Constant input disturbance added to the applied (v, omega) [m/s], [rad/s].
    disturbance_std_v, disturbance_std_omega : float
        Standard deviation of the white input disturbance, drawn anew each physics step.
    disturbance_bound_v, disturbance_bound_omega : float
        If > 0, the total input disturbance (bias plus white part) is clipped to
        ``+-bound`` [m/s], [rad/s]: a disturbance inside a declared bound (issue 11).
    noise_bound_xy, noise_bound_theta : float
        If > 0, the odometry pose noise is clipped so that the position error is at most
        ``noise_bound_xy`` [m] (each axis to ``bound / sqrt 2``) and the heading error at most
        ``noise_bound_theta`` [rad].
    disturbance_at_rest : bool
        False (default): the input disturbance does not act while the applied command is
        exactly zero. It models actuation error (wheel slip, motor offsets), and a base whose
        commanded wheel speeds are zero holds still; before the first command a robot with a
        yaw bias no longer spins in place. True: it acts always (the behaviour before).
    seed : int or None
        Seed of the noise and disturbance streams (two independent streams spawned from it);
        None draws fresh entropy (still replayed identically after a reset).
    """

    dt: float = 0.005
    limits: ActuatorLimits = ActuatorLimits()
    robot_radius: float = 0.2
    initial_state: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_v_max: float = 0.0
    accel_omega_max: float = 0.0
    command_timeout: float = 0.0
    noise_std_xy: float = 0.0
    noise_std_theta: float = 0.0
    noise_std_v: float = 0.0
    noise_std_omega: float = 0.0
    disturbance_bias_v: float = 0.0
    disturbance_bias_omega: float = 0.0
    disturbance_std_v: float = 0.0
    disturbance_std_omega: float = 0.0
    disturbance_bound_v: float = 0.0
    disturbance_bound_omega: float = 0.0
    noise_bound_xy: float = 0.0
    noise_bound_theta: float = 0.0
    disturbance_at_rest: bool = False
    seed: int | None = 0

    def __post_init__(self) -> None:
        dt = _check_finite('dt', self.dt)
        if dt <= 0.0:
            raise ValueError(f'dt must be > 0, got {dt!r}')
        if not isinstance(self.limits, ActuatorLimits):
            raise ValueError(f'limits must be an ActuatorLimits, got {self.limits!r}')
        initial = tuple(float(a) for a in self.initial_state)
        if len(initial) != 3 or not all(math.isfinite(a) for a in initial):
            raise ValueError(f'initial_state must be 3 finite numbers (x, y, theta), '
                             f'got {self.initial_state!r}')
        object.__setattr__(self, 'initial_state', initial)
        for name in ('robot_radius', 'accel_v_max', 'accel_omega_max', 'command_timeout',
                     'noise_std_xy', 'noise_std_theta', 'noise_std_v', 'noise_std_omega',
                     'disturbance_std_v', 'disturbance_std_omega', 'disturbance_bound_v',
                     'disturbance_bound_omega', 'noise_bound_xy', 'noise_bound_theta'):
            object.__setattr__(self, name, _check_non_negative(name, getattr(self, name)))
        for name in ('disturbance_bias_v', 'disturbance_bias_omega'):
            object.__setattr__(self, name, _check_finite(name, getattr(self, name)))
        if self.seed is not None and (isinstance(self.seed, bool)
                                      or not isinstance(self.seed, (int, np.integer))
                                      or self.seed < 0):
            raise ValueError(f'seed must be a non-negative integer or None, got {self.seed!r}')

    @property
    def has_noise(self) -> bool:
        """True when any odometry noise is switched on."""
        return (self.noise_std_xy > 0.0 or self.noise_std_theta > 0.0
                or self.noise_std_v > 0.0 or self.noise_std_omega > 0.0)

    @property
    def has_disturbance(self) -> bool:
        """True when any input disturbance (bias or random) is switched on."""
        return (self.disturbance_bias_v != 0.0 or self.disturbance_bias_omega != 0.0
                or self.disturbance_std_v > 0.0 or self.disturbance_std_omega > 0.0)


class Simulator:
    """The unicycle of eq. (1) driven by held commands under the limits of eq. (6).

    Parameters
    ----------
    config : SimulatorConfig, optional
        Settings; the defaults are noise-free with no rate limit and no timeout.
    obstacles : sequence of CircleObstacle or array_like of shape (M, 3), optional
        Circular obstacles ``[x, y, R]`` [m] for the collision check.

    Notes
    -----
    Time starts at 0 and advances by exactly ``dt`` per :meth:`step` (``time = steps * dt``);
    :meth:`reset` puts the robot back but never turns time back, so a clock derived from it
    stays monotonic. The heading of :attr:`state` is not wrapped.

    :attr:`disturbance_hook` (default None: the configured disturbance) is a callable
    ``hook(pose, applied) -> (d_v, d_omega)`` that chooses the input disturbance of each
    physics step instead (a worst-case search, ``test/bench/bench_falsify.py``); the result
    is clipped to the configured ``disturbance_bound_*`` when they are > 0, and, as the
    configured one, it does not act at rest unless ``disturbance_at_rest``.
    """

    disturbance_hook: Callable[[tuple[float, float, float], tuple[float, float]],
                               tuple[float, float]] | None = None

    def __init__(self, config: SimulatorConfig | None = None,
                 obstacles: Iterable[CircleObstacle] | npt.ArrayLike = ()) -> None:
        self._config = SimulatorConfig() if config is None else config
        if not isinstance(self._config, SimulatorConfig):
            raise ValueError(f'config must be a SimulatorConfig, got {config!r}')
        self._steps = 0
        self._others: dict[str, tuple[float, float, float]] = {}
        self._robot_contacts: frozenset[str] = frozenset()
        self._entropy = np.random.SeedSequence(self._config.seed).entropy
        self.set_obstacles(obstacles)
        self.reset()

    # -- configuration -------------------------------------------------------------------

    @property
    def config(self) -> SimulatorConfig:
        """The current settings."""
        return self._config

    def reconfigure(self, config: SimulatorConfig) -> None:
        """Replace the settings, keeping state, time, held command and random streams.

        A new ``initial_state`` takes effect at the next :meth:`reset`; a new ``seed`` too.

        Raises
        ------
        ValueError
            If ``config.dt`` differs from the current step (the step is fixed for a run).
        """
        if not isinstance(config, SimulatorConfig):
            raise ValueError(f'config must be a SimulatorConfig, got {config!r}')
        if config.dt != self._config.dt:
            raise ValueError(f'dt cannot change during a run ({self._config.dt} -> {config.dt})')
        if config.seed != self._config.seed:
            self._entropy = np.random.SeedSequence(config.seed).entropy
        self._config = config

    @property
    def obstacles(self) -> tuple[CircleObstacle, ...]:
        """The obstacles of the collision check."""
        return self._obstacles

    def set_obstacles(self, obstacles: Iterable[CircleObstacle] | npt.ArrayLike,
                      velocities: npt.ArrayLike | None = None,
                      time: float | None = None,
                      appear: npt.ArrayLike | None = None) -> None:
        """Replace the obstacle set (rows ``[x, y, R]`` or CircleObstacle objects).

        Obstacles move at constant velocity (eq. (9) with a moving centre): obstacle j is at
        ``c_j + v_j (t - time)`` at simulation time t, ``c_j = (x, y)``.

        Parameters
        ----------
        obstacles : sequence of CircleObstacle or array_like of shape (M, 3)
        velocities : array_like of shape (M, 2), optional
            ``(vx, vy)`` [m/s] of each obstacle; default: the obstacles' own ``vx, vy`` if
            they have them, else still.
        time : float, optional
            Simulation time [s] at which the centres are ``(x, y)``; default: now.
        appear : array_like of shape (M,), optional
            Simulation time [s] from which each obstacle is in the world (an unannounced
            obstacle that appears, issue 25); before it, it has no collision, no gap
            (:meth:`gaps` is inf) and is not :meth:`present`. Default: all from the start.

        Contacts with obstacles that are still present (same centre and radius) carry over,
        so re-sending the same set does not count a collision twice.
        """
        self._obstacles = as_obstacles(obstacles)
        self._obstacle_rows = np.array([(o.x, o.y, o.radius) for o in self._obstacles],
                                       dtype=float).reshape(-1, 3)
        if velocities is None:
            vel = np.array([(float(getattr(o, 'vx', 0.0)), float(getattr(o, 'vy', 0.0)))
                            for o in self._obstacles], dtype=float).reshape(-1, 2)
        else:
            vel = np.asarray(velocities, dtype=float).reshape(-1, 2)
            if vel.shape[0] != len(self._obstacles) or not np.all(np.isfinite(vel)):
                raise ValueError(f'velocities must be {len(self._obstacles)} finite (vx, vy) '
                                 f'rows, one per obstacle, got shape {vel.shape}')
        self._obstacle_vel = vel
        if appear is None:
            times = np.full(len(self._obstacles), -np.inf)
        else:
            times = np.asarray(appear, dtype=float).reshape(-1)
            if times.shape[0] != len(self._obstacles) or np.any(np.isnan(times)):
                raise ValueError(f'appear must be {len(self._obstacles)} times, one per '
                                 f'obstacle (-inf: from the start), got {appear!r}')
        self._obstacle_appear = times
        self._obstacle_list = [(*row, *v, float(ta)) for row, v, ta in zip(
            self._obstacle_rows.tolist(), vel.tolist(), times.tolist())]
        self._obstacle_moving = bool(np.any(vel != 0.0))
        self._obstacle_time = self.time if time is None else _check_finite('time', time)
        kept = set(self._obstacles)
        self._contacts = frozenset(o for o in getattr(self, '_contacts', ()) if o in kept)

    def obstacle_centres(self, t: float | None = None) -> FloatArray:
        """Centres of the obstacles at simulation time ``t`` (default now) [m], shape (M, 2)."""
        rows = self._obstacle_rows[:, :2]
        if not self._obstacle_moving:
            return rows
        dt = (self.time if t is None else t) - self._obstacle_time
        return rows + self._obstacle_vel * dt

    def present(self, t: float | None = None) -> npt.NDArray[np.bool_]:
        """Which obstacles are in the world at simulation time ``t`` (default now), shape (M,)."""
        return self._obstacle_appear <= (self.time if t is None else t)

    def next_appearance(self) -> float | None:
        """Return the simulation time [s] of the next obstacle to appear (None: no more)."""
        later = self._obstacle_appear[self._obstacle_appear > self.time]
        return float(later.min()) if later.size else None

    @property
    def obstacle_time(self) -> float:
        """Simulation time [s] at which the obstacles' centres are their ``(x, y)``."""
        return self._obstacle_time

    @property
    def obstacle_velocities(self) -> FloatArray:
        """``(vx, vy)`` of each obstacle [m/s], shape (M, 2)."""
        return self._obstacle_vel

    def set_other_robots(self, robots: dict[str, tuple[float, float, float]]) -> None:
        """Positions and radii ``name -> (x, y, r_i)`` of the other robots, for contacts.

        Called whenever a new position of another robot is known; a robot that is no longer
        listed ends its contact.
        """
        self._others = dict(robots)
        self._robot_contacts = frozenset(n for n in self._robot_contacts if n in self._others)

    # -- state ---------------------------------------------------------------------------

    @property
    def dt(self) -> float:
        """The physics step [s]."""
        return self._config.dt

    @property
    def steps(self) -> int:
        """Number of physics steps taken since construction."""
        return self._steps

    @property
    def time(self) -> float:
        """Simulation time ``steps * dt`` [s]."""
        return self._steps * self._config.dt

    @property
    def position(self) -> tuple[float, float]:
        """True position ``(x, y)`` [m] (cheap: read by other simulators every tick)."""
        return self._pose[0], self._pose[1]

    @property
    def state(self) -> FloatArray:
        """True (noise-free) state ``[x, y, theta]``, shape (3,) [m, m, rad] (a copy)."""
        return np.array(self._pose)

    @property
    def command(self) -> tuple[float, float]:
        """The held command ``(v, omega)`` as received (before the limits) [m/s, rad/s]."""
        return self._command

    @property
    def applied(self) -> tuple[float, float]:
        """``(v, omega)`` applied over the last step, after eq. (6) and rate limits."""
        return self._applied

    @property
    def velocity(self) -> tuple[float, float]:
        """True ``(v, omega)`` over the last step: :attr:`applied` plus the disturbance."""
        return self._velocity

    @property
    def timed_out(self) -> bool:
        """True while the command timeout has replaced the held command by a stop."""
        return self._timed_out

    @property
    def contacts(self) -> frozenset[CircleObstacle]:
        """Obstacles the robot disc overlaps now."""
        return self._contacts

    @property
    def collision_count(self) -> int:
        """Number of collision onsets since construction or the last :meth:`reset`."""
        return self._collision_count

    @property
    def robot_collision_count(self) -> int:
        """Number of onsets of contact with other robots (since construction or reset)."""
        return self._robot_collision_count

    def reset(self) -> None:
        """Back to the initial pose at rest: command, contacts, counter and noise restart.

        Time is not reset (it keeps increasing), and the obstacles are kept.
        """
        self._pose: tuple[float, float, float] = self._config.initial_state
        self._command = (0.0, 0.0)
        self._applied = (0.0, 0.0)
        self._velocity = (0.0, 0.0)
        self._t_command: float | None = None
        self._timed_out = False
        self._contacts = frozenset()
        self._collision_count = 0
        self._robot_contacts = frozenset()
        self._robot_collision_count = 0
        noise_seq, disturbance_seq = np.random.SeedSequence(self._entropy).spawn(2)
        self._noise_rng = np.random.default_rng(noise_seq)
        self._disturbance_rng = np.random.default_rng(disturbance_seq)

    # -- commands and stepping -----------------------------------------------------------

    def set_command(self, v: float, omega: float, age: float = 0.0) -> CommandStatus:
        """Hold the command ``u = (v, omega)`` [m/s, rad/s] from now on (zero-order hold).

        The command is clipped onto U_c of eq. (6) when it is applied, not here, so
        :attr:`command` keeps what was asked. A NaN or infinite component rejects the whole
        command and the previous good one stays held (and the timeout keeps running).
        ``age`` [s] is how old the command already is (a stamped command, aged by its stamp,
        as ros2_control's diff_drive_controller does): the ``command_timeout`` counts from
        then, so a command older than the timeout brakes at once.

        Returns
        -------
        CommandStatus
            ACCEPTED, SATURATED (held, will be clipped) or REJECTED (ignored).
        """
        v = float(v)
        omega = float(omega)
        if not (math.isfinite(v) and math.isfinite(omega)):
            return CommandStatus.REJECTED
        self._command = (v, omega)
        self._t_command = self.time - (float(age) if math.isfinite(age) and age > 0.0 else 0.0)
        self._timed_out = False
        lim = self._config.limits
        if lim.v_min <= v <= lim.v_max and lim.omega_min <= omega <= lim.omega_max:
            return CommandStatus.ACCEPTED
        return CommandStatus.SATURATED

    def _target(self) -> tuple[float, float]:
        """Return the held command clipped onto U_c of eq. (6) (zero after a timeout)."""
        if self._timed_out:
            return (0.0, 0.0)
        lim = self._config.limits
        v, omega = self._command
        return (min(max(v, lim.v_min), lim.v_max),
                min(max(omega, lim.omega_min), lim.omega_max))

    def step(self) -> StepResult:
        """Advance by one physics step ``dt`` with the held command (see the module docs).

        Returns
        -------
        StepResult
            Collision onsets at the end of the step and whether the timeout expired.
        """
        cfg = self._config
        dt = cfg.dt
        timed_out_now = False
        # A held zero command that expires changes nothing (the base is braked already): it
        # is not a timeout, so a robot at rest after its last command is not reported.
        if (cfg.command_timeout > 0.0 and not self._timed_out and self._t_command is not None
                and self._command != (0.0, 0.0)
                and self.time - self._t_command >= cfg.command_timeout - _TIME_EPS):
            self._timed_out = True
            timed_out_now = True
        v, omega = self._target()
        if cfg.accel_v_max > 0.0:
            dv = cfg.accel_v_max * dt
            v = self._applied[0] + min(max(v - self._applied[0], -dv), dv)
        if cfg.accel_omega_max > 0.0:
            dw = cfg.accel_omega_max * dt
            omega = self._applied[1] + min(max(omega - self._applied[1], -dw), dw)
        self._applied = (v, omega)
        hook = self.disturbance_hook
        if hook is not None:
            if cfg.disturbance_at_rest or v != 0.0 or omega != 0.0:
                dv_true, dw_true = hook(self._pose, (v, omega))
                if cfg.disturbance_bound_v > 0.0:
                    bound = cfg.disturbance_bound_v
                    dv_true = min(max(dv_true, -bound), bound)
                if cfg.disturbance_bound_omega > 0.0:
                    bound = cfg.disturbance_bound_omega
                    dw_true = min(max(dw_true, -bound), bound)
                v, omega = v + dv_true, omega + dw_true
        elif cfg.has_disturbance and (cfg.disturbance_at_rest or v != 0.0 or omega != 0.0):
            dv_true, dw_true = cfg.disturbance_bias_v, cfg.disturbance_bias_omega
            if cfg.disturbance_std_v > 0.0 or cfg.disturbance_std_omega > 0.0:
                z = self._disturbance_rng.standard_normal(2).tolist()
                dv_true += cfg.disturbance_std_v * z[0]
                dw_true += cfg.disturbance_std_omega * z[1]
            if cfg.disturbance_bound_v > 0.0:
                dv_true = min(max(dv_true, -cfg.disturbance_bound_v), cfg.disturbance_bound_v)
            if cfg.disturbance_bound_omega > 0.0:
                bound = cfg.disturbance_bound_omega
                dw_true = min(max(dw_true, -bound), bound)
            v, omega = v + dv_true, omega + dw_true
        self._velocity = (v, omega)
        self._pose = step_exact_scalar(*self._pose, v, omega, dt)
        self._steps += 1
        collisions = self._check_collisions() if self._obstacle_rows.shape[0] else ()
        contacts = self._check_robot_contacts() if self._others else ()
        if collisions or timed_out_now or contacts:
            return StepResult(collisions, timed_out_now, contacts)
        return _QUIET

    def advance(self, n: int) -> list[StepResult]:
        """Take ``n`` physics steps; return the results that are not empty."""
        events = []
        for _ in range(int(n)):
            result = self.step()
            if result is not _QUIET:
                events.append(result)
        return events

    def gaps(self) -> FloatArray:
        """Gap ``|p - c_j| - (R_j + r)`` to each obstacle [m], shape (M,); < 0 is overlap."""
        centres = self.obstacle_centres()
        gaps = (np.hypot(centres[:, 0] - self._pose[0], centres[:, 1] - self._pose[1])
                - (self._obstacle_rows[:, 2] + self._config.robot_radius))
        return np.where(self.present(), gaps, np.inf)

    def _check_collisions(self) -> tuple[Collision, ...]:
        """Update the contact set from the current pose; return the new contacts (onsets)."""
        (x, y, _), r, dt = self._pose, self._config.robot_radius, self.time - self._obstacle_time
        t_now = self.time
        # Plain-float pre-screen: every gap above 1 nm is no contact (np.hypot and math.hypot
        # differ by round-off only), so only a near contact takes the array path below; an
        # obstacle that has not appeared yet is none.
        if all(ta > t_now or math.hypot(cx + vx * dt - x, cy + vy * dt - y) - (rad + r) > 1e-9
               for cx, cy, rad, vx, vy, ta in self._obstacle_list):
            self._contacts = frozenset()
            return ()
        gaps = self.gaps()
        touching = np.flatnonzero(gaps < 0.0)
        if touching.size == 0:
            self._contacts = frozenset()
            return ()
        now = frozenset(self._obstacles[j] for j in touching)
        centres = self.obstacle_centres()
        onsets = tuple(
            Collision(self.time, (x, y),
                      self._obstacles[j], float(-gaps[j]),
                      (float(centres[j, 0]), float(centres[j, 1])))
            for j in touching if self._obstacles[j] not in self._contacts)
        self._contacts = now
        self._collision_count += len(onsets)
        return onsets

    def robot_gaps(self) -> dict[str, float]:
        """Gap ``|p - p_i| - (r + r_i)`` to each other robot [m]; < 0 is contact."""
        x, y, r = self._pose[0], self._pose[1], self._config.robot_radius
        return {name: math.hypot(ox - x, oy - y) - (r + orad)
                for name, (ox, oy, orad) in self._others.items()}

    def _check_robot_contacts(self) -> tuple[RobotContact, ...]:
        """Update the robot contact set; return the new contacts (onsets)."""
        gaps = self.robot_gaps()
        touching = frozenset(name for name, gap in gaps.items() if gap < 0.0)
        here = (self._pose[0], self._pose[1])
        onsets = tuple(RobotContact(self.time, name, here, self._others[name][:2], -gaps[name])
                       for name in sorted(touching - self._robot_contacts))
        self._robot_contacts = touching
        self._robot_collision_count += len(onsets)
        return onsets

    # -- measurements --------------------------------------------------------------------

    def odometry(self) -> tuple[FloatArray, FloatArray]:
        """One odometry sample: the pose and twist with the configured white noise.

        Draws five standard normals from the noise stream per call when any noise is on (so
        the sequence for a seed does not depend on which channels are enabled).

        Returns
        -------
        pose : ndarray, shape (3,)
            ``[x, y, theta]`` + noise [m, m, rad].
        twist : ndarray, shape (2,)
            :attr:`applied` ``(v, omega)`` + noise [m/s, rad/s].
        """
        cfg = self._config
        pose = np.array(self._pose)
        twist = np.array(self._applied, dtype=float)
        if cfg.has_noise:
            z = self._noise_rng.standard_normal(5)
            noise = cfg.noise_std_xy * z[0], cfg.noise_std_xy * z[1], cfg.noise_std_theta * z[2]
            if cfg.noise_bound_xy > 0.0:
                b = cfg.noise_bound_xy / math.sqrt(2.0)
                noise = (min(max(noise[0], -b), b), min(max(noise[1], -b), b), noise[2])
            if cfg.noise_bound_theta > 0.0:
                b = cfg.noise_bound_theta
                noise = (noise[0], noise[1], min(max(noise[2], -b), b))
            pose[0] += noise[0]
            pose[1] += noise[1]
            pose[2] += noise[2]
            twist[0] += cfg.noise_std_v * z[3]
            twist[1] += cfg.noise_std_omega * z[4]
        return pose, twist
