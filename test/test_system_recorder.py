"""System test: a recorder that dies is said, not hidden (issue 22 item 5).

A short scenario (a 6 s line) runs at real time with real node processes over DDS in the
test's own ROS domain; 2.5 s into the tracking the test kills the recorder with SIGKILL (the
bag has no summary, footer or metadata.yaml then). run_scenario must name the death and its
signal, recover the bag, summarise the recovered part marked INCOMPLETE with the lost span,
and exit 1, leaving no process behind. The recovered part is checked against the bag itself,
read independently (rosbags): its last ground-truth sample and t0 from the events.
"""

import json
import os
import pathlib
import re
import signal
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from system_support import (domain_processes, read_bag, ScenarioProcess,  # noqa: E402, I100
                            SHORT_SCENARIO, stamp, wait_until, write_scenario)


def test_a_recorder_killed_mid_run_is_named_recovered_and_summarised_incomplete(
        ros_domain, tmp_path):
    scenario = write_scenario(tmp_path / 'short.yaml', SHORT_SCENARIO)
    out = tmp_path / 'run'
    proc = ScenarioProcess([str(scenario), '--out', str(out)])
    try:
        assert proc.stdout.wait_for('run_scenario: tracking', 90.0), proc.output
        time.sleep(2.5)          # into the tracking (6 s): any moment of it is the same case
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
    robot = summary['robots']['short']
    assert robot['ticks'] > 100 and robot['events'] == len(events)
    headline = [line for line in proc.stdout.text.splitlines() if line.startswith('  short:')]
    assert len(headline) == 1 and 'INCOMPLETE' in headline[0], proc.output
