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
is two-dimensional and solved exactly (:mod:`wmr_safety.active_set`): in the scaled
coordinates ``(sqrt(R_v) v, sqrt(R_w) omega)`` it is the projection of the nominal input
onto a polygon, whose optimum is the nominal input, its projection onto one line or a
vertex of two; the dual active-set method finds it in a few passes over the rows, and
returns the same point as the enumeration of those candidates. No generic solver runs per
tick.

The kept set and its guarantee (issue 22; docs/safety.md is the long form)
---------------------------------------------------------------------------
Assumptions, each a declared parameter or a property of the base:

- (A1) input box: every command is applied inside U_c (``limits``) within one physics step
  (no rate limit; the simulator's default ``accel_v_max = 0``);
- (A2) disturbance: the true input is ``u + d`` with ``|d_v| <= dbar_v``, ``|d_w| <= dbar_w``
  while the applied command is not zero, and ``d = 0`` while it is exactly ``(0, 0)``
  (``disturbance_at_rest = False``, the simulator's default: a base at rest does not creep);
- (A3) odometry: the measured pose is within ``e_xy`` (position) and ``e_theta`` (heading) of
  the true one, so every barrier of the true state is within ``e_h = e_xy + l e_theta`` of the
  measured one;
- (A4) sampling: a command is held at most ``T`` before the filter checks it again, and
  ``k_alpha T <= 1``;
- (A5) obstacles: an obstacle is known (set) while the true state is still in its kept set
  (``h_j >= 0``); one announced later is reported (``announced_too_late``).

The kept set is ``K = {x : h_i(x) >= 0 for every barrier i}`` of the *true* state, and the
filter's test of it is the measured ``h_i - e_h >= 0`` (so ``min_h >= 0`` implies x in K).
Claim: if x(t_0) is in K and (A1)-(A5) hold, x(t) stays in K for all t. Proof, per tick:

1. (S) holds for the chosen u (QP feasible).  By (A2)-(A3) the true rate along the held
   period is ``h_i' >= a^T u - |a|^T dbar - (gradient error) - (drift of a^T u over T) >=
   -k_alpha (h_i - e_h)`` (the margins of (S)), so ``h_i(t + tau) >= (h_i - e_h)(1 - k_alpha
   tau) >= 0`` for ``tau <= T`` by (A4), whenever ``h_i - e_h >= 0``; a barrier with
   ``h_i - e_h < 0`` (measured outside, true value unknown in ``[h_i - e_h, h_i + e_h]``) is
   required by (S) to rise at ``k_alpha |h_i - e_h|``, so its true value does not fall.
2. The same with the *slow* margins: every ``m_tick`` and odometry term is a bound over the
   inputs allowed, so the margins computed for the slow box ``|v| <= slow_speed`` (smaller
   speeds ``s``) are valid for the inputs of that box; the QP is solved there too, and the
   cheaper of the two certified solutions is sent. This is what makes (S) feasible near a
   boundary: head-on it needs
   ``|v_min| - dbar_v >= m - k_alpha h``, which holds with the slow margins for every
   ``h >= 0`` under the default and the benchmark's bounds, but not with the full-box ones.
3. No u satisfies (S) on either box. The *stop* ``u = (0, 0)`` keeps every barrier exactly by
   (A1)-(A2): the robot does not move. If some barrier is measured outside (``h_i - e_h <
   0``), the filter instead takes the escape of the max-min LP below
   (:mod:`wmr_safety.escape`), constrained by (S0): (S) with ``h_i - e_h`` replaced by
   ``max(h_i - e_h, 0)``, which asks the inside barriers what (S) asks and the outside ones
   not to fall (worst case), so no barrier that is in K leaves it and none outside gets
   worse. Without such an input it stops.

So every state with ``min_h >= 0`` has an admissible input (the QP's, the slow QP's, or the
stop), and every input the filter sends keeps K: the guarantee. With ``disturbance_at_rest``
the stop is not invariant and the proof does not cover the filter; the construction then
refuses the bounds under which no escape beats the disturbance (``dbar_v >= |v_min|``).

The escape (a fallback that decides; :mod:`wmr_safety.escape`): when (S) is infeasible and a
barrier is measured outside, the input of the box maximising the smallest normalised slack
``(a_i^T u - b_i) / |a_i|`` subject to (S0): an exact 2-D LP (``max t`` with ``g_i(u) >=
t``) solved by enumerating its vertices (box and (S0) corners, a box or (S0) edge where two
``g`` are equal, points where three are equal). Hysteresis: the chosen escape direction (the
signs of ``v`` and ``omega``) is held until (S) is feasible again, unless the other side is
better by more than ``escape_hysteresis``, so odometry noise cannot flip the turn tick to
tick.

Scan returns (issue 25 item 4; :mod:`wmr_safety.scan_barrier`): each return of a LaserScan
is a point obstacle (``R = 0``; announced obstacles keep ``R > 0``), reduced at every build to
each angular sector's nearest return, its row tightened so that it implies every dropped
return's row; the held-command check tests every return's own row.

Reports: :class:`FilterResult` says which branch was taken (``mode``), whether the measured
state is in K (``kept``), ``unsafe_start`` (outside K at the first tick of a lane) and
``announced_too_late`` (an obstacle outside its kept set at its first tick);
:attr:`SafetyFilter.stats` counts the infeasible solves and their time.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Sequence

from wmr_common.lane import LanePath
from wmr_common.unicycle import ActuatorLimits, FloatArray
from wmr_safety.active_set import nearest_point, TOLERANCE
from wmr_safety.escape import best_escape, EscapeProblem, Row, s0_rows
from wmr_safety.lane_projection import LaneProjection
from wmr_safety.scan_barrier import HeldScan, PointBarrier

# Feasibility tolerance of the QP [m/s] (the violation test of wmr_safety.active_set).
_TOL = TOLERANCE
_new = object.__new__


def _tick_margin(cfg: SafetyConfig, s: float, w_abs: float, kappa: float, rho: float,
                 speed: float = 0.0) -> float:
    """``m_tick`` plus the gradient's odometry error of (S) for speeds ``|q'| <= s``."""
    e_h = cfg.odom_error_xy + cfg.look_ahead * cfg.odom_error_theta
    rel = s + speed
    tick = cfg.sampling_period * (rel * rel * kappa + w_abs * s)
    odo = cfg.odom_error_theta * s + (2.0 * e_h * rel / rho if rho > 0.0 else 0.0)
    return tick + odo


def _speeds(cfg: SafetyConfig, v_lo: float, v_hi: float) -> tuple[float, float, float]:
    """``(s, s0, w_abs)``: the largest ``|q'|`` with and without disturbance, and ``|theta'|``."""
    lim = cfg.limits
    l_ = cfg.look_ahead
    dv, dw = cfg.disturbance_bound_v, cfg.disturbance_bound_omega
    v_abs = max(abs(v_lo), abs(v_hi))
    w_abs = max(abs(lim.omega_min), abs(lim.omega_max)) + dw
    return (math.hypot(v_abs + dv, l_ * w_abs), math.hypot(v_abs, l_ * (w_abs - dw)), w_abs)


def slow_box(cfg: SafetyConfig) -> tuple[float, float]:
    """Return the speed range ``[v_lo, v_hi]`` of the slow box: U_c, ``|v| <= slow_speed``."""
    lim = cfg.limits
    v_lo = max(lim.v_min, -cfg.slow_speed)
    v_hi = min(lim.v_max, cfg.slow_speed)
    if v_lo > v_hi:                       # the box does not contain |v| <= slow_speed
        v_lo = v_hi = min(max(0.0, lim.v_min), lim.v_max)
    return v_lo, v_hi


def kept_set_refusal(cfg: SafetyConfig) -> str:
    """Return why no kept set exists under the declared bounds ('' when one does).

    The checks of the module docstring's assumptions that can fail by the numbers: (A4)
    ``k_alpha T <= 1``; a lane narrower than its margins (no measured pose is in K, or on the
    lane centre no input but the stop satisfies (S)); and, with ``disturbance_at_rest``, a
    disturbance that reversing (or driving on) cannot beat.
    """
    k = cfg.cbf_rate
    if k * cfg.sampling_period > 1.0:
        return (f'cbf_rate * sampling_period = {k * cfg.sampling_period:.3g} > 1: a barrier '
                'can cross zero within one held period (needs T <= 1 / k_alpha)')
    l_ = cfg.look_ahead
    e_h = cfg.odom_error_xy + l_ * cfg.odom_error_theta
    h0 = cfg.lane_half_width - l_
    if cfg.lane_half_width > 0.0 and h0 > 0.0:
        if h0 - e_h <= 0.0:
            return (f'lane_half_width {cfg.lane_half_width} - look_ahead {l_} <= odometry margin '
                    f'odom_error_xy + look_ahead * odom_error_theta = {e_h:.4g} m: no measured '
                    'pose is in the kept set')
        s, _, w_abs = _speeds(cfg, *slow_box(cfg))
        need = l_ * cfg.disturbance_bound_omega + _tick_margin(cfg, s, w_abs, 0.0, 0.0)
        if k * (h0 - e_h) < need:
            return (f'lane_half_width {cfg.lane_half_width} is too narrow for the declared '
                    f'bounds: on the lane centre cbf_rate * (r_hw - l - e_h) = '
                    f'{k * (h0 - e_h):.4g} < {need:.4g} m/s (look_ahead * '
                    'disturbance_bound_omega + margins), so no input but the stop is safe')
    if cfg.disturbance_at_rest:
        lim = cfg.limits
        dv = cfg.disturbance_bound_v
        if dv >= -lim.v_min or dv >= lim.v_max:
            return (f'disturbance_at_rest with disturbance_bound_v {dv} >= |v_min| '
                    f'{abs(lim.v_min)} or >= v_max {lim.v_max}: reversing (or driving on) cannot '
                    'beat the disturbance, so no kept set exists')
    return ''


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
        ``k_alpha`` of ``alpha(h) = k_alpha h`` [1/s], > 0, with ``k_alpha T <= 1``.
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
    slow_speed : float
        ``|v|`` bound of the slow box [m/s], > 0: its smaller margins make (S) feasible near
        a boundary where the full box's are not (module docstring, step 2).
    disturbance_at_rest : bool
        False (assumption A2, the simulator's default): no disturbance while the command is
        exactly zero, so the stop keeps every barrier. True: the stop is not safe; the
        guarantee of the module docstring does not cover this case.
    escape_hysteresis : float
        How much better [m/s, normalised slack] the other escape direction must be before the
        held one is dropped, >= 0.
    scan_sectors : int
        Angular sectors of the scan reduction (:mod:`wmr_safety.scan_barrier`), in [1, 360]:
        at most that many scan rows, each tightened so that it implies its sector's others.

    Raises
    ------
    ValueError
        On a bad value, or bounds under which no kept set exists (:func:`kept_set_refusal`).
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
    slow_speed: float = 0.2
    disturbance_at_rest: bool = False
    escape_hysteresis: float = 0.02
    scan_sectors: int = 16

    def __post_init__(self) -> None:
        for name in ('look_ahead', 'cbf_rate', 'sampling_period', 'slow_speed'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be positive and finite, got {value!r}')
        for name in ('safety_margin', 'robot_radius', 'lane_half_width', 'disturbance_bound_v',
                     'disturbance_bound_omega', 'odom_error_xy', 'odom_error_theta',
                     'hold_margin', 'escape_hysteresis'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'{name} must be >= 0 and finite, got {value!r}')
        w = tuple(float(x) for x in self.weights)
        if len(w) != 2 or not all(math.isfinite(x) and x > 0.0 for x in w):
            raise ValueError(f'weights must be 2 positive numbers, got {self.weights!r}')
        object.__setattr__(self, 'weights', w)
        object.__setattr__(self, 'disturbance_at_rest', bool(self.disturbance_at_rest))
        if (isinstance(self.scan_sectors, bool) or int(self.scan_sectors) != self.scan_sectors
                or not 1 <= self.scan_sectors <= 360):
            raise ValueError(f'scan_sectors must be an integer in [1, 360], got '
                             f'{self.scan_sectors!r}')
        object.__setattr__(self, 'scan_sectors', int(self.scan_sectors))
        why = kept_set_refusal(self)
        if why:
            raise ValueError(f'SafetyConfig: no kept set: {why}')


@dataclasses.dataclass(frozen=True)
class FilterResult:
    """One solution of the safety QP.

    Attributes
    ----------
    v, omega : float
        The safe command [m/s, rad/s].
    feasible : bool
        False when no input in the box satisfies every constraint (S) (stop or escape).
    modified : bool
        True when the command differs from the nominal one.
    min_h : float
        Smallest barrier value (minus its odometry margin) at this state [m] (inf: none).
    active : str
        Name of the most violated barrier of the nominal input ('' when none): 'lane left',
        'lane right', 'obstacle <j>' or 'scan <k>' (a scan sector's nearest return).
    mode : str
        The branch taken: 'nominal' (untouched), 'qp' (full box), 'slow' (slow box), 'escape'
        (max-min LP under (S0)), 'stop' (exactly invariant by A2) or 'best effort' (max-min
        LP without (S0), only with ``disturbance_at_rest``).
    kept : bool
        The measured state is in the kept set (``min_h >= 0``): the guarantee applies.
    outside : tuple of str
        The barriers measured outside the kept set now.
    unsafe_start : bool
        The state was outside the kept set at the first tick of this lane (or filter).
    announced_too_late : tuple of str
        Obstacles (names as in ``active``) that were outside their kept set at their first
        tick, until the obstacles are set again.
    slack : float
        The escape's (or the stop's) smallest normalised slack of (S) [m/s] when infeasible
        (< 0); 0 for a QP solution, inf for an untouched nominal command.
    """

    v: float
    omega: float
    feasible: bool
    modified: bool
    min_h: float
    active: str = ''
    mode: str = 'nominal'
    kept: bool = True
    outside: tuple[str, ...] = ()
    unsafe_start: bool = False
    announced_too_late: tuple[str, ...] = ()
    slack: float = math.inf


@dataclasses.dataclass
class FilterStats:
    """Counters of :class:`SafetyFilter` (cumulative; reference time from :meth:`build`).

    Attributes
    ----------
    solves : int
        Calls of :meth:`SafetyFilter.solve`.
    slow : int
        Solutions of the slow box.
    infeasible : int
        Solves with no input satisfying (S) (stop, escape or best effort).
    escapes, stops : int
        Of those, escapes (max-min LP) and stops.
    infeasible_time : float
        Total time [s] from an infeasible solve to the next solve.
    longest_infeasible : float
        Longest run of consecutive infeasible solves [s].
    infeasible_since : float or None
        Reference time of the first solve of the current infeasible run (None: feasible).
    unsafe_starts : int
        Lanes whose first tick was outside the kept set.
    announced_too_late : int
        Obstacles outside their kept set at their first tick.
    sign_flips : int
        Escapes whose turn direction was the opposite of the held one.
    """

    solves: int = 0
    slow: int = 0
    infeasible: int = 0
    escapes: int = 0
    stops: int = 0
    infeasible_time: float = 0.0
    longest_infeasible: float = 0.0
    infeasible_since: float | None = None
    unsafe_starts: int = 0
    announced_too_late: int = 0
    sign_flips: int = 0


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
        self._box = self._box_lines(lim.v_min, lim.v_max)
        self._slow_v = slow_box(config)
        self._slow_box = self._box_lines(*self._slow_v)
        self._s, self._s0, self._w_abs = _speeds(config, lim.v_min, lim.v_max)
        self._s_slow = _speeds(config, *self._slow_v)[0]
        self._e_h = config.odom_error_xy + config.look_ahead * config.odom_error_theta
        self._obstacles: list[tuple[float, float, float, float, float, str, float, float,
                                    float, float]] = []
        self._keys: set[tuple[float, float, float, float, float, float]] = set()
        self._new_names: set[str] = set()
        self._lane: LanePath | None = None
        self._projection: LaneProjection | None = None   # the lane's, in plain Python
        self._lane_kappa = 0.0
        self._lane_margin = self._margin(0.0, 0.0)
        self._lane_margin_slow = self._margin(0.0, 0.0, slow=True)
        self._lane_h0 = config.lane_half_width - config.look_ahead
        self._lane_ends: tuple[tuple[float, float], ...] = ()
        self._lane_cap_margins = (self._lane_margin, self._lane_margin_slow)
        # Constraint rows of the current tick, in (v, omega): a_v v + a_w omega >= b.
        self._rows: list[tuple[float, float, float, str]] = []
        self._slow_b: list[float] = []     # b of (S) with the slow box's margins
        self._hs: list[float] = []         # h - e_h of each row
        self._outside: tuple[str, ...] = ()
        self._stop_unsafe = False          # a moving obstacle breaks (S) at u = 0 (build)
        self._fixed_rows = 0               # rows before the scan's (lane and obstacles)
        self.min_h = math.inf
        self.built = False
        self.time = 0.0
        self.stats = FilterStats()
        self.unsafe_start = False
        self.announced_too_late: tuple[str, ...] = ()
        self._start_pending = True
        self._escape: tuple[float, float] | None = None   # held signs of (v, omega)
        self._last_solve: float | None = None
        self._scan = HeldScan(self._point_barrier())

    def _point_barrier(self) -> PointBarrier:
        """Return the constants of a scan return's row: a point obstacle (radius 0, at rest)."""
        cfg = self.config
        inflated = cfg.robot_radius + cfg.safety_margin + cfg.look_ahead
        margin = self._margin(1.0 / inflated, inflated)
        dist = cfg.disturbance_bound_v + cfg.look_ahead * cfg.disturbance_bound_omega
        reach = inflated + self._e_h + (self._s0 + dist + margin) / cfg.cbf_rate
        s0_slow = _speeds(cfg, *self._slow_v)[1]
        return PointBarrier(inflated, self._e_h, cfg.cbf_rate, cfg.disturbance_bound_v,
                            cfg.disturbance_bound_omega, cfg.look_ahead, margin,
                            self._margin(1.0 / inflated, inflated, slow=True), reach,
                            self._s0 + dist, s0_slow + dist, cfg.scan_sectors,
                            (cfg.limits.v_min, cfg.limits.v_max, cfg.limits.omega_min,
                             cfg.limits.omega_max),
                            (*self._slow_v, cfg.limits.omega_min, cfg.limits.omega_max))

    def _box_lines(self, v_lo: float, v_hi: float) -> list[Row]:
        """Box rows in the scaled coordinates w = (sqrt(R_v) v, sqrt(R_w) omega): a^T w >= b."""
        lim = self.config.limits
        sv, sw = self._sv, self._sw
        return [(1.0, 0.0, sv * v_lo), (-1.0, 0.0, -sv * v_hi),
                (0.0, 1.0, sw * lim.omega_min), (0.0, -1.0, -sw * lim.omega_max)]

    def fork(self) -> SafetyFilter:
        """Return an independent copy with the same state (for what-if searches)."""
        other = copy.copy(self)
        other.stats = dataclasses.replace(self.stats)
        if self._lane is not None and self._projection is not None:
            other._lane = copy.copy(self._lane)
            other._projection = self._projection.with_lane(other._lane)
        other._scan = self._scan.fork()
        return other

    # -- the environment -----------------------------------------------------------------

    def _margin(self, kappa: float, rho: float, speed: float = 0.0, slow: bool = False) -> float:
        """One period of motion and the gradient's odometry error, ``m_tick`` of (S).

        ``speed``: the obstacle's ``|c'|`` [m/s] (0 for the lane and still obstacles);
        ``slow``: for the inputs of the slow box.
        """
        s = self._s_slow if slow else self._s
        return _tick_margin(self.config, s, self._w_abs, kappa, rho, speed)

    def set_obstacles(self, obstacles: Sequence[Sequence[float]]) -> None:
        """Set the obstacles (replaces the previous set).

        Rows ``(x, y, R)`` [m], ``(x, y, R, vx, vy)`` [m/s] or ``(x, y, R, vx, vy, t)``: centre
        ``(x, y)`` at reference time ``t`` [s] (default 0), moving at ``(vx, vy)`` (default 0).
        An obstacle not in the previous set is *new*: the next :meth:`build` checks that the
        state is in its kept set (else ``announced_too_late``).
        """
        cfg = self.config
        rows: list[tuple[float, float, float, float, float, str, float, float, float,
                         float]] = []
        keys = set()
        new_names = set()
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
            margin_slow = self._margin(1.0 / inflated, inflated, speed, slow=True)
            # Beyond this distance of q no input in the box can violate (S): skip the row.
            reach = (inflated + self._e_h + (self._s0 + speed + cfg.disturbance_bound_v
                                             + cfg.look_ahead * cfg.disturbance_bound_omega
                                             + margin) / cfg.cbf_rate)
            name = f'obstacle {len(rows)}'
            key = (x, y, radius, vx, vy, t_ref)
            keys.add(key)
            if key not in self._keys:
                new_names.add(name)
            rows.append((x, y, inflated, margin, reach * reach, name, vx, vy, t_ref,
                         margin_slow))
        self._obstacles = rows
        self._keys = keys
        self._new_names = new_names
        self.announced_too_late = ()

    def obstacle_centres(self, time: float) -> list[tuple[float, float]]:
        """Return the obstacles' centres at reference time ``time`` [s] (constant velocity)."""
        return [(x + vx * (time - t_ref), y + vy * (time - t_ref))
                for x, y, _, _, _, _, vx, vy, t_ref, _ in self._obstacles]

    @property
    def obstacle_count(self) -> int:
        """Number of obstacles the filter knows."""
        return len(self._obstacles)

    def set_scan(self, points: Sequence[Sequence[float]] | FloatArray | None,
                 origin: tuple[float, float], time: float | None = None) -> None:
        """Set the returns of the newest scan, ``(k, 2)`` points [m] in the planning frame.

        Each return is a point obstacle (radius 0, at rest): its row is that of an obstacle
        with ``R = 0``, and :meth:`build` keeps the nearest return per angular sector about
        ``origin`` (the sensor's position [m]; :mod:`wmr_safety.scan_barrier`, exact and
        conservative). None or no points: no scan rows. ``time`` is the scan's stamp [s]
        (kept as :attr:`scan_time`). The scan and its rows at each build are held by a
        :class:`~wmr_safety.scan_barrier.HeldScan`.
        """
        self._scan.set(points, origin, time)

    @property
    def scan_count(self) -> int:
        """Number of scan returns the filter holds."""
        return self._scan.count

    @property
    def point_reach(self) -> float:
        """Distance of q beyond which a scan return binds no input of the box [m]."""
        return self._scan.reach

    @property
    def scan_time(self) -> float | None:
        """The stamp of the scan held [s] (None: none, or none given)."""
        return self._scan.time

    def set_lane(self, lane: LanePath | None, curvature: float = 0.0) -> None:
        """Set the lane: the tracked path (None: no lane barrier) and its largest curvature.

        A new lane starts a new run: the next :meth:`build` checks that the state is in the
        kept set (else ``unsafe_start``), and the held escape direction is dropped.
        """
        if lane is not None and not lane.valid:
            lane = None
        self._lane = lane if self._lane_h0 > 0.0 else None
        self._projection = LaneProjection(self._lane) if self._lane is not None else None
        kappa = abs(float(curvature))
        if self._lane_h0 > 0.0 and kappa * self.config.lane_half_width < 0.9:
            kappa = kappa / (1.0 - kappa * self.config.lane_half_width)
        self._lane_kappa = kappa
        rho = 1.0 / kappa if kappa > 0.0 else 0.0
        self._lane_margin = self._margin(kappa, rho)
        self._lane_margin_slow = self._margin(kappa, rho, slow=True)
        # About the path's end points the lane is a half-disc (wmr_common.lane): there grad d
        # turns at 1 / rho, 1 / (r_hw - l) at the kept set's edge.
        self._lane_ends = ()
        if self._lane is not None:
            pts = self._lane.points
            self._lane_ends = ((float(pts[0][0]), float(pts[0][1])),
                               (float(pts[-1][0]), float(pts[-1][1])))
            cap = max(kappa, 1.0 / self._lane_h0)
            self._lane_cap_margins = (self._margin(cap, 1.0 / cap),
                                      self._margin(cap, 1.0 / cap, slow=True))
        self._start_pending = True
        self.unsafe_start = False
        self._escape = None
        self._last_solve = None
        self.stats.infeasible_since = None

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
        slow_b = []
        hs = []
        outside = []
        min_h = math.inf
        new = self._new_names
        too_late = []
        stop_unsafe = False
        for (cx, cy, inflated, margin, reach_sq, name, vx, vy, t_ref,
             margin_slow) in self._obstacles:
            if vx != 0.0 or vy != 0.0:
                cx += vx * (time - t_ref)
                cy += vy * (time - t_ref)
            rx, ry = qx - cx, qy - cy
            dist_sq = rx * rx + ry * ry
            dist = math.sqrt(dist_sq)
            h = dist - inflated - e_h
            if h < min_h:
                min_h = h
            if h < 0.0:
                outside.append(name)
                if new and name in new:
                    too_late.append(name)
            if dist_sq >= reach_sq:
                continue
            nx, ny = (rx / dist, ry / dist) if dist > 0.0 else (co, si)
            a_v = nx * co + ny * si
            a_w = l_ * (ny * co - nx * si)
            base = -k * h + abs(a_v) * dv + abs(a_w) * dw + nx * vx + ny * vy
            # At rest (d = 0 by A2) the row's rate is -(n . c'): an obstacle coming at the
            # robot breaks (S) at u = 0, so the stop is no fallback for it.
            if -k * h + nx * vx + ny * vy > 0.0:
                stop_unsafe = True
            rows.append((a_v, a_w, base + margin, name))
            slow_b.append(base + margin_slow)
            hs.append(h)
        projection = self._projection
        if projection is not None:
            # LanePath.project's values (wmr_safety.lane_projection).
            d, heading = projection.project(qx, qy, time)
            # grad_q d is the path's left normal at the projection point.
            nx, ny = -math.sin(heading), math.cos(heading)
            g_v = nx * co + ny * si
            g_w = l_ * (ny * co - nx * si)
            margin, margin_slow = self._lane_margin, self._lane_margin_slow
            reach = cfg.lane_half_width + self._s * cfg.sampling_period + e_h
            for ex, ey in self._lane_ends:
                if abs(qx - ex) < reach and abs(qy - ey) < reach:
                    margin, margin_slow = self._lane_cap_margins
            for sign in (-1.0, 1.0):            # h_left = h0 - d, h_right = h0 + d
                h = self._lane_h0 + sign * d - e_h
                name = 'lane left' if sign < 0.0 else 'lane right'
                if h < min_h:
                    min_h = h
                if h < 0.0:
                    outside.append(name)
                a_v, a_w = sign * g_v, sign * g_w
                base = -k * h + abs(a_v) * dv + abs(a_w) * dw
                rows.append((a_v, a_w, base + margin, name))
                slow_b.append(base + margin_slow)
                hs.append(h)
        self._rows = rows
        self._slow_b = slow_b
        self._hs = hs
        self._fixed_rows = len(rows)
        # The scan's reduced rows are formed when a solve (or a caller) needs them; the
        # held-command check (slack) tests every return exactly without them.
        scan_h = self._scan.build(qx, qy, co, si)
        if scan_h < min_h:
            min_h = scan_h
        if scan_h < 0.0:
            outside.extend(self._scan_rows())
        self._outside = tuple(outside)
        self._stop_unsafe = stop_unsafe
        self.min_h = min_h
        self.built = True
        self.time = float(time)
        if new:
            self._new_names = set()
            if too_late:
                self.announced_too_late = tuple(too_late)
                self.stats.announced_too_late += len(too_late)
        if self._start_pending:
            self._start_pending = False
            if min_h < 0.0:
                self.unsafe_start = True
                self.stats.unsafe_starts += 1
        return min_h

    def _scan_rows(self) -> list[str]:
        """Append the scan's reduced rows at the last build (once); return the outside ones."""
        taken = self._scan.take_rows()
        if taken is None:
            return []
        rows, slow_b, hs = taken
        # New lists: a fork made after the build keeps its own rows.
        self._rows = self._rows + rows
        self._slow_b = self._slow_b + slow_b
        self._hs = self._hs + hs
        return [row[3] for row, h in zip(rows, hs) if h < 0.0]

    @property
    def constraints(self) -> list[tuple[float, float, float, str]]:
        """The rows ``(a_v, a_w, b, name)`` of (S) at the last :meth:`build`: ``a^T u >= b``."""
        self._scan_rows()
        return list(self._rows)

    @property
    def slow_constraints(self) -> list[tuple[float, float, float, str]]:
        """The rows of (S) with the slow box's margins (valid for ``|v| <= slow_speed``)."""
        self._scan_rows()
        return [(a_v, a_w, b, name) for (a_v, a_w, _, name), b in zip(self._rows, self._slow_b)]

    @property
    def outside(self) -> tuple[str, ...]:
        """The barriers measured outside the kept set at the last :meth:`build`."""
        return self._outside

    def _in_slow_box(self, v: float) -> bool:
        return self._slow_v[0] - 1e-12 <= v <= self._slow_v[1] + 1e-12

    @property
    def stop_unsafe(self) -> bool:
        """Whether a moving obstacle breaks (S) at ``u = 0`` at the last :meth:`build`.

        (``-k h + n . c' > 0`` on its row: the stop is no fallback against it; the per-tick
        check still calls the exact stop safe, by A2, for the robot's own motion.)
        """
        return self._stop_unsafe

    def slack(self, v: float, omega: float) -> float:
        """Smallest ``a^T u - b`` of (S) for the command ``(v, omega)`` [m/s]; >= 0 is safe.

        The per-tick check of a held command (``inf`` without constraints). A command of the
        slow box is checked with the slow margins too (either certificate suffices), and the
        exact stop ``(0, 0)`` is safe by (A2) unless ``disturbance_at_rest`` (slack >= 0).
        Scan returns are checked one by one, each its exact row (S_j), not the reduced rows
        (:meth:`ScanBarrier.slack`; the reduced rows imply them), unless a bound from the
        nearest return (:meth:`HeldScan.least_slack`) shows that none is below the other
        rows' least slack, which is then the exact value.
        """
        n = self._fixed_rows
        rows = self._rows
        worst = math.inf
        for i in range(n):
            a_v, a_w, b, _ = rows[i]
            s = a_v * v + a_w * omega - b
            if s < worst:
                worst = s
        if worst >= 0.0 and self._scan.least_slack(v, omega) >= worst:
            # No return's row is below the others' least slack (the exact value is theirs).
            return worst
        scan, scan_slow = self._scan.slack(v, omega)
        if scan < worst:
            worst = scan
        if worst < 0.0 and self._in_slow_box(v):
            slow = scan_slow
            slow_b = self._slow_b
            for i in range(n):
                a_v, a_w, _, _ = rows[i]
                s = a_v * v + a_w * omega - slow_b[i]
                if s < slow:
                    slow = s
            worst = max(worst, slow)
        if (worst < 0.0 and v == 0.0 and omega == 0.0
                and not self.config.disturbance_at_rest):
            worst = 0.0
        return worst

    def _account(self, infeasible: bool) -> None:
        """Count one solve and the infeasible time at the last :meth:`build`'s time."""
        st = self.stats
        st.solves += 1
        now = self.time
        if self._last_solve is not None and st.infeasible_since is not None:
            dt = now - self._last_solve
            if dt > 0.0:
                st.infeasible_time += dt
            st.longest_infeasible = max(st.longest_infeasible, now - st.infeasible_since)
        if infeasible:
            st.infeasible += 1
            if st.infeasible_since is None:
                st.infeasible_since = now
        else:
            st.infeasible_since = None
            self._escape = None
        self._last_solve = now

    def _result(self, v: float, w: float, feasible: bool, modified: bool, active: str,
                mode: str, slack: float) -> FilterResult:
        # The frozen dataclass's fields set directly (its __init__ sets each through
        # object.__setattr__: about 1 us more per solve); the same object otherwise.
        result = _new(FilterResult)
        result.__dict__.update(v=v, omega=w, feasible=feasible, modified=modified,
                               min_h=self.min_h, active=active, mode=mode,
                               kept=not self._outside, outside=self._outside,
                               unsafe_start=self.unsafe_start,
                               announced_too_late=self.announced_too_late, slack=slack)
        return result

    def solve(self, v_nom: float, w_nom: float) -> FilterResult:
        """Return the command in U_c nearest ``(v_nom, w_nom)`` (``diag(R)``) satisfying (S).

        The nominal command is first clipped into the box. Exact active-set enumeration on
        the full box and on the slow box (each with its own margins), the cheaper solution
        of the two; when neither has one, the escape or the stop (module docstring).
        """
        lim = self.config.limits
        v0 = min(max(v_nom, lim.v_min), lim.v_max)
        w0 = min(max(w_nom, lim.omega_min), lim.omega_max)
        self._scan_rows()
        rows = self._rows
        worst, active = -_TOL, ''
        for a_v, a_w, b, name in rows:
            s = a_v * v0 + a_w * w0 - b
            if s < 0.0:
                s /= math.hypot(a_v, a_w)
                if s < worst:
                    worst, active = s, name
        clipped = v0 != v_nom or w0 != w_nom
        if not active:
            self._account(False)
            return self._result(v0, w0, True, clipped, '', 'nominal', math.inf)
        if self._in_slow_box(v0):
            for (a_v, a_w, _, _), b in zip(rows, self._slow_b):
                if a_v * v0 + a_w * w0 < b - _TOL:
                    break
            else:
                self._account(False)
                self.stats.slow += 1
                return self._result(v0, w0, True, clipped, active, 'nominal', 0.0)
        # The nearest input certified by either box's margins: the cheaper of the two QPs, in
        # the scaled coordinates w = (sv v, sw omega), rows a^T w >= b, a = (a_v/sv, a_w/sw).
        # Lower bounds of their costs: no input of the slow box is nearer than the box, and
        # none satisfying a row nearer than the row's line (the projection's distance). The
        # one with the smaller bound is solved first and the other only if it could be
        # cheaper (ties go to the full box, as they did when it was always solved first).
        r_v = self.config.weights[0]
        sv, sw = self._sv, self._sw
        p0, p1 = sv * v0, sw * w0
        scaled = []
        full_bound = 0.0
        for a_v, a_w, b, _ in rows:
            a0, a1 = a_v / sv, a_w / sw
            scaled.append((a0, a1, b))
            s = a0 * p0 + a1 * p1 - b
            if s < 0.0:
                s = s * s / (a0 * a0 + a1 * a1)
                if s > full_bound:
                    full_bound = s
        v_lo, v_hi = self._slow_v
        slow_bound = r_v * max(0.0, v0 - v_hi, v_lo - v0) ** 2
        if slow_bound < full_bound:
            slow = self._tier(scaled, self._slow_b, self._slow_box, v0, w0)
            full = (None if slow is not None and full_bound > slow[0] + 1e-9
                    else self._tier(scaled, None, self._box, v0, w0))
        else:
            full = self._tier(scaled, None, self._box, v0, w0)
            slow = (None if full is not None and slow_bound >= full[0]
                    else self._tier(scaled, self._slow_b, self._slow_box, v0, w0))
        best = None
        if full is not None:
            best = (full[0], 'qp', full[1])
        if slow is not None and (best is None or slow[0] < best[0] - 1e-12):
            best = (slow[0], 'slow', slow[1])
        if best is not None:
            self._account(False)
            _, tier, (v, w) = best
            if tier == 'slow':
                self.stats.slow += 1
            # A vertex on a box edge is computed, not copied: keep it exactly inside U_c.
            v = min(max(v, lim.v_min), lim.v_max)
            w = min(max(w, lim.omega_min), lim.omega_max)
            return self._result(v, w, True, True, active, tier, 0.0)
        self._account(True)
        full_rows = [(a_v, a_w, b) for a_v, a_w, b, _ in rows]
        slow_rows = [(a_v, a_w, b) for (a_v, a_w, _, _), b in zip(rows, self._slow_b)]
        v, w, mode, value = self._fallback(full_rows, slow_rows)
        return self._result(v, w, False, True, active, mode, value)

    def _tier(self, scaled: list[Row], slow_b: list[float] | None, box: list[Row], v0: float,
              w0: float) -> tuple[float, tuple[float, float]] | None:
        """Return ``(cost, (v, omega))`` of one box's QP, first with ``hold_margin``; or None.

        ``scaled``: the rows in the scaled coordinates with the full box's ``b``; ``slow_b``:
        the slow box's ``b`` instead (None: the full box's); ``box``: the box's lines;
        ``(v0, w0)`` the nominal input (clipped).
        """
        margin = self.config.hold_margin
        sv, sw = self._sv, self._sw
        p0, p1 = sv * v0, sw * w0
        for extra in ((margin, 0.0) if margin > 0.0 else (0.0,)):
            if slow_b is None:
                lines = [(a0, a1, b + extra) for a0, a1, b in scaled]
            else:
                lines = [(a0, a1, b + extra) for (a0, a1, _), b in zip(scaled, slow_b)]
            point = nearest_point(lines + box, p0, p1)
            if point is not None:
                v, w = point[0] / sv, point[1] / sw
                r_v, r_w = self.config.weights
                return r_v * (v - v0) ** 2 + r_w * (w - w0) ** 2, (v, w)
        return None

    # -- infeasible: escape or stop ------------------------------------------------------

    def _fallback(self, full: list[Row], slow: list[Row]) -> tuple[float, float, str, float]:
        """Return the escape, the stop or the best effort when no input satisfies (S).

        Returns ``(v, omega, mode, value)`` with ``value`` the smallest normalised slack of
        (S) of the command (the stop: of the rows, at ``u = 0``).
        """
        cfg = self.config
        lim = cfg.limits
        k = cfg.cbf_rate
        # (S0): (S) with h - e_h replaced by max(h - e_h, 0), so -k h becomes -k max(h, 0).
        omega_range = (lim.omega_min, lim.omega_max)
        problems = [EscapeProblem(rows, s0_rows(rows, self._hs, k), v_range, omega_range)
                    for rows, v_range in ((full, (lim.v_min, lim.v_max)), (slow, self._slow_v))]
        held = self._escape
        best = None
        if self._outside:
            best = best_escape(problems, held, cfg.escape_hysteresis)
        if best is None:
            # The stop is exactly invariant only while nothing comes at the robot (A2 and
            # obstacles at rest); a moving obstacle approaching makes it the best effort.
            if not cfg.disturbance_at_rest and not self._stop_unsafe:
                self.stats.stops += 1
                value = min((-b / math.hypot(a_v, a_w) for a_v, a_w, b in full), default=0.0)
                return 0.0, 0.0, 'stop', value
            # A collision is worse than a lane exit: the best effort is first the max-min of
            # the obstacle rows (announced and scan) alone, the lane's rows only without them.
            shunned = [row for row, (_, _, _, name) in zip(full, self._rows)
                       if not name.startswith('lane')] or full
            best = best_escape([EscapeProblem(shunned, [], (lim.v_min, lim.v_max),
                                              omega_range)], held, cfg.escape_hysteresis)
            mode = 'best effort'
        else:
            mode = 'escape'
            self.stats.escapes += 1
        assert best is not None
        value, v, w = best
        if held is not None and held[1] * w < 0.0:
            self.stats.sign_flips += 1
        # The held direction: a component chosen as 0 keeps the side held before it.
        old = held if held is not None else (0.0, 0.0)
        self._escape = (math.copysign(1.0, v) if v != 0.0 else old[0],
                        math.copysign(1.0, w) if w != 0.0 else old[1])
        return v, w, mode, value
