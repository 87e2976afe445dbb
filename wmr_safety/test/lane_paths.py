"""Paths shared by the lane tests of the safety filter (issue 22 item 3; issue 25 item 4).

:func:`traj` rolls a plan out of piecewise-constant controls (the exact unicycle), and the
path builders below are the ones ``test_lane_projection.py`` and ``test_lane_return.py`` both
use. Imported with this directory on ``sys.path``, as ``safety_qp_oracle``.
"""

import math

import numpy as np

from wmr_common.unicycle import TimedTrajectory


def traj(controls, dt=0.2, start=(0.0, 0.0, 0.0)):
    """Return the plan of ``controls`` (rows ``(v, omega)``, each held ``dt`` s) from ``start``."""
    controls = np.asarray(controls, dtype=float)
    t = np.arange(controls.shape[0] + 1) * dt
    return TimedTrajectory.from_rollout(t, list(start), controls)


def arc():
    """Return a circular arc: v 0.5 m/s, omega 0.8 rad/s for 8 s."""
    return traj([[0.5, 0.8]] * 40)


def hairpin():
    """Return two straight legs 0.61 m apart joined by a half turn (points between: tied)."""
    return traj([[0.5, 0.0]] * 30 + [[0.3, math.pi / 3.2]] * 16 + [[0.5, 0.0]] * 30)
