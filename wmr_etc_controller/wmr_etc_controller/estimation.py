"""Odometry filtering and input-bias estimation: integral action against constant disturbance.

The controller knows the command it holds, so it predicts the pose by the exact unicycle arc
(eq. 1) of that command plus the current bias estimate, and corrects the prediction with the
odometry sample (an alpha-beta observer in the robot frame)::

    pose^- = step_exact(pose^+, v_c + b_v, omega_c + b_w, dt)          prediction, eq. (1)
    r      = R(theta^-)^T (p_meas - p^-),  r_theta = wrap(theta_meas - theta^-)
    pose^+ = pose^- + alpha [R(theta^-) r; r_theta]                     correction
    b_v   += beta r_along / dt,   b_w += beta r_theta / dt              bias (integral) update

Under a constant input bias the innovation has zero mean only when ``b`` equals the bias, so
``b`` integrates the innovation to it; the controller then sends ``u - b`` and the robot
executes ``u``: integral action. With ``beta = alpha^2 / 4`` the error dynamics of each
channel are critically damped (both poles at ``1 - alpha/2``). The same filter attenuates white
odometry noise (its variance by about ``alpha`` for small ``alpha``), so the trigger (25) does
not chatter on noise. ``alpha = 0`` switches the observer off (the raw pose is used).
"""

from __future__ import annotations

import math
from typing import Sequence

from wmr_etc_controller.tracking import wrap_scalar


def arc_scalar(x: float, y: float, theta: float, v: float, omega: float,
               dt: float) -> tuple[float, float, float]:
    """Plain-float exact unicycle arc of eq. (1), as :func:`wmr_common.unicycle.step_exact`."""
    phi = omega * dt
    if abs(phi) < 1e-6:
        a, b = 1.0 - phi * phi / 6.0, 0.5 * phi
    else:
        a, b = math.sin(phi) / phi, (1.0 - math.cos(phi)) / phi
    co, si = math.cos(theta), math.sin(theta)
    s = v * dt
    return x + s * (co * a - si * b), y + s * (si * a + co * b), theta + phi


class BiasObserver:
    """The alpha-beta pose observer with input-bias states of the module docstring.

    Parameters
    ----------
    alpha : float
        Pose correction gain in [0, 1); 0 = off (raw odometry, no bias estimate).
    beta : float
        Bias gain in [0, alpha); 0 = no bias estimate (filtering only).
    bias_bound_v, bias_bound_omega : float
        The estimate is clipped to ``+-`` these [m/s, rad/s]; ``inf`` = no clip.
    """

    def __init__(self, alpha: float, beta: float, bias_bound_v: float = math.inf,
                 bias_bound_omega: float = math.inf) -> None:
        if not (math.isfinite(alpha) and 0.0 <= alpha < 1.0):
            raise ValueError(f'observer_gain must lie in [0, 1), got {alpha!r}')
        if not (math.isfinite(beta) and 0.0 <= beta and (beta < alpha or beta == 0.0)):
            raise ValueError(f'bias_gain must lie in [0, observer_gain), got {beta!r}')
        self.alpha = float(alpha)
        self.beta = float(beta)
        self.bound_v = float(bias_bound_v)
        self.bound_w = float(bias_bound_omega)
        self.reset()

    @property
    def enabled(self) -> bool:
        """True when the observer filters the pose."""
        return self.alpha > 0.0

    def reset(self, keep_bias: bool = False) -> None:
        """Forget the pose (the next sample is taken as it is); optionally keep the bias."""
        self._pose: list[float] | None = None
        self._t = 0.0
        if not keep_bias:
            self.bias_v = 0.0
            self.bias_w = 0.0

    def update(self, t: float, pose: Sequence[float],
               command: tuple[float, float]) -> tuple[float, float, float]:
        """Fuse the odometry ``pose`` at time ``t`` [s]; ``command`` was held since the last call.

        Returns the filtered pose ``(x, y, theta)`` (theta continuous with the measurement).
        """
        x_m, y_m, th_m = float(pose[0]), float(pose[1]), float(pose[2])
        est = self._pose
        dt = t - self._t
        if not self.enabled:
            return x_m, y_m, th_m
        if est is None or not dt > 0.0:
            self._pose = [x_m, y_m, th_m]
            self._t = t
            return x_m, y_m, th_m
        px, py, pth = arc_scalar(est[0], est[1], est[2], command[0] + self.bias_v,
                                 command[1] + self.bias_w, dt)
        co, si = math.cos(pth), math.sin(pth)
        ex, ey = x_m - px, y_m - py
        r_along = co * ex + si * ey
        r_th = wrap_scalar(th_m - pth)
        a = self.alpha
        x, y = px + a * ex, py + a * ey
        # Keep theta on the measurement's branch (odometry headings are wrapped).
        th = th_m - (1.0 - a) * r_th
        if self.beta > 0.0:
            g = self.beta / dt
            self.bias_v = min(max(self.bias_v + g * r_along, -self.bound_v), self.bound_v)
            self.bias_w = min(max(self.bias_w + g * r_th, -self.bound_w), self.bound_w)
        self._pose = [x, y, th]
        self._t = t
        return x, y, th
