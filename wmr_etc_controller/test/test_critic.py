"""Tests of the critic V = W^T Phi + B_bound of eq. (26), its basis and LQR initial weights."""

import json
import math

import numpy as np
import pytest

from wmr_etc_controller.barrier import LaneBarrier
from wmr_etc_controller.critic import (Basis, Critic, game_weights, linearised_error_dynamics,
                                       load_weights, lqr, lqr_weights)
from wmr_etc_controller.policy import saturated_policy
from wmr_etc_controller.tracking import augmented_state, reference_frame_error


def _fd_grad(f, z, h=1e-6):
    return np.array([(f(z + h * e) - f(z - h * e)) / (2 * h) for e in np.eye(z.size)])


@pytest.mark.parametrize('name', ['quadratic', 'quartic'])
def test_basis_vanishes_at_zero_and_jacobian_matches_fd(name):
    basis = Basis(name)
    assert np.all(basis.phi([0, 0, 0]) == 0.0)
    rng = np.random.default_rng(2)
    for _ in range(10):
        eps = rng.uniform(-1, 1, 3)
        jac = basis.jacobian(eps)
        fd = np.stack([_fd_grad(lambda x, j=j: basis.phi(x)[j], eps) for j in range(basis.size)])
        assert jac == pytest.approx(fd, rel=1e-6, abs=1e-8)


@pytest.mark.parametrize('name,barrier', [('quadratic', True), ('quartic', True),
                                          ('quadratic', False)])
def test_value_gradient_in_z_matches_finite_differences(name, barrier):
    basis = Basis(name)
    rng = np.random.default_rng(3)
    critic = Critic(basis, rng.normal(size=basis.size), LaneBarrier(0.4, 0.1, 0.1)
                    if barrier else None)
    for _ in range(20):
        zeta_d = rng.uniform(-3, 3, 3)
        eps = np.array([rng.uniform(-1, 1), rng.uniform(-0.35, 0.35), rng.uniform(-2, 2)])
        c, s = math.cos(zeta_d[2]), math.sin(zeta_d[2])
        p = zeta_d[:2] + eps[0] * np.array([c, s]) + eps[1] * np.array([-s, c])
        z = augmented_state([p[0], p[1], zeta_d[2] + eps[2]], zeta_d)
        assert critic.gradient(z) == pytest.approx(_fd_grad(critic.value, z), rel=1e-5,
                                                   abs=1e-6)


def test_control_gradient_is_g_transpose_grad_v():
    basis = Basis('quadratic')
    rng = np.random.default_rng(4)
    critic = Critic(basis, rng.normal(size=6), LaneBarrier())
    zeta, zeta_d = np.array([0.1, 0.25, 0.9]), np.array([0.0, 0.0, 0.5])
    z = augmented_state(zeta, zeta_d)
    g = np.array([[math.cos(zeta[2]), 0], [math.sin(zeta[2]), 0], [0, 1], [0, 0], [0, 0],
                  [0, 0]])
    eps = reference_frame_error(zeta, zeta_d)
    assert critic.control_gradient(*eps) == pytest.approx(g.T @ critic.gradient(z))


@pytest.mark.parametrize('v_d,w_d', [(0.5, 0.0), (0.5, 0.2), (-0.3, 0.1), (0.0, 0.5),
                                     (1.0, -1.0)])
def test_lqr_solves_the_riccati_equation(v_d, w_d):
    q, r = [1.0, 4.0, 1.0], [1.0, 0.5]
    p, k = lqr(v_d, w_d, q, r)
    a, b = linearised_error_dynamics(v_d, w_d)
    residual = a.T @ p + p @ a - p @ b @ np.diag(1 / np.array(r)) @ b.T @ p + np.diag(q)
    assert np.max(np.abs(residual)) < 1e-9
    assert np.all(np.linalg.eigvalsh(p) > 0)
    assert np.all(np.linalg.eigvals(a - b @ k).real < 0)


def test_lqr_rejects_a_reference_at_rest_and_bad_weights():
    with pytest.raises(ValueError, match='uncontrollable'):
        lqr(0.0, 0.0, [1, 1, 1], [1, 1])
    with pytest.raises(ValueError, match='positive'):
        lqr(0.5, 0.0, [1, 0, 1], [1, 1])


def test_lqr_weights_reproduce_the_quadratic_form_and_the_lqr_feedback():
    basis = Basis('quartic')
    q, r = [1.0, 4.0, 1.0], [1.0, 0.5]
    p, k = lqr(0.5, 0.1, q, r)
    w = lqr_weights(basis, 0.5, 0.1, q, r)
    critic = Critic(basis, w, None)
    rng = np.random.default_rng(5)
    for _ in range(5):
        eps = rng.uniform(-1, 1, 3)
        assert float(w @ basis.phi(eps)) == pytest.approx(float(eps @ p @ eps))
    # For small errors the saturated policy (22) is the LQR feedback u_mm = -K eps.
    eps = np.array([1e-7, -2e-7, 1.5e-7])
    u = saturated_policy(critic.control_gradient(*eps), [0.5, 1.5], r)
    assert u == pytest.approx(-k @ eps, rel=1e-5)


def test_load_weights_formats_and_errors(tmp_path):
    w = [1.0, 0.5, 0.0, 2.0, 0.1, 1.5]
    (tmp_path / 'w.txt').write_text('1.0, 0.5 0.0\n2.0 0.1 1.5\n')
    (tmp_path / 'w.json').write_text(json.dumps({'weights': w}))
    (tmp_path / 'w.yaml').write_text('weights: [1.0, 0.5, 0.0, 2.0, 0.1, 1.5]\n')
    np.save(tmp_path / 'w.npy', np.array(w))
    for name in ('w.txt', 'w.json', 'w.yaml', 'w.npy'):
        assert load_weights(str(tmp_path / name), 6) == pytest.approx(w)
    with pytest.raises(ValueError, match='needs 9'):
        load_weights(str(tmp_path / 'w.txt'), 9)
    with pytest.raises(ValueError, match='does not exist'):
        load_weights(str(tmp_path / 'missing.txt'), 6)
    (tmp_path / 'bad.txt').write_text('1 2 x')
    with pytest.raises(ValueError, match='cannot read'):
        load_weights(str(tmp_path / 'bad.txt'), 3)
    (tmp_path / 'nan.txt').write_text('1 nan 2')
    with pytest.raises(ValueError, match='NaN'):
        load_weights(str(tmp_path / 'nan.txt'), 3)


def test_critic_rejects_wrong_sizes_and_reports_drift():
    with pytest.raises(ValueError, match='needs 6'):
        Critic(Basis('quadratic'), np.zeros(5), None)
    with pytest.raises(ValueError, match='basis'):
        Basis('cubic')
    critic = Critic(Basis('quadratic'), np.ones(6), None)
    critic.weights = np.ones(6) + np.array([3, 4, 0, 0, 0, 0])
    assert critic.weight_drift() == pytest.approx(5.0)


@pytest.mark.parametrize('name', ['quadratic', 'quartic'])
def test_batch_jacobian_equals_the_pointwise_one(name):
    basis = Basis(name)
    eps = np.random.default_rng(6).uniform(-1, 1, (7, 3))
    batch = basis.jacobian_batch(eps)
    for k in range(7):
        assert batch[k] == pytest.approx(basis.jacobian(eps[k]))


def test_game_weights_are_the_game_riccati_value_and_exceed_the_lqr_value():
    basis = Basis('quadratic')
    q, r, alpha = [1.0, 4.0, 1.0], [1.0, 0.5], 1.3
    w = game_weights(basis, 0.5, 0.1, q, r, alpha)
    p = basis.quadratic_form(w)
    a, b = linearised_error_dynamics(0.5, 0.1)
    d = np.diag(1 / np.array(r)) - np.eye(2) / alpha ** 2
    assert np.max(np.abs(np.diag(q) + a.T @ p + p @ a - p @ b @ d @ b.T @ p)) < 1e-9
    # The adversary makes the value larger than the LQR value (which has no disturbance).
    p_lqr, _ = lqr(0.5, 0.1, q, r)
    assert np.all(np.linalg.eigvalsh(p - p_lqr) > 0)
    with pytest.raises(ValueError, match='alpha'):
        game_weights(basis, 0.5, 0.1, q, [1.0, 2.0], 1.2)
