"""Pins the private rclpy API that orientation_controller.rclpy_private reaches."""

from orientation_controller import rclpy_private
import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions


def test_rcl_error_is_the_exception_of_an_unparsable_ros_args_line():
    """An unquoted list after -p makes rclpy.init raise RCLError itself, an Exception type."""
    assert isinstance(rclpy_private.RCLError, type)
    assert issubclass(rclpy_private.RCLError, Exception)
    context = Context()
    try:
        with pytest.raises(rclpy_private.RCLError) as caught:
            rclpy.init(args=['node', '--ros-args', '-p', 'gains:=[3.0,', '3.0]'],
                       context=context, signal_handler_options=SignalHandlerOptions.NO)
        assert caught.type is rclpy_private.RCLError
    finally:
        context.try_shutdown()
        context.destroy()


def test_parameter_overrides_are_what_declare_parameter_returns(make_context):
    """A change in parameter_overrides(node) before declare_parameter is its start-up value."""
    node = Node('rclpy_private_probe', context=make_context(),
                parameter_overrides=[Parameter('rate', value=5.0)])
    try:
        overrides = rclpy_private.parameter_overrides(node)
        assert isinstance(overrides, dict)
        assert overrides['rate'].value == 5.0
        overrides['rate'] = Parameter('rate', value=7.0)
        overrides['added'] = Parameter('added', value='from the dict')
        assert node.declare_parameter('rate', 1.0).value == 7.0
        assert node.declare_parameter('added', 'default').value == 'from the dict'
        assert node.declare_parameter('untouched', 3).value == 3
    finally:
        node.destroy_node()
