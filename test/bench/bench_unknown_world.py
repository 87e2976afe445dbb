"""Unknown worlds scored by arrivals (issue 25 item 5): obstacles nobody announced.

Run: ``.venv/bin/python test/bench/bench_unknown_world.py [--runs 500] [--seed 0]
[--workers 1] [--out results.json] [--progress rows.jsonl]``.

Each seed draws a world (:mod:`wmr_bringup.unknown_world`): a reference of 10-20 m at
0.3-0.8 m/s, line or arc; 1-6 obstacles of radius 0.1-0.6 m near it that nobody announces,
some (40%) crossing it at up to 0.2 m/s, never chasing the robot; the bounded input
disturbance and odometry noise of bench_safety.py and the LiDAR's range noise. It runs on the
ROS-free loop (:mod:`wmr_bringup.replan_loop`: the simulator core with the LiDAR, the tracker
core, the planner core replanning on material changes, stalls and recoveries with its solve
times in simulated time, the controller core with its safety filter) twice on the same
world: with the obstacles *perceived* (the planner starts knowing nothing) and with every
obstacle *announced* at t = 0 (the upper bound).

Reported for each: collisions (ground truth, target 0), arrivals (within 0.1 m of the plan's
end, at most 5 s after the reference's end, that plan ending within 0.1 m of the goal; target
>= 98%; a replan for a robot that lags the reference is re-timed and ends later, the lateness
still counts from the reference's end), the median lateness of the arrivals, the
median update reduction, lane exits, stalls, replans; for the perceived runs, the time from
an obstacle's first return to the publication of a plan that avoids it (the obstacles the plan
in force ran into). Worlds where no escape existed (``unavoidable``, defined in
:func:`wmr_bringup.unknown_world.unavoidable`) are counted apart with their seeds. The last
line is ``unknown world: runs N, collisions C, arrivals A%, median late L s, reduction R%``
(the perceived runs, unavoidable worlds left out).

Run time: see docs/benchmarks.md (the default, 500 worlds, on the project's 2-core machine).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import multiprocessing
import sys
import time

from wmr_bringup.unknown_world import aggregate, MODES, reached, run_case
from wmr_planner.planning import limit_blas_threads

_BLAS = None


def _init_worker():
    global _BLAS  # held for the life of the worker
    _BLAS = limit_blas_threads(1)


def _print_mode(mode, agg):
    print(f"  {mode:<10} runs {agg['runs']}: collisions {agg['collisions']} "
          f"(seeds {agg['runs_with_collision'][:10]}), arrivals {agg['on_time']} "
          f"({100 * agg['arrival_rate']:.1f}%), lateness median {agg['lateness_median']:.2f} s "
          f"max {agg['lateness_max']:.2f} s, update reduction median "
          f"{100 * agg['update_reduction_median']:.1f}%, lane exits {agg['lane_exits']}, min "
          f"clearance {agg['min_clearance']:.3f} m, replans {agg['replans']}, stalls "
          f"{agg['stalls']}, recoveries {agg['recoveries']}; the loop's arrivals "
          f"{agg['loop_arrivals']}, of which at a plan end > 0.1 m off the goal "
          f"{agg['loop_arrivals'] - agg['on_time']} (plans ending off it "
          f"{agg['goal_displaced']}); longest modelled solve "
          f"{agg['solve_max']:.3f} s; wall per run median {agg['wall_median']:.1f} s, max "
          f"{agg['wall_max']:.0f} s")
    if mode == 'perceived':
        print(f"  {'':<10} obstacles in the way of the plan in force at their first return "
              f"{agg['in_the_way']} (not in the way {agg['not_in_the_way']}): avoiding plan "
              f"published {agg['avoid_median']:.2f} s median, {agg['avoid_max']:.2f} s max "
              f"after the first return; never avoided {agg['never_avoided']}")
    late = agg['late_seeds']
    if late:
        more = ' ...' if len(late) > 30 else ''
        print(f"  {'':<10} not arrived on time: seeds {late[:30]}{more}")


def report(rows, elapsed):
    """Print the comparison; return the perceived aggregate."""
    unavoidable = [(r['seed'], r['unavoidable']) for r in rows if r['unavoidable']]
    crossing = sum(1 for r in rows if r['crossing'])
    print(f'unknown worlds: {len(rows)} seeds in {elapsed:.0f} s ({crossing} with a crossing '
          f'obstacle); unavoidable {len(unavoidable)}'
          + ''.join(f'\n  unavoidable seed {s}: {why}' for s, why in unavoidable))
    aggs = {mode: aggregate(rows, mode) for mode in MODES}
    for mode in MODES:
        _print_mode(mode, aggs[mode])
    for r in rows:
        f = r['perceived']
        if not r['unavoidable'] and (f['collisions'] or not reached(f)):
            print(f"  seed {r['seed']} ({r['kind']}, {r['obstacles']} obstacles, "
                  f"{r['crossing']} crossing): perceived: collisions {f['collisions']}, "
                  f"arrived {f['arrived']}, lateness {f['lateness']:.2f} s, final distance "
                  f"{f['final_distance']:.3f} m, plan end {f['goal_offset']:.2f} m from the "
                  f"goal, stalls {f['stalls']}, replans {f['replans']}, "
                  f"recoveries {f['recoveries']}; announced: arrived "
                  f"{reached(r['announced'])}"
                  + (f"; {f['failures'][0][:100]}" if f['failures'] else ''))
    per = aggs['perceived']
    targets = {'0 collisions': per['collisions'] == 0,
               '>= 98% arrivals': per['arrival_rate'] >= 0.98}
    print('  targets (perceived): ' + ', '.join(f"{name} {'met' if ok else 'NOT met'}"
                                                for name, ok in targets.items()))
    return per, aggs


def main(argv=None):
    """Run the benchmark (module docstring); return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--runs', type=int, default=500, help='worlds (default 500)')
    parser.add_argument('--seed', type=int, default=0, help='first seed (default 0)')
    parser.add_argument('--workers', type=int, default=1, help='processes (default 1)')
    parser.add_argument('--out', help='write every run and the aggregates as JSON')
    parser.add_argument('--progress', help='append each world\'s row to this file (JSON lines) '
                        'as it finishes')
    parser.add_argument('--report', metavar='ROWS',
                        help='only report the rows of an earlier run (a --progress file)')
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error(f'--runs must be >= 1, got {args.runs}')
    if args.workers < 1:
        parser.error(f'--workers must be >= 1, got {args.workers}')
    blas = limit_blas_threads(1)  # noqa: F841 (held for the life of the process)
    seeds = list(range(args.seed, args.seed + args.runs))
    start = time.perf_counter()
    rows = []
    if args.report:
        with open(args.report, encoding='utf-8') as stream:
            rows = [json.loads(line) for line in stream if line.strip()]
        for row in rows:
            for mode in MODES:
                row[mode]['lateness'] = float(row[mode]['lateness'])
        seeds = []
    with contextlib.ExitStack() as stack:
        pool = stack.enter_context(multiprocessing.Pool(args.workers, _init_worker)) \
            if args.workers > 1 else None
        progress = stack.enter_context(open(args.progress, 'a', encoding='utf-8')) \
            if args.progress else None
        for row in (pool.imap_unordered(run_case, seeds) if pool else map(run_case, seeds)):
            rows.append(row)
            if progress:
                progress.write(json.dumps(row, default=str) + '\n')
                progress.flush()
    rows.sort(key=lambda r: r['seed'])
    elapsed = time.perf_counter() - start
    per, aggs = report(rows, elapsed)
    if args.out:
        with open(args.out, 'w', encoding='utf-8') as stream:
            json.dump({'aggregates': aggs, 'runs': rows}, stream, indent=1, default=str)
    rate = 100 * per['arrival_rate'] if per['runs'] else math.nan
    print(f"unknown world: runs {per['runs']}, collisions {per.get('collisions', 0)}, "
          f"arrivals {rate:.1f}%, median late {per.get('lateness_median', math.nan):.2f} s, "
          f"reduction {100 * per.get('update_reduction_median', math.nan):.1f}%")
    return 0


if __name__ == '__main__':
    sys.exit(main())
