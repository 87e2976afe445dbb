"""Declared ROS parameters as data: default, description with unit, allowed range.

Shared by the nodes of the wmr packages, so that each declares its parameters from one table
(`ParameterSpec`), rclpy enforces the ranges through the descriptor, and error messages and
the README name the same allowed values.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor


@dataclasses.dataclass(frozen=True)
class ParameterSpec:
    """One declared parameter.

    Attributes
    ----------
    name : str
    default : Any
        Its type is the parameter's type (float for double parameters).
    description : str
        What it is, with its unit in brackets.
    lo, hi : float or int, optional
        Allowed range (inclusive; ``positive`` makes ``lo`` exclusive).
    positive : bool
        The value must be > ``lo`` (rclpy ranges are closed, so this is checked by the node).
    read_only : bool
    allowed : str
        Allowed values in words, for parameters without a numeric range.
    """

    name: str
    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    positive: bool = False
    read_only: bool = False
    allowed: str = ''

    def descriptor(self) -> ParameterDescriptor:
        """Return the rclpy descriptor: description, read-only flag, range, constraints."""
        desc = ParameterDescriptor(description=self.description, read_only=self.read_only)
        if self.lo is not None and isinstance(self.default, float):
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
        if self.lo is None:
            return ''
        opening = '(' if self.positive else '['
        if isinstance(self.lo, int) and isinstance(self.hi, int):
            return f'in {opening}{self.lo}, {self.hi}]'
        return f'in {opening}{self.lo:g}, {self.hi:g}]'


def accept_integer_for_double(node: Any, name: str, default: Any) -> None:
    """Let an integer override of a double parameter stand for its float (``-p a:=2``).

    rclpy refuses ``-p alpha:=2`` for a parameter declared with a float default (the YAML
    parses as an integer). Call before ``declare_parameter``: an integer override of such a
    parameter is replaced by the same value as a double, so ranges and messages apply as usual.
    """
    from rclpy.parameter import Parameter

    overrides = getattr(node, '_parameter_overrides', None)
    given = overrides.get(name) if overrides is not None else None
    if (given is not None and isinstance(default, float)
            and given.type_ == Parameter.Type.INTEGER):
        overrides[name] = Parameter(name, Parameter.Type.DOUBLE, float(given.value))
