"""Benchmark: the safety filter on a LaserScan's returns (issue 25 item 4).

Run: ``.venv/bin/python test/bench/bench_scan_filter.py [--repeat 15] [--sectors 16]``.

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

Measured 2026-12-24 02:45 UTC (main at 2b80a69, load average 14-16 on the 2 cores, CPU time,
median of 9): today held check 44 us, event 76 us; scan (233 returns within 2 m, 192 within
the filter's reach, 8 rows after the reduction) held check 54 us (x 1.23; 1.6-1.7 in other
runs of the same hour), event 244 us (x 3.2 today's event), per scan 174 us; corridor held
check 52 us, event 55 us. On that load today's event costs 4-10 times its idle figure (7.5-18
us), so the 50 us target cannot be judged here; the event is about 3 times today's.
Measured 2026-12-24 06:33 UTC (main at ebc248f, fresh pose every build, load 1.9-4.2, one
core, median of 9): today held check 51 us, event 112 us; scan (233 returns within 2 m, 8 rows)
held check 54.5 us (x 1.07 today's in this run; 27.7 us today, 50-55 us scan, x 1.8-2.0 in
the interleaved runs below), event 224 us, per scan 152 us; corridor held check 56 us, event
60 us. Against the issue's figures: event 224 us > 50 us; held check 54.5 us > 22 us (twice
6-11 us). Before and after the exact rewrite of the rows and the numpy QP (45108f9, ebc248f),
in one process, interleaved, min of 15 (load 3.5-5): held check 50.1 -> 54.9 us, event 213 ->
209 us: within noise. Where the event goes (min of 15): the lane's projection in the build
about 22 us, every return's distance 5 us, the reduced rows (about 40 numpy operations on the
sectors' padded returns, 1-2 us each here) 76-80 us, the QP on 14 lines about 30 us a call.
Run time: about 30 s. Last line: ``scan filter: returns N, rows R, held check C us (today T us, x
F), event E us (today Q us), per scan S us``.
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import statistics
import time
import timeit
from typing import Any

import numpy as np

from wmr_bringup.closed_loop import line_reference
from wmr_bringup.safety_bench import controller_config, ROBOT_RADIUS
from wmr_common.frames import Pose2D
from wmr_common.lane import LanePath
from wmr_common.scan import scan_points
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


def _median_us(func: Any, number: int, repeat: int) -> float:
    # CPU time of this process (time.process_time): on a shared, loaded machine wall time
    # counts the other processes' turns too.
    timer = timeit.Timer(func, timer=time.process_time)
    return statistics.median(timer.repeat(repeat=repeat, number=number)) / number * 1e6


def measure(filt: SafetyFilter, repeat: int) -> tuple[float, float, float]:
    """Return (held check, event, worst event) [us] at the robot's pose.

    Each build is at a new pose (x alternates between 0 and 1e-9 m), as in a run: nothing
    computed for the last pose is reused.
    """
    xs = itertools.cycle((0.0, 1e-9))
    check = _median_us(lambda: (filt.build(next(xs), 0.0, 0.0, 0.1), filt.slack(0.8, 0.2)),
                       2000, repeat)
    events = [_median_us(lambda nom=nom: (filt.build(next(xs), 0.0, 0.0, 0.1),
                                          filt.solve(*nom)), 300, repeat) for nom in NOMINALS]
    return check, statistics.median(events), max(events)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeat', type=int, default=15)
    parser.add_argument('--sectors', type=int, default=16)
    args = parser.parse_args(argv)
    base = controller_config({}).safety or SafetyConfig()
    config = SafetyConfig(**{**{f: getattr(base, f) for f in base.__dataclass_fields__},
                             'scan_sectors': args.sectors})
    lane = LanePath(line_reference(0.5, 20.0))
    print(f'load average {" ".join(f"{x:.1f}" for x in os.getloadavg())} (2 cores)')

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
    # A corridor: walls 0.45 m either side (a quieter case: fewer returns within reach).
    corridor = np.array([(0.0, 100.45, 100.0), (0.0, -100.45, 100.0), (0.0, 0.0, 3.0)])
    ranges = cast((0.0, 0.0, 0.0), corridor, lidar)
    per_scan()
    c_check, c_event, _ = measure(scan, args.repeat)
    scan.build(0.0, 0.0, 0.0, 0.1)
    print(f'corridor (walls 0.45 m either side, {scan.scan_count} returns within 2 m, lane; '
          f'{len(scan.constraints)} rows): held check {c_check:.1f} us, event {c_event:.1f} us')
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
