"""Benchmark of the event-triggered controller (wmr_etc_controller) against its baselines.

Run: ``.venv/bin/python test/bench/bench_controller.py [--no-planner]``. In one run:

1. Closed loop with the exact unicycle (``wmr_bringup.closed_loop``, 100 Hz ticks),
   start 0.3 m left of the path with a 0.2 rad heading error, lane half-width 0.4 m, on the
   Fig. 1 straight reference, a curved one (arc of radius 2.5 m) and the planner's path round
   three obstacles (wmr_planner; skipped with a note when it cannot be imported). For ETC
   with the guarded (default) and the paper's trigger, learning on and off, with a probing
   signal, for the periodic version of the same policy and for Kanayama et al. (1990):
   updates, updates per tick, reduction against periodic, RMS error over the run and over
   its last 5 s, final error, smallest h_cbf, accumulated cost (``int eps^T Q eps + u_mm^T R
   u_mm + B dt`` of what was executed), longest inter-event time, and for learning the
   updates, guard projections, intervals with a negative running-cost integral, weight drift
   and last Bellman residual. On the planner path also the smallest robot-obstacle gap.
2. Per-tick cost in microseconds (best of several repeats, this process): the trigger
   evaluation (policy (22)/(24) and threshold (25) against the held command), the reference
   sample (``TimedTrajectory.sample``) and a whole ``EtcController.step``.

Targets (issue 5): ETC default >= 97% fewer updates than periodic with a final error within
1 cm; trigger evaluation under 20 us. Figures depend on the machine; nothing is asserted.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import timeit

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np  # noqa: E402

from wmr_bringup.closed_loop import (arc_reference, line_reference,  # noqa: E402
                                     offset_start, run_closed_loop)
from wmr_common.unicycle import CircleObstacle, clearance  # noqa: E402
from wmr_etc_controller.controller import ControllerConfig, EtcController  # noqa: E402

DT = 0.01
LATERAL, HEADING = 0.3, 0.2
THREE_OBSTACLES = [CircleObstacle(3.0, 0.0, 0.4), CircleObstacle(6.0, -0.3, 0.5),
                   CircleObstacle(9.0, 0.4, 0.4)]
ROBOT_RADIUS, MARGIN = 0.2, 0.1

VARIANTS = [
    ('ETC guarded, learning off (default)', {}),
    ('ETC guarded, learning on', {'learning': True}),
    ('ETC paper, learning on', {'trigger_form': 'paper', 'learning': True}),
    ('ETC paper, learning off', {'trigger_form': 'paper', 'learning': False}),
    ('ETC guarded + learning + probing 0.02/0.05',
     {'learning': True, 'probing_v': 0.02, 'probing_omega': 0.05}),
    ('periodic (same policy every tick)', {'mode': 'periodic'}),
    ('Kanayama et al. 1990', {'mode': 'kanayama'}),
]


def planner_path():
    """Plan the path round the three obstacles; return (trajectory or None, note)."""
    try:
        from wmr_planner.planning import plan
        from wmr_planner.reference import LineReference
    except ImportError as exc:
        return None, f'wmr_planner not importable ({exc})'
    t0 = time.perf_counter()
    result = plan(LineReference((0.0, 0.0), 0.0, 0.5, 20.0), THREE_OBSTACLES, nodes=100,
                  robot_radius=ROBOT_RADIUS, margin=MARGIN)
    note = (f'planner: {result.summary()} (wall {time.perf_counter() - t0:.2f} s)')
    if not result.success:
        return None, 'planner failed: ' + note
    return result.trajectory, note


def run_rows(name, trajectory, obstacles=None, start=(LATERAL, HEADING), lane=None):
    """Run every variant on one reference; return rows of figures."""
    rows = []
    periodic_updates = None
    results = {}
    for label, changes in VARIANTS:
        ctrl = EtcController(ControllerConfig(**changes, **(lane or {})))
        res = run_closed_loop(ctrl, trajectory, offset_start(trajectory, *start), DT)
        results[label] = (ctrl, res)
        if changes.get('mode') == 'periodic':
            periodic_updates = len(res.events)
    for label, changes in VARIANTS:
        ctrl, res = results[label]
        ticks = len(res.t)
        learn = ctrl.learning_stats
        row = {
            'reference': name, 'controller': label, 'updates': len(res.events),
            'per_tick': len(res.events) / ticks,
            'reduction': 1.0 - len(res.events) / periodic_updates,
            'rms': res.rms_position_error(), 'rms5': res.rms_position_error(last=5.0),
            'final': res.final_position_error(), 'min_h': float(np.min(res.h_cbf)),
            'cost': ctrl.stats.cost, 'max_iet': ctrl.stats.max_inter_event_time,
            'learning': (f'{learn.updates}/{learn.projections}/{learn.negative_integrals}/'
                         f'{ctrl.critic.weight_drift():.3f}/{learn.last_residual:+.1e}'
                         if ctrl.config.learning and ctrl.config.mode != 'kanayama' else '-'),
            'gap': (float(np.min(clearance(res.poses[:, :2], obstacles, ROBOT_RADIUS)))
                    if obstacles else math.nan),
            'stopped': float(np.min(res.commands[:, 0])),
        }
        rows.append(row)
    return rows


def print_rows(rows):
    head = (f"{'reference':16s} {'controller':36s} {'updates':>7s} {'upd/tick':>8s} "
            f"{'vs per.':>7s} {'RMS mm':>7s} {'RMS5 mm':>7s} {'final mm':>8s} {'min h':>6s} "
            f"{'cost':>7s} {'max IET':>7s} {'gap m':>6s}  learning upd/proj/neg/drift/delta")
    print(head)
    print('-' * len(head))
    for r in rows:
        print(f"{r['reference']:16s} {r['controller']:36s} {r['updates']:7d} "
              f"{100 * r['per_tick']:7.2f}% {100 * r['reduction']:6.1f}% "
              f"{1000 * r['rms']:7.1f} {1000 * r['rms5']:7.2f} {1000 * r['final']:8.2f} "
              f"{r['min_h']:6.3f} {r['cost']:7.3f} {r['max_iet']:7.2f} "
              f"{r['gap']:6.3f}  {r['learning']}")


def _best_us(fn, number=20000, repeat=7):
    return min(timeit.repeat(fn, number=number, repeat=repeat)) / number * 1e6


def timing_rows():
    """Per-tick costs [us] of the trigger evaluation, the reference sample and a step."""
    traj = line_reference()
    rows = []
    for label, changes in (('learning on', {}), ('learning off', {'learning': False})):
        ctrl = EtcController(ControllerConfig(**changes))
        res = run_closed_loop(ctrl, traj, offset_start(traj, LATERAL, HEADING), DT)
        # A controller holding a command, evaluated near convergence and at the start error.
        ctrl.set_trajectory(traj, 0.0)
        ctrl.step(0.0, tuple(res.poses[0]))
        for case, eps in (('converged', (0.002, -0.001, 0.001)), ('start error',
                                                                  (0.0, 0.3, 0.2))):
            # (a, b, c), u_steady, ubar, lane distance d and relative heading psi, elapsed.
            args = (*eps, 0.5, 0.0, 0.5, 1.5, eps[1], eps[2], 0.3)
            us = _best_us(lambda: ctrl.evaluate_trigger(*args))
            rows.append((f'trigger evaluation (22)-(25), {case}, {label}', us))
        # Whole steps along the recorded run (no events fire: the poses of a run that has
        # converged are replayed after the first tick, so this is the between-events path).
        poses, times = res.poses, res.t
        ctrl.set_trajectory(traj, 0.0)
        ctrl.step(0.0, tuple(poses[0]))
        idx = list(range(1, len(times)))
        start = time.perf_counter()
        for i in idx:
            ctrl.step(float(times[i]), (poses[i, 0], poses[i, 1], poses[i, 2]))
        rows.append((f'EtcController.step, whole run replayed, {label}',
                     (time.perf_counter() - start) / len(idx) * 1e6))
    rows.append(('TimedTrajectory.sample (inside step)', _best_us(lambda: traj.sample(7.77))))
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--no-planner', action='store_true',
                        help='skip the three-obstacle planner path')
    args = parser.parse_args(argv)
    references = [('straight', line_reference(), None), ('arc R2.5', arc_reference(), None)]
    notes = []
    if args.no_planner:
        notes.append('3-obstacle planner path skipped (--no-planner)')
    else:
        path, note = planner_path()
        notes.append(note)
        if path is not None:
            references.append(('3 obst.', path, THREE_OBSTACLES))
            # docs/paper_readings.md: a lane no wider than the planner margin keeps the robot
            # clear of the obstacles; that lane needs a start inside it (and c below its
            # half-width).
            references.append(('3 obst. lane=eps', path, THREE_OBSTACLES, (0.05, 0.05),
                               {'lane_half_width': MARGIN, 'c': 0.05}))
    print(f'Closed loop, exact unicycle, {1 / DT:.0f} Hz ticks, 20 s; start {LATERAL} m left of '
          f'the path with {HEADING} rad heading error, lane half-width 0.4 m (row "3 obst. '
          f'lane=eps": lane {MARGIN} m = planner margin, c 0.05 m, start 0.05 m / 0.05 rad off).'
          f' gap = smallest robot-obstacle distance minus the robot radius {ROBOT_RADIUS} m.')
    for note in notes:
        print('note:', note)
    all_rows = []
    for name, traj, obstacles, *rest in references:
        all_rows += run_rows(name, traj, obstacles, *rest)
    print_rows(all_rows)
    print('\nPer-tick cost [us] (best of 7 repeats):')
    timing = timing_rows()
    for label, us in timing:
        print(f'  {label:58s} {us:8.2f}')
    print('\nTargets:')
    for r in all_rows:
        if r['controller'].endswith('(default)'):
            ok = r['reduction'] >= 0.97 and r['final'] <= 0.01
            print(f"  {r['reference']:16s} ETC default: {100 * r['reduction']:.1f}% fewer "
                  f"updates than periodic (>= 97%), final error {1000 * r['final']:.2f} mm "
                  f"(<= 10 mm): {'met' if ok else 'NOT met'}")
    worst = max(us for label, us in timing if label.startswith('trigger'))
    print(f"  trigger evaluation {worst:.2f} us (< 20 us): {'met' if worst < 20 else 'NOT met'}")
    return 0


if __name__ == '__main__':
    sys.exit(main())
