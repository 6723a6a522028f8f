"""Parameter declaration with descriptions, ranges and choices (DESIGN.md §4).

A node lists its parameters as :class:`~bodyfit_ros.settings.Param` specs (ROS-free, in
:mod:`bodyfit_ros.settings`, re-exported here); :func:`declare_parameters` declares
them all with a ``ParameterDescriptor`` (description, integer/float range, read-only,
allowed values in ``additional_constraints``) and installs an on-set callback that rejects
values outside a range or not among the choices, with a reason naming the parameter.
The same specs print the ``--help`` parameter table and are checked against the defaults
in ``config/bodyfit.yaml`` by the tests.
"""

from __future__ import annotations

from collections.abc import Sequence

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from bodyfit_ros.errors import InputError
from bodyfit_ros.settings import Param

__all__ = ['Param', 'declare_parameters', 'descriptor', 'parameters_help']


def descriptor(param: Param) -> ParameterDescriptor:
    """The ``rcl_interfaces/ParameterDescriptor`` of a parameter."""
    d = ParameterDescriptor(name=param.name, description=param.description,
                            read_only=param.read_only)
    if param.min is not None or param.max is not None:
        if isinstance(param.default, int):
            d.integer_range = [IntegerRange(
                from_value=int(param.min if param.min is not None else -2**63),
                to_value=int(param.max if param.max is not None else 2**63 - 1), step=0)]
        else:
            d.floating_point_range = [FloatingPointRange(
                from_value=float(param.min if param.min is not None else -1e308),
                to_value=float(param.max if param.max is not None else 1e308), step=0.0)]
    if param.choices is not None:
        d.additional_constraints = 'one of: ' + ', '.join(str(c) for c in param.choices)
    return d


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
            param = node.declare_parameter(spec.name, spec.default, descriptor(spec))
        except Exception as err:  # rclpy raises its own exception types for bad overrides
            raise InputError(f'parameter {spec.name}: {err}') from err
        values[spec.name] = spec.accept(param.value)
    node.add_on_set_parameters_callback(on_set)
    return values


def parameters_help(specs: Sequence[Param]) -> str:
    """The parameter table for ``--help`` (one line per parameter)."""
    return 'parameters (--ros-args -p NAME:=VALUE or --params-file FILE):\n' + '\n'.join(
        s.help_line() for s in specs)
