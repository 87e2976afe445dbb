"""Critic learning: the running cost (17)/(19), Bellman residual (27), hybrid update (28)-(29).

Over each inter-event interval ``[t_{k-1}, t_k]``::

    delta_k = int (eps^T Q eps + R_u(u_mm) + B(z) - alpha/2 |e_u^*|^2) dtau
              + W^T (Phi(z(t_k)) - Phi(z(t_{k-1}))) + B_bound(z(t_k)) - B_bound(z(t_{k-1}))  (27)

with the integral summed tick by tick (trapezoid). ``u_mm`` and ``e_u^*`` inside the integral
are the policy's (22) and the worst case (23) at each tick, so both stay bounded.

Hybrid law, with ``n = Delta Phi(tau_{k-1})``::

    W(t_k^+) = W(t_k^-) - alpha_2 n delta_k / (1 + |n|^2)^2          at events   (28)
    W'       = -alpha_1 n delta / (1 + |n|^2)^2,   t in (t_k, t_{k+1})            (29)

(29) is read as a normalised gradient flow on ``delta^2 / 2`` with delta evaluated at the
current weights (PAPER_NOTES), so it cannot run away. delta is affine in W, so the flow is
integrated exactly: ``delta(t) = delta(t_k^+) exp(-kappa (t - t_k))`` with ``kappa = alpha_1
|n|^2 / (1 + |n|^2)^2``, and ``W`` moves along ``n`` by ``-(delta_before - delta_after) / |n|^2``
(stable for any tick length).

Theorem 1 needs ``0 < alpha_1 < 1`` and ``0 < alpha_2 < 1/2``: other values are rejected.

Guard: besides the normalisation, the weights are kept within ``|W - W0| <= weight_bound``
(projection onto that ball). :class:`LearningStats` reports what the guard did, and how often
the integral of the running cost was negative (the ``-alpha/2 |e_u^*|^2`` term can make it so
on long intervals and push the weights the wrong way).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np
import numpy.typing as npt

from wmr_etc_controller.tracking import input_cost_scalar

FloatArray = npt.NDArray[np.float64]

# Below this |Delta Phi|^2 the interval carries no information about W: no update.
_MIN_DPHI_SQ = 1e-14


def validate_learning_gains(alpha1: float, alpha2: float) -> None:
    """Check the learning gains of eq. (28)-(29) against Theorem 1.

    Raises
    ------
    ValueError
        Unless ``0 < alpha1 < 1`` and ``0 < alpha2 < 1/2``.
    """
    if not (math.isfinite(alpha1) and 0.0 < alpha1 < 1.0):
        raise ValueError(f'alpha1 must lie in (0, 1) (Theorem 1), got {alpha1!r}')
    if not (math.isfinite(alpha2) and 0.0 < alpha2 < 0.5):
        raise ValueError(f'alpha2 must lie in (0, 0.5) (Theorem 1), got {alpha2!r}')


def running_cost_scalar(a: float, b: float, c: float, q: Sequence[float], v_mm: float,
                        w_mm: float, vbar: float, wbar: float, r: Sequence[float],
                        barrier_value: float, e_hat_sq: float, alpha: float) -> float:
    """Integrand of eq. (19)/(27): ``r_safe(z, u_mm) - alpha/2 |e_u^*|^2``.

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
            + barrier_value - 0.5 * alpha * e_hat_sq)


class BellmanResidual:
    """Accumulates the integral of eq. (27) over one inter-event interval (trapezoid per tick).

    Call :meth:`start` at an event with the state's Phi and B_bound, :meth:`add` at every
    tick with the running cost, and :meth:`residual` at the next event.
    """

    def __init__(self) -> None:
        self.active = False
        self.integral = 0.0
        self.t_start = 0.0
        self._t_last = 0.0
        self._r_last = 0.0
        self.phi_start: list[float] = []
        self.bound_start = 0.0

    def start(self, t: float, running_cost: float, phi: Sequence[float],
              bound: float) -> None:
        """Begin the interval at event time ``t`` [s]."""
        self.active = True
        self.integral = 0.0
        self.t_start = self._t_last = t
        self._r_last = running_cost
        self.phi_start = list(phi)
        self.bound_start = bound

    def add(self, t: float, running_cost: float) -> None:
        """Add the trapezoid from the previous tick to this one (``t`` in seconds)."""
        if not self.active:
            return
        self.integral += 0.5 * (self._r_last + running_cost) * (t - self._t_last)
        self._t_last = t
        self._r_last = running_cost

    def cancel(self) -> None:
        """Drop the interval (e.g. it contained a stop): no update at its end."""
        self.active = False

    def residual(self, weights: Sequence[float], phi: Sequence[float],
                 bound: float) -> tuple[float, list[float], float]:
        """``(delta_k, Delta Phi, Delta B_bound)`` of eq. (27) at the end of the interval.

        Parameters
        ----------
        weights : sequence of floats
            W at the end of the interval (before the jump (28)).
        phi, bound : the basis values and B_bound at the event ending the interval.
        """
        dphi = [p - p0 for p, p0 in zip(phi, self.phi_start)]
        dbound = bound - self.bound_start
        delta = self.integral + sum(w * d for w, d in zip(weights, dphi)) + dbound
        return delta, dphi, dbound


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
        Intervals whose running-cost integral was negative.
    max_abs_residual : float
        Largest ``|delta_k|`` seen.
    last_residual : float
        The last ``delta_k`` (0 before the first update).
    max_drift : float
        Largest ``|W - W0|`` seen.
    """

    updates: int = 0
    skipped: int = 0
    projections: int = 0
    negative_integrals: int = 0
    max_abs_residual: float = 0.0
    last_residual: float = 0.0
    max_drift: float = 0.0


class HybridCriticUpdate:
    """The hybrid weight update (28)-(29) with its guard; acts on a list of weights in place.

    Parameters
    ----------
    alpha1 : float
        Flow gain of eq. (29), in (0, 1) (Theorem 1).
    alpha2 : float
        Jump gain of eq. (28), in (0, 1/2) (Theorem 1).
    initial_weights : array_like, shape (l_N,)
        W0, the centre of the guard ball.
    weight_bound : float
        Radius of the guard ball ``|W - W0| <= weight_bound``, positive (inf: no bound).
    """

    def __init__(self, alpha1: float, alpha2: float, initial_weights: npt.ArrayLike,
                 weight_bound: float) -> None:
        validate_learning_gains(alpha1, alpha2)
        if not weight_bound > 0.0:
            raise ValueError(f'weight_bound must be positive, got {weight_bound!r}')
        self.alpha1 = alpha1
        self.alpha2 = alpha2
        self.w0 = [float(x) for x in np.asarray(initial_weights, dtype=float).ravel()]
        self.weight_bound = weight_bound
        self.stats = LearningStats()
        # Data of the last completed interval, driving the flow (29) until the next event.
        self._dphi: list[float] = []
        self._dphi_sq = 0.0
        self._offset = 0.0  # integral + Delta B_bound: delta(W) = W^T n + offset

    def _project(self, w: list[float]) -> None:
        d = [wi - w0 for wi, w0 in zip(w, self.w0)]
        norm = math.sqrt(sum(x * x for x in d))
        if norm > self.weight_bound:
            scale = self.weight_bound / norm
            for i, di in enumerate(d):
                w[i] = self.w0[i] + di * scale
            self.stats.projections += 1
            norm = self.weight_bound
        if norm > self.stats.max_drift:
            self.stats.max_drift = norm

    def clear(self) -> None:
        """Forget the last interval (no flow until the next update)."""
        self._dphi = []
        self._dphi_sq = 0.0

    def jump(self, w: list[float], delta: float, dphi: Sequence[float],
             integral: float, dbound: float) -> None:
        """Apply eq. (28) at an event, in place, and arm the flow (29) with this interval.

        Parameters
        ----------
        w : list of floats
            W(t_k^-), replaced by W(t_k^+).
        delta : float
            delta_k of eq. (27) at W(t_k^-).
        dphi : sequence of floats
            Delta Phi(tau_{k-1}).
        integral, dbound : float
            The running-cost integral and Delta B_bound of the interval (for the flow).
        """
        n_sq = sum(x * x for x in dphi)
        self.stats.last_residual = delta
        self.stats.max_abs_residual = max(self.stats.max_abs_residual, abs(delta))
        if integral < 0.0:
            self.stats.negative_integrals += 1
        if n_sq < _MIN_DPHI_SQ:
            self.stats.skipped += 1
            self.clear()
            return
        gain = self.alpha2 * delta / ((1.0 + n_sq) ** 2)
        for i, ni in enumerate(dphi):
            w[i] -= gain * ni
        self._project(w)
        self.stats.updates += 1
        self._dphi = list(dphi)
        self._dphi_sq = n_sq
        self._offset = integral + dbound

    def flow(self, w: list[float], dt: float) -> None:
        """Integrate eq. (29) exactly over ``dt`` [s], in place (no-op before an update)."""
        if not self._dphi or dt <= 0.0:
            return
        n, n_sq = self._dphi, self._dphi_sq
        delta = self._offset + sum(wi * ni for wi, ni in zip(w, n))
        kappa = self.alpha1 * n_sq / ((1.0 + n_sq) ** 2)
        step = delta * (-math.expm1(-kappa * dt)) / n_sq
        for i, ni in enumerate(n):
            w[i] -= step * ni
        self._project(w)


@dataclasses.dataclass(frozen=True)
class ProbingSignal:
    """Optional probing signal for persistence of excitation (PAPER_NOTES); off by default.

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
