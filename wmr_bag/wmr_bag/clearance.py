"""Obstacles in force at each sample of a run and its clearance from them (no rclpy).

The definitions are those of :mod:`wmr_bag.summary` (its module docstring: min obstacle
clearance): each sample is measured against the obstacle set in force at it, each obstacle
where it is at that sample, ``c(t) = (x, y) + (vx, vy)(t - s)``. ``run`` is a
:class:`wmr_bag.summary.RunData`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def obstacle_periods(run: Any, sets: list[tuple[str, int, float, list[tuple[float, ...]]]],
                     samples: list[tuple[float, int]]) -> FloatArray:
    """Return every message's obstacles with the stamps they are in force between, (M, 8).

    ``sets``: ``(source, log time [ns], header stamp [s], rows [x, y, R, vx, vy, s])`` per
    obstacles message (a trajectory's ``s`` is its reference_time); ``samples``: ``(stamp
    [s], log time [ns])`` of the clearance's samples. A message is in force from the first
    sample received at or after it (its stamp) until its source's next message. A source's
    first message is in force from -inf when it was received, or is stamped (stamp > 0), at
    or before the tracking began (t0, else the first sample): a latched set that the recorder
    got late (when it matched the publisher, maybe after the whole run). Rows as
    :attr:`wmr_bag.summary.RunData.obstacle_periods`; moving obstacles of the trajectory and
    ``wmr/obstacles`` are left out when the bag has ``sim/obstacles`` (the simulator's are
    the truth).
    """
    t0 = run.t0
    logs = np.array([log for _, log in samples], dtype=np.int64)
    order = np.argsort(logs, kind='stable')
    logs = logs[order]
    # The earliest stamp of the samples received at or after each log time (suffix minimum).
    first_after = np.minimum.accumulate(
        np.array([stamp for stamp, _ in samples], dtype=float)[order][::-1])[::-1]
    begin = t0 if t0 is not None else (float(first_after[0]) if logs.size else math.inf)
    out: list[tuple[float, ...]] = []
    for source in ('trajectory', 'wmr/obstacles', 'sim/obstacles'):
        messages = sorted(((log, stamp, rows) for kind, log, stamp, rows in sets
                           if kind == source), key=lambda m: m[0])
        starts: list[float] = []
        for log, _, _ in messages:
            k = int(np.searchsorted(logs, log, side='left'))
            start = float(first_after[k]) if k < logs.size else math.inf
            starts.append(max([start] + starts[-1:]))
        if starts and (starts[0] <= begin + 1e-9 or 0.0 < messages[0][1] <= begin + 1e-9):
            starts[0] = -math.inf
        for i, (_, _, rows) in enumerate(messages):
            end = starts[i + 1] if i + 1 < len(starts) else math.inf
            if end <= starts[i]:
                continue
            for row in rows:
                still = row[3] == 0.0 and row[4] == 0.0
                if not still and run.simulator_obstacles and source != 'sim/obstacles':
                    continue
                s = row[5]
                if source == 'trajectory':
                    s = 0.0 if still else s + (t0 if t0 is not None else 0.0)
                out.append(tuple(row[:5]) + (0.0 if still else s, starts[i], end))
    # One row per obstacle and stretch of time: a set re-sent unchanged (a latched
    # re-delivery, a republished set) continues the rows it repeats.
    merged: list[list[float]] = []
    for row in sorted(set(out)):
        last = merged[-1] if merged else None
        if last is not None and tuple(last[:6]) == row[:6] and row[6] <= last[7]:
            last[7] = max(last[7], row[7])
        else:
            merged.append(list(row))
    return np.array(merged, dtype=float).reshape(-1, 8)


def obstacle_tracks(run: Any) -> FloatArray:
    """Return the obstacles of the clearance, rows ``[x, y, R, vx, vy, s, start, end]``, (M, 8).

    Centre ``(x, y) + (vx, vy)(t - s)`` at clock time t, counted at the samples with
    ``start <= t < end`` (module docstring): ``run.obstacle_periods`` when given
    (:func:`wmr_bag.summary.load_run`). Else every obstacle of the RunData on every tick
    (start -inf, end +inf): still obstacles have ``vx = vy = 0`` and ``s = 0``; the
    trajectory's moving obstacles are at reference time 0 (``s = t0``), counted only when
    there is no ``sim/obstacles``.
    """
    if run.obstacle_periods is not None:
        return np.asarray(run.obstacle_periods, dtype=float).reshape(-1, 8)
    vel = run.obstacle_velocities
    if vel.shape[0] != run.obstacles.shape[0]:
        vel = np.zeros((run.obstacles.shape[0], 2))
    still_rows = run.obstacles[~np.any(vel != 0.0, axis=1)]
    rows = {tuple(float(v) for v in row) + (0.0, 0.0, 0.0)
            for part in (still_rows, run.extra_obstacles) for row in part}
    rows |= {tuple(float(v) for v in row) for row in run.moving_obstacles}
    moving = np.any(vel != 0.0, axis=1)
    if np.any(moving) and not run.simulator_obstacles:
        t0 = run.t0 if run.t0 is not None else 0.0
        rows |= {tuple(float(v) for v in row) + tuple(float(v) for v in w) + (t0,)
                 for row, w in zip(run.obstacles[moving], vel[moving])}
    always = [row + (-math.inf, math.inf) for row in sorted(rows)]
    return np.array(always, dtype=float).reshape(-1, 8)


def track_clearance(t: FloatArray, points: FloatArray, tracks: FloatArray,
                    robot_radius: float) -> FloatArray:
    """Gap ``|p_k - c_j(t_k)| - (R_j + r)`` of points (K, 2) at times t (K,) [m], (K, M).

    ``tracks`` as :func:`obstacle_tracks`: obstacle j at ``(x, y) + (vx, vy)(t - s)``; rows of
    8 values count only at ``start <= t < end`` (+inf elsewhere); rows of 6 on every tick.
    """
    tracks = np.asarray(tracks, dtype=float)
    if tracks.size and tracks.shape[-1] == 6:
        tracks = np.column_stack([tracks.reshape(-1, 6), np.full((tracks.size // 6, 2),
                                                                 [-math.inf, math.inf])])
    tracks = tracks.reshape(-1, 8)
    t = np.asarray(t, dtype=float)
    age = t[:, None] - tracks[None, :, 5]
    moving = np.any(tracks[:, 3:5] != 0.0, axis=1)
    age = np.where(moving[None, :], age, 0.0)
    cx = tracks[None, :, 0] + tracks[None, :, 3] * age
    cy = tracks[None, :, 1] + tracks[None, :, 4] * age
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    gap = np.hypot(p[:, None, 0] - cx, p[:, None, 1] - cy) - (tracks[None, :, 2] + robot_radius)
    in_force = (t[:, None] >= tracks[None, :, 6]) & (t[:, None] < tracks[None, :, 7])
    return np.where(in_force, gap, np.inf)


def obstacle_clearance(run: Any) -> tuple[FloatArray, FloatArray]:
    """Stamps (K,) and clearances (K,) [m] of the ground truth (odometry if there is none).

    At each sample the gap of the robot disc from the nearest obstacle in force there, each
    where it is at that sample (module docstring); +inf where no obstacle is in force.
    """
    path, stamps = (run.truth, run.truth_t) if run.truth.size else (run.odom, run.odom_t)
    tracks = obstacle_tracks(run)
    if path.size == 0 or tracks.size == 0:
        return stamps, np.full(stamps.shape[0], np.inf)
    return stamps, np.min(track_clearance(stamps, path[:, :2], tracks, run.robot_radius),
                          axis=1)
