"""System tests: a run tells the truth (issue 22 item 5), judged from the bag's ground truth.

A recorder that dies is said, not hidden. A long line (SHORT_SCENARIO's, 300 s) runs at real
time with real node processes over DDS in the test's own ROS domain; once the bag on disk
holds 100 odometry samples after the first event the test kills the recorder (SIGKILL: no
summary, footer or metadata.yaml then). run_scenario must name the death and its signal,
recover the bag, summarise the recovered part marked INCOMPLETE with the lost span, and exit
1, leaving no process behind. The recovered part is checked against the bag itself, read
independently (rosbags): its last ground-truth sample and t0 from the events. Real time: what
it tests is the recorder dying while the nodes run on, and "nothing recorded after the kill"
compares the ground truth's stamps with the wall time of the kill (the nodes' clock is the
system clock).

A robot whose base cannot keep up (the simulator's v_max 0.03 m/s under a 0.5 m/s
reference, lockstep, in one process) stalls and ends far from its goal: both are found from
the ground truth, shown in the headline, and ``--strict`` exits 1 on them.
"""

import json
import os
import pathlib
import re
import signal
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import numpy as np  # noqa: E402, I100

from system_support import (domain_processes, messages_on_disk,  # noqa: E402, I100
                            read_bag, run_scenario, ScenarioProcess, SHORT_SCENARIO, stamp,
                            wait_until, write_scenario)

#: A 300 s line: whatever the load, the kill comes before its end (every wait is shorter).
LONG_SCENARIO = dict(SHORT_SCENARIO, name='long',
                     reference=dict(SHORT_SCENARIO['reference'], duration=300.0))


def test_a_recorder_killed_mid_run_is_named_recovered_and_summarised_incomplete(
        ros_domain, tmp_path):
    scenario = write_scenario(tmp_path / 'long.yaml', LONG_SCENARIO)
    out = tmp_path / 'run'
    proc = ScenarioProcess([str(scenario), '--out', str(out)])

    # Into the tracking, by what is on disk: more than 100 odometry samples after the first
    # event (any later moment of the tracking is the same case).
    at_first_event = {}

    def tracking():
        counts = messages_on_disk(out / 'bag')
        if counts.get('/wmr/events', 0) >= 1:
            at_first_event.setdefault('odom', counts.get('/odom', 0))
            return counts.get('/odom', 0) > at_first_event['odom'] + 100
        return False
    try:
        assert proc.stdout.wait_for('run_scenario: tracking', 90.0), proc.output
        assert wait_until(tracking, 60.0, period=0.2), proc.output
        recorders = [pid for pid, cmd in domain_processes(ros_domain).items()
                     if 'bag.py' in cmd and ' record ' in f' {cmd} ']
        assert recorders, domain_processes(ros_domain)
        killed = time.time()
        for pid in recorders:
            os.kill(pid, signal.SIGKILL)
        code = proc.wait(timeout=90.0)
    finally:
        proc.kill()
    assert code == 1, proc.output
    err = proc.stderr.text
    assert 'recorder exited with code -9 (killed by SIGKILL)' in err, proc.output
    assert 'recovered the bag (' in err, proc.output
    assert 'no finalised bag' not in err
    assert wait_until(lambda: not domain_processes(ros_domain), 20.0), \
        domain_processes(ros_domain)
    # The bag was recovered (the original kept beside it) and reads on its own.
    bag_dir = out / 'bag'
    assert (bag_dir / 'metadata.yaml').exists()
    assert list(bag_dir.glob('*.mcap.unfinished')), list(bag_dir.iterdir())
    bag = read_bag(bag_dir)
    truth = [stamp(m.header) for _, m in bag['/sim/ground_truth']]
    events = [m for _, m in bag['/wmr/events']]
    assert len(truth) > 100 and events, {k: len(v) for k, v in bag.items()}
    t0 = min(stamp(e.header) - e.time for e in events)
    last = max(truth) - t0
    # Nothing was recorded after the kill (the node clock is the system clock here).
    assert max(truth) <= killed + 1e-3
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['completed'] is False and summary['exit_code'] == 1
    recording = summary['recording']
    assert recording['recorder_exit_code'] == -9 and recording['recorder_signal'] == 'SIGKILL'
    assert recording['recovered'] is True and recording['recovered_messages'] > len(truth)
    assert recording['died_at'] >= killed
    first = summary['problems'][0]
    assert first.startswith('INCOMPLETE: the recorder exited with code -9 (killed by SIGKILL) '
                            'without finalising the bag; the bag was recovered'), first
    match = re.search(r'ends at tau (\d+\.\d+) s; lost: tau (\d+\.\d+) s to (\d+\.\d+) s '
                      r'\((\d+\.\d+) s,', first)
    assert match, first
    end, lost_from, lost_to, lost = (float(g) for g in match.groups())
    # On the trajectory clock (the summary's t0 of a bag with one event may sit up to one
    # odometry period from stamp - time: it then takes the old bags' reading, see RunData.t0).
    assert end == lost_from and abs(end - last) <= 0.0105, (first, last)
    # The lost span itself is clock-independent: from the last ground truth to the death.
    assert abs(lost - (recording['died_at'] - max(truth))) < 2e-3 and lost > 0.0, first
    assert abs(lost - (lost_to - lost_from)) < 2e-3
    # The recovered part is summarised: its ticks are the recovered odometry in the window.
    robot = summary['robots']['long']
    assert robot['ticks'] > 100 and robot['events'] == len(events)
    headline = [line for line in proc.stdout.text.splitlines() if line.startswith('  long:')]
    assert len(headline) == 1 and 'INCOMPLETE' in headline[0], proc.output


def test_a_robot_that_cannot_keep_up_is_a_stall_and_not_arrived_and_strict_fails(
        ros_domain, tmp_path):
    data = dict(SHORT_SCENARIO, obstacles=[], sim={'v_max': 0.03})
    scenario = write_scenario(tmp_path / 'weak.yaml', data)
    out = tmp_path / 'run'
    code, proc = run_scenario([str(scenario), '--out', str(out), '--lockstep', '--strict',
                               '--single-process'], timeout=150.0)
    assert code == 1, proc.output
    bag = read_bag(out / 'bag')
    truth = [m for _, m in bag['/sim/ground_truth']]
    t = np.array([stamp(m.header) for m in truth])
    p = np.array([[m.pose.pose.position.x, m.pose.pose.position.y] for m in truth])
    events = [m for _, m in bag['/wmr/events']]
    t0 = min(stamp(e.header) - e.time for e in events)
    # A replan (on the controller's stall event) may follow: the goal is the last plan's end.
    plan, last_plan = bag['/wmr/trajectory'][0][1], bag['/wmr/trajectory'][-1][1]
    # Oracle: the reference moves at 0.5 m/s for its 6 s; the robot never reaches 0.05 m/s.
    assert min(plan.v[:-1]) >= 0.5 - 1e-9 and plan.t[-1] == 6.0
    tau = t - t0
    inside = (tau >= 0.0) & (tau <= 6.0)
    speed = np.hypot(*np.diff(p, axis=0).T) / np.diff(t)
    assert speed[inside[1:] & inside[:-1]].max() < 0.05
    goal = float(np.hypot(p[-1, 0] - last_plan.x[-1], p[-1, 1] - last_plan.y[-1]))
    assert goal > 1.0
    summary = json.loads((out / 'summary.json').read_text())
    robot = summary['robots']['short']
    if len(bag['/wmr/trajectory']) == 1:     # the one plan: one stall, the whole 6 s
        assert robot['stalls'] == 1
        assert abs(robot['stall_time'] - 6.0) <= 0.0105, robot['stall_time']
    assert robot['stalls'] >= 1 and robot['stall_time'] > 2.0, robot
    assert abs(robot['final_goal_distance'] - goal) < 1e-9
    assert any(line.startswith('stall: the robot stood') and '(longer than 2 s)' in line
               for line in summary['problems']), summary['problems']
    assert any(line.startswith('not arrived:') for line in summary['problems'])
    headline = [line for line in proc.stdout.text.splitlines() if line.startswith('  short:')]
    assert len(headline) == 1 and f"STALLS {robot['stalls']} (" in headline[0], proc.output
    assert f'end {1000.0 * goal:.1f} mm from the goal' in headline[0]
    assert '--strict:' in proc.stderr.text and 'stall:' in proc.stderr.text
