"""
What the controller counts and the DiagnosticStatus it publishes once a second.

Messages only, no rclpy: the node gathers the graph's counts (``GraphCounts``) and hands
them in with its core, so the status is built and tested without DDS. The keys are listed
in doc/behaviour.md.
"""

from collections import Counter
import math
from typing import Dict, NamedTuple

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from orientation_controller import conversions, sampled_loop, targets
from orientation_controller.core import ControllerState, INPUT_TOPICS

NON_FINITE_COMMAND = 'non_finite_command'
# s between two copies of a warning that repeats (a rejection, a QoS event, a limit).
THROTTLE = 1.0


class GraphCounts(NamedTuple):
    """What the ROS graph says about the node's endpoints at one instant."""

    command_topic: str
    command_publishers: int
    command_subscribers_of_other_type: int
    unmatched_publishers: Dict[str, int]


class InputCounters:
    """Rejected messages by input and reason, incompatible-QoS events by input."""

    def __init__(self):
        """Start from zero."""
        self.rejected = Counter()
        self.incompatible_qos = Counter()
        self._reported = 0

    def reject(self, topic, reason):
        """Count one rejection of a message on topic for reason; return the count so far."""
        self.rejected[f'{topic}/{reason}'] += 1
        return self.rejected[f'{topic}/{reason}']

    def count_incompatible_qos(self, topic):
        """Count one incompatible-QoS event of topic's subscription; return the count so far."""
        self.incompatible_qos[topic] += 1
        return self.incompatible_qos[topic]

    def warn_rejected(self, log, topic, error):
        """Count a conversions.RejectedMessage on topic; warn on log, throttled."""
        count = self.reject(topic, error.reason)
        log.warning(f'rejected {topic}: {error} ({count} so far)', throttle_duration_sec=THROTTLE)

    def warn_incompatible_qos(self, log, topic, policy):
        """Count an incompatible-QoS event of topic's subscription; warn on log, throttled."""
        count = self.count_incompatible_qos(topic)
        log.warning(
            f'{topic}: a publisher offers an incompatible QoS ({policy}), so nothing it sends '
            f'arrives ({count} so far)', throttle_duration_sec=THROTTLE)

    def rejected_since_report(self):
        """Return how many messages were rejected since the last mark_reported()."""
        return sum(self.rejected.values()) - self._reported

    def mark_reported(self):
        """Note that a status including every rejection so far has gone out."""
        self._reported = sum(self.rejected.values())


def _plural(count, noun):
    return f'{count} {noun}' + ('' if count == 1 else 's')


def _agreeing(count):
    """Return the verb 'expect' agreeing with a subject of count subscribers."""
    return 'expects' if count == 1 else 'expect'


def _level_and_message(core, counters, hint, graph):
    level, message = DiagnosticStatus.OK, core.detail
    if core.state in (ControllerState.STALE, ControllerState.FAULT):
        level = DiagnosticStatus.ERROR
    elif core.state is ControllerState.WAITING:
        level = DiagnosticStatus.WARN
    problems = []
    if graph.command_publishers > 1:
        problems.append(f'{graph.command_publishers} publishers on {graph.command_topic}')
    if graph.command_subscribers_of_other_type:
        problems.append(
            f'{_plural(graph.command_subscribers_of_other_type, "subscriber")} of '
            f'{graph.command_topic} {_agreeing(graph.command_subscribers_of_other_type)} '
            'another message type (stamped_command)')
    rejected = counters.rejected_since_report()
    if rejected > 0:
        problems.append(f'{_plural(rejected, "input")} rejected')
    if hint is not None:
        problems.append('gains too high for the sampled loop (see stability_hint)')
    for topic, count in graph.unmatched_publishers.items():
        if count > 0:
            problems.append(f'{_plural(count, "incompatible publisher")} on {topic}')
    if problems:
        level = max(level, DiagnosticStatus.WARN)
        message = '; '.join([message, *problems])
    return level, message


def controller_status(name, hardware_id, core, counters, hint, graph, commands_published):
    """
    Return the DiagnosticStatus of a controller.

    core: its core.ControllerCore; counters: its InputCounters; hint: the current
    sampled_loop.StabilityHint or None; graph: GraphCounts. The level is ERROR while stale
    or in fault, WARN while waiting, and at least WARN for each problem the message lists;
    rejections count when they rose since the last published status.
    """
    config = core.config
    level, message = _level_and_message(core, counters, hint, graph)
    last = core.last_command
    pose_interval = core.inputs.pose_interval
    values = {
        'state': core.state.value,
        'error_angle': f'{last.error_angle:.6g}' if last else 'none',
        'saturated': str(bool(last and last.saturated)),
        'actual_pose_type': config.actual_pose_type,
        'command_frame': config.control.command_frame,
        'gains': ', '.join(f'{k:g}' for k in config.control.gains),
        'control_rate': f'{config.control_rate:g}',
        'stability_hint': ('ok' if hint is None else hint.message) + (
            '' if config.integral_gains is None else ' (the model leaves out the integral)'),
        'divergence_faults': str(core.divergence_faults),
        'goal_reached': str(core.goal_reached) if config.goal_tolerance > 0.0 else 'off',
        'integral': 'off' if config.integral_gains is None else ', '.join(
            f'{v:.6g}' for v in core.loop.integral.value),
        'target': core.targets.kind or 'none',
        'trajectory': str(core.targets.progress),
        'trajectory_time_left': f'{core.targets.time_left:.6g}',
        'path_error': f'{core.targets.path_error:.6g}',
        'pose_interval': 'none' if pose_interval is None else f'{pose_interval:.6g}',
        'commands_published': str(commands_published),
        'cmd_vel_publishers': str(graph.command_publishers),
        'cmd_vel_subscribers_of_other_type': str(graph.command_subscribers_of_other_type),
    }
    reasons = {topic: conversions.rejection_reasons(
        topic, config.actual_pose_type, config.stamped) for topic in INPUT_TOPICS}
    reasons.update({topic: targets.rejection_reasons(
        topic, config.actual_pose_type, config.stamped) for topic in conversions.TARGET_TOPICS})
    for topic, topic_reasons in reasons.items():
        for reason in topic_reasons:
            values[f'rejected/{topic}/{reason}'] = str(counters.rejected[f'{topic}/{reason}'])
    values[f'rejected/command/{NON_FINITE_COMMAND}'] = str(
        counters.rejected[f'command/{NON_FINITE_COMMAND}'])
    for topic in INPUT_TOPICS + conversions.TARGET_TOPICS:
        values[f'unmatched_publishers/{topic}'] = str(graph.unmatched_publishers.get(topic, 0))
        values[f'incompatible_qos/{topic}'] = str(counters.incompatible_qos[topic])
    return DiagnosticStatus(
        level=level, name=f'{name}: orientation control', message=message,
        hardware_id=hardware_id, values=[KeyValue(key=k, value=v) for k, v in values.items()])


# The relative step the hint's interval and age are rounded up to: 5 %, within the jitter
# of a pose stream, so the verdict of a steady stream is computed once.
TIMING_STEP = 1.05


def _rounded_up(seconds):
    """Return seconds rounded up to a power of TIMING_STEP; None and 0 stay as they are."""
    if not seconds:
        return seconds
    return TIMING_STEP ** math.ceil(math.log(seconds, TIMING_STEP) - 1e-9)


class StatusReporter:
    """The stability hint and the graph's warnings of a controller, logged as they change."""

    def __init__(self, logger, throttle=THROTTLE):
        """Log to logger (an rclpy logger); repeated graph warnings at most every throttle s."""
        self._log = logger
        self._throttle = throttle
        self.hint = None
        self._judged = None
        self._dropout_warning = None

    def update_hint(self, settings, timing, settings_changed):
        """
        Recompute the stability hint; log it on a change of settings or of its verdict.

        settings: control_law.ControlSettings; timing: a sampled_loop.LoopTiming.

        From the diagnostics timer (settings_changed False) only a new verdict is logged:
        the message quotes the measured pose interval, which changes with its jitter. A hint
        that clears is logged once. The interval and the age are judged rounded up to a step
        of TIMING_STEP, and the same settings and rounded timing are not judged again: a
        warning with a long delay takes tens of ms, which would stall the control steps of
        the same executor once a second.
        """
        timing = timing._replace(pose_interval=_rounded_up(timing.pose_interval),
                                 pose_age=_rounded_up(timing.pose_age))
        if not settings_changed and (settings, timing) == self._judged:
            return
        self._judged = (settings, timing)
        hint = sampled_loop.stability_hint(settings, timing)
        old_verdict = None if self.hint is None else self.hint.verdict
        if hint is not None and (settings_changed or hint.verdict is not old_verdict):
            self._log.warning(hint.message)
        elif hint is None and self.hint is not None:
            self._log.info('stability hint cleared: the sampled loop is monotone')
        self.hint = hint

    def settings_changed(self, core, now):
        """Judge the new settings of core (a ControllerCore) at now and log what is risky."""
        config = core.config
        self.update_hint(config.control, core.loop_timing(), settings_changed=True)
        self.update_dropout_warning(config.dropout_warning())
        if config.integral_gains is not None:
            self._log.info('the stability hint models the loop without its integral action')
        self.warn_about_limits(core.limit_warning(now))

    def warn_about_limits(self, warning):
        """Log why w_d leaves no room for feedback (ControllerCore.limit_warning), throttled."""
        if warning is not None:
            self._log.warning(warning, throttle_duration_sec=self._throttle)

    def update_dropout_warning(self, warning):
        """Log ControllerConfig.dropout_warning when it appears or changes, not at every set."""
        if warning is not None and warning != self._dropout_warning:
            self._log.warning(warning)
        self._dropout_warning = warning

    def warn_about(self, graph):
        """Warn about publishers the inputs cannot hear and cmd_vel readers of another type."""
        for topic, count in graph.unmatched_publishers.items():
            if count > 0:
                self._log.warning(
                    f'{_plural(count, "publisher")} on {topic} not connected to this node: '
                    'another message type or an incompatible QoS',
                    throttle_duration_sec=self._throttle)
        if graph.command_subscribers_of_other_type:
            self._log.warning(
                f'{_plural(graph.command_subscribers_of_other_type, "subscriber")} of '
                f'{graph.command_topic} {_agreeing(graph.command_subscribers_of_other_type)} '
                'another message type than this node publishes '
                '(see stamped_command): they receive no command',
                throttle_duration_sec=self._throttle)
