"""Supervisor.stop_all: stages stop together, one stage after the other, with escalation.

Real child processes, and no clock in the assertions: each child's SIGINT handler waits on
marker files the others write, so the outcome (exit codes) tells what was signalled when.
"""

import pathlib
import sys
import textwrap

from wmr_bringup.supervisor import Supervisor

# On SIGINT: write <name>.int, then wait until every marker in WAIT exists, then exit 0.
# Exits 3 if the markers do not appear within 20 s (a stage signalled one by one: its
# first child waits for a sibling that is only signalled once it has exited).
CHILD = textwrap.dedent('''
    import os, pathlib, signal, sys, time
    d, name, wait = pathlib.Path(sys.argv[1]), sys.argv[2], sys.argv[3:]
    def on_int(*_):
        (d / (name + '.int')).write_text('')
        end = time.monotonic() + 20.0
        while not all((d / w).exists() for w in wait):
            if time.monotonic() > end:
                os._exit(3)
            time.sleep(0.01)
        (d / (name + '.exit')).write_text('')
        os._exit(0)
    signal.signal(signal.SIGINT, on_int)
    (d / (name + '.ready')).write_text('')
    while True:
        time.sleep(0.05)
''')


def _start(sup: Supervisor, tmp: pathlib.Path, name: str, *wait: str, stop_timeout=30.0):
    script = tmp / 'child.py'
    if not script.exists():
        script.write_text(CHILD)
    child = sup.start(name, [sys.executable, str(script), str(tmp), name, *wait],
                      stop_timeout=stop_timeout)
    return child


def _wait_ready(tmp: pathlib.Path, *names: str) -> None:
    import time
    end = time.monotonic() + 30.0
    while not all((tmp / f'{n}.ready').exists() for n in names):
        assert time.monotonic() < end, 'children did not start'
        time.sleep(0.02)


def test_a_stage_is_signalled_together_and_stages_in_order(tmp_path: pathlib.Path):
    sup = Supervisor(tmp_path / 'logs', None)
    # a and b each wait for the other's SIGINT: only a stage signalled at once exits cleanly.
    _start(sup, tmp_path, 'a', 'b.int')
    _start(sup, tmp_path, 'b', 'a.int')
    # c (the next stage) must only be signalled after a and b have exited.
    _start(sup, tmp_path, 'c', 'a.exit', 'b.exit')
    _wait_ready(tmp_path, 'a', 'b', 'c')
    codes = sup.stop_all([['a', 'b'], ['c']])
    assert codes == {'a': 0, 'b': 0, 'c': 0}
    assert all(c.expected_exit for c in sup.children)
    assert sup.failed() == []


def test_one_by_one_the_same_pair_would_deadlock(tmp_path: pathlib.Path):
    """The oracle of the test above: signalled one by one, a waits for b and is escalated."""
    sup = Supervisor(tmp_path / 'logs', None)
    _start(sup, tmp_path, 'a', 'b.int', stop_timeout=1.0)
    _start(sup, tmp_path, 'b', 'a.int', stop_timeout=1.0)
    _wait_ready(tmp_path, 'a', 'b')
    codes = sup.stop_all(['a', 'b'])
    assert codes['a'] != 0          # SIGTERM after its 1 s SIGINT grace
    assert codes['b'] == 0          # a's SIGINT marker was there when b got its own


def test_a_child_ignoring_sigint_is_escalated_and_the_others_of_its_stage_exit(
        tmp_path: pathlib.Path):
    sup = Supervisor(tmp_path / 'logs', None)
    _start(sup, tmp_path, 'stuck', 'never', stop_timeout=0.5)
    _start(sup, tmp_path, 'fine', stop_timeout=0.5)
    _wait_ready(tmp_path, 'stuck', 'fine')
    codes = sup.stop_all([['stuck', 'fine']])
    assert codes['fine'] == 0
    assert codes['stuck'] not in (0, None)
    assert not any(c.running for c in sup.children)


def test_children_not_named_follow_and_an_exited_child_keeps_its_code(tmp_path: pathlib.Path):
    sup = Supervisor(tmp_path / 'logs', None)
    done = sup.start('done', [sys.executable, '-c', 'raise SystemExit(4)'])
    assert done.proc is not None
    done.proc.wait(timeout=30.0)
    _start(sup, tmp_path, 'rest')
    _wait_ready(tmp_path, 'rest')
    codes = sup.stop_all([['missing', 'done']])
    assert codes == {'done': 4, 'rest': 0}
