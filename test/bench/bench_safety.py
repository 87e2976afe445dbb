"""Monte Carlo safety benchmark (issue 11): the safety filter where safety can fail.

Run: ``.venv/bin/python test/bench/bench_safety.py [--runs 500] [--seed 0] [--workers 1]
[--unbounded-runs N] [--no-planner] [--replan-runs N] [--only-replan] [--out results.json]``.

In one run, on the same seeds (``wmr_bringup.safety_bench``: randomized references, obstacles
near the path, start offsets and headings, input bias and noise, odometry noise; the
simulator core of ``sim_node``). The system is planner + controller: each layout is planned
once (``planned_trajectory``, in the workers) and every variant tracks that path; a layout the
planner refuses is excluded before its runs, and listed:

1. the runs with *bounded* disturbance (clipped to the bounds the controller declares), for
   every variant: filter on and off x guarded, paper and periodic trigger; collisions, lane
   exits, minimum clearance and h, update reduction, infeasible-filter events and RMS
   tracking error, all from the ground truth; the excluded seeds (planner refusal or h(x0))
   are listed;
2. the same seeds with Gaussian (unbounded) disturbance, filter on and off (guarded);
3. the noise-free update reduction per reference type (as ``bench_controller.py``: 0.3 m and
   0.2 rad start offset, against the periodic controller) with the filter on;
4. the issue's disturbed case: the planner's Fig. 1 path at 0.8 m/s, lane 0.3 m, yaw bias
   0.2 rad/s, input noise 0.05 m/s / 0.2 rad/s, odometry noise 5 mm / 0.01 rad (10 seeds):
   update reduction, clearance, last-5 s RMS error, from the ground truth;
5. the filter's cost: the held-command check per tick and the QP per event with the lane and
   5 obstacles (medians);
6. the full stack with replanning, scored by arrivals (issue 22 item 6,
   ``wmr_bringup.safety_bench.run_replanning_case`` on ``wmr_bringup.replan_loop``): the same
   seeds under the bounded disturbance, half of them with one obstacle announced 1-3 s before
   the reference would touch it; the planner replans on the announcement and on a stall,
   its solve time in simulated time (10 ms + 3 ms per SLSQP iteration); each run lasts until
   arrival (0.1 m of the plan's end after its schedule) or 5 s past the schedule. Every seed
   counts (excluded and unsafe_start runs too). Targets: 0 collisions, 0 lane exits, >= 99%
   on time (arrived no later than 3 s after the schedule), >= 90% median update reduction;
   the last line says which hold. ``--only-replan`` runs this part alone. Measured
   2026-12-24 00:26 UTC, main at 1bc2035 (load average 4-6 on 2 cores, 254 s): 498 of 500 on
   time (99.6%; 499 arrived, lateness median 0 s), 0 collisions (least clearance 0.057 m), 0
   lane exits (least h_lane 0.081 m), update reduction median 91.9%, 218 replans, 43 stalls
   in 21 runs; late: seed 56 (the reference's start overlaps an obstacle by 1 mm: the first
   plan is refused, the robot never moves) and seed 202 (one replan, no stall, no failure:
   it reaches 0.1 m of the end 3.91 s after the schedule, on the approach after the end).
   At 00:20 (before the filter's and planner's last commits): also 99.6%, seed 80 instead
   of 202 (no path after a stall, 1.3 m from the end).

Run time of the default (500 seeds, every part), one worker, on the project's 2-core machine
with other work on it (load average 5-9, 2026-12-23): about 40-50 min (parts 1-5: 258 s at
``--runs 50``, runs scale linearly; part 6: 254-713 s at 500 seeds, by the load).
``--workers 2`` halves it on an idle machine; ``--only-replan --runs 100``: 1-2.5 min.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import sys
import time

import numpy as np

from wmr_bringup.closed_loop import arc_reference, line_reference, offset_start, \
    run_closed_loop
from wmr_bringup.safety_bench import (aggregate, aggregate_replanning, ARRIVAL_LATENESS,
                                      draw_scenario, excluded, filter_timings,
                                      planned_trajectory, run_one, run_replanning_case,
                                      VARIANTS)
from wmr_etc_controller.controller import ControllerConfig, EtcController
from wmr_planner.planning import limit_blas_threads

HERE = os.path.dirname(os.path.abspath(__file__))


def _job(args):
    seed, variant, bounded, trajectory = args
    return variant, bounded, run_one(draw_scenario(seed), VARIANTS[variant], bounded,
                                     trajectory)


def _replan_job(seed):
    return run_replanning_case(seed)


def _init_worker():
    global _BLAS  # held for the life of the worker
    _BLAS = limit_blas_threads(1)


_BLAS = None


def _plan_job(seed):
    scen = draw_scenario(seed)
    trajectory, _ = planned_trajectory(scen)
    return seed, trajectory, excluded(scen)


def noise_free_reduction(use_planner: bool) -> list[tuple[str, float, float]]:
    """Return (reference, reduction with the filter, without) as bench_controller.py."""
    refs = [('straight', line_reference(), None), ('arc', arc_reference(), None)]
    if use_planner:
        sys.path.insert(0, HERE)
        from bench_controller import planner_path, THREE_OBSTACLES
        traj, note = planner_path()
        if traj is not None:
            refs.append(('planner 3 obstacles', traj, THREE_OBSTACLES))
        else:
            print(f'  (planner path skipped: {note})')
    rows = []
    for name, traj, obstacles in refs:
        out = []
        for safety in (True, False):
            counts = []
            for mode in ('etc', 'periodic'):
                ctrl = EtcController(ControllerConfig(mode=mode, safety_filter=safety))
                if obstacles:
                    ctrl.set_obstacles('trajectory',
                                       [(o.x, o.y, o.radius) for o in obstacles])
                res = run_closed_loop(ctrl, traj, offset_start(traj, 0.3, 0.2), 0.01)
                counts.append(len(res.events))
            out.append(1.0 - counts[0] / counts[1])
        rows.append((name, out[0], out[1]))
    return rows


def issue_case(seeds=range(10)):
    """Run the issue's mild-disturbance case on the planned Fig. 1 path; per-seed figures."""
    from wmr_common.unicycle import CircleObstacle
    from wmr_planner.planning import plan
    from wmr_planner.reference import LineReference
    from wmr_sim.simulator import Simulator, SimulatorConfig
    from wmr_bringup.closed_loop import run_simulated
    obstacle = CircleObstacle(5.0, 0.1, 0.5)
    result = plan(LineReference((0.0, 0.0), 0.0, 0.8, 12.5), [obstacle], nodes=100,
                  robot_radius=0.2, margin=0.1)
    traj = result.trajectory
    rows = []
    for seed in seeds:
        ctrl = EtcController(ControllerConfig(lane_half_width=0.3))
        ctrl.set_obstacles('trajectory', [(obstacle.x, obstacle.y, obstacle.radius)])
        sim = Simulator(SimulatorConfig(seed=seed, disturbance_bias_omega=0.2,
                                        disturbance_std_v=0.05, disturbance_std_omega=0.2,
                                        noise_std_xy=0.005, noise_std_theta=0.01),
                        [[obstacle.x, obstacle.y, obstacle.radius]])
        run = run_simulated(ctrl, sim, traj)
        tau = run.odom_t - run.t0
        desired, _ = traj.sample(np.clip(tau, 0.0, traj.duration))
        err = np.hypot(run.truth[:, 0] - desired[:, 0], run.truth[:, 1] - desired[:, 1])
        last = tau >= traj.duration - 5.0
        gap = np.hypot(run.truth[:, 0] - 5.0, run.truth[:, 1] - 0.1) - 0.7
        rows.append((1.0 - len(run.events) / len(tau), float(np.min(gap)),
                     float(np.sqrt(np.mean(err[last] ** 2))), run.collisions))
    return rows


def _print_table(title, results):
    print(title)
    print(f"  {'variant':<22}{'runs':>6}{'coll.':>7}{'(runs)':>8}{'exits':>7}{'(runs)':>8}"
          f"{'min clear':>11}{'min h_lane':>12}{'reduction':>11}{'infeas.':>9}{'(runs)':>8}"
          f"{'RMS err':>9}")
    for name, agg in results.items():
        if not agg:
            continue
        print(f"  {name:<22}{agg['runs']:>6}{agg['collisions']:>7}"
              f"{agg['runs_with_collision']:>8}{agg['lane_exits']:>7}"
              f"{agg['runs_with_lane_exit']:>8}{agg['min_clearance']:>10.3f}m"
              f"{agg['min_h_lane']:>11.3f}m{100 * agg['update_reduction_median']:>10.1f}%"
              f"{agg['infeasible_events']:>9}{agg['runs_with_infeasible']:>8}"
              f"{1000 * agg['rms_error_median']:>7.0f}mm")


def replanning_report(rows, elapsed):
    """Print the replanning runs' table and the targets; return (aggregate, all targets met)."""
    agg = aggregate_replanning(rows)
    print(f"full stack with replanning, bounded disturbance ({agg['runs']} runs, "
          f"{agg['announced']} with an announced obstacle; every run counts: "
          f"{agg['excluded']} excluded by the test above, {agg['unsafe_start']} unsafe_start), "
          f'{elapsed:.0f} s:')
    print(f"  on time {agg['on_time']} ({100 * agg['on_time_fraction']:.1f}%), arrived "
          f"{agg['arrived']}, lateness median {agg['lateness_median']:.2f} s max "
          f"{agg['lateness_max']:.2f} s; collisions {agg['collisions']} "
          f"({agg['runs_with_collision']} runs), lane exits {agg['lane_exits']} "
          f"({agg['runs_with_lane_exit']} runs), min clearance {agg['min_clearance']:.3f} m, "
          f"min h_lane {agg['min_h_lane']:.3f} m")
    print(f"  update reduction median {100 * agg['update_reduction_median']:.1f}%; replans "
          f"{agg['replans']} (longest modelled solve {agg['replan_cost_max']:.3f} s), stalls "
          f"{agg['stalls']} ({agg['runs_with_stall']} runs), planner failures in "
          f"{agg['runs_with_planner_failure']} runs, chatter in {agg['chatter_runs']} runs")
    late = [r for r in rows if not r['on_time']]
    for r in late[:25]:
        why = r['excluded'] or '; '.join(r['failures'][:1]) or ''
        print(f"  seed {r['seed']} ({r['kind']}): not on time: arrived {r['arrived']}, "
              f"lateness {r['lateness']:.2f} s, final distance {r['final_distance']:.3f} m, "
              f"stalls {r['stalls']}, replans {r['replans']}, collisions {r['collisions']}, "
              f"lane exits {r['lane_exits']}{'; ' + why[:120] if why else ''}")
    if len(late) > 25:
        print(f'  ... and {len(late) - 25} more')
    bad = [r['seed'] for r in rows if (r['collisions'] or r['lane_exits']) and r['on_time']]
    if bad:
        print(f'  on time but with a collision or lane exit: seeds {bad[:20]}')
    targets = {'0 collisions': agg['collisions'] == 0, '0 lane exits': agg['lane_exits'] == 0,
               f'>= 99% on time (<= {ARRIVAL_LATENESS:g} s late)':
                   agg['on_time_fraction'] >= 0.99,
               '>= 90% fewer updates (median)': agg['update_reduction_median'] >= 0.90}
    print('  targets: ' + ', '.join(f"{name} {'met' if ok else 'NOT met'}"
                                    for name, ok in targets.items()))
    return agg, all(targets.values())


def main(argv=None):
    """Run the benchmark (module docstring); return the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--runs', type=int, default=500, help='seeds (default 500)')
    parser.add_argument('--seed', type=int, default=0, help='first seed (default 0)')
    parser.add_argument('--unbounded-runs', type=int, default=None,
                        help='seeds with Gaussian disturbance (default: --runs)')
    parser.add_argument('--variants', nargs='*', default=list(VARIANTS),
                        help='variants to run (default all)')
    parser.add_argument('--workers', type=int, default=1, help='processes (default 1)')
    parser.add_argument('--no-planner', action='store_true',
                        help='skip the planner path in the noise-free reduction')
    parser.add_argument('--replan-runs', type=int, default=None,
                        help='seeds of the runs with replanning (default: --runs; 0: none)')
    parser.add_argument('--only-replan', action='store_true',
                        help='run only the full stack with replanning (part 6)')
    parser.add_argument('--out', help='write every run and the aggregates as JSON')
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error(f'--runs must be >= 1, got {args.runs}')
    if args.workers < 1:
        parser.error(f'--workers must be >= 1, got {args.workers}')
    n_replan = args.runs if args.replan_runs is None else args.replan_runs
    if n_replan < 0:
        parser.error(f'--replan-runs must be >= 0, got {n_replan}')
    unknown = [v for v in args.variants if v not in VARIANTS]
    if unknown:
        parser.error(f'unknown variant(s) {unknown}; choose from {list(VARIANTS)}')
    seeds = list(range(args.seed, args.seed + args.runs))
    n_unbounded = args.runs if args.unbounded_runs is None else args.unbounded_runs
    blas = limit_blas_threads(1)  # noqa: F841 (held for the life of the process)
    start = time.perf_counter()
    pool = multiprocessing.Pool(args.workers, _init_worker) if args.workers > 1 else None
    if args.only_replan:
        replan_seeds = list(range(args.seed, args.seed + n_replan))
        mapped = pool.map(_replan_job, replan_seeds, chunksize=2) if pool else \
            [_replan_job(s) for s in replan_seeds]
        if pool:
            pool.close()
        agg, met = replanning_report(mapped, time.perf_counter() - start)
        print(f'bench_safety: replanning {len(mapped)} runs in '
              f'{time.perf_counter() - start:.0f} s; on time {100 * agg["on_time_fraction"]:.1f}%,'
              f' {agg["collisions"]} collisions, {agg["lane_exits"]} lane exits, update '
              f'reduction {100 * agg["update_reduction_median"]:.1f}%; targets '
              f'{"met" if met else "NOT met"}')
        if args.out:
            with open(args.out, 'w', encoding='utf-8') as stream:
                json.dump({'replanning': agg, 'replanning_runs': mapped}, stream, indent=1,
                          default=str)
        return 0
    planned = pool.map(_plan_job, seeds, chunksize=4) if pool else [_plan_job(s) for s in seeds]
    paths = {s: traj for s, traj, _ in planned}
    exclusions = {s: why for s, _, why in planned if why}
    kept = [s for s in seeds if s not in exclusions]
    print(f'bench_safety: {len(seeds)} seeds from {args.seed}, planned in '
          f'{time.perf_counter() - start:.0f} s; excluded before the run (planner refused, or '
          f'h(x0) < 0): {len(exclusions)} ({100 * len(exclusions) / len(seeds):.1f}%)')
    for s, why in exclusions.items():
        print(f'  excluded seed {s}: {why}')
    jobs = [(s, v, True, paths[s]) for v in args.variants for s in kept]
    unbounded_variants = [v for v in ('filter, guarded', 'no filter, guarded')
                          if v in args.variants]
    jobs += [(s, v, False, paths[s]) for v in unbounded_variants for s in kept[:n_unbounded]]
    replan_seeds = list(range(args.seed, args.seed + n_replan))
    if pool:
        with pool:
            results = pool.map(_job, jobs, chunksize=8)
            replan_start = time.perf_counter()
            replan_rows = pool.map(_replan_job, replan_seeds, chunksize=2)
    else:
        results = [_job(j) for j in jobs]
        replan_start = time.perf_counter()
        replan_rows = [_replan_job(s) for s in replan_seeds]
    replan_time = time.perf_counter() - replan_start
    rows: dict[tuple[str, bool], list] = {}
    for variant, bounded, row in results:
        rows.setdefault((variant, bounded), []).append(row)
    bounded = {v: aggregate(rows.get((v, True), [])) for v in args.variants}
    unbounded = {v: aggregate(rows.get((v, False), [])) for v in unbounded_variants}
    _print_table('bounded disturbance (clipped to the declared bounds):', bounded)
    _print_table('unbounded (Gaussian) disturbance, same seeds:', unbounded)
    for (variant, is_bounded), vrows in sorted(rows.items()):
        bad = [r['seed'] for r in vrows if r['collisions'] or r['lane_exits']]
        if bad and variant.startswith('filter'):
            print(f"  {variant} ({'bounded' if is_bounded else 'unbounded'}): seeds with a "
                  f'collision or lane exit: {bad[:20]}{" ..." if len(bad) > 20 else ""}')
    guarded = rows.get(('filter, guarded', True), [])
    for kind in ('straight', 'curved'):
        sub = [r['update_reduction'] for r in guarded if r['kind'] == kind]
        if sub:
            print(f'  filter, guarded, {kind}: update reduction under noise median '
                  f'{100 * float(np.median(sub)):.1f}% ({len(sub)} runs)')
    print('noise-free update reduction (0.3 m / 0.2 rad start offset, vs periodic):')
    reduction = noise_free_reduction(not args.no_planner)
    for name, on, off in reduction:
        print(f'  {name:<22} filter on {100 * on:.1f}%   filter off {100 * off:.1f}%')
    if not args.no_planner:
        case = issue_case()
        red = [r[0] for r in case]
        print(f"issue case (Fig. 1 path 0.8 m/s, lane 0.3, bias 0.2 rad/s + noise, {len(case)} "
              f"seeds): update reduction median {100 * float(np.median(red)):.1f}% (min "
              f"{100 * min(red):.1f}%), min clearance {min(r[1] for r in case):.3f} m, last-5 s "
              f"RMS error median {1000 * float(np.median([r[2] for r in case])):.1f} mm, "
              f"collisions {sum(r[3] for r in case)}")
    timing = filter_timings()
    print(f"filter cost (lane + 5 obstacles, {int(timing['rows'])} rows): held-command check "
          f"{timing['check_us']:.1f} us per tick, QP {timing['qp_us']:.1f} us per event "
          f"(median; worst nominal {timing['qp_max_us']:.1f} us)")
    walls = [r['wall_per_tick'] for r in guarded]
    if walls:
        print(f'closed loop wall time per tick (filter, guarded, incl. simulator): median '
              f'{1e6 * float(np.median(walls)):.0f} us')
    replan_agg, met = replanning_report(replan_rows, replan_time) if replan_rows else ({}, None)
    total = time.perf_counter() - start
    on = bounded.get('filter, guarded', {})
    print(f"bench_safety: {len(kept)} runs per variant in {total:.0f} s; filter on, bounded: "
          f"{on.get('collisions', math.nan)} collisions, {on.get('lane_exits', math.nan)} lane "
          f"exits, min clearance {on.get('min_clearance', math.nan):.3f} m"
          + ('' if not replan_agg else
             f"; with replanning: on time {100 * replan_agg['on_time_fraction']:.1f}%, "
             f"{replan_agg['collisions']} collisions, {replan_agg['lane_exits']} lane exits, "
             f"targets {'met' if met else 'NOT met'}"))
    if args.out:
        with open(args.out, 'w', encoding='utf-8') as stream:
            json.dump({'excluded': exclusions, 'bounded': bounded, 'unbounded': unbounded,
                       'noise_free_reduction': reduction, 'timing': timing,
                       'replanning': replan_agg, 'replanning_runs': replan_rows,
                       'runs': {f'{v}|{"bounded" if b else "unbounded"}': r
                                for (v, b), r in rows.items()}}, stream, indent=1,
                      default=str)
    return 0


if __name__ == '__main__':
    sys.exit(main())
