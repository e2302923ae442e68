"""
The private rclpy API the package relies on, in one place.

rclpy 7.1.6 (Jazzy) offers no public way to change a start-up parameter value before it is
declared, and raises its rcl errors as a type that only its C extension names. Both are
reached from here alone; test/test_rclpy_private.py pins what is used, so an rclpy upgrade
that changes either fails there, loudly, and nowhere else.
"""

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

# The exception rclpy raises for a failed rcl call: an unparsable command line in
# rclpy.init, a publisher Fast DDS refuses.
RCLError = _rclpy.RCLError


def parameter_overrides(node):
    """
    Return the node's {name: Parameter} of start-up values not yet declared, to change.

    rclpy fills it from parameter_overrides, -p and --params-file when the node is made, and
    declare_parameter reads it.
    """
    return node._parameter_overrides
