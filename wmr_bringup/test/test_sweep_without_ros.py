"""A sweep is prepared and run without rclpy (issue 14: the ROS-free closed loop)."""

import json
import pathlib
import subprocess
import sys

SCENARIO = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts/scenarios/fig1.yaml'

_SCRIPT = '''
import json, sys
from wmr_bringup import sweep
from wmr_bringup.sweep_run import plan_layout, run_task
args = sweep.build_parser().parse_args(
    [sys.argv[1], '--runs', '2', '--seed', '5', '--out', 'unused',
     '--vary', 'controller.alpha=1.1:2.0'])
prepared = sweep.prepare(args)
after_prepare = sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy')
plans = {p.layout: plan_layout(p) for p in prepared.plans}
task = prepared.tasks[0]
summary = run_task(task, plans[task.layout])
after_run = sorted(m for m in sys.modules if m.split('.')[0] == 'rclpy')
print(json.dumps({'after_prepare': after_prepare, 'after_run': after_run,
                  'tasks': len(prepared.tasks), 'completed': summary['completed'],
                  'lane': [s.lane_half_width for s in task.setups]}))
'''


def test_sweep_preparation_and_a_run_do_not_import_rclpy():
    proc = subprocess.run([sys.executable, '-c', _SCRIPT, str(SCENARIO)], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got['after_prepare'] == [] and got['after_run'] == []
    assert got['tasks'] == 2 and got['completed'] is True
    # The lane half-width default still comes from the controller's declared parameters.
    from wmr_etc_controller.node_parameters import PARAMETER_DEFAULTS
    assert got['lane'] == [PARAMETER_DEFAULTS['lane_half_width']]
