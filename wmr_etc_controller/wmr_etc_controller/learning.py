"""Critic learning at events: on-policy integral Bellman error (27), hybrid update (28)-(29).

The game is the ``-alpha^2 |e|^2`` form of ``policy.py`` (docs/game_formulation.md). Over each
inter-event interval ``[t_{k-1}, t_k]`` the residual is the integral of the Hamiltonian (21)
at the current weights, computed from what the robot actually did: the measured states and
the applied (held) input ``s = u_held - u_steady(t)``::

    delta_k = int ( eps^T Q eps + R_u(u_W) + B(z) - alpha^2 |e_W|^2
                    + (G^T grad V)^T (u_W + e_W - s) ) dtau
              + W^T (Phi(z(t_k)) - Phi(z(t_{k-1}))) + B_bound(z(t_k)) - B_bound(z(t_{k-1}))  (27)

with ``u_W`` the policy (22) and ``e_W`` the worst case (23) of the current critic at each
tick (B and B_bound only when the learner is given a barrier; the controller gives none, so
the learnt weights target the barrier-free game value W*, docs/game_formulation.md).
Since ``V(t_k) - V(t_{k-1}) = int grad V^T (F + G s)`` along the measured trajectory,
``delta_k = int H(z, u_W, e_W, grad V) dtau`` exactly: it vanishes for the saddle-point value
V* whatever input was applied (held, probed, clipped). The paper's (27) omits the last term
of the integrand, i.e. it pretends the worst-case error acted while the trajectory was
driven by the held command; that integrand was evaluated with the current policy (off-policy)
and its fixed point is not V*. ``e_W - (s - u_W) = e_W - e_u``: the correction is the gap
between the worst-case and the actual sampling error.

The regressor is the gradient of delta_k in W (envelope theorem: u_W and e_W are stationary
points of H): ``n_k = Delta Phi + int dPhi/deps G (u_W + e_W - s) dtau``; without sampling
error and disturbance it is the paper's ``Delta Phi``.

Laws (:data:`LAWS`):

- ``'value_iteration'`` (default): ``W' = alpha_1 theta(W)`` with theta the least-squares fit
  of the Hamiltonian on the basis, ``delta_j(W) ~ theta^T int Phi dtau``, over the remembered
  intervals (``memory_samples`` ticks), each re-evaluated at the current W (the residual holds
  for any applied input, so old data never go stale): continuous-time value iteration,
  ``dP/ds = Ric(P)``, which converges to the stabilising game Riccati solution from P = 0.
  Integrated with Euler steps of at most ``_VI_MAX_STEP`` in ``alpha_1 t``; no jump.
- ``'paper'``: the hybrid law as printed, on the residual above::

      W(t_k^+) = W(t_k^-) - alpha_2 n_k delta_k / m_k                      at events   (28)
      W'       = -alpha_1 n_k delta(W) / m_k,   t in (t_k, t_{k+1})                    (29)

  with ``m_k = (1 + |n_k|^2)^2``; ``'energy'``: the same with ``m_k = nu^2 + |n_k|^2``.
  ``delta(W) = delta_k + n_k^T (W - W_k)`` is affine along the flow, so (29) is integrated
  in closed form across the whole interval: ``delta`` decays as ``exp(-kappa T)``,
  ``kappa = alpha_1 |n_k|^2 / m_k``. Neither learns (numbers in docs/game_formulation.md).

Work deferred to events (issue 13): between events the controller only evaluates what the
trigger (25) and the safety check need and appends the tick's raw sample (time, eps, lane
point, ubar, applied input) to a buffer. At an event :meth:`EventLearner.event` evaluates the
residual of the interval just ended (vectorised over the buffer) and runs the flow over the
interval's length. The policy therefore uses constant weights between events, as the
command is held anyway.

Gain conditions follow the law (:func:`validate_learning_gains`): for ``'paper'`` and
``'energy'`` Theorem 1's ``0 < alpha_1 < 1`` and ``0 < alpha_2 < 1/2``; for
``'value_iteration'`` its own: ``alpha_1`` is the rate of ``dP/ds = Ric(P)`` [1/s], any
positive finite value (the Euler steps are at most ``_VI_MAX_STEP`` in ``alpha_1 t`` whatever
it is), and ``alpha_2`` is not used.

Learning that cannot diverge (issue 26): the safeguards are in ``learning_safeguards.py``
(its docstring has the reasoning and the measurements), called from here: only tick samples
in the learning region (:func:`~wmr_etc_controller.learning_safeguards.linear_region`) enter
the residual; after every update W is kept in the stabilising
:class:`~wmr_etc_controller.learning_safeguards.LyapunovSet` (or, without one, in the ball
``|W - W0| <= weight_bound``); a
:class:`~wmr_etc_controller.learning_safeguards.RollbackMonitor` puts the last good weights
back when the residual (27) at the weights in force rises. :class:`LearningStats` reports
what each safeguard did.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np
import numpy.typing as npt

from wmr_etc_controller.barrier import LaneBarrier
from wmr_etc_controller.critic import Basis
from wmr_etc_controller.learning_safeguards import (keep_weights, linear_region, LyapunovSet,
                                                    region_mask, RollbackMonitor, valid_runs)
from wmr_etc_controller.tracking import input_cost_scalar

FloatArray = npt.NDArray[np.float64]

# Below this |n|^2 the interval carries no information about W: no update.
_MIN_DPHI_SQ = 1e-14
#: Learning laws accepted by :class:`EventLearner` (module docstring).
LAWS = ('value_iteration', 'energy', 'paper')
#: Default memory of the value-iteration law [ticks].
MEMORY_SAMPLES = 3000
# Value iteration: largest Euler step alpha_1 h, and the relative cut-off of the fit.
_VI_MAX_STEP = 0.1
# Value iteration: the flow runs once at least this much alpha_1 * time has accumulated.
_VI_BATCH = 0.05
_VI_RCOND = 1e-4
#: Models of the error dynamics accepted by :class:`EventLearner`.
MODELS = ('unicycle', 'linear')
#: Default regressor floor nu of the 'energy' normalisation [same unit as Phi].
REGRESSOR_FLOOR = 1e-3


def validate_learning_gains(alpha1: float, alpha2: float, law: str = 'paper') -> None:
    """Check the learning gains against the conditions of the law in use.

    ``'paper'``/``'energy'`` (eq. 28-29): Theorem 1's ``0 < alpha1 < 1``,
    ``0 < alpha2 < 1/2``. ``'value_iteration'``: ``alpha1`` is the rate of the flow
    ``dP/ds = Ric(P)`` [1/s], positive and finite; ``alpha2`` is not used (any finite value).

    Raises
    ------
    ValueError
        Naming the gain, the law and the condition.
    """
    if law not in LAWS:
        raise ValueError(f'learning_law must be one of {LAWS}, got {law!r}')
    if law == 'value_iteration':
        if not (math.isfinite(alpha1) and alpha1 > 0.0):
            raise ValueError('alpha1 must be a positive finite rate [1/s] for value '
                             f'iteration, got {alpha1!r}')
        if not math.isfinite(alpha2):
            raise ValueError(f'alpha2 must be finite, got {alpha2!r}')
        return
    if not (math.isfinite(alpha1) and 0.0 < alpha1 < 1.0):
        raise ValueError(f'alpha1 must lie in (0, 1) (Theorem 1), got {alpha1!r}')
    if not (math.isfinite(alpha2) and 0.0 < alpha2 < 0.5):
        raise ValueError(f'alpha2 must lie in (0, 0.5) (Theorem 1), got {alpha2!r}')


def running_cost_scalar(a: float, b: float, c: float, q: Sequence[float], v_mm: float,
                        w_mm: float, vbar: float, wbar: float, r: Sequence[float],
                        barrier_value: float, e_hat_sq: float, alpha: float) -> float:
    """Return the running cost of the game (19), ``r_safe(z, u_mm) - alpha^2 |e_u^*|^2``.

    ``r_safe = eps^T Q eps + R_u(u_mm) + B(z)`` of eq. (17), with Q diagonal and applied to the
    reference-frame error ``eps = (a, b, c)`` (for ``Q = diag(q, q, q_theta)`` this equals the
    paper's ``e^T Q e``; for unequal position weights it keeps the cost rotation invariant).

    Parameters
    ----------
    a, b, c : float
        eps [m, m, rad].
    q : sequence of 3 floats
        Diagonal of Q.
    v_mm, w_mm : float
        Mismatch input of eq. (22) [m/s, rad/s].
    vbar, wbar : float
        Half-widths of eq. (18).
    r : sequence of 2 floats
        Diagonal of R.
    barrier_value : float
        B(z) of eq. (16) (finite; see ``LaneBarrier.barrier_cost``).
    e_hat_sq : float
        ``|e_u^*|^2`` of eq. (23).
    alpha : float
        Attenuation level of eq. (19).
    """
    return (q[0] * a * a + q[1] * b * b + q[2] * c * c
            + input_cost_scalar(v_mm, vbar, r[0]) + input_cost_scalar(w_mm, wbar, r[1])
            + barrier_value - alpha * alpha * e_hat_sq)


@dataclasses.dataclass
class LearningStats:
    """What the learning law and its guard did (reported by the controller and the bench).

    Attributes
    ----------
    updates : int
        Jumps (28) applied.
    skipped : int
        Events with no update (first event, interval cancelled, or ``Delta Phi ~ 0``).
    projections : int
        Ticks or events at which ``|W - W0|`` was clipped to ``weight_bound``.
    negative_integrals : int
        Intervals whose integral of ``r_safe - alpha^2 |e_W|^2`` was negative.
    max_abs_residual : float
        Largest ``|delta_k|`` seen.
    last_residual : float
        The last ``delta_k`` (0 before the first update).
    max_drift : float
        Largest ``|W - W0|`` seen.
    event_samples : int
        Tick samples processed at events (the deferred work).
    rejected_samples : int
        Tick samples left out of the fit: outside the learning region (:func:`linear_region`).
    rollbacks : int
        Times the monitor put back the last good weights.
    monitor_measure : float
        The last window's normalised residual at the weights in force (nan before one).
    """

    updates: int = 0
    skipped: int = 0
    projections: int = 0
    negative_integrals: int = 0
    max_abs_residual: float = 0.0
    last_residual: float = 0.0
    max_drift: float = 0.0
    event_samples: int = 0
    rejected_samples: int = 0
    rollbacks: int = 0
    monitor_measure: float = math.nan


def input_cost_batch(u: FloatArray, ubar: FloatArray, r: FloatArray) -> FloatArray:
    """R_u of eq. (18) in closed form for N inputs at once: (N, 2) arrays -> (N,)."""
    x = np.clip(np.abs(u) / ubar, 0.0, 1.0 - 1e-15)
    per = ubar * ubar * r * ((1.0 + x) * np.log1p(x) + (1.0 - x) * np.log1p(-x))
    return np.sum(per, axis=1)


class EventLearner:
    """Learning of the critic weights at events, eq. (27)-(29) (module docstring).

    Acts on the weight list it is given, in place. Call :meth:`sample` at every tick with the
    input held until then, :meth:`event` at an event (the interval ends at that tick's
    sample), then :meth:`start` with the same tick under the new command.

    Parameters
    ----------
    basis : Basis
        Critic basis of eq. (26).
    q : sequence of 3 floats
        Diagonal of Q on eps.
    r : sequence of 2 floats
        Diagonal of R.
    alpha : float
        Attenuation level of the game (``alpha^2 > max r_i``).
    alpha1, alpha2 : float
        Gains of eq. (29) and (28) (Theorem 1); ``'value_iteration'`` uses alpha1 as its
        rate [1/s] and no jump.
    initial_weights : array_like, shape (l_N,)
        W0, the centre of the guard ball.
    weight_bound : float
        Radius of the guard ball ``|W - W0| <= weight_bound``, positive (inf: no bound).
    barrier : LaneBarrier or None
        Lane barrier whose B, B_bound and slope enter V and the cost (None: no barrier).
    model : str
        ``'unicycle'`` (default: ``G`` of eq. 5 in the reference frame, policy (22), R_u of
        (18)) or ``'linear'`` (the linearised error dynamics: ``G = B``, ``u = -R^-1 B^T grad
        V / 2``, ``R_u = u^T R u``; for checks against the game Riccati equation).
    law : str
        ``'value_iteration'`` (default), ``'energy'`` or ``'paper'`` (module docstring).
    regressor_floor : float
        nu of the ``'energy'`` normalisation, positive.
    memory_samples : int
        ``'value_iteration'``: ticks of past intervals kept (oldest intervals dropped).
    stable_set : LyapunovSet or None
        The convex set W is kept in (``learning_safeguards``, safeguard 2), centred on W*; its
        radius replaces ``weight_bound``. None: the ball ``|W - W0| <= weight_bound``.
    linearity_tolerance : float
        Samples outside :func:`linear_region` of this tolerance are left out (``'unicycle'``
        model only); 0 (default here): every sample is used.
    monitor_window : float
        Window of the rollback monitor [s] (safeguard 3); 0 (default here): no monitor.
    """

    def __init__(self, basis: Basis, q: Sequence[float], r: Sequence[float], alpha: float,
                 alpha1: float, alpha2: float, initial_weights: npt.ArrayLike,
                 weight_bound: float, barrier: LaneBarrier | None = None,
                 model: str = 'unicycle', law: str = 'value_iteration',
                 regressor_floor: float = REGRESSOR_FLOOR,
                 memory_samples: int = MEMORY_SAMPLES, stable_set: LyapunovSet | None = None,
                 linearity_tolerance: float = 0.0, monitor_window: float = 0.0) -> None:
        if law not in LAWS:
            raise ValueError(f'learning law must be one of {LAWS}, got {law!r}')
        validate_learning_gains(alpha1, alpha2, law)
        self.monitor = RollbackMonitor(monitor_window, q)
        if not weight_bound > 0.0:
            raise ValueError(f'weight_bound must be positive, got {weight_bound!r}')
        if model not in MODELS:
            raise ValueError(f'learning model must be one of {MODELS}, got {model!r}')
        if not (math.isfinite(regressor_floor) and regressor_floor > 0.0):
            raise ValueError(f'regressor_floor must be positive, got {regressor_floor!r}')
        if not memory_samples >= 2:
            raise ValueError(f'memory_samples must be at least 2, got {memory_samples!r}')
        self.basis = basis
        self.q = np.asarray(q, dtype=float).reshape(3)
        self.r = np.asarray(r, dtype=float).reshape(2)
        self.alpha = float(alpha)
        self.alpha1 = alpha1
        self.alpha2 = alpha2
        self.barrier = barrier
        self.model = model
        self.law = law
        self.nu_sq = regressor_floor * regressor_floor
        self.memory_samples = int(memory_samples)
        self.w0 = [float(x) for x in np.asarray(initial_weights, dtype=float).ravel()]
        self.weight_bound = weight_bound
        self.stable_set = stable_set
        self.c_max, self.x_max = linear_region(linearity_tolerance)
        self.tolerance = float(linearity_tolerance)
        self.stats = LearningStats()
        self._buffer: list[tuple[float, ...]] = []
        # 'value_iteration': remembered intervals (raw samples) and their int Phi.
        self._memory: list[FloatArray] = []
        self._memory_psi: list[FloatArray] = []
        self._pending = 0.0         # interval time not yet integrated by the flow [s]
        # 'paper'/'energy': the last interval, driving the flow (29): delta(W) = n^T W + offset.
        self._n: FloatArray | None = None
        self._n_sq = 0.0
        self._offset = 0.0

    # -- per tick (cheap) --------------------------------------------------------------------

    def sample(self, t: float, a: float, b: float, c: float, d: float, psi: float,
               vbar: float, wbar: float, s_v: float, s_w: float) -> None:
        """Append one tick: time [s], eps, lane point (d, psi), ubar (18), applied ``s``.

        ``s = u_applied - u_steady(t)``, the mismatch the robot actually ran from this tick.
        No-op outside an interval (before :meth:`start`).
        """
        if self._buffer:
            self._buffer.append((t, a, b, c, d, psi, vbar, wbar, s_v, s_w))

    def start(self, t: float, a: float, b: float, c: float, d: float, psi: float,
              vbar: float, wbar: float, s_v: float, s_w: float) -> None:
        """Begin an interval at an event, with the new command's ``s``."""
        self._buffer = [(t, a, b, c, d, psi, vbar, wbar, s_v, s_w)]

    def cancel(self) -> None:
        """Drop the current interval and the flow (e.g. a stop or a reset): no update."""
        self._buffer = []
        self._n = None

    # -- at events ---------------------------------------------------------------------------

    def _norm(self, n_sq: float) -> float:
        if self.law == 'paper':
            return (1.0 + n_sq) * (1.0 + n_sq)        # inf, not OverflowError
        return self.nu_sq + n_sq

    def project(self, w: list[float]) -> None:
        """Keep ``w`` (in place) in :attr:`stable_set`, or the ball around W0 without one.

        Counts a move in ``stats.projections`` and records the drift (safeguard 2,
        ``learning_safeguards.keep_weights``). Call it after replacing :attr:`stable_set`.
        """
        moved, drift = keep_weights(w, self.stable_set, self.w0, self.weight_bound)
        if moved:
            self.stats.projections += 1
        self.stats.max_drift = max(self.stats.max_drift, drift)

    def _flow(self, w: list[float], duration: float) -> None:
        """Eq. (29) integrated exactly over ``duration`` [s] with the last interval's data."""
        if self._n is None or duration <= 0.0:
            return
        n, n_sq = self._n, self._n_sq
        delta = self._offset + float(np.dot(w, n))
        kappa = self.alpha1 * n_sq / self._norm(n_sq)
        step = delta * (-math.expm1(-kappa * duration)) / n_sq
        for i in range(len(w)):
            w[i] -= step * float(n[i])
        self.project(w)

    def _bounds(self, d: FloatArray) -> FloatArray:
        if self.barrier is None:
            return np.zeros(d.size)
        return np.array([self.barrier.bound(self.barrier.h_cbf(float(di))) for di in d])

    def residuals(self, w: Sequence[float], samples: FloatArray,
                  starts: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """delta_j (27), n_j and ``int (r_safe - alpha^2 |e_W|^2)`` of several intervals at w.

        Parameters
        ----------
        w : sequence of floats, shape (l_N,)
        samples : ndarray, shape (N, 10)
            Rows ``(t, a, b, c, d, psi, vbar, wbar, s_v, s_w)`` as given to :meth:`sample`,
            the intervals one after the other.
        starts : ndarray of int, shape (J,)
            Index of each interval's first row (increasing, ``starts[0] = 0``); each
            interval has at least two rows with increasing times.

        Returns
        -------
        delta : ndarray, shape (J,)
        n : ndarray, shape (J, l_N)
        cost_integral : ndarray, shape (J,)
        """
        x = samples
        t, eps = x[:, 0], x[:, 1:4]
        a, b, c, d, psi = x[:, 1], x[:, 2], x[:, 3], x[:, 4], x[:, 5]
        ubar, s = x[:, 6:8], x[:, 8:10]
        wv = np.asarray(w, dtype=float)
        jac = self.basis.jacobian_batch(eps)                      # (N, l, 3)
        if self.model == 'unicycle':
            gv_phi = np.cos(c)[:, None] * jac[:, :, 0] + np.sin(c)[:, None] * jac[:, :, 1]
        else:
            gv_phi = jac[:, :, 0]
        gw_phi = jac[:, :, 2]
        g = np.stack([gv_phi @ wv, gw_phi @ wv], axis=1)          # G^T grad (W^T Phi)
        barrier_cost = np.zeros(t.size)
        if self.barrier is not None:
            bar = self.barrier
            g[:, 0] += np.sin(psi) * np.array([bar.lateral_slope(float(di)) for di in d])
            barrier_cost = np.array([bar.barrier_cost(bar.h_cbf(float(di))) for di in d])
        r = self.r
        if self.model == 'unicycle':
            u = -ubar * np.tanh(0.5 * g / (ubar * r))                         # (22)
            ru = input_cost_batch(u, ubar, r)                                 # (18)
        else:
            u = -0.5 * g / r
            ru = (u * u) @ r
        e = g / (2.0 * self.alpha * self.alpha)                               # (23)
        gap = u + e - s
        cost = (self.q[0] * a * a + self.q[1] * b * b + self.q[2] * c * c + ru + barrier_cost
                - self.alpha * self.alpha * np.sum(e * e, axis=1))
        integrand = cost + np.sum(g * gap, axis=1)
        reg = gv_phi * gap[:, 0:1] + gw_phi * gap[:, 1:2]          # (N, l)
        ends = np.append(starts[1:], t.size) - 1                    # last row of each
        dt = np.diff(t)
        trap = 0.5 * dt
        # Trapezoid over each interval: pairs (i, i+1) inside it, i in [start, end).
        inside = np.ones(t.size - 1, dtype=bool)
        inside[ends[:-1]] = False                                   # pairs across intervals
        wts = np.where(inside, trap, 0.0)

        def integ(f: FloatArray) -> FloatArray:
            pair = (f[1:] + f[:-1]) * (wts if f.ndim == 1 else wts[:, None])
            csum = np.concatenate([np.zeros((1,) + pair.shape[1:]), np.cumsum(pair, axis=0)])
            return csum[ends] - csum[starts]

        phi = np.array([self.basis.phi_scalar(float(ai), float(bi), float(ci))
                        for ai, bi, ci in zip(a[starts], b[starts], c[starts])])
        phi_end = np.array([self.basis.phi_scalar(float(ai), float(bi), float(ci))
                            for ai, bi, ci in zip(a[ends], b[ends], c[ends])])
        dphi = phi_end - phi
        n = dphi + integ(reg)
        delta = (integ(integrand) + dphi @ wv + self._bounds(d[ends])
                 - self._bounds(d[starts]))
        return delta, n, integ(cost)

    def _phi_integral(self, samples: FloatArray) -> FloatArray:
        t = samples[:, 0]
        phi = np.array([self.basis.phi_scalar(float(r[1]), float(r[2]), float(r[3]))
                        for r in samples])
        return np.sum(0.5 * (phi[1:] + phi[:-1]) * np.diff(t)[:, None], axis=0)

    def _value_iteration(self, w: list[float], duration: float) -> None:
        """Value-iteration flow ``W' = alpha_1 theta(W)`` over ``duration`` (Euler steps).

        ``theta(W)`` is the least-squares fit of the Hamiltonian on the basis, ``delta_j(W)
        ~ theta^T int Phi dtau``, over the remembered intervals, each re-evaluated at the
        current W (valid for any input applied, so old data never go stale).
        """
        if not self._memory or duration <= 0.0:
            return
        samples = np.concatenate(self._memory)
        sizes = [m.shape[0] for m in self._memory]
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(int)
        psi = np.array(self._memory_psi)
        scale = np.max(np.abs(psi), axis=0)
        scale[scale <= 0.0] = 1.0
        remaining = duration
        while remaining > 1e-12:
            h = min(remaining, _VI_MAX_STEP / self.alpha1)
            remaining -= h
            delta, _, _ = self.residuals(w, samples, starts)
            theta, *_ = np.linalg.lstsq(psi / scale, delta, rcond=_VI_RCOND)
            theta = theta / scale
            if not np.all(np.isfinite(theta)):
                return
            for i in range(len(w)):
                w[i] += self.alpha1 * h * float(theta[i])
            self.project(w)

    def _remember(self, samples: FloatArray) -> None:
        # Every tick is kept: thinned to every 5th (tried) the trapezoid's error no longer
        # vanishes at W* and biases the fit (linear model: 3-14 % weight error, not 0.05 %).
        self._memory_psi.append(self._phi_integral(samples))
        self._memory.append(samples)
        total = sum(m.shape[0] for m in self._memory)
        while total > self.memory_samples and len(self._memory) > 1:
            total -= self._memory.pop(0).shape[0]
            self._memory_psi.pop(0)

    def residual(self, w: Sequence[float],
                 samples: npt.ArrayLike) -> tuple[float, FloatArray, float]:
        """``(delta_k, n_k, int (r_safe - alpha^2 |e_W|^2))`` of eq. (27) for one interval."""
        x = np.asarray(samples, dtype=float)
        delta, n, cost = self.residuals(w, x, np.array([0]))
        return float(delta[0]), n[0], float(cost[0])

    def event(self, w: list[float]) -> float:
        """End the interval at an event; update w in place; return delta_k (0 without one).

        The interval ends at the last :meth:`sample`, which must be this tick under the input
        held until now. ``'value_iteration'``: the
        interval joins the memory, then the flow runs over the interval's length.
        ``'paper'``/``'energy'``: the flow (29) of the interval just ended (closed form), then
        delta_k and n_k at ``W(t_k^-)``, then the jump (28), which arms the next flow. Call
        :meth:`start` afterwards with the new command.
        """
        if len(self._buffer) < 2:
            self._buffer = []
            self.stats.skipped += 1
            return 0.0
        samples = np.array(self._buffer)
        self._buffer = []
        duration = float(samples[-1, 0] - samples[0, 0])
        if samples.shape[0] < 2 or not np.all(np.diff(samples[:, 0]) > 0.0):
            self.stats.skipped += 1
            return 0.0
        self.stats.event_samples += samples.shape[0]
        if self.stable_set is not None:
            self.project(w)        # W0 outside the set (e.g. W = 0) is pulled in at once
        runs = self._valid_runs(w, samples)
        whole = len(runs) == 1 and runs[0].shape[0] == samples.shape[0]
        if self.law == 'value_iteration':
            delta, _, cost_integral = self.residual(w, samples)
            for run in runs:         # the flow runs over the time learnt from, no more
                self._remember(run)
                self._pending += float(run[-1, 0] - run[0, 0])
            if self._memory and self._pending >= _VI_BATCH / self.alpha1:
                self._value_iteration(w, self._pending)
                self._pending = 0.0
            self._record(delta, cost_integral)
            self.stats.updates += 1
            self._monitor(w, float(samples[-1, 0]), runs)
            return delta
        self._flow(w, duration)
        delta, n, cost_integral = self.residual(w, samples)
        if not (math.isfinite(delta) and np.all(np.isfinite(n))):
            self.stats.skipped += 1
            self._n = None
            return 0.0
        self._record(delta, cost_integral)
        n_sq = float(n @ n)
        if n_sq < _MIN_DPHI_SQ or not whole:
            self.stats.skipped += 1
            self._n = None
            return delta
        offset = delta - float(np.dot(w, n))
        gain = self.alpha2 * delta / self._norm(n_sq)
        for i in range(len(w)):
            w[i] -= gain * float(n[i])
        self.project(w)
        self.stats.updates += 1
        self._n, self._n_sq, self._offset = n, n_sq, offset
        self._monitor(w, float(samples[-1, 0]), runs)
        return delta

    def _valid_runs(self, w: Sequence[float], samples: FloatArray) -> list[FloatArray]:
        """Return the runs (>= 2 consecutive samples) of ``samples`` inside the region."""
        if self.model != 'unicycle' or not math.isfinite(self.c_max):
            return [samples]
        eps = samples[:, 1:4]
        c = eps[:, 2]
        wv = np.asarray(w, dtype=float)
        jac = self.basis.jacobian_batch(eps)
        g_v = np.cos(c) * (jac[:, :, 0] @ wv) + np.sin(c) * (jac[:, :, 1] @ wv)
        if self.barrier is not None:
            g_v = g_v + np.sin(samples[:, 5]) * np.array(
                [self.barrier.lateral_slope(float(di)) for di in samples[:, 4]])
        g_w = jac[:, :, 2] @ wv
        x_v = 0.5 * np.abs(g_v) / (samples[:, 6] * self.r[0])          # tanh arguments of (22)
        x_w = 0.5 * np.abs(g_w) / (samples[:, 7] * self.r[1])
        bilinear_max = math.inf
        if self.stable_set is not None:
            # The bilinear term s_v sin c of b' = (v_d + s_v) sin c: within tol of the
            # largest linear heading term of the region, v_d c_max.
            bilinear_max = self.tolerance * abs(self.stable_set.nominal[0]) * self.c_max
        ok = region_mask(c, x_v, x_w, np.abs(samples[:, 8] * np.sin(c)), self.c_max,
                         self.x_max, bilinear_max)
        self.stats.rejected_samples += int(np.count_nonzero(~ok))
        return valid_runs(samples, ok)

    def _monitor(self, w: list[float], t: float, runs: list[FloatArray]) -> None:
        """Safeguard 3: the residual (27) of a finished window, judged by :attr:`monitor`."""
        pending = self.monitor.collect(w, t, runs)
        if pending is None:
            return
        window, good_weights = pending
        samples = np.concatenate(window)
        starts = np.cumsum([0] + [r.shape[0] for r in window[:-1]]).astype(int)
        now = float(np.sum(np.abs(self.residuals(w, samples, starts)[0])))
        good = float(np.sum(np.abs(self.residuals(good_weights, samples, starts)[0])))
        if self.monitor.judge(w, now, good):
            self.stats.rollbacks += 1
        self.stats.monitor_measure = self.monitor.measure

    def _record(self, delta: float, cost_integral: float) -> None:
        self.stats.last_residual = delta
        self.stats.max_abs_residual = max(self.stats.max_abs_residual, abs(delta))
        if cost_integral < 0.0:
            self.stats.negative_integrals += 1


@dataclasses.dataclass(frozen=True)
class ProbingSignal:
    """Optional probing signal for persistence of excitation; off by default.

    See docs/paper_readings.md.

    A deterministic sum of sines added to each command sent at an event (and held with it),
    ``p_i(t) = amplitude_i / n sum_j sin(f_j t + j)``, so its size is at most ``amplitude``;
    the command is clipped to U_c afterwards.

    Attributes
    ----------
    amplitude_v : float
        Linear velocity amplitude [m/s], >= 0.
    amplitude_omega : float
        Angular velocity amplitude [rad/s], >= 0.
    frequencies : tuple of floats
        Angular frequencies f_j [rad/s].
    """

    amplitude_v: float = 0.0
    amplitude_omega: float = 0.0
    frequencies: tuple[float, ...] = (0.7, 1.9, 3.1, 5.3)

    def __post_init__(self) -> None:
        for name in ('amplitude_v', 'amplitude_omega'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'probing {name} must be >= 0 and finite, got {value!r}')

    @property
    def enabled(self) -> bool:
        """True when either amplitude is positive."""
        return self.amplitude_v > 0.0 or self.amplitude_omega > 0.0

    def __call__(self, t: float) -> tuple[float, float]:
        """Evaluate the probing signal ``(p_v, p_omega)`` at time ``t`` [s]."""
        if not self.enabled:
            return 0.0, 0.0
        n = len(self.frequencies)
        s = sum(math.sin(f * t + j) for j, f in enumerate(self.frequencies)) / n
        s2 = sum(math.sin(f * t + 2.0 * j + 1.0) for j, f in enumerate(self.frequencies)) / n
        return self.amplitude_v * s, self.amplitude_omega * s2
