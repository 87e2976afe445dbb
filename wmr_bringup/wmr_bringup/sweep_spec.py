"""What a sweep varies: keys into a scenario, values and the rows of a sweep (no ROS).

A key names a field of the scenario file (format: :mod:`wmr_planner.scenario`) as a path of
mapping fields and list indices: ``obstacles[0].x``, ``planner.margin``, ``reference.speed``,
``robot.initial_pose[1]``, ``robots[1].initial_pose[0]``; under ``controller`` and ``sim`` (top
level or of one robot) the field is a node parameter, passed through to that node's core as
``run_scenario.py`` passes it to the node: ``controller.alpha``,
``sim.disturbance_bias_omega``, ``controller.Q[1]``.

Options (``sweep.py``):

* ``--set key=value``: one value for every run (parsed as YAML: ``2``, ``0.5``, ``true``,
  ``periodic``, ``[1, 4, 1]``);
* ``--vary key=lo:hi``: a value drawn uniformly from [lo, hi] for each run;
* ``--grid key=lo:hi:n``: n equally spaced values from lo to hi; several grids form their
  Cartesian product (the first key varies slowest), and ``--runs`` runs are made at each point.

* ``--random-obstacles '{count: [1, 4], ...}'``: obstacles placed at random along the
  reference for each run, unannounced by default (:class:`RandomObstacles`).

Seeds: row ``i`` of a sweep with ``--seed S`` draws its own seed and its ``--vary`` values from
``numpy.random.default_rng(SeedSequence([S, i]))``; the row seed becomes ``sim.seed`` (the
simulator's noise and disturbance streams, the only random input of a run) unless the sweep
sets, varies or grids ``sim.seed`` itself; its random obstacles from
``SeedSequence([S, i, 25])`` (:func:`random_rng`). So a table depends only on S and the options,
not on the engine or on the order in which runs finish.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import json
import re
from typing import Any, Iterable, Mapping, Sequence

import numpy as np
import yaml

_NAME = r'[A-Za-z_][A-Za-z0-9_]*'
_KEY = re.compile(rf'^{_NAME}(\[\d+\])*(\.{_NAME}(\[\d+\])*)*$')
_TOKEN = re.compile(rf'({_NAME})|\[(\d+)\]')
#: Mappings whose fields are node parameters.
NODE_SECTIONS = ('controller', 'sim')
#: Top-level fields that define the planning problem of a scenario (its layout).
LAYOUT_FIELDS = ('reference', 'obstacles', 'robot', 'limits', 'planner')
#: Largest seed (sim_node's seed parameter is an int32 >= 0).
MAX_SEED = 2 ** 31 - 1


class SweepInputError(ValueError):
    """A bad sweep option; the message is one line naming the option and the problem."""


@dataclasses.dataclass(frozen=True)
class Key:
    """A parsed key: its text and its path of field names (str) and list indices (int)."""

    text: str
    path: tuple[str | int, ...]

    @property
    def node_section(self) -> tuple[str, str] | None:
        """``(section, parameter)`` for a node parameter key, else None."""
        path = self.path
        if len(path) >= 2 and path[0] in NODE_SECTIONS and isinstance(path[1], str):
            return str(path[0]), path[1]
        if (len(path) >= 4 and path[0] == 'robots' and isinstance(path[1], int)
                and path[2] in NODE_SECTIONS and isinstance(path[3], str)):
            return str(path[2]), path[3]
        return None


@dataclasses.dataclass(frozen=True)
class Setting:
    """One ``--set``, ``--vary`` or ``--grid`` option, parsed."""

    option: str           # 'set', 'vary' or 'grid'
    key: Key
    value: Any = None     # --set
    lo: float = 0.0       # --vary, --grid
    hi: float = 0.0
    count: int = 0        # --grid
    integer: bool = False  # the target holds an integer: values are rounded

    @property
    def text(self) -> str:
        """The option as given (for messages)."""
        if self.option == 'set':
            return f'--set {self.key.text}={self.value!r}'
        if self.option == 'vary':
            return f'--vary {self.key.text}={self.lo:g}:{self.hi:g}'
        return f'--grid {self.key.text}={self.lo:g}:{self.hi:g}:{self.count}'

    def grid_values(self) -> list[float | int]:
        """Return the n values of a ``--grid`` option."""
        values = np.linspace(self.lo, self.hi, self.count)
        return [self._cast(v) for v in values]

    def draw(self, rng: np.random.Generator) -> float | int:
        """One value of a ``--vary`` option."""
        return self._cast(rng.uniform(self.lo, self.hi))

    def _cast(self, value: float) -> float | int:
        return int(round(float(value))) if self.integer else float(value)


@dataclasses.dataclass(frozen=True)
class Row:
    """One run of a sweep: its index, seed, grid point and varied values (by key text)."""

    run: int
    seed: int
    grid_point: int
    values: dict[str, Any]


def parse_key(text: str, option: str = '--set') -> Key:
    """Parse ``a.b[0].c`` into a :class:`Key`, or raise :class:`SweepInputError`."""
    if not _KEY.match(text):
        raise SweepInputError(f'{option} {text!r}: not a key; expected fields and indices like '
                              "'controller.alpha' or 'obstacles[0].x'")
    path: list[str | int] = []
    for name, index in _TOKEN.findall(text):
        path.append(name if name else int(index))
    return Key(text, tuple(path))


def _split(text: str, option: str) -> tuple[str, str]:
    if '=' not in text:
        form = {'--set': 'key=value', '--vary': 'key=lo:hi', '--grid': 'key=lo:hi:n'}[option]
        raise SweepInputError(f'{option} {text!r}: expected {form}')
    key, value = text.split('=', 1)
    return key.strip(), value.strip()


def _number(text: str, option: str, what: str, whole: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise SweepInputError(f'{option} {whole!r}: {what} {text!r} is not a number') from None
    if not np.isfinite(value):
        raise SweepInputError(f'{option} {whole!r}: {what} must be finite, got {text!r}')
    return value


def parse_set(text: str) -> Setting:
    """Parse one ``--set key=value`` (the value as YAML)."""
    key, raw = _split(text, '--set')
    try:
        value = yaml.safe_load(raw) if raw else ''
    except yaml.YAMLError:
        value = raw
    return Setting('set', parse_key(key, '--set'), value=value)


def parse_vary(text: str) -> Setting:
    """Parse one ``--vary key=lo:hi`` (lo < hi)."""
    key, raw = _split(text, '--vary')
    parts = raw.split(':')
    if len(parts) != 2:
        raise SweepInputError(f'--vary {text!r}: expected key=lo:hi, e.g. controller.alpha=1:2')
    lo = _number(parts[0], '--vary', 'lo', text)
    hi = _number(parts[1], '--vary', 'hi', text)
    if not lo < hi:
        raise SweepInputError(f'--vary {text!r}: needs lo < hi, got lo {lo:g}, hi {hi:g} '
                              '(use --set for one value)')
    return Setting('vary', parse_key(key, '--vary'), lo=lo, hi=hi)


def parse_grid(text: str) -> Setting:
    """Parse one ``--grid key=lo:hi:n`` (lo < hi, n >= 2)."""
    key, raw = _split(text, '--grid')
    parts = raw.split(':')
    if len(parts) != 3:
        raise SweepInputError(f'--grid {text!r}: expected key=lo:hi:n, e.g. '
                              'controller.alpha=1:2:5')
    lo = _number(parts[0], '--grid', 'lo', text)
    hi = _number(parts[1], '--grid', 'hi', text)
    try:
        count = int(parts[2])
    except ValueError:
        raise SweepInputError(f'--grid {text!r}: n {parts[2]!r} is not a whole number') from None
    if count < 2:
        raise SweepInputError(f'--grid {text!r}: n must be >= 2, got {count} '
                              '(use --set for one value)')
    if not lo < hi:
        raise SweepInputError(f'--grid {text!r}: needs lo < hi, got lo {lo:g}, hi {hi:g}')
    return Setting('grid', parse_key(key, '--grid'), lo=lo, hi=hi, count=count)


def _describe(value: Any) -> str:
    return type(value).__name__ if not isinstance(value, (Mapping, list)) else (
        'a mapping' if isinstance(value, Mapping) else f'a list of {len(value)}')


def _parameter_depth(key: Key) -> int:
    """Index of the parameter name in the path of a node parameter key."""
    return 1 if key.path[0] in NODE_SECTIONS else 3


def lookup(data: Any, key: Key, node_defaults: Mapping[str, Mapping[str, Any]],
           option: str = '--set') -> Any:
    """Check that ``key`` names a field of the scenario ``data``; return its current value.

    Fields under ``controller``/``sim`` must be parameters of that node (``node_defaults``:
    section -> parameter name -> default); missing ones take the node's default. Other mapping
    fields may be missing (the scenario parser rejects unknown ones later); list indices must
    exist.

    Raises
    ------
    SweepInputError
        Naming the option, the key and the problem.
    """
    here: Any = data
    walked = ''
    section = key.node_section
    for depth, part in enumerate(key.path):
        if isinstance(part, int):
            if not isinstance(here, list):
                raise SweepInputError(f'{option} {key.text}: {walked or "<top>"} is '
                                      f'{_describe(here)}, not a list')
            if part >= len(here):
                raise SweepInputError(f'{option} {key.text}: index {part} out of range '
                                      f'({walked} has {len(here)} entries)')
            here = here[part]
            walked += f'[{part}]'
            continue
        if here is None:
            here = {}
        if not isinstance(here, Mapping):
            raise SweepInputError(f'{option} {key.text}: {walked or "<top>"} is '
                                  f'{_describe(here)}, not a mapping')
        if section is not None and depth == _parameter_depth(key):
            defaults = node_defaults.get(section[0], {})
            if defaults and part not in defaults:
                raise SweepInputError(
                    f'{option} {key.text}: {part!r} is not a {section[0]}_node parameter '
                    f'(see {section[0]}_node --help)')
            here = here.get(part, defaults.get(part))
        else:
            here = here.get(part)
        walked = f'{walked}.{part}' if walked else part
    return here


def assign(data: dict, key: Key, value: Any) -> None:
    """Set the field ``key`` of ``data`` to ``value`` in place (missing mappings are created).

    A list-element key into a node parameter that is not in the scenario yet (e.g.
    ``controller.Q[1]`` with no Q given) starts from the node's default, which the caller puts
    in the scenario first (:func:`lookup` returns it).
    """
    here: Any = data
    for part, following in zip(key.path[:-1], key.path[1:]):
        if isinstance(part, int):
            here = here[part]
            continue
        if here.get(part) is None:
            here[part] = [] if isinstance(following, int) else {}
        here = here[part]
    last = key.path[-1]
    here[last] = value


def apply(data: Mapping[str, Any], settings: Iterable[tuple[Setting, Any]],
          node_defaults: Mapping[str, Mapping[str, Any]]) -> dict:
    """Return a deep copy of scenario ``data`` with each ``(setting, value)`` assigned."""
    out = copy.deepcopy(dict(data))
    for setting, value in settings:
        key = setting.key
        # Index into a node list parameter not given in the file: start from its default.
        section = key.node_section
        if section is not None and len(key.path) > _parameter_depth(key) + 1:
            prefix = Key(key.text, key.path[:_parameter_depth(key) + 1])
            current = lookup(out, prefix, node_defaults)
            if isinstance(current, (list, tuple)):
                assign(out, prefix, list(current))
        assign(out, key, value)
    return out


def integer_target(data: Any, key: Key, node_defaults: Mapping[str, Mapping[str, Any]]
                   ) -> bool:
    """Return True when the field ``key`` holds an integer now (values are then rounded)."""
    current = lookup(data, key, node_defaults)
    return isinstance(current, int) and not isinstance(current, bool)


def check_unique(settings: Sequence[Setting]) -> None:
    """Raise :class:`SweepInputError` when two options name the same key."""
    seen: dict[tuple, Setting] = {}
    for setting in settings:
        other = seen.get(setting.key.path)
        if other is not None:
            raise SweepInputError(f'{setting.text}: {setting.key.text} is already given by '
                                  f'{other.text}')
        seen[setting.key.path] = setting


def make_rows(runs: int, seed: int, settings: Sequence[Setting]) -> list[Row]:
    """Return the rows of a sweep: ``runs`` per grid point, each with seed and drawn values."""
    grids = [s for s in settings if s.option == 'grid']
    varies = [s for s in settings if s.option == 'vary']
    points = list(itertools.product(*[g.grid_values() for g in grids])) if grids else [()]
    rows = []
    index = 0
    for point_index, point in enumerate(points):
        for _ in range(runs):
            rng = np.random.default_rng(np.random.SeedSequence([int(seed), index]))
            row_seed = int(rng.integers(0, MAX_SEED))
            values: dict[str, Any] = {g.key.text: v for g, v in zip(grids, point)}
            for vary in varies:
                values[vary.key.text] = vary.draw(rng)
            rows.append(Row(index, row_seed, point_index, values))
            index += 1
    return rows


def row_settings(row: Row, settings: Sequence[Setting], seed_key: Key
                 ) -> list[tuple[Setting, Any]]:
    """Return the ``(setting, value)`` pairs of one row, the row seed on ``seed_key`` last.

    The seed is not assigned when an option names ``seed_key`` itself.
    """
    pairs: list[tuple[Setting, Any]] = []
    for setting in settings:
        value = setting.value if setting.option == 'set' else row.values[setting.key.text]
        pairs.append((setting, value))
    if all(s.key.path != seed_key.path for s in settings):
        pairs.append((Setting('set', seed_key, value=row.seed), row.seed))
    return pairs


def layout_key(data: Mapping[str, Any]) -> str:
    """Return a canonical text of a scenario's planning inputs: equal text, equal plans.

    Unannounced obstacles (``known: false``) are no planning input: runs that differ only in
    them share a plan.
    """
    layout: dict[str, Any] = {name: data.get(name) for name in LAYOUT_FIELDS}
    if isinstance(layout['obstacles'], list):
        layout['obstacles'] = [o for o in layout['obstacles']
                               if not (isinstance(o, Mapping) and o.get('known', True) is False)]
    robots = data.get('robots')
    if isinstance(robots, list):
        layout['robots'] = [{k: v for k, v in r.items() if k not in NODE_SECTIONS}
                            if isinstance(r, Mapping) else r for r in robots]
    return json.dumps(layout, sort_keys=True, default=repr)


#: The fields of ``--random-obstacles`` (a YAML mapping) and their defaults (None: required,
#: or off for ``appear_at``).
RANDOM_FIELDS: dict[str, Any] = {'count': None, 'radius': [0.1, 0.6], 'along': [0.2, 0.9],
                                 'offset': 0.5, 'speed': [0.0, 0.0], 'known': False,
                                 'appear_at': None}
#: Draws of one obstacle before a sweep gives up placing it clear of the start.
RANDOM_TRIES = 100
#: Extra distance [m] between a random obstacle and the robot's disc at its start pose.
START_CLEARANCE = 0.3


@dataclasses.dataclass(frozen=True)
class RandomObstacles:
    """``--random-obstacles``: obstacles placed at random along the reference, per run.

    Obstacle j of a run sits where the first robot's reference is at ``t_c = a T`` (``a``
    drawn from ``along``, ``T`` the reference's duration), ``offset`` [m] to its side (a
    uniform draw in ``[-offset, offset]`` along the reference's normal there), with a radius
    drawn from ``radius``. With a speed ``s`` drawn from ``speed`` (> 0) it crosses the
    reference there, along the normal (to a random side, never along the robot's way), and
    is on that spot at reference time ``t_c``: its ``(x, y)`` (at reference time 0) is the
    spot less ``(vx, vy) t_c``. ``known`` (default false: unannounced, so perception is on,
    as the scenario format has it) and ``appear_at`` (a draw from ``[lo, hi]`` s of
    reference time; only for unannounced ones) go to the obstacle as they are. A draw whose
    disc, at time 0 or on its spot, comes within ``r + epsilon +`` :data:`START_CLEARANCE` of
    the robot's start is drawn again (at most :data:`RANDOM_TRIES` times).
    """

    text: str
    count: tuple[int, int]
    radius: tuple[float, float]
    along: tuple[float, float]
    offset: float
    speed: tuple[float, float]
    known: bool
    appear_at: tuple[float, float] | None

    def draw(self, rng: np.random.Generator, sample: Any, duration: float,
             start: Sequence[float], keep_out: float) -> list[dict[str, Any]]:
        """Draw one run's obstacles (scenario obstacle mappings, in draw order).

        ``sample(t)`` returns the reference's ``(x, y, theta)`` at time t; ``start`` the
        robot's start ``(x, y)``; ``keep_out`` its radius plus the margin [m].

        Raises
        ------
        SweepInputError
            When an obstacle cannot be placed clear of the start.
        """
        count = int(rng.integers(self.count[0], self.count[1] + 1))
        out = []
        for j in range(count):
            for _ in range(RANDOM_TRIES):
                t_c = float(rng.uniform(*self.along)) * duration
                x, y, theta = (float(v) for v in sample(t_c))
                normal = np.array([-np.sin(theta), np.cos(theta)])
                spot = np.array([x, y]) + float(rng.uniform(-self.offset, self.offset)) * normal
                radius = float(rng.uniform(*self.radius))
                speed = float(rng.uniform(*self.speed))
                side = 1.0 if rng.random() < 0.5 else -1.0
                velocity = side * speed * normal
                centre = spot - velocity * t_c
                appear = (float(rng.uniform(*self.appear_at))
                          if self.appear_at is not None else None)
                reach = radius + keep_out + START_CLEARANCE
                if min(np.hypot(*(centre - start)), np.hypot(*(spot - start))) > reach:
                    break
            else:
                raise SweepInputError(
                    f'{self.text}: obstacle {j} could not be placed clear of the robot\'s start '
                    f'in {RANDOM_TRIES} draws (start the along range later or make the '
                    'obstacles smaller)')
            obstacle: dict[str, Any] = {'x': float(centre[0]), 'y': float(centre[1]),
                                        'radius': radius}
            if speed > 0.0:
                obstacle.update(vx=float(velocity[0]), vy=float(velocity[1]))
            obstacle['known'] = self.known
            if appear is not None:
                obstacle['appear_at'] = appear
            out.append(obstacle)
        return out


def _span(value: Any, field: str, whole: str, low: float, high: float = float('inf'),
          integer: bool = False, open_low: bool = False) -> tuple[float, float]:
    """Return a number or ``[lo, hi]`` (lo <= hi) within ``[low, high]`` as (lo, hi)."""
    what = 'a whole number' if integer else 'a number'
    items = value if isinstance(value, list) else [value, value]
    if len(items) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                  for v in items):
        raise SweepInputError(f'--random-obstacles {whole!r}: {field} must be {what} or '
                              f'[lo, hi], got {value!r}')
    lo, hi = float(items[0]), float(items[1])
    if integer and not (lo.is_integer() and hi.is_integer()):
        raise SweepInputError(f'--random-obstacles {whole!r}: {field} must be whole numbers, '
                              f'got {value!r}')
    if not (np.isfinite(lo) and np.isfinite(hi)) or lo > hi:
        raise SweepInputError(f'--random-obstacles {whole!r}: {field} needs finite lo <= hi, '
                              f'got {value!r}')
    if lo < low or (open_low and lo <= low) or hi > high:
        bound = f'> {low:g}' if open_low else f'>= {low:g}'
        rest = f' and <= {high:g}' if np.isfinite(high) else ''
        raise SweepInputError(f'--random-obstacles {whole!r}: {field} must be {bound}{rest}, '
                              f'got {value!r}')
    return lo, hi


def parse_random_obstacles(text: str) -> RandomObstacles:
    """Parse ``--random-obstacles`` (a YAML mapping of :data:`RANDOM_FIELDS`).

    Raises
    ------
    SweepInputError
        One line naming the field and the problem.
    """
    try:
        given = yaml.safe_load(text)
    except yaml.YAMLError:
        given = None
    if not isinstance(given, Mapping):
        raise SweepInputError(f'--random-obstacles {text!r}: expected a YAML mapping, e.g. '
                              "'{count: [1, 4], radius: [0.1, 0.5], speed: [0, 0.2]}'")
    unknown = sorted(str(k) for k in given if k not in RANDOM_FIELDS)
    if unknown:
        raise SweepInputError(f'--random-obstacles {text!r}: unknown field(s) {unknown}; '
                              f'allowed: {list(RANDOM_FIELDS)}')
    if 'count' not in given:
        raise SweepInputError(f'--random-obstacles {text!r}: count is required (a whole number '
                              'or [lo, hi])')
    values = dict(RANDOM_FIELDS, **given)
    count = _span(values['count'], 'count', text, 1.0, integer=True)
    radius = _span(values['radius'], 'radius', text, 0.0, open_low=True)
    along = _span(values['along'], 'along', text, 0.0, 1.0)
    offset = values['offset']
    if (not isinstance(offset, (int, float)) or isinstance(offset, bool)
            or not np.isfinite(offset) or offset < 0.0):
        raise SweepInputError(f'--random-obstacles {text!r}: offset must be a number >= 0 [m], '
                              f'got {offset!r}')
    speed = _span(values['speed'], 'speed', text, 0.0)
    known = values['known']
    if not isinstance(known, bool):
        raise SweepInputError(f'--random-obstacles {text!r}: known must be true or false, got '
                              f'{known!r}')
    appear = None
    if values['appear_at'] is not None:
        if known:
            raise SweepInputError(f'--random-obstacles {text!r}: appear_at needs known: false '
                                  '(an announced obstacle is in the world from the start)')
        appear = _span(values['appear_at'], 'appear_at', text, 0.0)
    return RandomObstacles(f'--random-obstacles {text!r}', (int(count[0]), int(count[1])),
                           radius, along, float(offset), speed, known, appear)


def random_rng(seed: int, run: int) -> np.random.Generator:
    """Return the stream of row ``run``'s random obstacles: ``SeedSequence([S, run, 25])``.

    Its own stream, so adding ``--random-obstacles`` changes no row seed and no ``--vary``
    value.
    """
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(run), 25]))
