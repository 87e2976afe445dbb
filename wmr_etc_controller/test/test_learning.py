"""Tests of the on-policy integral Bellman error (27) and the learning laws (28)-(29)."""

import math

import numpy as np
import pytest
import scipy.linalg

from wmr_common.unicycle import step_exact
from wmr_etc_controller.barrier import LaneBarrier
from wmr_etc_controller.critic import Basis, game_weights, linearised_error_dynamics
from wmr_etc_controller.learning import (EventLearner, input_cost_batch, ProbingSignal,
                                         running_cost_scalar, validate_learning_gains)
from wmr_etc_controller.learning_safeguards import linear_region, LyapunovSet
from wmr_etc_controller.linear_game import run_linear_learning
from wmr_etc_controller.policy import (hamiltonian, saturated_policy, TriggerRule,
                                       worst_case_sampling_error)
from wmr_etc_controller.tracking import input_cost

Q, R, ALPHA = (1.0, 4.0, 1.0), (1.0, 1.0), 1.2


@pytest.mark.parametrize('a1,a2,ok', [(0.5, 0.25, True), (0.999, 0.499, True),
                                      (1.0, 0.25, False), (0.0, 0.25, False),
                                      (0.5, 0.5, False), (0.5, 0.0, False),
                                      (math.nan, 0.1, False)])
def test_theorem1_gain_conditions(a1, a2, ok):
    if ok:
        validate_learning_gains(a1, a2)
    else:
        with pytest.raises(ValueError, match='alpha1' if not 0 < a1 < 1 or a1 != a1
                           else 'alpha2'):
            validate_learning_gains(a1, a2)


def test_running_cost_is_the_game_form():
    q, r = (1.0, 4.0, 2.0), (1.0, 0.5)
    value = running_cost_scalar(0.1, -0.2, 0.3, q, 0.05, -0.4, 0.5, 1.5, r, 0.7, 0.09, 1.2)
    expected = (0.01 + 4 * 0.04 + 2 * 0.09 + input_cost([0.05, -0.4], [0.5, 1.5], r) + 0.7
                - 1.2 ** 2 * 0.09)
    assert value == pytest.approx(expected)
    u = np.array([[0.05, -0.4], [0.49999, 1.4]])
    ub = np.array([[0.5, 1.5], [0.5, 1.5]])
    assert input_cost_batch(u, ub, np.array(r)) == pytest.approx(
        [input_cost(ui, bi, r) for ui, bi in zip(u, ub)])


def _linear_interval(x0, s, duration, dt, v_d=0.5, w_d=0.2):
    a, b = linearised_error_dynamics(v_d, w_d)
    big = np.zeros((5, 5))
    big[:3, :3], big[:3, 3:] = a, b
    phi = scipy.linalg.expm(big * dt)
    rows, x = [], np.array(x0, dtype=float)
    for i in range(int(round(duration / dt)) + 1):
        rows.append((i * dt, *x, x[1], x[2], 1.0, 1.0, *s))
        x = phi[:3, :3] @ x + phi[:3, 3:] @ np.asarray(s)
    return np.array(rows)


def test_residual_vanishes_at_the_game_solution_for_any_applied_input():
    basis = Basis('quadratic')
    w_star = game_weights(basis, 0.5, 0.2, Q, R, ALPHA)
    learner = EventLearner(basis, Q, R, ALPHA, 0.5, 0.25, w_star, 1e3, model='linear')
    rng = np.random.default_rng(0)
    for _ in range(5):
        rows = _linear_interval(rng.normal(scale=0.3, size=3), rng.normal(scale=0.3, size=2),
                                0.5, 1e-3)
        delta, n, _ = learner.residual(w_star, rows)
        assert abs(delta) < 1e-6 * max(1.0, float(np.abs(n).max()))
        # Elsewhere it does not vanish, and n is its gradient in W (envelope theorem).
        w = w_star * rng.uniform(0.2, 1.5, 6)
        delta, n, _ = learner.residual(w, rows)
        assert abs(delta) > 1e-5
        fd = [(learner.residual(w + 1e-6 * e, rows)[0]
               - learner.residual(w - 1e-6 * e, rows)[0]) / 2e-6 for e in np.eye(6)]
        assert n == pytest.approx(fd, rel=1e-5, abs=1e-9)


def test_unicycle_residual_is_the_integrated_hamiltonian_computed_with_the_model():
    # Model-free delta (measured Delta V, applied input) against int H with the drift F of
    # the error dynamics known: an independent computation on an exact unicycle roll-out.
    basis, bar = Basis('quadratic'), LaneBarrier(0.4, 0.1, 0.1)
    w = game_weights(basis, 0.6, 0.0, Q, R, ALPHA) * 0.7
    learner = EventLearner(basis, Q, R, ALPHA, 0.5, 0.25, w, 1e3, barrier=bar)
    v_d, dt = 0.6, 5e-4
    vbar, wbar = 0.4, 1.5
    pose = np.array([0.05, 0.12, -0.3])
    v, om = 0.75, 0.4                              # held, far from the policy
    rows, h_vals = [], []
    for i in range(int(0.6 / dt) + 1):
        t = i * dt
        a, b, c = pose[0] - v_d * t, pose[1], pose[2]
        rows.append((t, a, b, c, b, c, vbar, wbar, v - v_d, om))
        ga, gb, gc = basis.grad_value_scalar(list(w), a, b, c)
        gb += bar.lateral_slope(b)
        g = np.array([math.cos(c) * ga + math.sin(c) * gb, gc])
        u = saturated_policy(g, [vbar, wbar], R)
        e = worst_case_sampling_error(g, ALPHA)
        drift = ga * (v_d * math.cos(c) - v_d) + gb * v_d * math.sin(c)
        q_term = Q[0] * a * a + Q[1] * b * b + Q[2] * c * c
        h_vals.append(hamiltonian(q_term, u, e, drift, g, [vbar, wbar], R, ALPHA,
                                  bar.barrier_cost(bar.h_cbf(b))))
        pose = step_exact(pose, v, om, dt)
    delta, _, _ = learner.residual(w, np.array(rows))
    oracle = float(np.sum(0.5 * (np.array(h_vals[1:]) + np.array(h_vals[:-1])) * dt))
    assert abs(oracle) > 0.05
    assert delta == pytest.approx(oracle, rel=1e-4)


def _care_game(v_d, w_d):
    """W* from scipy's CARE with R_gamma = (R^-1 - alpha^-2 I)^-1: an independent oracle."""
    a, b = linearised_error_dynamics(v_d, w_d)
    r_gamma = np.linalg.inv(np.diag(1.0 / np.array(R)) - np.eye(2) / ALPHA ** 2)
    p = scipy.linalg.solve_continuous_are(a, b, np.diag(Q), r_gamma)
    return p, Basis('quadratic').weights_from_quadratic_form(p)


@pytest.mark.parametrize('init,probe,hold', [(0.2, False, 0.0), (0.0, True, 0.0),
                                             (0.2, False, 0.05), (0.0, True, 0.05)])
def test_value_iteration_converges_to_the_game_riccati_solution(init, probe, hold):
    # hold: the trigger's minimum inter-event time (issue 26 item 5). From W = 0 with a
    # 50 ms hold, value iteration without the stabilising set diverges (next test); with it,
    # it converges: the set is what makes the law safe.
    basis = Basis('quadratic')
    _, w_star = _care_game(0.5, 0.2)
    stable = LyapunovSet(basis, 0.5, 0.2, Q, R, ALPHA, 1e3)
    learner = EventLearner(basis, Q, R, ALPHA, 0.5, 0.25, init * w_star, 1e3, model='linear',
                           stable_set=stable)
    res = run_linear_learning(learner, init * w_star, 0.5, 0.2, Q, R, (0.0, 0.3, 0.3), 2,
                              15.0, 0.01, TriggerRule(min_inter_event_time=hold),
                              ProbingSignal(0.05, 0.1) if probe else None)
    err = np.linalg.norm(res.weights[-1] - w_star) / np.linalg.norm(w_star)
    assert err <= 0.02, f'weight error {err:.3f} from {init} W*'
    assert res.stats.updates > 10
    assert all(stable.contains(w) for w in res.weights)


def test_without_the_stabilising_set_value_iteration_from_zero_can_diverge():
    basis = Basis('quadratic')
    _, w_star = _care_game(0.5, 0.2)
    learner = EventLearner(basis, Q, R, ALPHA, 0.5, 0.25, 0 * w_star, 1e3, model='linear')
    with np.errstate(all='ignore'):
        res = run_linear_learning(learner, 0 * w_star, 0.5, 0.2, Q, R, (0.0, 0.3, 0.3), 2,
                                  15.0, 0.01, TriggerRule(min_inter_event_time=0.05),
                                  ProbingSignal(0.05, 0.1))
    assert not np.linalg.norm(res.weights[-1] - w_star) <= 0.5 * np.linalg.norm(w_star)


@pytest.mark.parametrize('v_d,w_d', [(0.5, 0.0), (0.5, 0.2), (0.2, -0.3), (1.0, 0.5)])
def test_lyapunov_set_is_convex_stabilising_and_its_retraction_lands_on_the_boundary(v_d, w_d):
    basis = Basis('quadratic')
    p_star, w_star = _care_game(v_d, w_d)
    stable = LyapunovSet(basis, v_d, w_d, Q, R, ALPHA, 20.0)
    assert stable.centre == pytest.approx(w_star, rel=1e-8, abs=1e-9)
    a_mat, _ = linearised_error_dynamics(v_d, w_d)
    rng = np.random.default_rng(1)
    inside = []
    for _ in range(40):
        w = list(w_star + rng.normal(scale=3.0, size=6))
        moved = stable.retract(w)
        assert stable.contains(w)
        # Oracle: the Lyapunov inequality checked by eigenvalues, and A_W Hurwitz.
        k = np.eye(3)[:, [0, 2]] @ np.diag(1 / np.array(R)) @ np.eye(3)[:, [0, 2]].T
        a_w = a_mat - k @ basis.quadratic_form(w)
        lyap = a_w.T @ p_star + p_star @ a_w + stable.margin * stable.m_star
        assert np.linalg.eigvalsh(lyap).max() <= 1e-8
        assert np.linalg.eigvals(a_w).real.max() < 0.0
        assert np.linalg.norm(np.array(w) - w_star) <= 20.0 + 1e-9
        if moved:    # on the boundary: 1 % further out along the same ray is outside
            assert not stable.contains(w_star + 1.01 * (np.array(w) - w_star))
        inside.append(np.array(w))
    for w1, w2 in zip(inside[::2], inside[1::2]):
        assert stable.contains(0.5 * (w1 + w2))            # convex
        w = list(w1)
        assert not stable.retract(w) and w == list(w1)     # points inside stay put


def test_linear_region_is_where_the_linearisation_is_within_the_tolerance():
    c_max, x_max = linear_region(0.05)
    assert math.cos(c_max) == pytest.approx(0.95)
    assert math.tanh(x_max) / x_max == pytest.approx(0.95)
    assert linear_region(0.0) == (math.inf, math.inf)
    with pytest.raises(ValueError, match='linearity_tolerance'):
        linear_region(0.5)


def test_samples_outside_the_region_are_not_learnt_from():
    basis = Basis('quadratic')
    _, w_star = _care_game(0.5, 0.0)
    learner = EventLearner(basis, Q, R, ALPHA, 0.5, 0.25, w_star, 1e3,
                           linearity_tolerance=0.05)
    c_max, _ = linear_region(0.05)
    # Ten ticks with a small error, three with a heading error beyond c_max, ten small.
    heads = [0.01] * 10 + [c_max + 0.1] * 3 + [0.01] * 10
    rows = [(0.01 * i, 0.001, 0.001, c, 0.001, c, 0.5, 1.5, 0.0, 0.0)
            for i, c in enumerate(heads)]
    learner.start(*rows[0])
    for row in rows[1:]:
        learner.sample(*row)
    w = list(w_star)
    learner.event(w)
    assert learner.stats.rejected_samples == 3
    # Two runs of ten ticks each (0.09 s), the bad stretch left out (rows thinned in memory).
    spans = [(m[0, 0], m[-1, 0]) for m in learner._memory]
    assert np.array(spans) == pytest.approx(np.array([(0.0, 0.09), (0.13, 0.22)]))
    assert all(np.all(np.abs(m[:, 3]) <= c_max) for m in learner._memory)


def test_the_monitor_rolls_back_when_the_bellman_residual_rises():
    basis = Basis('quadratic')
    _, w_star = _care_game(0.5, 0.2)
    # A tiny rate: the flow does not move W, so only the monitor does.
    learner = EventLearner(basis, Q, R, ALPHA, 1e-9, 0.25, w_star, 1e3, model='linear',
                           monitor_window=1.0)
    good = list(0.9 * w_star)
    w = list(good)
    t = 0.0

    def interval(w):
        nonlocal t
        rows = _linear_interval((0.05, 0.1, 0.1), (0.0, 0.0), 0.5, 0.01)
        rows[:, 0] += t
        t = rows[-1, 0] + 0.01
        learner.start(*rows[0])
        for row in rows[1:]:
            learner.sample(*row)
        learner.event(w)

    for _ in range(6):                  # three windows at 0.9 W*: accepted
        interval(w)
    assert learner.stats.rollbacks == 0 and w == pytest.approx(good)
    w[:] = list(0.3 * w_star)           # a bad update: the residual rises
    for _ in range(3):
        interval(w)
    assert learner.stats.rollbacks == 1
    assert w == pytest.approx(good)


def test_paper_law_jump_is_eq28_and_flow_is_the_exact_solution_of_eq29():
    basis = Basis('quadratic')
    w_star = game_weights(basis, 0.5, 0.2, Q, R, ALPHA)
    w0 = list(0.5 * w_star)
    for law in ('paper', 'energy'):
        learner = EventLearner(basis, Q, R, ALPHA, 0.8, 0.4, w0, 1e3, model='linear',
                               law=law)
        rows = _linear_interval((0.0, 0.3, 0.3), (0.1, -0.2), 0.3, 1e-3)
        w = list(w0)
        learner.start(*rows[0])
        for row in rows[1:]:
            learner.sample(*row)
        delta, n, _ = learner.residual(w, rows)
        learner.event(w)
        m = (1 + n @ n) ** 2 if law == 'paper' else 1e-6 + n @ n
        assert np.array(w) == pytest.approx(np.array(w0) - 0.4 * n * delta / m)   # (28)
        # The next event integrates (29) over the interval: a fine Euler integration of
        # W' = -alpha_1 n delta(W) / m with delta affine along n agrees.
        offset = delta - float(np.dot(w0, n))
        w_fine = np.array(w)
        for _ in range(20000):
            w_fine -= 1e-5 * 0.8 * n * (offset + w_fine @ n) / m
        learner._flow(w, 0.2)
        assert np.array(w) == pytest.approx(w_fine, rel=1e-6, abs=1e-9)


def test_weights_move_only_at_events_and_the_guard_bounds_them():
    basis = Basis('quadratic')
    w_star = game_weights(basis, 0.5, 0.2, Q, R, ALPHA)
    learner = EventLearner(basis, Q, R, ALPHA, 0.9, 0.45, 0.2 * w_star, 0.5, model='linear')
    w = list(0.2 * w_star)
    rows = _linear_interval((0.0, 0.3, 0.3), (0.0, 0.0), 1.0, 0.01)
    learner.start(*rows[0])
    for row in rows[1:]:
        learner.sample(*row)
        assert w == list(0.2 * w_star)           # deferred: nothing happens between events
    learner.event(w)
    assert learner.stats.event_samples == len(rows)
    assert np.linalg.norm(np.array(w) - 0.2 * w_star) <= 0.5 + 1e-12
    assert learner.stats.projections > 0 and learner.stats.max_drift == pytest.approx(0.5)


def test_no_update_without_an_interval():
    basis = Basis('quadratic')
    learner = EventLearner(basis, Q, R, ALPHA, 0.5, 0.25, np.ones(6), 1.0)
    w = [1.0] * 6
    assert learner.event(w) == 0.0
    learner.start(0.0, 0.1, 0.1, 0.1, 0.1, 0.1, 0.5, 1.5, 0.0, 0.0)
    learner.cancel()
    learner.sample(0.01, 0.1, 0.1, 0.1, 0.1, 0.1, 0.5, 1.5, 0.0, 0.0)
    assert learner.event(w) == 0.0 and w == [1.0] * 6 and learner.stats.skipped == 2
    with pytest.raises(ValueError, match='learning law'):
        EventLearner(basis, Q, R, ALPHA, 0.5, 0.25, np.ones(6), 1.0, law='sgd')


def test_probing_signal_is_bounded_and_off_by_default():
    assert ProbingSignal()(1.0) == (0.0, 0.0) and not ProbingSignal().enabled
    p = ProbingSignal(0.05, 0.1)
    vals = np.array([p(t) for t in np.linspace(0, 50, 2001)])
    assert np.all(np.abs(vals[:, 0]) <= 0.05) and np.all(np.abs(vals[:, 1]) <= 0.1)
    assert np.std(vals[:, 0]) > 0.01
    with pytest.raises(ValueError, match='amplitude_v'):
        ProbingSignal(-0.1, 0.0)
