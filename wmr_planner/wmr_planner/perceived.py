"""Perceived obstacles beside announced ones: one world for the planner, and when to replan.

ROS-free. The planner has two obstacle sources (issue 25 item 3): the announced world
(``wmr/obstacles``, the scenario) and the tracks of its own perception
(``wmr/perceived_obstacles``, obstacle_tracker). They are kept apart, so that one never erases
the other, and joined only when a plan is made (:func:`merge`). A tracker republishes its
tracks on every scan with small changes; the planner replans only on a *material* change
(:func:`material_change`): an obstacle that the world of the plan in force does not cover.

Rows are ``[x, y, R, vx, vy]`` (eq. (9) with a constant-velocity centre), centres at a node
time ``stamp_ns``.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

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


def material_change(planned: npt.ArrayLike | None, planned_ns: int | None,
                    rows: npt.ArrayLike, stamp_ns: int,
                    tolerance: float = COVER_TOLERANCE,
                    lookahead: float = VELOCITY_LOOKAHEAD) -> bool:
    """Whether perceived ``rows`` (at ``stamp_ns``) need a replan over ``planned``.

    ``planned`` are the perceived rows the plan in force was made with (at ``planned_ns``;
    None: none yet). The change is material when some new obstacle is not covered by one of
    them: with the planned centres moved to ``stamp_ns``, every new disc must lie within a
    planned disc grown by ``tolerance`` (``|c - c'| + R - R' <= tolerance``) and have a
    velocity within ``tolerance / lookahead`` of that disc's. An obstacle that is gone is not
    material (the plan keeps avoiding it, which is safe).
    """
    new = rows5(rows)
    if new.shape[0] == 0:
        return False
    if planned is None or planned_ns is None:
        return True
    old = propagate(planned, planned_ns, stamp_ns)
    if old.shape[0] == 0:
        return True
    reach = (np.hypot(new[:, None, 0] - old[None, :, 0], new[:, None, 1] - old[None, :, 1])
             + new[:, None, 2] - old[None, :, 2])
    dv = np.hypot(new[:, None, 3] - old[None, :, 3], new[:, None, 4] - old[None, :, 4])
    covered = (reach <= tolerance) & (dv * lookahead <= tolerance)
    return not bool(np.all(np.any(covered, axis=1)))
