"""The one parameter path of every WMR node: declared parameters as data, validated in one place.

A node lists its parameters as :class:`ParameterSpec` rows and hands them to
:class:`NodeParameters`, which

* declares each with a ``ParameterDescriptor`` (description with unit, read-only flag, range,
  allowed values in words), so ``ros2 param describe`` shows what the README shows;
* checks every value with :meth:`ParameterSpec.check` (type, finiteness, range, choices) and
  then the node's cross-parameter rule, raising one :class:`ParameterError` naming the
  parameter, its value and what is allowed;
* registers an on-set callback that only *validates* a change (returning
  ``SetParametersResult(successful=False, reason=...)``) and a post-set callback that
  *applies* it, as ``ros2/demos`` set_parameters_callback.py does.

Integers for doubles (``-p alpha:=2``): rclpy refuses an integer for a parameter declared with a
float default. Double parameters are therefore declared with ``dynamic_typing=True`` (public
API) and coerced to float by :meth:`ParameterSpec.check`, which also enforces their range; that
is the only place of the workaround.

``--help`` and misspelt ``-p`` names are served from the same table: :func:`help_text`,
:func:`print_help_if_asked` and :func:`unknown_overrides` (which reads ``-p``/``--param`` and
``--params-file`` from the command line the node was started with).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from typing import Any, Callable, Iterable, Mapping, Sequence

import yaml

#: Marker default of a list-of-doubles parameter whose default is empty.
DOUBLE_ARRAY = 'double_array'


class ParameterError(ValueError):
    """An invalid node parameter; the message names it, its value and the allowed values."""


@dataclasses.dataclass(frozen=True)
class ParameterSpec:
    """One declared parameter.

    Attributes
    ----------
    name : str
    default : Any
        Its type is the parameter's type (float for double parameters; a list of floats, or
        :data:`DOUBLE_ARRAY` for an empty one, for double arrays).
    description : str
        What it is, with its unit in brackets.
    lo, hi : float or int, optional
        Allowed range (inclusive; ``positive`` makes ``lo`` exclusive).
    positive : bool
        The value must be > ``lo`` (rclpy ranges are closed, so :meth:`check` enforces it).
    read_only : bool
    allowed : str
        Allowed values in words, for parameters without a numeric range.
    choices : tuple of str
        For string parameters: the allowed values.
    length : int, optional
        For double arrays: the required number of elements.
    """

    name: str
    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    positive: bool = False
    read_only: bool = False
    allowed: str = ''
    choices: tuple[str, ...] = ()
    length: int | None = None

    # -- kinds -------------------------------------------------------------------------------

    @property
    def is_double(self) -> bool:
        """Return True for a double parameter."""
        return isinstance(self.default, float)

    @property
    def is_double_array(self) -> bool:
        """Return True for a list-of-doubles parameter."""
        return self.default == DOUBLE_ARRAY or (
            isinstance(self.default, (list, tuple)) and all(
                isinstance(x, float) for x in self.default))

    def declared_default(self) -> Any:
        """Return the default as rclpy declares it."""
        from rclpy.parameter import Parameter

        if self.default == DOUBLE_ARRAY:
            return Parameter.Type.DOUBLE_ARRAY
        return list(self.default) if isinstance(self.default, tuple) else self.default

    def descriptor(self) -> Any:
        """Return the rclpy descriptor: description, read-only flag, range, constraints."""
        from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

        desc = ParameterDescriptor(description=self.description, read_only=self.read_only)
        if self.is_double or (self.is_double_array and self.default != DOUBLE_ARRAY):
            # Dynamic typing lets an integer (list) stand for a double (list); check() coerces
            # it. (rclpy refuses it for a parameter declared by type, as DOUBLE_ARRAY is.)
            desc.dynamic_typing = True
        if self.is_double:
            if self.lo is not None:
                desc.floating_point_range = [FloatingPointRange(
                    from_value=float(self.lo), to_value=float(self.hi), step=0.0)]
        elif self.lo is not None and isinstance(self.default, int) \
                and not isinstance(self.default, bool):
            desc.integer_range = [IntegerRange(
                from_value=int(self.lo), to_value=int(self.hi), step=1)]
        text = self.allowed_text()
        if text:
            desc.additional_constraints = text
        return desc

    def allowed_text(self) -> str:
        """Describe the allowed values in words, e.g. 'in [1, 10000]' ('' when unconstrained)."""
        if self.allowed:
            return self.allowed
        if self.choices:
            return 'one of ' + ', '.join(repr(c) for c in self.choices)
        if self.lo is None:
            return ''
        opening = '(' if self.positive else '['
        if isinstance(self.lo, int) and isinstance(self.hi, int):
            return f'in {opening}{self.lo}, {self.hi}]'
        return f'in {opening}{self.lo:g}, {self.hi:g}]'

    def default_text(self) -> str:
        """Return the default as a user types it."""
        if self.default == DOUBLE_ARRAY:
            return '[]'
        if isinstance(self.default, bool):
            return 'true' if self.default else 'false'
        if isinstance(self.default, str):
            return repr(self.default)
        return str(list(self.default) if isinstance(self.default, tuple) else self.default)

    # -- checking ----------------------------------------------------------------------------

    def error(self, value: Any, problem: str) -> ParameterError:
        """Return the one-line error for ``value`` of this parameter."""
        text = f"invalid parameter '{self.name}' = {value!r}: {problem}"
        allowed = self.allowed_text()
        if allowed:
            text += f'; allowed: {allowed}'
        return ParameterError(f'{text} ({self.description})')

    def check(self, value: Any) -> Any:
        """Return ``value`` coerced to the parameter's type, or raise :class:`ParameterError`.

        Doubles accept integers (as floats) and must be finite and in range; integers and
        booleans must have their type; strings must be one of ``choices`` if given; double
        arrays must hold finite numbers (``length`` of them if given) and come back as a list.
        """
        if self.is_double:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise self.error(value, 'wrong type, expected a number')
            number = float(value)
            if not math.isfinite(number):
                raise self.error(value, 'not a finite number')
            self._check_range(value, number)
            return number
        if isinstance(self.default, bool):
            if not isinstance(value, bool):
                raise self.error(value, 'wrong type, expected true or false')
            return value
        if isinstance(self.default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise self.error(value, 'wrong type, expected an integer')
            self._check_range(value, value)
            return value
        if isinstance(self.default, str) and self.default != DOUBLE_ARRAY:
            if not isinstance(value, str):
                raise self.error(value, 'wrong type, expected a string')
            if self.choices and value not in self.choices:
                raise self.error(value, 'not an allowed value')
            return value
        if self.is_double_array:
            items = [] if value is None else value
            try:
                numbers = [float(x) for x in items if not isinstance(x, (bool, str))]
            except TypeError:
                raise self.error(value, 'wrong type, expected a list of numbers') from None
            if len(numbers) != len(items):
                raise self.error(value, 'wrong type, expected a list of numbers')
            if not all(math.isfinite(x) for x in numbers):
                raise self.error(value, 'holds a value that is not a finite number')
            if self.length is not None and len(numbers) != self.length:
                raise self.error(value, f'expected {self.length} numbers, got {len(numbers)}')
            return numbers
        return value

    def _check_range(self, given: Any, number: float) -> None:
        if self.lo is None:
            return
        below = number <= self.lo if self.positive else number < self.lo
        if below or (self.hi is not None and number > self.hi):
            raise self.error(given, 'out of range')


class NodeParameters:
    """Declare, validate and apply a node's parameters (see the module docstring).

    Parameters
    ----------
    node : rclpy.node.Node
    specs : sequence of ParameterSpec
    validate : callable, optional
        ``validate(values)`` checks the rules across parameters and raises
        :class:`ParameterError` (or ``ValueError``) naming the problem. It may return an object
        (for example the node's validated configuration); the last one is kept in
        :attr:`validated`.
    apply : callable, optional
        ``apply(values, changed_names, validated)`` is called after a change was accepted and
        set. It must not fail (the change was validated already).

    Raises
    ------
    ParameterError
        At construction, for an invalid value (override, parameters file or default).
    """

    def __init__(self, node: Any, specs: Sequence[ParameterSpec],
                 validate: Callable[[dict[str, Any]], Any] | None = None,
                 apply: Callable[[dict[str, Any], list[str], Any], None] | None = None) -> None:
        from rclpy.exceptions import ParameterException

        self._node = node
        self.specs: dict[str, ParameterSpec] = {spec.name: spec for spec in specs}
        self._validate = validate
        self._apply = apply
        values: dict[str, Any] = {}
        for spec in specs:
            # Declare without range or read-only flag, check the value here (one message
            # format for every problem), then give rclpy the full descriptor to enforce.
            full = spec.descriptor()
            plain = spec.descriptor()
            plain.read_only = False
            plain.floating_point_range = []
            plain.integer_range = []
            uninitialised = spec.default == DOUBLE_ARRAY
            try:
                param = node.declare_parameter(spec.name, spec.declared_default(),
                                               full if uninitialised else plain)
            except ParameterException as exc:
                raise spec.error(None, str(exc)) from None
            values[spec.name] = spec.check(param.value)
            if not uninitialised:
                full.type = node.describe_parameter(spec.name).type
                node.set_descriptor(spec.name, full)
        self.values = values
        self.validated = self._run_validate(values)
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._after_set)

    def __getitem__(self, name: str) -> Any:
        """Return the current value of parameter ``name``."""
        return self.values[name]

    def _run_validate(self, values: dict[str, Any]) -> Any:
        if self._validate is None:
            return None
        try:
            return self._validate(values)
        except ParameterError:
            raise
        except ValueError as exc:
            raise ParameterError(str(exc)) from None

    def _candidate(self, params: Iterable[Any]) -> tuple[dict[str, Any], list[str]]:
        candidate = dict(self.values)
        changed = []
        for param in params:
            spec = self.specs.get(param.name)
            if spec is not None:
                candidate[param.name] = spec.check(param.value)
                changed.append(param.name)
        return candidate, changed

    def _on_set(self, params: list[Any]) -> Any:
        """Validate a change (on-set callback): accept or refuse with the reason, never apply."""
        from rcl_interfaces.msg import SetParametersResult

        try:
            candidate, _ = self._candidate(params)
            self._run_validate(candidate)
        except ParameterError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _after_set(self, params: list[Any]) -> None:
        """Apply an accepted change (post-set callback)."""
        candidate, changed = self._candidate(params)
        if not changed:
            return
        self.values = candidate
        self.validated = self._run_validate(candidate)
        if self._apply is not None:
            self._apply(candidate, changed, self.validated)


# -- command line ----------------------------------------------------------------------------


def help_text(executable: str, summary: str, specs: Sequence[ParameterSpec]) -> str:
    """Return ``--help`` text: usage, a summary line and every parameter with its default."""
    lines = [f'usage: {executable} [--help] [--ros-args -p NAME:=VALUE ... '
             '[--params-file FILE] [-r FROM:=TO] ...]', '', summary, '', 'parameters:']
    width = max((len(spec.name) for spec in specs), default=0)
    for spec in specs:
        extra = [f'default {spec.default_text()}']
        allowed = spec.allowed_text()
        if allowed:
            extra.append(allowed)
        if spec.read_only:
            extra.append('read-only')
        lines.append(f'  {spec.name:<{width}}  {spec.description} ({"; ".join(extra)})')
    return '\n'.join(lines)


def print_help_if_asked(argv: Sequence[str], executable: str, summary: str,
                        specs: Sequence[ParameterSpec]) -> bool:
    """Print :func:`help_text` and return True if ``-h``/``--help`` precedes ``--ros-args``."""
    own = list(argv[1:])
    if '--ros-args' in own:
        own = own[:own.index('--ros-args')]
    if '-h' in own or '--help' in own:
        print(help_text(executable, summary, specs))
        return True
    return False


def override_names(argv: Sequence[str], node_name: str = '') -> list[str]:
    """Names given with ``-p``/``--param`` or in a ``--params-file`` for ``node_name``.

    Reads every ``--ros-args`` section of ``argv``. A parameters file that cannot be read is
    skipped here (rclpy reports it).
    """
    names: list[str] = []
    in_ros = False
    args = list(argv)
    i = 0
    while i < len(args):
        arg = args[i]
        if arg == '--ros-args':
            in_ros = True
        elif arg == '--':
            in_ros = False
        elif in_ros and arg in ('-p', '--param') and i + 1 < len(args):
            names.append(args[i + 1].split(':=', 1)[0])
            i += 1
        elif in_ros and arg == '--params-file' and i + 1 < len(args):
            names.extend(_names_in_params_file(args[i + 1], node_name))
            i += 1
        i += 1
    return names


def _names_in_params_file(path: str, node_name: str) -> list[str]:
    try:
        with open(path, encoding='utf-8') as stream:
            data = yaml.safe_load(stream)
    except (OSError, yaml.YAMLError):
        return []
    names: list[str] = []
    if not isinstance(data, Mapping):
        return names
    for key, section in data.items():
        if not isinstance(section, Mapping):
            continue
        target = str(key).rsplit('/', 1)[-1]
        if target not in ('**', '*', node_name) and node_name:
            continue
        params = section.get('ros__parameters')
        if isinstance(params, Mapping):
            names.extend(_flatten(params))
    return names


def _flatten(params: Mapping[str, Any], prefix: str = '') -> list[str]:
    names = []
    for key, value in params.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            names.extend(_flatten(value, name + '.'))
        else:
            names.append(name)
    return names


#: Parameters every rclpy node has (not in a node's table, never "unknown").
STANDARD_PARAMETERS = ('use_sim_time', 'start_type_description_service')


def unknown_overrides(given: Iterable[str], specs: Iterable[ParameterSpec]) -> list[str]:
    """Return a warning line per given name that no spec declares, naming the closest one."""
    known = [spec.name for spec in specs]
    lines = []
    for name in given:
        if name in known or name in STANDARD_PARAMETERS or name.startswith('qos_overrides.'):
            continue
        close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
        hint = f"; did you mean '{close[0]}'?" if close else ''
        lines.append(f"unknown parameter '{name}' ignored{hint}")
    return lines
