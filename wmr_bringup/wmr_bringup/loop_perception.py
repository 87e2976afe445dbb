"""Perception in the ROS-free loop: a robot's LiDAR, its tracker and what they tell its cores.

:mod:`wmr_bringup.replan_loop` runs the robots; a robot with :class:`Sensing` scans every
``scan_every`` physics steps through :class:`RobotSensing`, which does what the nodes do with
a ``sensor_msgs/LaserScan``:

- ``sim_node``: the simulator's LiDAR (:func:`wmr_sim.lidar.cast`) casts from the *true* pose
  against the world's obstacles at their true positions (moving ones included) and the other
  robots' discs, with its range noise and dropouts;
- ``obstacle_tracker``: a :class:`Perception` (:class:`ScanPerception`: the tracker core,
  :mod:`wmr_perception.tracker`) turns the ranges and the robot's *odometry* pose into
  obstacle rows ``[x, y, R, vx, vy]``, with what each scan saw free
  (:class:`wmr_perception.tracker.FreeSpace`: the tracker forgets what it sees through);
- ``controller_node`` (with ``use_scan``, as the runner sets it for robots that run the
  tracker): the safety filter gets the rows (source ``'wmr/perceived_obstacles'``) *and* the
  scan's returns within ``scan_reach`` of the sensor, point by point
  (:meth:`wmr_etc_controller.shield.SafetyShield.set_scan`; :mod:`wmr_safety.scan_barrier`),
  placed with the odometry pose as ``wmr_safety.scan_intake`` places them; so the last layer
  does not depend on the tracker being right;
- ``planner_node``: the rows beside the announced obstacles
  (:func:`wmr_planner.perceived.merge`); a *material* change
  (:func:`wmr_planner.perceived.material_change`, with the plan in force's gaps to the new
  discs, :func:`wmr_planner.perceived.plan_gaps`) asks for a replan.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Protocol

import numpy as np
import numpy.typing as npt

from wmr_common.frames import Pose2D
from wmr_common.scan import scan_points
from wmr_perception.tracker import (FreeSpace, ObstacleTracker, OFF_WHEN_NEGATIVE,
                                    off_when_negative, TrackerConfig)
from wmr_planner import perceived
from wmr_sim.lidar import cast, LidarConfig, sensor_pose

FloatArray = npt.NDArray[np.float64]

#: The controller's obstacle source of the perceived obstacles (as controller_node's topic).
PERCEIVED_SOURCE = 'wmr/perceived_obstacles'
#: ``controller_node``'s ``scan_reach`` default [m]: returns farther from the sensor are not
#: given to the filter.
SCAN_REACH = 2.0
#: Nanoseconds per second.
_NS = 1_000_000_000


class Perception(Protocol):
    """Scans in, obstacle rows out: what ``obstacle_tracker`` does, without ROS."""

    def update(self, time: float, ranges: FloatArray, pose: FloatArray) -> FloatArray:
        """Take one scan; return the obstacle rows ``[x, y, R, vx, vy]`` at ``time``.

        ``ranges`` at simulation ``time`` [s], seen from the odometry ``pose``
        ``(x, y, theta)`` (the robot's estimate, not its true pose).
        """


@dataclasses.dataclass(frozen=True)
class Sensing:
    """A robot's LiDAR and perception (see the module docstring).

    ``perception`` makes a fresh :class:`Perception` for each run; ``scan_every``: physics
    steps per scan (``sim_node``'s ``scan_every``; 20 at 5 ms is 10 Hz), a multiple of the
    loop's ``odom_every``; the range noise and dropouts are drawn from
    ``default_rng([seed, 25])``, ``seed`` the simulator's when None. ``scan_reach``: the
    returns within this distance of the sensor reach the safety filter point by point
    (``controller_node``'s ``use_scan`` and ``scan_reach``); None: the filter gets only the
    perceived discs.
    """

    lidar: LidarConfig
    perception: Callable[[], Perception]
    scan_every: int = 20
    seed: int | None = None
    scan_reach: float | None = SCAN_REACH

    def __post_init__(self) -> None:
        """Refuse a bad setting, naming it."""
        if int(self.scan_every) != self.scan_every or self.scan_every < 1:
            raise ValueError(f'scan_every must be an integer >= 1, got {self.scan_every!r}')
        if self.scan_reach is not None and not (math.isfinite(self.scan_reach)
                                                and self.scan_reach > 0.0):
            raise ValueError(f'scan_reach must be positive or None, got {self.scan_reach!r}')


class ScanPerception:
    """The tracker core fed as ``obstacle_tracker`` feeds it (a :class:`Perception`).

    The scan's returns (REP 117, :func:`wmr_common.scan.scan_points`) are mapped into the
    planning frame through the sensor's pose on the *odometry* pose, tracked
    (:class:`wmr_perception.tracker.ObstacleTracker`), and the reported tracks returned.
    Defaults: ``sim_node``'s LiDAR and the tracker's settings with its range noise.
    """

    def __init__(self, lidar: LidarConfig | None = None,
                 config: TrackerConfig | None = None) -> None:
        self.lidar = LidarConfig() if lidar is None else lidar
        self.tracker = ObstacleTracker(TrackerConfig(noise_std=self.lidar.noise_std)
                                       if config is None else config)

    def update(self, time: float, ranges: FloatArray, pose: FloatArray) -> FloatArray:
        """Track one scan; return rows ``[x, y, R, vx, vy]`` at ``time``."""
        points, (sx, sy) = scan_returns(self.lidar, ranges, pose)
        lidar = self.lidar
        heading = sensor_pose(np.asarray(pose, dtype=float), lidar.offset)[2]
        free = FreeSpace.from_scan(ranges, lidar.angle_min, lidar.angle_increment,
                                   lidar.range_min, lidar.range_max, float(heading))
        self.tracker.update(time, points, (sx, sy), wrap=lidar.full_circle,
                            angle_increment=lidar.angle_increment, free=free)
        return self.tracker.obstacles(time)


def scan_returns(lidar: LidarConfig, ranges: FloatArray, pose: npt.ArrayLike,
                 reach: float | None = None) -> tuple[FloatArray, tuple[float, float]]:
    """Return a scan's returns in the planning frame and the sensor's position there.

    Through the sensor's pose on the robot's (odometry) ``pose``; with ``reach``, only the
    returns within it of the sensor (``controller_node``'s ``scan_reach``).
    """
    points, _ = scan_points(ranges, lidar.angle_min, lidar.angle_increment, lidar.range_min,
                            lidar.range_max)
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if reach is not None and points.size:
        points = points[np.hypot(points[:, 0], points[:, 1]) <= reach]
    sx, sy, syaw = sensor_pose(np.asarray(pose, dtype=float), lidar.offset)
    return Pose2D(sx, sy, syaw).apply(points).reshape(-1, 2), (float(sx), float(sy))


class RobotSensing:
    """The perception state of one robot in the loop (module docstring)."""

    def __init__(self, sensing: Sensing, seed: int | None) -> None:
        self.sensing = sensing
        self.perception = sensing.perception()
        chosen = seed if sensing.seed is None else sensing.seed
        self.rng = np.random.default_rng([0 if chosen is None else int(chosen), 25])
        self.rows = perceived.rows5([])
        self.stamp_ns: int | None = None
        self.planned: tuple[FloatArray, int] | None = None
        self.times: list[float] = []

    def due(self, steps: int) -> bool:
        """Whether the simulator's physics step count ``steps`` is a scan's."""
        return steps % self.sensing.scan_every == 0

    def scan(self, now: float, truth: npt.ArrayLike, pose: npt.ArrayLike, circles: FloatArray,
             shield: Any, plan_terms: Callable[[FloatArray, int], dict[str, Any]]) -> bool:
        """One scan at ``now``; tell the filter; return whether the planner must replan.

        Cast from the ``truth`` pose against ``circles`` (rows ``[x, y, R]`` at ``now``),
        perceived from the odometry ``pose``. ``shield`` is the controller's safety shield;
        ``plan_terms(rows, stamp_ns)`` the keyword arguments of
        :func:`wmr_planner.perceived.material_change` about the plan in force (its ``gaps``
        to the rows, :func:`wmr_planner.perceived.plan_gaps`, the planner's ``margin``,
        whether it ends ``short_of_goal``; empty: no plan to test against).
        """
        sensing = self.sensing
        ranges = cast(np.asarray(truth, dtype=float), circles, sensing.lidar, self.rng)
        odom = np.asarray(pose, dtype=float)
        rows = perceived.rows5(self.perception.update(now, ranges, odom))
        self.times.append(now)
        shield.set_obstacles(PERCEIVED_SOURCE, rows.tolist(), now)
        if sensing.scan_reach is not None:
            points, origin = scan_returns(sensing.lidar, ranges, odom, sensing.scan_reach)
            shield.set_scan(points, origin, now)
        now_ns = int(round(now * _NS))
        self.rows, self.stamp_ns = rows, now_ns
        planned = self.planned
        if perceived.material_change(None if planned is None else planned[0],
                                     None if planned is None else planned[1], rows, now_ns,
                                     **plan_terms(rows, now_ns)):
            self.planned = (rows, now_ns)
            return True
        return False


def scenario_sensing(scenario: Any, sim: dict[str, Any],
                     robot_radius: float | None = None) -> Sensing | None:
    """Return a robot's LiDAR and tracker as the runner starts them (None: no tracker).

    The ``sim:`` section's ``scan_*`` keys (``sim_node``'s defaults otherwise), the
    scenario's ``perception.tracker_parameters``, and the controller's ``scan_reach``
    (``use_scan``: the runner turns it on for robots that run the tracker). The tracker's
    ``body_radius`` is ``robot_radius`` unless the parameters give one (as the runner gives
    each ``obstacle_tracker`` its robot's radius; a value < 0 there is off).
    """
    if not scenario.tracker:
        return None
    ox, oy, oyaw = (float(v) for v in sim.get('scan_offset', (0.0, 0.0, 0.0)))
    lidar = LidarConfig(int(sim.get('scan_beams', 360)), float(sim.get('scan_fov', 2 * math.pi)),
                        float(sim.get('scan_range_min', 0.05)),
                        float(sim.get('scan_range_max', 8.0)),
                        float(sim.get('scan_noise_std', 0.01)),
                        float(sim.get('scan_dropout', 0.0)), (ox, oy, oyaw))
    fields = {f.name for f in dataclasses.fields(TrackerConfig)}
    params = {k: v for k, v in scenario.tracker_parameters.items() if k in fields}
    for name in OFF_WHEN_NEGATIVE:
        if name in params:
            params[name] = off_when_negative(params[name])
    if 'body_radius' not in params and robot_radius is not None:
        params['body_radius'] = float(robot_radius)
    tracker = TrackerConfig(**{'noise_std': lidar.noise_std, **params})
    steps = float(sim.get('physics_rate', 200.0)) / float(sim.get('scan_rate', 10.0))
    every = max(1, int(round(steps)))
    controller = dict(getattr(scenario, 'controller', {}) or {})
    use_scan = bool(controller.get('use_scan', True))
    reach = float(controller.get('scan_reach', SCAN_REACH)) if use_scan else None
    return Sensing(lidar, lambda: ScanPerception(lidar, tracker), every, scan_reach=reach)
