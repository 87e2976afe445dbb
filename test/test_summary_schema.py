"""docs/summary_schema.md lists exactly the keys the summaries produce.

A small synthetic bag (two robots, every run topic, written with BagWriter: no DDS) is
summarised three ways: ``wmr_bag.summary.summarize`` per robot, ``bag.py plot`` with several
robots, and the run-level summary of ``run_scenario.py`` (its ``summarise`` function, wherever
it lives, with the extra keys its callers pass). Each set of keys must equal the keys of the
matching section of the page, so a new key needs its line there and a dropped key loses it.
"""

import ast
import importlib
import importlib.util
import inspect
import json
import math
import pathlib
import re
import subprocess
import sys
import types

from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import UInt32

from wmr_bag.summary import load_run, summarize
from wmr_bag.writer import BagWriter
from wmr_common.unicycle import TimedTrajectory
from wmr_interfaces.msg import CircleObstacle, CriticState, Trajectory, TriggerEvent

ROOT = pathlib.Path(__file__).resolve().parents[1]
SCHEMA = ROOT / 'docs' / 'summary_schema.md'
BAG_PY = ROOT / 'bringup_scripts' / 'bag.py'
#: Where the run-level summary of run_scenario.py may live.
RUNNER_SOURCES = [ROOT / 'bringup_scripts' / 'run_scenario.py',
                  *sorted((ROOT / 'wmr_bringup' / 'wmr_bringup').glob('*.py'))]
NAMESPACES = ('/robot1', '/robot2')
PER_ROBOT = 'Per robot'
RUN_LEVEL = 'Run level'
PLOT_MULTI = 'several robots'


def documented(section):
    """Return the keys of the table under the ``##`` heading that contains ``section``."""
    keys, inside = [], False
    for line in SCHEMA.read_text().splitlines():
        if line.startswith('## '):
            inside = section in line
        elif inside:
            match = re.match(r'\|\s*`([^`]+)`\s*\|', line)
            if match:
                keys.append(match.group(1))
    assert keys, f'{SCHEMA} has no key table under a heading with {section!r}'
    assert len(keys) == len(set(keys)), f'a key is listed twice under {section!r}: {keys}'
    return set(keys)


def _stamp(msg, t):
    sec = math.floor(t)
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(sec), int(round((t - sec) * 1e9))
    msg.header.frame_id = 'odom'
    return msg


def _write_run(writer, ns, y0):
    """One robot: a 4 s line, odometry at 20 Hz, an event every 0.5 s, critic weights."""
    t = np.linspace(0.0, 4.0, 21)
    traj = TimedTrajectory.from_rollout(t, [0.0, y0, 0.0], np.tile([0.5, 0.0], (20, 1)))
    start = 10.0
    topics = {'odom': 'nav_msgs/msg/Odometry', 'sim/ground_truth': 'nav_msgs/msg/Odometry',
              'sim/collisions': 'std_msgs/msg/UInt32', 'plan': 'nav_msgs/msg/Path',
              'wmr/trajectory': 'wmr_interfaces/msg/Trajectory',
              'wmr/events': 'wmr_interfaces/msg/TriggerEvent',
              'wmr/critic': 'wmr_interfaces/msg/CriticState'}
    for name, msgtype in topics.items():
        writer.add_topic(f'{ns}/{name}', msgtype)

    def write(name, msg, time):
        writer.write(f'{ns}/{name}', serialize_message(msg), int(round(time * 1e9)))

    plan = _stamp(Path(), start)
    for x, y, _ in traj.states:
        pose = PoseStamped()
        pose.pose.position.x, pose.pose.position.y = float(x), float(y)
        plan.poses.append(pose)
    write('plan', plan, start)
    write('wmr/trajectory', _stamp(Trajectory(
        t=list(traj.t), x=list(traj.states[:, 0]), y=list(traj.states[:, 1]),
        theta=list(traj.states[:, 2]), v=list(traj.controls[:, 0]),
        omega=list(traj.controls[:, 1]), x_ref=list(traj.states[:, 0]),
        y_ref=list(traj.states[:, 1]), obstacles=[CircleObstacle(x=2.0, y=y0 + 1.0, radius=0.3)],
        robot_radius=0.2, margin=0.1, success=True), start), start)
    write('sim/collisions', UInt32(data=0), start)
    tau = np.round(np.arange(81) * 0.05, 9)
    desired, _ = traj.sample(tau)
    index = 0
    for k, time in enumerate(tau):
        odom = _stamp(Odometry(), start + time)
        odom.pose.pose.position.x = float(desired[k, 0])
        odom.pose.pose.position.y = float(desired[k, 1] + 0.01)
        odom.pose.pose.orientation.w = 1.0
        odom.twist.twist.linear.x = 0.5
        write('odom', odom, start + time)
        write('sim/ground_truth', odom, start + time)
        if k % 10 == 0:
            reason = 'first' if k == 0 else 'end' if k == 80 else 'trigger'
            event = _stamp(TriggerEvent(index=index, time=float(time), reason=reason,
                                        inter_event_time=0.0 if k == 0 else 0.5,
                                        h_cbf=0.29, v=0.5, omega=0.0), start + time + 1e-3)
            event.tracking_error = [0.0, 0.01, 0.0]
            write('wmr/events', event, start + time + 1e-3)
            write('wmr/critic', _stamp(CriticState(event_index=index, weights=[1.0, 0.5]),
                                       start + time + 1e-3), start + time + 1e-3)
            index += 1


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp('schema') / 'bag'
    with BagWriter(path) as writer:
        for k, ns in enumerate(NAMESPACES):
            _write_run(writer, ns, 3.0 * k)
    return path


def test_per_robot_keys_are_documented(bag):
    summary = summarize(load_run(bag, NAMESPACES[0]))
    assert summary['ticks'] > 0 and summary['events'] > 1, 'the synthetic run is not a run'
    produced, listed = set(summary), documented(PER_ROBOT)
    assert produced - listed == set(), f'produced but not documented in {SCHEMA.name}'
    assert listed - produced == set(), f'documented in {SCHEMA.name} but not produced'


def test_bag_plot_keys_are_documented(bag, tmp_path):
    out = tmp_path / 'summary.json'
    result = subprocess.run([sys.executable, str(BAG_PY), 'plot', str(bag), '--no-figure',
                             '--summary', str(out)], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    summary = json.loads(out.read_text())
    assert set(summary) == documented(PLOT_MULTI)
    assert sorted(summary['robots']) == list(NAMESPACES)
    for ns, robot in summary['robots'].items():
        assert set(robot) == documented(PER_ROBOT), ns


def _runner_summarise():
    """Return the function that writes DIR/summary.json and the extra keys its callers pass."""
    found, extra = None, set()
    for source in RUNNER_SOURCES:
        tree = ast.parse(source.read_text())
        for node in tree.body:
            if isinstance(node, ast.FunctionDef) and node.name == 'summarise':
                found = source
        for node in ast.walk(tree):
            if (isinstance(node, ast.Call) and getattr(node.func, 'id', None) == 'summarise'):
                for arg in [*node.args, *(k.value for k in node.keywords)]:
                    if isinstance(arg, ast.Dict):
                        extra |= {k.value for k in arg.keys if isinstance(k, ast.Constant)}
    assert found is not None, f'no function summarise() in {[str(s) for s in RUNNER_SOURCES]}'
    if found.parent.name == 'bringup_scripts':
        spec = importlib.util.spec_from_file_location('_schema_run_scenario', found)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    else:
        module = importlib.import_module(f'wmr_bringup.{found.stem}')
    return module.summarise, extra


def test_run_level_keys_are_documented(bag, tmp_path):
    summarise, extra = _runner_summarise()
    assert extra, 'found no extra keys passed to summarise() (the test reads them from calls)'
    (tmp_path / 'bag').symlink_to(bag, target_is_directory=True)
    runs = [types.SimpleNamespace(name=ns.strip('/'), namespace=ns, lane_half_width=0.3)
            for ns in NAMESPACES]
    kwargs = {'problems': []} if 'problems' in inspect.signature(summarise).parameters else {}
    summary = summarise(runs, tmp_path, 'schema', {key: None for key in extra}, **kwargs)
    per_robot = documented(PER_ROBOT)
    run_level = documented(RUN_LEVEL)
    # The first robot's keys are copied to the top level; a key documented at run level
    # (e.g. problems) is the run's own there.
    top = set(summary) - (per_robot - run_level)
    assert top - run_level == set(), 'run-level keys produced but not documented'
    assert run_level - top == set(), 'documented run-level keys not produced'
    assert sorted(summary['robots']) == [ns.strip('/') for ns in NAMESPACES]
    for name, robot in summary['robots'].items():
        assert set(robot) - per_robot == {'figure'}, name
        assert per_robot - set(robot) == set(), name
