"""Parameter declaration with descriptions, ranges and choices (DESIGN.md §4).

A node lists its parameters as :class:`Param` specs; :func:`declare_parameters` declares
them all with a ``ParameterDescriptor`` (description, integer/float range, read-only,
allowed values in ``additional_constraints``) and installs an on-set callback that rejects
values outside a range or not among the choices, with a reason naming the parameter.
The same specs print the ``--help`` parameter table and are checked against the defaults
in ``config/bodyfit.yaml`` by the tests.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from bodyfit_ros.errors import InputError


@dataclass(frozen=True)
class Param:
    """One node parameter.

    Attributes
    ----------
    name : str
        Dotted name (``'qos.subscriber.depth'``).
    default : bool, int, float or str
        Default value; its type is the parameter's type.
    description : str
        What it does, with units.
    min, max : float or int, optional
        Inclusive range (numbers only).
    choices : tuple, optional
        Allowed values (strings or ints).
    read_only : bool
        Only settable at start-up (``--ros-args -p`` or a params file).
    """

    name: str
    default: object
    description: str
    min: float | None = None
    max: float | None = None
    choices: tuple | None = None
    read_only: bool = False

    def __post_init__(self):
        if isinstance(self.default, bool) and (self.min is not None or self.max is not None):
            raise InputError(f'{self.name}: a bool parameter has no range')
        message = self.check(self.default)
        if message:
            raise InputError(f'default of {message}')

    def check(self, value) -> str | None:
        """None when ``value`` is allowed, else a one-line reason."""
        if isinstance(self.default, bool) != isinstance(value, bool):
            return f'{self.name} must be a {type(self.default).__name__}, got {value!r}'
        if isinstance(self.default, (int, float)) and not isinstance(self.default, bool):
            if not isinstance(value, (int, float)):
                return f'{self.name} must be a number, got {value!r}'
            if self.min is not None and value < self.min:
                return f'{self.name} = {value} is below its minimum {self.min}'
            if self.max is not None and value > self.max:
                return f'{self.name} = {value} is above its maximum {self.max}'
        if self.choices is not None and value not in self.choices:
            return f'{self.name} = {value!r} is not one of {list(self.choices)}'
        return None

    def descriptor(self) -> ParameterDescriptor:
        """The ``rcl_interfaces/ParameterDescriptor`` of this parameter."""
        d = ParameterDescriptor(name=self.name, description=self.description,
                                read_only=self.read_only)
        if self.min is not None or self.max is not None:
            if isinstance(self.default, int):
                d.integer_range = [IntegerRange(
                    from_value=int(self.min if self.min is not None else -2**63),
                    to_value=int(self.max if self.max is not None else 2**63 - 1), step=0)]
            else:
                d.floating_point_range = [FloatingPointRange(
                    from_value=float(self.min if self.min is not None else -1e308),
                    to_value=float(self.max if self.max is not None else 1e308), step=0.0)]
        if self.choices is not None:
            d.additional_constraints = 'one of: ' + ', '.join(str(c) for c in self.choices)
        return d

    def help_line(self) -> str:
        """One line for ``--help``."""
        extra = []
        if self.min is not None or self.max is not None:
            extra.append(f'range [{self.min if self.min is not None else "-inf"}, '
                         f'{self.max if self.max is not None else "inf"}]')
        if self.choices is not None:
            extra.append('one of ' + '|'.join(str(c) for c in self.choices))
        tail = f' ({"; ".join(extra)})' if extra else ''
        return f'  {self.name} = {self.default!r}: {self.description}{tail}'


def declare_parameters(node: Node, specs: Sequence[Param]) -> dict[str, object]:
    """Declare parameters and validate every later change.

    Parameters
    ----------
    node : rclpy.node.Node
    specs : sequence of Param

    Returns
    -------
    dict
        Parameter name → value at start-up (after params files and ``-p`` overrides).

    Raises
    ------
    InputError
        A start-up value outside its range or choices (message names the parameter).
    """
    by_name = {s.name: s for s in specs}

    def on_set(params: list[Parameter]) -> SetParametersResult:
        for p in params:
            spec = by_name.get(p.name)
            if spec is None:
                continue
            reason = spec.check(p.value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    # Validate start-up overrides too (rclpy checks ranges but not choices).
    values: dict[str, object] = {}
    for spec in specs:
        try:
            param = node.declare_parameter(spec.name, spec.default, spec.descriptor())
        except Exception as err:  # rclpy raises its own exception types for bad overrides
            raise InputError(f'parameter {spec.name}: {err}') from err
        value = param.value
        if isinstance(spec.default, float) and isinstance(value, int) \
                and not isinstance(value, bool):
            value = float(value)
        reason = spec.check(value)
        if reason:
            raise InputError(reason)
        values[spec.name] = value
    node.add_on_set_parameters_callback(on_set)
    return values


def parameters_help(specs: Sequence[Param]) -> str:
    """The parameter table for ``--help`` (one line per parameter)."""
    return 'parameters (--ros-args -p NAME:=VALUE or --params-file FILE):\n' + '\n'.join(
        s.help_line() for s in specs)
