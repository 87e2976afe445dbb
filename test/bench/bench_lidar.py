"""Benchmark: one simulated scan (360 beams against 20 circles), and scan -> points.

Target (issue 25): at most 0.5 ms per scan on the project's 2-core machines.

    .venv/bin/python test/bench/bench_lidar.py [--beams 360] [--circles 20] [--repeats 2000]

Last line: ``lidar: beams B, circles C, cast median M ms (p95 P ms), points median Q ms``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from wmr_common.scan import scan_points
from wmr_sim.lidar import cast, LidarConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--beams', type=int, default=360)
    parser.add_argument('--circles', type=int, default=20)
    parser.add_argument('--repeats', type=int, default=2000)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    config = LidarConfig(beams=args.beams, range_max=8.0, noise_std=0.01, dropout=0.01)
    circles = np.column_stack([rng.uniform(-6, 6, args.circles), rng.uniform(-6, 6, args.circles),
                               rng.uniform(0.1, 0.6, args.circles)])
    cast_times, point_times = [], []
    for k in range(args.repeats):
        pose = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-3, 3))
        t0 = time.perf_counter()
        ranges = cast(pose, circles, config, rng)
        t1 = time.perf_counter()
        scan_points(ranges, config.angle_min, config.angle_increment, config.range_min,
                    config.range_max)
        t2 = time.perf_counter()
        cast_times.append(t1 - t0)
        point_times.append(t2 - t1)
    p95 = sorted(cast_times)[int(0.95 * len(cast_times))]
    print(f'lidar: beams {args.beams}, circles {args.circles}, cast median '
          f'{1e3 * statistics.median(cast_times):.3f} ms (p95 {1e3 * p95:.3f} ms), points median '
          f'{1e3 * statistics.median(point_times):.3f} ms')


if __name__ == '__main__':
    main()
