#!/usr/bin/env python3
"""Record, inspect, replay, plot and recover rosbag2 MCAP bags without the ros2 CLI.

Usage (run with the project's interpreter, .venv/bin/python)::

    bag.py record -o runs/demo/bag odom plan wmr/trajectory wmr/events [--ros-args ...]
    bag.py record -o runs/demo/bag --all
    bag.py info runs/demo/bag [--json]
    bag.py play runs/demo/bag [--rate 2] [--loop] [--start-offset 3] [--clock 100]
    bag.py plot runs/demo/bag [-o fig1.png] [--summary summary.json] [--namespace /robot1]
    bag.py recover runs/demo/bag

Arguments after ``--ros-args`` go to rclpy (remapping, ``__ns:=``, ``use_sim_time``, ...).
Each subcommand has ``--help``. Bags are rosbag2 directories (metadata.yaml version 9 and
``.mcap`` files with the ``ros2`` profile) that rosbags, the mcap tools, Foxglove and
``ros2 bag`` open as well.
"""

from __future__ import annotations

import argparse
import json
import pathlib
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


def _cmd_plot(options: argparse.Namespace) -> int:
    from wmr_bag.plot import plot_run
    from wmr_bag.reader import BagReader
    from wmr_bag.summary import load_run, summarize
    bag = pathlib.Path(options.bag)
    reader = BagReader(bag, on_problem=_problem)
    run = load_run(bag, options.namespace, reader=reader)
    base = bag.with_suffix('') if bag.is_file() else bag
    figure = pathlib.Path(options.output) if options.output else base.parent / (
        base.name + '_fig1.png')
    summary_path = pathlib.Path(options.summary) if options.summary else base.parent / (
        base.name + '_summary.json')
    if options.no_figure:
        summary = summarize(run, options.lane_half_width)
    else:
        summary = plot_run(run, figure, options.lane_half_width, options.title or bag.name)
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
    plot.add_argument('-o', '--output', help='PNG to write (default: <bag>_fig1.png)')
    plot.add_argument('--summary', help='summary JSON to write (default: <bag>_summary.json)')
    plot.add_argument('--namespace', default='', help="robot namespace, e.g. '/robot1'")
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
        return {'info': _cmd_info, 'plot': _cmd_plot, 'recover': _cmd_recover}[
            options.command](options)
    except (BagError, ValueError, OSError) as err:
        print(f'bag.py {options.command}: {err}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
