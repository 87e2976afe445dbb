"""A control-barrier safety filter on every command: the lane and every obstacle (issue 11).

The lane barrier of the paper (15) depends on position only, so it cannot steer a unicycle
(relative degree two in omega; docs/paper_readings.md). The filter puts the barriers on the
look-ahead point ``q = p + l [cos theta, sin theta]``, whose velocity is an invertible map of
the input::

    q' = M(theta) u,   M = [[cos theta, -l sin theta], [sin theta, l cos theta]],   u = (v, omega)

Barriers (each >= 0 on the safe set; tightened by ``l`` because ``|p - q| = l``, so that
``h(q) >= 0`` keeps the robot's *centre* safe):

- obstacle j:  ``h_j = |q - c_j| - (R_j + r + eps_s + l)``, so ``|p - c_j| >= R_j + r + eps_s``
  (``r`` the robot radius, ``eps_s`` the parameter ``safety_margin``);
- lane:        ``h_left = (r_hw - l) - d(q)`` and ``h_right = (r_hw - l) + d(q)``, with ``d`` the
  signed distance of q from the tracked path (the orthogonal projection of
  :class:`~wmr_common.lane.LanePath`), so ``|d(p)| <= r_hw``.

Each is enforced as the CBF condition ``h' >= -k_alpha h`` (class-K ``alpha(h) = k_alpha h``),
with ``h' = a^T u``, ``a = M^T grad_q h``, made robust:

    a^T u >= -k_alpha (h - e_h) + |a_v| dbar_v + |a_w| dbar_w + m_tick          (S)

- ``dbar`` from ``disturbance_bound_v/omega``: an input disturbance ``|d_i| <= dbar_i`` changes
  ``h'`` by at most ``|a|^T dbar`` (``<= |L_g h| |dbar|``);
- ``e_h = e_xy + l e_theta`` from ``odom_error_xy/theta``: the measured pose is that close to
  the true one, so the true ``h`` is at least ``h - e_h``; the error of ``a`` adds
  ``(e_theta + 2 e_h / rho) s`` to ``m_tick`` (``s`` the largest ``|q'|``, ``rho`` the radius);
- ``m_tick = T (s^2 kappa + omega_abs s)`` covers one sampling period ``T`` of motion under a
  held command: along the motion ``|d(a^T u)/dt| <= |q'|^2 kappa + |omega| |q'|`` with
  ``kappa = 1/rho`` for an obstacle and the path's curvature for the lane.

Moving obstacles (issue 12): obstacle j's centre moves at a constant velocity ``c_j'``
(``vx, vy`` of :class:`~wmr_common.unicycle.CircleObstacle`), ``c_j(t) = c_j + c_j' (t -
t_j)`` with ``(x, y)`` given at reference time ``t_j``; every tick uses the centre *predicted*
at that tick's reference time. Then ``h_j' = n^T (q' - c_j') = a^T u - n^T c_j'``, so (S) gains
``+ n^T c_j'`` on the right, and the relative speed ``s + |c_j'|`` replaces ``s`` where it bounds
``|q' - c_j'|`` (``m_tick = T ((s + |c'|)^2 kappa + omega_abs s)``, the odometry term
``e_theta s + 2 e_h (s + |c'|) / rho``, and the reach beyond which a row is skipped).

Then, for a true disturbance and odometry error within their bounds and a command held for at
most one period ``T`` before it is checked again, no barrier that is non-negative (minus its
margin) at a tick becomes negative before the next one, and a barrier below its margin is
driven up; so the robot's centre stays in the lane and ``eps_s`` clear of every obstacle.

The QP ``min (u - u_nom)^T diag(R) (u - u_nom)`` over the full input box U_c of eq. (6) (not
the symmetric ubar of eq. 18: slowing down, stopping and reversing are allowed) subject to (S)
is two-dimensional and solved exactly by enumeration of its active set: the nominal input if
it is feasible; else the projection onto a violated constraint (optimal if feasible, since the
feasible set lies in that half-plane); else the best feasible vertex formed by a violated
constraint and another one (at the optimum at least one active constraint is violated by the
nominal input). No generic solver runs per tick. When no input in the box satisfies (S), the
filter brakes (``v`` = the box value nearest 0) and turns the way that maximises the smallest
normalised slack, and reports it (``feasible = False``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

from wmr_common.lane import LanePath
from wmr_common.unicycle import ActuatorLimits

# Feasibility tolerance of the QP [m/s].
_TOL = 1e-9


@dataclasses.dataclass(frozen=True)
class SafetyConfig:
    """Settings of :class:`SafetyFilter` (SI units).

    Attributes
    ----------
    limits : ActuatorLimits
        The input box U_c of eq. (6).
    weights : tuple of 2 floats
        ``diag(R)`` of the QP's distance to the nominal input, positive.
    look_ahead : float
        ``l`` [m], > 0.
    safety_margin : float
        ``eps_s`` [m], >= 0: the clearance kept from every obstacle's edge by the robot disc.
    robot_radius : float
        ``r`` [m], >= 0.
    lane_half_width : float
        ``r_hw`` [m]; the lane barrier is used only if ``r_hw > l`` and a lane is set.
    cbf_rate : float
        ``k_alpha`` of ``alpha(h) = k_alpha h`` [1/s], > 0.
    disturbance_bound_v, disturbance_bound_omega : float
        ``dbar`` [m/s, rad/s], >= 0.
    odom_error_xy, odom_error_theta : float
        Bound on the odometry pose error [m, rad], >= 0.
    sampling_period : float
        ``T``, the longest time a held command runs before it is checked again [s], > 0.
    hold_margin : float
        Extra slack [m/s] a *modified* command gets in (S), so that it stays valid for a few
        ticks instead of failing the held-command check on the next one (fewer events);
        dropped when it makes the QP infeasible. >= 0.
    """

    limits: ActuatorLimits = ActuatorLimits()
    weights: tuple[float, float] = (1.0, 0.01)
    look_ahead: float = 0.05
    safety_margin: float = 0.02
    robot_radius: float = 0.2
    lane_half_width: float = 0.4
    cbf_rate: float = 10.0
    disturbance_bound_v: float = 0.1
    disturbance_bound_omega: float = 0.3
    odom_error_xy: float = 0.005
    odom_error_theta: float = 0.01
    sampling_period: float = 0.02
    hold_margin: float = 0.05

    def __post_init__(self) -> None:
        for name in ('look_ahead', 'cbf_rate', 'sampling_period'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be positive and finite, got {value!r}')
        for name in ('safety_margin', 'robot_radius', 'lane_half_width', 'disturbance_bound_v',
                     'disturbance_bound_omega', 'odom_error_xy', 'odom_error_theta',
                     'hold_margin'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'{name} must be >= 0 and finite, got {value!r}')
        w = tuple(float(x) for x in self.weights)
        if len(w) != 2 or not all(math.isfinite(x) and x > 0.0 for x in w):
            raise ValueError(f'weights must be 2 positive numbers, got {self.weights!r}')
        object.__setattr__(self, 'weights', w)


@dataclasses.dataclass(frozen=True)
class FilterResult:
    """One solution of the safety QP.

    Attributes
    ----------
    v, omega : float
        The safe command [m/s, rad/s].
    feasible : bool
        False when no input in the box satisfies every constraint (brake and turn away).
    modified : bool
        True when the command differs from the nominal one.
    min_h : float
        Smallest barrier value (minus its odometry margin) at this state [m] (inf: none).
    active : str
        Name of the most violated barrier of the nominal input ('' when none): 'lane left',
        'lane right' or 'obstacle <j>'.
    """

    v: float
    omega: float
    feasible: bool
    modified: bool
    min_h: float
    active: str = ''


class SafetyFilter:
    """The safety filter of the module docstring: build the constraints, check, solve.

    Call :meth:`build` once per tick with the measured pose; then :meth:`slack` checks a
    command (the held one, or the nominal one) and :meth:`solve` filters one.

    Parameters
    ----------
    config : SafetyConfig
    """

    def __init__(self, config: SafetyConfig) -> None:
        self.config = config
        lim = config.limits
        self._sv, self._sw = (math.sqrt(x) for x in config.weights)
        # Box rows in the scaled coordinates w = (sqrt(R_v) v, sqrt(R_w) omega): a^T w >= b.
        self._box = [(1.0, 0.0, self._sv * lim.v_min), (-1.0, 0.0, -self._sv * lim.v_max),
                     (0.0, 1.0, self._sw * lim.omega_min), (0.0, -1.0, -self._sw * lim.omega_max)]
        l_ = config.look_ahead
        dv, dw = config.disturbance_bound_v, config.disturbance_bound_omega
        v_abs = max(abs(lim.v_min), abs(lim.v_max)) + dv
        self._w_abs = max(abs(lim.omega_min), abs(lim.omega_max)) + dw
        self._s = math.hypot(v_abs, l_ * self._w_abs)      # largest |q'| [m/s]
        self._s0 = math.hypot(v_abs - dv, l_ * (self._w_abs - dw))
        self._e_h = config.odom_error_xy + l_ * config.odom_error_theta
        self._obstacles: list[tuple[float, float, float, float, float, str, float, float,
                                    float]] = []
        self._lane: LanePath | None = None
        self._lane_kappa = 0.0
        self._lane_margin = self._margin(0.0, 0.0)
        self._lane_h0 = config.lane_half_width - l_
        # Constraint rows of the current tick, in (v, omega): a_v v + a_w omega >= b.
        self._rows: list[tuple[float, float, float, str]] = []
        self.min_h = math.inf
        self.built = False

    # -- the environment -----------------------------------------------------------------

    def _margin(self, kappa: float, rho: float, speed: float = 0.0) -> float:
        """One period of motion and the gradient's odometry error, ``m_tick`` of (S).

        ``speed``: the obstacle's ``|c'|`` [m/s] (0 for the lane and still obstacles).
        """
        cfg = self.config
        s = self._s
        rel = s + speed
        tick = cfg.sampling_period * (rel * rel * kappa + self._w_abs * s)
        odo = cfg.odom_error_theta * s + (2.0 * self._e_h * rel / rho if rho > 0.0 else 0.0)
        return tick + odo

    def set_obstacles(self, obstacles: Sequence[Sequence[float]]) -> None:
        """Set the obstacles (replaces the previous set).

        Rows ``(x, y, R)`` [m], ``(x, y, R, vx, vy)`` [m/s] or ``(x, y, R, vx, vy, t)``: centre
        ``(x, y)`` at reference time ``t`` [s] (default 0), moving at ``(vx, vy)`` (default 0).
        """
        cfg = self.config
        rows: list[tuple[float, float, float, float, float, str, float, float, float]] = []
        for ob in obstacles:
            if len(ob) not in (3, 5, 6):
                raise ValueError(f'obstacle must be (x, y, R), (x, y, R, vx, vy) or (x, y, R, '
                                 f'vx, vy, t), got {ob!r}')
            x, y, radius = float(ob[0]), float(ob[1]), float(ob[2])
            vx, vy = (float(ob[3]), float(ob[4])) if len(ob) >= 5 else (0.0, 0.0)
            t_ref = float(ob[5]) if len(ob) == 6 else 0.0
            if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(radius)
                    and radius > 0.0):
                raise ValueError(f'obstacle must be finite (x, y, R) with R > 0, got {ob!r}')
            if not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(t_ref)):
                raise ValueError(f'obstacle velocity and time must be finite, got {ob!r}')
            speed = math.hypot(vx, vy)
            inflated = radius + cfg.robot_radius + cfg.safety_margin + cfg.look_ahead
            margin = self._margin(1.0 / inflated, inflated, speed)
            # Beyond this distance of q no input in the box can violate (S): skip the row.
            reach = (inflated + self._e_h + (self._s0 + speed + cfg.disturbance_bound_v
                                             + cfg.look_ahead * cfg.disturbance_bound_omega
                                             + margin) / cfg.cbf_rate)
            rows.append((x, y, inflated, margin, reach * reach, f'obstacle {len(rows)}', vx, vy,
                         t_ref))
        self._obstacles = rows

    def obstacle_centres(self, time: float) -> list[tuple[float, float]]:
        """Return the obstacles' centres at reference time ``time`` [s] (constant velocity)."""
        return [(x + vx * (time - t_ref), y + vy * (time - t_ref))
                for x, y, _, _, _, _, vx, vy, t_ref in self._obstacles]

    @property
    def obstacle_count(self) -> int:
        """Number of obstacles the filter knows."""
        return len(self._obstacles)

    def set_lane(self, lane: LanePath | None, curvature: float = 0.0) -> None:
        """Set the lane: the tracked path (None: no lane barrier) and its largest curvature."""
        if lane is not None and not lane.valid:
            lane = None
        self._lane = lane if self._lane_h0 > 0.0 else None
        kappa = abs(float(curvature))
        if self._lane_h0 > 0.0 and kappa * self.config.lane_half_width < 0.9:
            kappa = kappa / (1.0 - kappa * self.config.lane_half_width)
        self._lane_kappa = kappa
        self._lane_margin = self._margin(kappa, 1.0 / kappa if kappa > 0.0 else 0.0)

    # -- per tick ------------------------------------------------------------------------

    def build(self, x: float, y: float, theta: float, time: float = 0.0) -> float:
        """Form the constraints (S) at the measured pose; return the smallest ``h - e_h`` [m].

        ``time`` is the reference time, a hint for the lane projection.
        """
        cfg = self.config
        l_ = cfg.look_ahead
        co, si = math.cos(theta), math.sin(theta)
        qx, qy = x + l_ * co, y + l_ * si
        k = cfg.cbf_rate
        dv, dw = cfg.disturbance_bound_v, cfg.disturbance_bound_omega
        e_h = self._e_h
        rows = []
        min_h = math.inf
        for cx, cy, inflated, margin, reach_sq, name, vx, vy, t_ref in self._obstacles:
            if vx != 0.0 or vy != 0.0:
                cx += vx * (time - t_ref)
                cy += vy * (time - t_ref)
            rx, ry = qx - cx, qy - cy
            dist_sq = rx * rx + ry * ry
            dist = math.sqrt(dist_sq)
            h = dist - inflated - e_h
            if h < min_h:
                min_h = h
            if dist_sq >= reach_sq:
                continue
            nx, ny = (rx / dist, ry / dist) if dist > 0.0 else (co, si)
            a_v = nx * co + ny * si
            a_w = l_ * (ny * co - nx * si)
            rows.append((a_v, a_w, -k * h + abs(a_v) * dv + abs(a_w) * dw + margin
                         + nx * vx + ny * vy, name))
        lane = self._lane
        if lane is not None:
            d, heading = lane.project(qx, qy, time)
            # grad_q d is the path's left normal at the projection point.
            nx, ny = -math.sin(heading), math.cos(heading)
            g_v = nx * co + ny * si
            g_w = l_ * (ny * co - nx * si)
            margin = self._lane_margin
            for sign in (-1.0, 1.0):            # h_left = h0 - d, h_right = h0 + d
                h = self._lane_h0 + sign * d - e_h
                if h < min_h:
                    min_h = h
                a_v, a_w = sign * g_v, sign * g_w
                rows.append((a_v, a_w, -k * h + abs(a_v) * dv + abs(a_w) * dw + margin,
                             'lane left' if sign < 0.0 else 'lane right'))
        self._rows = rows
        self.min_h = min_h
        self.built = True
        return min_h

    @property
    def constraints(self) -> list[tuple[float, float, float, str]]:
        """The rows ``(a_v, a_w, b, name)`` of (S) at the last :meth:`build`: ``a^T u >= b``."""
        return list(self._rows)

    def slack(self, v: float, omega: float) -> float:
        """Smallest ``a^T u - b`` of (S) for the command ``(v, omega)`` [m/s]; >= 0 is safe.

        The per-tick check of a held command (``inf`` without constraints).
        """
        worst = math.inf
        for a_v, a_w, b, _ in self._rows:
            s = a_v * v + a_w * omega - b
            if s < worst:
                worst = s
        return worst

    def solve(self, v_nom: float, w_nom: float) -> FilterResult:
        """Return the command in U_c nearest ``(v_nom, w_nom)`` (``diag(R)``) satisfying (S).

        The nominal command is first clipped into the box. Exact active-set enumeration (see
        the module docstring); brakes and turns away when infeasible.
        """
        lim = self.config.limits
        v0 = min(max(v_nom, lim.v_min), lim.v_max)
        w0 = min(max(w_nom, lim.omega_min), lim.omega_max)
        rows = self._rows
        worst, active = -_TOL, ''
        for a_v, a_w, b, name in rows:
            s = (a_v * v0 + a_w * w0 - b) / math.hypot(a_v, a_w)
            if s < worst:
                worst, active = s, name
        if not active:
            return FilterResult(v0, w0, True, v0 != v_nom or w0 != w_nom, self.min_h)
        margin = self.config.hold_margin
        for extra in ((margin, 0.0) if margin > 0.0 else (0.0,)):
            solution = self._active_set(v0, w0, extra)
            if solution is not None:
                return FilterResult(solution[0], solution[1], True, True, self.min_h, active)
        v, w = self._brake_and_turn()
        return FilterResult(v, w, False, True, self.min_h, active)

    def _active_set(self, v0: float, w0: float, extra: float) -> tuple[float, float] | None:
        """Exact 2-D QP by active-set enumeration (module docstring); None if infeasible."""
        sv, sw = self._sv, self._sw
        # Scaled coordinates w = (sv v, sw omega); rows a^T w >= b with a = (a_v/sv, a_w/sw).
        lines = [(a_v / sv, a_w / sw, b + extra) for a_v, a_w, b, _ in self._rows] + self._box
        p0, p1 = sv * v0, sw * w0
        violated = [i for i, (a0, a1, b) in enumerate(lines) if a0 * p0 + a1 * p1 < b - _TOL]
        for i in violated:
            a0, a1, b = lines[i]
            t = (b - a0 * p0 - a1 * p1) / (a0 * a0 + a1 * a1)
            c0, c1 = p0 + t * a0, p1 + t * a1
            if self._feasible(lines, c0, c1):
                return c0 / sv, c1 / sw
        best = None
        best_d = math.inf
        for i in violated:
            a0, a1, b = lines[i]
            for j, (e0, e1, f) in enumerate(lines):
                if j == i:
                    continue
                det = a0 * e1 - a1 * e0
                if abs(det) < 1e-12:
                    continue
                c0 = (b * e1 - a1 * f) / det
                c1 = (a0 * f - b * e0) / det
                dist = (c0 - p0) ** 2 + (c1 - p1) ** 2
                if dist < best_d and self._feasible(lines, c0, c1):
                    best, best_d = (c0, c1), dist
        if best is not None:
            return best[0] / sv, best[1] / sw
        return None

    @staticmethod
    def _feasible(lines: list[tuple[float, float, float]], c0: float, c1: float) -> bool:
        for a0, a1, b in lines:
            if a0 * c0 + a1 * c1 < b - 1e-7:
                return False
        return True

    def _brake_and_turn(self) -> tuple[float, float]:
        """Brake and turn away when (S) is infeasible.

        The box speed nearest 0, and the turn rate that maximises the smallest normalised
        slack (a concave piecewise-linear function of omega).
        """
        lim = self.config.limits
        v = min(max(0.0, lim.v_min), lim.v_max)
        # slack_j(omega) = (a_v v + a_w omega - b) / |a| = p_j + q_j omega.
        lines = []
        for a_v, a_w, b, _ in self._rows:
            norm = math.hypot(a_v, a_w)
            lines.append(((a_v * v - b) / norm, a_w / norm))
        candidates = [lim.omega_min, lim.omega_max, 0.0]
        for i, (p_i, q_i) in enumerate(lines):
            for p_j, q_j in lines[i + 1:]:
                if abs(q_i - q_j) > 1e-12:
                    w = (p_j - p_i) / (q_i - q_j)
                    if lim.omega_min < w < lim.omega_max:
                        candidates.append(w)
        best_w, best = 0.0, -math.inf
        for w in candidates:
            value = min((p + q * w for p, q in lines), default=math.inf)
            if value > best + 1e-12:
                best_w, best = w, value
        return v, best_w
