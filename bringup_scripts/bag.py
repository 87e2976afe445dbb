#!/usr/bin/env python3
"""Record, inspect, replay, plot and recover rosbag2 MCAP bags without the ros2 CLI.

Usage (run with the project's interpreter, .venv/bin/python)::

    bag.py record -o runs/demo/bag odom plan wmr/trajectory wmr/events [--ros-args ...]
    bag.py record -o runs/demo/bag --all
    bag.py info runs/demo/bag [--json]
    bag.py play runs/demo/bag [--rate 2] [--loop] [--start-offset 3] [--clock 100]
    bag.py plot runs/demo/bag [-o fig.png] [--summary summary.json] [--namespace /robot1]
    bag.py recover runs/demo/bag

Arguments after ``--ros-args`` go to rclpy (remapping, ``__ns:=``, ``use_sim_time``, ...).
Each subcommand has ``--help``. Bags are rosbag2 directories (metadata.yaml version 9 and
``.mcap`` files with the ``ros2`` profile) that rosbags, the mcap tools, Foxglove and
``ros2 bag`` open as well.

Exit codes: 0 done; 1 failure (e.g. a write error, disk full); 2 bad input (a missing or
malformed bag, a bad option or value, an unknown namespace, an offset past the end); 130 and
143 when interrupted by SIGINT or SIGTERM (``record`` excepted: a signal is how a recording
ends; it finalises the bag and exits 0, as ``ros2 bag record`` does).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import signal
import sys


def _split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    if '--ros-args' in argv:
        k = argv.index('--ros-args')
        return argv[:k], argv[k:]
    return argv, []


def _problem(text: str) -> None:
    print(f'warning: {text}', file=sys.stderr)


def _cmd_info(options: argparse.Namespace) -> int:
    from wmr_bag.info import info_dict, info_text
    from wmr_bag.reader import BagReader
    reader = BagReader(options.bag, on_problem=_problem)
    if options.json:
        print(json.dumps(info_dict(reader), indent=2))
    else:
        print(info_text(reader, verbose=options.verbose))
    return 0


class _BadInput(Exception):
    """Input the command cannot work with (exit code 2)."""


def _namespace(text: str) -> str:
    return '/' + text.strip('/') if text.strip('/') else ''


def _cmd_plot(options: argparse.Namespace) -> int:
    from wmr_bag.plot import plot_run, plot_runs
    from wmr_bag.reader import BagReader
    from wmr_bag.scan_returns import load_scans
    from wmr_bag.summary import load_run, run_namespaces, summarize
    bag = pathlib.Path(options.bag)
    reader = BagReader(bag, on_problem=_problem)
    found = run_namespaces(reader.topics)
    listed = ', '.join(repr(n or '/') for n in found) or 'none'
    if options.namespace is not None:
        wanted = [_namespace(options.namespace)]
        if wanted[0] not in found:
            raise _BadInput(f'namespace {options.namespace!r} has no run in {bag} '
                            f'(namespaces with odom or wmr/events: {listed})')
    elif found:
        wanted = found
    else:
        raise _BadInput(f'{bag} holds no run (no odom or wmr/events topic under any '
                        f'namespace; topics: {", ".join(sorted(reader.topics)) or "none"})')
    base = bag.with_suffix('') if bag.is_file() else bag
    figure = pathlib.Path(options.output) if options.output else base.parent / (
        base.name + '.png')
    summary_path = pathlib.Path(options.summary) if options.summary else base.parent / (
        base.name + '_summary.json')
    runs = [load_run(bag, ns, reader=reader) for ns in wanted]
    scans = [] if options.no_figure else [load_scans(bag, ns, reader=reader) for ns in wanted]
    for data in scans:          # what of the LiDAR could not be drawn: one line each
        for text in data.problems:
            print(f'plot: {text}', file=sys.stderr)
    title = options.title or bag.name
    if len(runs) == 1:
        if options.no_figure:
            summary = summarize(runs[0], options.lane_half_width)
        else:
            summary = plot_run(runs[0], figure, options.lane_half_width, title,
                               scans=scans[0])
    else:
        widths = [options.lane_half_width] * len(runs)
        if options.no_figure:
            robots = {r.namespace: summarize(r, options.lane_half_width) for r in runs}
        else:
            robots = plot_runs(runs, figure, widths, title, scans=scans)
        summary = {'namespaces': wanted, 'robots': robots}
    if not options.no_figure:
        print(f'wrote {figure}', file=sys.stderr)
    summary_path.parent.mkdir(parents=True, exist_ok=True)
    summary_path.write_text(json.dumps(summary, indent=2) + '\n')
    print(f'wrote {summary_path}', file=sys.stderr)
    print(json.dumps(summary, indent=2))
    return 0


def _cmd_recover(options: argparse.Namespace) -> int:
    from wmr_bag.recover import recover
    report = recover(options.bag, keep_original=not options.discard_original)
    print(report)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Return the parser of ``bag.py`` and its subcommands."""
    from wmr_bag import player, recorder
    parser = argparse.ArgumentParser(
        prog='bag.py', description=__doc__.split('\n\n')[0],
        epilog='Options after --ros-args are passed to rclpy (record and play).')
    sub = parser.add_subparsers(dest='command', required=True, metavar='COMMAND')
    recorder.build_parser(sub.add_parser(
        'record', help='record topics into a new bag',
        description='Record topics (by name, --regex or --all) into a new rosbag2 MCAP bag. '
        'SIGINT/SIGTERM finalise it; after a kill -9 run "bag.py recover".'))
    info = sub.add_parser('info', help='show topics, types, counts, duration (ros2 bag info)',
                          description='Show what a bag holds, like "ros2 bag info".')
    info.add_argument('bag', help='bag directory or .mcap file')
    info.add_argument('--json', action='store_true', help='print JSON instead of text')
    info.add_argument('-v', '--verbose', action='store_true', help='also show durability')
    player.build_parser(sub.add_parser(
        'play', help='replay a bag with its original timing',
        description='Publish the messages of a bag with their recorded timing and QoS.'))
    plot = sub.add_parser(
        'plot', help='Fig. 1-style PNG and summary JSON of a run',
        description='Draw the figure of a run (path, lane, obstacles, heading, v, omega, '
        'events, inter-event times, critic weights) and write its summary JSON.')
    plot.add_argument('bag', help='bag directory or .mcap file of a run')
    plot.add_argument('-o', '--output', help='PNG to write (default: <bag>.png)')
    plot.add_argument('--summary', help='summary JSON to write (default: <bag>_summary.json)')
    plot.add_argument('--namespace', default=None,
                      help="plot only this robot, e.g. '/robot1' ('/' for the root); "
                      'default: every robot of the bag (one plane with all, a row each)')
    plot.add_argument('--lane-half-width', type=float, default=None, metavar='METRES',
                      help='r_hw of eq. (15) (default: inferred from the events)')
    plot.add_argument('--title', help='figure title (default: the bag name)')
    plot.add_argument('--no-figure', action='store_true', help='only the summary')
    recover = sub.add_parser(
        'recover', help='make an interrupted recording readable',
        description='Finalise the .mcap files of a recording that was killed or ran out of '
        'disk, and write its metadata.yaml. Originals are kept as *.mcap.unfinished.')
    recover.add_argument('bag', help='bag directory')
    recover.add_argument('--discard-original', action='store_true',
                         help='delete the unfinished originals after recovery')
    return parser


def _exit_code(err: BaseException) -> int:
    """2 for bad input (a bag that is missing or malformed, a bad value), 1 for a failure."""
    from wmr_bag.errors import BagReadError, BagWriteError, MessageDefinitionError
    if isinstance(err, BagWriteError):
        return 1
    if isinstance(err, (_BadInput, BagReadError, MessageDefinitionError)):
        return 2
    if isinstance(err, (ValueError, FileNotFoundError, NotADirectoryError, IsADirectoryError)):
        return 2
    return 1


def main(argv: list[str] | None = None) -> int:
    """Run ``bag.py`` with ``argv`` (default ``sys.argv[1:]``); return the exit code."""
    argv, ros_args = _split_ros_args(list(sys.argv[1:] if argv is None else argv))
    options = build_parser().parse_args(argv)
    from wmr_bag.errors import BagError
    try:
        if options.command == 'record':
            from wmr_bag.recorder import run
            return run(options, ros_args)
        if options.command == 'play':
            from wmr_bag.player import run
            return run(options, ros_args)

        def on_sigterm(signum, _frame):
            raise KeyboardInterrupt(signum)
        signal.signal(signal.SIGTERM, on_sigterm)
        return {'info': _cmd_info, 'plot': _cmd_plot, 'recover': _cmd_recover}[
            options.command](options)
    except KeyboardInterrupt as interrupt:
        signum = interrupt.args[0] if interrupt.args else signal.SIGINT
        print(f'bag.py {options.command}: interrupted', file=sys.stderr)
        return 128 + int(signum)
    except (BagError, ValueError, OSError, _BadInput) as err:
        print(f'bag.py {options.command}: {err}', file=sys.stderr)
        return _exit_code(err)


if __name__ == '__main__':
    sys.exit(main())
