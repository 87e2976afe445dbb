"""LiDAR returns and perceived obstacles of a run, in the planning frame, from its bag (no rclpy).

A run with perception (issue 25) records, under its namespace, ``scan``
(``sensor_msgs/LaserScan`` in ``<prefix>base_scan``), ``tf_static`` (``base_link ->
base_scan``, the sensor's mounting) and ``wmr/perceived_obstacles`` (``ObstacleArray``, the
tracker's circles in the planning frame). :func:`load_scans` places each scan's returns in the
planning frame (the odometry's ``header.frame_id``, ``odom``)::

    p_odom = T_odom_base(t_s) * T_base_scan * p_scan

with ``p_scan`` a return of the scan's frame (:func:`wmr_common.scan.scan_points`: finite
ranges in ``[range_min, range_max]``, REP 117), ``T_base_scan`` the chain of static
transforms from the scan's frame up to the odometry's child frame (``base_link``), and
``T_odom_base(t_s)`` the robot's pose at the scan's stamp ``t_s``, interpolated linearly
(heading unwrapped) between the pose samples around it: the simulator's ground truth
(``sim/ground_truth``, the pose the simulator casts from) when the bag has it, else the
odometry. A scan with no pose sample within :data:`POSE_REACH` of its stamp is not placed.

What cannot be used is said in one line each (:attr:`ScanData.problems`) and never raises: no
scan topic, a scan topic of another type, no transform to the robot's body, scans that do not
decode or are malformed (ranges against the angles), scans out of the poses' time span.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Sequence

import numpy as np
import numpy.typing as npt

from wmr_bag.reader import BagReader
from wmr_bag.summary import header_seconds, quaternion_yaw
from wmr_common.frames import IDENTITY, Pose2D
from wmr_common.scan import scan_points

FloatArray = npt.NDArray[np.float64]
SCAN_TYPE = 'sensor_msgs/msg/LaserScan'
#: How far from a pose sample a scan's stamp may lie to be placed [s].
POSE_REACH = 0.25
#: Scans drawn at most (evenly spaced over the run, :func:`select`).
MAX_SCANS = 24


def _topic(namespace: str, relative: str) -> str:
    namespace = '/' + namespace.strip('/') if namespace.strip('/') else ''
    return f'{namespace}/{relative}'


@dataclasses.dataclass
class ScanData:
    """The scans of one run placed in the planning frame, and its perceived obstacles.

    Attributes
    ----------
    topic : str
        The scan topic looked for (e.g. ``/scan``).
    stamps : ndarray, shape (n,)
        Header stamps of the placed scans [s], in order.
    points : list of ndarray, shape (k_i, 2)
        Each placed scan's returns in the planning frame [m].
    sensor : ndarray, shape (n, 3)
        The sensor's pose ``(x, y, yaw)`` in the planning frame at each placed scan.
    scans : int
        Scans in the bag (placed or not).
    range_max : float
        The largest ``range_max`` of the scans [m] (nan without scans).
    pose_source : str
        The topic the poses came from ('' when none was used).
    frame : str
        The planning frame: the poses' ``header.frame_id`` ('' without poses).
    perceived : list of (stamp, ndarray (m, 5))
        Every ``wmr/perceived_obstacles`` message: its header stamp and rows
        ``(x, y, R, vx, vy)``, in the order received.
    problems : list of str
        One line per thing that could not be used.
    """

    topic: str = '/scan'
    stamps: FloatArray = dataclasses.field(default_factory=lambda: np.zeros(0))
    points: list[FloatArray] = dataclasses.field(default_factory=list)
    sensor: FloatArray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))
    scans: int = 0
    range_max: float = math.nan
    pose_source: str = ''
    frame: str = ''
    perceived: list[tuple[float, FloatArray]] = dataclasses.field(default_factory=list)
    problems: list[str] = dataclasses.field(default_factory=list)

    def perceived_at(self, stamp: float) -> FloatArray:
        """Return the perceived set in force at ``stamp``: the last message stamped by then."""
        rows = np.zeros((0, 5))
        for when, found in self.perceived:
            if when <= stamp + 1e-9:
                rows = found
        return rows


def _static_chain(statics: dict[str, tuple[str, Pose2D]], frame: str, body: str | None
                  ) -> tuple[Pose2D, str] | None:
    """``T_top_frame`` up the static tree from ``frame``, and the frame it ends at.

    Ends at ``body`` when given (None when the chain never reaches it), else at the first
    frame that is no static child (the robot's body: its parent is dynamic).
    """
    transform, here, seen = IDENTITY, frame, set()
    while here != body and here in statics and here not in seen:
        seen.add(here)
        parent, pose = statics[here]
        transform = pose.compose(transform)
        here = parent
    if body is not None and here != body:
        return None
    return transform, here


def _poses(reader: BagReader, namespace: str) -> tuple[str, FloatArray, str, str]:
    """(topic, rows (t, x, y, unwrapped yaw), frame_id, child_frame_id) of the robot's pose."""
    for relative in ('sim/ground_truth', 'odom'):
        name = _topic(namespace, relative)
        if name not in reader.topics:
            continue
        rows, frame, child = [], '', ''
        for _, msg in reader.decoded(topics=[name]):
            pose = msg.pose.pose
            rows.append((header_seconds(msg.header), float(pose.position.x),
                         float(pose.position.y), quaternion_yaw(pose.orientation)))
            frame, child = str(msg.header.frame_id), str(msg.child_frame_id)
        if rows:
            arr = np.array(sorted(rows), dtype=float)
            arr[:, 3] = np.unwrap(arr[:, 3])
            return name, arr, frame, child
    return '', np.zeros((0, 4)), '', ''


def _pose_at(poses: FloatArray, stamp: float) -> Pose2D | None:
    t = poses[:, 0]
    if poses.shape[0] == 0 or stamp < t[0] - POSE_REACH or stamp > t[-1] + POSE_REACH:
        return None
    k = int(np.searchsorted(t, stamp))
    nearest = min(abs(t[min(k, t.size - 1)] - stamp), abs(t[max(k - 1, 0)] - stamp))
    if nearest > POSE_REACH:
        return None
    x, y, yaw = (float(np.interp(stamp, t, poses[:, j])) for j in (1, 2, 3))
    return Pose2D(x, y, yaw)


def load_scans(path: str | os.PathLike, namespace: str = '',
               reader: BagReader | None = None) -> ScanData:
    """Read the scans and perceived obstacles of the run under ``namespace`` (never raises).

    Returns a :class:`ScanData`; what could not be used is in its ``problems`` (one line each).
    """
    data = ScanData(topic=_topic(namespace, 'scan'))
    problems = data.problems
    try:
        reader = reader or BagReader(path, on_problem=lambda text: None)
    except Exception as exc:  # an unreadable bag: said, not raised (the plot says more)
        problems.append(f'scan: cannot read {path}: {" ".join(str(exc).split())}')
        return data
    _load_perceived(reader, namespace, data)
    info = reader.topics.get(data.topic)
    if info is None:
        problems.append(f'scan: the bag has no {data.topic} (a run without the LiDAR): '
                        'no returns drawn')
        return data
    if info.type != SCAN_TYPE:
        problems.append(f'scan: {data.topic} is {info.type}, not {SCAN_TYPE}: no returns '
                        'drawn')
        return data
    source, poses, odom_frame, body = _poses(reader, namespace)
    statics = _statics(reader, namespace)
    chains: dict[str, tuple[Pose2D, str] | None] = {}
    unplaced: dict[str, int] = {}
    placed_t, placed, sensors = [], [], []
    ranges_max = []
    for message in reader.messages(topics=[data.topic]):
        data.scans += 1
        try:
            msg = reader.decode(message)
            if msg is None:
                raise ValueError('does not decode')
            ranges = np.asarray(msg.ranges, dtype=float).reshape(-1)
            frame, stamp = str(msg.header.frame_id), header_seconds(msg.header)
            increment, angle_min = float(msg.angle_increment), float(msg.angle_min)
            if not (math.isfinite(increment) and math.isfinite(angle_min)):
                raise ValueError('non-finite angles')
            if ranges.size > 1 and abs(angle_min + increment * (ranges.size - 1)
                                       - float(msg.angle_max)) > 0.5 * abs(increment) + 1e-6:
                raise ValueError(f'{ranges.size} ranges do not span angle_min..angle_max')
            local, _ = scan_points(ranges, angle_min, increment, float(msg.range_min),
                                   float(msg.range_max))
        except (ValueError, TypeError, AttributeError) as exc:
            why = f'malformed ({" ".join(str(exc).split())})'
            unplaced[why] = unplaced.get(why, 0) + 1
            continue
        if frame not in chains:
            chains[frame] = (None if not body else (IDENTITY, body) if frame == body
                             else _static_chain(statics, frame, body))
        chain = chains[frame]
        if chain is None:
            why = ('no pose topic (sim/ground_truth or odom)' if not body else
                   f"no static transform from '{frame}' to '{body}' in tf_static")
            unplaced[why] = unplaced.get(why, 0) + 1
            continue
        pose = _pose_at(poses, stamp)
        if pose is None:
            why = f'no pose of {source} within {POSE_REACH:g} s of the stamp'
            unplaced[why] = unplaced.get(why, 0) + 1
            continue
        sensor = pose.compose(chain[0])
        placed_t.append(stamp)
        placed.append(sensor.apply(local).reshape(-1, 2))
        sensors.append((sensor.x, sensor.y, sensor.yaw))
        ranges_max.append(float(msg.range_max))
    order = np.argsort(np.array(placed_t, dtype=float), kind='stable')
    data.stamps = np.array(placed_t, dtype=float)[order]
    data.points = [placed[k] for k in order]
    data.sensor = np.array(sensors, dtype=float).reshape(-1, 3)[order]
    data.range_max = max(ranges_max) if ranges_max else math.nan
    data.pose_source = source if placed else ''
    for why, count in unplaced.items():
        problems.append(f'scan: {count} of {data.scans} scans on {data.topic} not drawn: {why}')
    data.frame = odom_frame
    return data


def _statics(reader: BagReader, namespace: str) -> dict[str, tuple[str, Pose2D]]:
    """Map child -> (parent, T_parent_child) of every static transform on the run's tf_static."""
    out: dict[str, tuple[str, Pose2D]] = {}
    name = _topic(namespace, 'tf_static')
    if name not in reader.topics:
        return out
    for _, msg in reader.decoded(topics=[name]):
        for tf in getattr(msg, 'transforms', []):
            t = tf.transform
            out[str(tf.child_frame_id)] = (str(tf.header.frame_id), Pose2D(
                float(t.translation.x), float(t.translation.y), quaternion_yaw(t.rotation)))
    return out


def _load_perceived(reader: BagReader, namespace: str, data: ScanData) -> None:
    name = _topic(namespace, 'wmr/perceived_obstacles')
    if name not in reader.topics:
        return
    for _, msg in reader.decoded(topics=[name]):
        try:
            rows = np.array([[float(o.x), float(o.y), float(o.radius),
                              float(getattr(o, 'vx', 0.0)), float(getattr(o, 'vy', 0.0))]
                             for o in msg.obstacles], dtype=float).reshape(-1, 5)
        except (AttributeError, TypeError, ValueError):
            data.problems.append(f'scan: {name} is not an obstacle array: perceived '
                                 'obstacles not drawn')
            data.perceived = []
            return
        data.perceived.append((header_seconds(msg.header), rows))


def select(data: ScanData, count: int = MAX_SCANS,
           window: tuple[float, float] | None = None) -> list[int]:
    """Return the indices of at most ``count`` placed scans, evenly spaced over the run.

    Evenly by index (the scans come at a fixed rate), the first and the last included. With
    ``window = (start, end)`` (stamp clock), only scans inside it; scans with no return are
    skipped (they add nothing to a figure).
    """
    candidates = [k for k in range(data.stamps.size) if data.points[k].size
                  and (window is None or window[0] <= data.stamps[k] <= window[1])]
    if len(candidates) <= count:
        return candidates
    picks = np.unique(np.round(np.linspace(0, len(candidates) - 1, count)).astype(int))
    return [candidates[k] for k in picks]


def overlay(data: ScanData, picks: Sequence[int]) -> FloatArray:
    """Return the returns of the scans ``picks`` stacked, (k, 2) [m] in the planning frame."""
    chosen = [data.points[k] for k in picks]
    return np.vstack(chosen) if chosen else np.zeros((0, 2))
