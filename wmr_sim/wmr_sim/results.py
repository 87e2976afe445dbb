"""What the simulator reports and accepts: command status, collisions, contacts, obstacles.

The small value types of :class:`wmr_sim.simulator.Simulator` (no rclpy): the status of a
command against U_c of eq. (6), a collision onset with an obstacle of eq. (9) (at its true,
possibly moving, centre), a contact onset with another robot's disc, the result of one step,
and the normalisation of obstacle inputs (CircleObstacle objects or ``[x, y, R]`` rows).
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any, Iterable, Sequence

import numpy as np
import numpy.typing as npt

from wmr_common.unicycle import CircleObstacle


class CommandStatus(enum.Enum):
    """What :meth:`Simulator.set_command` did with a command."""

    ACCEPTED = 'accepted'
    """The command lies in U_c of eq. (6) and is held as it is."""
    SATURATED = 'saturated'
    """The command is held; it lies outside U_c and is clipped onto it when applied."""
    REJECTED = 'rejected'
    """NaN or infinite: ignored, the last good command stays held."""


@dataclasses.dataclass(frozen=True)
class Collision:
    """The onset of an overlap between the robot disc and one obstacle.

    Attributes
    ----------
    time : float
        Simulation time of the step at which the overlap began [s].
    position : tuple of float
        Robot centre ``(x, y)`` at that step [m].
    obstacle : CircleObstacle
        The obstacle that is hit.
    depth : float
        Penetration ``R + r - |p - c|`` at that step [m], > 0.
    centre : tuple of float, optional
        The obstacle's centre at that step [m] (it differs from ``obstacle.x, .y`` for a
        moving obstacle).
    """

    time: float
    position: tuple[float, float]
    obstacle: CircleObstacle
    depth: float
    centre: tuple[float, float] | None = None


@dataclasses.dataclass(frozen=True)
class RobotContact:
    """The onset of an overlap between the robot disc and another robot's disc.

    Attributes
    ----------
    time : float
        Simulation time of the step at which the overlap began [s].
    other : str
        The other robot's name.
    position, other_position : tuple of float
        Both centres at that step [m].
    depth : float
        Penetration ``r + r_i - |p - p_i|`` [m], > 0.
    """

    time: float
    other: str
    position: tuple[float, float]
    other_position: tuple[float, float]
    depth: float


@dataclasses.dataclass(frozen=True)
class StepResult:
    """What happened during one physics step (see :meth:`Simulator.step`).

    Attributes
    ----------
    collisions : tuple of Collision
        Collision onsets at the end of the step (usually empty).
    timed_out : bool
        True on the step at which the command timeout expired and the held command was
        replaced by a stop.
    robot_contacts : tuple of RobotContact
        Onsets of contact with other robots at the end of the step.
    """

    collisions: tuple[Collision, ...] = ()
    timed_out: bool = False
    robot_contacts: tuple[RobotContact, ...] = ()


#: The result of a step in which nothing happened (shared, compared by identity).
QUIET = StepResult()


def as_obstacles(obstacles: Iterable[CircleObstacle] | npt.ArrayLike
                 ) -> tuple[CircleObstacle, ...]:
    """Normalise obstacles (CircleObstacle objects or rows ``[x, y, R]``) to a tuple."""
    if isinstance(obstacles, np.ndarray) or (
            isinstance(obstacles, Sequence) and len(obstacles) > 0
            and not isinstance(obstacles[0], CircleObstacle)):
        rows = np.asarray(obstacles, dtype=float)
        if rows.size == 0:
            return ()
        if rows.ndim != 2 or rows.shape[1] != 3:
            raise ValueError(f'obstacles must have shape (M, 3) [x, y, R], got {rows.shape}')
        return tuple(CircleObstacle(float(x), float(y), float(r)) for x, y, r in rows)
    result = []
    for o in obstacles:  # type: ignore[union-attr]  # not an array here: checked above
        if not isinstance(o, CircleObstacle):
            raise ValueError(f'obstacles must be CircleObstacle objects or [x, y, R] rows, '
                             f'got {o!r}')
        result.append(o)
    return tuple(result)


def report_lines(result: Any, sim: Any, stamp: float) -> list[str]:
    """Return the warnings of one step's ``result`` of ``sim`` (a Simulator) at ``stamp`` [s].

    One line per collision onset with an obstacle and per contact onset with another robot
    (where, with what, how deep), and one when the command timed out.
    """
    r = sim.config.robot_radius
    lines = [f'collision {sim.collision_count}: robot disc (r = {r:g} m) at '
             f'({c.position[0]:.3f}, {c.position[1]:.3f}) overlaps obstacle at '
             f'({c.obstacle.x:g}, {c.obstacle.y:g}) R = {c.obstacle.radius:g} m by '
             f'{c.depth:.4f} m (stamp {stamp:.3f} s)' for c in result.collisions]
    lines += [f'robot collision {sim.robot_collision_count}: robot disc (r = {r:g} m) at '
              f'({c.position[0]:.3f}, {c.position[1]:.3f}) overlaps {c.other} at '
              f'({c.other_position[0]:.3f}, {c.other_position[1]:.3f}) by {c.depth:.4f} m '
              f'(stamp {stamp:.3f} s)' for c in result.robot_contacts]
    if result.timed_out:
        lines.append(f'no good cmd_vel for {sim.config.command_timeout:g} s (cmd_vel_timeout): '
                     'stopping the robot until the next command')
    return lines
