"""LaserScan ranges to points: the returns a perception or safety layer can use (REP 117).

A ``sensor_msgs/LaserScan`` beam ``i`` points at ``angle_min + i angle_increment`` in the
scan's frame. Only finite ranges within ``[range_min, range_max]`` are returns; ``+inf`` (no
return), ``-inf`` (too close) and NaN (an invalid measurement) are not, as REP 117 defines
them. The points are in the scan's frame; :meth:`wmr_common.frames.Pose2D.apply` maps them
into the planning frame.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from wmr_common.unicycle import FloatArray


def scan_points(ranges: npt.ArrayLike, angle_min: float, angle_increment: float,
                range_min: float, range_max: float, reach: float = math.inf
                ) -> tuple[FloatArray, npt.NDArray[np.intp]]:
    """Return the valid returns of a scan as points in its frame.

    Parameters
    ----------
    ranges : array_like, shape (n,)
        The scan's ranges [m].
    angle_min, angle_increment : float
        The scan's angles [rad].
    range_min, range_max : float
        The scan's valid interval [m].
    reach : float
        Only returns at most this far are kept [m] (default: all).

    Returns
    -------
    points : ndarray, shape (k, 2)
        ``(x, y)`` of each valid return [m], in beam order.
    beams : ndarray of int, shape (k,)
        The beam index of each point.
    """
    r = np.asarray(ranges, dtype=float).reshape(-1)
    with np.errstate(invalid='ignore'):
        ok = np.isfinite(r) & (r >= range_min) & (r <= min(range_max, reach))
    beams = np.flatnonzero(ok)
    angles = angle_min + angle_increment * beams
    points = np.column_stack([r[beams] * np.cos(angles), r[beams] * np.sin(angles)])
    return points.reshape(-1, 2), beams
