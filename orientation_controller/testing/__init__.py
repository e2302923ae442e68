"""
The launch-free test harness: the nodes of the package in one process, real time or lockstep.

``Harness`` runs a controller, a mock plant and a ``TargetPublisher`` on an isolated rclpy
Context; ``LockstepScheduler`` is its simulated-time scheduler; ``processes`` starts and
stops the installed executables; ``spin`` waits while spinning. doc/testing.md shows how
to write a test with them.
"""

from orientation_controller.testing.harness import Harness, isolated_context, ParameterRefused
from orientation_controller.testing.lockstep import LockstepScheduler
from orientation_controller.testing.target import TARGET_RATE, TargetPublisher

__all__ = ['Harness', 'isolated_context', 'LockstepScheduler', 'ParameterRefused',
           'TARGET_RATE', 'TargetPublisher']
