"""Liveness of the controller (issue 22 item 4): stall detection and the approach to the end pose.

Both work from odometry only (a robot has no ground truth) and are ROS-free.

Stall detection (:class:`StallDetector`). A stall is any of, at the tick ``t``:

- **no progress**: the robot's odometry moved less than ``stall_speed * stall_time`` over the
  last ``stall_time`` seconds (its mean speed was below ``stall_speed``) while the reference
  moved at least that much over the same window (not after the end of the trajectory, where
  the reference rests at its end pose: a robot turning towards it is not stalled; the other
  two criteria and ``arrival_timeout`` remain). A displacement, not a
  differentiated pose: an odometry error of ``e_xy`` changes the mean speed by at most
  ``2 e_xy / stall_time`` (1 cm/s for the declared 5 mm over 1 s), where a difference of two
  samples 10 ms apart would see 1 m/s;
- **chatter**: events on consecutive ticks for more than ``chatter_time``, i.e. a run of
  events each one tick after the previous one whose first and last lie more than
  ``chatter_time`` apart (mode 'etc' only: 'periodic' and 'kanayama' send every tick by
  design). With ``min_inter_event_time`` above one tick, trigger events cannot do this;
  what is left is exempt events (the safety check of the held command);
- **filter hold**: the safety filter held the command away from the nominal one (a
  constraint of the filter was active for the nominal control) on every tick for more than
  ``filter_hold_time``.

An episode starts when the first criterion is met: one event with reason ``'stall'`` (the
planner replans from the current state on it) and :attr:`StallDetector.why` says which
criterion, with its figures. It ends when no criterion holds any more; only then can the
next stall event come (re-armed). A replan, a new trajectory, a stop and a resume clear the
windows and re-arm at once: a new plan is a new attempt, judged afresh. From the stall event
the controller brakes (``EtcController.braking``): its nominal command is zero until the
next trajectory takes effect, for at most ``stall_brake_time``.

Approach to the end pose (:func:`go_to_point`). At the end of the trajectory the reference is
frozen at its end pose; holding the unicycle's tracking law there does not converge (with
``v_d = 0`` the heading error and the lateral error are not jointly controllable by a smooth
time-invariant feedback: Brockett's condition fails), so the last metres use a go-to-point
law on position only, with ``rho`` the distance to the goal and ``a`` the bearing of the goal
relative to the heading (wrapped to (-pi, pi])::

    v = sat_v(k_rho rho cos a),    omega = sat_omega(k_a a)

Along it ``rho' = -v cos a <= 0`` (v has the sign of cos a: the saturation of a box with
``v_min <= 0 <= v_max`` keeps the sign) and ``a' = -omega + v sin a / rho`` with
``|v sin a / rho| <= k_rho |sin a cos a| <= k_rho min(|a|, 1/2)``, so ``a a' < 0`` for every
``a != 0`` if ``k_a > k_rho`` and the turn-rate bound ``w_sat = min(-omega_min, omega_max)``
exceeds ``k_rho / 2`` (``|omega| = min(k_a |a|, w_sat)`` is then larger). So ``|a|`` decreases
to 0 (its rate is bounded away from 0 by a function of ``|a|`` alone, whatever rho), and
once ``|a| <= pi/3`` (v > 0), ``rho' <= -min(k_rho rho / 4, v_max / 2)`` drives rho to 0,
exponentially at the end: the position converges from every start (the goal behind: it
reverses while turning round, for ``v_min < 0``). Sampling is not part of the argument: the
command is held between events at ticks of 10-20 ms against rates of 1-2 1/s. The
heading is not controlled (it ends along the last approach); the 'end' event reports it.
The command passes through the safety filter like every other; an obstacle or the lane can
stop the approach, which ``arrival_timeout`` then ends (reported, ``arrived`` False).
"""

from __future__ import annotations

import collections
import dataclasses
import math

from wmr_common.unicycle import ActuatorLimits

#: Stall criteria, as :attr:`StallDetector.criterion` names them.
STALL_CRITERIA = ('no_progress', 'chatter', 'filter_hold')


@dataclasses.dataclass(frozen=True)
class LivenessConfig:
    """Settings of stall detection and arrival (SI units; see the module docstring).

    Attributes
    ----------
    stall_speed : float
        Mean speed below which the robot makes no progress [m/s], > 0.
    stall_time : float
        Window of the no-progress test [s], > 0.
    chatter_time : float
        Longest run of events on consecutive ticks before it is a stall [s], > 0.
    filter_hold_time : float
        Longest time the filter may hold the command away from the nominal one [s], > 0.
    goal_tolerance : float
        Distance from the end pose at which the robot has arrived [m], > 0.
    arrival_timeout : float
        Longest approach after the end of the trajectory [s], >= 0 (0: stop at the end).
    """

    stall_speed: float = 0.05
    stall_time: float = 1.0
    chatter_time: float = 0.5
    filter_hold_time: float = 2.0
    goal_tolerance: float = 0.05
    arrival_timeout: float = 10.0

    def __post_init__(self) -> None:
        for name in ('stall_speed', 'stall_time', 'chatter_time', 'filter_hold_time',
                     'goal_tolerance'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be positive and finite, got {value!r}')
        value = self.arrival_timeout
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
            raise ValueError(f'arrival_timeout must be >= 0 and finite, got {value!r}')


class StallDetector:
    """The three stall criteria of the module docstring, tick by tick.

    Parameters
    ----------
    config : LivenessConfig
    chatter : bool
        Apply the chatter criterion (False in the modes that send every tick).
    """

    def __init__(self, config: LivenessConfig, chatter: bool = True) -> None:
        self.config = config
        self.chatter = chatter
        self.reset()

    def reset(self) -> None:
        """Clear every window and re-arm (a new trajectory, a replan, a stop, a resume)."""
        # (t, x, y, x_d, y_d) over the last stall_time (plus the sample just before it).
        self._window: collections.deque[tuple[float, float, float, float, float]] = \
            collections.deque()
        self._run_start: float | None = None    # first event of a run on consecutive ticks
        self._event_prev = False                # the previous tick had an event
        self._hold_start: float | None = None
        self.stalled = False
        self.since = math.nan
        self.criterion = ''
        self.why = ''

    def clear_progress(self) -> None:
        """Empty the no-progress window (at the end of the trajectory: the reference rests)."""
        self._window.clear()

    def update(self, t: float, x: float, y: float, x_d: float, y_d: float) -> bool:
        """Feed one tick's odometry ``(x, y)`` and reference ``(x_d, y_d)`` position [m].

        Call before :meth:`event` and :meth:`filter_active` of the same tick. Returns True
        when a criterion holds now.
        """
        cfg = self.config
        window = self._window
        window.append((t, x, y, x_d, y_d))
        horizon = t - cfg.stall_time
        while len(window) >= 2 and window[1][0] <= horizon + 1e-9:
            window.popleft()
        self._no_progress = ''
        t_a, x_a, y_a, xd_a, yd_a = window[0]
        span = t - t_a
        if span >= cfg.stall_time - 1e-9:
            moved = math.hypot(x - x_a, y - y_a)
            limit = cfg.stall_speed * span
            if moved < limit and math.hypot(x_d - xd_a, y_d - yd_a) >= limit:
                self._no_progress = (f'no progress: {moved / span:.3f} m/s mean speed over '
                                     f'{span:.2f} s (below stall_speed {cfg.stall_speed} m/s) '
                                     'while the reference moves')
        return self._assess(t)

    def event(self, t: float, fired: bool) -> bool:
        """Record whether this tick had an event; returns True when a stall begins now."""
        if fired:
            if not self._event_prev or self._run_start is None:
                self._run_start = t
        else:
            self._run_start = None
        self._event_prev = fired
        return self._assess(t)

    def filter_active(self, t: float, active: bool) -> bool:
        """Record whether the filter holds the command away from the nominal one this tick."""
        if active:
            if self._hold_start is None:
                self._hold_start = t
        else:
            self._hold_start = None
        return self._assess(t)

    def _assess(self, t: float) -> bool:
        cfg = self.config
        reasons = []
        if self._no_progress:
            reasons.append(('no_progress', self._no_progress))
        if (self.chatter and self._run_start is not None
                and t - self._run_start > cfg.chatter_time + 1e-9):
            reasons.append(('chatter', f'chatter: events on consecutive ticks for '
                                       f'{t - self._run_start:.2f} s (chatter_time '
                                       f'{cfg.chatter_time} s)'))
        if self._hold_start is not None and t - self._hold_start > cfg.filter_hold_time + 1e-9:
            reasons.append(('filter_hold', f'filter hold: the safety filter held the command '
                                           f'away from the nominal one for '
                                           f'{t - self._hold_start:.2f} s (filter_hold_time '
                                           f'{cfg.filter_hold_time} s)'))
        self._active = reasons
        return bool(reasons)

    def begins(self, t: float) -> bool:
        """At the end of a tick: True once per episode, when the first criterion is met.

        Also ends an episode whose criteria all cleared (re-arming the detector).
        """
        active = getattr(self, '_active', [])
        if active and not self.stalled:
            self.stalled = True
            self.since = t
            self.criterion, self.why = active[0]
            return True
        if not active and self.stalled:
            self.stalled = False
        return False


def go_to_point_gains(limits: ActuatorLimits, k_rho: float = 1.0) -> tuple[float, float]:
    """Gains ``(k_rho, k_a)`` of :func:`go_to_point` meeting its convergence conditions.

    ``k_rho`` is reduced to 0.9 of ``2 w_sat`` when the turn-rate bound is small, and
    ``k_a = 2 k_rho`` (so ``k_a > k_rho`` and ``w_sat > k_rho / 2``).
    """
    w_sat = min(-limits.omega_min, limits.omega_max)
    if w_sat > 0.0:
        k_rho = min(k_rho, 1.8 * w_sat)
    return k_rho, 2.0 * k_rho


def go_to_point(x: float, y: float, theta: float, x_g: float, y_g: float,
                limits: ActuatorLimits, k_rho: float, k_a: float) -> tuple[float, float]:
    """Return the go-to-point command of the module docstring, in U_c, towards ``(x_g, y_g)``.

    Parameters
    ----------
    x, y, theta : float
        Robot pose [m, m, rad].
    x_g, y_g : float
        Goal position [m].
    limits : ActuatorLimits
        U_c of eq. (6); ``v_min <= 0 <= v_max`` keeps the sign of v.
    k_rho, k_a : float
        Gains [1/s], ``k_a > k_rho`` and ``min(-omega_min, omega_max) > k_rho / 2`` for the
        convergence argument (:func:`go_to_point_gains`).
    """
    dx, dy = x_g - x, y_g - y
    rho = math.hypot(dx, dy)
    if rho == 0.0:
        return 0.0, 0.0
    a = math.pi - (math.pi - (math.atan2(dy, dx) - theta)) % (2.0 * math.pi)
    v = min(max(k_rho * rho * math.cos(a), limits.v_min), limits.v_max)
    w = min(max(k_a * a, limits.omega_min), limits.omega_max)
    return v, w
