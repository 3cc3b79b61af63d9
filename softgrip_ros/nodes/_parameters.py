"""Declaring a node's parameters from its spec, with one-line errors.

rclpy refuses an out-of-range or mistyped override by raising from ``declare_parameter``; left
alone that is a traceback for a user's typo in a params file. :class:`Declarer` turns it into a
:class:`~softgrip_ros.errors.ConfigError` naming the node and the parameter, and accepts a
whole number where a float is declared (``rate: 500`` in YAML), as users expect. What each
node declares is its ``PARAMETERS`` spec (softgrip_ros/parameters.py).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter

from softgrip_ros.errors import ConfigError
from softgrip_ros.parameters import Param


class Declarer:
    """Declares a node's parameters; see the module docstring."""

    def __init__(self, node: Node) -> None:
        self._node = node

    def _declare(self, name: str, default: Any, descriptor: ParameterDescriptor) -> Any:
        node = self._node
        overrides = node._parameter_overrides  # rclpy keeps them here until declared
        given = overrides.get(name)
        if (isinstance(default, float) and given is not None
                and given.type_ == Parameter.Type.INTEGER):
            overrides[name] = Parameter(name, value=float(given.value))
        try:
            return node.declare_parameter(name, default, descriptor).value
        except ParameterException as exc:
            raise ConfigError(f'{node.get_name()}: {exc}') from None

    def string(self, name: str, default: str, description: str, *,
               read_only: bool = False, choices: tuple[str, ...] | None = None) -> str:
        """Declare a string parameter, optionally one of ``choices``."""
        if choices:
            description = f'{description} ({" | ".join(choices)})'
        value = self._declare(name, default, ParameterDescriptor(
            description=description, read_only=read_only))
        if choices and value not in choices:
            raise ConfigError(f'{self._node.get_name()}: parameter {name} must be one of '
                              f'{", ".join(choices)}; got {value!r}')
        return value

    def boolean(self, name: str, default: bool, description: str, *,
                read_only: bool = False) -> bool:
        """Declare a bool parameter."""
        return self._declare(name, default, ParameterDescriptor(
            description=description, read_only=read_only))

    def number(self, name: str, default: float, description: str, low: float, high: float,
               *, read_only: bool = False) -> float:
        """Declare a float parameter in [low, high] (rclpy also refuses NaN there)."""
        return self._declare(name, float(default), ParameterDescriptor(
            description=description, read_only=read_only, floating_point_range=[
                FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]))

    def integer(self, name: str, default: int, description: str, low: int, high: int,
                *, read_only: bool = False) -> int:
        """Declare an integer parameter in [low, high]."""
        return self._declare(name, int(default), ParameterDescriptor(
            description=description, read_only=read_only, integer_range=[
                IntegerRange(from_value=int(low), to_value=int(high), step=1)]))

    def strings(self, name: str, default: list[str], description: str, *,
                read_only: bool = False) -> list[str]:
        """Declare a string-array parameter."""
        return list(self._declare(name, list(default), ParameterDescriptor(
            description=description, read_only=read_only)))

    def declare_all(self, spec: Iterable[Param]) -> dict[str, Any]:
        """Declare every parameter of a spec (softgrip_ros/parameters.py); return the values.

        A template name (``<...>``) is skipped: the node declares its instances itself, with
        :meth:`declare`.
        """
        return {p.name: self.declare(p) for p in spec if not p.is_template}

    def declare(self, param: Param, name: str | None = None) -> Any:
        """Declare one parameter of a spec, as ``name`` for an instance of a template."""
        name = name or param.name
        kind = param.kind
        if kind == 'number':
            return self.number(name, param.default, param.description, param.low, param.high,
                               read_only=param.read_only)
        if kind == 'integer':
            return self.integer(name, param.default, param.description, param.low,
                                param.high, read_only=param.read_only)
        if kind == 'string':
            return self.string(name, param.default, param.description,
                               read_only=param.read_only, choices=param.choices)
        if kind == 'boolean':
            return self.boolean(name, param.default, param.description,
                                read_only=param.read_only)
        if kind == 'strings':
            return self.strings(name, list(param.default), param.description,
                                read_only=param.read_only)
        if kind == 'integers':
            return self.integers(name, list(param.default), param.description,
                                 read_only=param.read_only)
        return list(self._declare(name, list(param.default), ParameterDescriptor(
            description=param.description, read_only=param.read_only)))

    def integers(self, name: str, default: list[int], description: str, *,
                 read_only: bool = False) -> list[int]:
        """Declare an integer-array parameter."""
        return list(self._declare(name, list(default), ParameterDescriptor(
            description=description, read_only=read_only)))


def refuse_by_spec(spec: Iterable[Param]) -> Any:
    """Return an on-set-parameters callback that refuses what the spec refuses.

    rclpy checks types, read-only flags and numeric ranges itself; a string's choices it
    cannot, so a dynamic string parameter set to a value not among them is refused here.
    """
    named = {p.name: p for p in spec}

    def check(params: list[Parameter]) -> SetParametersResult:
        for param in params:
            known = named.get(param.name)
            reason = known.refuses(param.value) if known is not None else None
            if reason:
                return SetParametersResult(successful=False,
                                           reason=f'{param.name} {reason}')
        return SetParametersResult(successful=True)
    return check
