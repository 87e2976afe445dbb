"""What stands between the nominal policy and the robot: bias compensation and the safety filter.

:class:`SafetyShield` is the part of the controller's tick that issue 11 adds, kept out of
``controller.py``:

- :meth:`observe` filters the odometry and estimates the input bias
  (:class:`~wmr_etc_controller.estimation.BiasObserver`); the nominal policy uses its pose;
- :meth:`build` forms the CBF constraints of :mod:`~wmr_etc_controller.safety` at the *raw*
  odometry pose (the margins assume the declared odometry error bound, which holds for the
  measurement, not for a filtered estimate);
- :meth:`held_is_unsafe` is the per-tick check of the held command (an event with reason
  ``'safety'``);
- :meth:`command` turns the nominal control into the command to send: ``u - b_hat``
  (integral action), then the safety QP over the full input box.

Obstacles come from two sources, the trajectory (its ``obstacles``) and the latched
``wmr/obstacles`` topic; the filter uses their union, so an obstacle the plan does not know
about still counts. Obstacles may move (issue 12): rows ``(x, y, R, vx, vy)`` with ``(x, y)``
at reference time 0 (the trajectory's, the parameter's) or at a clock ``stamp`` (the carrying
message's header stamp, on the clock of :meth:`EtcController.step`), converted to reference
time with the trajectory's ``t0``; the filter uses the centres predicted at each tick.

The scan (issue 25 item 4, ``controller_node``'s ``use_scan``): :meth:`set_scan` gives the
filter the newest scan's returns in the planning frame (each a point obstacle,
:mod:`wmr_safety.scan_barrier`); the shield keeps it, so a filter rebuilt for a new trajectory
(a larger robot radius) still has it. Whether a scan is fresh enough is the node's rule
(:mod:`wmr_safety.scan_intake`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

from wmr_common.lane import LanePath
from wmr_common.unicycle import ActuatorLimits, FloatArray, TimedTrajectory
from wmr_etc_controller.estimation import BiasObserver
from wmr_safety.safety import FilterResult, SafetyConfig, SafetyFilter


@dataclasses.dataclass
class ShieldStats:
    """Counters of the shield over a trajectory.

    Attributes
    ----------
    filtered : int
        Commands the safety filter changed.
    infeasible : int
        Filter solutions with no feasible input (the stop or the escape, wmr_safety).
    unsafe_held : int
        Ticks at which the held command failed the safety check.
    min_h : float
        Smallest safety barrier value (minus its odometry margin) seen [m].
    last_infeasible : str
        Why the filter last found no feasible input: the most violated barrier and h.
    """

    filtered: int = 0
    infeasible: int = 0
    unsafe_held: int = 0
    min_h: float = math.inf
    last_infeasible: str = ''


class SafetyShield:
    """Bias compensation and safety filter of the controller (module docstring).

    Parameters
    ----------
    config : SafetyConfig or None
        None: no safety filter (commands are only clipped into ``limits``).
    observer : BiasObserver
    limits : ActuatorLimits
        U_c of eq. (6).
    """

    def __init__(self, config: SafetyConfig | None, observer: BiasObserver,
                 limits: ActuatorLimits) -> None:
        self.config = config
        self.filter = SafetyFilter(config) if config is not None else None
        self.observer = observer
        self.limits = limits
        self.stats = ShieldStats()
        self._sources: dict[str, list[tuple[float, float, float, float, float]]] = {}
        self._stamps: dict[str, float | None] = {}
        self._t0: float | None = None
        self._robot_radius = config.robot_radius if config is not None else 0.0
        # The newest scan given (points, origin, stamp), for a rebuilt filter.
        self._scan: tuple[FloatArray | Sequence[Sequence[float]], tuple[float, float],
                          float | None] | None = None
        #: The last :meth:`command` or :meth:`target`: the filter moved the nominal control
        #: (a constraint was active for it), and it found an admissible input.
        self.nominal_filtered = False
        self.last_feasible = True

    # -- environment -----------------------------------------------------------------------

    def set_obstacles(self, source: str, rows: Sequence[Sequence[float]],
                      stamp: float | None = None) -> None:
        """Set the obstacles of one source ('trajectory', 'topic', ...).

        Rows ``(x, y, R)`` or ``(x, y, R, vx, vy)`` [m, m/s]; ``(x, y)`` at the clock time
        ``stamp`` [s], or at reference time 0 if ``stamp`` is None.
        """
        parsed = []
        for r in rows:
            if len(r) not in (3, 5):
                raise ValueError(f'obstacle must be (x, y, R) or (x, y, R, vx, vy), got {r!r}')
            vx, vy = (float(r[3]), float(r[4])) if len(r) == 5 else (0.0, 0.0)
            parsed.append((float(r[0]), float(r[1]), float(r[2]), vx, vy))
        if stamp is not None and not math.isfinite(stamp):
            raise ValueError(f'obstacle stamp must be finite, got {stamp!r}')
        self._sources[source] = parsed
        self._stamps[source] = None if stamp is None else float(stamp)
        self._update_obstacles()

    def _update_obstacles(self) -> None:
        if self.filter is None:
            return
        union: set[tuple[float, ...]] = set()
        for source, rows in self._sources.items():
            stamp = self._stamps.get(source)
            t_ref = 0.0 if stamp is None or self._t0 is None else stamp - self._t0
            union.update(row + (t_ref,) for row in rows)
        self.filter.set_obstacles(sorted(union))

    def set_scan(self, points: FloatArray | Sequence[Sequence[float]] | None,
                 origin: tuple[float, float], time: float | None = None) -> None:
        """Give the filter the newest scan: ``(k, 2)`` returns [m] in the planning frame.

        ``origin`` is the sensor's position [m], ``time`` the scan's stamp [s]
        (:meth:`wmr_safety.safety.SafetyFilter.set_scan`); None: no scan rows. Without a
        filter (``safety_filter`` false) it is only kept.
        """
        self._scan = None if points is None else (points, origin, time)
        if self.filter is not None:
            self.filter.set_scan(points, origin, time)

    @property
    def scan_count(self) -> int:
        """Number of scan returns the filter holds (0 without a filter)."""
        return 0 if self.filter is None else self.filter.scan_count

    @property
    def obstacles(self) -> list[tuple[float, float, float]]:
        """The union of every source's obstacles ``(x, y, R)`` (as given, not predicted)."""
        return sorted({row[:3] for rows in self._sources.values() for row in rows})

    def set_trajectory(self, trajectory: TimedTrajectory, robot_radius: float = 0.0,
                       t0: float | None = None, lane: LanePath | None = None) -> None:
        """Set the lane (the tracked path) and reset the observer and the counters.

        A ``robot_radius`` larger than the configured one (the planner's) is used instead.
        ``t0``: the clock time of reference time 0 (a new trajectory's; None keeps it), for
        the obstacles given at a clock stamp. ``lane``: the trajectory's
        :class:`LanePath`, if built already (see :meth:`EtcController.prepare`).
        """
        self.stats = ShieldStats()
        self.observer.reset()
        if t0 is not None and t0 != self._t0:
            self._t0 = float(t0)
            self._update_obstacles()
        cfg = self.config
        if cfg is None:
            return
        if robot_radius > cfg.robot_radius:
            cfg = dataclasses.replace(cfg, robot_radius=float(robot_radius))
        if cfg is not self.config or self.filter is None:
            self.config = cfg
            self.filter = SafetyFilter(cfg)
            self._update_obstacles()
            if self._scan is not None:
                self.filter.set_scan(*self._scan)
        controls = trajectory.controls
        kappa = 0.0
        for v, w in controls:
            if abs(v) > 1e-3:
                kappa = max(kappa, abs(w / v))
        self.filter.set_lane(LanePath(trajectory) if lane is None else lane,
                             min(kappa, 1.0 / cfg.look_ahead))

    # -- per tick ----------------------------------------------------------------------------

    def observe(self, t: float, pose: Sequence[float],
                sent: tuple[float, float]) -> tuple[float, float, float]:
        """Return the filtered pose for the nominal policy; ``sent`` was held since last tick."""
        return self.observer.update(t, pose, sent)

    def build(self, pose: Sequence[float], time: float) -> float:
        """Form the safety constraints at the raw pose; return the smallest barrier [m]."""
        if self.filter is None:
            return math.inf
        h = self.filter.build(float(pose[0]), float(pose[1]), float(pose[2]), time)
        if h < self.stats.min_h:
            self.stats.min_h = h
        return h

    def held_is_unsafe(self, held: tuple[float, float]) -> bool:
        """Return True if the held command violates this tick's constraints (per-tick check)."""
        if self.filter is None or self.filter.slack(held[0], held[1]) >= 0.0:
            return False
        self.stats.unsafe_held += 1
        return True

    def command(self, v: float, omega: float) -> tuple[float, float, FilterResult | None]:
        """Return the command to send for the nominal control ``(v, omega)``.

        Subtracts the bias estimate, then filters (or clips into U_c without a filter).
        Returns ``(v, omega, result)`` with the filter's result (None without a filter).
        """
        obs = self.observer
        v -= obs.bias_v
        omega -= obs.bias_w
        if self.filter is None:
            lim = self.limits
            return (min(max(v, lim.v_min), lim.v_max),
                    min(max(omega, lim.omega_min), lim.omega_max), None)
        result = self.filter.solve(v, omega)
        self.nominal_filtered = bool(result.active)
        self.last_feasible = result.feasible
        if not result.feasible:
            self.stats.infeasible += 1
            action = {'stop': 'stopping', 'escape': 'escaping (reversing allowed)'}.get(
                getattr(result, 'mode', ''), 'the best effort')
            self.stats.last_infeasible = (f'no admissible input ({result.active} most violated,'
                                          f' smallest h {result.min_h:.3f} m): {action}')
        if result.modified and result.active:
            self.stats.filtered += 1
        return result.v, result.omega, result

    def target(self, v: float, omega: float) -> tuple[float, float]:
        """Return what :meth:`command` would send now, without counting (for the trigger).

        Sets :attr:`nominal_filtered` and :attr:`last_feasible` as :meth:`command` does.
        """
        obs = self.observer
        lim = self.limits
        v = min(max(v - obs.bias_v, lim.v_min), lim.v_max)
        omega = min(max(omega - obs.bias_w, lim.omega_min), lim.omega_max)
        if self.filter is None or self.filter.slack(v, omega) >= 0.0:
            self.nominal_filtered = False
            self.last_feasible = True
            return v, omega
        result = self.filter.solve(v, omega)
        self.nominal_filtered = bool(result.active)
        self.last_feasible = result.feasible
        return result.v, result.omega
