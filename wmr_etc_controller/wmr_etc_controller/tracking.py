"""Tracking error, augmented state and admissible inputs: eq. (2)-(6), (14) and (18).

Everything the controller needs to turn the robot state ``zeta = [x, y, theta]`` and the timed
reference ``zeta'_d(t)`` (the planner's path with its controls ``u*_ss = (v'_d, omega'_d)``)
into the regulation problem of Section III:

- the tracking error ``e = zeta - zeta'_d`` of eq. (3), heading wrapped to (-pi, pi];
- the same error in the reference frame, ``eps = [R(theta'_d)^T (p - p'_d); e_theta]``, which
  the critic basis and the lane barrier use (docs/paper_readings.md: rotation invariant, small);
- the augmented state ``z = [e; zeta'_d]`` and its dynamics (5);
- the steady-state input (4), the admissible sets U_c (6) and U_cmm (14), the half-widths
  ``ubar`` of (18) with a floor, and the non-quadratic input cost R_u of (18) in closed form.

Functions come in two flavours: array functions (numpy, documented shapes) for users and tests,
and ``*_scalar`` functions on plain floats, which the per-tick path of the controller uses
because small fixed-size numpy arrays cost microseconds per operation.

Reference: "Event-Triggered Optimal Control with Safety Guarantees for Obstacle-Avoidant
Navigation of Nonholonomic Robots", Sections III and IV.B.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import numpy.typing as npt

from wmr_common.unicycle import ActuatorLimits, TimedTrajectory, wrap_angle

FloatArray = npt.NDArray[np.float64]

#: Default floor for ubar of eq. (18) [m/s, rad/s]; see :func:`ubar`.
UBAR_FLOOR = 1e-3

_TWO_PI = 2.0 * math.pi


def wrap_scalar(angle: float) -> float:
    """Wrap one angle to (-pi, pi] [rad], as :func:`wmr_common.unicycle.wrap_angle` does."""
    return math.pi - (math.pi - angle) % _TWO_PI


def tracking_error(zeta: npt.ArrayLike, zeta_d: npt.ArrayLike) -> FloatArray:
    """Tracking error ``e = zeta - zeta'_d`` of eq. (3), heading wrapped to (-pi, pi].

    Parameters
    ----------
    zeta, zeta_d : array_like, shape (..., 3)
        Robot and reference states ``[x, y, theta]`` [m, m, rad].

    Returns
    -------
    ndarray, shape (..., 3)
        ``[e_x, e_y, e_theta]`` in the inertial frame [m, m, rad].
    """
    e = np.asarray(zeta, dtype=float) - np.asarray(zeta_d, dtype=float)
    e[..., 2] = wrap_angle(e[..., 2])
    return e


def reference_frame_error(zeta: npt.ArrayLike, zeta_d: npt.ArrayLike) -> FloatArray:
    """Express the error of eq. (3) in the reference frame: ``eps = [R(theta'_d)^T e_p; e_theta]``.

    ``eps[0]`` is the along-track and ``eps[1]`` the cross-track (lateral) error, so that
    ``d_proj = |eps[1]|`` in eq. (15) with ``eta = [-sin theta'_d, cos theta'_d]``.

    Parameters
    ----------
    zeta, zeta_d : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3)
        ``[eps_along, eps_lat, eps_theta]`` [m, m, rad].
    """
    zeta_d = np.asarray(zeta_d, dtype=float)
    e = tracking_error(zeta, zeta_d)
    c, s = np.cos(zeta_d[..., 2]), np.sin(zeta_d[..., 2])
    eps = np.empty_like(e)
    eps[..., 0] = c * e[..., 0] + s * e[..., 1]
    eps[..., 1] = -s * e[..., 0] + c * e[..., 1]
    eps[..., 2] = e[..., 2]
    return eps


def reference_frame_error_scalar(x: float, y: float, theta: float, x_d: float, y_d: float,
                                 theta_d: float) -> tuple[float, float, float]:
    """Plain-float version of :func:`reference_frame_error` (eq. 3 in the reference frame)."""
    c, s = math.cos(theta_d), math.sin(theta_d)
    ex, ey = x - x_d, y - y_d
    return c * ex + s * ey, c * ey - s * ex, wrap_scalar(theta - theta_d)


def augmented_state(zeta: npt.ArrayLike, zeta_d: npt.ArrayLike) -> FloatArray:
    """Augmented state ``z = [e; zeta'_d]`` of eq. (5), shape (..., 6)."""
    zeta_d = np.asarray(zeta_d, dtype=float)
    return np.concatenate([tracking_error(zeta, zeta_d), zeta_d], axis=-1)


def split_augmented_state(z: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Inverse of :func:`augmented_state`: ``(zeta, zeta_d)`` from ``z = [e; zeta_d]``.

    The robot heading is ``e_theta + theta_d`` (not re-wrapped).
    """
    z = np.asarray(z, dtype=float)
    zeta_d = z[..., 3:6]
    return z[..., 0:3] + zeta_d, zeta_d.copy()


def g_matrix(theta: float) -> FloatArray:
    """Control coefficient ``g(zeta)`` of eq. (2), shape (3, 2); ``f(zeta) = 0``."""
    return np.array([[math.cos(theta), 0.0], [math.sin(theta), 0.0], [0.0, 1.0]])


def reference_dynamics(zeta_d: npt.ArrayLike, u_d: npt.ArrayLike) -> FloatArray:
    """Feasible reference dynamics ``h(zeta'_d)`` of eq. (11) (Assumption 1), shape (3,)."""
    zeta_d = np.asarray(zeta_d, dtype=float)
    v_d, w_d = (float(a) for a in np.asarray(u_d, dtype=float))
    return np.array([v_d * math.cos(zeta_d[2]), v_d * math.sin(zeta_d[2]), w_d])


def steady_input(zeta_d: npt.ArrayLike, h_d: npt.ArrayLike) -> FloatArray:
    """Steady-state input of eq. (4): ``u_steady = g^+(zeta'_d) (h(zeta'_d) - f(zeta'_d))``.

    With ``f = 0`` and ``g^T g = I`` the pseudo-inverse is ``g^T``; for a feasible reference
    (Assumption 1, eq. 11) this returns ``(v'_d, omega'_d)`` exactly. The controller takes
    u_steady from the planner's controls at the same time (docs/paper_readings.md); this
    function is the general form, e.g. for a reference given by its velocity.

    Parameters
    ----------
    zeta_d : array_like, shape (3,)
        Reference state [m, m, rad].
    h_d : array_like, shape (3,)
        Reference velocity ``d zeta'_d / dt`` [m/s, m/s, rad/s].

    Returns
    -------
    ndarray, shape (2,)
        ``(v_steady, omega_steady)`` [m/s, rad/s].
    """
    zeta_d = np.asarray(zeta_d, dtype=float)
    return g_matrix(float(zeta_d[2])).T @ np.asarray(h_d, dtype=float)


def augmented_dynamics(z: npt.ArrayLike, u_mm: npt.ArrayLike,
                       u_steady: npt.ArrayLike) -> FloatArray:
    """Right-hand side of eq. (5): ``z' = F(z) + G(z) u_mm`` with ``u = u_mm + u_steady``.

    ``F(z) = [g(e + zeta_d) u_steady - h(zeta_d); h(zeta_d)]``, ``G(z) = [g(e + zeta_d); 0]``
    (``f = 0``), with ``h(zeta_d)`` of eq. (11) at ``u_steady``.

    Parameters
    ----------
    z : array_like, shape (6,)
    u_mm, u_steady : array_like, shape (2,)

    Returns
    -------
    ndarray, shape (6,)
    """
    zeta, zeta_d = split_augmented_state(z)
    h_d = reference_dynamics(zeta_d, u_steady)
    g = g_matrix(float(zeta[2]))
    u = np.asarray(u_mm, dtype=float) + np.asarray(u_steady, dtype=float)
    return np.concatenate([g @ u - h_d, h_d])


def mismatch_box(limits: ActuatorLimits,
                 u_steady: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Return the admissible mismatch set U_cmm of eq. (14) as ``(lower, upper)``, each shape (2,).

    ``u_mm`` in U_cmm  <=>  ``u = u_mm + u_steady`` in U_c of eq. (6).
    """
    u_steady = np.asarray(u_steady, dtype=float)
    return limits.lower - u_steady, limits.upper - u_steady


def ubar_scalar(lower: float, upper: float, u_steady: float,
                floor: float = UBAR_FLOOR) -> tuple[float, bool]:
    """One channel of ``ubar`` of eq. (18) with a floor: ``(ubar_i, floored)``.

    ``ubar_i = min(upper - u_steady, u_steady - lower)``, the distance from u_steady to the
    nearer limit. Inside U_c this is the paper's ``min(|upper - u_s|, |lower - u_s|)``; outside
    it is negative (the paper's absolute values would give a positive, wrong half-width). When
    the value is below ``floor`` (u_steady on or beyond a limit, where (22) would divide by
    zero) ``floor`` is returned and the flag is set (docs/paper_readings.md).
    """
    value = min(upper - u_steady, u_steady - lower)
    if value < floor:
        return floor, True
    return value, False


def ubar(limits: ActuatorLimits, u_steady: npt.ArrayLike,
         floor: float = UBAR_FLOOR) -> tuple[FloatArray, bool]:
    """Half-widths ``ubar = [vbar, omegabar]`` of eq. (18), floored; see :func:`ubar_scalar`.

    Parameters
    ----------
    limits : ActuatorLimits
        U_c of eq. (6).
    u_steady : array_like, shape (2,)
        Steady-state input of eq. (4) [m/s, rad/s].
    floor : float
        Smallest value returned [m/s, rad/s]; must be positive.

    Returns
    -------
    ubar : ndarray, shape (2,)
    floored : bool
        True when either channel was raised to ``floor`` (the caller should warn).
    """
    if not floor > 0.0:
        raise ValueError(f'ubar floor must be positive, got {floor!r}')
    v_s, w_s = (float(a) for a in np.asarray(u_steady, dtype=float))
    vbar, f1 = ubar_scalar(limits.v_min, limits.v_max, v_s, floor)
    wbar, f2 = ubar_scalar(limits.omega_min, limits.omega_max, w_s, floor)
    return np.array([vbar, wbar]), f1 or f2


def input_cost_scalar(u: float, ubar_i: float, r_i: float) -> float:
    """One channel of R_u of eq. (18) in closed form.

    ``2 ubar r int_0^u atanh(xi/ubar) dxi = 2 ubar r [u atanh(u/ubar) + (ubar/2) ln(1 -
    u^2/ubar^2)]``, evaluated as ``ubar^2 r [(1 + x) ln(1 + x) + (1 - x) ln(1 - x)]`` with
    ``x = u/ubar``, which has no cancellation. ``|x| >= 1`` is clamped to the finite limit
    ``2 ubar^2 r ln 2`` (the cost is bounded; docs/paper_readings.md).
    """
    x = u / ubar_i
    if x < 0.0:
        x = -x
    if x >= 1.0:
        return 2.0 * ubar_i * ubar_i * r_i * math.log(2.0)
    return ubar_i * ubar_i * r_i * ((1.0 + x) * math.log1p(x) + (1.0 - x) * math.log1p(-x))


def input_cost(u_mm: npt.ArrayLike, ubar_: npt.ArrayLike, r: npt.ArrayLike) -> float:
    """Non-quadratic input cost R_u of eq. (18), closed form (see :func:`input_cost_scalar`).

    Near zero it is ``u_mm^T R u_mm``; it is bounded above by ``2 ln 2 sum_i r_i ubar_i^2``.

    Parameters
    ----------
    u_mm : array_like, shape (2,)
        Mismatch input ``u - u_steady`` [m/s, rad/s].
    ubar_ : array_like, shape (2,)
        Half-widths of eq. (18) [m/s, rad/s], positive.
    r : array_like, shape (2,)
        Diagonal of R, positive.

    Returns
    -------
    float
    """
    u_mm = np.asarray(u_mm, dtype=float).reshape(2)
    ubar_ = np.asarray(ubar_, dtype=float).reshape(2)
    r = np.asarray(r, dtype=float).reshape(2)
    return sum(input_cost_scalar(float(u_mm[i]), float(ubar_[i]), float(r[i])) for i in range(2))


def trajectory_from_waypoints(points: Sequence[Sequence[float]], speed: float,
                              theta0: float | None = None) -> TimedTrajectory:
    """Build a unicycle-feasible timed trajectory through 2-D waypoints at constant speed.

    Each segment is the circular arc (constant ``v = speed``, ``omega``) that leaves waypoint k
    with the heading reached so far and ends exactly on waypoint k + 1; the trajectory is
    their exact roll-out, so Assumption 1 (eq. 11) holds literally. Used when the reference is
    a ``nav_msgs/Path`` with a nominal speed (``reference_source = 'path'``). A path that is
    itself a unicycle roll-out (the planner's ``plan``), started with its own initial heading,
    is reproduced exactly. A polyline with corners is not: the heading mismatch at a corner
    makes the following arcs alternate about the segments (bounded, not decaying), so densify
    such paths or send a ``wmr_interfaces/Trajectory`` instead.

    Parameters
    ----------
    points : sequence of (x, y), at least 2 distinct points [m]
    speed : float
        Nominal speed along the path [m/s]; positive.
    theta0 : float, optional
        Initial heading [rad]; default: the direction of the first segment.

    Returns
    -------
    TimedTrajectory
    """
    if not (math.isfinite(speed) and speed > 0.0):
        raise ValueError(f'nominal speed must be positive, got {speed!r}')
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if not np.all(np.isfinite(pts)):
        raise ValueError('waypoints contain NaN or infinite values')
    keep = np.concatenate([[True], np.hypot(*np.diff(pts, axis=0).T) > 1e-9])
    pts = pts[keep]
    if pts.shape[0] < 2:
        raise ValueError(f'need at least 2 distinct waypoints, got {pts.shape[0]}')
    theta = (math.atan2(pts[1, 1] - pts[0, 1], pts[1, 0] - pts[0, 0])
             if theta0 is None else float(theta0))
    start = theta
    controls, durations = [], []
    for k in range(pts.shape[0] - 1):
        dx, dy = pts[k + 1] - pts[k]
        chord = math.hypot(dx, dy)
        # Half the turning angle of the arc is the angle of the chord from the heading.
        half = wrap_scalar(math.atan2(dy, dx) - theta)
        if abs(half) > math.pi / 2.0 - 1e-6:
            raise ValueError(f'waypoint {k + 1} lies behind the heading at waypoint {k}; '
                             'a forward arc cannot reach it')
        turn = 2.0 * half
        length = chord if abs(half) < 1e-9 else chord * half / math.sin(half)
        dt = length / speed
        controls.append((speed, turn / dt))
        durations.append(dt)
        theta += turn
    t = np.concatenate([[0.0], np.cumsum(durations)])
    return TimedTrajectory.from_rollout(t, [pts[0, 0], pts[0, 1], start], controls)
