"""What a run failed to do, from its bag: stalls, chatter, planner failures, infeasible time.

The findings of issue 22 item 5 (a run tells the truth), each one a problem line of the
summary (:func:`wmr_bag.summary.summarize`) when it is non-zero or true. ROS-free: they are
computed from a :class:`~wmr_bag.summary.RunData`. Times are on the trajectory clock
``tau = stamp - t0`` (the summary's module docstring) unless said otherwise.

- **stall** (issue 22 item 4): the robot's speed below :data:`STALL_SPEED` for more than
  :data:`STALL_MIN_TIME` while its reference moves (the plan in force has ``|v_d| >=``
  :data:`STALL_SPEED`). Measured from the ground truth (``sim/ground_truth``, odometry if
  there is none), the speed of each sample interval its exact chord ``|p_{k+1} - p_k| /
  (t_{k+1} - t_k)``, so a stall is found even when the controller says nothing; the
  controller's own ``stall`` events (``wmr/events``) are counted with the measured stall they
  fall in (from its start to :data:`STALL_MIN_TIME` after its end), and those that fall in
  none as stalls of their own (their time unknown: the ground truth shows the robot moving).
  A stall longer than :data:`STALL_PROBLEM_TIME` is said to be so.
- **chatter**: runs of one-tick events, consecutive events one odometry period apart (at
  most 1.5 median periods), lasting more than :data:`CHATTER_MIN_TIME` from the first event
  of the run to its last.
- **filter infeasible time**: the time the safety filter's fallback command was in force:
  every event flagged ``infeasible`` (TriggerEvent.infeasible, 2026-12-23), or with reason
  ``infeasible`` (older bags), holds from its time until the next event (the last one until
  the last odometry sample).
- **planner failures**: ``wmr/planner_status`` messages in state REFUSED or FAILED, with the
  planner's message; null for a bag without the topic (recorded before 2026-12-23).
- **final goal distance**: the distance of the robot's last ground-truth position from the
  end pose of the plan in force (the last state of the composite of
  :func:`wmr_bag.summary.plan_in_force`), exact: the plan's last node is the exact roll-out
  of its controls.
- **collisions** (:func:`collision_problems`): the simulator's counts (``sim/collisions``
  with obstacles, ``sim/robot_collisions`` with another robot's disc) are a problem line
  each when non-zero, the obstacles' with the least obstacle clearance of the ground truth
  (:func:`wmr_bag.clearance.obstacle_clearance`) and when it was. The lines start with
  :data:`COLLISION_PROBLEM` and :data:`ROBOT_COLLISION_PROBLEM`, so that ``--strict`` can
  tell that the problems already say it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import numpy.typing as npt

from wmr_bag.clearance import obstacle_clearance

FloatArray = npt.NDArray[np.float64]

#: A robot slower than this [m/s] while its reference is faster is standing (issue 22 item 4).
STALL_SPEED = 0.05
#: ... for longer than this [s] is a stall.
STALL_MIN_TIME = 1.0
#: A stall longer than this [s] is said to be so in its problem line (issue 22 item 5).
STALL_PROBLEM_TIME = 2.0
#: Runs of one-tick events longer than this [s] are chatter.
CHATTER_MIN_TIME = 0.5
#: A robot that ends farther than this [m] from the end of the plan in force has not arrived.
GOAL_TOLERANCE = 0.1
#: PlannerStatus states that are failures (wmr_interfaces/msg/PlannerStatus).
PLANNER_REFUSED, PLANNER_FAILED = 2, 5
PLANNER_STATE_NAMES = {0: 'IDLE', 1: 'PLANNED', 2: 'REFUSED', 3: 'RECOVERING', 4: 'ARRIVED',
                       5: 'FAILED'}
#: How the problem lines of the simulator's collision counts start (:func:`collision_problems`).
COLLISION_PROBLEM = 'collision: '
ROBOT_COLLISION_PROBLEM = 'robot collision: '


@dataclasses.dataclass
class Stall:
    """One stall: trajectory times of its start and end [s] (None: reported only)."""

    start: float | None
    end: float | None
    events: int = 0            # the controller's 'stall' events that belong to it
    at: float | None = None    # the first such event's time [s]

    @property
    def duration(self) -> float:
        """Measured duration [s] (0 for a stall only the controller reported)."""
        return 0.0 if self.start is None or self.end is None else self.end - self.start


def _runs(mask: npt.NDArray[np.bool_]) -> list[tuple[int, int]]:
    """Return ``(first, last)`` index pairs of the runs of True in ``mask`` (inclusive)."""
    if mask.size == 0:
        return []
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    edges = np.diff(padded)
    return list(zip(np.flatnonzero(edges == 1).tolist(),
                    (np.flatnonzero(edges == -1) - 1).tolist()))


def measured_stalls(run: Any) -> list[tuple[float, float]]:
    """Ground-truth stalls ``(start, end)`` [s, trajectory clock] (module docstring)."""
    t0 = run.t0
    path, stamps = (run.truth, run.truth_t) if run.truth.size else (run.odom, run.odom_t)
    if t0 is None or run.trajectory is None or stamps.size < 2:
        return []
    tau = stamps - t0
    dt = np.diff(tau)
    ok = dt > 0
    speed = np.full(dt.shape, np.inf)
    speed[ok] = np.hypot(*np.diff(path[:, :2], axis=0)[ok].T) / dt[ok]
    mid = 0.5 * (tau[:-1] + tau[1:])
    _, controls = run.trajectory.sample(mid)
    inside = (mid >= float(run.trajectory.t[0])) & (mid <= float(run.trajectory.t[-1]))
    slow = ok & inside & (speed < STALL_SPEED) & (np.abs(controls[:, 0]) >= STALL_SPEED)
    return [(float(tau[a]), float(tau[b + 1])) for a, b in _runs(slow)
            if tau[b + 1] - tau[a] > STALL_MIN_TIME]


def stalls(run: Any) -> list[Stall]:
    """Every stall: measured ones with their controller events, then reported-only ones."""
    found = [Stall(a, b) for a, b in measured_stalls(run)]
    alone: list[Stall] = []
    for time, reason in zip(run.event_time, run.event_reason):
        if reason != 'stall':
            continue
        time = float(time)
        home = next((s for s in found if s.start is not None and s.end is not None
                     and s.start - 1e-6 <= time <= s.end + STALL_MIN_TIME), None)
        if home is None and alone and alone[-1].at is not None \
                and time - alone[-1].at <= STALL_MIN_TIME + 0.5:
            home = alone[-1]             # repeated reports of one stall
        if home is None:
            home = Stall(None, None)
            alone.append(home)
        home.events += 1
        home.at = time if home.at is None else home.at
    return found + alone


def stall_problem(stall: Stall) -> str:
    """Return the problem line of one stall."""
    told = (f'; the controller reported it ({stall.events} stall event(s))' if stall.events
            else '; the controller did not report it')
    if stall.start is None:
        return (f'stall: the controller reported a stall at tau {stall.at:.3f} s '
                f'({stall.events} event(s)); the ground truth shows no stop longer than '
                f'{STALL_MIN_TIME:g} s there')
    longer = (f' (longer than {STALL_PROBLEM_TIME:g} s)'
              if stall.duration > STALL_PROBLEM_TIME else '')
    return (f'stall: the robot stood (slower than {STALL_SPEED:g} m/s) for '
            f'{stall.duration:.2f} s{longer} from tau {stall.start:.3f} s while its '
            f'reference moved' + told)


def event_order(run: Any) -> npt.NDArray[np.intp]:
    """Return the indices of the events in time order."""
    return np.argsort(run.event_time, kind='stable')


def chatter_runs(run: Any) -> list[tuple[float, float, int]]:
    """Return the runs of one-tick events longer than :data:`CHATTER_MIN_TIME`: (start, end, n)."""
    if run.event_time.size < 2 or run.odom_t.size < 2:
        return []
    period = float(np.median(np.diff(run.odom_t)))
    if not period > 0:
        return []
    times = run.event_time[event_order(run)]
    one_tick = np.diff(times) <= 1.5 * period
    out = []
    for a, b in _runs(one_tick):           # pair k joins events k and k + 1
        start, end = float(times[a]), float(times[b + 1])
        if end - start > CHATTER_MIN_TIME:
            out.append((start, end, b - a + 2))
    return out


def infeasible_flags(run: Any) -> npt.NDArray[np.bool_]:
    """Per event: the safety filter used its fallback (the flag, or the old reason)."""
    flags = np.asarray(getattr(run, 'event_infeasible', np.zeros(0)), dtype=bool)
    if flags.shape != run.event_time.shape:
        flags = np.zeros(run.event_time.shape, dtype=bool)
    return flags | np.array([r == 'infeasible' for r in run.event_reason], dtype=bool
                            ).reshape(run.event_time.shape)


def infeasible_time(run: Any) -> float | None:
    """Time [s] the filter's fallback command was in force (module docstring); None: no events."""
    if run.event_time.size == 0:
        return None
    order = event_order(run)
    times, flags = run.event_time[order], infeasible_flags(run)[order]
    t0 = run.t0
    last = float(run.odom_t[-1] - t0) if run.odom_t.size and t0 is not None else times[-1]
    ends = np.concatenate([times[1:], [max(last, float(times[-1]))]])
    return float(np.sum((ends - times)[flags]))


def planner_failures(run: Any) -> list[tuple[float, int, str, str]]:
    """Return the REFUSED and FAILED states ``(stamp, state, reason, message)``, in order."""
    return [row for row in (getattr(run, 'planner_status', None) or [])
            if row[1] in (PLANNER_REFUSED, PLANNER_FAILED)]


def planner_problems(run: Any) -> list[str]:
    """Problem lines of the planner failures, one per (state, reason), with the first message."""
    t0 = run.t0
    groups: dict[tuple[int, str], list[tuple[float, int, str, str]]] = {}
    for row in planner_failures(run):
        groups.setdefault((row[1], row[2]), []).append(row)
    lines = []
    for (state, reason), rows in groups.items():
        stamp, _, _, message = rows[0]
        when = f'tau {stamp - t0:.3f} s' if t0 is not None else f'stamp {stamp:.3f} s'
        name = PLANNER_STATE_NAMES.get(state, str(state))
        lines.append(f'planner {name}' + (f' ({reason})' if reason else '')
                     + (f' {len(rows)} times, first' if len(rows) > 1 else '')
                     + f' at {when}: {message or "(no message)"}')
    return lines


def final_goal_distance(run: Any) -> float | None:
    """Distance [m] of the last ground-truth position from the plan in force's end pose."""
    path = run.truth if run.truth.size else run.odom
    if run.trajectory is None or path.size == 0:
        return None
    end = run.trajectory.states[-1]
    return float(math.hypot(path[-1, 0] - end[0], path[-1, 1] - end[1]))


def findings(run: Any) -> tuple[dict[str, Any], list[str]]:
    """Return the finding keys of the summary and their problem lines."""
    found = stalls(run)
    chatter = chatter_runs(run)
    infeasible = infeasible_time(run)
    failures = (None if getattr(run, 'planner_status', None) is None
                else len(planner_failures(run)))
    goal = final_goal_distance(run)
    gap = plan_end_gap(run)
    keys = {
        'stalls': len(found),
        'stall_time': float(sum(s.duration for s in found)),
        'chatter': len(chatter),
        'chatter_time': float(sum(b - a for a, b, _ in chatter)),
        'planner_failures': failures,
        'filter_infeasible_time': infeasible,
        'final_goal_distance': goal,
        'plan_end_gap': gap,
    }
    lines = [stall_problem(s) for s in found]
    lines += [f'chatter: {n} events on consecutive odometry ticks for {b - a:.2f} s from tau '
              f'{a:.3f} s' for a, b, n in chatter]
    lines += planner_problems(run)
    lines += collision_problems(run)
    if infeasible:
        count = int(np.count_nonzero(infeasible_flags(run)))
        lines.append(f'filter infeasible: the safety filter found no admissible input at '
                     f'{count} event(s); its fallback command was in force for '
                     f'{infeasible:.3f} s')
    if goal is not None and goal > GOAL_TOLERANCE:
        end = run.trajectory.states[-1]
        lines.append(f'not arrived: the robot ends {goal:.3f} m from the end of the plan in '
                     f'force ({end[0]:.3f}, {end[1]:.3f}), more than {GOAL_TOLERANCE:g} m')
    if gap is not None and gap > PLAN_END_TOLERANCE:
        lines.append(f'plan short of its reference: the plan in force ends {gap:.3f} m from '
                     f"the reference's end, more than {PLAN_END_TOLERANCE:g} m (a local "
                     'minimum of the planner, or an end the obstacles block)')
    return keys, lines


#: A plan that ends farther than this from its reference's end is a problem [m].
PLAN_END_TOLERANCE = 0.5


def plan_end_gap(run: Any) -> float | None:
    """Distance of the plan in force's end from its reference's end [m] (None: unknown).

    The robot can arrive at the end of a plan that itself stops short of, or far from, the
    reference (a local minimum of (7)-(10)); this says so.
    """
    trajectory = getattr(run, 'trajectory', None)
    reference = getattr(run, 'reference_xy', None)
    if trajectory is None or reference is None or len(reference) == 0:
        return None
    end = np.asarray(trajectory.states, dtype=float)[-1, :2]
    return float(np.hypot(*(end - np.asarray(reference, dtype=float)[-1])))


def collision_problems(run: Any) -> list[str]:
    """Problem lines of the simulator's collision counts, one per kind when non-zero.

    Each with the count and when it rose (the run's ``collision_onsets``,
    ``robot_collision_onsets``: the stamps of the samples recorded with each rise, when the
    run came from a bag). Obstacles (``sim/collisions``): also the least clearance of the
    robot disc from the obstacles in force over the ground truth (odometry if there is none)
    and when (:func:`wmr_bag.clearance.obstacle_clearance`, the summary's
    ``min_obstacle_clearance``). Robots (``sim/robot_collisions``): the count and when only
    (the other robots' paths are not in this robot's summary).
    """
    lines = []
    t0 = run.t0
    count = getattr(run, 'collisions', None)
    if count:
        text = (f'{COLLISION_PROBLEM}the simulator counted {count} collision(s) with obstacles '
                '(sim/collisions)' + _onsets(getattr(run, 'collision_onsets', None), t0))
        stamps, gaps = obstacle_clearance(run)
        if gaps.size and np.any(np.isfinite(gaps)):
            k = int(np.argmin(gaps))
            when = (f'tau {stamps[k] - t0:.3f} s' if t0 is not None
                    else f'stamp {stamps[k]:.3f} s')
            source = 'ground truth' if run.truth.size else 'odometry'
            text += f'; least obstacle clearance {gaps[k]:.3f} m at {when} ({source})'
        else:
            text += '; the bag holds no obstacle to measure the clearance against'
        lines.append(text)
    count = getattr(run, 'robot_collisions', None)
    if count:
        lines.append(f"{ROBOT_COLLISION_PROBLEM}the simulator counted {count} contact(s) with "
                     "another robot's disc (sim/robot_collisions)"
                     + _onsets(getattr(run, 'robot_collision_onsets', None), t0))
    return lines


#: At most this many onset times are listed in a collision line.
_MAX_ONSETS = 5


def _onsets(stamps: list[float] | None, t0: float | None) -> str:
    """``, rising at tau a, b, ... s`` of a collision line (empty without onset times)."""
    if not stamps:
        return ''
    origin, clock = (t0, 'tau') if t0 is not None else (0.0, 'stamp')
    listed = ', '.join(f'{stamp - origin:.3f}' for stamp in stamps[:_MAX_ONSETS])
    more = f' (+{len(stamps) - _MAX_ONSETS} more)' if len(stamps) > _MAX_ONSETS else ''
    return f', rising at {clock} {listed} s{more}'
