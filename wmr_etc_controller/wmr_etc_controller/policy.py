"""The game of eq. (19)-(25): saturated policy (22)/(24), worst case (23), trigger (25).

One disturbance penalty throughout (docs/game_formulation.md). The paper weighs the sampling
error by ``-(alpha/2) |e_u|^2`` in (19)/(21)/(27) but prints the maximiser (23) of the
``-alpha^2 |e_u|^2`` form; the two disagree by a factor ``2 alpha`` in (23) and hence in the
threshold (25). This package uses the standard H-infinity form ``-alpha^2 |e_u|^2``
everywhere, which keeps (23) and (25) exactly as printed::

    H = r_safe(z, u_mm) - alpha^2 |e|^2 + grad V^T (F + G u_mm + G e)       (21), -alpha^2 form
    u_mm*  = -ubar * tanh(G^T grad V / (2 ubar r))                          (22)  elementwise
    e_u^*  = G^T grad V / (2 alpha^2)                                        (23)
    u_es   = u_mm*(z_es) + u_steady(zeta_ds)                                 (24)
    event  iff  |e_u|^2 >= max(gamma^2, |G^T grad V|^2 / (4 alpha^4))       (25)

For the linearised error dynamics ``eps' = A eps + B (u_mm + e)`` with ``R_u ~ u^T R u`` and
``V = eps^T P eps`` the HJI equation becomes the game algebraic Riccati equation
(:func:`game_riccati`)::

    Q + A^T P + P A - P B (R^-1 - alpha^-2 I) B^T P = 0

Because the disturbance enters through the same B as the control (it is a sampling error of
the input), this is the LQR equation with the effective input weight
``R_gamma = (R^-1 - alpha^-2 I)^-1``; it has a stabilising solution for every moving reference
iff ``R^-1 - alpha^-2 I`` is positive definite, i.e. ``alpha^2 > max r_i``
(:func:`validate_attenuation`; the heading is reachable only through omega, and the
along-track error on a straight reference only through v, so neither channel may be lost).

``e_u = u_held - u_now`` compares the held command with the one the policy would give now
(current state, current weights, current u_steady; docs/paper_readings.md), evaluated every tick.
Between events the command is held (zero-order hold), reference value included.

Trigger forms (:data:`TRIGGER_FORMS`):

- ``'paper'``: eq. (25) as written. Its threshold grows without bound with ``|G^T grad V|``
  while ``|e_u|`` can never exceed the size of the input box, so with a large error, or near
  the lane edge where the barrier gradient is large, no event can fire: the robot runs on an
  old command exactly when feedback matters most ("lock-out", docs/paper_readings.md).
- ``'guarded'`` (default): the same threshold capped at ``threshold_cap`` (below the smallest
  width of the input box, so one channel swinging across its range always fires), plus a
  longest allowed time between events ``max_inter_event_time``. It cannot lock out: the
  held command never differs from the current policy by more than the cap for longer than
  ``min_inter_event_time`` plus one tick, and a command is never older than
  ``max_inter_event_time`` (plus one tick).

The minimum inter-event time (issue 26 item 5). What the paper claims: gamma > 0 in (25)
gives a positive minimum inter-event time (no Zeno behaviour), because ``e_u`` starts at 0
after an event and grows at a bounded rate while u is Lipschitz along trajectories. What
the code can say: here u is not Lipschitz along trajectories (u_steady of a planned
trajectory is piecewise constant, the safety filter's output jumps when a constraint becomes
active, a replan switches the reference), so ``|e_u|`` can jump past gamma at the very next
tick; gamma alone bounds the inter-event time below by one tick only (Fig. 1 in lockstep had
a one-tick gap). So the rule holds explicitly: in both forms a trigger event (reason
``'trigger'`` or ``'max_interval'``, :data:`~wmr_etc_controller.records.TRIGGER_REASONS`)
fires only once ``t - t_k >= min_inter_event_time`` after the previous event of any reason;
before that the trigger is held (counted in ``ControllerStats.trigger_holds``) and fires at
the first tick after it if ``|e_u|`` is still above the threshold. That is a guarantee by
construction: trigger events are at least ``min_inter_event_time`` (default 0.05 s) apart
from the event before them, and within one tick of it when the trigger fired during the
hold. Exempt events (:data:`~wmr_etc_controller.records.EXEMPT_REASONS`: the held command
failing the safety check, a stall, a stop and resume, a replan's switch, the end, the first
command) are not held: safety is checked at every tick and a held command that violates a
constraint is replaced at once. They are counted apart; at most one tick apart is all that
holds for them, and a run of them on consecutive ticks is reported as chatter
(:mod:`~wmr_etc_controller.liveness`). The modes 'periodic' and 'kanayama' send every tick
by design and do not use the hold.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt
import scipy.linalg

from wmr_etc_controller.tracking import input_cost

FloatArray = npt.NDArray[np.float64]

#: Trigger forms accepted by :class:`TriggerRule`.
TRIGGER_FORMS = ('paper', 'guarded')


def saturated_policy_scalar(g_v: float, g_w: float, vbar: float, wbar: float, r_v: float,
                            r_w: float) -> tuple[float, float]:
    """Plain-float eq. (22): ``u_mm_i = -ubar_i tanh(g_i / (2 ubar_i r_i))``."""
    return (-vbar * math.tanh(0.5 * g_v / (vbar * r_v)),
            -wbar * math.tanh(0.5 * g_w / (wbar * r_w)))


def saturated_policy(control_gradient: npt.ArrayLike, ubar: npt.ArrayLike,
                     r: npt.ArrayLike) -> FloatArray:
    """Saturated mismatch policy of eq. (22).

    ``u_mm = -diag(ubar) Tanh(1/2 diag(ubar)^-1 R^-1 G^T grad V)``; each channel lies in
    ``(-ubar_i, ubar_i)``, inside U_cmm of eq. (14).

    Parameters
    ----------
    control_gradient : array_like, shape (2,)
        ``G^T(z) grad V(z)``.
    ubar : array_like, shape (2,)
        Half-widths of eq. (18) [m/s, rad/s], positive.
    r : array_like, shape (2,)
        Diagonal of R, positive.

    Returns
    -------
    ndarray, shape (2,)
        ``u_mm`` [m/s, rad/s].
    """
    g = np.asarray(control_gradient, dtype=float).reshape(2)
    ubar = np.asarray(ubar, dtype=float).reshape(2)
    r = np.asarray(r, dtype=float).reshape(2)
    return -ubar * np.tanh(0.5 * g / (ubar * r))


def worst_case_sampling_error(control_gradient: npt.ArrayLike, alpha: float) -> FloatArray:
    """Worst-case sampling error of eq. (23): ``e_u^* = G^T grad V / (2 alpha^2)``, shape (2,)."""
    return np.asarray(control_gradient, dtype=float).reshape(2) / (2.0 * alpha * alpha)


def paper_threshold_sq(g_v: float, g_w: float, alpha: float, gamma: float) -> float:
    """Squared threshold of eq. (25): ``max(gamma^2, (g_v^2 + g_w^2) / (4 alpha^4))``."""
    a2 = alpha * alpha
    return max(gamma * gamma, (g_v * g_v + g_w * g_w) / (4.0 * a2 * a2))


def hamiltonian(q_term: float, u_mm: npt.ArrayLike, e: npt.ArrayLike, grad_v_f: float,
                control_gradient: npt.ArrayLike, ubar: npt.ArrayLike, r: npt.ArrayLike,
                alpha: float, barrier_value: float = 0.0) -> float:
    """Return the Hamiltonian (21) in the ``-alpha^2 |e|^2`` form, for a trial ``u_mm`` and ``e``.

    ``H = q_term + R_u(u_mm) + B - alpha^2 |e|^2 + grad V^T F + (G^T grad V)^T (u_mm + e)``,
    with R_u the closed form of eq. (18) (``tracking.input_cost``).

    Parameters
    ----------
    q_term : float
        ``z^T Qbar z`` of eq. (17).
    u_mm, e : array_like, shape (2,)
        Trial mismatch input and sampling error [m/s, rad/s]; ``|u_mm_i| < ubar_i``.
    grad_v_f : float
        ``grad V^T F(z)`` (the drift part, independent of u and e).
    control_gradient : array_like, shape (2,)
        ``G^T grad V``.
    ubar, r : array_like, shape (2,)
        Half-widths of eq. (18) and the diagonal of R.
    alpha : float
        Attenuation level.
    barrier_value : float
        B(z) of eq. (16).
    """
    u_mm = np.asarray(u_mm, dtype=float).reshape(2)
    e = np.asarray(e, dtype=float).reshape(2)
    g = np.asarray(control_gradient, dtype=float).reshape(2)
    return (q_term + input_cost(u_mm, ubar, r) + barrier_value - alpha * alpha * float(e @ e)
            + grad_v_f + float(g @ (u_mm + e)))


def effective_input_weight(r: npt.ArrayLike, alpha: float) -> FloatArray:
    """``R_gamma = (R^-1 - alpha^-2 I)^-1`` (diagonal, shape (2,)) of the game Riccati equation.

    Raises
    ------
    ValueError
        Unless ``alpha^2 > max r_i`` (see :func:`validate_attenuation`).
    """
    r = np.asarray(r, dtype=float).reshape(2)
    validate_attenuation(alpha, r)
    return 1.0 / (1.0 / r - 1.0 / (alpha * alpha))


def game_riccati(a_mat: npt.ArrayLike, b_mat: npt.ArrayLike, q: npt.ArrayLike, r: npt.ArrayLike,
                 alpha: float) -> FloatArray:
    """Stabilising solution P of the game algebraic Riccati equation of eq. (19)-(23).

    ``Q + A^T P + P A - P B (R^-1 - alpha^-2 I) B^T P = 0`` for the disturbance penalty
    ``-alpha^2 |e|^2`` with the disturbance entering through B (the sampling error of the
    input). The saddle point is ``u* = -R^-1 B^T P eps`` (22), ``e* = alpha^-2 B^T P eps``
    (23); together they are the LQR feedback with ``R_gamma`` (:func:`effective_input_weight`).

    Parameters
    ----------
    a_mat : array_like, shape (n, n)
    b_mat : array_like, shape (n, 2)
    q : array_like, shape (n,)
        Diagonal of Q, positive.
    r : array_like, shape (2,)
        Diagonal of R, positive.
    alpha : float
        Attenuation level, ``alpha^2 > max r_i``.

    Returns
    -------
    ndarray, shape (n, n)
        Symmetric positive definite P (``V* = eps^T P eps``).

    Raises
    ------
    ValueError
        For an unsolvable attenuation level, or if scipy finds no stabilising solution
        (e.g. an uncontrollable reference at rest).
    """
    r_gamma = effective_input_weight(r, alpha)
    a_mat = np.asarray(a_mat, dtype=float)
    b_mat = np.asarray(b_mat, dtype=float)
    q = np.diag(np.asarray(q, dtype=float).ravel())
    try:
        p = scipy.linalg.solve_continuous_are(a_mat, b_mat, q, np.diag(r_gamma))
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise ValueError(f'game Riccati equation has no stabilising solution: {exc}') from None
    return 0.5 * (p + p.T)


def validate_attenuation(alpha: float, r: npt.ArrayLike) -> None:
    """Check the solvability of the game Riccati equation: ``alpha^2 > max r_i``.

    With the disturbance penalty ``-alpha^2 |e|^2`` and a matched disturbance the game
    Riccati equation (:func:`game_riccati`) is an LQR equation with input weight
    ``(R^-1 - alpha^-2 I)^-1``, which needs ``R^-1 - alpha^-2 I`` positive definite. This
    also keeps the trigger alive (docs/paper_readings.md): for small signals the correction
    ``|u_mm_i| ~ |g_i| / (2 r_i)`` (22) exceeds the threshold ``|g_i| / (2 alpha^2)`` (25) in
    every channel, so a held command with no correction is always refreshed.

    Raises
    ------
    ValueError
        Naming alpha, alpha^2 and max(R).
    """
    r = np.asarray(r, dtype=float).reshape(2)
    if not (math.isfinite(alpha) and alpha > 0.0):
        raise ValueError(f'alpha must be positive and finite, got {alpha!r}')
    if not alpha * alpha > float(np.max(r)):
        raise ValueError(f'alpha^2 must exceed the largest input weight max(R) = '
                         f'{float(np.max(r))!r} (else the game Riccati equation '
                         f'Q + A^T P + P A - P B (R^-1 - alpha^-2 I) B^T P = 0 has no '
                         f'stabilising solution); got alpha = {alpha!r}, '
                         f'alpha^2 = {alpha * alpha!r}')


@dataclasses.dataclass(frozen=True)
class TriggerRule:
    """The event-triggering condition of eq. (25), in the paper's or the guarded form.

    Attributes
    ----------
    form : str
        ``'guarded'`` (default) or ``'paper'``; see the module docstring.
    alpha : float
        H-infinity attenuation level alpha of eq. (19), (23), positive.
    gamma : float
        Zeno guard gamma of eq. (25), the smallest threshold [norm of (m/s, rad/s)], positive.
    threshold_cap : float
        Guarded form: the threshold never exceeds this [same unit]; ``>= gamma``.
    max_inter_event_time : float
        Guarded form: an event fires at the latest this long after the last one [s].
    min_inter_event_time : float
        Both forms: no trigger event before this long after the last event [s], ``>= 0``
        (0: one tick) and below ``max_inter_event_time``.
    """

    form: str = 'guarded'
    alpha: float = 1.2
    gamma: float = 0.02
    threshold_cap: float = 0.1
    max_inter_event_time: float = 2.0
    min_inter_event_time: float = 0.05

    def __post_init__(self) -> None:
        if self.form not in TRIGGER_FORMS:
            raise ValueError(f'trigger_form must be one of {TRIGGER_FORMS}, got {self.form!r}')
        for name in ('alpha', 'gamma', 'threshold_cap', 'max_inter_event_time'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be positive and finite, got {value!r}')
        if self.threshold_cap < self.gamma:
            raise ValueError(f'threshold_cap ({self.threshold_cap!r}) must be at least gamma '
                             f'({self.gamma!r})')
        value = self.min_inter_event_time
        if not (math.isfinite(value) and 0.0 <= value < self.max_inter_event_time):
            raise ValueError(f'min_inter_event_time must lie in [0, max_inter_event_time = '
                             f'{self.max_inter_event_time!r}), got {value!r}')

    def threshold_sq(self, g_v: float, g_w: float) -> float:
        """Squared threshold for ``G^T grad V = (g_v, g_w)``: eq. (25), capped if guarded."""
        thr = paper_threshold_sq(g_v, g_w, self.alpha, self.gamma)
        if self.form == 'guarded':
            cap = self.threshold_cap * self.threshold_cap
            if thr > cap:
                return cap
        return thr

    def check(self, mismatch_sq: float, threshold_sq: float, elapsed: float) -> str | None:
        """Decide one tick: ``'trigger'``, ``'max_interval'`` or None (keep holding).

        None also while ``elapsed < min_inter_event_time`` (use :meth:`held` to tell the two
        apart).

        Parameters
        ----------
        mismatch_sq : float
            ``|e_u|^2 = |u_held - u_now|^2``.
        threshold_sq : float
            From :meth:`threshold_sq`.
        elapsed : float
            Time since the last event ``t - t_k`` [s].
        """
        if elapsed < self.min_inter_event_time:
            return None
        if mismatch_sq >= threshold_sq:
            return 'trigger'
        if self.form == 'guarded' and elapsed >= self.max_inter_event_time:
            return 'max_interval'
        return None

    def held(self, mismatch_sq: float, threshold_sq: float, elapsed: float) -> bool:
        """Return True when (25) fires but ``min_inter_event_time`` has not passed since t_k."""
        return elapsed < self.min_inter_event_time and mismatch_sq >= threshold_sq
