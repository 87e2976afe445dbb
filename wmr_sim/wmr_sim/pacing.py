"""Real-time pacing of the fixed-step physics: which steps are due now, and when to wake up.

Plain arithmetic on clock readings (no rclpy, no threads, no sleeping): ``sim_node`` reads a
clock, asks a pacer how many physics steps of length ``dt`` are due, runs them, and asks how
long to wait for the next tick. Every published sample is stamped with the time of the physics
state it shows, ``t_n = t_anchor + (n - n_anchor) dt`` (:meth:`stamp_ns`), so stamps are whole
multiples of ``dt`` apart and consistent with the kinematics of eq. (1).

Two pacers:

* :class:`OwnClockPacer` (``publish_clock``): the sim is the clock source. Sim time is
  ``(n - n_0) dt`` from 0 and advances ``factor`` times faster than a steady wall clock. If
  the process cannot keep up (more than ``max_lag`` wall seconds of steps owed), sim time
  slows down: the wall anchor moves, and every physics step is still taken.
* :class:`NodeClockPacer`: the sim follows a clock it does not own (system time, or an
  external ``/clock``). It runs the steps due since the anchor; a jump back, or ahead by more
  than ``max_lag``, re-anchors at the clock, and the robot stands still over the gap
  (:attr:`Tick.dropped` steps). A follower of ``/clock`` is given a long ``max_lag``: falling
  behind simulated time is its own lateness, not lost time, so it catches up instead.

Ticks come once per ``tick_steps`` physics steps (one odometry period, at most 10 ms), so a
command that arrives within one period acts from the start of that period, as with an ideal
zero-order hold.
"""

from __future__ import annotations

import dataclasses
import math
import time

#: Default of ``max_lag`` [s]: physics may fall this far behind before the pacer re-anchors.
MAX_LAG = 0.25
#: Own clock: one tick runs at most this much wall time worth of steps [s], so that commands
#: and services get the lock between ticks at any factor.
TICK_BUDGET = 0.02
#: Shortest wait between ticks [s]: on the own clock at a high factor, and on the node clock.
MIN_WAIT_OWN = 1e-3
MIN_WAIT_NODE = 2e-4
#: Longest wait [s] (a tick at least this often, so a stop request is seen).
MAX_WAIT = 0.1
_EPS = 1e-9


@dataclasses.dataclass(frozen=True)
class Tick:
    """What a pacer decided at one clock reading.

    Attributes
    ----------
    run : int
        Physics steps to run now.
    more : bool
        More steps are owed after these: tick again without waiting (after releasing locks).
    lagged : bool
        The pacer re-anchored: sim time was slowed down (own clock), or the clock jumped or
        the process was late (node clock).
    owed : float
        At a lag event, the time owed [s of the driving clock; sim seconds on the own clock].
    dropped : int
        Steps dropped at a node-clock re-anchor (the robot stands still over them).
    """

    run: int = 0
    more: bool = False
    lagged: bool = False
    owed: float = 0.0
    dropped: int = 0


def tick_steps(odom_every: int, dt: float, max_tick: float = 0.01) -> int:
    """Physics steps per tick: one odometry period, but at most ``max_tick`` seconds of steps."""
    return min(odom_every, max(1, math.floor(max_tick / dt + _EPS)))


class OwnClockPacer:
    """Pacing of a sim that is its own clock source (see the module docstring).

    Parameters
    ----------
    dt : float
        Physics step [s of sim time].
    factor : float
        Real-time factor: sim seconds per wall second.
    tick_steps : int
        Physics steps between wake-ups.
    steps : int
        Physics steps taken so far (sim time 0 is at this count).
    wall_now : float
        Steady wall clock reading at the start [s].
    max_lag, budget : float
        Wall seconds of owed steps that slow sim time down; wall seconds of steps per tick.
    """

    def __init__(self, dt: float, factor: float, tick_steps: int, steps: int, wall_now: float,
                 max_lag: float = MAX_LAG, budget: float = TICK_BUDGET) -> None:
        self.dt = dt
        self.factor = factor
        self.tick_steps = tick_steps
        self.anchor_steps = steps
        self._wall_anchor = wall_now
        self._wall_anchor_steps = steps
        per_wall_second = factor / dt
        self.max_tick = max(1, math.ceil(budget * per_wall_second))
        self.max_debt = max(self.max_tick, math.ceil(max_lag * per_wall_second))

    def stamp_ns(self, steps: int) -> int:
        """Sim time [ns] of the state after ``steps`` physics steps."""
        return round((steps - self.anchor_steps) * self.dt * 1e9)

    def due(self, wall_now: float, steps: int) -> Tick:
        """Return the steps to run at wall time ``wall_now`` with ``steps`` taken so far."""
        target = self._wall_anchor_steps + math.floor(
            (wall_now - self._wall_anchor) * self.factor / self.dt + _EPS)
        owed = target - steps
        if owed <= 0:
            return Tick()
        run = min(owed, self.max_tick)
        lagged = owed > self.max_debt
        if lagged:
            # Overloaded: slow sim time down instead of skipping physics. After these steps
            # the sim is exactly on time with respect to the moved anchor.
            self._wall_anchor = wall_now
            self._wall_anchor_steps = steps + run
        # After a lag event the moved anchor makes these steps the last ones due.
        return Tick(run=run, more=run < owed and not lagged, lagged=lagged,
                    owed=owed * self.dt if lagged else 0.0)

    def wait(self, wall_now: float, steps: int) -> float:
        """Wall seconds to sleep until the next tick is due (bounded)."""
        n_next = (steps // self.tick_steps + 1) * self.tick_steps
        wake = self._wall_anchor + (n_next - self._wall_anchor_steps) * self.dt / self.factor
        return min(max(wake - wall_now, MIN_WAIT_OWN), MAX_WAIT)


class NodeClockPacer:
    """Pacing of a sim that follows a clock it does not own (see the module docstring).

    Parameters
    ----------
    dt : float
        Physics step [s].
    tick_steps : int
        Physics steps between wake-ups.
    clock_ns : int
        The clock at the start [ns]: the anchor.
    steps : int
        Physics steps taken so far.
    max_lag : float
        Largest jump ahead [s] that is caught up by running steps; a larger one re-anchors.
    follower : bool
        Following an external ``/clock``: the first jump (the first clock message, before any
        step was taken) re-anchors silently, it is no lag event.
    """

    def __init__(self, dt: float, tick_steps: int, clock_ns: int, steps: int,
                 max_lag: float = MAX_LAG, follower: bool = False) -> None:
        self.dt = dt
        self._dt_ns = dt * 1e9
        self.tick_steps = tick_steps
        self.anchor_ns = clock_ns
        self.anchor_steps = steps
        self.max_debt = max(1, math.ceil(max_lag / dt - _EPS))
        self.follower = follower

    def stamp_ns(self, steps: int) -> int:
        """Clock time [ns] of the state after ``steps`` physics steps."""
        return self.anchor_ns + round((steps - self.anchor_steps) * self._dt_ns)

    def due(self, clock_ns: int, steps: int) -> Tick:
        """Return the steps to run at clock time ``clock_ns`` with ``steps`` taken so far."""
        owed = math.floor((clock_ns - self.anchor_ns) / self._dt_ns + _EPS) \
            - (steps - self.anchor_steps)
        if owed < -1 or owed > self.max_debt:
            # The clock jumped back, or far ahead (a suspended process, the first /clock
            # message, overload): re-anchor at the clock; the robot stands still over the gap.
            first = self.follower and steps == self.anchor_steps
            self.anchor_ns, self.anchor_steps = clock_ns, steps
            if first:
                return Tick()
            return Tick(lagged=True, owed=owed * self.dt, dropped=max(owed, 0))
        return Tick(run=max(owed, 0))

    def wait(self, clock_ns: int, steps: int) -> float:
        """Clock seconds to wait until the next tick is due (bounded)."""
        n_next = (steps // self.tick_steps + 1) * self.tick_steps
        return min(max((self.stamp_ns(n_next) - clock_ns) * 1e-9, MIN_WAIT_NODE), MAX_WAIT)


class Throttle:
    """A cheap per-message log throttle on the steady clock (rclpy's inspects the stack)."""

    def __init__(self, period: float) -> None:
        self.period = period
        self._last = -math.inf
        self.suppressed = 0

    def ready(self) -> bool:
        """Return True at most once per ``period`` seconds; count the calls refused."""
        now = time.monotonic()
        if now - self._last >= self.period:
            self._last = now
            return True
        self.suppressed += 1
        return False
