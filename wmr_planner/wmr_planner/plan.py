"""Offline planning: ``python -m wmr_planner.plan SCENARIO.yaml --out plan.csv``.

Writes the roll-out of the optimal controls (Lemma 1) as CSV with the header
``t,x,y,theta,v,omega``, one row per grid node (N + 1 rows). The controls of row k hold on
``[t_k, t_{k+1})``; the last node has no interval after it, so its ``v, omega`` are 0: the
trajectory has ended and the robot stops (as ``TimedTrajectory.sample`` returns after the
end). Prints a one-line summary per robot on stdout (cost, solve time, minimum clearance,
sides chosen). ``--out`` into a directory that does not exist creates it. Exit status: 0 on
success, 1 when planning fails (the reason on stderr), 2 for a bad command line, scenario file
or output path (one line on stderr).
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys
from typing import Sequence

import numpy as np

from wmr_common.unicycle import TimedTrajectory

from .errors import PlanningError
from .planning import limit_blas_threads
from .scenario import load_scenario, ScenarioError

HEADER = ('t', 'x', 'y', 'theta', 'v', 'omega')


def trajectory_rows(traj: TimedTrajectory) -> np.ndarray:
    """Rows ``t, x, y, theta, v, omega`` per node, shape (N + 1, 6); last controls zero."""
    controls = np.vstack([traj.controls, np.zeros((1, 2))])
    return np.column_stack([traj.t, traj.states, controls])


def write_csv(path: str | pathlib.Path, traj: TimedTrajectory) -> None:
    """Write ``traj`` as CSV with the header ``t,x,y,theta,v,omega``."""
    rows = trajectory_rows(traj)
    with open(path, 'w') as stream:
        stream.write(','.join(HEADER) + '\n')
        for row in rows:
            stream.write(','.join(f'{value:.12g}' for value in row) + '\n')


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point (console script ``plan``)."""
    parser = argparse.ArgumentParser(
        prog='plan', description='Plan an obstacle-avoidant trajectory (eq. 7-10, SLSQP) '
                                 'from a scenario file.')
    parser.add_argument('scenario', help='scenario YAML file')
    parser.add_argument('--out', help='CSV file to write (t,x,y,theta,v,omega); with several '
                                      'robots and no --robot, one file per robot '
                                      '(OUT_STEM_<robot>.csv)')
    parser.add_argument('--robot', help='plan only this robot of a multi-robot scenario')
    parser.add_argument('--nodes', type=int, help='override planner.nodes (N >= 2)')
    args = parser.parse_args(argv)
    blas = limit_blas_threads(1)  # noqa: F841 (small matrices: one BLAS thread is fastest)
    try:
        scenario = load_scenario(args.scenario)
        if args.nodes is not None:
            if args.nodes < 2:
                raise ScenarioError(args.scenario, '--nodes', f'must be >= 2, got {args.nodes}')
            scenario = dataclasses.replace(scenario, nodes=args.nodes, step=None)
        robots = ([scenario.robot_named(args.robot)] if args.robot else list(scenario.robots))
    except ScenarioError as exc:
        print(f'plan: {exc}', file=sys.stderr)
        return 2
    outputs = {}
    for robot in robots:
        if args.out:
            out = pathlib.Path(args.out)
            if len(robots) > 1:
                out = out.with_name(f'{out.stem}_{robot.name}{out.suffix or ".csv"}')
            if out.is_dir():
                print(f'plan: --out {out} is a directory, expected a CSV file name',
                      file=sys.stderr)
                return 2
            try:
                out.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                print(f'plan: cannot create the directory of --out {out}: {exc.strerror}',
                      file=sys.stderr)
                return 2
            outputs[robot.name] = out
    status = 0
    for robot in robots:
        label = scenario.name if len(scenario.robots) == 1 else f'{scenario.name}/{robot.name}'
        try:
            result = scenario.plan(robot.name)
        except PlanningError as exc:
            print(f'plan {label}: failed: {exc}', file=sys.stderr)
            status = 1
            continue
        if robot.name in outputs:
            try:
                write_csv(outputs[robot.name], result.trajectory)
            except OSError as exc:
                print(f'plan: cannot write --out {outputs[robot.name]}: {exc.strerror}',
                      file=sys.stderr)
                return 2
        print(f'plan {label}: {result.summary()}')
    return status


if __name__ == '__main__':
    sys.exit(main())
