"""Benchmark of critic learning (issue 13) where the answer is known: the game Riccati value.

Run: ``.venv/bin/python test/bench/bench_learning.py [--short]``. In one run:

1. Weight convergence on the linearised error dynamics (``learning.run_linear_learning``,
   quadratic cost, reference v_d = 0.5 m/s, w_d = 0.2 rad/s, guarded trigger, 100 Hz): from
   0.2 W* and from 0 with probing, ``|W - W*| / |W*|`` after each 30 s episode (each from
   eps = (0, 0.3 m, 0.3 rad)), for the default law (value iteration), the paper's law and
   the energy-normalised one.
2. Laps of a circle (radius 2.5 m at 0.5 m/s, 31.4 s a lap) with the real controller and
   the exact unicycle (``wmr_bringup.closed_loop``), quadratic cost (no lane barrier), every
   lap from the same start offset (5 cm left, 0.05 rad), weights carried from lap to lap:
   learning on from 0.2 W*, learning off from 0.2 W*, and W* from the start (c0). Two lap
   costs: the executed cost ``int eps^T Q eps + u_mm^T R u_mm dt`` (ControllerStats.cost)
   and the game-consistent cost with ``Q + alpha^-2 P* B B^T P*`` (the state weight for
   which the game's policy is LQR-optimal: the game Riccati equation rearranged).
3. The same laps with the lane barrier (default); and why learning is off by default: the
   barrier inside the learnt residual, and a 0.3 m / 0.3 rad start.
4. Per-tick cost of ``EtcController.step`` between events and at events (microseconds,
   median), and the Zeno figures: ``min_inter_event_time`` and the count of one-tick
   intervals.

The last line reads ``learning: weight error vs Riccati X%; lap costs c1 c2 c3 c4 c5;
W*-initialised lap cost c0`` (executed cost). Figures depend on the machine.
"""

from __future__ import annotations

import argparse
import math
import os
import time

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np  # noqa: E402

from wmr_bringup.closed_loop import arc_reference, offset_start  # noqa: E402
from wmr_common.unicycle import step_exact  # noqa: E402
from wmr_etc_controller.config import ControllerConfig  # noqa: E402
from wmr_etc_controller.controller import EtcController  # noqa: E402
from wmr_etc_controller.critic import Basis, game_weights  # noqa: E402
from wmr_etc_controller.critic import linearised_error_dynamics  # noqa: E402
from wmr_etc_controller.learning import EventLearner, ProbingSignal  # noqa: E402
from wmr_etc_controller.linear_game import run_linear_learning  # noqa: E402
from wmr_etc_controller.policy import TriggerRule  # noqa: E402
from wmr_etc_controller.tracking import reference_frame_error  # noqa: E402

DT = 0.01
V_D, RADIUS = 0.5, 2.5
LAP = 2.0 * math.pi * RADIUS / V_D


def w_star(cfg: ControllerConfig) -> np.ndarray:
    """W* of the game Riccati equation on the circle's linearised error dynamics."""
    return game_weights(Basis(cfg.basis), V_D, V_D / RADIUS, cfg.Q, cfg.R, cfg.alpha)


def weight_convergence(episodes: int, episode_time: float, law: str = 'value_iteration'):
    """Relative weight errors per episode from 0.2 W* and from 0 with probing (linear model)."""
    cfg = ControllerConfig()
    ws = game_weights(Basis('quadratic'), 0.5, 0.2, cfg.Q, cfg.R, cfg.alpha)
    out = {}
    for init, probing in ((0.2, None), (0.0, ProbingSignal(0.05, 0.1))):
        learner = EventLearner(Basis('quadratic'), cfg.Q, cfg.R, cfg.alpha, cfg.alpha1,
                               cfg.alpha2, init * ws, 1e3, model='linear', law=law)
        res = run_linear_learning(learner, init * ws, 0.5, 0.2, cfg.Q, cfg.R,
                                  (0.0, 0.3, 0.3), episodes, episode_time, DT, TriggerRule(),
                                  probing)
        out[init] = [float(np.linalg.norm(w - ws) / np.linalg.norm(ws)) for w in res.weights]
    return out


def run_lap(cfg: ControllerConfig, traj, pose0, learn_barrier: bool = False):
    """One lap of the closed loop; returns (controller, event stamps, tick times, path).

    ``learn_barrier``: put B and B_bound into the learner's residual (the paper's
    decomposition; the controller leaves them out).
    """
    ctrl = EtcController(cfg)
    ctrl.set_trajectory(traj, 0.0)
    if learn_barrier:
        ctrl.learner.barrier = ctrl.barrier
    pose = np.asarray(pose0, dtype=float).copy()
    n = int(math.floor(traj.duration / DT + 1e-9))
    u = (0.0, 0.0)
    stamps, between, at = [], [], []
    poses, cmds = np.empty((n, 3)), np.empty((n, 2))
    clock = time.perf_counter
    for i in range(n):
        t = i * DT
        t0 = clock()
        res = ctrl.step(t, (pose[0], pose[1], pose[2]))
        elapsed = clock() - t0
        if res.command is not None:
            u = res.command
        if res.event is not None:
            stamps.append(res.event.stamp)
            at.append(elapsed)
        else:
            between.append(elapsed)
        poses[i], cmds[i] = pose, u
        pose = step_exact(pose, u[0], u[1], DT)
    return ctrl, np.array(stamps), (between, at), (poses, cmds)


def game_cost(cfg: ControllerConfig, traj, poses, cmds, ws) -> float:
    """``int eps^T (Q + alpha^-2 P B B^T P) eps + u_mm^T R u_mm dt`` along a lap."""
    t = np.arange(poses.shape[0]) * DT
    states, controls = traj.sample(t)
    eps = reference_frame_error(poses, states)
    a_mat, b_mat = linearised_error_dynamics(V_D, V_D / RADIUS)
    p = Basis('quadratic').quadratic_form(ws)
    s_mat = np.diag(cfg.Q) + p @ b_mat @ b_mat.T @ p / cfg.alpha ** 2
    u_mm = cmds - controls
    run = np.einsum('ij,jk,ik->i', eps, s_mat, eps) + (u_mm * u_mm) @ np.array(cfg.R)
    return float(np.sum(0.5 * (run[1:] + run[:-1])) * DT)


def laps(n_laps: int, w_init, learning: bool, lateral: float = 0.05, heading: float = 0.05,
         learn_barrier: bool = False, **options):
    """Lap costs (executed, game-consistent) with weights carried over; and the last W."""
    traj = arc_reference(V_D, RADIUS, LAP)
    pose0 = offset_start(traj, lateral, heading)
    w = tuple(float(x) for x in w_init)
    base = ControllerConfig()
    ws = w_star(base)
    executed, game, stamps_all, ticks = [], [], [], ([], [])
    for _ in range(n_laps):
        cfg = ControllerConfig(initial_weights=w, learning=learning, weight_bound=1e3,
                               **options)
        ctrl, stamps, tick, (poses, cmds) = run_lap(cfg, traj, pose0, learn_barrier)
        w = tuple(ctrl.critic.w)
        executed.append(ctrl.stats.cost)
        game.append(game_cost(cfg, traj, poses, cmds, ws))
        stamps_all.append(stamps)
        ticks[0].extend(tick[0])
        ticks[1].extend(tick[1])
    return executed, game, np.array(w), stamps_all, ticks


def zeno(stamps_per_lap) -> tuple[float, int, int]:
    """(min inter-event time [s], one-tick intervals, intervals) over all laps."""
    gaps = np.concatenate([np.diff(s) for s in stamps_per_lap if len(s) > 1])
    return float(gaps.min()), int(np.sum(gaps < 1.5 * DT)), int(gaps.size)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--short', action='store_true',
                        help='2 episodes of 15 s and 2 laps (what the test runs)')
    args = parser.parse_args(argv)
    episodes, episode_time, n_laps = (2, 15.0, 2) if args.short else (5, 30.0, 5)
    base = ControllerConfig()
    ws = w_star(base)
    print(f'W* (game Riccati, alpha = {base.alpha}, circle v_d = {V_D}, w_d = '
          f'{V_D / RADIUS:.2f}): {np.round(ws, 3).tolist()}')

    print('\n1. weight error |W - W*|/|W*| per episode, linearised error dynamics')
    conv = weight_convergence(episodes, episode_time)
    for init, errs in conv.items():
        print(f'   value iteration from {init} W*{" with probing" if init == 0 else ""}: '
              + ' '.join(f'{100 * e:.2f}%' for e in errs))
    if not args.short:
        for law in ('paper', 'energy'):
            with np.errstate(all='ignore'):
                other = weight_convergence(episodes, episode_time, law=law)
            for init, errs in other.items():
                print(f'   {law} law (28)-(29) from {init} W*: '
                      + ' '.join(f'{100 * e:.1f}%' if math.isfinite(e) else 'diverged'
                                 for e in errs))
    weight_error = max(errs[-1] for errs in conv.values())

    print(f'\n2. {n_laps} laps of the circle, quadratic cost (no barrier), start 5 cm / '
          '0.05 rad off')
    opts = dict(use_barrier=False)
    on_x, on_g, w_on, stamps, ticks = laps(n_laps, 0.2 * ws, True, **opts)
    off_x, off_g, _, _, _ = laps(n_laps, 0.2 * ws, False, **opts)
    star_x, star_g, _, star_stamps, star_ticks = laps(1, ws, False, **opts)
    lap_error = float(np.linalg.norm(w_on - ws) / np.linalg.norm(ws))
    print('   executed cost   learning on from 0.2 W*: '
          + ' '.join(f'{c:.5f}' for c in on_x))
    print('                   learning off, 0.2 W*:    '
          + ' '.join(f'{c:.5f}' for c in off_x))
    print(f'                   W* from the start: {star_x[0]:.5f}')
    print('   game-consistent learning on from 0.2 W*: '
          + ' '.join(f'{c:.5f}' for c in on_g))
    print('                   learning off, 0.2 W*:    '
          + ' '.join(f'{c:.5f}' for c in off_g))
    print(f'                   W* from the start: {star_g[0]:.5f}')
    print(f'   weight error after the laps (unicycle, tanh policy): {100 * lap_error:.1f}%')

    if not args.short:
        print(f'\n3. with the lane barrier (default), {n_laps} laps, same start')
        x, _, w_end, _, _ = laps(n_laps, 0.2 * ws, True)
        print('   learning on from 0.2 W*: ' + ' '.join(f'{c:.5f}' for c in x)
              + f' (weight error {100 * np.linalg.norm(w_end - ws) / np.linalg.norm(ws):.1f}%)')
        print(f'   learning off, 0.2 W*: {laps(1, 0.2 * ws, False)[0][0]:.5f}; W* from the '
              f'start: {laps(1, ws, False)[0][0]:.5f}')
        print('   why learning is off by default (learning on from 0.2 W*, weight_bound 1e3):')
        for label, kw in (('B and B_bound in the residual (paper)', dict(learn_barrier=True)),
                          ('0.3 m / 0.3 rad start, no barrier',
                           dict(use_barrier=False, lateral=0.3, heading=0.3)),
                          ('0.3 m / 0.3 rad start, barrier', dict(lateral=0.3, heading=0.3))):
            x, _, w_end, _, _ = laps(2, 0.2 * ws, True, **kw)
            print(f'   {label}: executed cost {x[0]:.4f} {x[1]:.4f}, weight error '
                  f'{100 * np.linalg.norm(w_end - ws) / np.linalg.norm(ws):.0f}%')
        print('   default configuration (LQR initial weights, guard weight_bound 1.0), one lap:')
        traj = arc_reference(V_D, RADIUS, LAP)
        for lateral in (0.05, 0.3):
            runs = [run_lap(ControllerConfig(learning=learning), traj,
                            offset_start(traj, lateral, lateral))[0]
                    for learning in (True, False)]
            print(f'   start {lateral} m / {lateral} rad: executed cost learning on '
                  f'{runs[0].stats.cost:.5f}, off {runs[1].stats.cost:.5f} (guard projections '
                  f'{runs[0].learning_stats.projections}, largest |W - W0| '
                  f'{runs[0].learning_stats.max_drift:.2f})')

    print('\n4. per tick of EtcController.step [us, median] and Zeno figures')
    for label, (between, at), st in (('learning on', ticks, stamps),
                                     ('learning off', star_ticks, star_stamps)):
        mn, one, total = zeno(st)
        print(f'   {label}: between events {1e6 * np.median(between):.1f}, at events '
              f'{1e6 * np.median(at):.1f} (max {1e6 * np.max(at):.0f}); '
              f'min_inter_event_time {mn:.3f} s, one-tick intervals {one} of {total}')

    print(f'\nlearning: weight error vs Riccati {100 * weight_error:.2f}%; lap costs '
          + ' '.join(f'{c:.5f}' for c in on_x)
          + f'; W*-initialised lap cost {star_x[0]:.5f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
