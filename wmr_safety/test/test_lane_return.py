"""The lane barrier on the shared geometry returns the robot (issue 22 item 3), closed loop.

The filter (:class:`SafetyFilter`, defaults: r_hw 0.4 m, l 0.05 m) against a nominal command
that drives straight off the path, on the exact unicycle at 100 Hz, deterministic. The
oracle is the distance of the robot's centre to the path sampled 50 times per interval
(``TimedTrajectory.dense``), independent of :class:`~wmr_common.lane.LanePath`.
"""

import math
import pathlib
import sys

import numpy as np
import pytest

from wmr_common.lane import LanePath
from wmr_safety.safety import SafetyConfig, SafetyFilter

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from lane_paths import arc, hairpin, traj as _traj  # noqa: E402, I100

R_HW = SafetyConfig().lane_half_width


PATHS = {
    'line': lambda: _traj([[0.6, 0.0]] * 60),
    'arc': arc,
    's_bend': lambda: _traj([[0.5, 0.8 * math.sin(k / 6.0)] for k in range(60)]),
    'hairpin': hairpin,
    # Issue 22's plan: it starts by reversing (v -0.2, omega 1.5), then rejoins a line.
    'reversing_start': lambda: _traj([[-0.2, 1.5]] * 5 + [[0.6, -0.6]] * 5
                                     + [[0.6, 0.0]] * 20, start=(0.0, -0.25, -0.9)),
}


def _curvature(traj):
    return max((abs(w / v) for v, w in traj.controls if abs(v) > 1e-3), default=0.0)


def _drive(traj, pose, seconds, nominal=(0.6, 0.0), time0=0.0):
    """Run the filter from ``pose``; return the true distances from the path (oracle)."""
    filt = SafetyFilter(SafetyConfig())
    filt.set_lane(LanePath(traj), min(_curvature(traj), 1.0 / SafetyConfig().look_ahead))
    x, y, th = pose
    dt = 0.01
    xy = []
    for k in range(int(round(seconds / dt))):
        filt.build(x, y, th, time0 + k * dt)
        res = filt.solve(*nominal)
        x += res.v * math.cos(th) * dt
        y += res.v * math.sin(th) * dt
        th += res.omega * dt
        xy.append((x, y))
    _, dense = traj.dense(50)        # 2 mm apart at most: the distance to within 1 mm
    p = np.array(xy)
    return np.concatenate([
        np.min(np.hypot(c[:, None, 0] - dense[None, :, 0], c[:, None, 1] - dense[None, :, 1]),
               axis=1) for c in np.array_split(p, max(1, p.shape[0] // 100))])


def test_the_issue_case_is_held_in_the_lane():
    """Issue 22 item 1: the robot on a reversing start, the nominal command driving it off.

    With the old geometry (the first chord continued backwards, along the heading) the same
    loop ends 9.5 m from the path; the lane is the path itself now.
    """
    traj = PATHS['reversing_start']()
    dist = _drive(traj, traj.states[0], 18.0)
    assert np.max(dist) <= R_HW


@pytest.mark.parametrize('name', sorted(PATHS))
def test_heading_out_anywhere_the_robot_stays_in_the_lane(name):
    traj = PATHS[name]()
    for time in np.linspace(0.0, traj.t[-1], 5):
        x, y, th = traj.sample(float(time))[0]
        for turn in (-1.2, 1.2):                # heading out to the right, to the left
            dist = _drive(traj, (x, y, th + turn), 4.0, time0=float(time))
            assert np.max(dist) <= R_HW, (name, time, turn)


@pytest.mark.parametrize('name', ['line', 'arc', 'reversing_start'])
def test_a_robot_that_starts_out_of_the_lane_is_returned(name):
    """Start 0.6 m out (beyond r_hw), heading further out: back inside within 5 s."""
    traj = PATHS[name]()
    x, y, th = traj.sample(1.0)[0]
    nx, ny = -math.sin(th), math.cos(th)
    start = (x + 0.6 * nx, y + 0.6 * ny, th + 1.0)
    dist = _drive(traj, start, 5.0, time0=1.0)
    assert dist[0] > R_HW
    assert np.max(dist[-100:]) < R_HW            # the last second inside the lane
