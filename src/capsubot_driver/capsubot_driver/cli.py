"""`capsubot pwm`, `capsubot driver activate` and `capsubot supply idn`: the driver's command-line tools.

Heavy imports (rclpy, pyvisa) happen inside the subcommands so that
`capsubot --help` stays fast.
"""
from __future__ import annotations

import math
import sys

from capsubot_common import names


def add_subcommands(subparsers) -> None:
    """Add `pwm`, `driver` and `supply` to the `capsubot` parser."""
    pwm = subparsers.add_parser(
        'pwm', help='publish a PWM command (period, duty, amplitude) to /capsubot/pwm',
        description='Publish one PwmCommand to /capsubot/pwm (or keep publishing it for '
                    '--duration seconds, then a stop) and report whether driver_node accepted '
                    'it (exit 1 with its reason when rejected). One command alone runs for the '
                    "driver's command_timeout (0.5 s by default), after which the driver latches "
                    'the output off as for a lost commander (activate it again to re-arm); '
                    '--duration ends with a stop instead.')
    pwm.add_argument('--period', type=float, required=True, help='T, PWM period (s)')
    pwm.add_argument('--duty', type=float, required=True, help='tau, duty cycle in (0, 1)')
    pwm.add_argument('--amplitude', type=float, required=True, help='U0, on-voltage (V); 0 stops')
    pwm.add_argument('--duration', type=float, default=0.0,
                     help='s to keep publishing at --rate, then publish a stop (default 0: one command)')
    pwm.add_argument('--rate', type=float, default=10.0, help='Hz while --duration runs (default 10)')
    pwm.add_argument('--wait', type=float, default=5.0,
                     help='s to wait for a subscriber (the driver) before giving up (default 5)')
    names.add_namespace_option(pwm, 'publish NS/capsubot/pwm, hear NS/capsubot/supply_state')
    pwm.set_defaults(func=run_pwm)

    driver = subparsers.add_parser('driver', help="driver_node's lifecycle, without ros2cli")
    driver_commands = driver.add_subparsers(dest='driver_command', required=True, metavar='ACTION')
    activate = driver_commands.add_parser(
        'activate', help='re-arm driver_node after a latch (configure first if it is unconfigured)',
        description='Re-arm driver_node once its output latched off (watchdog, link or supply '
                    'fault): the lifecycle transition activate (configure first if it is '
                    'unconfigured) through its change_state service, as `ros2 lifecycle set '
                    '/driver_node activate` does, then its supply_state. The output stays off '
                    'until the next command. Exit 1 when a transition is refused (the reason from '
                    'supply_state).')
    names.add_namespace_option(activate, 'the driver_node of the suite under NS')
    activate.add_argument('--timeout', type=float, default=10.0, metavar='S',
                          help='s to wait for the driver to answer (default 10)')
    activate.set_defaults(func=run_driver_activate)

    supply = subparsers.add_parser('supply', help='programmable supply tools (SCPI over VISA)')
    supply_commands = supply.add_subparsers(dest='supply_command', required=True, metavar='TOOL')
    idn = supply_commands.add_parser(
        'idn', help='open the instrument and print *IDN? and SYST:ERR?',
        description='Check a connection: open the VISA resource (pyvisa-py), print the *IDN? '
                    'reply and every SYST:ERR? entry until "No error". Changes no setting.')
    idn.add_argument('--resource', required=True,
                     help="VISA resource string, e.g. 'TCPIP::192.168.1.10::5025::SOCKET'")
    idn.add_argument('--timeout', type=float, default=2.0, help='I/O timeout (s, default 2)')
    idn.add_argument('--read-termination', default='\\n', help='reply termination (default \\n)')
    idn.add_argument('--write-termination', default='\\n', help='command termination (default \\n)')
    idn.add_argument('--query-delay', type=float, default=0.0, help='s between write and read')
    idn.set_defaults(func=run_supply_idn)


def _check_pwm_arguments(args) -> str:
    """Why the arguments cannot form a command, '' when they can (the driver checks its limits)."""
    for name in ('period', 'duty', 'amplitude', 'duration', 'rate', 'wait'):
        if not math.isfinite(getattr(args, name)):
            return f'--{name} must be a finite number'
    if args.amplitude < 0.0:
        return f'--amplitude must be >= 0 V, got {args.amplitude:g}'
    if args.amplitude > 0.0 and not args.period > 0.0:
        return f'--period must be > 0 s, got {args.period:g}'
    if args.amplitude > 0.0 and not 0.0 < args.duty < 1.0:
        return f'--duty must be in (0, 1), got {args.duty:g}'
    if args.duration < 0.0 or args.wait < 0.0 or not args.rate > 0.0:
        return '--duration and --wait must be >= 0 s and --rate > 0 Hz'
    return ''


VERDICT_TIMEOUT = 3.0  # s to wait for driver_node's supply_state about a command
INTERRUPTED_EXIT = 130  # stopped by a signal, as a shell reports Ctrl-C


def run_pwm(args) -> int:
    """Publish the command (repeatedly for --duration), then report the driver's verdict;
    Ctrl-C, SIGTERM or SIGHUP end it with a stop (exit 130; capsubot_common.node_main).

    driver_node echoes the header stamp of the latest command it received in
    supply_state.last_command_stamp, with last_rejection empty when accepted.
    """
    problem = _check_pwm_arguments(args)
    if problem:
        print(f'capsubot pwm: {problem}', file=sys.stderr)
        return 2
    from rclpy.node import Node

    from capsubot_common.node_main import run_node

    def create(start):
        return Node('capsubot_pwm', namespace=getattr(args, 'namespace', names.ROOT))

    return run_node('capsubot pwm', create, spin=lambda node, executor, stop: PwmSession(
        node, executor, stop).run(args), restore_signals=True)


class PwmSession:
    """`capsubot pwm` on its node: publishes capsubot/pwm, hears capsubot/supply_state."""

    def __init__(self, node, executor, stop):
        from capsubot_common import ros_topics, topics

        from .verdict import VerdictFollower
        self.node, self.executor, self.stop = node, executor, stop
        self.publisher = ros_topics.publisher(node, topics.PWM)
        self.states: list = []
        self.follower = VerdictFollower()
        ros_topics.subscription(node, topics.SUPPLY_STATE, self._on_state)
        self.sent: set = set()

    def _on_state(self, state) -> None:
        self.states.append(state)
        self.follower.observe(state)

    def publish(self, args, amplitude: float):
        from capsubot_msgs.msg import PwmCommand
        msg = PwmCommand(period=args.period, duty=args.duty, amplitude=amplitude)
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.publisher.publish(msg)
        self.sent.add((msg.header.stamp.sec, msg.header.stamp.nanosec))
        if amplitude > 0.0:
            self.follower.sent(msg.header.stamp, f'the command (T {args.period:g} s, tau {args.duty:g}, '
                                                f'U {amplitude:g} V)')
        return msg.header.stamp

    def verdict(self, stamp, timeout: float = VERDICT_TIMEOUT):
        """driver_node's last_rejection for the command stamped `stamp` ('' accepted), None: no word."""
        import time
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for state in reversed(self.states):
                if state.last_command_stamp == stamp:
                    return state.last_rejection
            self.executor.spin_once(timeout_sec=0.02)
        return None

    def rejected(self, stamp) -> bool:
        """Report a rejection (or silence) of the command stamped `stamp`; True if not accepted."""
        reason = self.verdict(stamp)
        if reason is None:
            print(f'capsubot pwm: driver_node did not report on the command within '
                  f'{VERDICT_TIMEOUT:g} s (no {names.qualify(names.SUPPLY_STATE, self.node.get_namespace())} '
                  'from it)', file=sys.stderr)
            return True
        if reason:
            print(f'capsubot pwm: driver_node rejected the command: {reason}', file=sys.stderr)
            return True
        return False

    def delivered(self, timeout_s: float) -> None:
        """Wait until every matched subscriber acknowledged the last command; say so if not
        (the driver's verdict, checked apart, says whether the driver has it)."""
        from capsubot_common.delivery import wait_for_acknowledgement
        if not wait_for_acknowledgement(self.publisher, timeout_s):
            print(f'capsubot pwm: warning: the last command was not acknowledged by every '
                  f'subscriber of /capsubot/pwm within {timeout_s:g} s (a recorder may lack it)',
                  file=sys.stderr)

    def run(self, args) -> int:
        """The command, its verdict, the --duration run and its final stop; the exit code."""
        import time
        deadline = time.monotonic() + args.wait
        while self.publisher.get_subscription_count() == 0:
            if self.stop.is_set():
                return INTERRUPTED_EXIT
            if time.monotonic() > deadline:
                print(f'capsubot pwm: no subscriber on {self.publisher.topic_name} after '
                      f'{args.wait:g} s (is driver_node running?)', file=sys.stderr)
                return 1
            time.sleep(0.05)
        first = self.publish(args, args.amplitude)
        if self.rejected(first):
            if args.amplitude > 0.0:
                self.publish(args, 0.0)
            self.delivered(2.0)
            return 1
        if args.duration > 0.0:
            end = time.monotonic() + args.duration
            while time.monotonic() < end and not self.stop.is_set():
                time.sleep(min(1.0 / args.rate, max(0.0, end - time.monotonic())))
                self.executor.spin_once(timeout_sec=0.0)
                if self.follower.loss is not None:
                    self.publish(args, 0.0)
                    self.delivered(1.0)
                    print(f'capsubot pwm: {self.follower.loss.text(self.node.get_namespace())} '
                          f'after {args.duration - (end - time.monotonic()):.3g} of {args.duration:g} s',
                          file=sys.stderr)
                    return 1
                self.publish(args, args.amplitude)
            last = self.publish(args, 0.0)
            if self.stop.is_set():
                self.delivered(1.0)
                return INTERRUPTED_EXIT
            if self.rejected(last):
                return 1
            refused = next((s.last_rejection for s in self.states if s.last_rejection and
                            (s.last_command_stamp.sec, s.last_command_stamp.nanosec) in self.sent), '')
            if refused:
                print(f'capsubot pwm: driver_node rejected commands during the run: {refused}',
                      file=sys.stderr)
                return 1
        self.delivered(2.0)
        print(f'accepted by driver_node: period={args.period:g} s duty={args.duty:g} '
              f'amplitude={args.amplitude:g} V'
              + (f' for {args.duration:g} s, then a stop' if args.duration > 0.0 else ''))
        return 0


def run_driver_activate(args) -> int:
    """Configure (if unconfigured) and activate driver_node; report its supply_state."""
    if not (math.isfinite(args.timeout) and args.timeout > 0.0):
        print('capsubot driver activate: --timeout must be > 0 s', file=sys.stderr)
        return 2
    from rclpy.node import Node

    from capsubot_common.node_main import run_node

    def create(start):
        return Node('capsubot_driver_activate', namespace=args.namespace)

    return run_node('capsubot driver activate', create,
                    spin=lambda node, executor, stop: _activate(node, executor, args.timeout))


def _activate(node, executor, timeout: float) -> int:
    import time

    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState, GetState

    from capsubot_common import ros_topics, topics

    states: list = []
    ros_topics.subscription(node, topics.SUPPLY_STATE, states.append)
    driver = names.qualify(names.DRIVER_NODE, node.get_namespace())

    def call(srv_type, service: str, request):
        client = node.create_client(srv_type, f'{driver}/{service}')
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                return None
            future = client.call_async(request)
            executor.spin_until_future_complete(future, timeout_sec=timeout)
            return future.result() if future.done() else None
        finally:
            node.destroy_client(client)

    def why() -> str:
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        state = states[-1] if states else None
        reason = (state.fault or state.stop_reason) if state is not None else ''
        return f': {reason}' if reason else ''

    current = call(GetState, 'get_state', GetState.Request())
    if current is None:
        print(f'capsubot driver activate: {driver} does not answer (is it running?)', file=sys.stderr)
        return 1
    label = current.current_state.label
    if label == 'active':
        print(f'{driver} is already active')
        return 0
    steps = ([('configure', Transition.TRANSITION_CONFIGURE)] if label == 'unconfigured' else []) + [
        ('activate', Transition.TRANSITION_ACTIVATE)]
    if label not in ('unconfigured', 'inactive'):
        print(f'capsubot driver activate: {driver} is {label}: it cannot be activated (start it anew)',
              file=sys.stderr)
        return 1
    for name, transition in steps:
        result = call(ChangeState, 'change_state', ChangeState.Request(
            transition=Transition(id=transition, label=name)))
        if not (result and result.success):
            print(f'capsubot driver activate: {driver} refused to {name}{why()}', file=sys.stderr)
            return 1
    print(f'{driver} active: output off until commanded')
    return 0


def run_supply_idn(args) -> int:
    """Open the resource, print *IDN? and the error queue; exit 1 on a connection fault."""
    from .scpi.instrument_profiles import InstrumentError, drain_errors
    from .scpi.transport import ConnectionFault, VisaSettings, VisaTransport, check_resource, decode_escapes

    try:
        check_resource(args.resource)
        settings = VisaSettings(resource=args.resource, timeout=args.timeout,
                                open_timeout=args.timeout,
                                read_termination=decode_escapes(args.read_termination),
                                write_termination=decode_escapes(args.write_termination),
                                query_delay=args.query_delay)
    except ValueError as error:
        print(f'capsubot supply idn: {error}', file=sys.stderr)
        return 2
    transport = VisaTransport(settings)
    try:
        transport.open()
        print(f'*IDN?     {transport.query("*IDN?")}')
        errors = drain_errors(transport)
    except ConnectionFault as fault:
        print(f'capsubot supply idn: {fault}', file=sys.stderr)
        return 1
    except InstrumentError as error:
        errors = error.errors
    finally:
        transport.close()
    for code, text in errors:
        print(f'SYST:ERR? {code:+d},"{text}"')
    print('SYST:ERR? +0,"No error"' if not errors else f'{len(errors)} error(s) were queued')
    return 0
