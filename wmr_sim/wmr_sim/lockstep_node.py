"""The simulator's side of lockstep (``run_scenario.py --lockstep``, issues 14 and 23).

A mixin of :class:`wmr_sim.sim_node.SimNode`: the clock advances by one odometry period per
acknowledged sample, so a run goes as fast as its nodes and repeats exactly. It uses the
node's lock, publishers, odometry message and ``_run_steps``.

N robots, one clock. The first robot's sim owns the clock (``publish_clock``); the others
follow it (``use_sim_time``). Each sim runs the handshake with its own controller (its own
``wmr/tick_ack`` and ``cmd_vel``). A follower that has its sample at ``S`` done reports it on
``wmr/lockstep_done`` (``[S]``, latched) and steps its physics when ``/clock`` passes on; the
clock owner advances (and publishes ``/clock``) only when its own sample ``S`` is done and every
one of ``lockstep_followers`` has reported ``S`` done. So no robot moves on before every
controller has answered and every robot's commands have arrived at its own sim, in separate
processes and in one process alike. In one process (``--single-process``) a follower and its
clock owner find each other here (:data:`FOLLOWERS`, as the simulators find their peers in
:mod:`wmr_sim.peers`): the follower's report is a call, and the owner steps the follower's
physics with its own (the follower still sees /clock, then with nothing owed), which saves
two DDS hops a tick.

The planner in the handshake (``lockstep_planner``, issue 23 item 2). A sim whose robot's
planner runs with ``lockstep: true`` counts its sample ``S`` done only when that planner has
also reported ``S`` done on ``wmr/lockstep_planner_done`` (latched, ``[S, ...]``: the planner
took its triggers at ``S`` and published what was due, :mod:`wmr_planner.lockstep`). So the
clock does not pass a tick at which a replan became due before the replan (or its refusal) is
published; a follower reports ``S`` to the clock owner only then, so the owner waits for every
robot's planner. In one process the report goes over DDS too (the planner does not know the
simulator: layering).

The scan and the tracker in the handshake (``lockstep_tracker``, issue 23 items 2 and 5). In
lockstep a scan cast at sample ``S`` (``publish_scan``) is not published with the odometry of
``S``: it is held and published once ``S`` is done (the controller acknowledged it and its
commands arrived, the planner reported it), so the controller (``use_scan``) and the tracker
take it after ``S`` and before ``S + 1``, every run alike (published with the odometry, it
raced the sample: the controller's filter used it at ``S`` or at ``S + 1``). With
``lockstep_tracker`` the sample then waits until the robot's ``obstacle_tracker``
(``lockstep: true``) has reported that scan done on ``wmr/lockstep_tracker_done`` (latched,
``[scan stamp, track messages published]``; a refused scan is reported too), so its tracks are
published before the clock moves on and the planner takes them at the trigger check of
``S + 1`` (:mod:`wmr_planner.lockstep`). Order within one step of the clock: odometry ``S`` ->
controller and planner at ``S`` -> scan ``S`` -> tracks -> ``/clock`` ``S + 1``. A scan not
reported within half a second of wall time is published again with its sample (lost, or sent
before the tracker matched); the tracker reports a repeat without tracking it again.
"""

from __future__ import annotations

import copy
import time
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import LaserScan
from std_msgs.msg import UInt64MultiArray

from wmr_sim.peers import PeerRegistry

__all__ = ['DONE_TOPIC', 'FOLLOWERS', 'LockstepMixin', 'PLANNER_DONE_TOPIC',
           'TRACKER_DONE_TOPIC']

#: Where a follower reports its samples done (relative: in its namespace).
DONE_TOPIC = 'wmr/lockstep_done'
#: Where the robot's planner reports its ticks done (relative; wmr_planner.lockstep's).
PLANNER_DONE_TOPIC = 'wmr/lockstep_planner_done'
#: Where the robot's obstacle_tracker reports its scans done (relative; its ``lockstep``).
TRACKER_DONE_TOPIC = 'wmr/lockstep_tracker_done'
#: Wall time a scan waits for the tracker's report before the sim says so [s].
_TRACKER_PATIENCE = 5.0
_QUIET = SubscriptionEventCallbacks(use_default_callbacks=False)
_LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
#: Lockstep followers of this process by the resolved name of their report topic.
FOLLOWERS = PeerRegistry()


class LockstepMixin:
    """Lockstep handshake methods of the sim node (see the module docstring)."""

    # Provided by SimNode.
    _lock: Any
    _settings: Any
    _odom_pub: Any
    _odom_msg: Any
    _clock_pub: Any
    _scan_pub: Any
    _dt: float
    create_publisher: Any
    create_subscription: Any
    create_timer: Any
    get_logger: Any
    resolve_topic_name: Any
    stamp_ns: Any
    _run_steps: Any

    def _start_lockstep(self) -> None:
        """Lockstep: the clock advances by one odometry period per acknowledged sample.

        The controller acknowledges each odometry sample on ``wmr/tick_ack``
        (std_msgs/UInt64MultiArray ``[stamp_ns, commands_sent, ready]``). The sample at
        ``stamp_ns`` is done when the acknowledgement is ``ready`` (the controller has its
        reference: planning holds the clock) and this sim has received ``commands_sent``
        commands (DDS does not order topics). The clock owner then advances one odometry
        period (publishing /clock and the next sample) once every follower reported the
        same sample done; a follower reports it and steps on the next /clock. A sample that
        is not acknowledged within half a second of wall time is published again (a discovery
        race at start-up); the controller acknowledges a repeat without processing it again.
        """
        self._lockstep_commands = 0
        self._lockstep_ack: tuple[int, int] | None = None   # (commands, ready) of the sample
        self._lockstep_progress = time.monotonic()
        self._ack_sub = self.create_subscription(  # reliable; no QoS-event waitables
            UInt64MultiArray, 'wmr/tick_ack', self._on_tick_ack, QoSProfile(depth=10),
            event_callbacks=_QUIET)
        self._lockstep_owner = self._clock_pub is not None
        # Followers' reports by resolved topic: the newest stamp each reported done.
        self._followers_done: dict[str, int] = {}
        self._done_subs = []
        self._done_pub = None
        self._done_msg = UInt64MultiArray(data=[0])
        # In one process: the followers to step (owner), or the owner to call (follower).
        self._local_followers: dict[str, Any] = {}
        self._local_owner: tuple[Any, str] | None = None
        self._lockstep_calls: list[Any] = []     # to make once the lock is released
        self._lockstep_waits: list[Any] = []
        # The planner's newest tick reported done [ns] (lockstep_planner; -1: none yet).
        self._planner_done = -1
        if self._settings.lockstep_planner:
            self._planner_sub = self.create_subscription(
                UInt64MultiArray, PLANNER_DONE_TOPIC, self._on_planner_done, _LATCHED,
                event_callbacks=_QUIET)
        # Scans cast at the sample in hand, published once it is done; the newest published
        # (and its stamp [ns]); the tracker's newest scan reported done (lockstep_tracker).
        self._held_scans: list[LaserScan] = []
        self._scan_sent: LaserScan | None = None
        self._scan_sent_ns = -1
        self._scan_sent_at = 0.0                # when it was first published [s, monotonic]
        self._tracker_done = -1
        if self._settings.lockstep_tracker:
            self._tracker_sub = self.create_subscription(
                UInt64MultiArray, TRACKER_DONE_TOPIC, self._on_tracker_done, _LATCHED,
                event_callbacks=_QUIET)
        if self._lockstep_owner:
            for name in self._settings.lockstep_followers:
                done_topic = self.resolve_topic_name(f'{name.rstrip("/")}/{DONE_TOPIC}')
                self._followers_done[done_topic] = -1
                self._done_subs.append(self.create_subscription(
                    UInt64MultiArray, done_topic,
                    lambda msg, t=done_topic: self._on_follower_done(t, msg), _LATCHED,
                    event_callbacks=_QUIET))
                self._lockstep_waits.append(
                    lambda node, t=done_topic: self._use_local_follower(t, node))
                FOLLOWERS.find(done_topic, self._lockstep_waits[-1])
            self._lockstep_timer = self.create_timer(0.5, self._on_lockstep_idle)
        else:
            self._done_topic = self.resolve_topic_name(DONE_TOPIC)
            self._done_pub = self.create_publisher(UInt64MultiArray, DONE_TOPIC, _LATCHED)
            FOLLOWERS.register(self._done_topic, self)
            self._clock_sub = self.create_subscription(
                ClockMsg, '/clock', self._on_lockstep_clock,
                QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE),
                event_callbacks=_QUIET)
            # The node clock is the held sim time: the idle check runs on the wall clock.
            self._lockstep_timer = self.create_timer(
                0.5, self._on_lockstep_idle, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def lockstep_waiting_for(self) -> list[str]:
        """Return the followers' report topics whose report of the current sample is missing."""
        with self._lock:
            now = self.stamp_ns()
            return sorted(t for t, s in self._followers_done.items() if s < now)

    def _stop_lockstep(self) -> None:
        """Leave the in-process registry (the node is being destroyed)."""
        if getattr(self, '_done_topic', None):
            FOLLOWERS.unregister(self._done_topic, self)
        for wait in getattr(self, '_lockstep_waits', ()):
            FOLLOWERS.forget(wait)
        owner = getattr(self, '_local_owner', None)
        if owner is not None:
            owner[0]._drop_local_follower(owner[1], self)

    def _use_local_follower(self, done_topic: str, node: Any) -> None:
        """Owner: ``node`` is the follower of ``done_topic``, in this process."""
        with self._lock:
            self._local_followers[done_topic] = node
        with node._lock:
            node._local_owner = (self, done_topic)
        self.get_logger().info(f'lockstep: the follower of {done_topic} is in this process '
                               f'(its reports and steps are calls)')

    def _drop_local_follower(self, done_topic: str, node: Any) -> None:
        with self._lock:
            if self._local_followers.get(done_topic) is node:
                del self._local_followers[done_topic]

    def _lockstep_run_calls(self) -> None:
        """Make the calls to the other sims of this process noted under the lock."""
        while self._lockstep_calls:
            self._lockstep_calls.pop(0)()

    def _on_tick_ack(self, msg: UInt64MultiArray) -> None:
        if len(msg.data) < 3:
            return
        with self._lock:
            if int(msg.data[0]) != self.stamp_ns():
                return                          # an acknowledgement of an older sample
            self._lockstep_ack = (int(msg.data[1]), int(msg.data[2]))
            self._lockstep_advance()
        self._lockstep_run_calls()

    def _on_planner_done(self, msg: UInt64MultiArray) -> None:
        if len(msg.data) < 1:
            return
        with self._lock:
            if int(msg.data[0]) > self._planner_done:
                self._planner_done = int(msg.data[0])
                self._lockstep_advance()
        self._lockstep_run_calls()

    def _on_tracker_done(self, msg: UInt64MultiArray) -> None:
        if len(msg.data) < 1:
            return
        with self._lock:
            if int(msg.data[0]) > self._tracker_done:
                self._tracker_done = int(msg.data[0])
                self._lockstep_advance()
        self._lockstep_run_calls()

    def _lockstep_hold_scan(self, msg: LaserScan) -> None:
        """Keep a copy of the scan just cast, to publish once its sample is done."""
        self._held_scans.append(copy.deepcopy(msg))

    def _lockstep_waits_for_tracker(self) -> bool:
        """Tell whether the newest scan published is not reported done by the tracker."""
        return self._settings.lockstep_tracker and self._tracker_done < self._scan_sent_ns

    def _on_follower_done(self, done_topic: str, msg: UInt64MultiArray) -> None:
        if len(msg.data) < 1:
            return
        self._follower_done(done_topic, int(msg.data[0]))

    def _follower_done(self, done_topic: str, stamp: int) -> None:
        with self._lock:
            if stamp > self._followers_done.get(done_topic, stamp):
                self._followers_done[done_topic] = stamp
                self._lockstep_advance()
        self._lockstep_run_calls()

    def _lockstep_advance(self) -> None:
        """Go on from the current sample if it is done (under the lock).

        The clock owner advances one odometry period when every follower has reported the
        sample done too; a follower reports it (and steps on the next /clock).
        """
        ack = self._lockstep_ack
        if ack is None or not ack[1] or self._lockstep_commands < ack[0]:
            return
        if self._settings.lockstep_planner and self._planner_done < self.stamp_ns():
            return                              # the planner has not taken this tick yet
        if self._held_scans:                    # the sample is done: now its scan
            for scan in self._held_scans:
                self._scan_pub.publish(scan)
            self._scan_sent = self._held_scans[-1]
            self._scan_sent_ns = (self._scan_sent.header.stamp.sec * 1_000_000_000
                                  + self._scan_sent.header.stamp.nanosec)
            self._held_scans.clear()
            self._scan_sent_at = time.monotonic()
        if self._lockstep_waits_for_tracker():
            return                              # the tracker has not reported the scan yet
        if not self._lockstep_owner:
            self._lockstep_ack = None
            self._lockstep_progress = time.monotonic()
            stamp = self.stamp_ns()
            if self._local_owner is not None:
                owner, done_topic = self._local_owner
                self._lockstep_calls.append(lambda: owner._follower_done(done_topic, stamp))
            else:
                self._done_msg.data = [stamp]
                self._done_pub.publish(self._done_msg)
            return
        if self._followers_done:
            now = self.stamp_ns()
            if any(stamp < now for stamp in self._followers_done.values()):
                return                          # a follower's robot is not done yet
        self._lockstep_ack = None
        self._lockstep_progress = time.monotonic()
        self._run_steps(self._settings.odom_every)
        if self._local_followers:
            target = self.stamp_ns()
            for node in self._local_followers.values():
                self._lockstep_calls.append(lambda n=node: n._lockstep_step_to(target))

    def _on_lockstep_clock(self, msg: ClockMsg) -> None:
        """Follower: step the physics up to the clock owner's new time."""
        self._lockstep_step_to(msg.clock.sec * 1_000_000_000 + msg.clock.nanosec)

    def _lockstep_step_to(self, target: int) -> None:
        """Follower: run the physics steps up to the clock time ``target`` [ns]."""
        with self._lock:
            owed = round((target - self.stamp_ns()) / (self._dt * 1e9))
            if owed <= 0:
                return
            self._lockstep_ack = None           # the clock went on: the sample was done
            self._lockstep_progress = time.monotonic()
            self._run_steps(owed)

    def _on_lockstep_idle(self) -> None:
        with self._lock:
            if time.monotonic() - self._lockstep_progress < 0.5 or (
                    self._lockstep_ack is not None and not self._lockstep_ack[1]):
                return                          # moving, or held by a controller planning
            self._lockstep_progress = time.monotonic()
            self._odom_pub.publish(self._odom_msg)     # the same sample (same noise) again
            if self._lockstep_waits_for_tracker():
                self._scan_pub.publish(self._scan_sent)    # and its scan
                waited = time.monotonic() - self._scan_sent_at
                if waited >= _TRACKER_PATIENCE:     # not a start-up's discovery race
                    self.get_logger().warning(
                        f'lockstep: the scan at {self._scan_sent_ns * 1e-9:.3f} s waits '
                        f'{waited:.0f} s for its report on {TRACKER_DONE_TOPIC} (is '
                        'obstacle_tracker running with lockstep:=true?); published again',
                        throttle_duration_sec=10.0)
