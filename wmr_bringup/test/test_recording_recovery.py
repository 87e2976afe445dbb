"""A recorder that dies: its bag is recovered and summarised INCOMPLETE with the lost span.

ROS-free and deterministic: the recorder's unfinished bag is a copy of a bag taken while the
project's writer still had it open (flushed, no summary, no metadata.yaml), as a kill -9
leaves it; the dead recorder is a child record with exit code -9. The oracle is what was
written: the last ground-truth stamp, t0, and the moment the death was noticed.
"""

import json
import shutil
import signal
import types

from rclpy.serialization import serialize_message

from wmr_bag.writer import BagWriter
from wmr_bringup.run_parameters import RobotRun
from wmr_bringup.run_summary import summarise
from wmr_bringup.runner import exit_text, recover_recording
from wmr_common.conversions import fill_odometry, odometry_message, time_from_ns
from wmr_interfaces.msg import Trajectory, TriggerEvent

T0, DT, SPEED = 1000.0, 0.01, 0.5
SAMPLES = 301                   # tau 0 .. 3 s
DIED_AT = T0 + 3.77             # when the runner noticed the death (recorder's clock)


def _header(msg, stamp):
    time_from_ns(int(round(stamp * 1e9)), msg.header.stamp)
    msg.header.frame_id = 'odom'
    return msg


def _unfinished_bag(tmp_path):
    """Return the directory of an unfinished bag (as kill -9 leaves one) of a 3 s drive."""
    source, bag = tmp_path / 'writing', tmp_path / 'run' / 'bag'
    writer = BagWriter(source, flush_interval=1e6, flush_thread=False)
    for name, kind in (('/odom', 'nav_msgs/msg/Odometry'),
                       ('/sim/ground_truth', 'nav_msgs/msg/Odometry'),
                       ('/wmr/trajectory', 'wmr_interfaces/msg/Trajectory'),
                       ('/wmr/events', 'wmr_interfaces/msg/TriggerEvent')):
        writer.add_topic(name, kind)
    t = [0.0, 10.0]
    writer.write('/wmr/trajectory', serialize_message(_header(Trajectory(
        t=t, x=[0.0, 5.0], y=[0.0, 0.0], theta=[0.0, 0.0], v=[SPEED], omega=[0.0],
        robot_radius=0.2, margin=0.1, success=True), T0 - 0.5)), int((T0 - 0.5) * 1e9))
    for k in range(SAMPLES):
        stamp = T0 + k * DT
        ns = int(round(stamp * 1e9))
        odom = fill_odometry(odometry_message('odom', 'base_link'), ns, (SPEED * k * DT, 0.0,
                                                                         0.0), (SPEED, 0.0))
        for name in ('/odom', '/sim/ground_truth'):
            writer.write(name, serialize_message(odom), ns)
        if k in (0, 150):
            event = _header(TriggerEvent(index=k // 150, time=k * DT, v=SPEED, h_cbf=0.4,
                                         reason='first' if k == 0 else 'trigger'), stamp)
            writer.write('/wmr/events', serialize_message(event), ns)
    writer.flush()
    bag.mkdir(parents=True)
    for file in source.glob('*.mcap'):
        shutil.copy(file, bag / file.name)        # as the kill left it: no footer
    writer.close()
    assert not (bag / 'metadata.yaml').exists()
    return bag


def _dead_recorder_run(out, code=-9):
    recorder = types.SimpleNamespace(name='recorder', returncode=code)
    return types.SimpleNamespace(out=out, supervisor=types.SimpleNamespace(children=[recorder]),
                                 died={'recorder'}, recorder_died_at=DIED_AT)


def test_exit_text_names_the_signal():
    assert exit_text(-9) == 'exited with code -9 (killed by SIGKILL)'
    assert exit_text(-int(signal.SIGSEGV)) == 'exited with code -11 (killed by SIGSEGV)'
    assert exit_text(1) == 'exited with code 1'


def test_a_killed_recorders_bag_is_recovered_and_summarised_with_the_lost_span(tmp_path,
                                                                               capsys):
    bag = _unfinished_bag(tmp_path)
    run = _dead_recorder_run(bag.parent)
    recording = recover_recording(run)
    err = capsys.readouterr().err
    assert 'the recorder exited with code -9 (killed by SIGKILL) without finalising the bag' \
        in err and 'recovered the bag (' in err, err
    assert (bag / 'metadata.yaml').exists()
    assert recording['recovered'] is True and recording['recorder_signal'] == 'SIGKILL'
    assert recording['recovered_messages'] == 1 + 2 * SAMPLES + 2
    summary = summarise([RobotRun('r', '', {}, {}, {}, lane_half_width=0.4)], bag.parent, 'r',
                        {'completed': False, 'exit_code': 1, 'recording': recording}, [])
    last = (SAMPLES - 1) * DT
    assert summary['problems'][0] == (
        'INCOMPLETE: the recorder exited with code -9 (killed by SIGKILL) without finalising '
        f'the bag; the bag was recovered ({recording["recovered_messages"]} messages); it ends '
        f'at tau {last:.3f} s; lost: tau {last:.3f} s to {DIED_AT - T0:.3f} s '
        f'({DIED_AT - T0 - last:.3f} s, until the death was noticed and the run stopped)')
    assert summary['ticks'] == SAMPLES            # the recovered part is summarised
    assert summary['recording'] == recording


def test_a_recorder_that_finalised_the_bag_is_no_recording_problem(tmp_path):
    bag = _unfinished_bag(tmp_path)
    recover_recording(_dead_recorder_run(bag.parent))       # now finalised
    alive = types.SimpleNamespace(out=bag.parent, died=set(), recorder_died_at=None,
                                  supervisor=types.SimpleNamespace(children=[
                                      types.SimpleNamespace(name='recorder', returncode=0)]))
    assert recover_recording(alive) is None


def test_no_figure_gives_the_same_summary_and_draws_nothing(tmp_path):
    """``--no-figure``: summary.json holds the same figures, ``figure`` null, no PNG written."""
    bag = _unfinished_bag(tmp_path)
    recover_recording(_dead_recorder_run(bag.parent))
    runs = [RobotRun('r', '', {}, {}, {}, lane_half_width=0.4)]
    extra = {'completed': True, 'exit_code': 0}
    drawn = summarise(runs, bag.parent, 'r', dict(extra), [])
    assert (bag.parent / 'figure.png').stat().st_size > 0
    (bag.parent / 'figure.png').unlink()
    plain = summarise(runs, bag.parent, 'r', dict(extra), [], figures=False)
    assert not (bag.parent / 'figure.png').exists()
    assert plain['figure'] is None and plain['robots']['r']['figure'] is None
    assert drawn['figure'] == str(bag.parent / 'figure.png')
    strip = ('figure', 'robots')
    assert {k: v for k, v in plain.items() if k not in strip} == \
        {k: v for k, v in drawn.items() if k not in strip}
    assert json.loads((bag.parent / 'summary.json').read_text())['figure'] is None
