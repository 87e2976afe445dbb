"""Configuration of the event-triggered controller: every gain and option, validated.

:class:`ControllerConfig` carries the same names as the parameters of ``controller_node``; it
checks each value and the rules across values (eq. 19's ``alpha^2 > max(R)``, the learning
gains of the law in use, the trigger's cap against the input box U_c of eq. 6) and raises
:class:`ControllerConfigError`, a :class:`wmr_common.parameters.ParameterError`, so the node
and a script catch one error type.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from wmr_common.parameters import ParameterError
from wmr_common.unicycle import ActuatorLimits
from wmr_etc_controller.critic import BASES, Basis
from wmr_etc_controller.learning import validate_learning_gains
from wmr_etc_controller.learning_safeguards import linear_region, MONITOR_WINDOW
from wmr_etc_controller.liveness import LivenessConfig
from wmr_etc_controller.policy import TRIGGER_FORMS, TriggerRule, validate_attenuation
from wmr_safety.safety import SafetyConfig

#: Controller modes.
MODES = ('etc', 'periodic', 'kanayama')
#: Where the lane of eq. (15) is measured from.
LANE_REFERENCES = ('path', 'reference_point')
#: Keywords of ``initial_weights`` (any other string is a file path).
INITIAL_WEIGHTS = ('game', 'lqr', 'zeros')


class ControllerConfigError(ParameterError):
    """An invalid controller parameter; the message names the parameter and its range."""


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
        raise ControllerConfigError(f'{name} must be positive and finite, got {value!r}')


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Every gain and option of the controller (the node's parameters carry the same names).

    Attributes
    ----------
    mode : str
        ``'etc'`` (default), ``'periodic'`` or ``'kanayama'``.
    Q : tuple of 3 floats
        Diagonal of Q in eq. (17) on the reference-frame error (along-track [1/m^2],
        cross-track [1/m^2], heading [1/rad^2]), positive.
    R : tuple of 2 floats
        Diagonal of R in eq. (18) (``[s^2/m^2, s^2/rad^2]``), positive.
    alpha : float
        Attenuation level of eq. (19), (23), (25); ``alpha^2 > max(R)`` required (game Riccati).
    gamma : float
        Zeno guard of eq. (25) [norm of (m/s, rad/s)], positive.
    alpha1, alpha2 : float
        Learning gains. ``learning_law`` ``'paper'``/``'energy'``: of eq. (29) and (28),
        Theorem 1's ``0 < alpha1 < 1``, ``0 < alpha2 < 1/2``; ``'value_iteration'``: alpha1
        is the rate of ``dP/ds = Ric(P)`` [1/s], positive, alpha2 unused.
    k_p : float
        Barrier gain of eq. (16), positive.
    c : float
        Regulariser of B_bound in eq. (26) [m], positive.
    lane_half_width : float
        r_hw of eq. (15) [m], positive.
    use_barrier : bool
        False removes B and B_bound (no lane keeping; for comparison).
    lane_reference : str
        ``'path'`` (default): d_proj of eq. (15) at the orthogonal projection of the robot onto
        zeta'_d (the paper's "projection point"); ``'reference_point'``: the cross-track
        error at the current time-indexed reference point (see docs/paper_readings.md).
    v_min, v_max, omega_min, omega_max : float
        U_c of eq. (6) [m/s, rad/s].
    ubar_floor : float
        Floor of ubar in eq. (18) [m/s, rad/s], positive.
    basis : str
        Critic basis of eq. (26), one of :data:`critic.BASES`.
    initial_weights : str or tuple of floats
        ``'game'`` (default): W* of the game Riccati equation linearised at the trajectory's
        mean speed and turn rate (``critic.game_weights``); ``'lqr'``: the LQR value there;
        ``'zeros'``; a file path (any other string); or the weights themselves.
    lqr_speed : float
        Nominal reference speed of the ``'game'``/``'lqr'`` weights and of the learner's
        stabilising set [m/s]; 0 takes the trajectory's mean speed (and mean turn rate).
    learning : bool
        Adapt the critic at events (docs/game_formulation.md).
    learning_law : str
        ``'value_iteration'`` (default), ``'paper'`` ((28)-(29) as printed) or ``'energy'``.
    weight_bound : float
        Largest ``|W - W*|`` of the learner's stabilising set
        (``learning_safeguards.LyapunovSet``), positive.
    linearity_tolerance : float
        The learning region: samples where the linearisation or the tanh of (22) is off by
        more than this are not learnt from (``learning_safeguards.linear_region``), in
        [0, 0.5); 0: all.
    monitor_window : float
        Window of the learning's rollback monitor [s], >= 0 (0: no monitor).
    probing_v, probing_omega : float
        Probing signal amplitudes [m/s, rad/s], >= 0 (0: off, the default).
    trigger_form : str
        ``'guarded'`` (default) or ``'paper'``.
    threshold_cap : float
        Guarded trigger: largest threshold [norm of (m/s, rad/s)]; ``gamma <= cap <`` the
        smallest width of U_c.
    max_inter_event_time : float
        Guarded trigger: longest time between events [s], positive.
    min_inter_event_time : float
        Mode 'etc': shortest time from any event to a trigger event [s], ``>= 0`` and below
        ``max_inter_event_time`` (issue 26 item 5; exempt reasons: ``records.REASON_CLASS``).
    stall_speed, stall_time, chatter_time, filter_hold_time : float
        Stall detection (``liveness.py``) [m/s, s, s, s], positive.
    stall_brake_time : float
        After a stall the robot stands (zero nominal command, through the safety filter)
        until the next trajectory takes effect, for at most this long [s], ``>= 0``; 0: it
        keeps tracking the plan that stalled (``EtcController.braking``).
    goal_tolerance, arrival_timeout : float
        The approach to the end pose after the trajectory (``liveness.py``) [m, s].
    kanayama_k_x, kanayama_k_y, kanayama_k_theta : float
        Gains of the Kanayama baseline [1/s, 1/m^2, 1/m], positive.
    safety_filter : bool
        Pass every command through the CBF safety filter (``safety.py``): lane and obstacles.
    look_ahead : float
        ``l``, distance of the look-ahead point of the safety barriers [m], > 0.
    safety_margin : float
        ``eps_s``: clearance the filter keeps between the robot disc and every obstacle [m].
    robot_radius : float
        ``r`` [m]; the trajectory's own robot radius is used when larger.
    cbf_rate : float
        ``k_alpha`` of the CBF condition ``h' >= -k_alpha h`` [1/s], > 0.
    disturbance_bound_v, disturbance_bound_omega : float
        Declared bound on the input disturbance [m/s, rad/s], >= 0 (robust margins).
    odom_error_xy, odom_error_theta : float
        Declared bound on the odometry pose error [m, rad], >= 0.
    sampling_period : float
        Longest time between odometry samples the filter's margins allow for [s], > 0.
    safety_weights : tuple of 2 floats
        Weights of the filter's QP on changes of v and omega [s^2/m^2, s^2/rad^2], positive.
        Not R of (18): the look-ahead point moves only ``l omega`` by turning, so with equal
        weights the filter brakes in front of an obstacle instead of steering round it.
    observer_gain : float
        alpha of the pose observer (``estimation.py``), in [0, 1); 0 = raw odometry.
    bias_gain : float
        beta of the input-bias estimate (integral action), in [0, observer_gain); 0 = off.
    scan_sectors : int
        Angular sectors of the filter's scan reduction (``use_scan``,
        :mod:`wmr_safety.scan_barrier`), in [1, 360]: at most that many scan rows.
    """

    mode: str = 'etc'
    Q: tuple[float, ...] = (1.0, 4.0, 1.0)
    R: tuple[float, ...] = (1.0, 1.0)
    alpha: float = 1.2
    gamma: float = 0.02
    alpha1: float = 0.5
    alpha2: float = 0.25
    k_p: float = 0.1
    c: float = 0.1
    lane_half_width: float = 0.4
    use_barrier: bool = True
    lane_reference: str = 'path'
    v_min: float = -0.2
    v_max: float = 1.0
    omega_min: float = -1.5
    omega_max: float = 1.5
    ubar_floor: float = 1e-3
    basis: str = 'quadratic'
    initial_weights: str | tuple[float, ...] = 'game'
    lqr_speed: float = 0.0
    learning: bool = False
    learning_law: str = 'value_iteration'
    weight_bound: float = 1.0
    linearity_tolerance: float = 0.02
    monitor_window: float = MONITOR_WINDOW
    probing_v: float = 0.0
    probing_omega: float = 0.0
    trigger_form: str = 'guarded'
    threshold_cap: float = 0.1
    max_inter_event_time: float = 2.0
    min_inter_event_time: float = 0.05
    stall_speed: float = 0.05
    stall_time: float = 1.0
    chatter_time: float = 0.5
    filter_hold_time: float = 2.0
    stall_brake_time: float = 3.0
    goal_tolerance: float = 0.05
    arrival_timeout: float = 10.0
    kanayama_k_x: float = 1.0
    kanayama_k_y: float = 4.0
    kanayama_k_theta: float = 4.0
    safety_filter: bool = True
    look_ahead: float = 0.05
    safety_margin: float = 0.02
    robot_radius: float = 0.2
    cbf_rate: float = 10.0
    disturbance_bound_v: float = 0.1
    disturbance_bound_omega: float = 0.3
    odom_error_xy: float = 0.005
    odom_error_theta: float = 0.01
    sampling_period: float = 0.02
    safety_weights: tuple[float, ...] = (1.0, 0.01)
    observer_gain: float = 0.05
    bias_gain: float = 0.000625
    scan_sectors: int = 16

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ControllerConfigError(f'mode must be one of {MODES}, got {self.mode!r}')
        q = tuple(float(x) for x in self.Q)
        r = tuple(float(x) for x in self.R)
        if len(q) != 3 or not all(math.isfinite(x) and x > 0.0 for x in q):
            raise ControllerConfigError(f'Q must be 3 positive finite numbers, got {self.Q!r}')
        if len(r) != 2 or not all(math.isfinite(x) and x > 0.0 for x in r):
            raise ControllerConfigError(f'R must be 2 positive finite numbers, got {self.R!r}')
        object.__setattr__(self, 'Q', q)
        sw = tuple(float(x) for x in self.safety_weights)
        if len(sw) != 2 or not all(math.isfinite(x) and x > 0.0 for x in sw):
            raise ControllerConfigError(
                f'safety_weights must be 2 positive finite numbers, got {self.safety_weights!r}')
        object.__setattr__(self, 'safety_weights', sw)
        object.__setattr__(self, 'R', r)
        for name in ('alpha', 'gamma', 'k_p', 'c', 'lane_half_width', 'ubar_floor',
                     'weight_bound', 'threshold_cap', 'max_inter_event_time', 'kanayama_k_x',
                     'kanayama_k_y', 'kanayama_k_theta', 'look_ahead', 'cbf_rate',
                     'sampling_period'):
            _positive(name, getattr(self, name))
        try:
            self.trigger
            self.liveness
            validate_attenuation(self.alpha, r)
            validate_learning_gains(self.alpha1, self.alpha2, self.learning_law)
            linear_region(self.linearity_tolerance)
            self.limits
        except ValueError as exc:
            raise ControllerConfigError(str(exc)) from None
        if self.lane_reference not in LANE_REFERENCES:
            raise ControllerConfigError(f'lane_reference must be one of {LANE_REFERENCES}, '
                                        f'got {self.lane_reference!r}')
        if self.basis not in BASES:
            raise ControllerConfigError(f'basis must be one of {BASES}, got {self.basis!r}')
        if self.trigger_form not in TRIGGER_FORMS:
            raise ControllerConfigError(
                f'trigger_form must be one of {TRIGGER_FORMS}, got {self.trigger_form!r}')
        if self.threshold_cap < self.gamma:
            raise ControllerConfigError(
                f'threshold_cap ({self.threshold_cap!r}) must be at least gamma '
                f'({self.gamma!r})')
        width = min(self.v_max - self.v_min, self.omega_max - self.omega_min)
        if not self.threshold_cap < width:
            raise ControllerConfigError(
                f'threshold_cap ({self.threshold_cap!r}) must be below the smallest width of '
                f'the input box U_c ({width!r}), or the guarded trigger could lock out')
        if self.ubar_floor >= 0.5 * width:
            raise ControllerConfigError(
                f'ubar_floor ({self.ubar_floor!r}) must be below half the smallest width of '
                f'U_c ({0.5 * width!r})')
        if not (math.isfinite(self.monitor_window) and self.monitor_window >= 0.0):
            raise ControllerConfigError(
                f'monitor_window must be >= 0 and finite, got {self.monitor_window!r}')
        if not (math.isfinite(self.lqr_speed) and self.lqr_speed >= 0.0):
            raise ControllerConfigError(f'lqr_speed must be >= 0, got {self.lqr_speed!r}')
        for name in ('probing_v', 'probing_omega'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ControllerConfigError(f'{name} must be >= 0, got {value!r}')
        for name in ('stall_brake_time', 'safety_margin', 'robot_radius', 'disturbance_bound_v',
                     'disturbance_bound_omega', 'odom_error_xy', 'odom_error_theta'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise ControllerConfigError(f'{name} must be >= 0 and finite, got {value!r}')
        if not (math.isfinite(self.observer_gain) and 0.0 <= self.observer_gain < 1.0):
            raise ControllerConfigError(
                f'observer_gain must lie in [0, 1), got {self.observer_gain!r}')
        if (isinstance(self.scan_sectors, bool) or not isinstance(self.scan_sectors, int)
                or not 1 <= self.scan_sectors <= 360):
            raise ControllerConfigError(f'scan_sectors must be an integer in [1, 360], got '
                                        f'{self.scan_sectors!r}')
        if not (math.isfinite(self.bias_gain) and 0.0 <= self.bias_gain
                and (self.bias_gain < self.observer_gain or self.bias_gain == 0.0)):
            raise ControllerConfigError(
                f'bias_gain ({self.bias_gain!r}) must lie in [0, observer_gain = '
                f'{self.observer_gain!r}) (0 turns the bias estimate off)')
        if self.safety_filter and self.look_ahead >= self.lane_half_width:
            raise ControllerConfigError(
                f'look_ahead ({self.look_ahead!r}) must be below lane_half_width '
                f'({self.lane_half_width!r}): the lane barrier is tightened by it')
        if self.c >= self.lane_half_width:
            raise ControllerConfigError(
                f'c ({self.c!r}) must be below lane_half_width ({self.lane_half_width!r})')
        w0 = self.initial_weights
        if isinstance(w0, str):
            if w0 not in INITIAL_WEIGHTS and not w0.strip():
                raise ControllerConfigError(f'initial_weights must be one of '
                                            f'{INITIAL_WEIGHTS}, a file path or a list of '
                                            'weights, got an empty string')
        else:
            size = Basis(self.basis).size
            values = tuple(float(x) for x in w0)
            if len(values) != size or not all(math.isfinite(x) for x in values):
                raise ControllerConfigError(f'initial_weights must hold {size} finite numbers '
                                            f'for basis {self.basis!r}, got {w0!r}')
            object.__setattr__(self, 'initial_weights', values)

    @property
    def limits(self) -> ActuatorLimits:
        """U_c of eq. (6)."""
        return ActuatorLimits(self.v_min, self.v_max, self.omega_min, self.omega_max)

    @property
    def trigger(self) -> TriggerRule:
        """The trigger rule of eq. (25) built from this configuration."""
        return TriggerRule(self.trigger_form, self.alpha, self.gamma, self.threshold_cap,
                           self.max_inter_event_time, self.min_inter_event_time)

    @property
    def liveness(self) -> LivenessConfig:
        """Stall detection and arrival settings (``liveness.py``)."""
        return LivenessConfig(self.stall_speed, self.stall_time, self.chatter_time,
                              self.filter_hold_time, self.goal_tolerance, self.arrival_timeout)

    @property
    def safety(self) -> SafetyConfig | None:
        """Settings of the safety filter (``safety.py``), or None when it is off."""
        if not self.safety_filter:
            return None
        return SafetyConfig(self.limits, (self.safety_weights[0], self.safety_weights[1]),
                            self.look_ahead,
                            self.safety_margin, self.robot_radius, self.lane_half_width,
                            self.cbf_rate, self.disturbance_bound_v,
                            self.disturbance_bound_omega, self.odom_error_xy,
                            self.odom_error_theta, self.sampling_period,
                            scan_sectors=self.scan_sectors)

    def replace(self, **changes: Any) -> ControllerConfig:
        """Return a validated copy with some fields changed."""
        return dataclasses.replace(self, **changes)
