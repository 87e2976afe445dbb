"""The lockstep comparison of two runs (``system_support.assert_runs_repeat``) can fail.

The system tests that use it (test_system_unknown.py, test_system_replan.py and, per robot,
test_system_lockstep_multi.py) pass on runs that repeat; these feed it made-up bags that differ
in one way each, and one that differs only in a wall-time field.
"""

import copy
import dataclasses
import pathlib
import sys

import pytest

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from system_support import assert_runs_repeat  # noqa: E402, I100


@dataclasses.dataclass
class Stamp:
    sec: int
    nanosec: int


@dataclasses.dataclass
class Header:
    stamp: Stamp


@dataclasses.dataclass
class Stamped:
    header: Header
    value: float
    solve_time: float = 0.0
    rows: list = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class Twist:
    v: float


LEAST = {'/odom': 5, '/wmr/events': 2, '/wmr/trajectory': 1}


def _msg(k, value=0.0, solve_time=0.0):
    return Stamped(Header(Stamp(k // 10, (k % 10) * 100_000_000)), value, solve_time,
                   [Twist(0.1 * k)])


def _bag():
    return {'/odom': [(k, _msg(k, 0.5 * k)) for k in range(8)],
            '/wmr/events': [(k, _msg(k)) for k in (1, 4, 6)],
            '/wmr/trajectory': [(0, _msg(0, 1.0, solve_time=0.25))],
            '/cmd_vel': [(k, Twist(0.2 * k)) for k in (1, 4, 6)]}


def test_identical_runs_pass_and_wall_fields_and_bag_ends_are_left_out():
    first, second = _bag(), _bag()
    second['/wmr/trajectory'] = [(0, _msg(0, 1.0, solve_time=9.0))]
    second['/odom'] = second['/odom'][:-1] + [second['/odom'][2]]  # shorter, and a repeat
    assert_runs_repeat(first, second, LEAST)


@pytest.mark.parametrize('change, message', [
    (lambda b: b['/odom'][3][1].__setattr__('value', 7.0), 'stamps differ'),
    (lambda b: b['/odom'][3][1].rows[0].__setattr__('v', 7.0), 'stamps differ'),
    (lambda b: b['/wmr/trajectory'][0][1].__setattr__('value', 2.0), 'stamps differ'),
    (lambda b: b.__setitem__('/odom', b['/odom'][:4]), "'/odom', 4"),
    (lambda b: b['/wmr/events'].pop(), "'/wmr/events'"),
    (lambda b: b['/odom'].append((9, _msg(3, 9.0))), 'two different messages'),
    (lambda b: b['/cmd_vel'][1][1].__setattr__('v', 0.0), None),
    (lambda b: b['/cmd_vel'].pop(), None),
])
def test_a_run_that_differs_in_one_way_fails(change, message):
    first, second = _bag(), copy.deepcopy(_bag())
    change(second)
    with pytest.raises(AssertionError, match=message):
        assert_runs_repeat(first, second, LEAST)


def test_one_command_per_event_is_required():
    first, second = _bag(), _bag()
    for bag in (first, second):
        bag['/cmd_vel'].pop()
    with pytest.raises(AssertionError):
        assert_runs_repeat(first, second, LEAST)


def _namespaced(bag, ns):
    return {f'{ns}{topic}': rows for topic, rows in bag.items()}


def test_a_robots_namespace_compares_that_robots_topics():
    """With ``ns``, the names of ``least`` and cmd_vel are that robot's (a multi-robot bag)."""
    first = {**_namespaced(_bag(), '/robot1'), **_namespaced(_bag(), '/robot2')}
    second = copy.deepcopy(first)
    least = {topic.lstrip('/'): count for topic, count in LEAST.items()}
    for ns in ('/robot1', '/robot2'):
        assert_runs_repeat(first, second, least, ns=ns)
    second['/robot2/cmd_vel'][1][1].v = 0.0          # robot2's commands differ, robot1's not
    assert_runs_repeat(first, second, least, ns='/robot1')
    with pytest.raises(AssertionError):
        assert_runs_repeat(first, second, least, ns='/robot2')
    second['/robot2/odom'][3][1].value = 7.0
    with pytest.raises(AssertionError, match="/robot2/odom: 1 of"):
        assert_runs_repeat(first, second, least, ns='/robot2')
