"""planner_node's lockstep handshake (``lockstep: true``): the ROS side of :mod:`.lockstep`.

A mixin of :class:`wmr_planner.planner_node.PlannerNode`. Replan requests are *staged* and
taken at a tick: the odometry sample ``S`` or the controller's acknowledgement of it
(``wmr/tick_ack``), whichever comes first, opens tick ``S``; once
:class:`~wmr_planner.lockstep.TickGate` has every input ``S`` waits for, the held inputs due
at ``S`` are applied (other robots' plans published before ``S``, obstacles stamped up to
``S``), the periodic work runs on the tick's time, and a staged request goes to the worker
(with the odometry sample ``S``); when the worker is idle again, ``S`` is reported done on
``wmr/lockstep_planner_done``. The module docstring of :mod:`wmr_planner.lockstep` says what
is deterministic and what is not.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import UInt64MultiArray

from wmr_common.conversions import ns_from_time

from .lockstep import DONE_TOPIC, PATIENCE, Report, TickGate
from .replanning import FROM_ROBOT

__all__ = ['PlannerLockstepMixin']

_LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


class PlannerLockstepMixin:
    """Lockstep methods of the planner node (see the module docstring)."""

    # Provided by PlannerNode.
    _config: Any
    _session: Any
    _wake: Any
    _pending: Any
    _odometry: Any
    plans_published: int
    create_publisher: Any
    create_subscription: Any
    create_timer: Any
    get_logger: Any

    def _start_lockstep(self) -> None:
        """Subscribe to the acknowledgements and the other planners' reports; publish ours."""
        others = tuple(self._config.other_robots)
        self._gate = TickGate(others)
        self._ls_lock = threading.RLock()
        self._ls_staged: str | None = None
        self._ls_releasing = False
        self._ls_released_at = -1
        self._ls_plans_before = 0
        self._ls_forced = False
        self._ls_since = time.monotonic()
        self._ls_held_obstacles: list[tuple[int, Any]] = []
        self._ls_held_plans: dict[str, list[Any]] = {name: [] for name in others}
        self._ls_taken: dict[str, int] = {name: 0 for name in others}
        self._ls_done_pub = self.create_publisher(UInt64MultiArray, DONE_TOPIC, _LATCHED)
        self.create_subscription(UInt64MultiArray, 'wmr/tick_ack', self._ls_on_ack,
                                 QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        for name in others:
            base = '/' + name.strip('/') if name.strip('/') else ''
            self.create_subscription(
                UInt64MultiArray, f'{base}/{DONE_TOPIC}',
                lambda msg, n=name: self._ls_on_report(n, msg), _LATCHED)
        # The node clock is the held sim time: the patience runs on the wall clock.
        self.create_timer(1.0, self._ls_patience, clock=Clock(clock_type=ClockType.STEADY_TIME))

    @property
    def lockstep_tick(self) -> int | None:
        """The tick in hand [ns] (None before the first acknowledgement)."""
        gate = getattr(self, '_gate', None)
        return None if gate is None else gate.tick

    # -- inputs --------------------------------------------------------------------------

    def _ls_stage(self, why: str) -> bool:
        """Stage a replan request for the next tick; False: plan it now (a first plan)."""
        if self._session.plan is None:
            return False
        with self._ls_lock:
            if self._ls_staged not in FROM_ROBOT or why in FROM_ROBOT:
                self._ls_staged = why
        if not self._ls_releasing:            # else the tick's evaluation goes on with it
            self._ls_try()
        return True

    def _ls_on_ack(self, msg: UInt64MultiArray) -> None:
        if len(msg.data) < 4:
            return
        with self._ls_lock:
            if self._gate.acknowledged(int(msg.data[0]), int(msg.data[1]), int(msg.data[3])):
                self._ls_since = time.monotonic()
                self._ls_forced = False
        self._ls_try()

    def _ls_on_event(self, index: int) -> None:
        with self._ls_lock:
            self._gate.event(index)
        self._ls_try()

    def _ls_on_odom(self, stamp: int) -> None:
        with self._ls_lock:
            if self._gate.opened(stamp):
                self._ls_since = time.monotonic()
                self._ls_forced = False
        self._ls_try()

    def _ls_on_report(self, name: str, msg: UInt64MultiArray) -> None:
        report = Report.from_data(msg.data)
        if report is None:
            return
        with self._ls_lock:
            self._gate.report(name, report)
        self._ls_try()

    def _ls_hold_plan(self, name: str, msg: Any) -> bool:
        """Hold another robot's plan for the tick that takes it; False: take it now."""
        if self._ls_releasing or name not in self._ls_taken:
            return False
        with self._ls_lock:
            self._gate.other_plan(name)
            if getattr(self, '_waiting_for_others', False):   # the start-up: before any tick
                self._ls_taken[name] += 1
                return False
            self._ls_held_plans[name].append(msg)
        self._ls_try()
        return True

    def _ls_hold_obstacles(self, msg: Any) -> bool:
        """Hold an ObstacleArray stamped after the current tick; False: take it now."""
        if self._ls_releasing:
            return False
        stamp = ns_from_time(msg.header.stamp)
        now = self._now_ns()
        if not stamp or stamp <= now:
            return False
        with self._ls_lock:
            self._ls_held_obstacles.append((stamp, msg))
            self._ls_held_obstacles.sort(key=lambda item: item[0])
        self.get_logger().info(f'lockstep: obstacles stamped {stamp * 1e-9:.3f} s held until '
                               'that tick')
        return True

    def _ls_worker_idle(self) -> None:
        """Try to finish the tick in hand: the worker finished a request."""
        with self._ls_lock:
            self._ls_since = time.monotonic()
        self._ls_try()

    # -- the tick ------------------------------------------------------------------------

    def _ls_call(self, fn: Any, *args: Any) -> None:
        """Run a handler of planner_node as if its input arrived now (its requests staged)."""
        self._ls_releasing = True
        try:
            fn(*args)
        finally:
            self._ls_releasing = False

    def _ls_evaluate(self) -> None:
        """Take the tick's triggers (under the lock): held inputs due, then the periodic work."""
        gate = self._gate
        self._ls_plans_before = self.plans_published
        for name, held in self._ls_held_plans.items():
            due = gate.other_plans_due(name) or 0
            while held and self._ls_taken[name] < due:
                self._ls_taken[name] += 1
                self._ls_call(self._on_other_robot, name, held.pop(0))
        while self._ls_held_obstacles and self._ls_held_obstacles[0][0] <= gate.tick:
            _, msg = self._ls_held_obstacles.pop(0)
            self._ls_call(self._on_obstacles, msg)
        self._ls_call(self._on_periodic)
        gate.evaluated = True

    def _ls_try(self) -> None:
        """Go on with the tick in hand as far as its inputs allow (module docstring)."""
        with self._ls_lock:
            gate = self._gate
            if gate.tick is None or gate.tick <= gate.done:
                return
            with self._wake:
                busy = self._busy or self._pending is not None
            if busy:
                return
            if not gate.evaluated:
                if gate.missing() and not self._ls_forced:
                    return
                self._ls_evaluate()
            staged = self._ls_staged
            if staged is not None and self._ls_released_at != gate.tick:
                odom = self._odometry
                if (odom is None or odom.stamp_ns < gate.tick) and not self._ls_forced:
                    return                      # the replan starts from the sample S
                self._ls_staged = None
                self._ls_released_at = gate.tick
                with self._wake:
                    self._pending = staged
                    self._busy = True
                    self._wake.notify()
                return
            stamp = gate.finish()
            report = Report(stamp, self.plans_published, self._ls_plans_before)
            self._ls_done_pub.publish(UInt64MultiArray(data=report.data()))

    def _ls_patience(self) -> None:
        """Go on after PATIENCE s of wall time without an input the tick waits for (logged)."""
        with self._ls_lock:
            gate = self._gate
            with self._wake:
                busy = self._busy or self._pending is not None
            if (gate.tick is None or gate.tick <= gate.done or busy or self._ls_forced
                    or time.monotonic() - self._ls_since < PATIENCE):
                return
            missing = gate.missing() if not gate.evaluated else []
            odom = self._odometry
            if self._ls_staged is not None and (odom is None or odom.stamp_ns < gate.tick):
                missing.append(f'the odometry sample at {gate.tick * 1e-9:.3f} s')
            self._ls_forced = True
        self.get_logger().error(
            f'lockstep: tick {gate.tick * 1e-9:.3f} s waited {PATIENCE:g} s for '
            f'{", ".join(missing) or "nothing known"}; going on without it (this run is no '
            'longer guaranteed to repeat)')
        self._ls_try()
