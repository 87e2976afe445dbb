"""The command line of ``bringup_scripts/run_scenario.py``: its parser and argument checks.

Kept apart from :mod:`wmr_bringup.runner`, which runs what it parses; the exit codes are
listed here, in the ``--help`` epilog.
"""

from __future__ import annotations

import argparse
import math

from wmr_bringup import run_parameters

#: Exit codes of run_scenario.py and what they mean.
EXIT_CODES = {0: 'completed', 1: 'failed (a node died, the recorder died: its bag recovered '
              'and summarised INCOMPLETE, timeout, no safe plan; --strict: a problem or a '
              'collision)', 2: 'bad input (a scenario error such as a node parameter the node '
              'does not have; nothing started, DIR untouched)',
              130: 'interrupted (SIGINT)', 143: 'terminated (SIGTERM)'}


def build_parser(description: str = '') -> argparse.ArgumentParser:
    """Return the command-line parser."""
    parser = argparse.ArgumentParser(
        prog='run_scenario.py', description=description,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog='Exit codes: ' + '; '.join(f'{k} {v}' for k, v in EXIT_CODES.items())
        + '. The scenario format is described in the README and in '
        'wmr_planner/wmr_planner/scenario.py.')
    parser.add_argument('scenario', help='scenario YAML file')
    parser.add_argument('--out', required=True, metavar='DIR',
                        help='output directory (bag/, summary.json, figure.png, logs/); must '
                             'not hold a previous run unless --overwrite')
    parser.add_argument('--overwrite', action='store_true',
                        help='clear DIR first if it holds a previous run')
    parser.add_argument('--real-time-factor', type=float, default=1.0, metavar='K',
                        help='run on sim time K times faster than wall time (default 1: '
                             'wall time)')
    parser.add_argument('--robots', type=int, default=None, metavar='N',
                        help='number of robots: the first N of the scenario\'s robots, or N '
                             'copies of a one-robot scenario spaced --spacing apart')
    parser.add_argument('--spacing', type=float, default=run_parameters.DEFAULT_SPACING,
                        metavar='METRES', help=f'lateral spacing of copies for --robots '
                        f'(default {run_parameters.DEFAULT_SPACING})')
    parser.add_argument('--plan-timeout', type=float, default=120.0, metavar='SECONDS',
                        help='longest wall time to wait for the plans (default 120)')
    parser.add_argument('--foxglove', type=int, nargs='?', const=8765, default=None,
                        metavar='PORT',
                        help='serve the run live over the Foxglove WebSocket protocol on '
                             '127.0.0.1:PORT (default 8765; needs foxglove-sdk); layout: '
                             'bringup_scripts/foxglove/wmr_layout.json')
    parser.add_argument('--lockstep', action='store_true',
                        help='sim time that advances only when every controller has '
                             'finished each odometry sample (wmr/tick_ack) and its commands '
                             'reached its sim: as fast as the nodes go, reproducible; any '
                             'number of robots on the first sim\'s clock')
    parser.add_argument('--seed', type=int, default=None, metavar='S',
                        help="seed of every robot's simulator noise (robot k gets S + k; "
                             'default: the scenario\'s, else 0)')
    parser.add_argument('--single-process', action='store_true',
                        help='run every node of every robot in one process on one executor '
                             '(as a component container; the recorder stays separate)')
    parser.add_argument('--no-figure', action='store_true',
                        help='do not draw figure.png (summary.json is the same, its '
                             '"figure" null): for tests and sweeps, about 1.5 s of CPU a '
                             'robot less')
    parser.add_argument('--strict', action='store_true',
                        help='exit 1 on any problem (intruder, odometry or physics gap, '
                             'INCOMPLETE, unsafe start, lane exit, min h_cbf < 0, stall, '
                             'chatter, planner failure, filter infeasible time, an end more '
                             'than 0.1 m from the goal) or any collision (for CI)')
    return parser


def argument_error(args: argparse.Namespace) -> str | None:
    """Return what is wrong with the parsed arguments, or None."""
    seed = getattr(args, 'seed', None)
    if seed is not None and not 0 <= seed < 2 ** 31:
        return f'--seed must be in [0, 2^31), got {seed}'
    if not (math.isfinite(args.real_time_factor) and 0.01 <= args.real_time_factor <= 1000.0):
        return f'--real-time-factor must be in [0.01, 1000], got {args.real_time_factor}'
    if not (math.isfinite(args.spacing) and args.spacing > 0):
        return f'--spacing must be > 0, got {args.spacing}'
    if not (math.isfinite(args.plan_timeout) and args.plan_timeout > 0):
        return f'--plan-timeout must be > 0, got {args.plan_timeout}'
    if getattr(args, 'foxglove', None) is not None:
        from wmr_bag.live import check_port, LiveViewError, require_foxglove
        try:
            require_foxglove()
            check_port(args.foxglove)
        except LiveViewError as exc:
            return str(exc)
    return None
