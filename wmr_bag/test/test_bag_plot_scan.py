"""bag.py plot with the LiDAR (issue 25 item 1): each drawn return lies on a true obstacle.

A synthetic bag: the robot drives straight at heading 0.4 rad and 1 m/s (ground truth every
0.1 s; the odometry 0.3 m off, as a drifting odometry is), the sensor mounted at (0.15, -0.05)
with yaw 0.5 rad (``tf_static``, beside a ``map -> odom`` static), scans stamped half-way
between the pose samples, cast here (independently of the simulator) against two still circles
and one moving circle, with range noise, dropouts (NaN), no-return beams (+inf) and a few
returns at exactly ``range_max``. Oracle: every return drawn in the plane is within 4 sigma of
the boundary of a circle where it was at its scan's stamp, or at ``range_max`` from the sensor,
and each drawn scan has every valid return of the cast. Ignoring the mounting, interpolating
the pose at the nearest sample or taking the odometry instead of the truth each moves returns
by >= 5 cm (10 sigma).
"""

import math
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import LaserScan
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from wmr_bag.scan_returns import load_scans, overlay, select
from wmr_bag.summary import load_run
from wmr_bag.writer import BagWriter
from wmr_common.conversions import fill_odometry, odometry_message, time_from_ns
from wmr_interfaces.msg import CircleObstacle, ObstacleArray

BAG_PY = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'bag.py'
T0 = 50.0
HEADING, SPEED = 0.4, 1.0
MOUNT = (0.15, -0.05, 0.5)              # base_link -> base_scan (x, y, yaw)
SIGMA, RANGE_MAX, BEAMS = 0.005, 6.0, 180
# (x, y, R, vx, vy) at T0.
CIRCLES = np.array([[2.5, 2.2, 0.4, 0.0, 0.0], [4.0, 0.5, 0.3, 0.0, 0.0],
                    [1.0, -1.5, 0.25, 0.3, 0.2]])
SCAN_STAMPS = T0 + 0.05 + 0.1 * np.arange(40)


def _true_pose(stamp):
    d = SPEED * (stamp - T0)
    return np.array([d * math.cos(HEADING), d * math.sin(HEADING), HEADING])


def _sensor_pose(stamp):
    x, y, th = _true_pose(stamp)
    c, s = math.cos(th), math.sin(th)
    return np.array([x + c * MOUNT[0] - s * MOUNT[1], y + s * MOUNT[0] + c * MOUNT[1],
                     th + MOUNT[2]])


def _circles_at(stamp):
    out = CIRCLES[:, :3].copy()
    out[:, :2] += CIRCLES[:, 3:5] * (stamp - T0)
    return out


def _cast(stamp, rng):
    """Ranges of one scan: first hits of 180 beams over the full circle, REP 117 codes."""
    sx, sy, sth = _sensor_pose(stamp)
    angles = -math.pi + 2.0 * math.pi / BEAMS * np.arange(BEAMS)
    ranges = np.full(BEAMS, np.inf)
    for i, a in enumerate(angles):
        d = np.array([math.cos(sth + a), math.sin(sth + a)])
        for cx, cy, r in _circles_at(stamp):
            rel = np.array([cx - sx, cy - sy])
            b = d @ rel
            disc = b * b - (rel @ rel - r * r)
            if disc >= 0.0 and b - math.sqrt(disc) > 0.0:
                ranges[i] = min(ranges[i], b - math.sqrt(disc))
    hit = np.isfinite(ranges)
    ranges[hit] += rng.normal(0.0, SIGMA, int(hit.sum()))
    ranges[ranges > RANGE_MAX] = np.inf
    ranges[rng.random(BEAMS) < 0.05] = np.nan
    ranges[::45] = RANGE_MAX                   # a few "max range" returns (valid, REP 117)
    return angles, ranges


def _header(msg, stamp, frame='odom'):
    time_from_ns(int(round(stamp * 1e9)), msg.header.stamp)
    msg.header.frame_id = frame
    return msg


def _static(parent, child, x, y, yaw):
    from geometry_msgs.msg import TransformStamped
    tf = TransformStamped()
    tf.header.frame_id, tf.child_frame_id = parent, child
    tf.transform.translation.x, tf.transform.translation.y = x, y
    tf.transform.rotation.z, tf.transform.rotation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    return tf


def write_bag(path, scan='laser', statics=True, ranges_extra=0):
    """Write the synthetic run; ``scan``: 'laser', 'string' (wrong type) or None (none)."""
    rng = np.random.default_rng(25)
    items, casts = [], {}
    for k in range(-5, 46):
        stamp = T0 + 0.1 * k
        x, y, th = _true_pose(stamp)
        truth = fill_odometry(odometry_message('odom', 'base_link'), int(round(stamp * 1e9)),
                              (x, y, th), (SPEED, 0.0))
        odom = fill_odometry(odometry_message('odom', 'base_link'), int(round(stamp * 1e9)),
                             (x, y + 0.3, th), (SPEED, 0.0))
        items += [('/sim/ground_truth', 'nav_msgs/msg/Odometry', truth, stamp),
                  ('/odom', 'nav_msgs/msg/Odometry', odom, stamp)]
    if statics:
        tfs = TFMessage(transforms=[_static('map', 'odom', 1.0, 2.0, 0.7),
                                    _static('base_link', 'base_scan', *MOUNT)])
        items.append(('/tf_static', 'tf2_msgs/msg/TFMessage', tfs, T0 - 1.0))
    sim = _header(ObstacleArray(obstacles=[CircleObstacle(x=c[0], y=c[1], radius=c[2], vx=c[3],
                                                          vy=c[4]) for c in CIRCLES]), T0)
    items.append(('/sim/obstacles', 'wmr_interfaces/msg/ObstacleArray', sim, T0 - 0.9))
    for j, stamp in enumerate(SCAN_STAMPS):
        angles, ranges = _cast(stamp, rng)
        casts[round(stamp, 6)] = ranges
        if scan == 'string':
            items.append(('/scan', 'std_msgs/msg/String', String(data='no scan'), stamp))
        elif scan == 'laser':
            msg = _header(LaserScan(angle_min=float(angles[0]),
                                    angle_max=float(angles[-1]),
                                    angle_increment=float(2.0 * math.pi / BEAMS),
                                    range_min=0.05, range_max=RANGE_MAX,
                                    ranges=np.concatenate([ranges, np.ones(ranges_extra)]
                                                          ).astype(np.float32).tolist()),
                          stamp, 'base_scan')
            items.append(('/scan', 'sensor_msgs/msg/LaserScan', msg, stamp))
        if j % 10 == 9:        # the tracker's circles: a little grown, in the planning frame
            seen = _circles_at(stamp)
            perceived = _header(ObstacleArray(obstacles=[
                CircleObstacle(x=float(c[0]), y=float(c[1]), radius=float(c[2]) + 0.05)
                for c in seen[:j // 10 + 1]]), stamp)
            items.append(('/wmr/perceived_obstacles', 'wmr_interfaces/msg/ObstacleArray',
                          perceived, stamp + 0.01))
    items.sort(key=lambda item: item[3])
    with BagWriter(path) as writer:
        for topic, msgtype, _, _ in items:
            writer.add_topic(topic, msgtype)
        for topic, _, msg, stamp in items:
            writer.write(topic, serialize_message(msg), int(round(stamp * 1e9)))
    return path, casts


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    return write_bag(tmp_path_factory.mktemp('scan') / 'bag')


def _drawn(bag_path):
    """Draw the plane as bag.py plot does; return the figure's axes, the run and the scans."""
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot as plt
    from wmr_bag import plot
    run, scans = load_run(bag_path), load_scans(bag_path)
    fig = plt.figure()
    ax = fig.add_subplot(1, 1, 1)
    plot._draw_plane(ax, [run], [None], ['robot'], [scans])
    return fig, ax, run, scans


def test_every_drawn_return_lies_on_a_true_obstacle_or_at_range_max(bag):
    from matplotlib import pyplot as plt
    path, casts = bag
    fig, ax, _, scans = _drawn(path)
    assert scans.problems == [] and scans.scans == len(SCAN_STAMPS)
    assert scans.pose_source == '/sim/ground_truth' and scans.frame == 'odom'
    (returns,) = [c for c in ax.collections if c.get_label().startswith('LiDAR returns')]
    picks = select(scans)
    drawn = np.asarray(returns.get_offsets())
    assert 10 <= len(picks) <= 24 and np.array_equal(drawn, overlay(scans, picks))
    plt.close(fig)
    start = 0
    checked = 0
    for k in picks:
        stamp = float(scans.stamps[k])
        ranges = casts[round(stamp, 6)]
        valid = np.isfinite(ranges) & (ranges >= 0.05) & (ranges <= RANGE_MAX)
        points = drawn[start:start + int(valid.sum())]
        start += int(valid.sum())
        assert len(points) == int(valid.sum()) == len(scans.points[k])
        sensor = _sensor_pose(stamp)[:2]
        circles = _circles_at(stamp)
        to_surface = np.abs(np.linalg.norm(points[:, None, :] - circles[None, :, :2], axis=2)
                            - circles[None, :, 2]).min(axis=1)
        at_max = np.abs(np.linalg.norm(points - sensor, axis=1) - RANGE_MAX) < 1e-4
        assert np.all((to_surface < 4.0 * SIGMA) | at_max), (stamp, to_surface.max())
        assert np.count_nonzero(~at_max) >= 5     # the scan saw the obstacles
        checked += int(np.count_nonzero(~at_max))
    assert start == len(drawn) and checked > 100


def test_perceived_obstacles_drawn_beside_the_true_ones(bag):
    from matplotlib import pyplot as plt
    from matplotlib.patches import Circle
    path, _ = bag
    fig, ax, _, scans = _drawn(path)
    last_stamp, last = scans.perceived[-1]
    assert len(scans.perceived) == 4 and len(last) == 3
    solid = [(round(p.center[0], 6), round(p.center[1], 6), round(p.radius, 6))
             for p in ax.patches if isinstance(p, Circle) and p.get_linestyle() == 'solid'
             and p.get_edgecolor()[:3] == pytest.approx((0.58, 0.404, 0.741), abs=0.01)]
    seen = _circles_at(last_stamp)[:3]
    assert sorted(solid) == sorted((round(float(c[0]), 6), round(float(c[1]), 6),
                                    round(float(c[2]) + 0.05, 6)) for c in seen)
    labels = [str(p.get_label()) for p in ax.patches]
    assert any(label.startswith('perceived (wmr/perceived_obstacles)') for label in labels)
    assert any(label.startswith('moving obstacle at those scans') for label in labels)
    plt.close(fig)


@pytest.mark.parametrize('case, expected', [
    ('no_topic', 'the bag has no /scan'),
    ('no_static', "no static transform from 'base_scan' to 'base_link' in tf_static"),
    ('malformed', 'malformed (181 ranges do not span angle_min..angle_max)'),
])
def test_unusable_scans_are_one_line_each_and_nothing_raises(tmp_path, case, expected):
    path, _ = write_bag(tmp_path / 'bag', scan=None if case == 'no_topic' else 'laser',
                        statics=case != 'no_static', ranges_extra=int(case == 'malformed'))
    scans = load_scans(path)
    assert len(scans.problems) == 1 and expected in scans.problems[0], scans.problems
    assert '\n' not in scans.problems[0] and scans.stamps.size == 0
    assert len(scans.perceived) == 4           # the perceived obstacles are still drawn


def test_bag_plot_with_a_scan_topic_of_another_type(tmp_path):
    """The CLI draws the run and says in one line why no returns are drawn (exit 0)."""
    path, _ = write_bag(tmp_path / 'bag', scan='string')
    result = subprocess.run([sys.executable, str(BAG_PY), 'plot', str(path), '-o',
                             str(tmp_path / 'fig.png'), '--summary', str(tmp_path / 's.json')],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert 'Traceback' not in result.stderr and (tmp_path / 'fig.png').stat().st_size > 10000
    lines = [line for line in result.stderr.splitlines() if not line.startswith('wrote ')]
    assert lines == ['plot: scan: /scan is std_msgs/msg/String, not sensor_msgs/msg/LaserScan: '
                     'no returns drawn']
