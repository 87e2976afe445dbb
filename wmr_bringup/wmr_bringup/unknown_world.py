"""Unknown worlds scored by arrivals (issue 25 item 5): ROS-free, seeded, ground truth.

Each seed draws one world (:func:`draw_world`, from ``default_rng([seed, 25])``):

- a **reference** of ``LENGTH`` (10-20 m) at ``SPEED`` (0.3-0.8 m/s) from the origin along
  +x: a straight line, or (half of the seeds) an arc of radius 5-15 m turning left or right;
- 1-6 **unannounced obstacles** of radius 0.1-0.6 m near it: each at a point of the
  reference drawn uniformly between ``MARGIN_ENDS`` (1 m) from its start and from its end;
  with probability ``CROSSING_PROBABILITY`` it *crosses* the reference there, at 0.05-0.2
  m/s along the reference's normal (its velocity has no component along the robot's
  direction of travel: it never chases the robot), through that point at the time the
  reference passes it plus up to ``CROSSING_WINDOW`` (3 s) either way; else it stands still
  up to ``LATERAL`` (1 m) to either side of it;
- the **bounded disturbance and sensor noise** of :mod:`wmr_bringup.safety_bench`
  (:func:`~wmr_bringup.safety_bench.simulator_config`: input bias, input noise and odometry
  noise clipped to the controller's declared bounds) and the LiDAR's range noise
  (``LIDAR``: ``sim_node``'s defaults, 360 beams, 8 m, 10 Hz, 1 cm).

The system (:func:`run_world`) is :mod:`wmr_bringup.replan_loop`: the planner core with
replanning (solve times in simulated time, the cost model), the controller core with its
safety filter, the simulator core. Two ways to know the obstacles, on the same world:

- ``'perceived'``: the planner starts knowing none; the robot's LiDAR scans the true world
  and the tracker core (:class:`~wmr_bringup.loop_perception.ScanPerception`:
  :mod:`wmr_perception.tracker` fed as ``obstacle_tracker`` feeds it, the points mapped
  through the *odometry* pose) gives the planner and the filter their obstacles, and the
  filter also the scan's returns within 2 m point by point (``controller_node``'s
  ``use_scan``, which the runner turns on for robots that run the tracker); a material
  change replans (:mod:`wmr_bringup.loop_perception`);
- ``'announced'``: every obstacle, with its velocity, is known to the planner (and so the
  filter) at t = 0: the upper bound.

**Arrival** (:func:`reached`): the loop's arrival (the true position within 0.1 m of the
end of the plan in force, at or after that plan's end) at most 5 s after the *reference's*
end time (a replan for a robot that lags the reference is re-timed and ends later:
``wmr_planner.replanning.RETIME_LAG``; the lateness is still counted from the reference's
end) *and* that plan ending within 0.1 m of the reference's end (the goal): a replan may end
short of it, and the loop's arrival alone would then count a robot stopped metres before
the goal. **Unavoidable**
(:func:`unavoidable`), decided from the world alone before the run, and counted apart: (a)
the robot's disc overlaps an obstacle at t = 0; (b) a moving obstacle is within the distance
it covers in ``2 (R + r) / v_max`` of touching the start disc while closing on it (the
robot cannot get its disc out of the way first); (c) some obstacle covers the whole
0.1 m disc around the reference's end during the whole arrival window ``[T, T + 5 s]``
(``|end - c(t)| + 0.1 < R + r`` at every 0.05 s). The draw keeps still obstacles 1 m from
both ends, so (a) and (c) need a crossing obstacle; the test is there to be honest, not to
excuse failures.

**Time to avoid** (:func:`avoid_times`): for each obstacle, its *first return* is the first
scan in which it is the nearest hit of some beam (recomputed without noise from the true
pose and world); if the plan in force then runs into it (its true disc grown by the robot's
radius, sampled every 0.05 s from then on), the time from that scan to the publication of
the first plan that clears it over its whole remaining length.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
import time
from typing import Any, Sequence

import numpy as np
import numpy.typing as npt

from wmr_bringup import loop_perception
from wmr_bringup.loop_perception import Sensing
from wmr_bringup.replan_loop import LoopSettings, planner_config, RobotOutcome, run_one_robot
from wmr_bringup.safety_bench import (BIAS_OMEGA, BIAS_V, controller_config, ROBOT_RADIUS,
                                      simulator_config)
from wmr_common.unicycle import ActuatorLimits
from wmr_perception.tracker import TrackerConfig
from wmr_planner.reference import ArcReference, LineReference, Reference
from wmr_sim.lidar import cast, LidarConfig

FloatArray = npt.NDArray[np.float64]

LENGTH = (10.0, 20.0)
SPEED = (0.3, 0.8)
OBSTACLES = (1, 6)
RADIUS = (0.1, 0.6)
ARC_RADIUS = (5.0, 15.0)
MARGIN_ENDS = 1.0
LATERAL = 1.0
CROSSING_PROBABILITY = 0.4
CROSSING_SPEED = (0.05, 0.2)
CROSSING_WINDOW = 3.0
#: The planner's margin epsilon of eq. (9): 0.2 m, as the shipped unknown_obstacles scenario
#: (a perceived disc grows and jitters by up to COVER_TOLERANCE = 0.1 m before a replan).
PLANNER_MARGIN = 0.2
#: The planner's grid step [s] (nodes = duration / step).
PLANNER_STEP = 0.25
LIDAR = LidarConfig(beams=360, range_max=8.0, noise_std=0.01)
SCAN_EVERY = 20   # physics steps of 5 ms: 10 Hz
#: The robot's tracker (TrackerConfig.clear_radius = ROBOT_RADIUS, free-space carving, measured
#: 40 worlds: 0 collisions but 85% arrivals against 1 and 92.5% without; off here). Its
#: body_radius is the robot's: no perceived disc reaches into the robot's own body (which the
#: scan cannot see, and which is free space: a disc that holds it is too big).
TRACKER = TrackerConfig(noise_std=LIDAR.noise_std, body_radius=ROBOT_RADIUS)
ARRIVAL_TOLERANCE = 0.1
ARRIVAL_LATENESS = 5.0
MODES = ('perceived', 'announced')


@dataclasses.dataclass(frozen=True)
class UnknownWorld:
    """One drawn world (see the module docstring); obstacles ``[x, y, R, vx, vy]`` at t = 0."""

    seed: int
    kind: str
    speed: float
    length: float
    arc_radius: float
    obstacles: tuple[tuple[float, float, float, float, float], ...]
    bias_v: float
    bias_omega: float

    @property
    def duration(self) -> float:
        """The reference's duration [s]."""
        return self.length / self.speed

    def reference(self) -> Reference:
        """Return the reference: from the origin along +x, a line or an arc (left if > 0)."""
        if self.kind == 'straight':
            return LineReference((0.0, 0.0), 0.0, self.speed, self.duration)
        left = self.arc_radius > 0.0
        return ArcReference((0.0, self.arc_radius), abs(self.arc_radius),
                            -0.5 * math.pi if left else 0.5 * math.pi, self.speed,
                            self.duration, 'ccw' if left else 'cw')


def draw_world(seed: int) -> UnknownWorld:
    """Draw the world of ``seed`` (module docstring; its own stream ``[seed, 25]``)."""
    rng = np.random.default_rng([seed, 25])
    kind = 'straight' if rng.random() < 0.5 else 'curved'
    speed = float(rng.uniform(*SPEED))
    length = float(rng.uniform(*LENGTH))
    arc = float(rng.uniform(*ARC_RADIUS) * rng.choice([-1.0, 1.0]))
    world = UnknownWorld(seed, kind, speed, length, arc, (), 0.0, 0.0)
    reference = world.reference()
    obstacles = []
    for _ in range(int(rng.integers(OBSTACLES[0], OBSTACLES[1] + 1))):
        s = float(rng.uniform(MARGIN_ENDS, length - MARGIN_ENDS))
        radius = float(rng.uniform(*RADIUS))
        crossing = rng.random() < CROSSING_PROBABILITY
        pace = float(rng.uniform(*CROSSING_SPEED))
        side = float(rng.choice([-1.0, 1.0]))
        lateral = float(rng.uniform(-LATERAL, LATERAL))
        delay = float(rng.uniform(-CROSSING_WINDOW, CROSSING_WINDOW))
        states, _ = reference.sample(np.array([s / speed]))
        x, y, th = (float(v) for v in states[0])
        normal = (-math.sin(th), math.cos(th))
        if crossing:
            vx, vy = side * pace * normal[0], side * pace * normal[1]
            at = max(s / speed + delay, 0.0)     # through (x, y) at this time
            obstacles.append((x - vx * at, y - vy * at, radius, vx, vy))
        else:
            obstacles.append((x + lateral * normal[0], y + lateral * normal[1], radius, 0.0,
                              0.0))
    return dataclasses.replace(world, obstacles=tuple(obstacles),
                               bias_v=float(rng.uniform(-BIAS_V, BIAS_V)),
                               bias_omega=float(rng.uniform(-BIAS_OMEGA, BIAS_OMEGA)))


def _centres(rows: FloatArray, t: npt.ArrayLike) -> FloatArray:
    """Centres of obstacle rows at times ``t``: shape (K, M, 2)."""
    times = np.asarray(t, dtype=float).reshape(-1, 1, 1)
    return rows[None, :, :2] + rows[None, :, 3:5] * times


def unavoidable(world: UnknownWorld, v_max: float = ActuatorLimits().v_max) -> str:
    """Return why no escape existed in ``world`` ('' when one may exist; module docstring)."""
    rows = np.array(world.obstacles, dtype=float).reshape(-1, 5)
    r = ROBOT_RADIUS
    start = world.reference().start_state[:2]
    for j, (x, y, radius, vx, vy) in enumerate(rows.tolist()):
        gap = math.hypot(x - start[0], y - start[1]) - radius - r
        if gap < 0.0:
            return f'obstacle {j} overlaps the start (gap {gap:.3f} m)'
        speed = math.hypot(vx, vy)
        closing = -((start[0] - x) * vx + (start[1] - y) * vy) < 0.0
        if speed > 0.0 and closing and gap < speed * 2.0 * (radius + r) / v_max:
            return (f'obstacle {j} ({speed:.2f} m/s) reaches the start disc before the robot '
                    f'can leave it (gap {gap:.3f} m)')
    end = world.reference().sample(np.array([world.duration]))[0][0, :2]
    window = np.arange(world.duration, world.duration + ARRIVAL_LATENESS + 1e-9, 0.05)
    centres = _centres(rows, window)
    cover = (np.hypot(centres[..., 0] - end[0], centres[..., 1] - end[1]) + ARRIVAL_TOLERANCE
             < rows[None, :, 2] + r)
    blocked = np.flatnonzero(np.all(cover, axis=0))
    if blocked.size:
        return f'obstacle {int(blocked[0])} covers the end through the arrival window'
    return ''


class ScanPerception(loop_perception.ScanPerception):
    """The tracker core fed as ``obstacle_tracker`` feeds it, with this benchmark's LiDAR.

    :class:`wmr_bringup.loop_perception.ScanPerception` with ``LIDAR`` and ``TRACKER`` by
    default.
    """

    def __init__(self, lidar: LidarConfig = LIDAR, config: TrackerConfig = TRACKER) -> None:
        super().__init__(lidar, config)


def sensing(lidar: LidarConfig = LIDAR, config: TrackerConfig = TRACKER) -> Sensing:
    """Return the robot's LiDAR and tracker, for :func:`wmr_bringup.replan_loop.run_one_robot`.

    The scan's returns within ``controller_node``'s ``scan_reach`` reach the safety filter
    point by point, as the runner's ``use_scan`` gives them for robots that run the tracker.
    """
    return Sensing(lidar, lambda: ScanPerception(lidar, config), SCAN_EVERY)


def run_world(world: UnknownWorld, mode: str = 'perceived',
              perception: Sensing | None = None) -> RobotOutcome:
    """Run one world with the obstacles ``'perceived'`` or ``'announced'`` at t = 0.

    ``perception``: the robot's sensing in the perceived mode (default :func:`sensing`).
    """
    if mode not in MODES:
        raise ValueError(f'mode must be one of {MODES}, got {mode!r}')
    rows = np.array(world.obstacles, dtype=float).reshape(-1, 5)
    nodes = max(2, int(round(world.duration / PLANNER_STEP)))
    planner = planner_config({'nodes': nodes, 'margin': PLANNER_MARGIN,
                              'robot_radius': ROBOT_RADIUS}, reference=world.reference(),
                             obstacles=rows if mode == 'announced' else np.zeros((0, 5)))
    start = tuple(float(v) for v in world.reference().start_state)
    sim = simulator_config(start, world.seed, world.bias_v, world.bias_omega)
    settings = LoopSettings(arrival_tolerance=ARRIVAL_TOLERANCE,
                            arrival_timeout=ARRIVAL_LATENESS)
    return run_one_robot(planner, controller_config({}), sim, rows, (), settings,
                         (perception or sensing()) if mode == 'perceived' else None)


def first_returns(out: RobotOutcome, world: UnknownWorld,
                  lidar: LidarConfig = LIDAR) -> list[float]:
    """Return the time of each obstacle's first return (nan: never seen; module docstring)."""
    rows = np.array(world.obstacles, dtype=float).reshape(-1, 5)
    exact = dataclasses.replace(lidar, noise_std=0.0, dropout=0.0)
    seen = [math.nan] * rows.shape[0]
    index = {float(t): k for k, t in enumerate(out.t.tolist())}
    for t in out.scan_times.tolist():
        if all(math.isfinite(s) for s in seen):
            break
        pose = out.truth[index[float(t)]]
        circles = np.column_stack([_centres(rows, t)[0], rows[:, 2]])
        every = cast(pose, circles, exact)
        for j in range(rows.shape[0]):
            if math.isfinite(seen[j]):
                continue
            rest = cast(pose, np.delete(circles, j, axis=0), exact)
            hit = np.isfinite(every) & (every < rest)
            if np.any(hit):
                seen[j] = float(t)
    return seen


def _clear(trajectory: Any, row: FloatArray, since: float) -> bool:
    """Whether a plan (reference time) keeps the robot's disc off an obstacle from ``since``."""
    t0 = max(float(trajectory.t[0]), since)
    t = np.arange(t0, float(trajectory.t[-1]) + 1e-9, 0.05)
    if t.size == 0:
        return True
    states, _ = trajectory.sample(t)
    centres = _centres(row.reshape(1, 5), t)[:, 0, :]
    gap = np.hypot(states[:, 0] - centres[:, 0], states[:, 1] - centres[:, 1]) - row[2] \
        - ROBOT_RADIUS
    return bool(np.all(gap >= 0.0))


def avoid_times(out: RobotOutcome, world: UnknownWorld) -> tuple[list[float], int]:
    """Return the time from first return to a plan clearing each obstacle in the way [s].

    Returns the times (inf: no published plan cleared it) and the number of obstacles seen
    that the plan in force did not run into (nothing to avoid).
    """
    rows = np.array(world.obstacles, dtype=float).reshape(-1, 5)
    plans = [r for r in out.replans if r.trajectory is not None]
    times, clear = [], 0
    for j, seen in enumerate(first_returns(out, world)):
        if not math.isfinite(seen):
            continue
        in_force = [r for r in plans if r.ready <= seen + 1e-9]
        if not in_force or _clear(in_force[-1].trajectory, rows[j], seen):
            clear += 1
            continue
        later = [r for r in plans if r.ready > seen + 1e-9
                 and _clear(r.trajectory, rows[j], r.ready)]
        times.append(later[0].ready - seen if later else math.inf)
    return times, clear


def run_case(seed: int) -> dict[str, Any]:
    """Run one seed in both modes; return the figures of each (a row of the benchmark)."""
    world = draw_world(seed)
    row: dict[str, Any] = {'seed': seed, 'kind': world.kind, 'obstacles': len(world.obstacles),
                           'crossing': sum(1 for o in world.obstacles if o[3] or o[4]),
                           'duration': world.duration, 'unavoidable': unavoidable(world)}
    for mode in MODES:
        wall = time.perf_counter()
        out = run_world(world, mode)
        wall = time.perf_counter() - wall
        figures = out.figures()
        # Late against the reference's end (sim time 0 is reference time 0), not the plan in
        # force's: a re-timed replan ends later (wmr_planner.replanning.RETIME_LAG).
        figures['plan_lateness'] = figures['lateness']
        figures['lateness'] = out.arrival_time - world.duration if out.arrived else math.inf
        figures['on_time'] = bool(out.arrived and figures['lateness'] <= ARRIVAL_LATENESS)
        end = world.reference().sample(np.array([world.duration]))[0][0, :2]
        plan_end = out.plan.states[-1, :2] if out.plan is not None else np.full(2, np.nan)
        figures['goal_offset'] = float(np.hypot(*(plan_end - end)))
        figures['goal_distance'] = float(np.hypot(*(out.truth[-1, :2] - end))) \
            if out.truth.size else math.nan
        figures['wall'] = wall
        figures['failures'] = [r.message for r in out.replans if r.outcome == 'failed'][:2]
        figures['solve_max'] = max((r.cost for r in out.replans if r.outcome == 'accepted'),
                                   default=0.0)
        if mode == 'perceived':
            times, clear = avoid_times(out, world)
            figures['avoid_times'] = times
            figures['not_in_the_way'] = clear
            figures['perceived_replans'] = sum(1 for r in out.replans if r.outcome == 'accepted'
                                               and 'perceived' in r.reason)
        row[mode] = figures
    return row


def reached(figures: dict[str, Any]) -> bool:
    """Whether a run arrived at the goal in time (module docstring), from its figures."""
    return bool(figures['on_time'] and figures['goal_offset'] <= ARRIVAL_TOLERANCE)


def aggregate(rows: Sequence[dict[str, Any]], mode: str) -> dict[str, Any]:
    """Totals over the worlds of one mode; the unavoidable ones apart (module docstring)."""
    scored = [r for r in rows if not r['unavoidable']]
    figs = [r[mode] for r in scored]
    if not figs:
        return {'runs': 0, 'unavoidable': len(rows)}
    late = [f['lateness'] for f in figs if reached(f)]
    out: dict[str, Any] = {
        'runs': len(figs), 'unavoidable': len(rows) - len(scored),
        'collisions': sum(f['collisions'] for f in figs),
        'runs_with_collision': [r['seed'] for r in scored if r[mode]['collisions']],
        'on_time': sum(1 for f in figs if reached(f)),
        'arrival_rate': sum(1 for f in figs if reached(f)) / len(figs),
        'loop_arrivals': sum(1 for f in figs if f['on_time']),
        'lateness_median': statistics.median(late) if late else math.nan,
        'lateness_max': max(late) if late else math.nan,
        'update_reduction_median': statistics.median(f['update_reduction'] for f in figs),
        'lane_exits': sum(f['lane_exits'] for f in figs),
        'min_clearance': min(f['min_clearance'] for f in figs),
        'replans': sum(f['replans'] for f in figs),
        'stalls': sum(f['stalls'] for f in figs),
        'recoveries': sum(f['recoveries'] for f in figs),
        'goal_displaced': sum(1 for f in figs if f['goal_offset'] > ARRIVAL_TOLERANCE),
        'late_seeds': [r['seed'] for r in scored if not reached(r[mode])],
        'solve_max': max(f['solve_max'] for f in figs),
        'wall_median': statistics.median(f['wall'] for f in figs),
        'wall_max': max(f['wall'] for f in figs),
    }
    if mode == 'perceived':
        avoid = [t for f in figs for t in f['avoid_times']]
        finite = [t for t in avoid if math.isfinite(t)]
        out.update({'in_the_way': len(avoid), 'never_avoided': len(avoid) - len(finite),
                    'avoid_median': statistics.median(finite) if finite else math.nan,
                    'avoid_max': max(finite) if finite else math.nan,
                    'not_in_the_way': sum(f['not_in_the_way'] for f in figs)})
    return out
