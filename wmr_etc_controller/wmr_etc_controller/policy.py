"""Saturated policy (22)/(24), worst-case sampling error (23) and the event trigger (25).

With ``G^T grad V`` written ``(g_v, g_w)`` (see :meth:`critic.Critic.control_gradient`)::

    u_mm*  = -ubar * tanh(G^T grad V / (2 ubar r))                    (22)  elementwise
    e_u^*  = G^T grad V / (2 alpha^2)                                  (23)
    u_es   = u_mm*(z_es) + u_steady(zeta_ds)                           (24)
    event  iff  |e_u|^2 >= max(gamma^2, |G^T grad V|^2 / (4 alpha^4))  (25)

where ``e_u = u_held - u_now`` compares the held command with the one the policy would give
now (current state, current weights, current u_steady; PAPER_NOTES), evaluated every tick.
Between events the command is held (zero-order hold), reference value included.

Trigger forms (:data:`TRIGGER_FORMS`):

- ``'paper'``: eq. (25) as written. Its threshold grows without bound with ``|G^T grad V|``
  while ``|e_u|`` can never exceed the size of the input box, so with a large error, or near
  the lane edge where the barrier gradient is large, no event can fire: the robot runs on an
  old command exactly when feedback matters most ("lock-out", PAPER_NOTES).
- ``'guarded'`` (default): the same threshold capped at ``threshold_cap`` (below the smallest
  width of the input box, so one channel swinging across its range always fires), plus a
  longest allowed time between events ``max_inter_event_time``. It can never lock out: the
  held command never differs from the current policy by more than the cap for more than one
  tick, and a command is never older than ``max_inter_event_time``.

In both forms gamma > 0 keeps the threshold away from zero (the Zeno guard of eq. 25); the
trigger is evaluated once per tick, so two events are never closer than one tick.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import numpy.typing as npt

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


def event_sampled_control(control_gradient_es: npt.ArrayLike, ubar_es: npt.ArrayLike,
                          r: npt.ArrayLike, u_steady_es: npt.ArrayLike) -> FloatArray:
    """Event-sampled control of eq. (24): ``u_es = u_mm*(z_es) + u_steady(zeta_ds)``, (2,).

    All arguments are taken at the last event t_k and held until the next one.
    """
    return (saturated_policy(control_gradient_es, ubar_es, r)
            + np.asarray(u_steady_es, dtype=float).reshape(2))


def paper_threshold_sq(g_v: float, g_w: float, alpha: float, gamma: float) -> float:
    """Squared threshold of eq. (25): ``max(gamma^2, (g_v^2 + g_w^2) / (4 alpha^4))``."""
    a2 = alpha * alpha
    return max(gamma * gamma, (g_v * g_v + g_w * g_w) / (4.0 * a2 * a2))


def validate_attenuation(alpha: float, r: npt.ArrayLike) -> None:
    """Reject an attenuation level alpha (eq. 19) with ``alpha^2 <= min r_i`` (PAPER_NOTES).

    For small signals ``|u_mm| ~ |G^T grad V| / (2 r)`` (eq. 22) against the threshold
    ``|G^T grad V| / (2 alpha^2)`` (eq. 25): if ``alpha^2 <= min r_i`` a held command with no
    correction can never be refreshed, whatever the error. (``alpha^2 > max r_i`` makes it
    refreshable for an error in any direction.)
    """
    r = np.asarray(r, dtype=float).reshape(2)
    if not (math.isfinite(alpha) and alpha > 0.0):
        raise ValueError(f'alpha must be positive and finite, got {alpha!r}')
    if not alpha * alpha > float(np.min(r)):
        raise ValueError(f'alpha^2 must exceed the smallest input weight min(R) = '
                         f'{float(np.min(r))!r} (else the trigger of eq. 25 may never fire); '
                         f'got alpha = {alpha!r}, alpha^2 = {alpha * alpha!r}')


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
    """

    form: str = 'guarded'
    alpha: float = 1.2
    gamma: float = 0.02
    threshold_cap: float = 0.1
    max_inter_event_time: float = 2.0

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

        Parameters
        ----------
        mismatch_sq : float
            ``|e_u|^2 = |u_held - u_now|^2``.
        threshold_sq : float
            From :meth:`threshold_sq`.
        elapsed : float
            Time since the last event ``t - t_k`` [s].
        """
        if mismatch_sq >= threshold_sq:
            return 'trigger'
        if self.form == 'guarded' and elapsed >= self.max_inter_event_time:
            return 'max_interval'
        return None
