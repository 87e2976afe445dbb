"""The planner's side of lockstep (``run_scenario.py --lockstep``, issue 23 item 2), without ROS.

In lockstep the simulators advance the clock one odometry sample at a time, when every
controller has acknowledged the sample (``wmr/tick_ack``). With ``lockstep: true`` the planner
is in that handshake too: it takes its replan triggers at a *tick* (the odometry sample ``S``,
or the controller's acknowledgement of ``S``, whichever comes first: the planner works beside
the controller, not after it), plans what is due at ``S`` with the clock held there, and
reports ``S`` done on
``wmr/lockstep_planner_done`` (latched, ``[S, plans published, plans published before S]``);
its simulator counts ``S`` done only then (``lockstep_planner``). A replan is timed in sim time
(:func:`wmr_planner.replanning.modelled_solve_time`): switch time ``S + lead``, no wall
deadline, iterations capped. So two runs with the same inputs give the same plans at the same
reference times, as long as every trigger is taken at the same tick.

What makes the tick of a trigger deterministic (:class:`TickGate` decides when ``S`` may be
evaluated):

- **own controller's events** (stalls; and its clock, ``stamp - time`` = its t0 exactly in
  lockstep): tick ``S`` takes the events of the samples before it; the acknowledgement of the
  previous tick says how many there were (``commands - keep-alives``: one command per event),
  and ``S`` is evaluated only when that many have arrived (by their ``index``): a stall at
  ``P`` replans at the next tick, whatever DDS delivered first;
- **other robots' plans** (``other_robots``): a plan that robot A's planner published while
  the clock was held at ``S`` is taken by robot B at the next tick: B evaluates ``S + 1`` only
  when it has A's report of ``S`` (or of ``S + 1``, which also says how many A had published
  before ``S + 1``) and then takes exactly that many of A's plans (later ones wait);
- **the robot's odometry**: a replan at ``S`` waits for the sample ``S`` (there is no later
  one while the clock is held), so it starts from the same state;
- **obstacles announced ahead** on ``wmr/obstacles``: an ObstacleArray stamped later than the
  current tick is held and taken at the first tick at or after its stamp (a scripted
  announcement repeats: publish it early, stamped with its sim time);
- **periodic replans and recoveries' retries** are evaluated at ticks, on the tick's time;
- **perceived obstacles** (``wmr/perceived_obstacles``, obstacle_tracker ``lockstep: true``
  and the sim's ``lockstep_tracker``, :mod:`wmr_sim.lockstep_node`): the sim publishes the scan
  of sample ``S`` only once ``S`` is done (this planner has reported it) and holds the clock
  until the tracker has reported that scan, its tracks published: so they arrive between the
  ticks ``S`` and ``S + 1`` and are taken at ``S + 1`` (order: scan -> tracks -> the trigger
  check of ``S + 1``).

Outside the handshake, taken at the first tick evaluated after they arrive, so their tick
varies from run to run: obstacles on ``wmr/obstacles`` stamped at or before the current tick,
goals, ``wmr/reference_path``, parameter changes and the ``wmr/plan`` service, and the other
robots' controller events (their t0; they trigger a replan only when two controllers started
more than 50 ms apart, which a lockstep common start does not).

Assumptions (not checked by the handshake): a message published before a report arrives
before the messages that the report releases (one DDS hop ahead on one host): the replan
published at ``S`` reaches the controller before the sample ``S + 1``, and the tracks of the
scan of ``S`` reach the planner before it; and the controller's events and plans use one
writer each (DDS keeps one writer's order). If an input that ``S`` waits for never comes
(e.g. an event lost before discovery matched), the gate gives up after :data:`PATIENCE` s of
wall time, says so in the log, and the run goes on, no longer guaranteed to repeat.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

__all__ = ['DONE_TOPIC', 'PATIENCE', 'Report', 'TickGate']

#: Where the planner reports its ticks done (relative: in its namespace).
DONE_TOPIC = 'wmr/lockstep_planner_done'
#: Longest wall time a tick waits for an input of the handshake before going on [s].
PATIENCE = 5.0


@dataclasses.dataclass(frozen=True)
class Report:
    """A planner's report: tick ``stamp`` [ns] done; plans published in all, and before it."""

    stamp: int
    plans: int
    plans_before: int

    @classmethod
    def from_data(cls, data: Sequence[int]) -> 'Report | None':
        """Return the report of a ``wmr/lockstep_planner_done`` message (None: malformed)."""
        if len(data) < 3:
            return None
        return cls(int(data[0]), int(data[1]), int(data[2]))

    def data(self) -> list[int]:
        """Return the message's ``data``."""
        return [self.stamp, self.plans, self.plans_before]


class TickGate:
    """When a tick may be evaluated, and what of the held inputs it takes (module docstring).

    The node feeds it (acknowledgements, events, odometry stamps, other planners' reports and
    plans) and asks :meth:`ready`; :meth:`other_plans_due` says how many of each other robot's
    plans the tick takes. No clock, no ROS.
    """

    def __init__(self, others: Sequence[str] = ()) -> None:
        self.tick: int | None = None            # the tick being handled [ns]
        self.previous: int | None = None        # the tick handled before it
        self.done = -1                          # newest tick reported done
        self.acks: dict[int, int] = {}          # recent acknowledgements: stamp -> events
        self.events = 0                         # events received (newest index + 1)
        self.odom_ns = -1                       # newest odometry stamp received
        self.reports: dict[str, Report] = {name: Report(-1, 0, 0) for name in others}
        self.received: dict[str, int] = {name: 0 for name in others}  # their plans received
        self.evaluated = False                  # the tick's triggers were taken

    def acknowledged(self, stamp: int, commands: int, keepalives: int) -> bool:
        """Take the controller's acknowledgement of ``stamp``; True when it opens a tick."""
        events = max(0, int(commands) - int(keepalives))
        self.acks[int(stamp)] = max(events, self.acks.get(int(stamp), 0))
        if len(self.acks) > 64:
            for old in sorted(self.acks)[:-32]:
                del self.acks[old]
        return self.opened(stamp)

    def opened(self, stamp: int) -> bool:
        """Open the tick ``stamp`` (odometry or acknowledgement); True when it is new."""
        stamp = int(stamp)
        if stamp <= self.done or (self.tick is not None and stamp <= self.tick):
            return False                        # the tick in hand, or a repeat of a done one
        if self.tick is not None and self.tick > self.done:
            return False                        # the tick in hand is not done yet
        self.previous, self.tick = self.tick, stamp
        self.evaluated = False
        return True

    @property
    def expected_events(self) -> int | None:
        """Events sent before the tick in hand (None: the acknowledgement is missing)."""
        if self.previous is None:
            return 0                            # the first tick: nothing before it
        return self.acks.get(self.previous)

    def event(self, index: int) -> None:
        """Note an event of the own controller (its ``index``: events so far = index + 1)."""
        self.events = max(self.events, int(index) + 1)

    def other_plan(self, name: str) -> None:
        """Note a plan of another robot received (they arrive in order: one writer)."""
        if name in self.received:
            self.received[name] += 1

    def report(self, name: str, report: Report) -> None:
        """Keep the newest report of another planner."""
        if name in self.reports and report.stamp >= self.reports[name].stamp:
            self.reports[name] = report

    def other_plans_due(self, name: str) -> int | None:
        """Return how many of ``name``'s plans the tick takes (None: its report is missing).

        Those it published before this tick: from its report of this tick (``plans_before``)
        or of the previous one (``plans``); an older report cannot tell.
        """
        report = self.reports[name]
        if self.tick is None:
            return None
        if report.stamp >= self.tick:
            return report.plans_before
        if self.previous is None or report.stamp >= self.previous:
            return report.plans if report.stamp >= 0 else 0
        return None

    def missing(self) -> list[str]:
        """Return what the tick waits for before its triggers are taken (empty: ready)."""
        if self.tick is None or self.tick <= self.done:
            return ['a tick']
        out = []
        expected = self.expected_events
        if expected is None:
            out.append('the acknowledgement of the previous sample')
        elif self.events < expected:
            out.append(f'{expected - self.events} event(s) of the controller')
        for name in self.reports:
            due = self.other_plans_due(name)
            if due is None:
                out.append(f"the report of {name}'s planner")
            elif due > self.received[name]:
                out.append(f'{due - self.received[name]} plan(s) of {name}')
        return out

    def finish(self) -> int | None:
        """Mark the tick done; return its stamp (None: no tick in hand, or done already)."""
        if self.tick is None or self.tick <= self.done:
            return None
        self.done = self.tick
        return self.tick
