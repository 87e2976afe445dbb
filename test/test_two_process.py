"""A publisher and a subscriber in two separate processes find each other over DDS."""

import os
import pathlib
import selectors
import signal
import subprocess
import sys
import time

import pytest

from wmr_common.ros_isolation import isolated_environ, lease_domain_id

PEER = pathlib.Path(__file__).with_name('interface_peer.py')


def test_two_processes_exchange_project_messages(ros_domain):
    env = dict(os.environ)
    listener = subprocess.Popen([sys.executable, str(PEER), 'listen', '5'], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    talker = subprocess.Popen([sys.executable, str(PEER), 'talk', '5'], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = listener.communicate(timeout=60)
        talker.communicate(timeout=30)
    finally:
        for proc in (listener, talker):
            if proc.poll() is None:
                proc.kill()
    assert listener.returncode == 0, err
    rows = [line.split() for line in out.strip().splitlines()]
    assert [int(r[0]) for r in rows] == [0, 1, 2, 3, 4]
    assert all(r[1] == 'trigger' and r[2] == '0.500' for r in rows)
    assert [r[3] for r in rows] == ['-0.000', '-0.100', '-0.200', '-0.300', '-0.400']
    assert talker.returncode == 0


def test_other_domain_does_not_hear(ros_domain):
    """Isolation is real: a listener in another domain receives nothing from the talker."""
    env = dict(os.environ)
    other = lease_domain_id()
    listener = subprocess.Popen([sys.executable, str(PEER), 'listen', '1'],
                                env=isolated_environ(other.domain_id),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    talker = subprocess.Popen([sys.executable, str(PEER), 'talk', '3', '5'], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # The talker waits for a subscriber in its own domain; it must not find one.
        _, err = talker.communicate(timeout=40)
        assert talker.returncode == 1 and 'no subscriber' in err
    finally:
        other.release()
        for proc in (listener, talker):
            if proc.poll() is None:
                proc.kill()
                proc.wait()


def _wait_for_line(proc, words, timeout):
    """Read the child's output until a line holds ``words``; return the lines read.

    Reads the pipe's bytes directly: a buffered ``readline`` after ``select`` can take two
    lines that arrived together, return the first, and leave the second in its buffer where
    ``select`` no longer sees it (the wait then timed out on a node that was ready).
    """
    lines, pending = [], b''
    fd = proc.stdout.fileno()
    sel = selectors.DefaultSelector()
    sel.register(fd, selectors.EVENT_READ)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if not sel.select(timeout=0.2):
            continue
        chunk = os.read(fd, 65536)
        if not chunk:
            break
        pending += chunk
        *complete, pending = pending.split(b'\n')
        for raw in complete:
            lines.append(raw.decode(errors='replace') + '\n')
            if words in lines[-1]:
                return lines
    raise AssertionError(f'no line with {words!r} within {timeout} s:\n' + ''.join(lines))


@pytest.mark.parametrize('module, ready', [
    ('wmr_sim.sim_node', 'sim ready'),
    ('wmr_etc_controller.controller_node', 'ready:'),
])
def test_nodes_stop_promptly_on_ctrl_c_every_time(ros_domain, module, ready):
    """Issue 16 item 10: SIGINT ends the node promptly, cleanly, in each of 5 tries.

    Real time because it is a signal to a running process. "Promptly" is at most 3 s, or
    twice the time the same process took to start if that was longer: on a loaded machine
    both are slowed (the stop destroys what the start created), though not alike (a stop of
    3.47 s after a start of 2.96 s, two make tests side by side at load 10), while the bug
    this guards against, a node ignoring Ctrl-C for 8 s, stays beyond the bound wherever a
    start takes under 4 s (about 1 s on an idle machine). The delays before the signal vary
    the moment of the node's life it arrives at; none decides the outcome.
    """
    args = ['--ros-args', '-p', 'record_bag:=false'] if 'controller' in module else []
    for attempt in range(5):
        started = time.monotonic()
        proc = subprocess.Popen([sys.executable, '-m', module, *args], env=dict(os.environ),
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            _wait_for_line(proc, ready, 60.0)
            startup = time.monotonic() - started
            time.sleep(0.2 * attempt)              # at different moments of its life
            t0 = time.monotonic()
            proc.send_signal(signal.SIGINT)
            code = proc.wait(timeout=60.0)
            took = time.monotonic() - t0
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        output = proc.stdout.read()[-3000:]
        assert code == 0, (attempt, code, output)
        assert took < max(3.0, 2.0 * startup), (attempt, took, startup, output)
