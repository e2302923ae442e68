"""
Parameter declaration on a node from the tables of ``parameters``: descriptors and types.

A double or double array accepts an integer or integer array, by every route a user has: a
``--params-file``, ``-p name:=value``, and the ``set_parameters`` service that
``ros2 param set`` calls. It is stored and reported as a double. Booleans and strings stay
refused, and every refusal names the parameter.
"""

from orientation_controller.parameters import range_text, type_name
from orientation_controller.rclpy_private import parameter_overrides
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import (
    InvalidParameterTypeException, InvalidParameterValueException, ParameterException)
from rclpy.parameter import Parameter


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


def _is_double(default):
    return isinstance(default, float)


def _is_double_array(default):
    return isinstance(default, list) and bool(default) and all(map(_is_double, default))


def double_from_integer(spec, parameter):
    """
    Return parameter as a double (array) when spec declares one and it holds an integer (array).

    Any other parameter is returned as it is, for rclpy's type check to refuse or accept.
    A bool is its own parameter type, never an integer, so it stays refused.
    """
    if _is_double(spec.default) and parameter.type_ == Parameter.Type.INTEGER:
        return Parameter(parameter.name, Parameter.Type.DOUBLE, float(parameter.value))
    if (_is_double_array(spec.default)
            and parameter.type_ == Parameter.Type.INTEGER_ARRAY):
        return Parameter(
            parameter.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in parameter.value])
    return parameter


def _startup_refusal(spec, value, error):
    """Return a ValueError that says which start-up value was refused, and why."""
    if isinstance(error, InvalidParameterTypeException):
        reason = f'not a {type_name(spec)}'
    elif isinstance(error, InvalidParameterValueException) and spec.value_range is not None:
        reason = f'outside its range {range_text(spec)}'
    else:
        reason = str(error)
    return ValueError(f'{spec.name}: start-up value {value!r} refused: {reason}')


def declare_from_specs(node, specs, refused=None, checks=None):
    """
    Declare every parameter of specs on node and return {name: value}.

    Integer start-up values of double parameters become doubles first: rclpy would refuse
    them in declare_parameters, before any callback can convert them. Later changes are
    converted by the pre-set callback this installs. Raises ValueError, naming the parameter,
    its value and the reason, for a start-up value (YAML or command line) of the wrong type
    or out of range.

    With a dict refused (checks come with it), nothing raises: a start-up value that rclpy
    refuses, or that a function of checks ({name: check}) raises ValueError for, is recorded
    there as {name: reason} and the parameter is declared with its default.
    """
    by_name = {spec.name: spec for spec in specs}
    overrides = parameter_overrides(node)
    for name, parameter in list(overrides.items()):
        if name in by_name:
            overrides[name] = double_from_integer(by_name[name], parameter)
    node.add_pre_set_parameters_callback(
        lambda parameters: [double_from_integer(by_name[p.name], p) if p.name in by_name
                            else p for p in parameters])
    for name, check in (checks or {}).items():
        if name in overrides:
            try:
                check(overrides[name].value)
            except ValueError as error:
                refused[name] = str(error)
                del overrides[name]
    values = {}
    for spec in specs:
        value = overrides[spec.name].value if spec.name in overrides else spec.default
        try:
            parameter = node.declare_parameter(
                spec.name, spec.default, descriptor_from_spec(spec))
        except ParameterException as error:
            refusal = _startup_refusal(spec, value, error)
            if refused is None:
                raise refusal from None
            refused[spec.name] = str(refusal)
            overrides.pop(spec.name, None)
            parameter = node.declare_parameter(
                spec.name, spec.default, descriptor_from_spec(spec))
        values[spec.name] = parameter.value
    return values


def reason_naming(parameters, result):
    """
    Return result with its reason prefixed by the parameters' names unless it names one.

    rclpy's own refusals ('Wrong parameter type, expected ...', 'Static parameter cannot be
    undeclared') do not say which parameter they are about.
    """
    if result.successful or any(p.name in result.reason for p in parameters):
        return result
    result.reason = f"{', '.join(p.name for p in parameters)}: {result.reason}"
    return result


def name_parameter_refusals(node):
    """
    Make every refusal of the node's set_parameters(_atomically) name its parameter.

    The parameter services (ros2 param set) call set_parameters_atomically with one
    parameter; Node.set_parameters would go round it, so both are replaced on the instance.
    """
    set_atomically = node.set_parameters_atomically

    def set_parameters_atomically(parameter_list):
        return reason_naming(parameter_list, set_atomically(parameter_list))

    def set_parameters(parameter_list):
        return [set_parameters_atomically([parameter]) for parameter in parameter_list]

    node.set_parameters_atomically = set_parameters_atomically
    node.set_parameters = set_parameters


def values_with_changes(node, specs, parameters):
    """Return {name: value} of the node's current values with the requested changes applied."""
    values = {spec.name: node.get_parameter(spec.name).value for spec in specs}
    values.update((parameter.name, parameter.value) for parameter in parameters)
    return values
