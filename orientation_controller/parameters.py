"""
One table per node declares every parameter: name, default, description and range.

The nodes, the README table and the YAML files in config/ say the same thing; a test checks
that the YAML files set every declared parameter and nothing else.
"""

import math
from typing import Any, NamedTuple, Optional, Tuple

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor


class ParameterSpec(NamedTuple):
    """
    The declaration of one parameter.

    The type is that of the default; a range (low, high) is inclusive and applies to doubles
    and integers; constraints is the text shown for what a range cannot say; a read-only
    parameter is one whose change could not apply without a restart.
    """

    name: str
    default: Any
    description: str
    value_range: Optional[Tuple[float, float]] = None
    constraints: str = ''
    read_only: bool = False


def descriptor_from_spec(spec):
    """Return the rcl_interfaces/ParameterDescriptor of a ParameterSpec."""
    descriptor = ParameterDescriptor(
        name=spec.name, description=spec.description,
        additional_constraints=spec.constraints, read_only=spec.read_only)
    if spec.value_range is not None:
        low, high = spec.value_range
        if isinstance(spec.default, float):
            descriptor.floating_point_range = [
                FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
        else:
            descriptor.integer_range = [
                IntegerRange(from_value=int(low), to_value=int(high), step=1)]
    return descriptor


def declare_from_specs(node, specs):
    """
    Declare every parameter of specs on node and return {name: value}.

    Raises rclpy's ParameterException subclasses, with the reason, for a start-up value
    (YAML or command line) of the wrong type or out of range.
    """
    declared = node.declare_parameters(
        '', [(spec.name, spec.default, descriptor_from_spec(spec)) for spec in specs])
    return {parameter.name: parameter.value for parameter in declared}


def values_with_changes(node, specs, parameters):
    """Return {name: value} of the node's current values with the requested changes applied."""
    values = {spec.name: node.get_parameter(spec.name).value for spec in specs}
    values.update((parameter.name, parameter.value) for parameter in parameters)
    return values


def check_value(name, value):
    """
    Return value, or raise ValueError when it is missing or a non-finite float.

    rclpy lets a start-up override without a type (an empty list in YAML, `-p gains:=[]`)
    through to a typed parameter as None.
    """
    if value is None:
        raise ValueError(f'{name} has no value (an empty list is not a value of its type)')
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f'{name} must be finite, got {value}')
    return value
