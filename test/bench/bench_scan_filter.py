"""Benchmark: the safety filter on a LaserScan's returns (issue 25 item 4).

Run: ``.venv/bin/python test/bench/bench_scan_filter.py [--repeat 15] [--sectors 16]
[--baseline REV [--rounds 5]]``.

The scene of ``wmr_bringup.safety_bench.filter_timings`` (robot at the origin, heading 0, the
lane along x, 5 circles at 0.05-0.1 m from the kept set's edge) and the same filter settings
(the benchmark's declared bounds). Measured in this process, medians of ``--repeat`` repeats:

1. today's check: the lane and the 5 circles as announced obstacles: the held-command check
   (constraint build plus ``slack`` of a held command) per tick, and one QP per event (the
   median over 5 nominal commands that violate constraints);
2. the same lane, the circles seen instead by a 360-beam scan (``wmr_sim.lidar.cast``, the
   robot inside a round room of radius 3 m so that every beam returns): the returns as point
   obstacles, reduced at every build to the nearest per sector (``--sectors``): the held
   check and the QP per event (build with the reduction plus solve), and the per-scan cost of
   the returns (``wmr_common.scan.scan_points``, the transform, ``set_scan``).

Times are CPU time of this process (``time.process_time``), so that the other work on a
shared machine does not count; the load average is printed with them.

3. a quieter case: a corridor, walls 0.45 m either side of the robot.

Targets (issue 25 item 4, literally): "With 360 returns: at most 50 us per event, and a
held-command check at most twice today's lane-plus-5-obstacles check (6-11 us)". So: the
event (build with the reduction plus the QP) at most 50 us, absolute; the held check at most
twice today's check, which the issue quotes as 6-11 us (12-22 us), and which this benchmark
measures in the same process (line 1). Every build is at a new pose (no reuse of the last
pose's arrays, as in a run).

Where the scan event goes: a line of its parts (:func:`breakdown`, differences of minimums of
the repeats): the lane's projection (``wmr_common.lane``, in every build, with or without a
scan), the rest of the build, the returns' distances, the held check's per-return test, the
reduced rows, the QP.

Measured 2026-12-24 06:33 UTC (main at ebc248f, before this round; load 1.9-4.2, median of 9):
today held check 51 us, event 112 us; scan held check 54.5 us, event 224 us, per scan 152 us.
Measured 2026-12-24 09:10 UTC (main at 1b4a64a, load 6.2-7.5 on the 2 cores, this round's
code: the QP by the dual active-set method of ``wmr_safety.active_set``, one box's QP skipped
when its cost bound shows it cannot win, the rows in a dozen numpy calls and one loop): old
and new code interleaved in one process (the previous ``safety.py`` and ``scan_barrier.py``
imported under another name), minimum of 7 repeats, min over 3 rounds: scan event 209 -> 108
us, held check 52.5 -> 52.1 us (today's 27.7 -> 28.2 us); today's event 70 -> 46 us; corridor
event 59 -> 46 us. This benchmark (median of 15, load 7): scan event 117-122 us, held check
55-60 us (x 1.75-1.9 today's); its breakdown (minimums): lane projection 16.4, rest of the
build 2.8, distances 7.3, held check +23.3, rows +49.9, QP +24.9, event 101 us. So the event
is about 2 x the issue's 50 us: the lane's projection alone (not scan work) is a third of
it, and the rows (numpy calls at 1-3 us each here) and the QP's Python (one QP of 12 lines,
the result object) the rest.
Measured 2026-12-24 12:16 UTC (main at 5ecc8b1, load 1.8-2.7, nice 10, one core; ``--baseline
d306e36 --rounds 9``: the code before this round, interleaved in this process, minimums):
the filter's lane projection in plain Python (``wmr_safety.lane_projection``, LanePath.project's
floats), the rows' loop over the sectors in reach only, the build's distances and the held
check on the returns themselves (not the padded rows), numpy temporaries and their views made
once per scan. Scan event 103.1 -> 76.9 us, held check 50.8 -> 19.7 us (x 1.95 -> 1.74
today's); today's event 43.8 -> 27.9 us, held check 26.1 -> 11.3 us; corridor event 43.0 ->
25.1 us, held check 48.9 -> 20.8 us. This benchmark's own lines (medians): scan held check
22.4 us (x 1.77 today's 12.7 us), event 82.9 us; breakdown (minimums): lane projection 3.7,
rest of the build 2.6, distances 3.3, held check +10.4, rows +44.6, QP +23.2, event 77.5 us.
The held check's target is met (x 1.7-1.8; x 1.84-2.04 in runs before 5ecc8b1). The event's
(50 us) is missed by about 27 us: about twenty numpy calls on the 16 x 23 padded returns at
1-3 us each, the 15 in-reach sectors' rows in Python (6 kept), and the solve's Python
around one QP of 12 lines (the QP itself about 5 us).
Measured 2026-12-24 14:10 UTC (main at b9f734f, load 3.4-5.1, nice 10; ``--baseline d306e36
--rounds 9``, minimums): the returns stored sorted by sector, the tightening's max by one
``np.maximum.reduceat`` on them (233 returns, not the 16 x 23 = 368 padded), the sectors'
nearest by one argmin on padded indices (no complex copies), the rows handed to the filter as
its own lists, the result without the dataclass's __init__. Scan event 99.5 -> 65.8 us, held
check 48.1 -> 20.2 us (x 1.90 -> 1.80 today's); today's event 44.6 -> 25.8 us, held check
25.4 -> 11.2 us; corridor event 42.7 -> 21.9 us, held check 48.0 -> 20.0 us. Against 083a1c2
(the round before, same load): scan event 73.9 -> 65.9 us, held check 19.8 -> 20.3 us (the
same code path: the load's noise), corridor event 24.0 -> 21.8 us. Breakdown (minimums):
lane projection 3.6, rest of the build 2.5, distances 3.3, held check +10.8, rows +36.9, QP
+19.8, event 66.0 us. The event's 50 us is still missed by about 16 us: the rows' Python
loop over the 15 sectors in reach (about 1 us each, 6 rows kept), about 16 numpy calls, and
the solve's Python around one QP. Forming rows lazily does not pay here: the only cheap bound
of a sector's tightening is ``k tau <= 2 S`` (2.3 m/s full box, 0.69 slow), while the rows
left out clear the box by 0.02-0.75 m/s, so every sector in reach needs its tau anyway.
Run time: about 30 s (with ``--baseline``, about 60 s more). Last line: ``scan filter: returns
N, rows R, held check C us (today T us, x F), event E us (today Q us), per scan S us``.
"""

from __future__ import annotations

import argparse
import importlib
import itertools
import math
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time
import timeit
from typing import Any

import numpy as np

from wmr_bringup.closed_loop import line_reference
from wmr_bringup.safety_bench import controller_config, ROBOT_RADIUS
from wmr_common.frames import Pose2D
from wmr_common.lane import LanePath
from wmr_common.scan import scan_points
from wmr_safety.lane_projection import LaneProjection
from wmr_safety.safety import SafetyConfig, SafetyFilter
from wmr_sim.lidar import cast, LidarConfig

NOMINALS = ((1.0, 0.0), (1.0, 1.5), (0.3, -1.0), (0.8, 0.5), (0.6, -1.5))


def circles() -> list[tuple[float, float, float]]:
    """Return the 5 circles of ``filter_timings`` (q at (0.05, 0))."""
    out = []
    for angle, gap, radius in ((0.5, 0.05, 0.2), (-0.7, 0.08, 0.2), (1.9, 0.1, 0.25),
                               (-2.0, 0.06, 0.2), (3.1, 0.09, 0.3)):
        d = radius + ROBOT_RADIUS + 0.02 + 0.05 + gap
        out.append((0.05 + d * math.cos(angle), d * math.sin(angle), radius))
    return out


def _median_us(func: Any, number: int, repeat: int, least: bool = False) -> float:
    # CPU time of this process (time.process_time): on a shared, loaded machine wall time
    # counts the other processes' turns too. least: the minimum of the repeats instead.
    timer = timeit.Timer(func, timer=time.process_time)
    times = timer.repeat(repeat=repeat, number=number)
    return (min(times) if least else statistics.median(times)) / number * 1e6


def measure(filt: SafetyFilter, repeat: int, least: bool = False
            ) -> tuple[float, float, float]:
    """Return (held check, event, worst event) [us] at the robot's pose.

    Each build is at a new pose (x alternates between 0 and 1e-9 m), as in a run: nothing
    computed for the last pose is reused. The event is the median over the nominals;
    ``least``: minimums of the repeats instead of medians.
    """
    xs = itertools.cycle((0.0, 1e-9))
    check = _median_us(lambda: (filt.build(next(xs), 0.0, 0.0, 0.1), filt.slack(0.8, 0.2)),
                       2000, repeat, least)
    events = [_median_us(lambda nom=nom: (filt.build(next(xs), 0.0, 0.0, 0.1),
                                          filt.solve(*nom)), 300, repeat, least)
              for nom in NOMINALS]
    return check, statistics.median(events), max(events)


def breakdown(filt: SafetyFilter, lane: LanePath, config: SafetyConfig, repeat: int
              ) -> dict[str, float]:
    """Return the parts of the scan filter's event [us]: each a difference of minimums.

    Minimums of the repeats, not medians: on a loaded machine the medians of two
    measurements drift apart by more than the parts.

    ``lane projection`` (the filter's, :class:`~wmr_safety.lane_projection.LaneProjection`:
    :meth:`LanePath.project`'s values), ``build without scan`` (the
    lane's rows, the same filter without the scan), ``scan distances`` (the build's every
    return's distance and ``min_h``), ``held check`` (``slack`` after the build), ``reduced
    rows`` (:attr:`SafetyFilter.constraints` after the build), ``QP`` (the median nominal's
    solve after the rows).
    """
    xs = itertools.cycle((0.0, 1e-9))
    bare = SafetyFilter(config)
    bare.set_lane(lane)
    projection = LaneProjection(lane)
    project = _median_us(lambda: projection.project(0.05 + next(xs), 0.0, 0.1), 2000, repeat,
                         True)
    without = _median_us(lambda: bare.build(next(xs), 0.0, 0.0, 0.1), 2000, repeat, True)
    build = _median_us(lambda: filt.build(next(xs), 0.0, 0.0, 0.1), 2000, repeat, True)
    check = _median_us(lambda: (filt.build(next(xs), 0.0, 0.0, 0.1), filt.slack(0.8, 0.2)),
                       2000, repeat, True)
    rows = _median_us(lambda: (filt.build(next(xs), 0.0, 0.0, 0.1), filt.constraints), 1000,
                      repeat, True)
    solves = [_median_us(lambda nom=nom: (filt.build(next(xs), 0.0, 0.0, 0.1),
                                          filt.solve(*nom)), 300, repeat, True)
              for nom in NOMINALS]
    event = statistics.median(solves)
    return {'lane projection': project, 'build without scan': without - project,
            'scan distances': build - without, 'held check': check - build,
            'reduced rows': rows - build, 'QP': event - rows, 'event': event}


def load_baseline(rev: str) -> Any:
    """Return ``wmr_safety.safety`` as it was at git revision ``rev``, under another name.

    Its modules are written from ``git show`` into a temporary package
    ``wmr_safety_baseline`` (its own imports renamed), so that the old and the current code
    run side by side in this process.
    """
    root = pathlib.Path(__file__).resolve().parents[2]
    listing = subprocess.run(['git', '-C', str(root), 'ls-tree', '--name-only', rev,
                              'wmr_safety/wmr_safety/'], check=True, capture_output=True,
                             text=True).stdout.split()
    package = pathlib.Path(tempfile.mkdtemp(prefix='bench_scan_filter_'), 'wmr_safety_baseline')
    package.mkdir()
    for path in listing:
        if path.endswith('.py'):
            text = subprocess.run(['git', '-C', str(root), 'show', f'{rev}:{path}'], check=True,
                                  capture_output=True, text=True).stdout
            text = text.replace('from wmr_safety.', 'from wmr_safety_baseline.')
            (package / pathlib.Path(path).name).write_text(text.replace(
                'import wmr_safety.', 'import wmr_safety_baseline.'))
    sys.path.insert(0, str(package.parent))
    return importlib.import_module('wmr_safety_baseline.safety')


def scenes(module: Any, config: SafetyConfig, points: Any, corridor_points: Any
           ) -> dict[str, Any]:
    """Return the three scenes' filters of ``module`` (``wmr_safety.safety`` or a baseline)."""
    cfg = module.SafetyConfig(**{f: getattr(config, f) for f in config.__dataclass_fields__})
    out = {}
    for name, pts in (('today', None), ('scan', points), ('corridor', corridor_points)):
        filt = module.SafetyFilter(cfg)
        filt.set_lane(LanePath(line_reference(0.5, 20.0)))
        if pts is None:
            filt.set_obstacles(circles())
        else:
            filt.set_scan(pts, (0.0, 0.0))
        out[name] = filt
    return out


def compare(rev: str, config: SafetyConfig, points: Any, corridor_points: Any, rounds: int
            ) -> None:
    """Print the baseline's and this code's figures, interleaved in this process.

    Minimums over ``rounds`` rounds (old, new, then new, old) of each measurement, so that a
    change of load hits both alike; first checks that both give the same commands, slacks
    and rows at a few poses.
    """
    import dataclasses

    filters = {'baseline': scenes(load_baseline(rev), config, points, corridor_points),
               'this code': scenes(importlib.import_module('wmr_safety.safety'), config,
                                   points, corridor_points)}
    for scene in ('today', 'scan', 'corridor'):
        for x in (0.0, 1e-9, 0.03):
            for nom in NOMINALS + ((0.0, 0.0), (-0.2, 1.0)):
                got = []
                for side in filters.values():
                    f = side[scene]
                    f.build(x, 0.0, 0.0, 0.1)
                    got.append((dataclasses.astuple(f.solve(*nom)), f.slack(*nom),
                                f.constraints))
                if got[0] != got[1]:
                    print(f'baseline {rev} and this code DIFFER: {scene}, x {x}, nominal {nom}')
    best: dict[tuple[str, str], list[float]] = {}
    for r in range(rounds):
        for side in (('baseline', 'this code') if r % 2 == 0 else ('this code', 'baseline')):
            for scene, filt in filters[side].items():
                check, event, _ = measure(filt, 3, least=True)
                old = best.get((side, scene), [math.inf, math.inf])
                best[(side, scene)] = [min(old[0], check), min(old[1], event)]
    for scene in ('today', 'scan', 'corridor'):
        parts = []
        for side in ('baseline', 'this code'):
            check, event = best[(side, scene)]
            today = best[(side, 'today')][0]
            parts.append(f'{side} event {event:.1f} us, held check {check:.1f} us (x '
                         f'{check / today:.2f} today\'s)')
        print(f'{scene}: ' + '; '.join(parts))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=15)
    parser.add_argument('--sectors', type=int, default=16)
    parser.add_argument('--baseline', metavar='REV', default='',
                        help='also measure wmr_safety at this git revision, interleaved with '
                        'this code in this process (minimums of the repeats)')
    parser.add_argument('--rounds', type=int, default=5,
                        help='rounds of the --baseline comparison')
    args = parser.parse_args(argv)
    base = controller_config({}).safety or SafetyConfig()
    config = SafetyConfig(**{**{f: getattr(base, f) for f in base.__dataclass_fields__},
                             'scan_sectors': args.sectors})
    lane = LanePath(line_reference(0.5, 20.0))
    print(f'load average {" ".join(f"{x:.1f}" for x in os.getloadavg())} (2 cores)')
    # Warm up first: the first second of a process measured up to 2 x slower (2026-12-24).
    warm = SafetyFilter(config)
    warm.set_obstacles(circles())
    warm.set_lane(lane)
    end = time.process_time() + 1.0
    while time.process_time() < end:
        warm.build(0.0, 0.0, 0.0, 0.1)
        warm.solve(1.0, 1.5)

    today = SafetyFilter(config)
    today.set_obstacles(circles())
    today.set_lane(lane)
    t_check, t_event, t_worst = measure(today, args.repeat)
    print(f'today (lane + 5 obstacles, {len(today.constraints)} rows): held check '
          f'{t_check:.1f} us, event {t_event:.1f} us (worst nominal {t_worst:.1f} us)')

    lidar = LidarConfig(beams=360, range_max=8.0)
    world = np.array(circles() + [(0.0, 0.0, 3.0)])
    ranges = cast((0.0, 0.0, 0.0), world, lidar)
    sensor = Pose2D(0.0, 0.0, 0.0)

    def per_scan() -> None:
        points, _ = scan_points(ranges, lidar.angle_min, lidar.angle_increment,
                                lidar.range_min, lidar.range_max, 2.0)
        scan.set_scan(sensor.apply(points), (sensor.x, sensor.y))

    scan = SafetyFilter(config)
    scan.set_lane(lane)
    per_scan()
    returns = int(np.isfinite(ranges).sum())
    s_scan = _median_us(per_scan, 500, args.repeat)
    s_check, s_event, s_worst = measure(scan, args.repeat)
    scan.build(0.0, 0.0, 0.0, 0.1)
    rows = len(scan.constraints)
    print(f'scan ({returns} returns, {scan.scan_count} within scan_reach 2 m, {args.sectors} '
          f'sectors, lane; {rows} rows): held check {s_check:.1f} us, event {s_event:.1f} us '
          f'(worst nominal {s_worst:.1f} us), per scan {s_scan:.1f} us')
    parts = breakdown(scan, lane, config, args.repeat)
    print('where the scan event goes (minimums of the repeats, us): '
          + ', '.join(f'{name} {value:.1f}' for name, value in parts.items()))
    # A corridor: walls 0.45 m either side (a quieter case: fewer returns within reach).
    corridor = np.array([(0.0, 100.45, 100.0), (0.0, -100.45, 100.0), (0.0, 0.0, 3.0)])
    ranges = cast((0.0, 0.0, 0.0), corridor, lidar)
    per_scan()
    c_check, c_event, _ = measure(scan, args.repeat)
    scan.build(0.0, 0.0, 0.0, 0.1)
    print(f'corridor (walls 0.45 m either side, {scan.scan_count} returns within 2 m, lane; '
          f'{len(scan.constraints)} rows): held check {c_check:.1f} us, event {c_event:.1f} us')
    if args.baseline:
        found = [sensor.apply(scan_points(cast((0.0, 0.0, 0.0), w, lidar), lidar.angle_min,
                                          lidar.angle_increment, lidar.range_min,
                                          lidar.range_max, 2.0)[0]) for w in (world, corridor)]
        compare(args.baseline, config, found[0], found[1], args.rounds)
    print(f'targets: event <= 50 us: {"yes" if s_event <= 50.0 else "NO"} (worst nominal '
          f'{"yes" if s_worst <= 50.0 else "NO"}; x {s_event / t_event:.2f} today\'s event); '
          f'held check <= 2 x today: {"yes" if s_check <= 2.0 * t_check else "NO"} (x '
          f'{s_check / t_check:.2f}); held check <= 2 x the issue\'s 6-11 us (12-22 us): '
          f'{"yes" if s_check <= 12.0 else ("within 22 us only" if s_check <= 22.0 else "NO")}')
    print(f'scan filter: returns {returns}, rows {rows}, held check {s_check:.1f} us (today '
          f'{t_check:.1f} us, x {s_check / t_check:.2f}), event {s_event:.1f} us (today '
          f'{t_event:.1f} us), per scan {s_scan:.1f} us')


if __name__ == '__main__':
    main()
