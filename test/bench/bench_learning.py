"""Benchmark of critic learning (issues 13, 26) where the answer is known: the game Riccati value.

Run: ``.venv/bin/python test/bench/bench_learning.py [--short] [--starts N]``. In one run:

1. Weight convergence on the linearised error dynamics (``linear_game.run_linear_learning``,
   quadratic cost, reference v_d = 0.5 m/s, w_d = 0.2 rad/s, guarded trigger, 100 Hz): from
   0.2 W* and from 0 with probing, ``|W - W*| / |W*|`` after each 30 s episode (each from
   eps = (0, 0.3 m, 0.3 rad)), value iteration in the Lyapunov set (the default), and the
   paper's law (28)-(29) for comparison.
2. From W = 0 with probing (0.05 m/s, 0.1 rad/s): laps of a circle (radius 2.5 m at
   0.5 m/s, 31.4 s a lap) with the default controller (lane barrier, safety filter) and the
   exact unicycle (``run_lap``), every lap from the same start (5 cm left, 0.05 rad), the
   weights carried from lap to lap; the weight error after the laps and the lap costs
   (executed cost ``int eps^T Q eps + u_mm^T R u_mm + B dt``, ``ControllerStats.cost``),
   against a lap with W* from the start, the same probing and no learning (c0).
3. Robustness (``robustness``): ``--starts`` random starts (default 100, half on the circle,
   half on Fig. 1's straight reference, 20 s) with a lateral offset and a heading error
   uniform in [-0.3, 0.3] m / rad; for each, two laps with learning on from W* (weights
   carried) against the lap with learning off (W*, the default); the worst lap-cost ratio
   on/off, and how many runs diverged (a non-finite weight or cost, weights outside the
   Lyapunov set, or a lap cost above twice the one without learning).
4. Per event of ``EtcController.step`` with and without learning (microseconds, median and
   95th percentile over the robustness runs; between events both cost the same), the
   safeguards' counters, and the Zeno figures.

The last two lines read::

    learning: weight error vs Riccati X%; lap costs c1 c2 c3 c4 c5; W*-initialised lap cost c0
    learning robustness: starts N, worst lap-cost ratio on/off R, diverged D

(X and the lap costs of item 2). Figures depend on the machine; the default run takes a few
minutes on one core.
"""

from __future__ import annotations

import argparse
import math
import os
import time

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np  # noqa: E402

from wmr_bringup.closed_loop import arc_reference, line_reference, offset_start  # noqa: E402
from wmr_common.unicycle import step_exact  # noqa: E402
from wmr_etc_controller.config import ControllerConfig  # noqa: E402
from wmr_etc_controller.controller import EtcController  # noqa: E402
from wmr_etc_controller.critic import Basis, game_weights  # noqa: E402
from wmr_etc_controller.critic import linearised_error_dynamics  # noqa: E402
from wmr_etc_controller.learning import EventLearner, ProbingSignal  # noqa: E402
from wmr_etc_controller.learning_safeguards import LyapunovSet  # noqa: E402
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
        stable = (LyapunovSet(Basis('quadratic'), 0.5, 0.2, cfg.Q, cfg.R, cfg.alpha,
                              cfg.weight_bound) if law == 'value_iteration' else None)
        learner = EventLearner(Basis('quadratic'), cfg.Q, cfg.R, cfg.alpha, cfg.alpha1,
                               cfg.alpha2, init * ws, 1e3, model='linear', law=law,
                               stable_set=stable)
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
         learn_barrier: bool = False, traj=None, **options):
    """Lap costs (executed, game-consistent) with weights carried over; the last W; more.

    Every lap of ``traj`` (default: the circle) starts from the same offset pose, with the
    weights the last one ended with (``initial_weights``); the learner's Lyapunov set stays
    centred on the trajectory's W*. Returns ``(executed, game, w_last, stamps, ticks,
    controllers)``.
    """
    traj = arc_reference(V_D, RADIUS, LAP) if traj is None else traj
    pose0 = offset_start(traj, lateral, heading)
    w = tuple(float(x) for x in w_init)
    base = ControllerConfig()
    ws = w_star(base)
    executed, game, stamps_all, ticks, ctrls = [], [], [], ([], []), []
    for _ in range(n_laps):
        cfg = ControllerConfig(initial_weights=w, learning=learning, **options)
        ctrl, stamps, tick, (poses, cmds) = run_lap(cfg, traj, pose0, learn_barrier)
        w = tuple(ctrl.critic.w)
        executed.append(ctrl.stats.cost)
        game.append(game_cost(cfg, traj, poses, cmds, ws))
        stamps_all.append(stamps)
        ticks[0].extend(tick[0])
        ticks[1].extend(tick[1])
        ctrls.append(ctrl)
    return executed, game, np.array(w), stamps_all, ticks, ctrls


def zeno(stamps_per_lap) -> tuple[float, int, int]:
    """(min inter-event time [s], one-tick intervals, intervals) over all laps."""
    gaps = np.concatenate([np.diff(s) for s in stamps_per_lap if len(s) > 1])
    return float(gaps.min()), int(np.sum(gaps < 1.5 * DT)), int(gaps.size)


def robustness(starts: int, seed: int = 26):
    """Learning on (from W*, two laps, weights carried) against off, from random starts.

    Half the starts on the circle, half on Fig. 1's straight reference (0.5 m/s, 20 s);
    lateral offset and heading error uniform in [-0.3, 0.3] m / rad. Returns ``(ratios,
    diverged, event times on, event times off, learning stats)``: the lap-cost ratios
    on/off (two per start).
    """
    rng = np.random.default_rng(seed)
    references = (arc_reference(V_D, RADIUS, LAP), line_reference(V_D, 20.0))
    ratios, diverged, at_on, at_off, stats = [], 0, [], [], []
    for k in range(starts):
        traj = references[k % 2]
        lateral, heading = rng.uniform(-0.3, 0.3, 2)
        ws = EtcController(ControllerConfig()).initial_weights_for(traj)
        off, _, _, _, t_off, _ = laps(1, ws, False, lateral, heading, traj=traj)
        on, _, w_end, _, t_on, ctrls = laps(2, ws, True, lateral, heading, traj=traj)
        at_on.extend(t_on[1])
        at_off.extend(t_off[1])
        lap_ratios = [c / off[0] for c in on]
        ratios.extend(lap_ratios)
        stable = ctrls[-1].learner.stable_set
        if not (np.all(np.isfinite(w_end)) and all(math.isfinite(r) for r in lap_ratios)
                and stable.contains(w_end, 1e-6) and max(lap_ratios) <= 2.0):
            diverged += 1
        stats.extend(c.learning_stats for c in ctrls)
    return np.array(ratios), diverged, np.array(at_on), np.array(at_off), stats


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--short', action='store_true',
                        help='2 episodes of 15 s, 2 laps and 4 starts (what the test runs)')
    parser.add_argument('--starts', type=int, default=None,
                        help='random starts of the robustness test (default 100; 4 if --short)')
    args = parser.parse_args(argv)
    episodes, episode_time, n_laps = (2, 15.0, 2) if args.short else (5, 30.0, 5)
    starts = args.starts if args.starts is not None else (4 if args.short else 100)
    if starts < 2:
        parser.error(f'--starts must be at least 2, got {starts}')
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
        with np.errstate(all='ignore'):
            other = weight_convergence(episodes, episode_time, law='paper')
        for init, errs in other.items():
            print(f'   paper law (28)-(29) from {init} W*: '
                  + ' '.join(f'{100 * e:.1f}%' if math.isfinite(e) else 'diverged'
                             for e in errs))

    print(f'\n2. {n_laps} laps of the circle from W = 0 with probing, default controller '
          '(barrier, safety filter), start 5 cm / 0.05 rad off')
    probe = dict(probing_v=0.05, probing_omega=0.1)
    on_x, _, w_on, stamps, ticks, ctrls = laps(n_laps, 0.0 * ws, True, **probe)
    star_x, _, _, star_stamps, star_ticks, _ = laps(1, ws, False, **probe)
    lap_error = float(np.linalg.norm(w_on - ws) / np.linalg.norm(ws))
    errors = []
    w = np.zeros(6)
    for ctrl in ctrls:
        w = np.array(ctrl.critic.w)
        errors.append(float(np.linalg.norm(w - ws) / np.linalg.norm(ws)))
    print('   executed lap cost, learning on from 0: ' + ' '.join(f'{c:.5f}' for c in on_x))
    print(f'   W* from the start, learning off: {star_x[0]:.5f}')
    print('   weight error after each lap: ' + ' '.join(f'{100 * e:.2f}%' for e in errors))
    first = ctrls[0].learning_stats
    print(f'   safeguards, lap 1: retractions into the Lyapunov set {first.projections}, '
          f'samples outside the region {first.rejected_samples} of {first.event_samples}, '
          f'rollbacks {first.rollbacks}')

    print(f'\n3. robustness: {starts} random starts up to 0.3 m / 0.3 rad, circle and Fig. 1 '
          'line, two laps learning on from W* against learning off')
    ratios, diverged, at_on, at_off, stats = robustness(starts)
    print(f'   lap-cost ratio on/off: median {np.median(ratios):.4f}, best {ratios.min():.4f}, '
          f'worst {ratios.max():.4f}; laps worse than off by more than 1 %: '
          f'{int(np.sum(ratios > 1.01))} of {ratios.size}')
    print(f'   safeguards: retractions {sum(s.projections for s in stats)}, rollbacks '
          f'{sum(s.rollbacks for s in stats)}, samples outside the region '
          f'{sum(s.rejected_samples for s in stats)} of {sum(s.event_samples for s in stats)}')

    print('\n4. per tick of EtcController.step [us] and Zeno figures')
    extra = np.median(at_on) - np.median(at_off)
    print(f'   at events over the robustness runs: learning on median {1e6 * np.median(at_on):.0f}'
          f' (p95 {1e6 * np.percentile(at_on, 95):.0f}), off median '
          f'{1e6 * np.median(at_off):.0f} (p95 {1e6 * np.percentile(at_off, 95):.0f}); '
          f'learning adds {1e3 * extra:.2f} ms per event (median)')
    for label, (between, at), st in (('learning on (section 2)', ticks, stamps),
                                     ('learning off (section 2)', star_ticks, star_stamps)):
        mn, one, total = zeno(st)
        print(f'   {label}: between events {1e6 * np.median(between):.1f} (median); '
              f'min_inter_event_time {mn:.3f} s, one-tick intervals {one} of {total}')

    print(f'\nlearning: weight error vs Riccati {100 * lap_error:.2f}%; lap costs '
          + ' '.join(f'{c:.5f}' for c in on_x)
          + f'; W*-initialised lap cost {star_x[0]:.5f}')
    print(f'learning robustness: starts {starts}, worst lap-cost ratio on/off '
          f'{ratios.max():.4f}, diverged {diverged}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
