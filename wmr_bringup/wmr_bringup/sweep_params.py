"""From a scenario to the cores' configurations, through the nodes' own parameter tables.

A sweep runs the cores that the nodes run (:class:`wmr_sim.simulator.Simulator`,
:class:`wmr_etc_controller.controller.EtcController`) without the nodes. Their settings come
from the scenario exactly as ``run_scenario.py`` hands them to ``sim_node`` and
``controller_node`` as parameters (the scenario's ``controller`` and ``sim`` mappings merged over
the limits, obstacles, start pose and robot radius), and they are checked and converted by the
nodes' own tables and rules: each value by its declared
:class:`~wmr_common.parameters.ParameterSpec` (``wmr_sim.settings.PARAMETERS``,
``wmr_etc_controller.node_parameters.PARAMETERS``), then
``wmr_sim.settings.settings_from_parameters`` and
``wmr_etc_controller.node_parameters.validate_parameters``. So a value a node would refuse is
refused here with the node's message. All of it is ROS-free; the workers get the resulting
configurations (plain frozen dataclasses).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping, Sequence

from wmr_common.parameters import DOUBLE_ARRAY
from wmr_etc_controller.config import ControllerConfig
from wmr_sim.simulator import SimulatorConfig

#: Node parameters that mean nothing without ROS (clock, frames, bags, message types, the
#: runner's start of the trajectory: a sweep's starts at the first sample); a sweep accepts and
#: ignores them.
SIM_IGNORED = ('publish_clock', 'real_time_factor', 'clock_rate', 'odom_frame_id',
               'base_frame_id', 'enable_stamped_cmd_vel', 'use_sim_time', 'lockstep')
CONTROLLER_IGNORED = ('record_bag', 'bag_path', 'bag_flush_interval', 'enable_stamped_cmd_vel',
                      'base_frame_id', 'odom_timeout', 'use_sim_time', 'start_mode',
                      'start_time', 'lockstep')


@dataclasses.dataclass(frozen=True)
class RobotSetup:
    """Everything a worker needs to run one robot of a scenario (picklable, no ROS).

    Attributes
    ----------
    name : str
    sim : SimulatorConfig
    odom_every : int
        Physics steps per odometry sample (``physics_rate / odom_rate``).
    obstacles : tuple of rows (x, y, R, vx, vy)
        The simulator's obstacles [m, m/s] (its ``obstacles`` parameter) with their constant
        velocities (the scenario's, as ``run_scenario.py`` sets ``obstacle_velocities``, else
        the ``sim:`` mapping's; 0: still); ``(x, y)`` is the centre at the start of the
        trajectory (reference time 0, t0), so obstacle j is at ``(x, y) + (vx, vy)(t - t0)``.
    controller : ControllerConfig
    lane_half_width : float
        r_hw of eq. (15), as run_scenario gives it to the summary [m].
    robot_radius : float
        r [m].
    margin : float
        The planner margin epsilon [m].
    controller_obstacles : tuple of (x, y, R)
        controller_node's own ``obstacles`` parameter (its safety filter's, besides the
        trajectory's) [m].
    known : tuple of bool
        Per row of ``obstacles``: announced (the planner's, on the trajectory, so the
        filter's too) or not (``known: false``: only the simulator's, issue 25); empty: all
        announced (also when ``sim.obstacles`` replaces the scenario's).
    appear : tuple of float
        Per row of ``obstacles``: the reference time [s] it enters the world (< 0: from the
        start); empty: all from the start.
    """

    name: str
    sim: SimulatorConfig
    odom_every: int
    obstacles: tuple[tuple[float, ...], ...]
    controller: ControllerConfig
    lane_half_width: float
    robot_radius: float
    margin: float
    controller_obstacles: tuple[tuple[float, float, float], ...] = ()
    known: tuple[bool, ...] = ()
    appear: tuple[float, ...] = ()


def _sim_specs() -> tuple[Any, ...]:
    from wmr_sim.settings import PARAMETERS
    return tuple(PARAMETERS)


def _controller_specs() -> tuple[Any, ...]:
    from wmr_etc_controller.node_parameters import PARAMETERS
    return tuple(PARAMETERS)


def sim_parameter_names() -> tuple[str, ...]:
    """Names of the parameters ``sim_node`` declares."""
    return tuple(spec.name for spec in _sim_specs())


def controller_parameter_names() -> tuple[str, ...]:
    """Names of the parameters ``controller_node`` declares."""
    return tuple(spec.name for spec in _controller_specs())


def _values(specs: Sequence[Any], given: Mapping[str, Any], node: str) -> dict[str, Any]:
    """Return every parameter of a node: its default with ``given`` over it, each checked.

    Each value is checked by its :class:`~wmr_common.parameters.ParameterSpec` (type, range,
    choices).
    """
    values = {}
    for spec in specs:
        default = [] if spec.default == DOUBLE_ARRAY else spec.default
        try:
            values[spec.name] = spec.check(given.get(spec.name, default))
        except ValueError as exc:
            raise ValueError(f'{node}: {exc}') from None
    return values


def sim_values(given: Mapping[str, Any]) -> dict[str, Any]:
    """Every sim_node parameter: the declared defaults with ``given`` over them, checked."""
    return _values(_sim_specs(), given, 'sim_node')


def controller_values(given: Mapping[str, Any]) -> dict[str, Any]:
    """Every controller_node parameter: the declared defaults with ``given`` over them."""
    return _values(_controller_specs(), given, 'controller_node')


def robot_setups(scenario: Any) -> list[RobotSetup]:
    """Translate a parsed scenario into one :class:`RobotSetup` per robot.

    The node parameters are those ``run_scenario.py`` passes
    (:func:`wmr_bringup.run_parameters.robot_runs`, on the wall clock), less the ones that mean
    nothing without ROS (frames, bags); the nodes' tables check them.

    Raises
    ------
    ValueError
        A parameter the node would refuse, with the node's message; or one a sweep cannot
        honour (``reference_source: path``).
    """
    import pathlib

    from wmr_bringup.run_parameters import robot_runs
    from wmr_etc_controller.node_parameters import validate_parameters
    from wmr_sim.settings import settings_from_parameters

    sim_names = set(sim_parameter_names())
    controller_names = set(controller_parameter_names())
    setups = []
    runs = robot_runs(scenario, pathlib.Path(scenario.path), pathlib.Path('.'), False, 1.0)
    for robot, run in zip(scenario.robots, runs):
        sim_given = {k: v for k, v in run.sim_params.items()
                     if k in sim_names and k not in SIM_IGNORED}
        values = sim_values(sim_given)
        try:
            settings, sim_config = settings_from_parameters(values)
        except ValueError as exc:
            raise ValueError(f'sim_node: {exc}') from None
        ctl_given = {k: v for k, v in run.controller_params.items()
                     if k in controller_names and k not in CONTROLLER_IGNORED}
        cvalues = controller_values(ctl_given)
        if cvalues.get('reference_source', 'trajectory') != 'trajectory':
            raise ValueError(f"controller_node: reference_source = "
                             f"{cvalues['reference_source']!r} is not supported by a sweep "
                             "(it tracks the planned trajectory); allowed: 'trajectory'")
        try:
            config = validate_parameters(cvalues)
        except ValueError as exc:
            raise ValueError(f'controller_node: {exc}') from None
        lane = run.lane_half_width if run.lane_half_width is not None \
            else config.lane_half_width
        flat = [float(a) for a in (cvalues.get('obstacles') or [])]
        own = tuple((flat[i], flat[i + 1], flat[i + 2]) for i in range(0, len(flat) - 2, 3))
        world = moving_obstacles(run, settings)
        known, appear = _world_flags(scenario, settings, world)
        setups.append(RobotSetup(
            robot.name, sim_config, int(settings.odom_every), world,
            config, float(lane), float(robot.radius), float(scenario.margin), own, known,
            appear))
    return setups


def _world_flags(scenario: Any, settings: Any, world: Sequence[Sequence[float]]
                 ) -> tuple[tuple[bool, ...], tuple[float, ...]]:
    """Return ``(known, appear)`` of the simulator's obstacles (RobotSetup), () when all plain.

    The scenario's world obstacles in file order are the simulator's ``obstacles`` unless the
    ``sim:`` mapping replaced them (then all count as announced, from the start).
    """
    flags = tuple(bool(getattr(w, 'known', True))
                  for w in getattr(scenario, 'world_obstacles', ()))
    times = tuple(-1.0 if getattr(w, 'appear_at', None) is None else float(w.appear_at)
                  for w in getattr(scenario, 'world_obstacles', ()))
    same = len(flags) == len(world) and all(
        abs(float(w.obstacle.x) - row[0]) < 1e-9 and abs(float(w.obstacle.y) - row[1]) < 1e-9
        for w, row in zip(scenario.world_obstacles, world))
    if not same or all(flags) and all(t < 0.0 for t in times):
        return (), ()
    return flags, times


def moving_obstacles(run: Any, settings: Any) -> tuple[tuple[float, ...], ...]:
    """Return the simulator's obstacle rows ``(x, y, R, vx, vy)``, centres at reference time 0.

    Velocities as the node pipeline gives them: the scenario's (``run_scenario.py`` sets
    ``obstacle_velocities`` with ``obstacles_stamp`` = the common start, t0), else the ``sim:``
    mapping's ``obstacle_velocities`` (from the start of the simulation: t0 in a sweep).

    Raises
    ------
    ValueError
        Velocities that do not match the obstacles one to one, or an ``obstacles_stamp``
        (a clock time, which a sweep has no clock for) with moving obstacles.
    """
    rows = [tuple(float(a) for a in row[:3]) for row in settings.obstacles]
    flat = [float(v) for v in run.obstacle_velocities]
    if flat:
        if len(flat) != 2 * len(rows):
            raise ValueError(f'sim_node: {len(flat) // 2} scenario obstacle velocities for '
                             f'{len(rows)} simulator obstacles (sim.obstacles replaces the '
                             'scenario\'s obstacles; give sim.obstacle_velocities with it)')
        velocities = list(zip(flat[0::2], flat[1::2]))
    else:
        velocities = [(float(v[0]), float(v[1])) for v in settings.obstacle_velocities]
        velocities = velocities or [(0.0, 0.0)] * len(rows)
        if any(v != (0.0, 0.0) for v in velocities) and settings.obstacles_stamp != 0.0:
            raise ValueError(f'sim_node: obstacles_stamp = {settings.obstacles_stamp:g} is a '
                             'clock time, not supported by a sweep (its moving obstacles are '
                             'at their x, y at the start); remove it')
    return tuple(row + (float(vx), float(vy)) for row, (vx, vy) in zip(rows, velocities))


def check_setup(setup: RobotSetup) -> None:
    """Nothing more to check: :func:`robot_setups` built the controller once, as the node does.

    The hook for a check that needs more than the parameters.
    """
