"""controller_node: steers the capsule by the velocity map.

Subscribes /cmd_vel (geometry_msgs/Twist, linear.x in m/s, sign = direction),
/capsubot/tracking (sensor data) for the measured velocity and
/capsubot/schedule (transient local) for the period and phase actually
running. Publishes the chosen PWM on /capsubot/pwm, re-sent at
`publish_rate` while driving (the driver's watchdog stops the output without
it), and /capsubot/controller_status at the same rate. QoS: capsubot_common.topics.

The model: `model_file` (a model file, e.g. from `capsubot identify --out`)
gives the defaults of the `model.*` parameters, Table 1 and the ideal
solenoid when empty; a `model.*` parameter given explicitly overrides it.
The map: `map_file`, or when empty the default map (20..200 ms, 1 ms step)
for the model and `amplitude`, built on first use into the cache
($CAPSUBOT_CACHE_DIR, else $XDG_CACHE_HOME/capsubot, else
~/.cache/capsubot) and loaded from there afterwards. A model map built for
other model parameters or amplitude is refused; a measured map (`capsubot
map build --from-points/--from-bag`) has no model to compare and is
accepted at its amplitude. The service ~/reload_map (std_srvs/Trigger) and
a change of `map_file` reload it.

All timing (publish timer, command timeout, integration) runs on the node's
ROS clock, so `use_sim_time:=true` works with the simulator's /clock. In
lockstep simulated time (a simulator with `pacing: lockstep` owns the clock;
capsubot_common.lockstep) it decides at instants no delivery order changes
(lockstep_events): a control step at each multiple of 1/publish_rate once its
inputs up to then are all taken, each /cmd_vel at the time its publisher's
progress says it was sent, each schedule from its start; it takes tracking
reliably then, and publishes its progress. The
parameters are in controller_parameters.py; capsubot_common.node_main runs the
node, and on the way out it sends a stop and waits for it to be acknowledged.
"""
from __future__ import annotations

import dataclasses
import math
import os

from geometry_msgs.msg import Twist
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time
from std_srvs.srv import Trigger

from capsubot_common import ros_topics, topics
from capsubot_common.delivery import wait_for_acknowledgement
from capsubot_common.node_main import run_node
from capsubot_common.ros_lockstep import LockstepLink, sequence_number, waiting
from capsubot_common.ros_parameters import declare_parameters, on_parameter_change
from capsubot_controller import closed_loop, defaults
from capsubot_controller import velocity_map as vm
from capsubot_controller.choice import Choice, VelocityChooser
from capsubot_controller.controller_parameters import PARAMETERS
from capsubot_controller.lockstep_events import COMMAND, SCHEDULE, LockstepEvents
from capsubot_msgs.msg import ControllerStatus, PwmCommand, Tracking, VoltageSchedule
from capsubot_sim.model import ModelParams
from capsubot_sim.model.params import FIELDS as MODEL_FIELDS
from capsubot_sim.sim_parameters import model_defaults, model_override_note

# Share of a PWM period after each boundary during which the closed loop's dither keeps
# the decision for the period that just began (see _next_period_index).
DITHER_GUARD = 0.3

# s the final stop on shutdown may take to be acknowledged (a subscriber that died never does).
STOP_DELIVERY_TIMEOUT_S = 1.0


def _seconds(time: Time) -> float:
    return time.nanoseconds * 1e-9


def _stamp_seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


@dataclasses.dataclass(frozen=True)
class Decision:
    """What one control step drives: the point, and the map's prediction for the command."""

    choice: Choice
    predicted_velocity: float
    saturated: bool
    saturation_onset: bool
    message: str


def _progress_logger(log, total: int, every: float = 0.1):
    """progress(points_done) for a map build that logs each further `every` of `total`.

    `capsubot up` waits for a node as long as it keeps printing, so a long
    build is reported, never mistaken for a hung node.
    """
    reported = [0.0]

    def progress(done: int) -> None:
        fraction = done / total if total else 1.0
        if fraction >= reported[0] + every or (done == total and reported[0] < 1.0):
            reported[0] = fraction
            log(f'building the velocity map: {100 * fraction:.0f} % ({done} of {total} points)')
    return progress


class ControllerNode(Node):
    """Velocity command -> PWM point of the map, open or closed loop."""

    def __init__(self, argv: list[str]) -> None:
        super().__init__('controller_node')
        values = declare_parameters(self, PARAMETERS, argv=argv,
                                    dynamic_defaults=lambda v: model_defaults(v['model_file']))
        note = model_override_note(values['model_file'], values)
        if note:
            self.get_logger().info(note)
        self.policy = values['policy']
        self.tolerance = values['tolerance']
        self.hysteresis = values['hysteresis']
        self.closed_loop = values['closed_loop']
        self.command_timeout = values['command_timeout']
        self.amplitude = values['amplitude']
        self.model_params = ModelParams(**{name: values[f'model.{name}'] for name in MODEL_FIELDS})
        self.estimator = closed_loop.VelocityEstimator(values['velocity_window'])
        self.correction = closed_loop.IntegralCorrection(values['integral_gain'])

        self.velocity_map = None
        self.chooser: VelocityChooser | None = None
        self.map_problem = ''
        try:
            self._install_map(self._load_map(values['map_file']))
        except (vm.MapFileError, ValueError, OSError) as error:
            self.map_problem = f'{defaults.NO_USABLE_MAP}: {error}'
            self.get_logger().error(self.map_problem + ' (fix map_file or call ~/reload_map)')

        self.commanded: float | None = None
        self.last_command_time: Time | None = None
        self.rejection = ''
        self.last_choice = None
        self.target = math.nan
        self.stopped = True
        self.timed_out = False
        self.last_tick: Time | None = None
        self.control_count = 0
        self.last_sent: tuple[float, float, float] | None = None
        self.schedule_known = False
        self.running_schedule: tuple[float, float] | None = None  # (start s, period s)
        self.dither = closed_loop.PeriodDither()

        self.estimate = closed_loop.VelocityEstimate.missing('no tracking yet')
        self.pwm_publisher = ros_topics.publisher(self, topics.PWM)
        self.status_publisher = ros_topics.publisher(self, topics.CONTROLLER_STATUS)
        cmd_vel = ros_topics.subscription(self, topics.CMD_VEL, self._on_cmd_vel)
        self.tracking_subscription = ros_topics.subscription(self, topics.TRACKING, self._on_tracking)
        schedules = ros_topics.subscription(self, topics.SCHEDULE, self._on_schedule)
        self.tracking_topic = self.tracking_subscription.topic_name
        self.cmd_vel_topic, self.schedule_topic = cmd_vel.topic_name, schedules.topic_name
        self.lockstep: LockstepLink | None = None
        self.events = LockstepEvents(round(1e9 / values['publish_rate']))
        if self.get_parameter('use_sim_time').value:
            self.lockstep = LockstepLink(
                self, inputs=(self.tracking_topic, self.cmd_vel_topic, self.schedule_topic),
                outputs=(self.pwm_publisher.topic_name, self.status_publisher.topic_name),
                after_lookahead=True, on_start=self._start_lockstep, act=self._lockstep_act)
        self.create_service(Trigger, '~/reload_map', self._on_reload_map)
        self.timer = self.create_timer(1.0 / values['publish_rate'], self._tick)
        on_parameter_change(self, PARAMETERS, self._on_set_parameters)

    # -- parameters --------------------------------------------------------
    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        values = {p.name: p.value for p in parameters}
        if 'policy' in values or 'tolerance' in values or 'hysteresis' in values:
            if self.velocity_map is not None:
                try:
                    VelocityChooser(self.velocity_map, values.get('policy', self.policy),
                                    values.get('tolerance', self.tolerance),
                                    values.get('hysteresis', self.hysteresis))
                except ValueError as error:
                    return SetParametersResult(successful=False, reason=str(error))
        new_map = None
        if 'map_file' in values:
            try:
                new_map = self._load_map(values['map_file'])
            except (vm.MapFileError, ValueError, OSError) as error:
                return SetParametersResult(successful=False, reason=f'map_file: {error}')
        self.policy = values.get('policy', self.policy)
        self.tolerance = values.get('tolerance', self.tolerance)
        self.hysteresis = values.get('hysteresis', self.hysteresis)
        self.command_timeout = values.get('command_timeout', self.command_timeout)
        if 'closed_loop' in values and values['closed_loop'] != self.closed_loop:
            self.closed_loop = values['closed_loop']
            self.correction.reset()
            self.dither.reset()
            if self.chooser is not None:
                self.chooser.reset()
        if 'integral_gain' in values:
            self.correction = closed_loop.IntegralCorrection(values['integral_gain'])
        if 'velocity_window' in values:
            self.estimator.window = values['velocity_window']
        if 'publish_rate' in values:
            self.events.set_tick(round(1e9 / values['publish_rate']))
            self.timer.cancel()
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(1.0 / values['publish_rate'], self._tick)
        if new_map is not None:
            self._install_map(new_map)
        elif self.velocity_map is not None and \
                ({'policy', 'tolerance', 'hysteresis'} & set(values)):
            self._install_map(self.velocity_map)
        return SetParametersResult(successful=True)

    # -- map -----------------------------------------------------------------
    def _load_map(self, map_file: str):
        if map_file:
            velocity_map = vm.load(os.path.expanduser(map_file), expected_params=self.model_params,
                                   expected_amplitude=self.amplitude)
            if velocity_map.measured:
                source = velocity_map.source
                self.get_logger().info(
                    f'map {map_file}: measured ({source.get("points")} points from '
                    f'{", ".join(source.get("from", [])) or "?"}; {source.get("interpolation")}), '
                    f'{int(velocity_map.converged.sum())} of {len(velocity_map)} points known; no model '
                    'to check against model.*')
            else:
                self.get_logger().info(f'map {map_file}: {len(velocity_map)} points, built '
                                       f'{velocity_map.created} by {velocity_map.code_version}')
            return velocity_map
        jobs = len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity') else 1
        grid = vm.MapGrid()
        if not vm.cached_map_path(self.model_params, grid, self.amplitude).exists():
            # Compiled here first, so the build's worker processes load the
            # kernels from numba's cache instead of each compiling them.
            from capsubot_sim.warm_up import warm_up
            self.get_logger().info('no cached map for these parameters (capsubot prepare builds '
                                   'the default one ahead): loading or compiling the model '
                                   'kernels first (first use: 20-60 s)')
            self.get_logger().info(f'model kernels ready ({warm_up():.1f} s)')
        velocity_map, path = vm.load_or_build_cached(
            self.model_params, grid, amplitude=self.amplitude, jobs=jobs, log=self.get_logger().info,
            progress=_progress_logger(self.get_logger().info, grid.size))
        self.get_logger().info(f'default map {path}: {len(velocity_map)} points')
        return velocity_map

    def _install_map(self, velocity_map) -> None:
        """Use `velocity_map` with the current policy; forgets the current point and integral."""
        self.chooser = VelocityChooser(velocity_map, self.policy, self.tolerance, self.hysteresis)
        self.velocity_map = velocity_map
        self.map_problem = ''
        self.correction.reset()
        forward, backward = self.chooser.reachable(+1), self.chooser.reachable(-1)
        self.get_logger().info(
            f'policy {self.policy}: reachable {forward[1]:+.5f} .. {-backward[1]:+.5f} m/s'
            + (f' at T = {self.chooser.fixed_period:.3f} s' if self.policy == 'fixed_period'
               else ''))

    def _on_reload_map(self, request, response):
        try:
            self._install_map(self._load_map(self.get_parameter('map_file').value))
        except (vm.MapFileError, ValueError, OSError) as error:
            response.success = False
            response.message = f'map not reloaded (the previous one stays): {error}'
            self.get_logger().error(response.message)
            return response
        response.success = True
        response.message = f'map reloaded: {len(self.velocity_map)} points'
        return response

    # -- inputs --------------------------------------------------------------
    def _on_cmd_vel(self, message: Twist, info) -> None:
        if self.lockstep is not None:
            self.lockstep.taken(self.cmd_vel_topic, info)
            if self.lockstep.running:
                self.events.command(sequence_number(info), message)
                self.lockstep.advance()
                return
            if self.lockstep.book.participants:
                self.get_logger().warning(
                    'lockstep: a /cmd_vel before the lockstep clock owner was heard of: taken at '
                    'the ROS clock', throttle_duration_sec=5.0)
        self._take_command(message, self.get_clock().now())

    def _take_command(self, message: Twist, now: Time) -> None:
        velocity = message.linear.x
        self.last_command_time = now
        self.timed_out = False
        if not math.isfinite(velocity):
            self.rejection = f'rejected /cmd_vel: linear.x must be finite, got {velocity!r} m/s'
            self.get_logger().warning(self.rejection, throttle_duration_sec=5.0)
            self._set_command(0.0, now)
        else:
            self.rejection = ''
            self._set_command(velocity, now)
        self._control(now, only_changes=True)

    def _set_command(self, velocity: float, now: Time) -> None:
        previous = self.commanded
        direction = (velocity > 0) - (velocity < 0)
        if previous is None or direction != (previous > 0) - (previous < 0):
            self.estimator.reset(_seconds(now))
        self.commanded = velocity

    def _on_tracking(self, message: Tracking, info) -> None:
        # The frames that came with this one too (the simulator sends them in bursts): one
        # executor turn and one lockstep step for all of them.
        for frame, frame_info in [(message, info), *waiting(self.tracking_subscription)]:
            self.estimator.add(_stamp_seconds(frame.header.stamp), frame.housing)
            if self.lockstep is not None:
                self.lockstep.taken(self.tracking_topic, frame_info)
        if self.lockstep is not None:
            self.lockstep.advance()

    def _on_schedule(self, message: VoltageSchedule, info) -> None:
        if self.lockstep is not None:
            self.lockstep.taken(self.schedule_topic, info)
            if self.lockstep.running:
                start = message.start_time
                self.events.schedule(start.sec * 1_000_000_000 + start.nanosec, message)
                self.lockstep.advance()
                return
        self._apply_schedule(message)

    def _apply_schedule(self, message: VoltageSchedule) -> None:
        if not message.output_enabled:
            # A restart after a stop begins off the old period grid: forget its phase.
            self.running_schedule = None
        elif message.period > 0:
            start = _stamp_seconds(message.start_time)
            self.estimator.set_schedule(message.period, start)
            self.schedule_known = True
            running = self.running_schedule
            # Keep the phase of a same-period schedule (a dither step): boundaries do not move.
            if running is None or not math.isclose(running[1], message.period, rel_tol=1e-9):
                self.running_schedule = (start, message.period)

    # -- lockstep ------------------------------------------------------------
    def _start_lockstep(self, start_ns: int) -> None:
        """Lockstep begins: the control steps come from _lockstep_act, tracking is taken
        reliably (a frame lost would be waited for by its count forever)."""
        self.timer.cancel()
        self.destroy_subscription(self.tracking_subscription)
        self.tracking_subscription = ros_topics.subscription(self, topics.TRACKING, self._on_tracking,
                                                             profile=topics.SAMPLES)
        self.events.start(start_ns)
        self.get_logger().info(f'lockstep simulated time from {start_ns * 1e-9:.6f} s: control '
                               f'steps every {self.events.tick_ns * 1e-9:g} s of simulated time')

    def _lockstep_act(self, horizon_ns: int) -> int:
        """Act on every event up to the horizon (lockstep_events); how far it is done."""
        book = self.lockstep.book
        for kind, at_ns, message in self.events.due(
                horizon_ns, lambda sequence: book.arrival_ns(self.cmd_vel_topic, sequence)):
            now = Time(nanoseconds=at_ns, clock_type=ClockType.ROS_TIME)
            if kind == SCHEDULE:
                self._apply_schedule(message)
            elif kind == COMMAND:
                self._take_command(message, now)
            else:
                self._step(now)
        return self.events.done_ns

    # -- control -------------------------------------------------------------
    def _tick(self) -> None:
        if self.lockstep is not None and self.lockstep.running:
            return  # the control steps come from _lockstep_act
        self._step(self.get_clock().now())

    def _step(self, now: Time) -> None:
        """One control step at `now`: the command timeout, then the decision."""
        if (self.commanded is not None and not self.timed_out and self.command_timeout > 0
                and self.last_command_time is not None
                and _seconds(now) - _seconds(self.last_command_time) > self.command_timeout):
            self.timed_out = True
            self.get_logger().info(f'no /cmd_vel for {self.command_timeout:.2f} s: stopping')
            self._set_command(0.0, now)
        self._control(now)

    def _control(self, now: Time, only_changes: bool = False) -> None:
        """One control step. only_changes (a new /cmd_vel between timer ticks): send the PWM
        command only when it differs from the last one sent, and no status."""
        dt = 0.0 if self.last_tick is None else max(0.0, _seconds(now) - _seconds(self.last_tick))
        self.last_tick = now
        self.control_count += 1
        self.estimate = self.estimator.estimate(until=_seconds(now))
        if self.chooser is None or self.commanded is None:
            if not only_changes:
                self._publish(now, None, message=self.map_problem or 'waiting for /cmd_vel')
            return
        commanded = self.commanded
        if commanded != 0.0 and self.closed_loop:
            decision = self._closed_loop_decision(now, commanded, dt)
        else:
            self.target = commanded
            choice = self.chooser.choose(commanded)
            decision = Decision(choice, choice.predicted_velocity, choice.saturated,
                                choice.saturation_onset, choice.message)
        choice = decision.choice
        self.last_choice = choice
        if decision.saturation_onset:
            self.get_logger().warning(decision.message)
        if not choice.stopped and not self.schedule_known:
            self.estimator.set_schedule(choice.period)
        if choice.stopped:
            self.correction.reset()
            self.dither.reset()
            if not self.stopped:
                self._send_pwm(now, choice.period, choice.duty, 0.0)
        elif not only_changes or self.last_sent != (choice.period, choice.duty, self.amplitude):
            self._send_pwm(now, choice.period, choice.duty, self.amplitude)
        self.stopped = choice.stopped
        if only_changes:
            return
        if self.timed_out:
            text = f'no /cmd_vel for {self.command_timeout:.2f} s: stopped'
        else:
            text = self.rejection or decision.message
        self._publish(now, decision, message=text)

    def _closed_loop_decision(self, now: Time, commanded: float, dt: float) -> Decision:
        """Integral correction of the target, then the flank blend, one point per PWM period."""
        direction = 1 if commanded > 0 else -1
        estimate = self.estimate
        self.target = self.correction.update(commanded, estimate.velocity, dt,
                                             self.chooser.flank_reachable(direction),
                                             estimate.uncertainty)
        blend = self.chooser.blend(self.target)
        faster = self.dither.faster(self._next_period_index(now, blend.slower.period),
                                    blend.fraction)
        message = blend.message
        if not message and blend.slower.index != blend.faster.index:
            message = (f'closed loop: {blend.fraction:.0%} of the periods at duty '
                       f'{blend.faster.duty:.4f}, the rest at {blend.slower.duty:.4f}')
        return Decision(blend.faster if faster else blend.slower, blend.predicted_velocity,
                        blend.saturated, blend.saturation_onset, message)

    def _next_period_index(self, now: Time, period: float) -> int:
        """Index of the PWM period the command sent now is meant for, for the dither.

        The driver starts a changed command at the first period boundary after
        its own clock + its lead time. Right after a boundary the driver's
        clock may still be before it (each node hears /clock a little later or
        earlier), so for DITHER_GUARD of a period after a boundary the command
        for the period that just began is re-sent (the driver ignores a repeat)
        and only then the one for the next. Without a schedule of this period
        yet, every control step counts as a period.
        """
        running = self.running_schedule
        seconds = _seconds(now)
        if running is None or not math.isclose(running[1], period, rel_tol=1e-9) \
                or seconds < running[0]:
            return -self.control_count
        return math.floor((seconds - running[0]) / period - DITHER_GUARD) + 1

    def _send_pwm(self, now: Time, period: float, duty: float, amplitude: float) -> None:
        command = PwmCommand()
        command.header.stamp = now.to_msg()
        command.period = period
        command.duty = duty
        command.amplitude = amplitude
        self.pwm_publisher.publish(command)
        if self.lockstep is not None:
            self.lockstep.count(self.pwm_publisher.topic_name)
        self.last_sent = (period, duty, amplitude)

    def _publish(self, now: Time, decision: Decision | None, message: str = '') -> None:
        status = ControllerStatus()
        status.header.stamp = now.to_msg()
        status.commanded_velocity = math.nan if self.commanded is None else self.commanded
        status.target_velocity = self.target if decision is not None else math.nan
        status.measured_velocity = self.estimate.velocity
        status.measured_velocity_uncertainty = self.estimate.uncertainty
        status.measurement_problem = self.estimate.problem
        status.mode = 'closed_loop' if self.closed_loop else 'open_loop'
        status.policy = self.policy
        status.message = message
        if decision is None:
            status.predicted_velocity = 0.0
            status.period = math.nan
            status.duty = math.nan
            status.amplitude = 0.0
            status.stopped = True
        else:
            choice = decision.choice
            status.predicted_velocity = decision.predicted_velocity
            status.period = choice.period
            status.duty = choice.duty
            status.amplitude = 0.0 if choice.stopped else self.amplitude
            status.saturated = decision.saturated
            status.stopped = choice.stopped
        self.status_publisher.publish(status)
        if self.lockstep is not None:
            self.lockstep.count(self.status_publisher.topic_name)

    def stop_output(self) -> None:
        """Send a stop (amplitude 0) if driving and wait, at most STOP_DELIVERY_TIMEOUT_S, until
        every matched reliable subscriber (the driver, a recorder) has it; used on shutdown."""
        lockstep = self.lockstep is not None and self.lockstep.started
        if not self.stopped and self.last_choice is not None:
            now = (Time(nanoseconds=max(0, self.events.done_ns), clock_type=ClockType.ROS_TIME)
                   if lockstep else self.get_clock().now())
            self._send_pwm(now, self.last_choice.period, self.last_choice.duty, 0.0)
            self.stopped = True
            if lockstep:  # nothing more comes from here: nobody need wait for this node
                self.lockstep.report(self.events.done_ns, leaving=True)
            if not wait_for_acknowledgement(self.pwm_publisher, STOP_DELIVERY_TIMEOUT_S):
                self.get_logger().warning(
                    f'the final stop on {self.pwm_publisher.topic_name} was not acknowledged by '
                    f'every subscriber within {STOP_DELIVERY_TIMEOUT_S} s; the driver\'s '
                    'command watchdog turns the output off')
        if lockstep:
            self.lockstep.report(self.events.done_ns, leaving=True)


def _finish(node: ControllerNode, code: int) -> None:
    if node.context.ok():
        node.stop_output()


def main(args: list[str] | None = None) -> int:
    """Run the node until SIGINT, SIGTERM or SIGHUP (a closed terminal); then send a stop to
    the driver and shut the node down cleanly (capsubot_common.node_main)."""
    return run_node('controller_node', lambda start: ControllerNode(start.argv), args=args,
                    summary=__doc__, parameters=PARAMETERS, finish=_finish)


if __name__ == '__main__':
    raise SystemExit(main())
