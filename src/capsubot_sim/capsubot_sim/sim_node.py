"""`sim_node`: the programmable supply and the capsule robot, standing in for the hardware.

Executes the voltage schedules on /capsubot/schedule (what a supply backend
would execute) on the exact model and publishes what the robot would do:
/capsubot/state (CapsuleState, 1 kHz of simulated time by default) and
/capsubot/tracking (Tracking, 240 Hz), both with the `samples` QoS of
capsubot_common.topics (reliable, keep last 5000; best-effort sensor-data
subscribers match them too). Its own status (sim_status: schedules accepted,
late, rejected; simulated time; pause; the real-time factor achieved) goes to
/diagnostics, every DIAGNOSTICS_PERIOD_S and at once on each schedule (in
lockstep on each one rejected or late); it is WARN, with the problem as its
message, for 5 s after a schedule was rejected or started late.
/capsubot/supply_state belongs to the driver.

Lockstep (`pacing: lockstep`, with publish_clock): the clock also waits for the
lockstep participants (lockstep_pacing; the handshake and why:
capsubot_common.lockstep), so the outcome does not depend on how busy the
machine is; real_time_factor is then an upper bound (0: none), /clock goes out
with each progress report, and ~/step runs under the same rule, then pauses.

Time: with publish_clock false the simulation runs on the wall clock (ROS
system time). With publish_clock true it runs in simulated time from 0,
publishes /clock and runs at real_time_factor (0 = as fast as possible, in
chunks of chunk_duration with callbacks served between chunks); schedule
start times are then simulated time. Services ~/pause (SetBool), ~/step
(StepSimulation, while paused) and ~/reset (Trigger).

Several robots in simulated time share one clock: one sim_node (the clock
owner) has publish_clock true; the others have publish_clock false and
use_sim_time true and *follow* /clock: each starts at the first /clock it
receives and advances its own robot up to the latest /clock, never beyond
(real_time_factor, pause, step and end_time are the owner's).

Threads: the executor spins in its own thread and its callbacks post their
work to the simulation thread (run()), which owns the simulator, so work is
done between chunks and never costs a poll of the executor. In real time
each sample is computed just ahead of its instant and published at it.
State and tracking go out pre-serialized (sample_encoding.HeaderedEncoder), one
slice of a numpy buffer per message.

All physics and timing logic is in capsubot_sim.simulator, the parameters and
their rules in sim_parameters; this node declares parameters and wires topics and
services; capsubot_common.node_main runs it.
"""
from __future__ import annotations

import concurrent.futures
import queue
import time

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from std_srvs.srv import SetBool, Trigger

from capsubot_common import ros_topics, topics
from capsubot_common.node_main import run_node
from capsubot_common.ros_lockstep import sequence_number
from capsubot_common.ros_parameters import declare_parameters, on_parameter_change
from capsubot_common.signals import StopFlag
from capsubot_msgs.msg import VoltageSchedule
from capsubot_msgs.srv import StepSimulation
from capsubot_sim.lockstep_pacing import LockstepPacing
from capsubot_sim.pacer import Pacer
from capsubot_sim.sample_encoding import STATE_FIELDS, TRACKING_FIELDS, HeaderedEncoder
from capsubot_sim.sim_parameters import (
    PARAMETERS,
    initial_state,
    model_defaults,
    model_override_note,
    model_params,
    runtime_change_problem,
    supply_settings,
    tracking_settings,
    wall_clock_conflict,
)
from capsubot_sim.sim_status import OK, SimulatorStatus
from capsubot_sim.simulator import NS_PER_S, AdvanceResult, ScheduleRequest, Simulator, seconds_to_ns

NODE_NAME = 'sim_node'
DIAGNOSTICS_PERIOD_S = 1.0
# Real time: each sample is computed up to REAL_TIME_LEAD_NS before its
# instant and then published at the instant, sleeping but for the last
# BUSY_WAIT_NS (a sleep overshoots by ~0.1 ms, more on a loaded machine).
REAL_TIME_LEAD_NS = 500_000
BUSY_WAIT_NS = 200_000
DIAGNOSTIC_NAME = 'capsubot_sim: simulator'


def _time_msg(t_ns: int) -> Time:
    sec, nanosec = divmod(int(t_ns), NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)


class SimNode(Node):
    """Parameters, topics and services around a Simulator and a Pacer."""

    def __init__(self, argv: list[str], stop_requested: StopFlag, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        # Set by SIGINT/SIGTERM/SIGHUP: the simulation thread finishes its step and
        # returns before the context is shut down (no publish on a dying context).
        self.stop_requested = stop_requested
        values = declare_parameters(self, PARAMETERS, argv=argv,
                                    dynamic_defaults=lambda v: model_defaults(v['model_file']))
        note = model_override_note(values['model_file'], values)
        if note:
            self.get_logger().info(note)
        self._values = values
        self.publish_clock = bool(values['publish_clock'])
        # use_sim_time without a clock of our own: another sim_node's /clock is the time.
        self.follow_clock = bool(self.get_parameter('use_sim_time').value) and not self.publish_clock
        simulated = self.publish_clock or self.follow_clock
        self._simulator = Simulator(
            model_params(values), initial_state(values), supply=supply_settings(values),
            tracking=tracking_settings(values), state_rate=values['state_rate'],
            tracking_rate=values['tracking_rate'], seed=values['seed'],
            start_ns=0 if simulated else time.time_ns())
        problem = wall_clock_conflict(values, self.follow_clock) if not self.publish_clock else ''
        if problem:
            raise ValueError(problem)
        self._pacer = Pacer(real_time=not simulated, follow=self.follow_clock,
                            real_time_factor=values['real_time_factor'] if self.publish_clock else 1.0,
                            chunk_ns=seconds_to_ns(values['chunk_duration']),
                            end_ns=self._end_ns(values['end_time']),
                            paused=self.publish_clock and bool(values['start_paused']),
                            lead_ns=REAL_TIME_LEAD_NS)
        self._frame_id = values['frame_id']
        self._state_encoder = HeaderedEncoder(self._frame_id, STATE_FIELDS)
        self._tracking_encoder = HeaderedEncoder(self._frame_id, TRACKING_FIELDS)
        self._status = SimulatorStatus(time.monotonic_ns(), self._simulator.time_ns)
        self._end_reported = False
        self._step_until_ns: int | None = None  # a step in lockstep runs until then, then pauses

        self._state_pub = ros_topics.publisher(self, topics.STATE)
        self._tracking_pub = ros_topics.publisher(self, topics.TRACKING)
        self._clock_pub = (ros_topics.publisher(self, topics.CLOCK_TOPIC) if self.publish_clock
                           else None)
        self._diagnostics_pub = ros_topics.publisher(self, topics.DIAGNOSTICS_TOPIC)
        # Callbacks run in the executor's thread and hand their work to the
        # simulation thread (run()), which owns the simulator.
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        schedules = ros_topics.subscription(
            self, topics.SCHEDULE, lambda msg, info: self._post(self._on_schedule_taken, msg,
                                                                sequence_number(info)))
        self._lockstep = (LockstepPacing(self, values['lockstep_participants'], schedules.topic_name,
                                         (self._state_pub.topic_name, self._tracking_pub.topic_name),
                                         self._pacer.chunk_ns, self._post, self.get_logger())
                          if self.publish_clock and values['pacing'] == 'lockstep' else None)
        self._before_clock: list[VoltageSchedule] = []  # a follower's schedules before its first /clock
        if self.follow_clock:
            ros_topics.subscription(self, topics.CLOCK_TOPIC,
                                    lambda msg: self._post(self._on_clock, msg))
        self.create_service(Trigger, '~/reset', self._served(self._on_reset))
        self.create_service(SetBool, '~/pause', self._served(self._on_pause))
        self.create_service(StepSimulation, '~/step', self._served(self._on_step))
        self.create_timer(DIAGNOSTICS_PERIOD_S, lambda: self._post(self._publish_diagnostics),
                          clock=Clock(clock_type=ClockType.STEADY_TIME))
        on_parameter_change(self, PARAMETERS, self._on_set_parameters)
        mode = (f'simulated time, real_time_factor {self._pacer.real_time_factor:g}'
                + (', lockstep with ' + (', '.join(values['lockstep_participants']) or
                                         'every participant that reports')
                   if self._lockstep else '')
                if self.publish_clock else 'simulated time following /clock (another sim_node '
                'owns it)' if self.follow_clock else 'real time (wall clock)')
        self.get_logger().info(
            f'simulating {mode}; state {self._simulator.state_rate:g} Hz, tracking '
            f'{self._simulator.tracking_rate:g} Hz; {"paused" if self._pacer.paused else "running"}')
        if self._clock_pub is not None:
            self._publish_clock()
        if self._lockstep is not None:
            self._lockstep.report(self._simulator.time_ns, force=True)

    @staticmethod
    def _end_ns(end_time: float) -> int | None:
        return seconds_to_ns(end_time) if end_time > 0.0 else None

    # --- main loop -------------------------------------------------------
    def _wall_ns(self) -> int:
        return time.time_ns() if self._pacer.real_time else time.monotonic_ns()

    def run(self) -> None:
        """The simulation thread: advance, publish and do the posted work until shutdown.

        The executor spins in another thread (see main()) and blocks in its
        wait while nothing arrives, so serving callbacks costs nothing between
        them; waits for the next sample are waits on the inbox.
        """
        wait_s = 0.0
        try:
            while self.context.ok() and not self.stop_requested.is_set():
                self._serve(wait_s)
                self._tick()
                # The executor thread gets the GIL within the switch interval
                # (5 ms) when a callback arrives; no explicit yield (sleep(0)
                # costs more than a chunk on a loaded machine).
                wait_s = self._pacer.wait_s(self._wall_ns(), self._simulator.time_ns,
                                            self._simulator.next_sample_ns)
                if self._lockstep is not None:
                    wait_s = self._lockstep_turn(wait_s)
        except Exception:
            if self.context.ok():
                raise  # a shutdown (signal) between the check and a publish is no error
        finally:
            self._fail_posted(RuntimeError('simulator shutting down'))

    def _post(self, work, *args) -> concurrent.futures.Future:
        """Queue work for the simulation thread; its result comes in the future."""
        future: concurrent.futures.Future = concurrent.futures.Future()
        self._inbox.put((work, args, future))
        return future

    def _served(self, handler):
        """A service callback that has the simulation thread run handler(request, response)."""
        def callback(request, response):
            try:
                return self._post(handler, request, response).result()
            except RuntimeError as error:
                response.success = False
                response.message = str(error)
                return response
        return callback

    def _serve(self, wait_s: float) -> None:
        """Do the posted work, waiting up to wait_s for the first item."""
        try:
            item = self._inbox.get(timeout=wait_s) if wait_s > 0.0 else self._inbox.get_nowait()
            while True:
                work, args, future = item
                if future.set_running_or_notify_cancel():
                    try:
                        future.set_result(work(*args))
                    except Exception as error:  # reported to the caller, the loop goes on
                        future.set_exception(error)
                        self.get_logger().error(f'{work.__name__} failed: {error!r}')
                item = self._inbox.get_nowait()
        except queue.Empty:
            pass

    def _fail_posted(self, error: Exception) -> None:
        while True:
            try:
                _, _, future = self._inbox.get_nowait()
            except queue.Empty:
                return
            if future.set_running_or_notify_cancel():
                future.set_exception(error)

    def _lockstep_turn(self, wait_s: float) -> float:
        """After a turn in lockstep: report progress; while waiting for a participant, look
        for ones that disappeared (pause) and wait for the inbox (their progress)."""
        lockstep = self._lockstep
        if lockstep.report(self._simulator.time_ns):
            self._publish_clock()
        if not lockstep.blocked:
            return wait_s
        problems = lockstep.problems()
        if problems and not self._pacer.paused:
            self._pacer.pause()
            text = '; '.join(problems)
            self.get_logger().error(f'{text}: paused at {self._simulator.time_ns / NS_PER_S:.6f} s; '
                                    'resume with ~/pause false to go on without it')
            self._status.rejected(f'lockstep: {text}', time.monotonic_ns())
            self._publish_diagnostics()
        return 0.05

    def _tick(self) -> None:
        """Advance as far as the pacer (and in lockstep, the participants) allows, once a
        sample or a chunk end is due."""
        sim = self._simulator
        sim_ns = sim.time_ns
        target = self._pacer.target(self._wall_ns(), sim_ns, sim.next_sample_ns)
        if self._lockstep is not None:
            target = self._lockstep.limit(sim_ns, target)
        if self._step_until_ns is not None:
            target = min(target, self._step_until_ns)
        if target > sim_ns and (target >= sim.next_sample_ns or target % self._pacer.chunk_ns == 0
                                or self._pacer.at_end(target)):
            self._advance_to(target)
            if self._step_until_ns is not None and target >= self._step_until_ns:
                self._step_until_ns = None
                self._pacer.pause()
                self.get_logger().info(f'step done at {target / NS_PER_S:.6f} s; paused')
            if self._pacer.at_end(target) and not self._end_reported:
                self._end_reported = True
                self._pacer.pause()
                self.get_logger().info(f'end_time reached at {target / NS_PER_S:.6f} s; paused')
                self._publish_diagnostics()
        elif self._clock_pub is not None and self._pacer.paused:
            self._publish_clock()  # keeps late joiners on simulated time while paused

    def _advance_to(self, target_ns: int) -> None:
        result = self._simulator.advance(target_ns)
        if self._pacer.real_time:  # computed ahead, published at the instant
            hold_ns = target_ns - time.time_ns()
            if hold_ns > BUSY_WAIT_NS:
                time.sleep((hold_ns - BUSY_WAIT_NS) / NS_PER_S)
            while time.time_ns() < target_ns:  # the last stretch: sleep would overshoot it
                pass
        self._publish(result)
        if self._clock_pub is not None and self._lockstep is None:
            self._publish_clock()  # in lockstep with each progress (_lockstep_turn)
        elif self._pacer.real_time and len(result.states):  # how late the states went out (ns)
            self._status.add_lateness(time.time_ns() - result.states.time_ns)

    def _publish_clock(self) -> None:
        self._clock_pub.publish(ClockMsg(clock=_time_msg(self._simulator.time_ns)))

    def _publish(self, result: AdvanceResult) -> None:
        for sequence in result.activated:
            self.get_logger().debug(f'schedule {sequence} started')
        for publisher, encoder, samples in ((self._state_pub, self._state_encoder, result.states),
                                            (self._tracking_pub, self._tracking_encoder, result.tracking)):
            if len(samples) and publisher.get_subscription_count():
                publish = publisher.publish
                for message in encoder.encode(samples):
                    publish(message)
                if self._lockstep is not None:
                    self._lockstep.link.count(publisher.topic_name, len(samples))

    # --- inputs ----------------------------------------------------------
    def _on_clock(self, msg: ClockMsg) -> None:
        """Follow the clock owner: start where its clock is, then advance up to it."""
        clock_ns = msg.clock.sec * NS_PER_S + msg.clock.nanosec
        first = self._pacer.followed_ns is None
        self._pacer.follow_to(clock_ns)
        if first:
            self._simulator.join_clock(clock_ns)
            self.get_logger().info(f'following /clock from {clock_ns / NS_PER_S:.6f} s')
            early, self._before_clock = self._before_clock, []
            for msg in early:  # held until the simulation stood at the owner's time
                self._on_schedule(msg)

    def _on_schedule_taken(self, msg: VoltageSchedule, sequence: int) -> None:
        if self._lockstep is not None:
            self._lockstep.schedule_taken(sequence)
        self._on_schedule(msg)

    def _on_schedule(self, msg: VoltageSchedule) -> None:
        if self.follow_clock and self._pacer.followed_ns is None:
            self._before_clock.append(msg)
            return
        request = ScheduleRequest(start_ns=msg.start_time.sec * NS_PER_S + msg.start_time.nanosec,
                                  step=msg.step, voltages=np.asarray(msg.voltages, dtype=float),
                                  output_enabled=msg.output_enabled, sequence=msg.sequence)
        result = self._simulator.submit(request)
        log = self.get_logger()
        if not result.accepted:
            text = f'schedule {result.sequence} rejected: {result.reason}'
            self._status.rejected(text, time.monotonic_ns())
            log.warning(text)
        else:
            # Late: a PWM change planned for an instant that had passed when it
            # arrived; a stop is always "late" (immediate by design).
            late = (f'schedule {result.sequence} late: {result.reason}'
                    if result.late and msg.output_enabled else '')
            self._status.accepted(late, time.monotonic_ns())
            if late:
                log.info(late)
            else:
                log.debug(f'schedule {result.sequence} accepted: starts at '
                         f'{result.start_ns / NS_PER_S:.9f} s, period {len(msg.voltages) * msg.step:g} s, '
                         f'output {"on" if msg.output_enabled else "off"}')
            if self._lockstep is not None and not late:
                return  # lockstep: problems at once, the rest every DIAGNOSTICS_PERIOD_S
        self._publish_diagnostics()

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        values = dict(self._values)
        for parameter in parameters:
            if parameter.name in values:
                values[parameter.name] = parameter.value
        changed = {p.name for p in parameters}
        problem = runtime_change_problem(values, changed, self.publish_clock)
        if problem:
            return SetParametersResult(successful=False, reason=problem)
        self._values = values
        self._post(self._apply_parameters, values, changed)
        self.get_logger().info('parameters changed: ' + ', '.join(
            f'{p.name}={p.value!r}' for p in parameters))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, values, changed) -> None:
        """In the simulation thread: the validated values take effect from the next advance."""
        if 'real_time_factor' in changed:
            self._pacer.set_real_time_factor(values['real_time_factor'])
        self._simulator.set_params(model_params(values))
        self._simulator.set_supply(supply_settings(values))
        self._simulator.set_tracking(tracking_settings(values))
        self._simulator.set_initial_state(initial_state(values))
        if 'end_time' in changed:
            self._pacer.end_ns = self._end_ns(values['end_time'])
            self._end_reported = self._pacer.at_end(self._simulator.time_ns)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        self._simulator.reset()
        state = self._simulator.state
        response.success = True
        response.message = (f'robot reset to x={state.x:g} m, xi={state.xi:g} m at '
                            f'{self._simulator.time_ns / NS_PER_S:.6f} s; schedules and time run on')
        self.get_logger().info(response.message)
        return response

    def _on_pause(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        if not self.publish_clock:
            response.success = False
            response.message = ("this simulator follows another's /clock: pause the clock owner"
                                if self.follow_clock else
                                'pause needs simulated time (publish_clock true)')
        elif request.data:
            self._pacer.pause()
            response.success = True
            response.message = f'paused at {self._simulator.time_ns / NS_PER_S:.6f} s'
        elif self._pacer.at_end(self._simulator.time_ns):
            response.success = False
            response.message = 'end_time reached; raise end_time (or set it to 0) to run on'
        else:
            self._pacer.resume()
            response.success = True
            response.message = f'running from {self._simulator.time_ns / NS_PER_S:.6f} s'
        self.get_logger().info(response.message)
        self._publish_diagnostics()
        return response

    def _on_step(self, request: StepSimulation.Request,
                 response: StepSimulation.Response) -> StepSimulation.Response:
        if not (self.publish_clock and self._pacer.paused):
            response.success = False
            response.message = 'step needs a paused simulation in simulated time (publish_clock true)'
        elif request.periods < 1:
            response.success = False
            response.message = f'periods must be >= 1, got {request.periods}'
        elif self._lockstep is not None:
            # In lockstep the participants pace the step too: run until its end, then pause.
            target = self._simulator.boundary_after(request.periods)
            self._step_until_ns = target
            self._pacer.resume()
            response.success = True
            response.message = (f'stepping {request.periods} period(s) to {target / NS_PER_S:.6f} s '
                                '(lockstep: as fast as the participants allow; paused there)')
        else:
            target = self._simulator.boundary_after(request.periods)
            chunk = self._pacer.chunk_ns
            while self._simulator.time_ns < target:
                self._advance_to(min(target, (self._simulator.time_ns // chunk + 1) * chunk))
            response.success = True
            response.message = f'stepped {request.periods} period(s) to {target / NS_PER_S:.6f} s'
        response.sim_time = _time_msg(self._simulator.time_ns)
        return response

    # --- status ----------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        sim, pacer = self._simulator, self._pacer
        sim_now = sim.time_ns
        state = sim.state
        values = {
            'mode': ('simulated' if self.publish_clock else 'following_clock' if self.follow_clock
                     else 'real_time'),
            'sim_time': f'{sim_now / NS_PER_S:.9f}',
            'paused': str(pacer.paused),
            'end_reached': str(pacer.at_end(sim_now)),
            'real_time_factor': f'{pacer.real_time_factor:g}',
            'active_sequence': str(sim.active_sequence if sim.active_sequence is not None else ''),
            'pending': ' '.join(f'{seq}@{start / NS_PER_S:.9f}' for seq, start in sim.pending),
            'output_enabled': str(sim.output_enabled),
            'period': '' if sim.running_period_ns is None else f'{sim.running_period_ns / NS_PER_S:.9f}',
            'x': f'{state.x:.9g}',
            'x_dot': f'{state.x_dot:.9g}',
        }
        if self._lockstep is not None:
            values.update(self._lockstep.values())
        level, message, values = self._status.report(
            time.monotonic_ns(), sim_now, pacer.paused or pacer.at_end(sim_now), values)
        status = DiagnosticStatus(level=DiagnosticStatus.OK if level == OK else DiagnosticStatus.WARN,
                                  name=DIAGNOSTIC_NAME, message=message,
                                  hardware_id=self.get_fully_qualified_name(),  # whose, on the global topic
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = _time_msg(sim_now)
        self._diagnostics_pub.publish(array)


def _run(node: SimNode, executor, stop) -> int:
    node.run()  # in the main thread; the executor spins in its own
    return 0


def main(args=None) -> int:
    """Run the node until SIGINT/SIGTERM/SIGHUP; then stop the simulation thread, the
    executor thread, and only then destroy the node and shut rclpy down (run_node)."""
    return run_node(NODE_NAME, lambda start: SimNode(start.argv, start.stop), args=args,
                    summary=__doc__, parameters=PARAMETERS, spin=_run, executor_thread=True)


if __name__ == '__main__':
    raise SystemExit(main())
