"""A small planar TF buffer: ``map``, ``odom`` and ``base_link`` for nodes without tf2_ros.

tf2_ros's Python bindings are not on PyPI. A wheeled robot in a plane needs only SE(2): each
transform is ``(x, y, yaw)`` of a child frame in its parent, as ``/tf`` and ``/tf_static``
carry them (``geometry_msgs/TransformStamped``: the child's origin and orientation in the
parent). :class:`FrameBuffer` stores them (static ones forever, dynamic ones for ``history``
seconds, interpolated between stamps), and answers "where is this pose of frame A in frame B"
by composing the transforms along the tree. A frame it cannot connect, or a time outside
what it holds, raises :class:`FrameError` with a one-line reason; nothing is ever silently
reinterpreted.

Conventions (those of tf2): ``lookup(target, source)`` returns ``T_target_source``, the pose
of ``source``'s origin in ``target``; a point ``p_s`` in ``source`` is ``T_target_source *
p_s`` in ``target``.
"""

from __future__ import annotations

import bisect
import collections
import dataclasses
import math

import numpy as np
import numpy.typing as npt

from wmr_common.unicycle import FloatArray, TimedTrajectory


class FrameError(ValueError):
    """A transform the buffer cannot give (the message says which frames and why)."""


@dataclasses.dataclass(frozen=True)
class Pose2D:
    """A planar rigid transform / pose: ``(x, y)`` [m] and ``yaw`` [rad]."""

    x: float
    y: float
    yaw: float

    def compose(self, other: Pose2D) -> Pose2D:
        """``self * other``: ``other`` expressed in the frame ``self`` maps from."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose2D(self.x + c * other.x - s * other.y, self.y + s * other.x + c * other.y,
                      math.remainder(self.yaw + other.yaw, 2.0 * math.pi))

    def inverse(self) -> Pose2D:
        """Return the inverse transform."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return Pose2D(-c * self.x - s * self.y, s * self.x - c * self.y, -self.yaw)

    def apply(self, points: FloatArray) -> FloatArray:
        """Map points of shape (..., 2) through this transform."""
        pts = np.asarray(points, dtype=float)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        out = np.empty_like(pts)
        out[..., 0] = self.x + c * pts[..., 0] - s * pts[..., 1]
        out[..., 1] = self.y + s * pts[..., 0] + c * pts[..., 1]
        return out


IDENTITY = Pose2D(0.0, 0.0, 0.0)


class FrameBuffer:
    """Planar transforms of a frame tree, static and timed (see the module docstring).

    Parameters
    ----------
    history : float
        How long dynamic transforms are kept [s], positive.
    tolerance : float
        How far past the newest (or before the oldest) stamp of a dynamic transform a lookup
        may reach, using that transform as it is [s].
    """

    def __init__(self, history: float = 10.0, tolerance: float = 0.5) -> None:
        if not (math.isfinite(history) and history > 0.0):
            raise ValueError(f'history must be positive, got {history!r}')
        if not (math.isfinite(tolerance) and tolerance >= 0.0):
            raise ValueError(f'tolerance must be >= 0, got {tolerance!r}')
        self.history = history
        self.tolerance = tolerance
        # child -> (parent, static transform) or (parent, [(stamp, Pose2D), ...]).
        self._parent: dict[str, str] = {}
        self._static: dict[str, Pose2D] = {}
        self._timed: dict[str, collections.deque[tuple[float, Pose2D]]] = {}

    def set_transform(self, parent: str, child: str, pose: Pose2D, stamp: float = 0.0,
                      static: bool = False) -> None:
        """Store ``T_parent_child`` (``static``: for all time; else at ``stamp`` [s]).

        Raises
        ------
        FrameError
            For an empty or equal frame name, a non-finite pose, or a second parent of
            ``child`` (a frame has one parent, as in tf2).
        """
        parent, child = parent.lstrip('/'), child.lstrip('/')
        if not parent or not child or parent == child:
            raise FrameError(f'transform {parent!r} -> {child!r}: frames must be two '
                             'different non-empty names')
        if not all(math.isfinite(v) for v in (pose.x, pose.y, pose.yaw, stamp)):
            raise FrameError(f'transform {parent!r} -> {child!r} has a NaN or infinite value')
        known = self._parent.get(child)
        if known is not None and known != parent:
            raise FrameError(f'frame {child!r} already has parent {known!r}; a transform '
                             f'from {parent!r} would make a second one')
        self._parent[child] = parent
        if static:
            self._static[child] = pose
            self._timed.pop(child, None)
            return
        self._static.pop(child, None)
        samples = self._timed.setdefault(child, collections.deque())
        if samples and stamp < samples[-1][0]:
            # Out of order (a reordered message): insert it in place.
            items = list(samples)
            bisect.insort(items, (stamp, pose), key=lambda item: item[0])
            samples.clear()
            samples.extend(items)
        else:
            samples.append((stamp, pose))
        while samples and samples[-1][0] - samples[0][0] > self.history:
            samples.popleft()

    @property
    def frames(self) -> set[str]:
        """Every frame the buffer knows."""
        return set(self._parent) | set(self._parent.values())

    def _edge(self, child: str, time: float | None) -> Pose2D:
        """``T_parent_child`` at ``time`` (None: the newest)."""
        if child in self._static:
            return self._static[child]
        samples = self._timed[child]
        if time is None:
            return samples[-1][1]
        stamps = [s for s, _ in samples]
        k = bisect.bisect_left(stamps, time)
        if k < len(stamps) and stamps[k] == time:
            return samples[k][1]
        if k == 0 or k == len(stamps):
            nearest = samples[0] if k == 0 else samples[-1]
            if abs(nearest[0] - time) <= self.tolerance:
                return nearest[1]
            raise FrameError(
                f'transform {self._parent[child]!r} -> {child!r} is known for '
                f'[{stamps[0]:.3f}, {stamps[-1]:.3f}] s, not at {time:.3f} s')
        (t0, a), (t1, b) = samples[k - 1], samples[k]
        w = (time - t0) / (t1 - t0)
        dyaw = math.remainder(b.yaw - a.yaw, 2.0 * math.pi)
        return Pose2D(a.x + w * (b.x - a.x), a.y + w * (b.y - a.y),
                      math.remainder(a.yaw + w * dyaw, 2.0 * math.pi))

    def _to_root(self, frame: str, time: float | None) -> tuple[str, Pose2D]:
        """Return the root of ``frame``'s tree and ``T_root_frame``."""
        pose, seen = IDENTITY, {frame}
        while frame in self._parent:
            pose = self._edge(frame, time).compose(pose)
            frame = self._parent[frame]
            if frame in seen:
                raise FrameError(f'the transforms form a loop through {frame!r}')
            seen.add(frame)
        return frame, pose

    def lookup(self, target: str, source: str, time: float | None = None) -> Pose2D:
        """``T_target_source`` at ``time`` [s] (None: the newest transforms).

        Raises
        ------
        FrameError
            When the frames are not connected, unknown, or not known at ``time``.
        """
        target, source = target.lstrip('/'), source.lstrip('/')
        if target == source:
            return IDENTITY
        for name in (target, source):
            if name not in self.frames:
                known = ', '.join(sorted(self.frames)) or 'none'
                raise FrameError(f'frame {name!r} is unknown (known frames: {known})')
        root_t, t_root_target = self._to_root(target, time)
        root_s, t_root_source = self._to_root(source, time)
        if root_t != root_s:
            raise FrameError(f'frames {target!r} and {source!r} are not connected (their '
                             f'trees end in {root_t!r} and {root_s!r})')
        return t_root_target.inverse().compose(t_root_source)

    def to_frame(self, target: str, frame_id: str, what: str) -> Pose2D | None:
        """``T_target_frame_id`` for a message ``what`` (None: already in ``target``).

        An empty ``frame_id`` is taken as ``target`` (the message names no frame).

        Raises
        ------
        FrameError
            One line naming ``what``, both frames and why no transform exists.
        """
        if not frame_id or frame_id.lstrip('/') == target.lstrip('/'):
            return None
        try:
            return self.lookup(target, frame_id)
        except FrameError as exc:
            raise FrameError(f'{what} in frame {frame_id!r}, not the planning frame '
                             f'{target!r}, and no transform: {exc}') from None

    def transform_pose(self, target: str, source: str, pose: Pose2D,
                       time: float | None = None) -> Pose2D:
        """Express a pose given in ``source`` in ``target``."""
        return self.lookup(target, source, time).compose(pose)


def transform_trajectory(trajectory: TimedTrajectory, pose: Pose2D) -> TimedTrajectory:
    """Express ``trajectory`` (given in frame S) in frame T, ``pose = T_T_S``.

    A rigid motion maps solutions of eq. (1) to solutions with the same controls: positions
    are mapped, headings turned by ``pose.yaw``; times and controls are unchanged.
    """
    states = np.array(trajectory.states, dtype=float, copy=True)
    states[:, :2] = pose.apply(states[:, :2])
    states[:, 2] = states[:, 2] + pose.yaw
    return TimedTrajectory(np.asarray(trajectory.t, dtype=float), states,
                           np.asarray(trajectory.controls, dtype=float))


def transform_obstacle_rows(rows: npt.ArrayLike, pose: Pose2D) -> FloatArray:
    """Express obstacle rows ``[x, y, R(, vx, vy)]`` of frame S in frame T (``T_T_S``).

    Centres are mapped, velocities turned; radii are unchanged.
    """
    out = np.array(rows, dtype=float, copy=True)
    if out.size == 0:
        return out.reshape(0, max(out.shape[-1] if out.ndim == 2 else 3, 3))
    out[:, :2] = pose.apply(out[:, :2])
    if out.shape[1] >= 5:
        c, s = math.cos(pose.yaw), math.sin(pose.yaw)
        vx, vy = out[:, 3].copy(), out[:, 4].copy()
        out[:, 3], out[:, 4] = c * vx - s * vy, s * vx + c * vy
    return out
