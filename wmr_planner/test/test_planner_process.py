"""planner_node as a real process: --help, misspelt parameters, Ctrl-C every time, exit codes."""

import pathlib
import signal
import subprocess
import sys
import threading
import time

import pytest

SCENARIOS = pathlib.Path(__file__).resolve().parents[2] / 'bringup_scripts' / 'scenarios'
NODE = [sys.executable, '-m', 'wmr_planner.planner_node']


class _Process:
    """A planner_node process whose stderr lines are collected by a reader thread."""

    def __init__(self, *ros_args):
        self.proc = subprocess.Popen(NODE + ['--ros-args', *map(str, ros_args)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                     text=True)
        self.lines = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stderr:
            self.lines.append(line.rstrip())

    def wait_for(self, word, timeout=30.0):
        deadline = time.monotonic() + timeout
        while not any(word in line for line in self.lines):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise AssertionError(f'no {word!r} in the log: {self.lines}')
            time.sleep(0.02)

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)


def test_help_lists_the_parameters_and_exits_0():
    result = subprocess.run(NODE + ['--help'], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    for name in ('scenario_file', 'robot_radius', 'nodes', 'replan_on_change'):
        assert f'  {name}' in result.stdout
    assert 'Robot radius r of eq. (9) [m]' in result.stdout and 'in (0, 100]' in result.stdout


def test_invalid_parameter_exits_2_with_one_line(ros_domain):
    result = subprocess.run(NODE + ['--ros-args', '-p', 'robot_radius:=0.0'],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    fatal = [line for line in result.stderr.splitlines() if 'FATAL' in line]
    assert len(fatal) == 1 and "'robot_radius' = 0.0: out of range" in fatal[0], result.stderr
    assert 'Traceback' not in result.stderr


def test_misspelt_name_warns_with_the_closest_and_integers_stand_for_doubles(ros_domain):
    node = _Process('-p', 'robot_radus:=0.3', '-p', 'margin:=0', '-p', 'nodes:=20',
                    '-p', 'reference.duration:=5')
    try:
        node.wait_for('planned (start-up)')
        warning = [line for line in node.lines if 'robot_radus' in line]
        assert warning and "did you mean 'robot_radius'?" in warning[0], node.lines
    finally:
        node.proc.send_signal(signal.SIGINT)
        assert node.proc.wait(timeout=10) == 0
        node.kill()


@pytest.mark.parametrize('delay', [0.0, 0.05, 0.15, 0.3, 0.6])
def test_ctrl_c_is_prompt_even_mid_solve(ros_domain, delay):
    # N = 400 with three obstacles: a solve takes far longer than the 2 s allowed, so a
    # SIGINT at these delays after start-up lands while the worker thread is solving.
    started = time.monotonic()
    node = _Process('-p', f'scenario_file:={SCENARIOS / "three_obstacles.yaml"}',
                    '-p', 'nodes:=400')
    try:
        node.wait_for('planner ready')
        # Real time is what this tests (a signal against a solve in a worker thread). The
        # bound scales with this machine's load: a prompt exit takes no longer than twice
        # the start did (at least 2 s; a stop is not slowed exactly as its start: 3.47 s
        # after a 2.96 s start in test_two_process at load 10), while waiting for the solve
        # would take far longer.
        bound = max(2.0, 2.0 * (time.monotonic() - started))
        time.sleep(delay)
        sent = time.monotonic()
        node.proc.send_signal(signal.SIGINT)
        code = node.proc.wait(timeout=60)
        took = time.monotonic() - sent
        assert took < bound, (f'exited {took:.2f} s after SIGINT (delay {delay} s, bound '
                              f'{bound:.2f} s)')
        assert code == 0, node.lines
        assert not any('Traceback' in line for line in node.lines), node.lines
    finally:
        node.kill()
