"""`run_node`: the one main of every node and of every tool that creates an rclpy node.

In this order, the same in every process:

1. `--help` is answered from the node's parameter table without starting ROS (exit 0).
2. `StopSignals`: SIGINT, SIGTERM and SIGHUP (a closed terminal; the parent-death signal of
   a `capsubot up` child) only set a StopFlag, installed before rclpy.init with rclpy's own
   handlers off, so a signal at any moment is a stop request, never a KeyboardInterrupt in
   the middle of rclpy; a burst of them costs nothing (StopFlag takes no lock).
3. rclpy.init, then `create(start)` builds the node. A refusal of its ROS arguments (rcl's,
   at rclpy.init) or of its parameters (ValueError, which includes ParameterError, or
   rclpy's ParameterException) prints one line `name: reason` to stderr and exits
   PARAMETER_ERROR_EXIT; one of `start_errors` (a bag that cannot be read) prints one line
   and exits START_FAILED_EXIT.
4. `spin(node, executor, stop)` returns the exit code; the default spins until a stop
   request or a shut-down context. With `executor_thread` the executor spins in a thread of
   its own and `spin` runs the node's loop in the main thread (sim_node).
5. `finish(node, code)`: the node's orderly shutdown, also after an error in spin: output
   off, last messages acknowledged, bag closed; it may change the exit code. Signals
   arriving meanwhile (a second Ctrl-C) are only counted.
6. `limited_teardown()`: the executor shut down, the node destroyed, rclpy shut down; the
   process ends (exit code 1) even if DDS blocks there.
7. The stop signals ignored from then on (a second Ctrl-C while the interpreter exits
   changes nothing), or, with `restore_signals`, the handlers from before put back (a tool
   inside a longer process, e.g. `capsubot demo` driving).
"""
from __future__ import annotations

import dataclasses
import sys
import threading
from collections.abc import Callable, Sequence

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from .node_args import wants_help
from .parameters import ParameterTable
from .signals import StopFlag, StopSignals, limited_teardown

PARAMETER_ERROR_EXIT = 2  # the node refused its parameters and started nothing
START_FAILED_EXIT = 1     # it could not start for another reason it names (start_errors)
SPIN_PERIOD_S = 0.1       # s an executor turn waits for work before the stop flag is looked at
EXECUTOR_SHUTDOWN_S = 1.0  # s the executor may wait for a callback in progress


@dataclasses.dataclass(frozen=True)
class NodeStart:
    """What `create` gets: the stop request and the arguments rclpy was initialised with."""

    stop: StopFlag
    argv: list[str]


def spin_until_stopped(node, executor, stop: StopFlag, done: Callable[[], bool] = lambda: False,
                       period_s: float = SPIN_PERIOD_S) -> int:
    """Spin until `stop` is set, the node's context shuts down or `done()` is true; exit 0."""
    while not stop.is_set() and node.context.ok() and not done():
        executor.spin_once(timeout_sec=period_s)
    return 0


def _spin_executor(executor) -> None:
    try:
        executor.spin()
    except ExternalShutdownException:
        pass


def run_node(name: str, create: Callable[[NodeStart], object], *,
             args: Sequence[str] | None = None, summary: str = '',
             parameters: ParameterTable | None = None,
             spin: Callable[[object, object, StopFlag], int | None] = spin_until_stopped,
             finish: Callable[[object, int], int | None] | None = None,
             executor_thread: bool = False,
             on_repeated_signal: Callable[[int], None] | None = None,
             start_errors: tuple[type[BaseException], ...] = (),
             restore_signals: bool = False) -> int:
    """Run one node (see the module docstring); the process's exit code.

    name: the executable (for --help and error lines); args: the arguments after the
    program name (None: sys.argv's), given to rclpy.init; summary and parameters: the
    --help text (a node's docstring and table; tools without either have argparse's help).
    """
    argv = list(sys.argv) if args is None else [name, *args]
    if (summary or parameters is not None) and wants_help(argv):
        text = (parameters.help_text(summary, name) if parameters is not None else summary)
        sys.stdout.write(text)
        sys.stdout.flush()
        return 0
    with StopSignals(on_repeat=on_repeated_signal, restore=restore_signals) as signals:
        stop = signals.requested
        try:
            rclpy.init(args=None if args is None else argv,
                       signal_handler_options=SignalHandlerOptions.NO)
        except Exception as error:  # rcl refused the ROS arguments (e.g. '-p name:=')
            print(f'{name}: {error}', file=sys.stderr)
            return PARAMETER_ERROR_EXIT
        node = None
        executor = None
        spinner = None
        code = 0
        try:
            try:
                node = create(NodeStart(stop, argv))
            except (ValueError, ParameterException) as error:
                print(f'{name}: {error}', file=sys.stderr)
                return PARAMETER_ERROR_EXIT
            except start_errors as error:
                print(f'{name}: {error}', file=sys.stderr)
                return START_FAILED_EXIT
            if stop.is_set():  # asked to stop while starting: nothing to run
                return 0
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            if executor_thread:
                spinner = threading.Thread(target=_spin_executor, args=(executor,),
                                           name='ros_callbacks', daemon=True)
                spinner.start()
            try:
                code = spin(node, executor, stop) or 0
            except ExternalShutdownException:
                pass
        finally:
            if node is not None and finish is not None:
                finished = finish(node, code)
                code = code if finished is None else finished
            with limited_teardown():
                if executor is not None:
                    executor.shutdown(timeout_sec=EXECUTOR_SHUTDOWN_S)
                if spinner is not None:
                    spinner.join(timeout=EXECUTOR_SHUTDOWN_S)
                if node is not None and not (spinner is not None and spinner.is_alive()):
                    node.destroy_node()
                rclpy.try_shutdown()
    return code
