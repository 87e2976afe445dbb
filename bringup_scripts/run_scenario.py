#!/usr/bin/env python3
"""Run a scenario end to end: simulator, planner, controller and recorder as processes.

Usage (with the project's interpreter, ``.venv/bin/python``)::

    run_scenario.py SCENARIO.yaml --out DIR [--overwrite] [--real-time-factor K] [--robots N]
                    [--spacing METRES] [--plan-timeout SECONDS] [--strict]

Writes ``DIR/bag/`` (rosbag2 MCAP of the run), ``DIR/summary.json``, ``DIR/figure.png``
(``DIR/figure_<robot>.png`` for further robots), ``DIR/controller_bags/<robot>/``,
``DIR/params/`` (the parameter files passed) and ``DIR/logs/<node>.log``.

Exit codes: 0 completed; 1 failed (a node died, a timeout, no safe plan; with --strict also
any problem or collision); 2 bad input (nothing started, DIR untouched); 130 SIGINT; 143
SIGTERM. The library is :mod:`wmr_bringup.runner` (parameters in
:mod:`wmr_bringup.run_parameters`, graph watching in :mod:`wmr_bringup.monitoring`).
"""

import pathlib
import sys

from wmr_bringup.runner import main

if __name__ == '__main__':
    sys.exit(main(sys.argv[1:], bag_script=pathlib.Path(__file__).resolve().parent / 'bag.py',
                  description=__doc__.split('\n\n')[0]))
