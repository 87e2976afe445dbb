"""Perceived obstacles beside announced ones: one world for the planner, and when to replan.

ROS-free. The planner has two obstacle sources (issue 25 item 3): the announced world
(``wmr/obstacles``, the scenario) and the tracks of its own perception
(``wmr/perceived_obstacles``, obstacle_tracker). They are kept apart, so that one never erases
the other, and joined only when a plan is made (:func:`merge`). A tracker republishes its
tracks on every scan with small changes; the planner replans only on a *material* change
(:func:`material_change`): an obstacle that the world of the plan in force does not cover
and that the plan in force comes near (:func:`plan_gaps`).

Rows are ``[x, y, R, vx, vy]`` (eq. (9) with a constant-velocity centre), centres at a node
time ``stamp_ns``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from wmr_common.unicycle import TimedTrajectory

FloatArray = npt.NDArray[np.float64]

#: A new obstacle disc reaching this far beyond every disc planned with is material [m].
COVER_TOLERANCE = 0.1
#: Velocities are compared by where they put a centre this far ahead [s].
VELOCITY_LOOKAHEAD = 2.0


def rows5(rows: npt.ArrayLike) -> FloatArray:
    """Return obstacle rows as an (M, 5) float array (velocity 0 when only [x, y, R])."""
    a = np.asarray(rows, dtype=float)
    if a.size == 0:
        return np.zeros((0, 5))
    a = a.reshape(-1, a.shape[-1])
    if a.shape[1] == 3:
        a = np.column_stack([a, np.zeros((a.shape[0], 2))])
    if a.shape[1] != 5:
        raise ValueError(f'obstacle rows must have 3 or 5 columns, got {a.shape[1]}')
    return a


def propagate(rows: npt.ArrayLike, from_ns: int, to_ns: int) -> FloatArray:
    """Move each centre at its velocity from node time ``from_ns`` to ``to_ns`` [ns]."""
    a = rows5(rows).copy()
    a[:, :2] += a[:, 3:5] * ((to_ns - from_ns) * 1e-9)
    return a


def merge(announced: npt.ArrayLike, announced_ns: int | None, perceived: npt.ArrayLike,
          perceived_ns: int | None, origin_ns: int) -> tuple[FloatArray, int | None]:
    """Join the announced and perceived obstacles into rows at one stamp.

    Parameters
    ----------
    announced : array_like, rows [x, y, R(, vx, vy)]
        Centres at ``announced_ns`` (None: at reference time 0, node time ``origin_ns``).
    perceived : array_like
        Centres at ``perceived_ns`` (ignored when there are none).
    origin_ns : int
        Node time of reference time 0 (the plan's clock origin).

    Returns
    -------
    rows, stamp_ns
        The announced rows followed by the perceived ones; without perceived rows the
        announced ones unchanged with their own stamp, else every centre at ``perceived_ns``.
    """
    ann, per = rows5(announced), rows5(perceived)
    if per.shape[0] == 0 or perceived_ns is None:
        return ann, announced_ns
    ann = propagate(ann, origin_ns if announced_ns is None else announced_ns, perceived_ns)
    return np.vstack([ann, per]), int(perceived_ns)


def plan_gaps(trajectory: TimedTrajectory, origin_ns: int, now_ns: int, rows: npt.ArrayLike,
              stamp_ns: int, robot_radius: float, samples: int = 10) -> FloatArray:
    """Return the least gap ``|p(t) - c_j(t)| - R_j - r`` of a plan to each obstacle [m].

    ``trajectory`` is the plan in force in reference time (reference time 0 at node time
    ``origin_ns``); the gaps are over its rest from node time ``now_ns`` (its end state held
    to ``lookahead`` beyond: none), the obstacles' centres moving from ``stamp_ns`` at their
    velocities, the plan sampled ``samples`` times per interval
    (:meth:`~wmr_common.unicycle.TimedTrajectory.dense`). Shape (M,); ``inf`` when the plan
    has ended.
    """
    obs = rows5(rows)
    now = (now_ns - origin_ns) * 1e-9
    times, dense = trajectory.dense(samples)
    keep = times >= now
    if obs.shape[0] == 0 or not np.any(keep):
        return np.full(obs.shape[0], math.inf)
    times, dense = times[keep], dense[keep]
    ahead = times - (stamp_ns - origin_ns) * 1e-9
    cx = obs[None, :, 0] + obs[None, :, 3] * ahead[:, None]
    cy = obs[None, :, 1] + obs[None, :, 4] * ahead[:, None]
    gap = np.hypot(dense[:, None, 0] - cx, dense[:, None, 1] - cy) - obs[None, :, 2] \
        - robot_radius
    return np.asarray(gap.min(axis=0), dtype=float)


def plan_terms(trajectory: TimedTrajectory, origin_ns: int, now_ns: int, rows: npt.ArrayLike,
               stamp_ns: int, robot_radius: float, margin: float, reference: Any = None,
               goal_tolerance: float = COVER_TOLERANCE) -> dict[str, Any]:
    """Return the keyword arguments of :func:`material_change` about the plan in force.

    ``gaps`` (:func:`plan_gaps`), ``margin`` (the planner's epsilon) and ``short_of_goal``:
    the plan's end more than ``goal_tolerance`` from the end of ``reference`` (when given).
    """
    terms: dict[str, Any] = {'gaps': plan_gaps(trajectory, origin_ns, now_ns, rows, stamp_ns,
                                               robot_radius), 'margin': float(margin)}
    if reference is not None:
        goal = reference.sample(np.array([reference.duration]))[0][0]
        end = trajectory.states[-1]
        terms['short_of_goal'] = bool(math.hypot(end[0] - goal[0], end[1] - goal[1])
                                      > goal_tolerance)
    return terms


def _uncovered(a: FloatArray, b: FloatArray, tolerance: float, lookahead: float
               ) -> npt.NDArray[np.bool_]:
    """Rows of ``a`` that no row of ``b`` covers (see :func:`material_change`), both now."""
    if b.shape[0] == 0:
        return np.ones(a.shape[0], dtype=bool)
    reach = (np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 1] - b[None, :, 1])
             + a[:, None, 2] - b[None, :, 2])
    dv = np.hypot(a[:, None, 3] - b[None, :, 3], a[:, None, 4] - b[None, :, 4])
    covered = (reach <= tolerance) & (dv * lookahead <= tolerance)
    return np.asarray(~np.any(covered, axis=1))


def material_change(planned: npt.ArrayLike | None, planned_ns: int | None,
                    rows: npt.ArrayLike, stamp_ns: int,
                    tolerance: float = COVER_TOLERANCE,
                    lookahead: float = VELOCITY_LOOKAHEAD,
                    gaps: npt.ArrayLike | None = None, margin: float = 0.0,
                    short_of_goal: bool = False) -> bool:
    """Whether perceived ``rows`` (at ``stamp_ns``) need a replan over ``planned``.

    ``planned`` are the perceived rows the plan in force was made with (at ``planned_ns``;
    None: none yet). The change is material when some new obstacle is not covered by one of
    them: with the planned centres moved to ``stamp_ns``, every new disc must lie within a
    planned disc grown by ``tolerance`` (``|c - c'| + R - R' <= tolerance``) and have a
    velocity within ``tolerance / lookahead`` of that disc's. An obstacle that is gone is not
    material (the plan keeps avoiding it, which is safe).

    ``gaps`` (optional, one per row: :func:`plan_gaps` of the plan in force) makes the test
    about the plan: an uncovered obstacle is material only when the plan in force comes
    closer to it than ``margin - tolerance`` (the planner's epsilon of eq. (9) less the
    tolerance). A track's velocity jitters by centimetres per second from scan to scan
    (partial views move its fitted centre), and a new disc far from the plan needs no new
    plan either; a plan the new disc does reach is replanned at once, as without ``gaps``.

    ``short_of_goal``: the plan in force ends more than a tolerance from the goal (an
    obstacle it was planned around stood there). Then a planned obstacle that is gone, has
    shrunk or has moved (no new disc covers it, the test above the other way round) is
    material too: the plan may now reach the goal.
    """
    new = rows5(rows)
    old = None if planned is None or planned_ns is None else \
        propagate(planned, planned_ns, stamp_ns)
    if short_of_goal and old is not None and old.shape[0] and \
            np.any(_uncovered(old, new, tolerance, lookahead)):
        return True
    if new.shape[0] == 0:
        return False
    if gaps is None:
        threat = np.ones(new.shape[0], dtype=bool)
    else:
        g = np.asarray(gaps, dtype=float).reshape(-1)
        if g.shape[0] != new.shape[0]:
            raise ValueError(f'gaps must have one value per obstacle row ({new.shape[0]}), '
                             f'got {g.shape[0]}')
        threat = g < margin - tolerance
    if not np.any(threat):
        return False
    if old is None or old.shape[0] == 0:
        return True
    return bool(np.any(_uncovered(new[threat], old, tolerance, lookahead)))
