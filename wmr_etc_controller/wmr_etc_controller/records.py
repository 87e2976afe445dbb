"""What the controller produces: events (TriggerEvent), critic states (CriticState), ticks, stats.

Plain frozen dataclasses with the fields of ``wmr_interfaces/TriggerEvent`` and
``CriticState`` (``conversions.py`` turns them into messages), the result of one tick, and the
counters over a trajectory.
"""

from __future__ import annotations

import dataclasses
import math

#: Event reasons (TriggerEvent.reason) the controller emits.
REASONS = ('first', 'trigger', 'max_interval', 'safety', 'stall', 'stop', 'resume', 'replan',
           'end')

#: Reasons of bags before 2026-12-23, no longer emitted: 'infeasible' (now the event's
#: ``infeasible`` flag, the reason keeps what caused the event).
LEGACY_REASONS = ('infeasible',)

#: Every reason, classed (issue 26 item 5): ``'trigger'`` events come from the trigger rule
#: (eq. 25 and the guard's longest interval) and keep ``min_inter_event_time`` after the
#: previous event; ``'exempt'`` events do not wait for it (a first command, the safety check
#: of the held command, a stall, a fault's stop and resume, a replan's switch, the end).
REASON_CLASS: dict[str, str] = {
    'first': 'exempt', 'trigger': 'trigger', 'max_interval': 'trigger', 'safety': 'exempt',
    'stall': 'exempt', 'stop': 'exempt', 'resume': 'exempt', 'replan': 'exempt',
    'end': 'exempt', 'infeasible': 'exempt'}

#: Reasons of trigger events; every other reason of :data:`REASON_CLASS` is exempt.
TRIGGER_REASONS = tuple(r for r, c in REASON_CLASS.items() if c == 'trigger')
#: Reasons exempt from the minimum inter-event time.
EXEMPT_REASONS = tuple(r for r, c in REASON_CLASS.items() if c == 'exempt')


def is_trigger_reason(reason: str) -> bool:
    """Return True for a trigger event's reason (:data:`TRIGGER_REASONS`), else False."""
    return REASON_CLASS.get(reason) == 'trigger'


@dataclasses.dataclass(frozen=True)
class EventRecord:
    """One event (fields as in ``wmr_interfaces/TriggerEvent``).

    Attributes
    ----------
    index : int
        Event index k from 0 at the first command of a trajectory.
    stamp : float
        Clock time of the event (the odometry sample time) [s].
    time : float
        Trajectory time ``t_k - t_0`` [s].
    inter_event_time : float
        ``t_k - t_{k-1}`` [s] (0 for the first event).
    mismatch, threshold : float
        ``|e_u|`` and the threshold of eq. (25) at the event.
    reason : str
        One of :data:`REASONS`.
    tracking_error : tuple of 3 floats
        ``e`` of eq. (3) [m, m, rad] (inertial frame, heading wrapped) at the measured pose
        (the odometry sample), not at the pose observer's estimate the policy uses.
    h_cbf : float
        Eq. (15) [m].
    v, omega : float
        The command sent [m/s, rad/s].
    bellman_residual : float
        delta_k of eq. (27) for the interval that ended here (0 without an update).
    infeasible : bool
        The safety filter found no input satisfying every constraint and sent its fallback
        (issue 22); the reason keeps what caused the event.
    """

    index: int
    stamp: float
    time: float
    inter_event_time: float
    mismatch: float
    threshold: float
    reason: str
    tracking_error: tuple[float, float, float]
    h_cbf: float
    v: float
    omega: float
    bellman_residual: float
    infeasible: bool = False


@dataclasses.dataclass(frozen=True)
class CriticRecord:
    """The critic after an event (fields as in ``wmr_interfaces/CriticState``).

    Attributes
    ----------
    event_index : int
    stamp : float
        Clock time [s].
    weights : tuple of floats
        W after the jump (28).
    bellman_residual : float
        delta_k of eq. (27) that drove the update (0 without one).
    value : float
        ``V(z) = W^T Phi(z) + B_bound(z)`` of eq. (26) at the event.
    weight_drift : float
        ``|W - W0|``.
    """

    event_index: int
    stamp: float
    weights: tuple[float, ...]
    bellman_residual: float
    value: float
    weight_drift: float


@dataclasses.dataclass(frozen=True)
class TickResult:
    """What one tick produced.

    Attributes
    ----------
    command : tuple of 2 floats or None
        ``(v, omega)`` to send now [m/s, rad/s], only at events; None means keep holding
        (or, before a reference / after the end, send nothing).
    event : EventRecord or None
    critic : CriticRecord or None
    tracking_error : tuple of 3 floats or None
        e of eq. (3) at this tick (None without a reference).
    h_cbf : float
        Eq. (15) at this tick [m] (nan without a reference).
    mismatch, threshold : float
        ``|e_u|`` and the threshold of (25) at this tick (nan when not evaluated).
    running_cost : float
        Integrand of (27) at this tick (nan when learning is off).
    """

    command: tuple[float, float] | None = None
    event: EventRecord | None = None
    critic: CriticRecord | None = None
    tracking_error: tuple[float, float, float] | None = None
    h_cbf: float = math.nan
    mismatch: float = math.nan
    threshold: float = math.nan
    running_cost: float = math.nan


@dataclasses.dataclass
class ControllerStats:
    """Counters over the current trajectory.

    Attributes
    ----------
    ticks : int
        Samples processed while tracking.
    events : int
        Events (commands sent), all reasons.
    reasons : dict
        Events per reason.
    ubar_floored : int
        Ticks where ubar of (18) was floored (u_steady on an actuator limit).
    u_steady_clipped : int
        Ticks where the reference control lay outside U_c and was clipped into it.
    commands_clipped : int
        Commands changed by the final clip to U_c (should stay 0).
    max_inter_event_time : float
        Longest time between consecutive events [s].
    min_h_cbf : float
        Smallest h_cbf seen [m].
    cost : float
        Accumulated cost ``int (eps^T Q eps + u_mm^T R u_mm + B) dt`` of what the robot
        executed (the held command, ``u_mm = u - u_steady``), quadratic in the input so that
        every mode is measured alike (R_u of eq. 18 is bounded and depends on ubar); up to
        the end of the trajectory (not over the approach to the end pose).
    infeasible_events : int
        Events whose command is the safety filter's fallback (``EventRecord.infeasible``).
    min_trigger_inter_event_time : float
        Shortest ``inter_event_time`` of a trigger event (:data:`TRIGGER_REASONS`) [s]
        (inf: none yet); never below ``min_inter_event_time`` in mode 'etc'.
    trigger_holds : int
        Ticks at which the trigger fired but was held by ``min_inter_event_time``.
    stalls : int
        Stall episodes (events with reason 'stall'; :mod:`~wmr_etc_controller.liveness`).
    stall_time : float
        Time spent in stall episodes, from each one's detection until it cleared [s].
    last_stall : str
        What the last stall was (the criterion and its figures), for the log.
    arrived : bool or None
        After the end: True once the robot came within ``goal_tolerance`` of the end pose,
        False if ``arrival_timeout`` ran out first; None before the end.
    arrival_distance : float
        Distance from the end pose at the 'end' event [m] (nan before).
    arrival_delay : float
        Time from the end of the trajectory to the 'end' event [s] (nan before).
    """

    ticks: int = 0
    events: int = 0
    reasons: dict[str, int] = dataclasses.field(default_factory=dict)
    ubar_floored: int = 0
    u_steady_clipped: int = 0
    commands_clipped: int = 0
    max_inter_event_time: float = 0.0
    min_h_cbf: float = math.inf
    cost: float = 0.0
    infeasible_events: int = 0
    min_trigger_inter_event_time: float = math.inf
    trigger_holds: int = 0
    stalls: int = 0
    stall_time: float = 0.0
    last_stall: str = ''
    arrived: bool | None = None
    arrival_distance: float = math.nan
    arrival_delay: float = math.nan
