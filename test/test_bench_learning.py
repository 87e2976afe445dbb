"""The short version of test/bench/bench_learning.py (issue 13): the critic learns W*.

W* is the solution of the game Riccati equation (independent: scipy's CARE solver on the
linearised error dynamics), not anything the learner computes.
"""

import importlib.util
import math
import pathlib
import re

import numpy as np

BENCH = pathlib.Path(__file__).resolve().parent / 'bench' / 'bench_learning.py'
LAST_LINE = re.compile(r'^learning: weight error vs Riccati ([0-9.]+)%; lap costs ([0-9. ]+); '
                       r'W\*-initialised lap cost ([0-9.]+)$')


def _bench():
    spec = importlib.util.spec_from_file_location('bench_learning', BENCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_short_benchmark_weights_converge_and_lap_cost_reaches_the_riccati_cost(capsys):
    bench = _bench()
    assert bench.main(['--short']) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    match = LAST_LINE.match(lines[-1])
    assert match, f'last line not in the agreed form: {lines[-1]!r}'
    error = float(match.group(1))
    costs = [float(c) for c in match.group(2).split()]
    c0 = float(match.group(3))
    assert error <= 10.0, f'weight error {error}% vs the game Riccati solution'
    assert len(costs) == 2
    assert costs[-1] < costs[0], f'lap cost did not fall: {costs}'
    assert abs(costs[-1] - c0) <= 0.05 * c0, f'last lap {costs[-1]} vs W* lap {c0}'
    assert any('min_inter_event_time' in line for line in lines)


def test_learning_beats_learning_off_on_the_cost_the_game_optimises():
    # The state weight Q + alpha^-2 P* B B^T P* is the one for which the game's policy is
    # LQR-optimal; with learning off from 0.2 W* every lap costs the same, and more.
    bench = _bench()
    ws = bench.w_star(bench.ControllerConfig())
    _, on, w_end, stamps, _ = bench.laps(2, 0.2 * ws, True, use_barrier=False)
    _, off, _, _, _ = bench.laps(1, 0.2 * ws, False, use_barrier=False)
    _, star, _, _, _ = bench.laps(1, ws, False, use_barrier=False)
    assert on[1] < on[0] and on[1] < off[0]
    assert abs(on[1] - star[0]) <= 0.05 * star[0], (on, star)
    assert np.linalg.norm(w_end - ws) / np.linalg.norm(ws) < 0.3
    min_gap, one_tick, total = bench.zeno(stamps)
    assert min_gap >= bench.DT * (1 - 1e-6) and total > 10 and math.isfinite(min_gap)
    assert 0 <= one_tick <= total
