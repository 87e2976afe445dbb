"""A simulated 2-D LiDAR: exact ray casts against circles, with range noise and dropouts.

The sensor sits at ``offset = (x, y, yaw)`` in the robot's body frame (``base_link`` ->
``base_scan``). Beam ``i`` leaves the sensor origin ``s`` at angle ``angle_min + i
angle_increment`` in the sensor frame, direction ``d_i`` in the world. Against a circle of
centre ``c`` and radius ``R`` (a world obstacle at its true position, moving ones included,
or another robot's disc), the first hit is the smallest ``t >= 0`` of::

    |s + t d - c|^2 = R^2   <=>   t = b - sqrt(b^2 - (|s - c|^2 - R^2)),   b = d . (c - s)

(when the sensor is inside a circle, the exit ``b + sqrt(...)`` is the first surface hit).
A beam whose first hit lies beyond ``range_max`` returns ``+inf`` (REP 117: no return), one
below ``range_min`` ``-inf``; a dropped beam (probability ``dropout``) returns NaN. Noise is
Gaussian with ``noise_std``, added to the returns before that classification.

The cast is vectorised over beams x circles (360 beams against 20 circles: a few hundred
microseconds; ``test/bench/bench_sim.py --sections lidar``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True)
class LidarConfig:
    """Settings of the simulated LiDAR (SI units; the sensor_msgs/LaserScan fields).

    Attributes
    ----------
    beams : int
        Number of beams, >= 1.
    fov : float
        Field of view [rad], in (0, 2 pi]; the beams span ``[-fov/2, fov/2)`` for a full
        circle and ``[-fov/2, fov/2]`` otherwise.
    range_min, range_max : float
        Valid range [m], ``0 <= range_min < range_max``.
    noise_std : float
        Standard deviation of the range noise [m], >= 0.
    dropout : float
        Probability that a beam returns NaN, in [0, 1).
    offset : tuple of 3 floats
        Pose ``(x, y, yaw)`` of the sensor in the body frame [m, m, rad].
    """

    beams: int = 360
    fov: float = 2.0 * math.pi
    range_min: float = 0.05
    range_max: float = 8.0
    noise_std: float = 0.0
    dropout: float = 0.0
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not (isinstance(self.beams, int) and self.beams >= 1):
            raise ValueError(f'LidarConfig.beams must be an integer >= 1, got {self.beams!r}')
        if not (math.isfinite(self.fov) and 0.0 < self.fov <= 2.0 * math.pi + 1e-12):
            raise ValueError(f'LidarConfig.fov must lie in (0, 2 pi], got {self.fov!r}')
        if not (math.isfinite(self.range_max) and 0.0 <= self.range_min < self.range_max):
            raise ValueError('LidarConfig needs 0 <= range_min < range_max (finite), got '
                             f'{self.range_min!r}, {self.range_max!r}')
        if not (math.isfinite(self.noise_std) and self.noise_std >= 0.0):
            raise ValueError(f'LidarConfig.noise_std must be >= 0, got {self.noise_std!r}')
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f'LidarConfig.dropout must lie in [0, 1), got {self.dropout!r}')
        if len(self.offset) != 3 or not all(math.isfinite(v) for v in self.offset):
            raise ValueError(f'LidarConfig.offset must be 3 finite numbers, got {self.offset!r}')

    @property
    def full_circle(self) -> bool:
        """True when the beams cover the whole circle."""
        return self.fov >= 2.0 * math.pi - 1e-12

    @property
    def angle_min(self) -> float:
        """Angle of the first beam in the sensor frame [rad]."""
        return -0.5 * self.fov

    @property
    def angle_increment(self) -> float:
        """Angle between beams [rad]."""
        if self.full_circle:
            return self.fov / self.beams
        return self.fov / (self.beams - 1) if self.beams > 1 else 0.0

    @property
    def angle_max(self) -> float:
        """Angle of the last beam [rad]."""
        return self.angle_min + (self.beams - 1) * self.angle_increment

    def beam_angles(self) -> FloatArray:
        """Beam angles in the sensor frame [rad], shape (beams,)."""
        return self.angle_min + self.angle_increment * np.arange(self.beams)


def sensor_pose(pose: npt.ArrayLike, offset: tuple[float, float, float]
                ) -> tuple[float, float, float]:
    """World pose of the sensor from the robot's pose ``(x, y, theta)`` and the offset."""
    x, y, th = (float(v) for v in np.asarray(pose, dtype=float)[:3])
    ox, oy, oyaw = offset
    c, s = math.cos(th), math.sin(th)
    return x + c * ox - s * oy, y + s * ox + c * oy, th + oyaw


def cast(pose: npt.ArrayLike, circles: npt.ArrayLike, config: LidarConfig,
         rng: np.random.Generator | None = None) -> FloatArray:
    """Ranges of one scan from the robot pose ``(x, y, theta)`` against ``circles``.

    Parameters
    ----------
    pose : array_like, shape (3,)
        The robot's true pose [m, m, rad].
    circles : array_like, shape (M, 3)
        ``[x, y, R]`` of every circle the beams can hit [m].
    config : LidarConfig
    rng : numpy Generator, optional
        Source of noise and dropouts; needed when either is non-zero.

    Returns
    -------
    ranges : ndarray, shape (beams,)
        As sensor_msgs/LaserScan ``ranges`` (see the module docstring).
    """
    sx, sy, syaw = sensor_pose(pose, config.offset)
    angles = syaw + config.beam_angles()
    dx, dy = np.cos(angles), np.sin(angles)
    rows = np.asarray(circles, dtype=float).reshape(-1, 3)
    ranges = np.full(config.beams, np.inf)
    if rows.shape[0]:
        cx = rows[:, 0] - sx
        cy = rows[:, 1] - sy
        c_sq = cx * cx + cy * cy - rows[:, 2] * rows[:, 2]        # |s - c|^2 - R^2
        b = np.outer(dx, cx) + np.outer(dy, cy)                   # (beams, M)
        disc = b * b - c_sq
        with np.errstate(invalid='ignore'):
            root = np.sqrt(disc)
        near = b - root
        # Inside a circle (c_sq < 0) the first surface hit is the exit point.
        t = np.where(c_sq < 0.0, b + root, near)
        t = np.where((disc >= 0.0) & (t >= 0.0), t, np.inf)
        ranges = t.min(axis=1)
    _apply_sensor_model(ranges, config, rng)
    return ranges


def _apply_sensor_model(ranges: FloatArray, config: LidarConfig,
                        rng: np.random.Generator | None) -> None:
    finite = np.isfinite(ranges)
    if config.noise_std > 0.0 or config.dropout > 0.0:
        if rng is None:
            raise ValueError('cast: noise or dropout needs an rng')
    if config.noise_std > 0.0 and rng is not None:
        ranges[finite] += rng.normal(0.0, config.noise_std, int(finite.sum()))
    ranges[finite & (ranges > config.range_max)] = np.inf
    ranges[finite & (ranges < config.range_min)] = -np.inf
    if config.dropout > 0.0 and rng is not None:
        ranges[rng.random(ranges.size) < config.dropout] = np.nan


def scan_fields(config: LidarConfig, rate: float) -> dict[str, Any]:
    """Return the constant fields of a sensor_msgs/LaserScan of this sensor at ``rate`` [Hz]."""
    return {'angle_min': config.angle_min, 'angle_max': config.angle_max,
            'angle_increment': config.angle_increment, 'time_increment': 0.0,
            'scan_time': 1.0 / rate, 'range_min': config.range_min,
            'range_max': config.range_max}
