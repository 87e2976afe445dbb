"""Baselines run in the same code as the event-triggered controller.

- Periodic: the saturated policy (22)/(24) applied at every tick (an event every tick); it is
  :class:`~wmr_etc_controller.controller.EtcController` with ``mode='periodic'``.
- Kanayama: the classical tracking law of Y. Kanayama, Y. Kimura, F. Miyazaki and T. Noguchi,
  "A stable tracking control method for an autonomous mobile robot", Proc. IEEE ICRA 1990,
  pp. 384-389 (eq. 3 there), applied at every tick and clipped to U_c of eq. (6). The error
  posture is expressed in the robot frame::

      [x_e, y_e, theta_e] = T(theta) (zeta_r - zeta),  T = rotation by -theta (theta_e wrapped)
      v     = v_r cos(theta_e) + K_x x_e
      omega = omega_r + v_r (K_y y_e + K_theta sin(theta_e))
"""

from __future__ import annotations

import dataclasses
import math

from wmr_etc_controller.tracking import wrap_scalar


@dataclasses.dataclass(frozen=True)
class KanayamaGains:
    """Gains of the Kanayama et al. (1990) law.

    Attributes
    ----------
    k_x : float
        Along-track gain K_x [1/s], positive.
    k_y : float
        Cross-track gain K_y [1/m^2], positive.
    k_theta : float
        Heading gain K_theta [1/m], positive. ``K_theta = 2 sqrt(K_y)`` damps the linearised
        lateral loop critically (``s^2 + v_r K_theta s + v_r^2 K_y``).
    """

    k_x: float = 1.0
    k_y: float = 4.0
    k_theta: float = 4.0

    def __post_init__(self) -> None:
        for name in ('k_x', 'k_y', 'k_theta'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'kanayama {name} must be positive and finite, got {value!r}')


def kanayama_control(x: float, y: float, theta: float, x_r: float, y_r: float,
                     theta_r: float, v_r: float, omega_r: float,
                     gains: KanayamaGains) -> tuple[float, float]:
    """Kanayama et al. (1990) eq. (3): ``(v, omega)`` before clipping to U_c.

    Parameters
    ----------
    x, y, theta : float
        Robot pose [m, m, rad].
    x_r, y_r, theta_r : float
        Reference pose zeta'_d [m, m, rad].
    v_r, omega_r : float
        Reference controls ``u_steady`` of eq. (4) [m/s, rad/s].
    gains : KanayamaGains

    Returns
    -------
    (v, omega) : tuple of floats [m/s, rad/s]
    """
    c, s = math.cos(theta), math.sin(theta)
    dx, dy = x_r - x, y_r - y
    x_e = c * dx + s * dy
    y_e = -s * dx + c * dy
    th_e = wrap_scalar(theta_r - theta)
    v = v_r * math.cos(th_e) + gains.k_x * x_e
    omega = omega_r + v_r * (gains.k_y * y_e + gains.k_theta * math.sin(th_e))
    return v, omega
