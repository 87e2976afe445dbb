"""rclpy's loggers take one severity per call site: no call picks its severity at run time.

rclpy remembers the severity of each call site (file and line) and raises ``ValueError: Logger
severity cannot be changed between calls`` when one site logs at another. A call such as
``(log.warning if poor else log.info)(line)`` is such a site; in planner_node it killed the
planner's worker thread the first time a poor plan followed a good one (found 2026-12-24).
This test finds the pattern in every module of the project (ast): a call whose callee is a
conditional expression choosing between logging methods.
"""

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ('wmr_common', 'wmr_bag', 'wmr_sim', 'wmr_planner', 'wmr_safety', 'wmr_perception',
            'wmr_etc_controller', 'wmr_bringup')
SEVERITIES = {'debug', 'info', 'warn', 'warning', 'error', 'fatal'}


def _is_log_method(node):
    return isinstance(node, ast.Attribute) and node.attr in SEVERITIES


def severity_switches(source, name='<source>'):
    """Return the lines where a call's logging method is chosen by a conditional expression."""
    found = []
    for node in ast.walk(ast.parse(source, name)):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.IfExp)
                and (_is_log_method(node.func.body) or _is_log_method(node.func.orelse))):
            found.append(node.lineno)
    return found


def test_the_checker_finds_a_severity_chosen_at_run_time():
    bad = 'log = node.get_logger()\n(log.warning if poor else log.info)(line)\n'
    assert severity_switches(bad) == [2]
    good = 'if poor:\n    log.warning(line)\nelse:\n    log.info(line)\n'
    assert severity_switches(good) == []


def test_no_logging_call_site_switches_severity():
    paths = [ROOT / 'bringup_scripts'] + [ROOT / p / p for p in PACKAGES]
    found = [f'{path.relative_to(ROOT)}:{line}'
             for folder in paths for path in sorted(folder.rglob('*.py'))
             for line in severity_switches(path.read_text(), str(path))]
    assert not found, 'a logging call site that changes severity (rclpy raises):\n' + \
        '\n'.join(found)
