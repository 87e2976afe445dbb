"""The results of a run: DIR/summary.json, the figures, the headline and ``--strict``.

ROS-free: everything is read back from the run's bag (:mod:`wmr_bag.summary`,
:mod:`wmr_bag.plot`); the runner (:mod:`wmr_bringup.runner`) adds what only it knows (exit
code, wall time, the run's own problems such as intruders).
"""

from __future__ import annotations

import json
import math
import pathlib
from typing import Any

from wmr_bag.findings import COLLISION_PROBLEM, ROBOT_COLLISION_PROBLEM
from wmr_bringup.run_parameters import RobotRun


def summarise(runs: list[RobotRun], out: pathlib.Path, scenario_name: str,
              extra: dict, problems: list[str], figures: bool = True) -> dict:
    """Write DIR/summary.json and the figures from the recorded bag; return the summary.

    ``figures`` False (``--no-figure``): the same summary, no PNG drawn, ``figure`` null.
    """
    from wmr_bag.reader import BagReader
    from wmr_bag.scan_returns import load_scans
    from wmr_bag.summary import load_run, summarize

    bag_problems: list[str] = []
    reader = BagReader(out / 'bag', on_problem=bag_problems.append)
    incomplete = not extra.get('completed', False)
    per_robot = {}
    all_problems = list(problems)
    first_data = None
    for k, run in enumerate(runs):
        data = load_run(out / 'bag', run.namespace, reader=reader)
        first_data = first_data or data
        figure = out / ('figure.png' if k == 0 else f'figure_{run.name}.png')
        title = f'{scenario_name}: {run.name}' if len(runs) > 1 else scenario_name
        # A run with the LiDAR: its returns and perceived obstacles are drawn in the plane;
        # what cannot be drawn is a bag problem (one line each), not a failure.
        ns = '/' + run.namespace.strip('/') if run.namespace.strip('/') else ''
        scans = None
        if f'{ns}/scan' in reader.topics:
            scans = load_scans(out / 'bag', run.namespace, reader=reader)
            bag_problems += [f'{run.name}: {p}' for p in scans.problems]
        if figures:
            from wmr_bag.plot import plot_run

            summary = plot_run(data, figure, run.lane_half_width,
                               f'{title} (INCOMPLETE)' if incomplete else title, scans=scans)
            summary['figure'] = str(figure)
        else:       # plot_run's summary is summarize's: the same figures, nothing drawn
            summary = summarize(data, run.lane_half_width)
            summary['figure'] = None
        per_robot[run.name] = summary
        prefix = f'{run.name}: ' if len(runs) > 1 else ''
        all_problems += [prefix + p for p in summary.get('problems') or []]
    recording = extra.get('recording')
    if recording:
        all_problems.insert(0, recording_problem(recording, first_data))
    elif incomplete:
        all_problems.insert(0, f'INCOMPLETE: the run did not complete (exit code '
                               f'{extra.get("exit_code")})')
    first = per_robot[runs[0].name]
    result = {'scenario': scenario_name, **extra, **first, 'robots': per_robot,
              'bag': str(out / 'bag'), 'bag_problems': bag_problems,
              'problems': all_problems}
    (out / 'summary.json').write_text(json.dumps(result, indent=2) + '\n')
    return result


def recording_problem(recording: dict, data: Any) -> str:
    """Return the INCOMPLETE line of a run whose recorder died: how, what is kept, what lost.

    ``data`` is the first robot's :class:`~wmr_bag.summary.RunData` of the recovered bag: the
    lost span runs from its last ground-truth (else odometry) sample to when the recorder's
    death was noticed (``recording['died_at']``, the recorder's clock; the run was stopped
    then), on the trajectory clock when the bag gives t0.
    """
    text = f"INCOMPLETE: {recording.get('text') or 'the recorder died'}"
    if recording.get('recovered'):
        text += f"; the bag was recovered ({recording.get('recovered_messages')} messages)"
    stamps = None if data is None else (data.truth_t if data.truth_t.size else data.odom_t)
    if stamps is None or stamps.size == 0:
        return text + '; it holds no odometry: the whole run is lost'
    t0 = data.t0
    origin, clock = (t0, 'tau') if t0 is not None else (0.0, 'stamp')
    last = float(stamps[-1]) - origin
    text += f'; it ends at {clock} {last:.3f} s'
    died = recording.get('died_at')
    if died is not None:
        lost = float(died) - origin
        text += (f'; lost: {clock} {last:.3f} s to {lost:.3f} s ({max(lost - last, 0.0):.3f} s, '
                 'until the death was noticed and the run stopped)')
    return text


def _defined(value: Any) -> bool:
    return value is not None and not (isinstance(value, float) and not math.isfinite(value))


def headline(name: str, s: dict, incomplete: bool = False, robots: int = 1) -> str:
    """One line of results for robot ``name``; undefined figures print as ``n/a``."""
    def mm(value: Any) -> str:
        return f'{1000.0 * value:.1f} mm' if _defined(value) else 'n/a'

    def m(value: Any) -> str:
        return f'{value:.3f} m' if _defined(value) else 'n/a'

    def count(value: Any) -> str:
        return str(value) if _defined(value) else 'n/a'

    reduction = s.get('update_reduction')
    fewer = (f' ({100.0 * reduction:.1f}% fewer updates)'
             if isinstance(reduction, (int, float)) and _defined(reduction) else '')
    parts = [f"{count(s.get('events'))} events in {count(s.get('ticks'))} odometry samples"
             + fewer,
             f"RMS error {mm(s.get('rms_tracking_error'))}",
             f"final error {mm(s.get('final_tracking_error'))}",
             f"min clearance {m(s.get('min_obstacle_clearance'))}",
             f"min h_cbf {m(s.get('min_h_cbf'))}",
             f"collisions {count(s.get('collisions'))}"]
    if robots > 1 or s.get('robot_collisions'):
        parts.append(f"robot collisions {count(s.get('robot_collisions'))}")
    parts += findings_parts(s)
    problems = s.get('problems') or []
    if problems:
        parts.append(f'{len(problems)} problem(s)')
    return (f'  {name}: ' + ('INCOMPLETE: ' if incomplete else '') + ', '.join(parts))


def findings_parts(s: dict) -> list[str]:
    """Headline parts of what the run failed to do (issue 22 item 5; absent keys: none).

    The distance from the plan's end pose whenever it is known; stalls, chatter, planner
    failures, the filter's infeasible time and an unsafe start when non-zero or true.
    """
    parts = []
    goal = s.get('final_goal_distance')
    if isinstance(goal, (int, float)) and _defined(goal):
        parts.append(f'end {1000.0 * goal:.1f} mm from the goal')
    if s.get('stalls'):
        parts.append(f"STALLS {s['stalls']} ({s.get('stall_time') or 0.0:.2f} s)")
    if s.get('chatter'):
        parts.append(f"CHATTER {s['chatter']} ({s.get('chatter_time') or 0.0:.2f} s)")
    if s.get('planner_failures'):
        parts.append(f"PLANNER FAILURES {s['planner_failures']}")
    if s.get('filter_infeasible_time'):
        parts.append(f"filter INFEASIBLE {s['filter_infeasible_time']:.2f} s")
    if s.get('lane_exits'):
        parts.append(f"LANE EXITS {s['lane_exits']}")
    if s.get('unsafe_start'):
        parts.append('UNSAFE START')
    return parts


def strict_failures(summary: dict) -> list[str]:
    """Why ``--strict`` fails the run: its problems and its collisions (empty: it passes).

    A robot's collision count is a reason of its own only when the robot's ``problems`` do
    not already say it (summaries from before the collision problem lines,
    :func:`wmr_bag.findings.collision_problems`), so that each collision is one reason.
    """
    reasons = list(summary.get('problems') or [])
    for name, s in (summary.get('robots') or {}).items():
        said = s.get('problems') or []
        for key, start in (('collisions', COLLISION_PROBLEM),
                           ('robot_collisions', ROBOT_COLLISION_PROBLEM)):
            if s.get(key) and not any(line.startswith(start) for line in said):
                reasons.append(f'{name}: {s[key]} {key.replace("_", " ")}')
    return reasons
