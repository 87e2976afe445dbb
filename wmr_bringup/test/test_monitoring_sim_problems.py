"""The simulators' warnings that are problems of a run: a base braking for a stale command."""

from wmr_bringup.monitoring import sim_log_problems


def test_monitoring_reports_the_sims_braking_as_a_problem():
    log = ('[WARN] [1.0] [sim_node]: no good cmd_vel for 0.5 s (cmd_vel_timeout): stopping '
           'the robot until the next command\n[INFO] [1.1] [sim_node]: fine\n')
    assert sim_log_problems('robot1.sim_node', log) == [
        'robot1.sim_node: no good cmd_vel for 0.5 s (cmd_vel_timeout): stopping the robot '
        'until the next command']
