"""The adaptive critic ``V = W^T Phi + B_bound`` of eq. (26), its basis and initial weights.

Basis (docs/paper_readings.md): the activation map Phi of (26) is built from the tracking error
in the reference frame, ``eps = [R(theta'_d)^T (p - p'_d); e_theta] = [a, b, c]`` (along-track,
cross-track, heading; see ``tracking.py``). It is rotation invariant, has ``Phi(0) = 0`` and
is small:

- ``'quadratic'`` (default): the 6 quadratic monomials ``[a^2, ab, ac, b^2, bc, c^2]``, so
  ``W^T Phi = eps^T P eps`` for a symmetric P;
- ``'quartic'``: those 6 plus ``[a^4, b^4, c^4]`` (9 terms).

Initial weights: adaptive dynamic programming needs an admissible (stabilising) initial
policy, and zero weights give no feedback at all (feed-forward only). The default maps the
LQR of the linearised reference-frame error dynamics onto the quadratic terms::

    a' = v_mm + w_d b,   b' = v_d c - w_d a,   c' = w_mm
    A = [[0, w_d, 0], [-w_d, 0, v_d], [0, 0, 0]],  B = [[1, 0], [0, 0], [0, 1]]

with the running cost's Q and R: for small errors (22) is then exactly the LQR feedback
``u_mm = -R^-1 B^T P eps`` (``tanh`` is linear near 0 and ``grad V = 2 P eps``).
"""

from __future__ import annotations

import json
import math
import os
from typing import Callable, Sequence

import numpy as np
import numpy.typing as npt
import scipy.linalg

from wmr_etc_controller.barrier import LaneBarrier
from wmr_etc_controller.policy import game_riccati

FloatArray = npt.NDArray[np.float64]

#: Basis names accepted by :class:`Basis`.
BASES = ('quadratic', 'quartic')


def _phi_quadratic(a: float, b: float, c: float) -> list[float]:
    return [a * a, a * b, a * c, b * b, b * c, c * c]


def _grad_quadratic(w: Sequence[float], a: float, b: float,
                    c: float) -> tuple[float, float, float]:
    return (2.0 * w[0] * a + w[1] * b + w[2] * c,
            w[1] * a + 2.0 * w[3] * b + w[4] * c,
            w[2] * a + w[4] * b + 2.0 * w[5] * c)


def _phi_quartic(a: float, b: float, c: float) -> list[float]:
    a2, b2, c2 = a * a, b * b, c * c
    return [a2, a * b, a * c, b2, b * c, c2, a2 * a2, b2 * b2, c2 * c2]


def _grad_quartic(w: Sequence[float], a: float, b: float,
                  c: float) -> tuple[float, float, float]:
    ga, gb, gc = _grad_quadratic(w, a, b, c)
    return (ga + 4.0 * w[6] * a * a * a, gb + 4.0 * w[7] * b * b * b,
            gc + 4.0 * w[8] * c * c * c)


_LABELS = {
    'quadratic': ('a^2', 'a*b', 'a*c', 'b^2', 'b*c', 'c^2'),
    'quartic': ('a^2', 'a*b', 'a*c', 'b^2', 'b*c', 'c^2', 'a^4', 'b^4', 'c^4'),
}
_FUNCS: dict[str, tuple[Callable[..., list[float]], Callable[..., tuple[float, float, float]]]]
_FUNCS = {'quadratic': (_phi_quadratic, _grad_quadratic),
          'quartic': (_phi_quartic, _grad_quartic)}


class Basis:
    """Critic activation map Phi of eq. (26) on the reference-frame error ``eps = [a, b, c]``.

    Parameters
    ----------
    name : str
        One of :data:`BASES`.
    """

    def __init__(self, name: str = 'quadratic') -> None:
        if name not in _FUNCS:
            raise ValueError(f'basis must be one of {BASES}, got {name!r}')
        self.name = name
        self.labels: tuple[str, ...] = _LABELS[name]
        self.size = len(self.labels)
        self.phi_scalar, self.grad_value_scalar = _FUNCS[name]

    def __repr__(self) -> str:
        return f'Basis({self.name!r})'

    def phi(self, eps: npt.ArrayLike) -> FloatArray:
        """``Phi(eps)`` of eq. (26), shape (l_N,); ``Phi(0) = 0``."""
        a, b, c = (float(v) for v in np.asarray(eps, dtype=float).reshape(3))
        return np.array(self.phi_scalar(a, b, c))

    def jacobian(self, eps: npt.ArrayLike) -> FloatArray:
        """``d Phi / d eps``, shape (l_N, 3) (row j is the gradient of ``Phi_j``)."""
        a, b, c = (float(v) for v in np.asarray(eps, dtype=float).reshape(3))
        jac = np.empty((self.size, 3))
        for j in range(self.size):
            unit = [0.0] * self.size
            unit[j] = 1.0
            jac[j] = self.grad_value_scalar(unit, a, b, c)
        return jac

    def jacobian_batch(self, eps: npt.ArrayLike) -> FloatArray:
        """``d Phi / d eps`` at N points at once, shape (N, l_N, 3) (the learner's event work).

        Parameters
        ----------
        eps : array_like, shape (N, 3)
            Reference-frame errors ``(a, b, c)``.
        """
        eps = np.asarray(eps, dtype=float).reshape(-1, 3)
        a, b, c = eps[:, 0], eps[:, 1], eps[:, 2]
        jac = np.zeros((eps.shape[0], self.size, 3))
        jac[:, 0, 0] = 2.0 * a
        jac[:, 1, 0], jac[:, 1, 1] = b, a
        jac[:, 2, 0], jac[:, 2, 2] = c, a
        jac[:, 3, 1] = 2.0 * b
        jac[:, 4, 1], jac[:, 4, 2] = c, b
        jac[:, 5, 2] = 2.0 * c
        if self.name == 'quartic':
            jac[:, 6, 0] = 4.0 * a ** 3
            jac[:, 7, 1] = 4.0 * b ** 3
            jac[:, 8, 2] = 4.0 * c ** 3
        return jac

    def quadratic_form(self, weights: npt.ArrayLike) -> FloatArray:
        """Return the symmetric P (3, 3) with ``eps^T P eps`` = the quadratic part of W^T Phi."""
        w = np.asarray(weights, dtype=float).ravel()
        return np.array([[w[0], 0.5 * w[1], 0.5 * w[2]], [0.5 * w[1], w[3], 0.5 * w[4]],
                         [0.5 * w[2], 0.5 * w[4], w[5]]])

    def weights_from_quadratic_form(self, p: npt.ArrayLike) -> FloatArray:
        """Weights W with ``W^T Phi(eps) = eps^T P eps`` (higher-order terms zero)."""
        pm = np.asarray(p, dtype=float)
        if pm.shape != (3, 3):
            raise ValueError(f'P must have shape (3, 3), got {pm.shape}')
        pm = 0.5 * (pm + pm.T)
        w = np.zeros(self.size)
        w[:6] = [pm[0, 0], 2.0 * pm[0, 1], 2.0 * pm[0, 2], pm[1, 1], 2.0 * pm[1, 2], pm[2, 2]]
        return w


def linearised_error_dynamics(v_d: float, w_d: float) -> tuple[FloatArray, FloatArray]:
    """Return ``(A, B)`` of the reference-frame error dynamics linearised at the origin.

    At ``eps = 0``, ``u_mm = 0``: ``a' = v_mm + w_d b``, ``b' = v_d c - w_d a``,
    ``c' = w_mm`` (eq. 3 with ``u = u_steady + u_mm``, eq. 4-5, in the frame of zeta'_d).
    """
    a_mat = np.array([[0.0, w_d, 0.0], [-w_d, 0.0, v_d], [0.0, 0.0, 0.0]])
    b_mat = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    return a_mat, b_mat


def lqr(v_d: float, w_d: float, q: Sequence[float],
        r: Sequence[float]) -> tuple[FloatArray, FloatArray]:
    """LQR of :func:`linearised_error_dynamics` with ``Q = diag(q)``, ``R = diag(r)``.

    Solves ``A^T P + P A - P B R^-1 B^T P + Q = 0`` (continuous algebraic Riccati equation).

    Parameters
    ----------
    v_d, w_d : float
        Nominal reference speed [m/s] and turn rate [rad/s]; not both zero (the lateral
        error is uncontrollable at rest).
    q : sequence of 3 floats
        Diagonal of Q (along-track [1/m^2], cross-track [1/m^2], heading [1/rad^2]), positive.
    r : sequence of 2 floats
        Diagonal of R, positive.

    Returns
    -------
    P : ndarray, shape (3, 3)
    K : ndarray, shape (2, 3)
        ``u_mm = -K eps`` with ``K = R^-1 B^T P``.
    """
    q_diag = np.asarray(q, dtype=float).reshape(3)
    r_diag = np.asarray(r, dtype=float).reshape(2)
    if not (np.all(q_diag > 0) and np.all(r_diag > 0)):
        raise ValueError(f'LQR needs positive Q and R diagonals, got Q={q_diag}, R={r_diag}')
    if math.hypot(v_d, w_d) < 1e-6:
        raise ValueError(f'LQR: the reference must move (v_d={v_d}, w_d={w_d}); the lateral '
                         'error is uncontrollable at rest')
    a_mat, b_mat = linearised_error_dynamics(v_d, w_d)
    p = scipy.linalg.solve_continuous_are(a_mat, b_mat, np.diag(q_diag), np.diag(r_diag))
    p = 0.5 * (p + p.T)
    return p, (b_mat.T @ p) / r_diag[:, None]


def lqr_weights(basis: Basis, v_d: float, w_d: float, q: Sequence[float],
                r: Sequence[float]) -> FloatArray:
    """Return initial critic weights of eq. (26): the LQR value ``eps^T P eps`` on ``basis``."""
    p, _ = lqr(v_d, w_d, q, r)
    return basis.weights_from_quadratic_form(p)


def game_weights(basis: Basis, v_d: float, w_d: float, q: Sequence[float],
                 r: Sequence[float], alpha: float) -> FloatArray:
    """Critic weights W* of the game value ``eps^T P eps`` (docs/game_formulation.md).

    P solves the game Riccati equation ``Q + A^T P + P A - P B (R^-1 - alpha^-2 I) B^T P = 0``
    of :func:`linearised_error_dynamics` (:func:`wmr_etc_controller.policy.game_riccati`):
    the value the critic converges to where the linearisation holds.
    """
    if math.hypot(v_d, w_d) < 1e-6:
        raise ValueError(f'game weights: the reference must move (v_d={v_d}, w_d={w_d}); the '
                         'lateral error is uncontrollable at rest')
    a_mat, b_mat = linearised_error_dynamics(v_d, w_d)
    return basis.weights_from_quadratic_form(game_riccati(a_mat, b_mat, q, r, alpha))


def load_weights(path: str, size: int) -> FloatArray:
    """Read ``size`` critic weights from a file.

    ``.npy`` (numpy), ``.json`` (a list, or an object with a ``weights`` list), ``.yaml`` /
    ``.yml`` (the same), anything else: numbers separated by white space or commas.
    """
    if not os.path.isfile(path):
        raise ValueError(f'initial weights file {path!r} does not exist')
    ext = os.path.splitext(path)[1].lower()
    try:
        if ext == '.npy':
            data = np.load(path)
        elif ext in ('.json', '.yaml', '.yml'):
            with open(path, encoding='utf-8') as stream:
                if ext == '.json':
                    obj = json.load(stream)
                else:
                    import yaml
                    obj = yaml.safe_load(stream)
            if isinstance(obj, dict):
                obj = obj.get('weights')
            data = np.asarray(obj, dtype=float)
        else:
            with open(path, encoding='utf-8') as stream:
                text = stream.read().replace(',', ' ')
            data = np.array([float(tok) for tok in text.split()])
    except (OSError, TypeError, ValueError) as exc:
        raise ValueError(f'cannot read initial weights from {path!r}: {exc}') from None
    data = np.asarray(data, dtype=float).ravel()
    if data.size != size:
        raise ValueError(f'initial weights file {path!r} holds {data.size} weights, the basis '
                         f'needs {size}')
    if not np.all(np.isfinite(data)):
        raise ValueError(f'initial weights file {path!r} contains NaN or infinite values')
    return data


class Critic:
    """The value function approximation ``V(z) = W^T Phi(z) + B_bound(z)`` of eq. (26).

    Parameters
    ----------
    basis : Basis
    weights : array_like, shape (l_N,)
        Initial weights W0 (kept as :attr:`initial_weights`; :attr:`weights` adapts).
    barrier : LaneBarrier or None
        The lane barrier whose B_bound is added; None removes it (no lane keeping).
    """

    def __init__(self, basis: Basis, weights: npt.ArrayLike,
                 barrier: LaneBarrier | None) -> None:
        w = np.asarray(weights, dtype=float).ravel()
        if w.size != basis.size:
            raise ValueError(f'critic weights: basis {basis.name!r} needs {basis.size}, '
                             f'got {w.size}')
        if not np.all(np.isfinite(w)):
            raise ValueError('critic weights contain NaN or infinite values')
        self.basis = basis
        self.barrier = barrier
        self.initial_weights = w.copy()
        # Plain list: the per-tick path indexes it with floats (numpy scalars are slower).
        self.w: list[float] = [float(x) for x in w]

    @property
    def weights(self) -> FloatArray:
        """Current weights W, shape (l_N,)."""
        return np.array(self.w)

    @weights.setter
    def weights(self, value: npt.ArrayLike) -> None:
        w = np.asarray(value, dtype=float).ravel()
        if w.size != self.basis.size:
            raise ValueError(f'critic weights need size {self.basis.size}, got {w.size}')
        self.w = [float(x) for x in w]

    def weight_drift(self) -> float:
        """``|W - W0|`` (Euclidean)."""
        return math.sqrt(sum((w - w0) ** 2 for w, w0 in zip(self.w, self.initial_weights)))

    # -- scalar per-tick path on eps = (a, b, c) --------------------------------------------

    def value_eps(self, a: float, b: float, c: float) -> float:
        """``V = W^T Phi(eps) + B_bound`` of eq. (26) at ``eps = (a, b, c)``."""
        v = sum(w * p for w, p in zip(self.w, self.basis.phi_scalar(a, b, c)))
        if self.barrier is not None:
            v += self.barrier.bound(self.barrier.h_cbf(b))
        return v

    def grad_eps(self, a: float, b: float, c: float) -> tuple[float, float, float]:
        """``dV/d eps`` of eq. (26) at ``eps = (a, b, c)``, barrier included."""
        ga, gb, gc = self.basis.grad_value_scalar(self.w, a, b, c)
        if self.barrier is not None:
            gb += self.barrier.lateral_slope(b)
        return ga, gb, gc

    def control_gradient(self, a: float, b: float, c: float) -> tuple[float, float]:
        """``G^T(z) grad V(z)`` of eq. (22)-(25) at ``eps = (a, b, c)``.

        ``G = [g(zeta); 0]`` (eq. 5) and ``R(theta'_d)^T [cos theta, sin theta] =
        [cos c, sin c]``, so ``G^T grad V = [cos(c) dV/da + sin(c) dV/db, dV/dc]``.
        """
        ga, gb, gc = self.grad_eps(a, b, c)
        return math.cos(c) * ga + math.sin(c) * gb, gc

    # -- functions of the augmented state z = [e; zeta_d] (eq. 5) --------------------------

    @staticmethod
    def eps_of_z(z: npt.ArrayLike) -> tuple[float, float, float]:
        """Reference-frame error ``eps`` from ``z = [e; zeta'_d]`` (heading wrapped)."""
        z = np.asarray(z, dtype=float).reshape(6)
        th_d = float(z[5])
        co, si = math.cos(th_d), math.sin(th_d)
        ex, ey = float(z[0]), float(z[1])
        e_th = math.pi - (math.pi - float(z[2])) % (2.0 * math.pi)
        return co * ex + si * ey, co * ey - si * ex, e_th

    def value(self, z: npt.ArrayLike) -> float:
        """``V(z)`` of eq. (26) for the augmented state ``z`` (shape (6,))."""
        return self.value_eps(*self.eps_of_z(z))

    def gradient(self, z: npt.ArrayLike) -> FloatArray:
        """``grad V(z)`` of eq. (26) with respect to ``z = [e; zeta'_d]``, shape (6,).

        Through ``eps(e, theta_d)``: ``d eps_xy/d e_xy = R(theta_d)^T``, ``d eps_theta/d
        e_theta = 1``, ``d (a, b)/d theta_d = (b, -a)``; x_d and y_d do not enter.
        """
        a, b, c = self.eps_of_z(z)
        ga, gb, gc = self.grad_eps(a, b, c)
        th_d = float(np.asarray(z, dtype=float)[5])
        co, si = math.cos(th_d), math.sin(th_d)
        return np.array([co * ga - si * gb, si * ga + co * gb, gc, 0.0, 0.0, ga * b - gb * a])
