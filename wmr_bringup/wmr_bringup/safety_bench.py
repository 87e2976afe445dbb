"""The Monte Carlo safety benchmark of issue 11, ROS-free: scenarios, runs, figures.

Each seed draws one scenario (:func:`draw_scenario`): a straight or curved reference at
0.3-0.9 m/s, one to three obstacles near it, a start offset up to the lane and a heading up to
1 rad out of it, an input bias up to 0.3 rad/s with white input noise, and odometry noise. The
system is planner + controller: the controller tracks the *planner's* obstacle-avoiding path
(:func:`planned_trajectory`: :func:`wmr_planner.planning.plan` on the drawn reference, margin
``PLANNER_MARGIN``, cached per layout, the same for every variant), and its lane is that path.
The closed loop is :func:`wmr_bringup.closed_loop.run_simulated`:
:class:`wmr_sim.simulator.Simulator`, the core that ``sim_node`` runs, at the odometry rate of
the nodes.

Disturbances are *bounded* by default: the simulator clips the input disturbance and the
odometry noise to the bounds the controller declares (``disturbance_bound_*``,
``odom_error_*``), the assumption of the safety claim; ``bounded=False`` draws them Gaussian,
reported separately. A run is excluded only by a test before it starts (:func:`excluded`):
the planner refuses the layout, or a barrier is already below its odometry margin at ``x0``.

Every figure comes from the simulator's ground truth (:func:`measure`).

**The full stack with replanning, scored by arrivals** (issue 22 item 6,
:func:`run_replanning_case`): the same seeds through :mod:`wmr_bringup.replan_loop`, the
planner core replanning on an announcement and on a stall with its solve time in simulated
time. Each seed also draws (from its own stream, :func:`draw_announcement`) whether one of
its obstacles is announced late: with probability ``ANNOUNCE_PROBABILITY``, ``lead`` seconds
(uniform in ``ANNOUNCE_LEAD``) before the reference's disc would first touch it, never
before ``ANNOUNCE_EARLIEST``; the others are known from the start. The first plan starts at
the reference's start (the node's default), the robot at its drawn start. A run lasts until
the robot is within ``ARRIVAL_TOLERANCE`` of the plan's end after its schedule, or
``ARRIVAL_TIMEOUT`` after it; it *arrives on time* when that happens no later than
``ARRIVAL_LATENESS`` after the schedule. No run is left out: a seed the original benchmark
excludes (:func:`excluded`) or whose filter reports ``unsafe_start`` is run and counted.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import statistics
import time
import timeit
from typing import Any, Sequence

import numpy as np

from wmr_bag.summary import path_distance
from wmr_bringup.closed_loop import line_reference, run_simulated
from wmr_bringup.replan_loop import Announcement, LoopSettings, planner_config, run_one_robot
from wmr_common.lane import LanePath
from wmr_common.unicycle import ActuatorLimits, CircleObstacle, TimedTrajectory
from wmr_etc_controller.controller import ControllerConfig, EtcController
from wmr_planner.errors import PlanningError
from wmr_planner.planning import plan
from wmr_planner.reference import ArcReference, LineReference, Reference
from wmr_safety.safety import SafetyConfig, SafetyFilter
from wmr_sim.simulator import Simulator, SimulatorConfig

#: Controller variants compared on the same seeds: name -> ControllerConfig changes.
VARIANTS: dict[str, dict[str, Any]] = {
    'filter, guarded': {},
    'filter, paper': {'trigger_form': 'paper'},
    'filter, periodic': {'mode': 'periodic'},
    'no filter, guarded': {'safety_filter': False},
    'no filter, paper': {'safety_filter': False, 'trigger_form': 'paper'},
    'no filter, periodic': {'safety_filter': False, 'mode': 'periodic'},
}

LANE_HALF_WIDTH = 0.4
ROBOT_RADIUS = 0.2
DURATION = 8.0
# The planner's margin epsilon of eq. (9) and its nodes over DURATION.
PLANNER_MARGIN = 0.1
PLANNER_NODES = 80
# Declared bounds (controller) = clipping bounds (simulator) of the bounded runs.
BOUNDS = {'disturbance_bound_v': 0.1, 'disturbance_bound_omega': 0.6,
          'odom_error_xy': 0.01, 'odom_error_theta': 0.02}
NOISE = {'disturbance_std_v': 0.05, 'disturbance_std_omega': 0.2, 'noise_std_xy': 0.005,
         'noise_std_theta': 0.01}
# The input bias of a seed: uniform in +-BIAS_V [m/s] and +-BIAS_OMEGA [rad/s].
BIAS_V = 0.05
BIAS_OMEGA = 0.3
# The runs with replanning (module docstring).
ANNOUNCE_PROBABILITY = 0.5
ANNOUNCE_LEAD = (1.0, 3.0)
ANNOUNCE_EARLIEST = 0.5
ARRIVAL_TOLERANCE = 0.1
ARRIVAL_LATENESS = 3.0
ARRIVAL_TIMEOUT = 5.0


@dataclasses.dataclass(frozen=True)
class Scenario:
    """One randomized closed-loop case (see the module docstring)."""

    seed: int
    kind: str
    speed: float
    radius: float
    obstacles: tuple[tuple[float, float, float], ...]
    start: tuple[float, float, float]
    bias_v: float
    bias_omega: float

    def trajectory(self) -> TimedTrajectory:
        """Return the reference: a line along +x, or a circular arc, from the origin."""
        if self.kind == 'straight':
            return line_reference(self.speed, DURATION)
        n = int(round(DURATION / 0.1))
        t = np.linspace(0.0, n * 0.1, n + 1)
        return TimedTrajectory.from_rollout(
            t, [0.0, 0.0, 0.0], np.tile([self.speed, self.speed / self.radius], (n, 1)))

    def reference(self) -> Reference:
        """Return the same reference as the planner's :class:`Reference` (for replans)."""
        if self.kind == 'straight':
            return LineReference((0.0, 0.0), 0.0, self.speed, DURATION)
        left = self.radius > 0.0
        return ArcReference((0.0, self.radius), abs(self.radius),
                            -0.5 * math.pi if left else 0.5 * math.pi, self.speed, DURATION,
                            'ccw' if left else 'cw')


def draw_scenario(seed: int) -> Scenario:
    """Draw the scenario of ``seed`` (independent of everything else)."""
    rng = np.random.default_rng(seed)
    kind = 'straight' if rng.random() < 0.5 else 'curved'
    speed = float(rng.uniform(0.3, 0.9))
    radius = float(rng.uniform(2.0, 6.0) * rng.choice([-1.0, 1.0]))
    scen = Scenario(seed, kind, speed, radius, (), (0.0, 0.0, 0.0), 0.0, 0.0)
    traj = scen.trajectory()
    obstacles = []
    for _ in range(int(rng.integers(1, 4))):
        tau = float(rng.uniform(0.2, 0.9)) * DURATION
        (x, y, th), _ = traj.sample_scalar(tau)
        lateral = float(rng.uniform(-0.8, 0.8))
        obstacles.append((x - lateral * math.sin(th), y + lateral * math.cos(th),
                          float(rng.uniform(0.1, 0.4))))
    lateral = float(rng.uniform(-1.0, 1.0)) * (LANE_HALF_WIDTH - 0.1)
    heading = float(rng.uniform(-1.0, 1.0))
    start = (0.0, lateral, heading)
    return dataclasses.replace(scen, obstacles=tuple(obstacles), start=start,
                               bias_v=float(rng.uniform(-BIAS_V, BIAS_V)),
                               bias_omega=float(rng.uniform(-BIAS_OMEGA, BIAS_OMEGA)))


@functools.lru_cache(maxsize=4096)
def planned_trajectory(scen: Scenario) -> tuple[TimedTrajectory | None, str]:
    """Plan the scenario's reference round its obstacles; return (trajectory, '') or (None, why).

    :func:`wmr_planner.planning.plan` (eq. 7-10) from the reference's start, robot radius
    ``ROBOT_RADIUS``, margin ``PLANNER_MARGIN``; cached per scenario (a frozen value), so every
    variant of a seed tracks the same path.
    """
    try:
        result = plan(scen.trajectory(), [CircleObstacle(*o) for o in scen.obstacles],
                      nodes=PLANNER_NODES, robot_radius=ROBOT_RADIUS, margin=PLANNER_MARGIN)
    except PlanningError as exc:
        return None, f'planner refused the layout: {exc}'
    if not result.success:
        return None, f'planner failed: {result.summary()}'
    return result.trajectory, ''


def controller_config(changes: dict[str, Any]) -> ControllerConfig:
    """Return the controller of a variant, with the declared bounds of the benchmark."""
    return ControllerConfig(lane_half_width=LANE_HALF_WIDTH, robot_radius=ROBOT_RADIUS,
                            **BOUNDS, **changes)


def simulator_config(start: Sequence[float], seed: int, bias_v: float, bias_omega: float,
                     bounded: bool = True) -> SimulatorConfig:
    """Return the benchmark's simulated base: input bias, input noise, odometry noise.

    ``NOISE`` with the seed's bias; ``bounded``: the disturbance and the odometry noise are
    clipped to the bounds the controller declares (``BOUNDS``), else Gaussian.
    """
    clip: dict[str, float] = {}
    if bounded:
        clip = {'disturbance_bound_v': BOUNDS['disturbance_bound_v'],
                'disturbance_bound_omega': BOUNDS['disturbance_bound_omega'],
                'noise_bound_xy': BOUNDS['odom_error_xy'],
                'noise_bound_theta': BOUNDS['odom_error_theta']}
    x0, y0, th0 = (float(v) for v in start)
    return SimulatorConfig(initial_state=(x0, y0, th0), robot_radius=ROBOT_RADIUS,
                           limits=ActuatorLimits(), seed=seed, disturbance_bias_v=bias_v,
                           disturbance_bias_omega=bias_omega, **NOISE, **clip)


def excluded(scen: Scenario, trajectory: TimedTrajectory | None = None) -> str:
    """Return why the run is excluded before it starts ('' if it is not).

    The planner refuses the layout (:func:`planned_trajectory`), or the filter's own test on
    the initial state: a barrier (lane round the planned path or obstacle, on the look-ahead
    point) below its odometry margin at ``x0``. ``trajectory``: test against this plan
    instead of planning the layout.
    """
    traj, why = (trajectory, '') if trajectory is not None else planned_trajectory(scen)
    if traj is None:
        return why
    filt = SafetyFilter(controller_config({}).safety or SafetyConfig())
    filt.set_obstacles(scen.obstacles)
    filt.set_lane(LanePath(traj))
    h = filt.build(*scen.start, time=0.0)
    return f'h(x0) = {h:.3f} m < 0' if h < 0.0 else ''


def run_one(scen: Scenario, changes: dict[str, Any], bounded: bool = True,
            trajectory: TimedTrajectory | None = None) -> dict[str, Any]:
    """Run one scenario with one controller variant; return its ground-truth figures.

    ``trajectory``: the path to track, default the planned one (:func:`planned_trajectory`;
    a scenario the planner refuses raises ValueError: exclude it first).
    """
    traj = trajectory
    if traj is None:
        traj, why = planned_trajectory(scen)
        if traj is None:
            raise ValueError(f'seed {scen.seed}: {why}')
    ctrl = EtcController(controller_config(changes))
    ctrl.set_obstacles('trajectory', scen.obstacles)
    sim = Simulator(simulator_config(scen.start, scen.seed, scen.bias_v, scen.bias_omega,
                                     bounded), [list(o) for o in scen.obstacles])
    wall = time.perf_counter()
    run = run_simulated(ctrl, sim, traj, max_duration=DURATION + 0.05)
    wall = time.perf_counter() - wall
    figures = measure(traj, scen.obstacles, run.odom_t - run.t0, run.truth,
                      ctrl.config.safety_margin)
    ticks = len(run.odom_t)
    reasons = ctrl.stats.reasons
    figures.update({
        'seed': scen.seed, 'kind': scen.kind, 'collisions': run.collisions,
        'events': len(run.events), 'ticks': ticks,
        'update_reduction': 1.0 - len(run.events) / ticks,
        'infeasible': reasons.get('infeasible', 0), 'safety_events': reasons.get('safety', 0),
        'wall_per_tick': wall / ticks,
    })
    return figures


def measure(traj: TimedTrajectory, obstacles: Sequence[Sequence[float]], tau: np.ndarray,
            truth: np.ndarray, safety_margin: float) -> dict[str, Any]:
    """Ground-truth safety and tracking figures of one run."""
    h_lane = LANE_HALF_WIDTH - path_distance(truth[:, :2], traj)
    outside = h_lane < 0.0
    exits = int(outside[0]) + int(np.count_nonzero(outside[1:] & ~outside[:-1]))
    clearance = math.inf
    for x, y, radius in obstacles:
        gap = np.hypot(truth[:, 0] - x, truth[:, 1] - y) - radius - ROBOT_RADIUS
        clearance = min(clearance, float(np.min(gap)))
    desired, _ = traj.sample(np.clip(tau, 0.0, traj.duration))
    error = np.hypot(truth[:, 0] - desired[:, 0], truth[:, 1] - desired[:, 1])
    return {'lane_exits': exits, 'min_h_lane': float(np.min(h_lane)),
            'min_clearance': clearance, 'min_h_obstacle': clearance - safety_margin,
            'rms_error': float(np.sqrt(np.mean(error ** 2)))}


def aggregate(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Totals and medians over the runs of one variant."""
    if not rows:
        return {}
    return {
        'runs': len(rows),
        'collisions': sum(r['collisions'] for r in rows),
        'runs_with_collision': sum(1 for r in rows if r['collisions']),
        'lane_exits': sum(r['lane_exits'] for r in rows),
        'runs_with_lane_exit': sum(1 for r in rows if r['lane_exits']),
        'min_clearance': min(r['min_clearance'] for r in rows),
        'min_h_lane': min(r['min_h_lane'] for r in rows),
        'update_reduction_median': statistics.median(r['update_reduction'] for r in rows),
        'update_reduction_mean': statistics.fmean(r['update_reduction'] for r in rows),
        'infeasible_events': sum(r['infeasible'] for r in rows),
        'runs_with_infeasible': sum(1 for r in rows if r['infeasible']),
        'rms_error_median': statistics.median(r['rms_error'] for r in rows),
    }


def filter_timings(repeat: int = 15) -> dict[str, float]:
    """Median cost of the filter with the lane and 5 obstacles near the robot [us].

    ``check``: constraint build plus the held-command check, per tick; ``qp``: one QP at an
    event, median over nominal commands that violate one or more constraints.
    """
    filt = SafetyFilter(controller_config({}).safety or SafetyConfig())
    q = (0.05, 0.0)
    obstacles = []
    for angle, gap, radius in ((0.5, 0.05, 0.2), (-0.7, 0.08, 0.2), (1.9, 0.1, 0.25),
                               (-2.0, 0.06, 0.2), (3.1, 0.09, 0.3)):
        d = radius + ROBOT_RADIUS + 0.02 + 0.05 + gap
        obstacles.append((q[0] + d * math.cos(angle), q[1] + d * math.sin(angle), radius))
    filt.set_obstacles(obstacles)
    filt.set_lane(LanePath(line_reference(0.5, 20.0)))
    filt.build(0.0, 0.0, 0.0, 0.1)

    def median_us(func: Any, number: int) -> float:
        return statistics.median(timeit.repeat(func, repeat=repeat, number=number)) / number * 1e6

    check = median_us(lambda: (filt.build(0.0, 0.0, 0.0, 0.1), filt.slack(0.8, 0.2)), 2000)
    qps = [median_us(lambda nom=nom: filt.solve(*nom), 300)
           for nom in ((1.0, 0.0), (1.0, 1.5), (0.3, -1.0), (0.8, 0.5), (0.6, -1.5))]
    return {'check_us': check, 'qp_us': statistics.median(qps), 'qp_max_us': max(qps),
            'rows': float(len(filt.constraints))}


# -- the full stack with replanning (issue 22 item 6) ---------------------------------------

def draw_announcement(scen: Scenario) -> tuple[int, float] | None:
    """Return (obstacle index, announcement time [s]) of the seed, or None (all known).

    From the seed's own stream (``default_rng([seed, 22])``), so the scenario of
    :func:`draw_scenario` is unchanged. The time is ``lead`` before the first reference time
    at which the reference's disc touches the obstacle (the time it passes closest, if it
    never does); earlier than ``ANNOUNCE_EARLIEST``: known from the start (None).
    """
    rng = np.random.default_rng([scen.seed, 22])
    late = rng.random() < ANNOUNCE_PROBABILITY
    index = int(rng.integers(len(scen.obstacles)))
    lead = float(rng.uniform(*ANNOUNCE_LEAD))
    if not late:
        return None
    x, y, radius = scen.obstacles[index]
    t = np.linspace(0.0, DURATION, int(round(DURATION / 0.01)) + 1)
    states, _ = scen.trajectory().sample(t)
    gap = np.hypot(states[:, 0] - x, states[:, 1] - y) - radius - ROBOT_RADIUS
    touching = np.flatnonzero(gap <= 0.0)
    contact = float(t[touching[0]] if touching.size else t[int(np.argmin(gap))])
    when = contact - lead
    return (index, when) if when >= ANNOUNCE_EARLIEST else None


def run_replanning_case(seed: int, bounded: bool = True) -> dict[str, Any]:
    """Run the seed's scenario through the replanning loop; return its ground-truth figures.

    See the module docstring; the controller is the guarded filter with the declared bounds
    (variant 'filter, guarded'), the simulator the bounded (or Gaussian) disturbance of
    :func:`run_one`.
    """
    scen = draw_scenario(seed)
    late = draw_announcement(scen)
    known = [o for j, o in enumerate(scen.obstacles) if late is None or j != late[0]]
    announcements = [] if late is None else \
        [Announcement(late[1], (scen.obstacles[late[0]],))]
    planner = planner_config({'nodes': PLANNER_NODES, 'margin': PLANNER_MARGIN,
                              'robot_radius': ROBOT_RADIUS}, reference=scen.reference(),
                             obstacles=np.array(known, dtype=float).reshape(-1, 3))
    sim = simulator_config(scen.start, scen.seed, scen.bias_v, scen.bias_omega, bounded)
    settings = LoopSettings(arrival_tolerance=ARRIVAL_TOLERANCE,
                            arrival_timeout=ARRIVAL_TIMEOUT)
    wall = time.perf_counter()
    out = run_one_robot(planner, controller_config({}), sim, scen.obstacles, announcements,
                        settings)
    wall = time.perf_counter() - wall
    figures = out.figures()
    figures.update({
        'seed': seed, 'kind': scen.kind, 'bounded': bounded,
        'announced': None if late is None else late[1],
        'on_time': bool(out.arrived and out.lateness <= ARRIVAL_LATENESS),
        'excluded': excluded(scen, out.first_plan) if out.first_plan is not None else
        f'planner refused the layout: {out.replans[0].message}', 'wall': wall,
        'replan_cost_max': max((r.cost for r in out.replans if r.outcome == 'accepted'),
                               default=0.0),
        'failures': [r.message for r in out.replans if r.outcome == 'failed'][:3],
        'stall_sources': sorted({source for _, source in out.stalls}),
    })
    return figures


def aggregate_replanning(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Totals over the runs with replanning (every run counts, excluded ones included)."""
    if not rows:
        return {}
    lateness = [r['lateness'] for r in rows if r['arrived']]
    return {
        'runs': len(rows),
        'on_time': sum(1 for r in rows if r['on_time']),
        'on_time_fraction': sum(1 for r in rows if r['on_time']) / len(rows),
        'arrived': sum(1 for r in rows if r['arrived']),
        'collisions': sum(r['collisions'] for r in rows),
        'runs_with_collision': sum(1 for r in rows if r['collisions']),
        'lane_exits': sum(r['lane_exits'] for r in rows),
        'runs_with_lane_exit': sum(1 for r in rows if r['lane_exits']),
        'min_clearance': min(r['min_clearance'] for r in rows),
        'min_h_lane': min(r['min_h_lane'] for r in rows),
        'update_reduction_median': statistics.median(r['update_reduction'] for r in rows),
        'announced': sum(1 for r in rows if r['announced'] is not None),
        'replans': sum(r['replans'] for r in rows),
        'stalls': sum(r['stalls'] for r in rows),
        'runs_with_stall': sum(1 for r in rows if r['stalls']),
        'runs_with_planner_failure': sum(1 for r in rows if r['planner_failures']),
        'chatter_runs': sum(1 for r in rows if r['chatter']),
        'excluded': sum(1 for r in rows if r['excluded']),
        'unsafe_start': sum(1 for r in rows if r['unsafe_start']),
        'lateness_median': statistics.median(lateness) if lateness else math.nan,
        'lateness_max': max(lateness) if lateness else math.nan,
        'replan_cost_max': max(r['replan_cost_max'] for r in rows),
    }
