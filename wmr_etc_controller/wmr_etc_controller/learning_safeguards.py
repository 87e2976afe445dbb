"""Safeguards of critic learning (issue 26): the update laws (27)-(29) cannot diverge.

The laws themselves (the residual (27), value iteration and the hybrid law (28)-(29)) are in
``learning.py``; it calls what is here and reports in its ``LearningStats`` what each
safeguard did. Nothing here imports ``learning``. Three safeguards:

1. **Where the basis is valid** (:func:`linear_region`, :func:`region_mask`,
   :func:`valid_runs`): a tick sample enters the fit only where the quadratic value of the
   basis (26) can be the value at all, i.e. where the error dynamics (5) and the policy
   (22) are linear to within ``tol`` (``linearity_tolerance``, 2 %): the heading error
   inside ``1 - cos c <= tol``; the policy (22) of the current weights inside the range where
   ``tanh(x) / x >= 1 - tol`` on both channels; and (with a :class:`LyapunovSet`, which
   knows v_d) the bilinear term of ``b' = (v_d + s_v) sin c`` within ``tol`` of the largest
   linear heading term of the region, ``|s_v sin c| <= tol v_d c_max``. An interval is cut
   into its runs of valid samples; each run is an interval of its own (the residual (27)
   holds on any sub-interval). Measured (bench_learning.py, 0.3 m / 0.3 rad starts): with
   tol = 5 % and without the last condition learning moved W by up to 30 % from W* and a
   lap cost 9 % more than without learning; with it, still 5 % more; at 2 % at most 3.8 %
   (100 starts, 200 laps).
2. **A convex set inside the stabilising one** (:class:`LyapunovSet`, kept by
   :func:`keep_weights`): with ``P*`` the game Riccati solution and ``A_W = A - B R^-1 B^T
   P_W`` the linearised closed loop of the policy (22) of the weights W, the set
   ``{W : A_W^T P* + P* A_W <= -sigma M*, |W - W*| <= weight_bound}``,
   ``M* = Q + P* B (R^-1 + alpha^-2 I) B^T P*`` (so that ``A_{W*}^T P* + P* A_{W*} = -M*``
   by the game Riccati equation). The first condition is affine in W (a linear matrix
   inequality), the second a ball: the set is convex, contains W*, and for every W in it
   ``V* = eps^T P* eps`` decreases along the linearised closed loop at least at sigma times
   the rate it does under W*: every policy in the set is stabilising, with one common
   Lyapunov function, so weights changing at events (28) or between them (29) inside it
   cannot destabilise the linearisation either. Weights that leave it are pulled back along
   the segment to W* (radial retraction onto the boundary: exact, from one 3x3 generalised
   eigenvalue). Weights outside the set (e.g. W0 = 0) are pulled into it at the first event.
   Without a :class:`LyapunovSet` the guard is the old ball ``|W - W0| <= weight_bound``.
3. **A rollback monitor** (:class:`RollbackMonitor`): at the end of each window of
   ``monitor_window`` seconds (5 s) it compares the normalised Bellman residual
   ``sum |delta_j| / sum int eps^T Q eps dt`` (delta_j of (27)) of the window's valid
   intervals at the weights in force and at the last good weights, on the same data (the
   residual holds for any applied input, so the comparison does not depend on what the robot
   happened to do; on the linearisation the measure is bounded by the norm of the Riccati
   residual of the weights). Worse by more than ``MONITOR_RISE`` (50 %): the good weights come
   back; otherwise the weights in force become the good ones. The learner evaluates the two
   residual sums (:meth:`RollbackMonitor.collect` hands it the window's data,
   :meth:`RollbackMonitor.judge` takes the sums back).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import numpy.typing as npt

from wmr_etc_controller.critic import Basis, linearised_error_dynamics
from wmr_etc_controller.policy import game_riccati

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: Default relative linearity tolerance of the learning region (:func:`linear_region`).
LINEARITY_TOLERANCE = 0.02
#: Margin sigma of :class:`LyapunovSet`: every W in it makes V* decrease at >= sigma W*'s rate.
LYAPUNOV_MARGIN = 0.1
#: Default window of the rollback monitor [s], and the rise of the residual that rolls back.
MONITOR_WINDOW = 5.0
MONITOR_RISE = 0.5
# Windows with less error energy than this carry no information for the monitor.
_MONITOR_MIN_ENERGY = 1e-9


# -- safeguard 1: the learning region ---------------------------------------------------------

def linear_region(tolerance: float) -> tuple[float, float]:
    """Return the learning region of a linearity tolerance: ``(c_max, x_max)``.

    ``c_max = acos(1 - tol)``: the heading error where ``cos c`` and ``sin c / c`` are within
    ``tol`` of the linearisation's 1; ``x_max`` solves ``tanh(x) / x = 1 - tol``: the
    argument of the tanh of (22) up to which the saturated policy is within ``tol`` of the
    linear one. ``tol = 0``: no region (every sample is used).
    """
    if not (math.isfinite(tolerance) and 0.0 <= tolerance < 0.5):
        raise ValueError(f'linearity_tolerance must lie in [0, 0.5), got {tolerance!r}')
    if tolerance == 0.0:
        return math.inf, math.inf
    lo, hi = 0.0, 10.0
    for _ in range(80):                       # tanh(x)/x decreases from 1 to 0 on (0, inf)
        mid = 0.5 * (lo + hi)
        if math.tanh(mid) / mid > 1.0 - tolerance:
            lo = mid
        else:
            hi = mid
    return math.acos(1.0 - tolerance), 0.5 * (lo + hi)


def region_mask(c: FloatArray, x_v: FloatArray, x_w: FloatArray, bilinear: FloatArray,
                c_max: float, x_max: float, bilinear_max: float = math.inf) -> BoolArray:
    """Tell which tick samples lie in the learning region (safeguard 1).

    Parameters
    ----------
    c : ndarray, shape (N,)
        Heading error [rad].
    x_v, x_w : ndarray, shape (N,)
        ``|argument|`` of the tanh of the policy (22) of the current weights, per channel.
    bilinear : ndarray, shape (N,)
        ``|s_v sin c|`` [m/s] (ignored when ``bilinear_max`` is inf).
    c_max, x_max : float
        The region of :func:`linear_region`.
    bilinear_max : float
        ``tol v_d c_max`` (inf: no bound on the bilinear term).
    """
    ok = (np.abs(c) <= c_max) & (x_v <= x_max) & (x_w <= x_max)
    if math.isfinite(bilinear_max):
        ok &= bilinear <= bilinear_max
    return ok


def valid_runs(samples: FloatArray, ok: BoolArray) -> list[FloatArray]:
    """Return the runs of at least two consecutive rows of ``samples`` where ``ok`` holds."""
    if ok.all():
        return [samples]
    runs = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(int), [0]])))
    for lo, hi in zip(edges[::2], edges[1::2]):
        if hi - lo >= 2:
            runs.append(samples[lo:hi])
    return runs


# -- safeguard 2: the stabilising set -----------------------------------------------------------

class LyapunovSet:
    """The convex set of weights the learner keeps W in (module docstring, safeguard 2).

    ``{W : A_W^T P* + P* A_W <= -sigma M*, |W - W*| <= radius}`` on the error dynamics
    linearised at ``(v_d, w_d)`` (``critic.linearised_error_dynamics``), with P* the game
    Riccati solution (``policy.game_riccati``), ``A_W = A - B R^-1 B^T P_W`` (``P_W`` the
    quadratic part of W) and ``M* = Q + P* B (R^-1 + alpha^-2 I) B^T P*``. Writing
    ``W = W* + t D``: ``A_W^T P* + P* A_W = -M* - t N(D)``, ``N(D) = D_P K P* + P* K D_P``,
    ``K = B R^-1 B^T``, so the first condition is ``t lambda_max(-L^-1 N L^-T) <= 1 - sigma``
    with ``M* = L L^T``: exact, per direction.

    Parameters
    ----------
    basis : Basis
    v_d, w_d : float
        Nominal reference speed and turn rate (not both zero).
    q, r : sequences of 3 and 2 floats
        Diagonals of Q and R.
    alpha : float
        Attenuation level (``alpha^2 > max r_i``).
    radius : float
        Largest ``|W - W*|``, positive (inf: the linear matrix inequality alone).
    margin : float
        sigma in [0, 1).
    """

    def __init__(self, basis: Basis, v_d: float, w_d: float, q: Sequence[float],
                 r: Sequence[float], alpha: float, radius: float,
                 margin: float = LYAPUNOV_MARGIN) -> None:
        if not radius > 0.0:
            raise ValueError(f'weight_bound must be positive, got {radius!r}')
        if not (math.isfinite(margin) and 0.0 <= margin < 1.0):
            raise ValueError(f'Lyapunov margin must lie in [0, 1), got {margin!r}')
        if math.hypot(v_d, w_d) < 1e-6:
            raise ValueError(f'Lyapunov set: the reference must move (v_d={v_d}, w_d={w_d})')
        a_mat, b_mat = linearised_error_dynamics(v_d, w_d)
        r_diag = np.asarray(r, dtype=float).reshape(2)
        p_star = game_riccati(a_mat, b_mat, q, r_diag, alpha)
        self.basis = basis
        self.nominal = (float(v_d), float(w_d))
        self.radius = float(radius)
        self.margin = float(margin)
        self.p_star = p_star
        self.centre = basis.weights_from_quadratic_form(p_star)
        self._k = b_mat @ np.diag(1.0 / r_diag) @ b_mat.T
        m_star = (np.diag(np.asarray(q, dtype=float)) + p_star @ b_mat
                  @ (np.diag(1.0 / r_diag) + np.eye(2) / (alpha * alpha)) @ b_mat.T @ p_star)
        self.m_star = 0.5 * (m_star + m_star.T)
        self._l_inv = np.linalg.inv(np.linalg.cholesky(self.m_star))

    def closed_loop(self, w: npt.ArrayLike) -> FloatArray:
        """``A_W = A - B R^-1 B^T P_W``: the linearised loop of the policy (22) of ``w``."""
        a_mat, _ = linearised_error_dynamics(*self.nominal)
        return a_mat - self._k @ self.basis.quadratic_form(w)

    def step_limit(self, direction: npt.ArrayLike) -> float:
        """Largest t >= 0 with ``W* + t D`` in the set (inf if unbounded that way)."""
        d = np.asarray(direction, dtype=float).ravel()
        norm = float(np.linalg.norm(d))
        if norm == 0.0:
            return math.inf
        d_p = self.basis.quadratic_form(d)
        n_mat = d_p @ self._k @ self.p_star
        n_mat = n_mat + n_mat.T
        top = float(np.linalg.eigvalsh(-self._l_inv @ n_mat @ self._l_inv.T)[-1])
        t_lmi = (1.0 - self.margin) / top if top > 0.0 else math.inf
        return min(t_lmi, self.radius / norm)

    def contains(self, w: npt.ArrayLike, tol: float = 1e-9) -> bool:
        """Tell whether ``w`` lies in the set (to ``tol``)."""
        d = np.asarray(w, dtype=float).ravel() - self.centre
        return bool(self.step_limit(d) >= 1.0 - tol)

    def retract(self, w: list[float]) -> bool:
        """Pull ``w`` (in place) back along the segment to W* onto the set; True if moved."""
        d = np.asarray(w, dtype=float) - self.centre
        t = self.step_limit(d)
        if t >= 1.0 - 1e-12:            # inside, or on the boundary already
            return False
        for i, di in enumerate(d):
            w[i] = float(self.centre[i] + t * di)
        return True


def keep_weights(w: list[float], stable_set: LyapunovSet | None, w0: Sequence[float],
                 weight_bound: float) -> tuple[bool, float]:
    """Keep ``w`` (in place) in its guard; return ``(moved, drift)`` (safeguard 2).

    With a :class:`LyapunovSet`: its retraction, and ``drift = |W - W*|`` after it. Without:
    the ball ``|W - W0| <= weight_bound`` (radial clip; inf: no bound), ``drift = |W - W0|``.
    """
    if stable_set is not None:
        moved = stable_set.retract(w)
        centre = stable_set.centre
        return moved, math.sqrt(sum((wi - ci) ** 2 for wi, ci in zip(w, centre)))
    d = [wi - w0i for wi, w0i in zip(w, w0)]
    norm = math.sqrt(sum(x * x for x in d))
    if norm > weight_bound:
        scale = weight_bound / norm
        for i, di in enumerate(d):
            w[i] = w0[i] + di * scale
        return True, weight_bound
    return False, norm


# -- safeguard 3: the rollback monitor ----------------------------------------------------------

class RollbackMonitor:
    """Roll back to the last good weights when the residual (27) rises (safeguard 3).

    Per event, :meth:`collect` takes the interval's valid runs; at the end of a window it
    returns the window's runs, on which the learner evaluates ``sum |delta_j|`` at the
    weights in force and at :attr:`good_weights`, and hands both sums to :meth:`judge`.

    Parameters
    ----------
    window : float
        Window length [s], >= 0 and finite; 0: no monitor (:meth:`collect` returns None).
    q : sequence of 3 floats
        Diagonal of Q: the error energy ``int eps^T Q eps dt`` that normalises the residual.
    rise : float
        Relative rise of the normalised residual that rolls back (``MONITOR_RISE``).
    """

    def __init__(self, window: float, q: Sequence[float], rise: float = MONITOR_RISE) -> None:
        if not (math.isfinite(window) and window >= 0.0):
            raise ValueError(f'monitor_window must be >= 0, got {window!r}')
        self.window = float(window)
        self.q = np.asarray(q, dtype=float).reshape(3)
        self.rise = float(rise)
        #: The last accepted weights (None before the first window's end).
        self.good_weights: list[float] | None = None
        #: The last judged window's normalised residual at the weights in force (nan before).
        self.measure = math.nan
        self._start: float | None = None
        self._runs: list[FloatArray] = []
        self._energy = 0.0

    def error_energy(self, samples: FloatArray) -> float:
        """``int eps^T Q eps dt`` over one run (trapezoid; rows as ``EventLearner.sample``)."""
        eps = samples[:, 1:4]
        f = eps * eps @ self.q
        return float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(samples[:, 0])))

    def collect(self, w: Sequence[float], t: float,
                runs: list[FloatArray]) -> tuple[list[FloatArray], list[float]] | None:
        """Add an event's valid runs at time ``t``; return a finished window to judge, or None.

        Returns ``(runs of the window, good weights)``: :meth:`judge` must follow. None before
        a window's end, when the window carries no error energy, or when there are no good
        weights yet (then ``w`` becomes the good weights).
        """
        if self.window <= 0.0:
            return None
        if self._start is None:
            self._start = t
        self._runs.extend(runs)
        if t - self._start < self.window:
            return None
        window, self._runs, self._start = self._runs, [], t
        energy = sum(self.error_energy(r) for r in window)
        if self.good_weights is None or energy <= _MONITOR_MIN_ENERGY:
            if self.good_weights is None:
                self.good_weights = list(w)
            return None
        self._energy = energy
        return window, self.good_weights

    def judge(self, w: list[float], residual_now: float, residual_good: float) -> bool:
        """Decide on the window :meth:`collect` returned; True if ``w`` was rolled back.

        ``residual_now`` and ``residual_good``: ``sum |delta_j|`` of that window at ``w`` and
        at :attr:`good_weights`. Rolled back (``w`` set in place to the good weights) when the
        normalised residual at ``w`` exceeds ``(1 + rise)`` times the good one's; otherwise
        ``w`` becomes the good weights.
        """
        if self.good_weights is None or self._energy <= 0.0:
            raise ValueError('RollbackMonitor.judge called without a window from collect')
        now = residual_now / self._energy
        good = residual_good / self._energy
        self.measure = now
        if now > (1.0 + self.rise) * good:
            w[:] = self.good_weights
            rolled_back = True
        else:
            self.good_weights = list(w)
            rolled_back = False
        self._energy = 0.0
        return rolled_back
