"""bag.py plot on multi-robot bags, default names, exit codes; the plane fitted to the data."""

import json
import math
import pathlib
import subprocess
import sys

from nav_msgs.msg import Odometry
import numpy as np
from rclpy.serialization import serialize_message

from wmr_bag.plot import fit_limits
from wmr_bag.summary import load_run, run_namespaces
from wmr_bag.writer import BagWriter
from wmr_common.unicycle import TimedTrajectory
from wmr_interfaces.msg import CircleObstacle, Trajectory, TriggerEvent

BAG_PY = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'bag.py'
STAMP0 = 50.0
DT = 0.05


def _stamp(msg, stamp):
    msg.header.stamp.sec = int(math.floor(stamp))
    msg.header.stamp.nanosec = int(round((stamp - math.floor(stamp)) * 1e9))
    msg.header.frame_id = 'odom'
    return msg


def _write_robot(writer, namespace, y0, offset, obstacles):
    t = np.linspace(0.0, 4.0, 41)
    traj = TimedTrajectory.from_rollout(t, [0.0, y0, 0.0], np.column_stack(
        [np.full(40, 1.0), np.zeros(40)]))
    msg = Trajectory(t=list(t), x=list(traj.states[:, 0]), y=list(traj.states[:, 1]),
                     theta=list(traj.states[:, 2]), v=list(traj.controls[:, 0]),
                     omega=list(traj.controls[:, 1]), robot_radius=0.2, margin=0.1,
                     obstacles=[CircleObstacle(x=x, y=y, radius=r) for x, y, r in obstacles])
    for relative, msgtype in (('odom', 'nav_msgs/msg/Odometry'),
                              ('wmr/trajectory', 'wmr_interfaces/msg/Trajectory'),
                              ('wmr/events', 'wmr_interfaces/msg/TriggerEvent')):
        writer.add_topic(f'{namespace}/{relative}', msgtype)
    log = int(STAMP0 * 1e9)
    writer.write(f'{namespace}/wmr/trajectory', serialize_message(_stamp(msg, STAMP0)), log)
    for k, tau in enumerate(np.arange(0, 81) * DT):
        stamp = STAMP0 + tau
        odom = _stamp(Odometry(), stamp)
        odom.pose.pose.position.x = float(tau)
        odom.pose.pose.position.y = y0 + offset
        odom.pose.pose.orientation.w = 1.0
        writer.write(f'{namespace}/odom', serialize_message(odom), int(stamp * 1e9))
        if k % 10 == 0:
            ev = _stamp(TriggerEvent(index=k // 10, time=float(tau), inter_event_time=0.5,
                                     reason='first' if k == 0 else 'trigger', h_cbf=0.2,
                                     v=1.0), stamp)
            ev.tracking_error = [0.0, offset, 0.0]
            writer.write(f'{namespace}/wmr/events', serialize_message(ev),
                         int(stamp * 1e9) + 1000)


def _bag(path, **kwargs):
    with BagWriter(path, **kwargs) as writer:
        _write_robot(writer, '/robot1', 0.0, 0.002, [(2.0, 0.6, 0.3), (50.0, 0.0, 0.5)])
        _write_robot(writer, '/robot2', 3.0, 0.004, [(2.0, 0.6, 0.3)])
    return path


def test_namespaces_and_fitted_plane(tmp_path):
    bag = _bag(tmp_path / 'two')
    assert run_namespaces(['/robot1/odom', '/robot2/wmr/events', '/odom', '/robot1/plan',
                           '/x/odometry']) == ['', '/robot1', '/robot2']
    run = load_run(bag, '/robot1')
    (x0, x1), (y0, y1) = fit_limits([run])
    # Data: x 0..4 m, the near obstacle reaches y = 0.6 + 0.6; the one at x = 50 m is ignored.
    assert -0.5 < x0 < 0.0 and 4.0 < x1 < 4.5
    assert y1 >= 1.2 and y0 <= 0.0 and (y1 - y0) < 2.0


def test_split_bag_summarises_as_the_whole(tmp_path):
    from wmr_bag.summary import summarize
    whole = _bag(tmp_path / 'whole')
    split = _bag(tmp_path / 'split', max_bag_duration=1.0)
    assert len(list(split.glob('split_*.mcap'))) >= 4
    for ns in ('/robot1', '/robot2'):
        a, b = summarize(load_run(whole, ns)), summarize(load_run(split, ns))
        assert a == b and a['ticks'] == 81


def test_plot_without_namespace_draws_every_robot(tmp_path):
    import matplotlib.image
    bag = _bag(tmp_path / 'two')
    result = subprocess.run([sys.executable, str(BAG_PY), 'plot', str(bag)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert 'Warning' not in result.stderr and 'warning' not in result.stderr
    figure, summary_path = tmp_path / 'two.png', tmp_path / 'two_summary.json'
    image = matplotlib.image.imread(figure)
    assert image.shape[0] > 1000 and image[..., :3].std() > 0.05
    summary = json.loads(summary_path.read_text())
    assert summary['namespaces'] == ['/robot1', '/robot2']
    for ns, offset in (('/robot1', 0.002), ('/robot2', 0.004)):
        robot = summary['robots'][ns]
        assert robot['ticks'] == 81 and robot['events'] == 9
        assert abs(robot['rms_tracking_error'] - offset) < 1e-9


def test_one_namespace_and_unknown_namespace(tmp_path):
    bag = _bag(tmp_path / 'two')
    out = tmp_path / 'one.png'
    result = subprocess.run([sys.executable, str(BAG_PY), 'plot', str(bag), '--namespace',
                             'robot2', '-o', str(out)], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)['namespace'] == '/robot2' and out.exists()


def test_unknown_namespace_is_exit_2_naming_the_known_ones(tmp_path, capsys, bag_main):
    bag = _bag(tmp_path / 'two')
    assert bag_main(['plot', bag, '--namespace', '/robot3']) == 2
    err = capsys.readouterr().err
    assert "'/robot1', '/robot2'" in err and '/robot3' in err
    assert len(err.strip().splitlines()) == 1
    assert not list(tmp_path.glob('*.png'))


def test_exit_codes_of_bad_input(tmp_path, capsys, bag_main):
    (tmp_path / 'empty').mkdir()
    (tmp_path / 'junk').mkdir()
    (tmp_path / 'junk' / 'metadata.yaml').write_text('rosbag2_bagfile_information: [\n')
    # As a command once (no traceback, exit 2), then each case through main() in-process (an
    # exception it does not turn into an exit code fails the test).
    result = subprocess.run([sys.executable, str(BAG_PY), 'info', str(tmp_path / 'missing')],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and 'Traceback' not in result.stderr, result.stderr
    for args in (['info', str(tmp_path / 'missing')], ['plot', str(tmp_path / 'missing')],
                 ['info', str(tmp_path / 'empty')], ['info', str(tmp_path / 'junk')],
                 ['recover', str(tmp_path / 'missing')], ['info'], ['nonsense']):
        assert bag_main(args) == 2, (args, capsys.readouterr().err)
        assert capsys.readouterr().err.strip(), args          # a reason is given
