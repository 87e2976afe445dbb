"""One run of a sweep, as a worker executes it: plan a layout, run a row, summarise (no ROS).

A worker process (of the local pool, or a Ray worker on any machine) imports only this module
and the cores: the planner (:mod:`wmr_planner.scenario`), the controller
(:class:`~wmr_etc_controller.controller.EtcController`), the simulator
(:class:`~wmr_sim.simulator.Simulator`), the closed loop of :mod:`wmr_bringup.closed_loop` and
the bag toolkit's summary (:func:`wmr_bag.summary.summarize`), which computes the figures of
``summary.json`` from the same series a bag holds (odometry, ground truth, events, the planned
trajectory), so a sweep's figures and a recorded run's are the same definitions.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from typing import Any

import numpy as np

from wmr_bag.summary import RunData, summarize
from wmr_bringup.closed_loop import run_simulated, SimulatedRun
from wmr_common.unicycle import TimedTrajectory
from wmr_etc_controller.controller import EtcController
from wmr_sim.simulator import Simulator

#: summary.json keys that become results.csv columns (the first robot's, as in summary.json).
SUMMARY_COLUMNS = ('collisions', 'min_obstacle_clearance', 'min_h_cbf', 'update_reduction',
                   'rms_tracking_error', 'final_tracking_error', 'max_tracking_error',
                   'rms_heading_error', 'events', 'ticks', 'mean_inter_event_time',
                   'max_inter_event_time')


@dataclasses.dataclass(frozen=True)
class PlanInfo:
    """One robot's plan: the trajectory the controller tracks and the planner's figures."""

    trajectory: TimedTrajectory
    success: bool
    status: str
    cost: float
    min_clearance: float
    solve_time: float


@dataclasses.dataclass(frozen=True)
class PlanOutcome:
    """The plans of one layout (by robot name), or the error that prevented them."""

    layout: str
    plans: dict[str, PlanInfo]
    error: str | None = None


@dataclasses.dataclass(frozen=True)
class PlanTask:
    """Plan every robot of the scenario ``data`` (file ``path`` for relative references)."""

    layout: str
    data: dict
    path: str


@dataclasses.dataclass(frozen=True)
class RunTask:
    """Run one row: the robots' setups (``sweep_params.RobotSetup``) on the layout's plans."""

    run: int
    seed: int
    scenario: str
    layout: str
    setups: tuple[Any, ...]


_BLAS_LIMIT: list[Any] = []


def single_threaded_blas() -> None:
    """Limit BLAS to one thread in this process, once (as ``planner_node`` runs).

    Besides being faster for these small matrices, it makes plans reproducible: SLSQP's
    result depends on the BLAS thread count in the last digits (measured: Fig. 1's cost
    1.20303275412 with one thread, 1.20303275469 with two), so every engine plans with one.
    """
    if not _BLAS_LIMIT:
        from wmr_planner.planning import limit_blas_threads
        _BLAS_LIMIT.append(limit_blas_threads(1))


def worker_identity() -> str:
    """Who ran this: ``ray:<worker id>`` in a Ray worker, else ``pid:<process id>``."""
    ray = sys.modules.get('ray')
    if ray is not None and ray.is_initialized():
        context = ray.get_runtime_context()
        if context.worker.mode == ray.WORKER_MODE:
            return f'ray:{context.get_worker_id()}'
    return f'pid:{os.getpid()}'


def plan_layout(task: PlanTask) -> PlanOutcome:
    """Solve the planning problem (eq. 7-10) of every robot of ``task.data``."""
    from wmr_planner.scenario import parse_scenario

    single_threaded_blas()
    try:
        scenario = parse_scenario(task.data, task.path)
        plans = {}
        for robot in scenario.robots:
            result = scenario.plan(robot.name)
            plans[robot.name] = PlanInfo(result.trajectory, bool(result.success),
                                         str(result.status), float(result.cost),
                                         float(result.min_clearance),
                                         float(result.solve_time))
    except Exception as exc:  # a planner failure is a result of this layout, not a crash
        return PlanOutcome(task.layout, {}, f'planner: {type(exc).__name__}: {exc}')
    return PlanOutcome(task.layout, plans)


def run_data(run: SimulatedRun, trajectory: TimedTrajectory, setup: Any) -> RunData:
    """Return the series a bag of this run would hold, as ``wmr_bag.summary.load_run`` gives.

    Events are stamped with their odometry sample's stamp (no publishing latency), so
    :attr:`RunData.t0` is exactly the run's t0.
    """
    data = RunData()
    data.odom_t = run.odom_t
    data.odom = run.odom
    data.odom_u = run.odom_u
    data.truth_t = run.odom_t
    data.truth = run.truth
    data.collisions = int(run.collisions)
    data.trajectory = trajectory
    data.plan_xy = trajectory.states[:, :2]
    # The trajectory message's obstacles (the announced ones, the planner's): (x, y) at
    # reference time 0 (t0) with (vx, vy).
    rows = np.array(setup.obstacles, dtype=float).reshape(-1, 5)
    known = rows[_announced(setup, rows)]
    data.obstacles = known[:, :3]
    data.obstacle_velocities = known[:, 3:5]
    if setup.known or setup.appear:
        # The simulator's world as sim/obstacles would give it (issue 25): every obstacle,
        # announced or not, counted from the time it appears.
        data.simulator_obstacles = True
        starts = _appear_times(setup, run.t0, len(rows))
        data.obstacle_periods = np.column_stack([
            rows, np.full(len(rows), run.t0), starts, np.full(len(rows), np.inf)])
    data.robot_radius = float(setup.robot_radius)
    data.margin = float(setup.margin)
    events = run.events
    if events:
        data.event_stamp = np.array([e.stamp for e in events])
        data.event_time = np.array([e.time for e in events])
        data.event_dt = np.array([e.inter_event_time for e in events])
        data.event_reason = [e.reason for e in events]
        data.event_error = np.array([e.tracking_error for e in events], dtype=float)
        data.event_h = np.array([e.h_cbf for e in events])
        data.event_u = np.array([[e.v, e.omega] for e in events])
        data.event_infeasible = np.array([bool(getattr(e, 'infeasible', False))
                                          for e in events], dtype=bool)
    if run.critic:
        data.critic_stamp = np.array([c.stamp for c in run.critic])
        data.critic_index = np.array([c.event_index for c in run.critic], dtype=float)
        data.critic_weights = [np.asarray(c.weights, dtype=float) for c in run.critic]
    data.bag_duration = float(run.odom_t[-1] - run.odom_t[0]) if run.odom_t.size else 0.0
    return data


def _announced(setup: Any, rows: np.ndarray) -> np.ndarray:
    """Return the mask of the simulator's obstacles that the planner and the filter know."""
    known = tuple(getattr(setup, 'known', ()))
    if not known:
        return np.ones(len(rows), dtype=bool)
    return np.array(known, dtype=bool)


def _appear_times(setup: Any, t0: float, count: int) -> np.ndarray:
    """Return when each obstacle enters the world: t0 + appear_at, -inf from the start."""
    appear = tuple(getattr(setup, 'appear', ()))
    if not appear:
        return np.full(count, -np.inf)
    return np.array([t0 + a if a >= 0.0 else -np.inf for a in appear], dtype=float)


def simulate_robot(setup: Any, plan: PlanInfo) -> SimulatedRun:
    """Close the loop for one robot on its plan (:func:`run_simulated`).

    The obstacles move as in the node pipeline: the simulator's from their ``(x, y)`` at the
    start of the trajectory (t0, the simulator's clock at the first sample), and the safety
    filter's are the trajectory message's, ``(x, y, R, vx, vy)`` at reference time 0.
    """
    rows = np.array(setup.obstacles, dtype=float).reshape(-1, 5)
    simulator = Simulator(setup.sim)
    t0 = simulator.time
    appear = _appear_times(setup, t0, len(rows)) if setup.appear else None
    simulator.set_obstacles(rows[:, :3], rows[:, 3:5], t0, appear=appear)
    controller = EtcController(setup.controller)
    # The safety filter's obstacles, as controller_node gets them: the trajectory message's
    # (the scenario's announced ones, from the planner) and its own obstacles parameter; an
    # unannounced obstacle (known: false) is the simulator's only.
    controller.set_obstacles('trajectory', [tuple(row) for row in
                                            rows[_announced(setup, rows)].tolist()])
    if setup.controller_obstacles:
        controller.set_obstacles('parameter', list(setup.controller_obstacles))
    return run_simulated(controller, simulator, plan.trajectory, setup.odom_every,
                         robot_radius=setup.robot_radius)


def run_robot(setup: Any, plan: PlanInfo) -> dict[str, Any]:
    """Close the loop for one robot on its plan; return its summary (summary.json's keys)."""
    run = simulate_robot(setup, plan)
    summary = summarize(run_data(run, plan.trajectory, setup), setup.lane_half_width)
    summary['commands'] = int(run.commands)
    summary['done'] = bool(run.done)
    summary['plan'] = {'success': plan.success, 'status': plan.status, 'cost': plan.cost,
                       'min_clearance': plan.min_clearance, 'solve_time': plan.solve_time}
    return summary


def run_task(task: RunTask, plans: PlanOutcome) -> dict[str, Any]:
    """Run one row on its layout's plans; return its per-run summary (JSON-friendly).

    The summary has summary.json's layout: the first robot's figures at the top level and every
    robot under ``robots``; plus ``run``, ``seed``, ``completed``, ``error`` (None, or why the
    run could not be made: no plan, no safe plan, an exception), ``wall_time`` and
    ``cpu_time`` [s], ``worker`` and ``worker_code`` (where this module was loaded from: in a
    Ray worker, the copy shipped by the runtime_env).
    """
    single_threaded_blas()
    started, cpu = time.perf_counter(), time.process_time()
    result: dict[str, Any] = {'scenario': task.scenario, 'run': task.run, 'seed': task.seed}
    error = plans.error
    robots: dict[str, dict] = {}
    if error is None:
        try:
            for setup in task.setups:
                plan = plans.plans[setup.name]
                if not plan.success:
                    error = f'{setup.name}: the planner found no safe path: {plan.status}'
                    break
                robots[setup.name] = run_robot(setup, plan)
        except Exception as exc:  # keep the sweep going; the row says what happened
            error = f'{type(exc).__name__}: {exc}'
    completed = error is None and all(s.get('done') for s in robots.values())
    first = robots[task.setups[0].name] if robots and error is None else {}
    result.update(completed=completed, error=error, **first, robots=robots,
                  wall_time=time.perf_counter() - started,
                  cpu_time=time.process_time() - cpu, worker=worker_identity(),
                  worker_code=os.path.dirname(os.path.abspath(__file__)))
    return result
