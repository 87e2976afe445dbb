#!/usr/bin/env python3
"""Batch sweeps over seeds, gains and layouts on the ROS-free closed loop.

Usage (with the project's interpreter, ``.venv/bin/python``)::

    sweep.py SCENARIO --runs N --seed S [--set key=value ...] [--vary key=lo:hi ...]
             [--grid key=lo:hi:n ...] --out DIR [--engine local|ray] [--address ADDR]
             [--workers K]

A thin entry point; everything is :mod:`wmr_bringup.sweep` (see its docstring, or --help).
"""

import sys

from wmr_bringup.sweep import main

if __name__ == '__main__':
    sys.exit(main())
