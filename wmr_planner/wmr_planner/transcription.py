"""Condensed single-shooting transcription of (7)-(10): roll-out, cost, rows of (9), derivatives.

- **Condensed single shooting**: the decision variables are the N piecewise-constant controls
  only (n = 2N). The states are the exact roll-out through the closed-form unicycle arc
  (``wmr_common.unicycle.rollout``), so (8) and (10) hold by construction and Lemma 1 is literal:
  the optimiser's nodes *are* the published roll-out (the reported gap is round-off).
- **Analytic derivatives** by forward sensitivities of the arc: with ``Delta_i`` the
  displacement on interval i, ``dp_k/dv_i = Delta_i / v_i`` and ``dp_k/domega_i =
  dDelta_i/domega_i + dt J (p_k - p_{i+1})`` for i < k (J the 90-degree rotation), which gives
  the gradient of (7) in O(N) by suffix sums (an adjoint) and each constraint row in O(N).
- **Gauss-Newton Hessian** of (7) in O(N^2) (a rank-3 product of suffix sums, see
  :meth:`ShootingTranscription.gauss_newton_hessian`) rather than as ``S^T S`` in O(N^3); the
  solver preconditions with it.
- **(9) between nodes**: on interval k the path is an arc; the smallest distance to obstacle j
  along it is found by safeguarded Newton steps on ``|q(tau) - o_j|^2`` (from the chord
  projection, with the two nodes as fall-backs), and ``g_kj = (min_tau |q(tau) - o_j|^2 -
  rho_j^2) / (2 rho_j) >= 0`` (metres near the boundary), ``rho_kj`` on interval k when (9) is
  relaxed at a start inside an inflated obstacle (:mod:`wmr_planner.problem`; otherwise
  ``rho_j`` on every interval). By the envelope theorem its gradient
  is the partial derivative at the minimiser. The smooth alternative ('samples') takes the
  midpoint and the end of each interval against an inflated radius that implies (9).
- **One roll-out per point**: :class:`Arcs` keeps the roll-out, the arc terms and the
  sensitivities of one iterate, shared by the cost, the rows and their derivatives.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import numpy.typing as npt

from wmr_common.unicycle import rollout, step_exact

from .errors import PlanningError
from .problem import PlanningProblem

FloatArray = npt.NDArray[np.float64]
IndexArray = npt.NDArray[np.intp]
BoolArray = npt.NDArray[np.bool_]
#: Rows of (9) and where they are taken: ``k, j, tau, q, g`` (:meth:`constraint_rows`).
ConstraintRows = tuple[IndexArray, IndexArray, FloatArray, FloatArray, FloatArray]

# Below this |omega tau| the arc coefficients use their Taylor series (as wmr_common does).
_SMALL_TURN = 1e-4


def arc_terms(phi: FloatArray, derivatives: bool = True) -> tuple[FloatArray, ...]:
    """Return ``A = sin(phi)/phi``, ``B = (1 - cos(phi))/phi``, their phi-derivatives, sin, cos.

    These are the coefficients of the exact arc of eq. (8) (``wmr_common.unicycle.step_exact``)
    and what its sensitivities need. With ``h = phi / 2`` and ``S = sin(h) / h`` (1 at 0),
    ``A = S cos(h)`` and ``B = S sin(h)``: no cancellation and no branch near phi = 0;
    the derivatives use their Taylor series there. Returns ``(A, B, A', B', sin(phi),
    cos(phi))``, or ``(A, B, sin(phi), cos(phi))`` without the derivatives.
    """
    phi = np.asarray(phi, dtype=float)
    h = 0.5 * phi
    sin_h, cos_h = np.sin(h), np.cos(h)
    sinc = np.divide(sin_h, h, out=np.ones_like(h), where=h != 0.0)
    a = sinc * cos_h
    b = sinc * sin_h
    sin = 2.0 * sin_h * cos_h
    cos = 1.0 - 2.0 * sin_h * sin_h
    if not derivatives:
        return a, b, sin, cos
    return (a, b) + arc_derivatives(phi, a, b, sin, cos) + (sin, cos)


def arc_derivatives(phi: FloatArray, a: FloatArray, b: FloatArray, sin: FloatArray,
                    cos: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``A'(phi) = (cos - A) / phi`` and ``B'(phi) = (sin - B) / phi`` (series near 0)."""
    small = np.abs(phi) < _SMALL_TURN
    if not small.any():
        return (cos - a) / phi, (sin - b) / phi
    s = np.where(small, 1.0, phi)
    p2 = phi * phi
    return (np.where(small, -phi / 3.0 + phi * p2 / 30.0, (cos - a) / s),
            np.where(small, 0.5 - p2 / 8.0 + p2 * p2 / 144.0, (sin - b) / s))


class Arcs:
    """The exact roll-out of controls ``u`` (eq. 8 from 10) and the arc terms it shares.

    One object per evaluation point: the states, ``cos``/``sin`` of the node headings and
    the sensitivities of every interval (computed when first needed: line-search points
    need the cost and rows only) are reused by the cost, its gradient, the rows of (9) and
    their Jacobian. The states equal ``wmr_common.unicycle.rollout`` to round-off.
    """

    def __init__(self, tr: 'ShootingTranscription', u: FloatArray) -> None:
        self.u = u
        self.v, self.w = u[:, 0], u[:, 1]
        self.dt = dt = tr.dt
        self.phi = self.w * dt
        states = np.empty((tr.N + 1, 3))
        states[0] = tr.state0
        states[1:, 2] = tr.state0[2] + np.cumsum(self.phi)
        self._terms = arc_terms(self.phi, derivatives=False)
        a, b = self._terms[:2]
        self.cos, self.sin = c, s = np.cos(states[:-1, 2]), np.sin(states[:-1, 2])
        dist = self.v * dt
        states[1:, 0] = states[0, 0] + np.cumsum(dist * (c * a - s * b))
        states[1:, 1] = states[0, 1] + np.cumsum(dist * (s * a + c * b))
        self.states = states
        self._sens: tuple[FloatArray, FloatArray] | None = None
        self._half: tuple[FloatArray, ...] | None = None
        self._cols: FloatArray | None = None

    def sensitivities(self) -> tuple[FloatArray, FloatArray]:
        """``dDelta_k/dv_k`` and ``dDelta_k/domega_k`` of every interval, (N, 2) each."""
        if self._sens is None:
            a, b = self._terms[:2]
            terms = (a, b) + arc_derivatives(self.phi, *self._terms)
            self._sens = displacement_sensitivities(self.cos, self.sin, self.v, self.phi,
                                                    self.dt, terms)
        return self._sens

    def half(self) -> tuple[FloatArray, FloatArray]:
        """Arc terms ``(A, B)`` at ``tau = dt / 2`` of every interval (the midpoint rows)."""
        if self._half is None:
            self._half = arc_terms(0.5 * self.phi, derivatives=False)
        return self._half[0], self._half[1]

    def columns(self) -> FloatArray:
        """``F`` (2, 2N): columns ``2i``, ``2i + 1`` are ``d_v,i``, ``d_w,i - dt J p_{i+1}``.

        For a point q after interval i, ``dq/du_i = F[:, col] + [0, dt J q]`` (see
        :meth:`ShootingTranscription.obstacle_jacobian`).
        """
        if self._cols is None:
            d_v, d_w = self.sensitivities()
            p_next = self.states[1:, :2]
            cols = np.empty((2, 2 * d_v.shape[0]))
            cols[:, 0::2] = d_v.T
            cols[0, 1::2] = d_w[:, 0] + self.dt * p_next[:, 1]
            cols[1, 1::2] = d_w[:, 1] - self.dt * p_next[:, 0]
            self._cols = cols
        return self._cols


class ShootingTranscription:
    """Condensed single-shooting transcription of (7)-(10) on the problem's grid.

    Decision variables: the controls ``u``, shape (N, 2), held on each interval; states are
    the exact roll-out from ``zeta(0)`` (eq. 8, 10). Cost (7) by the trapezoid rule for the
    state terms and exactly for the piecewise-constant control terms::

        J = sum_k c_k [w_p |p_k - p_dk|^2 + w_theta (theta_k - theta_dk)^2]
            + dt sum_k [w_v (v_k - v_dk)^2 + w_omega (omega_k - omega_dk)^2]
            + w_terminal |p_N - p_dN|^2

    with ``c_k = dt`` (``dt / 2`` at both ends); the terminal term (our extension of (7),
    :class:`~wmr_planner.problem.Weights`) is a weight added to the last node's position
    weight, so the cost, its gradient and Gauss-Newton Hessian take it as they are. Obstacle
    rows of (9) are ``g_kj`` of the module docstring, in metres.
    """

    def __init__(self, problem: PlanningProblem,
                 reference_states: FloatArray | None = None,
                 reference_controls: FloatArray | None = None) -> None:
        self.problem = problem
        self.N = problem.nodes
        self.dt = problem.dt
        self.state0 = problem.initial_state
        self.ref_states = problem.grid.states if reference_states is None else reference_states
        self.ref_controls = (problem.grid.controls if reference_controls is None
                             else reference_controls)
        w = problem.weights
        c = np.full(self.N + 1, self.dt)
        c[0] = c[-1] = 0.5 * self.dt
        self.c_p = w.w_p * c
        self.c_p[-1] += w.w_terminal
        self.c_theta = w.w_theta * c
        self.c_u = self.dt * np.array([w.w_v, w.w_omega])
        self.obstacles = problem.obstacles
        self.rho = problem.rho
        # The radius of (9) per interval (N, M): rho_j unless the start is relieved (then
        # the rows index it by interval; else by obstacle alone, as cheap as before).
        self.relieved = problem.relieved
        self.rho_kj = problem.interval_rho()
        # Obstacle centres (9) per interval: at t_k and their velocity on [t_k, t_{k+1}]
        # (constant velocity exactly; a track by its chord), shapes (N, M, 2).
        nodes = problem.centres(problem.grid.t)
        self.centre0 = nodes[:-1]
        self.centre_velocity = np.diff(nodes, axis=0) / self.dt
        self.centre0_c = self.centre0[..., 0] + 1j * self.centre0[..., 1]
        self.centre_velocity_c = self.centre_velocity[..., 0] + 1j * self.centre_velocity[..., 1]
        self.moving = problem.moving
        speed = np.hypot(self.centre_velocity[..., 0], self.centre_velocity[..., 1])
        self.max_centre_speed = (speed.max(axis=0) if speed.size
                                 else np.zeros(self.obstacles.shape[0]))
        self._c_flat = np.tile(self.c_u, self.N)
        self.column_interval = np.repeat(np.arange(self.N), 2)  # interval of each flat control
        self._omega_col = np.tile([0.0, 1.0], self.N)      # 1 on the omega columns
        self._inflation: FloatArray | None = None
        self._inflation_kj: FloatArray | None = None
        self._lower: BoolArray | None = None

    def with_reference(self, states: FloatArray, controls: FloatArray) -> 'ShootingTranscription':
        """Return the same transcription tracking other targets (used to fit seeds).

        A shallow copy: everything but the targets depends on the problem alone and is shared
        (a fresh transcription cost 0.12 ms, most of a seed's fit step).
        """
        other = copy.copy(self)
        other.ref_states, other.ref_controls = states, controls
        return other

    # -- the roll-out and its sensitivities -------------------------------------------------

    def rollout(self, u: FloatArray) -> FloatArray:
        """States at the nodes, shape (N + 1, 3): the exact roll-out of eq. (8) from (10)."""
        return rollout(self.state0, u, self.dt)

    def arcs(self, u: FloatArray) -> Arcs:
        """Roll ``u`` out, keeping the arc terms its derivatives share (see :class:`Arcs`)."""
        return Arcs(self, np.asarray(u, dtype=float).reshape(-1, 2))

    def arc_sensitivities(self, u: FloatArray, states: FloatArray,
                          k: npt.ArrayLike | None = None,
                          tau: npt.ArrayLike | None = None) -> tuple[FloatArray, FloatArray]:
        """Differentiate the displacement ``Delta(tau)`` on intervals ``k`` in (v_k, omega_k).

        ``Delta = v tau R(theta_k) [A(omega tau), B(omega tau)]`` (the arc of eq. 8), so
        ``dDelta/dv = tau R(theta_k) [A, B]`` and ``dDelta/domega = v tau^2 R(theta_k) [A', B']``.

        Returns
        -------
        d_v, d_w : ndarray, shape (len(k), 2)
        """
        k = np.arange(self.N) if k is None else np.asarray(k)
        tau = np.full(k.shape, self.dt) if tau is None else np.asarray(tau, dtype=float)
        theta = states[k, 2]
        return displacement_sensitivities(np.cos(theta), np.sin(theta), u[k, 0],
                                          u[k, 1] * tau, tau)

    # -- cost (7) -----------------------------------------------------------------------------

    def objective(self, u: FloatArray, states: FloatArray | None = None) -> float:
        """Cost J of (7) (discretised as in the class docstring)."""
        states = self.rollout(u) if states is None else states
        e = states - self.ref_states
        eu = u - self.ref_controls
        return float(self.c_p @ (e[:, 0] ** 2 + e[:, 1] ** 2) + self.c_theta @ (e[:, 2] ** 2)
                     + np.sum(eu * eu * self.c_u))

    def objective_gradient(self, u: FloatArray, states: FloatArray | None = None,
                           sens: tuple[FloatArray, FloatArray] | None = None) -> FloatArray:
        """dJ/du, shape (N, 2), in O(N) by suffix sums over the sensitivities (an adjoint).

        ``sens`` may pass :meth:`arc_sensitivities` of all intervals if already computed.
        """
        states = self.rollout(u) if states is None else states
        d_v, d_w = self.arc_sensitivities(u, states) if sens is None else sens
        e = states - self.ref_states
        # Suffix sums over the nodes k > i of g_p,k = 2 c_p,k e_k, of g_p,k . J p_k and of
        # the heading terms, all in one cumulative sum.
        terms = np.empty((self.N, 4))
        terms[:, :2] = (2.0 * self.c_p[1:, None]) * e[1:, :2]
        p_next = states[1:, :2]
        terms[:, 2] = terms[:, 1] * p_next[:, 0] - terms[:, 0] * p_next[:, 1]
        terms[:, 3] = (2.0 * self.c_theta[1:]) * e[1:, 2]
        tail = np.cumsum(terms[::-1], axis=0)[::-1]
        s_x, s_y = tail[:, 0], tail[:, 1]
        grad = 2.0 * self.c_u * (u - self.ref_controls)
        grad[:, 0] += s_x * d_v[:, 0] + s_y * d_v[:, 1]
        grad[:, 1] += (s_x * d_w[:, 0] + s_y * d_w[:, 1]
                       + self.dt * (tail[:, 2] - s_y * p_next[:, 0] + s_x * p_next[:, 1]
                                    + tail[:, 3]))
        return grad

    def gauss_newton_hessian(self, u: FloatArray, states: FloatArray | None = None,
                             sens: tuple[FloatArray, FloatArray] | None = None,
                             lower_only: bool = False) -> FloatArray:
        """Gauss-Newton Hessian of (7) in the flattened controls, shape (2N, 2N).

        ``lower_only``: only the lower triangle is the Hessian's (the rest is not; enough for
        a lower Cholesky factorisation, and it saves filling the upper one).

        ``H = 2 sum_k [c_p,k S_k^T S_k + c_theta,k T_k^T T_k] + 2 diag(c_u)`` with ``S_k`` the
        position and ``T_k`` the heading sensitivities of node k; positive definite because
        the control weights are. Column c (interval i) of ``S_k`` is ``a_c + beta_c dt J p_k``
        for i < k (``a_c`` as in :meth:`Arcs.columns`, positions relative to ``p_0``;
        ``beta_c`` 1 on omega columns), so
        with suffix sums over k > m of ``c_p,k``, ``c_p,k p_k`` and ``c_p,k |p_k|^2 +
        c_theta,k`` the block of columns c, d is ``K_cd = r_c . a_d + beta_d s_c`` for
        ``i_c >= i_d`` (m = i_c): a rank-3 product, O(N^2) instead of O(N^3).
        """
        states = self.rollout(u) if states is None else states
        n, dt = self.N, self.dt
        d_v, d_w = self.arc_sensitivities(u, states) if sens is None else sens
        p = states[:, :2] - states[0, :2]  # only differences of positions enter S_k
        a = np.empty((2 * n, 2))
        a[0::2] = d_v
        a[1::2, 0] = d_w[:, 0] + dt * p[1:, 1]
        a[1::2, 1] = d_w[:, 1] - dt * p[1:, 0]
        w = self.c_p[1:]
        sums = np.empty((n, 4))
        sums[:, 0] = w
        sums[:, 1:3] = w[:, None] * p[1:]
        sums[:, 3] = w * (p[1:, 0] ** 2 + p[1:, 1] ** 2) + self.c_theta[1:]
        tail = np.cumsum(sums[::-1], axis=0)[::-1][self.column_interval]  # sums over k > i_c
        beta = self._omega_col
        q = np.column_stack([-tail[:, 2], tail[:, 1]])  # J sum c_p,k p_k
        left = np.empty((2 * n, 3))
        left[:, :2] = tail[:, :1] * a + (dt * beta)[:, None] * q
        left[:, 2] = dt * (np.sum(a * q, axis=1) + dt * beta * tail[:, 3])
        right = np.empty((3, 2 * n))
        right[:2] = a.T
        right[2] = beta
        left *= 2.0
        k_mat = left @ right
        if lower_only:  # the blocks i_c >= i_d are K: the lower triangle is already right
            k_mat.flat[::2 * n + 1] += 2.0 * self._c_flat
            return k_mat
        if self._lower is None:  # which blocks are K (i_c >= i_d) and which K^T; once
            ic = self.column_interval
            self._lower = ic[:, None] >= ic[None, :]
        hess = np.where(self._lower, k_mat, k_mat.T)
        hess.flat[::2 * n + 1] += 2.0 * self._c_flat
        return hess

    # -- obstacle constraint (9), between nodes too --------------------------------------------

    def interval_minimum(self, u: FloatArray, states: FloatArray, k: npt.ArrayLike,
                         j: npt.ArrayLike, tau0: FloatArray | None = None
                         ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Closest point to obstacle ``j`` on the arc of interval ``k`` (arrays of pairs).

        ``f(tau) = |q(tau) - o_j|^2`` along the exact arc ``q(tau) = p_k + v tau R(theta_k)
        [A(omega tau), B(omega tau)]`` (eq. 8) of the interval: three safeguarded Newton
        steps (only where ``f'' > 0``) from the chord projection (or two from ``tau0``, a
        nearby minimiser such as the previous iterate's), then compared with both nodes.

        Returns
        -------
        tau : ndarray, shape (m,)
            Minimiser in ``[0, dt]`` [s].
        q : ndarray, shape (m, 2)
            Closest point [m].
        g : ndarray, shape (m,)
            ``(|q - o_j|^2 - rho_j^2) / (2 rho_j)`` [m]: the row of (9), >= 0 when clear.
        """
        ki = np.asarray(k, dtype=np.intp)
        ji = np.asarray(j, dtype=np.intp)
        th = states[ki, 2]
        return self.closest_points(states, ki, np.cos(th), np.sin(th), u[ki, 0], u[ki, 1], ji,
                                   tau0)

    def closest_points(self, states: FloatArray, k: IndexArray, c0: FloatArray, s0: FloatArray,
                       v: FloatArray, w: FloatArray, j: IndexArray, tau0: FloatArray | None
                       ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`interval_minimum` given the headings' cos/sin and the controls per pair.

        In complex numbers (``x + i y``: fewer array operations than the real form, whose
        per-call overhead dominates at these sizes; measured 20% faster): ``q(tau) = p_k +
        v tau sinc(h) e^{i (theta_k + h)}`` with ``h = omega tau / 2`` (eq. 8), the heading
        ``e^{i (theta_k + 2 h)}``.
        """
        dt = self.dt
        p0 = states[k, 0] + 1j * states[k, 1]
        p1 = states[k + 1, 0] + 1j * states[k + 1, 1]
        # The centre moves at V on the interval (0 for still obstacles): the distance is that
        # of the relative motion q(tau) - o(tau), o(tau) = o_k + V tau.
        o = self.centre0_c[k, j]
        moving = self.moving
        vel = self.centre_velocity_c[k, j]  # 0 when still (then not used below)
        o1 = o + vel * dt if moving else o
        e0 = c0 + 1j * s0
        if tau0 is None:
            chord = (p1 - o1) - (p0 - o)
            cc = chord.real * chord.real + chord.imag * chord.imag
            away = cc > 1e-24
            proj = ((o - p0) * chord.conjugate()).real / np.where(away, cc, 1.0)
            tau = dt * np.minimum(np.maximum(np.where(away, proj, 0.0), 0.0), 1.0)
            last = 3
        else:
            tau = np.minimum(np.maximum(tau0, 0.0), dt)
            last = 2
        # v tau sinc(h) = (2 v / omega) sin(h) with h = omega tau / 2; |omega| < 1e-100 (0
        # included) is taken as 1e-100: then sin(h) = h and the turn is 1 in floating point,
        # the same v tau along the same heading, and 2 v / omega stays finite.
        w = np.where(np.abs(w) < 1e-100, 1e-100, w)
        half_w = 0.5 * w
        gain = 2.0 * v / w
        vv, vw = v * v, v * w
        for step in range(last + 1):
            turn = np.exp(1j * (half_w * tau))
            e = e0 * turn  # e^{i (theta_k + h)}
            q = p0 + (gain * turn.imag) * e
            if step == last:
                break
            r = q - o - vel * tau if moving else q - o
            heading = e * turn  # e^{i (theta_k + 2 h)}
            z = r * heading.conjugate()
            if moving:
                rel = v * heading - vel
                f1 = v * z.real - (r * vel.conjugate()).real
                f2 = rel.real * rel.real + rel.imag * rel.imag + vw * z.imag
            else:
                f1 = v * z.real
                f2 = vv + vw * z.imag
            tau = np.minimum(np.maximum(tau - f1 / np.where(f2 > 1e-12, f2, np.inf), 0.0), dt)
        r = q - o - vel * tau if moving else q - o
        f = r.real * r.real + r.imag * r.imag
        r0, r1 = p0 - o, p1 - o1
        f0 = r0.real * r0.real + r0.imag * r0.imag
        f1 = r1.real * r1.real + r1.imag * r1.imag
        at0 = f0 < f
        tau = np.where(at0, 0.0, tau)
        q, f = np.where(at0, p0, q), np.minimum(f, f0)
        at1 = f1 < f
        tau = np.where(at1, dt, tau)
        q, f = np.where(at1, p1, q), np.minimum(f, f1)
        rho = self.rho_kj[k, j] if self.relieved else self.rho[j]
        return tau, np.column_stack([q.real, q.imag]), (f - rho * rho) / (2.0 * rho)

    def all_clearances(self, u: FloatArray, states: FloatArray,
                       screen: float | None = None) -> FloatArray:
        """``g_kj`` of (9) (exact interval minima) for every interval and obstacle, (N, M) [m].

        With ``screen``, a pair whose arc cannot come within it (every point of an arc is
        within half its length ``|v| dt / 2`` of a node) gets that lower bound, >= ``screen``,
        instead of its exact minimum: enough to select rows below a threshold or to check
        (9), at a fraction of the Newton steps.
        """
        m = self.obstacles.shape[0]
        if m == 0:
            return np.full((self.N, 0), np.inf)
        if screen is None:
            k, j = np.meshgrid(np.arange(self.N), np.arange(m), indexing='ij')
            return self.interval_minimum(u, states, k.ravel(), j.ravel())[2].reshape(self.N, m)
        p = states[:, :2]
        c0 = self.centre0
        c1 = c0 + self.dt * self.centre_velocity
        d_start = np.hypot(p[:-1, None, 0] - c0[..., 0], p[:-1, None, 1] - c0[..., 1])
        d_end = np.hypot(p[1:, None, 0] - c1[..., 0], p[1:, None, 1] - c1[..., 1])
        # Relative to a centre moving at |V|, an arc point is within (|v| + |V|) dt / 2 of
        # the nearer end of the interval.
        centre_speed = np.hypot(self.centre_velocity[..., 0], self.centre_velocity[..., 1])
        reach = (0.5 * self.dt) * (np.abs(u[:, :1]) + centre_speed)
        d_low = np.maximum(np.minimum(d_start, d_end) - reach, 0.0)
        rho = self.rho_kj if self.relieved else self.rho
        g = (d_low * d_low - rho * rho) / (2.0 * rho)
        near_k, near_j = np.nonzero(g < screen)
        if near_k.size:
            g[near_k, near_j] = self.interval_minimum(u, states, near_k, near_j)[2]
        return g

    def centre_at(self, k: IndexArray, j: IndexArray, tau: FloatArray) -> FloatArray:
        """Centre of obstacle ``j`` at time ``tau`` into interval ``k`` (pairs), (r, 2) [m]."""
        return self.centre0[k, j] + np.asarray(tau, dtype=float)[:, None] * \
            self.centre_velocity[k, j]

    def sample_inflation(self) -> FloatArray:
        """Inflation delta_j of the 'samples' rows that makes them imply (9) for all t, (M,).

        Rows at the midpoint and the end of each interval cut it into sub-arcs of time
        ``h = dt / 2``, chord ``c <= |v|_max h`` and sagitta ``s <= c |omega|_max h / 8``.
        With both ends at least ``rho + delta`` from the centre, every chord point is at
        least ``sqrt((rho + delta)^2 - c^2 / 4)`` away and the arc within ``s`` of its chord,
        so ``delta = sqrt((rho + s)^2 + c^2 / 4) - rho`` keeps the whole arc outside rho.
        """
        if self._inflation is None:
            self._inflation = self._sample_delta(self.rho)
        return self._inflation

    def interval_sample_inflation(self) -> FloatArray:
        """:meth:`sample_inflation` against each interval's radius ``rho_kj``, (N, M) [m]."""
        if self._inflation_kj is None:
            self._inflation_kj = (self._sample_delta(self.rho_kj) if self.relieved else
                                  np.broadcast_to(self.sample_inflation(), self.rho_kj.shape))
        return self._inflation_kj

    def _sample_delta(self, rho: FloatArray) -> FloatArray:
        lim = self.problem.limits
        h = 0.5 * self.dt
        v_max = max(abs(lim.v_min), abs(lim.v_max))
        # Relative to a moving centre the chord grows by |V| h; the sagitta does not (the
        # centre moves straight on an interval).
        chord = (v_max + self.max_centre_speed) * h
        sag = (v_max * h) * min(max(abs(lim.omega_min), abs(lim.omega_max)) * h,
                                math.pi) / 8.0
        return np.asarray(np.sqrt((rho + sag) ** 2 + 0.25 * chord * chord) - rho)

    def constraint_rows(self, u: FloatArray, states: FloatArray, k: IndexArray, j: IndexArray,
                        between: str = 'exact', tau0: FloatArray | None = None
                        ) -> ConstraintRows:
        """Rows of (9) for the pairs ``(k, j)`` and where they are taken.

        ``between='exact'``: one row per pair, the interval minimum (:meth:`interval_minimum`).
        ``between='samples'``: two rows per pair, at ``tau = dt / 2`` and ``tau = dt``, against
        ``rho_j + delta_j`` (:meth:`sample_inflation`); smooth, for solvers that need it.

        Returns
        -------
        k, j, tau, q, g : ndarrays, shape (r,), (r,), (r,), (r, 2), (r,)
        """
        if between == 'exact':
            tau, q, g = self.interval_minimum(u, states, k, j, tau0)
            return k, j, tau, q, g
        if between != 'samples':
            raise PlanningError(f"between must be 'exact' or 'samples', got {between!r}")
        k = np.concatenate([k, k])
        j = np.concatenate([j, j])
        tau = np.concatenate([np.full(k.size // 2, 0.5 * self.dt), np.full(k.size // 2, self.dt)])
        q = step_exact(states[k], u[k, 0], u[k, 1], tau)[:, :2]
        rho = self.rho_kj[k, j] + self.interval_sample_inflation()[k, j]
        g = (np.sum((q - self.centre_at(k, j, tau)) ** 2, axis=1) - rho * rho) / (2.0 * rho)
        return k, j, tau, q, g

    def obstacle_constraints(self, u: FloatArray, states: FloatArray, k: npt.ArrayLike,
                             j: npt.ArrayLike, between: str = 'exact') -> FloatArray:
        """Rows ``g >= 0`` of (9) for the pairs ``(k, j)`` [m]; see :meth:`constraint_rows`."""
        return self.constraint_rows(u, states, np.asarray(k, dtype=np.intp),
                                    np.asarray(j, dtype=np.intp), between)[4]

    def obstacle_jacobian(self, u: FloatArray, states: FloatArray, k: npt.ArrayLike,
                          j: npt.ArrayLike, between: str = 'exact',
                          rows: ConstraintRows | None = None,
                          sens: tuple[FloatArray, FloatArray] | None = None) -> FloatArray:
        """d(rows)/du, shape (r, N, 2), at the points of :meth:`constraint_rows`.

        The point's time ``tau`` in its interval is held fixed (for 'exact', the envelope
        theorem at the minimiser). With ``q`` the point and ``w = (q - o_j) / rho``:
        ``dg/dv_i = w . d_v,i`` and ``dg/domega_i = w . (d_w,i + dt J (q - p_{i+1}))`` for
        i < k, the arc terms at ``tau`` for i = k, zero for i > k (causality).
        """
        if rows is None:
            rows = self.constraint_rows(u, states, np.asarray(k, dtype=np.intp),
                                        np.asarray(j, dtype=np.intp), between)
        kr, jr, tau, q, _ = rows
        rho = (self.rho_kj[kr, jr] if between == 'exact'
               else self.rho_kj[kr, jr] + self.interval_sample_inflation()[kr, jr])
        wv = (q - self.centre_at(kr, jr, tau)) / rho[:, None]
        arcs = self.arcs(u)
        if sens is not None:
            arcs._sens = sens
        before = self.column_interval[None, :] < kr[:, None]
        theta = states[kr, 2]
        dv_k, dw_k = displacement_sensitivities(np.cos(theta), np.sin(theta), u[kr, 0],
                                                u[kr, 1] * tau, tau)
        return row_jacobian(arcs, wv, q, kr, before, dv_k, dw_k).reshape(kr.size, self.N, 2)


def displacement_sensitivities(c: FloatArray, s: FloatArray, v: FloatArray,
                               phi: FloatArray | None,
                               tau: FloatArray | float, terms: tuple | None = None
                               ) -> tuple[FloatArray, FloatArray]:
    """``tau R(theta) [A, B]`` and ``v tau^2 R(theta) [A', B']`` (arc of eq. 8), (r, 2) each.

    ``c, s`` are cos/sin of the interval's start heading, ``phi = omega tau``; ``terms`` may
    pass ``arc_terms(phi)`` if already known (then ``phi`` may be None).
    """
    if terms is None:
        if phi is None:
            raise ValueError('displacement_sensitivities needs phi or its arc terms')
        terms = arc_terms(phi)
    a, b, da, db = terms[:4]
    vt2 = v * tau * tau
    d_v = np.empty((c.size, 2))
    d_w = np.empty((c.size, 2))
    d_v[:, 0] = tau * (c * a - s * b)
    d_v[:, 1] = tau * (s * a + c * b)
    d_w[:, 0] = vt2 * (c * da - s * db)
    d_w[:, 1] = vt2 * (s * da + c * db)
    return d_v, d_w


def row_jacobian(arcs: Arcs, wv: FloatArray, q: FloatArray, k: IndexArray,
                 before: BoolArray, dv_k: FloatArray, dw_k: FloatArray) -> FloatArray:
    """Rows ``dg/du`` (r, 2N) of points ``q`` on intervals ``k``, ``wv = dg/dq``.

    ``wv @ F`` (:meth:`Arcs.columns`) plus ``dt wv . J q`` on the omega columns, masked to
    the intervals before k (``before``, boolean (r, 2N)); the point's own interval from its
    arc sensitivities ``dv_k, dw_k``.
    """
    jac = wv @ arcs.columns()
    jac[:, 1::2] += (arcs.dt * (wv[:, 1] * q[:, 0] - wv[:, 0] * q[:, 1]))[:, None]
    jac *= before
    idx = np.arange(k.size)
    jac[idx, 2 * k] = wv[:, 0] * dv_k[:, 0] + wv[:, 1] * dv_k[:, 1]
    jac[idx, 2 * k + 1] = wv[:, 0] * dw_k[:, 0] + wv[:, 1] * dw_k[:, 1]
    return jac
