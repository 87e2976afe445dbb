"""Reference trajectories for tests, benchmarks and examples: Fig. 1's line, an arc, offsets.

ROS-free; each is a feasible unicycle trajectory (eq. 1, Assumption 1) built by the exact
roll-out of constant controls.
"""

from __future__ import annotations

import math

import numpy as np

from wmr_common.unicycle import TimedTrajectory


def line_reference(speed: float = 0.5, duration: float = 20.0, heading: float = 0.0,
                   node_dt: float = 0.1) -> TimedTrajectory:
    """Build the straight reference of Fig. 1: from the origin at ``heading``, at ``speed``."""
    n = int(round(duration / node_dt))
    t = np.linspace(0.0, n * node_dt, n + 1)
    return TimedTrajectory.from_rollout(t, [0.0, 0.0, heading], np.tile([speed, 0.0], (n, 1)))


def arc_reference(speed: float = 0.5, radius: float = 2.5, duration: float = 20.0,
                  node_dt: float = 0.1) -> TimedTrajectory:
    """Build a curved feasible reference: a counter-clockwise circular arc from the origin."""
    n = int(round(duration / node_dt))
    t = np.linspace(0.0, n * node_dt, n + 1)
    return TimedTrajectory.from_rollout(t, [0.0, 0.0, 0.0],
                                        np.tile([speed, speed / radius], (n, 1)))


def offset_start(trajectory: TimedTrajectory, lateral: float,
                 heading: float) -> tuple[float, float, float]:
    """Return a pose ``lateral`` metres left of the reference start, heading off by ``heading``.

    Positive ``lateral`` is along the normal ``eta = [-sin theta_d, cos theta_d]`` (left);
    positive ``heading`` turns further left, i.e. away from the path for ``lateral > 0``.
    """
    x, y, th = (float(v) for v in trajectory.states[0])
    return x - lateral * math.sin(th), y + lateral * math.cos(th), th + heading
