"""The short version of test/bench/bench_learning.py (issues 13, 26): the critic learns W*.

W* is the solution of the game Riccati equation (independent: scipy's CARE solver on the
linearised error dynamics), not anything the learner computes.
"""

import importlib.util
import math
import pathlib
import re

import numpy as np
import scipy.linalg

BENCH = pathlib.Path(__file__).resolve().parent / 'bench' / 'bench_learning.py'
LEARNING_LINE = re.compile(r'^learning: weight error vs Riccati ([0-9.]+)%; lap costs '
                           r'([0-9. ]+); W\*-initialised lap cost ([0-9.]+)$')
ROBUSTNESS_LINE = re.compile(r'^learning robustness: starts (\d+), worst lap-cost ratio on/off '
                             r'([0-9.]+), diverged (\d+)$')


def _bench():
    spec = importlib.util.spec_from_file_location('bench_learning', BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _care_w_star(bench):
    cfg = bench.ControllerConfig()
    a, b = bench.linearised_error_dynamics(bench.V_D, bench.V_D / bench.RADIUS)
    r_gamma = np.linalg.inv(np.diag(1.0 / np.array(cfg.R)) - np.eye(2) / cfg.alpha ** 2)
    p = scipy.linalg.solve_continuous_are(a, b, np.diag(cfg.Q), r_gamma)
    return bench.Basis('quadratic').weights_from_quadratic_form(p)


def test_short_benchmark_learns_w_star_from_zero_and_never_costs_more_than_off(capsys):
    bench = _bench()
    assert np.allclose(bench.w_star(bench.ControllerConfig()), _care_w_star(bench))
    assert bench.main(['--short']) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    learning, robust = LEARNING_LINE.match(lines[-2]), ROBUSTNESS_LINE.match(lines[-1])
    assert learning, f'line not in the agreed form: {lines[-2]!r}'
    assert robust, f'line not in the agreed form: {lines[-1]!r}'
    error = float(learning.group(1))
    costs = [float(c) for c in learning.group(2).split()]
    c0 = float(learning.group(3))
    # From W = 0 with probing: within 5 % of W* (issue 26), here after 2 laps.
    assert error <= 5.0, f'weight error {error}% vs the game Riccati solution'
    assert len(costs) == 2 and costs[-1] < costs[0], costs
    assert costs[-1] <= 1.1 * c0, f'last lap {costs[-1]} vs W* lap {c0}'
    starts, ratio, diverged = int(robust.group(1)), float(robust.group(2)), int(robust.group(3))
    assert starts == 4 and diverged == 0
    assert ratio <= 1.05, f'a lap with learning cost {ratio} times the lap without'
    assert any('min_inter_event_time' in line for line in lines)


def test_learning_beats_learning_off_on_the_cost_the_game_optimises():
    # The state weight Q + alpha^-2 P* B B^T P* is the one for which the game's policy is
    # LQR-optimal; with learning off from 0.2 W* every lap costs the same, and more.
    bench = _bench()
    ws = _care_w_star(bench)
    _, on, w_end, stamps, _, _ = bench.laps(2, 0.2 * ws, True, use_barrier=False)
    _, off, _, _, _, _ = bench.laps(1, 0.2 * ws, False, use_barrier=False)
    _, star, _, _, _, _ = bench.laps(1, ws, False, use_barrier=False)
    assert on[1] < on[0] and on[1] < off[0]
    assert abs(on[1] - star[0]) <= 0.05 * star[0], (on, star)
    assert np.linalg.norm(w_end - ws) / np.linalg.norm(ws) < 0.05
    min_gap, one_tick, total = bench.zeno(stamps)
    assert min_gap >= bench.DT * (1 - 1e-6) and total > 10 and math.isfinite(min_gap)
    assert 0 <= one_tick <= total
