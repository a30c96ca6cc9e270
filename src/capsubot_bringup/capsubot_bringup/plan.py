"""Which nodes make up the suite, with which parameters (no ROS imports).

`capsubot up` and the launch files both build their node list here, so the
two always start the same nodes with the same parameter files and overrides.
"""
from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass, field

BACKENDS = ('sim', 'scpi')
SIM_TIME_SCHEDULE_LEAD = 0.1  # s of simulated time between a command and its schedule's start


@dataclass(frozen=True)
class UpOptions:
    """What the user asked `capsubot up` (or a launch file) for."""

    backend: str = 'sim'
    resource: str = ''
    params_file: str | None = None
    record: str | None = None
    sim_time: bool = False
    real_time_factor: float = 1.0
    map_file: str = ''
    closed_loop: bool | None = None
    model_file: str = ''

    def __post_init__(self):
        if self.backend not in BACKENDS:
            raise ValueError(f'backend must be one of {BACKENDS}, got {self.backend!r}')
        if self.backend == 'scpi' and not self.resource:
            raise ValueError('resource: the scpi backend needs a VISA resource string, '
                             'e.g. TCPIP::192.0.2.10::5025::SOCKET')
        if self.sim_time and self.backend != 'sim':
            raise ValueError('sim_time: simulated time needs the sim backend (the simulator '
                             'publishes /clock); a real supply runs on the wall clock')
        if not (math.isfinite(self.real_time_factor) and self.real_time_factor >= 0):
            raise ValueError(f'real_time_factor must be >= 0 (0 = as fast as possible), '
                             f'got {self.real_time_factor}')
        if self.real_time_factor != 1.0 and not self.sim_time:
            raise ValueError('real_time_factor: only simulated time (--sim-time) can run at '
                             'another rate than the wall clock')


@dataclass(frozen=True)
class NodeSpec:
    """One node process: executable, parameter files (in order) and overrides."""

    name: str
    package: str
    executable: str
    params_files: tuple[str, ...]
    parameters: dict = field(default_factory=dict)
    lifecycle: bool = False
    # The node counts as ready once it subscribes to this topic (its input),
    # not merely when it appears on the graph (the controller may still be
    # building its map then).
    ready_subscription: str | None = None


def config_directory() -> pathlib.Path:
    """The installed share/capsubot_bringup/config directory."""
    from ament_index_python.packages import get_package_share_directory
    return pathlib.Path(get_package_share_directory('capsubot_bringup')) / 'config'


def plan(options: UpOptions, config_dir: pathlib.Path) -> list[NodeSpec]:
    """The suite's nodes in start order (recorder first so it misses nothing).

    Every node reads its own commented YAML file from `config_dir`, then the
    user's `params_file` (if any, with per-node sections), then the overrides
    the options imply: the time mode (use_sim_time, publish_clock,
    real_time_factor) and the backend, which must agree across the nodes,
    the driver's autostart (off: `capsubot up` activates it), and
    closed_loop, map_file, model_file (controller, and simulator with the
    sim backend) and resource only where the options give them.
    """
    def files(node_file: str) -> tuple[str, ...]:
        chosen = [str(config_dir / node_file)]
        if options.params_file:
            chosen.append(str(pathlib.Path(options.params_file).resolve()))
        return tuple(chosen)

    sim_time = {'use_sim_time': options.sim_time}
    specs: list[NodeSpec] = []
    if options.record:
        specs.append(NodeSpec('recorder', 'capsubot_bag', 'recorder', files('recorder.yaml'),
                              {**sim_time, 'output': str(pathlib.Path(options.record).resolve())}))
    model = {'model_file': str(pathlib.Path(options.model_file).resolve())} if options.model_file else {}
    if options.backend == 'sim':
        specs.append(NodeSpec('sim_node', 'capsubot_sim', 'sim_node', files('sim.yaml'),
                              {'publish_clock': options.sim_time,
                               'real_time_factor': float(options.real_time_factor), **model},
                              ready_subscription='/capsubot/schedule'))
    driver = {**sim_time, 'backend': options.backend, 'autostart': False}
    if options.sim_time:
        # A schedule must reach the simulator before its start time; in
        # simulated time the DDS delay counts real_time_factor times over, so
        # the driver plans changes further ahead than on a real supply.
        driver['schedule_lead_time'] = SIM_TIME_SCHEDULE_LEAD
    if options.resource:
        driver['resource'] = options.resource
    specs.append(NodeSpec('driver_node', 'capsubot_driver', 'driver_node', files('driver.yaml'),
                          driver, lifecycle=True))
    controller = {**sim_time, **model}
    if options.closed_loop is not None:
        controller['closed_loop'] = options.closed_loop
    if options.map_file:
        controller['map_file'] = str(pathlib.Path(options.map_file).resolve())
    specs.append(NodeSpec('controller_node', 'capsubot_controller', 'controller_node',
                          files('controller.yaml'), controller, ready_subscription='/cmd_vel'))
    return specs


def ros_arguments(spec: NodeSpec) -> list[str]:
    """The `--ros-args` command-line tail that applies a NodeSpec."""
    args = ['--ros-args', '-r', f'__node:={spec.name}']
    for path in spec.params_files:
        args += ['--params-file', path]
    for key, value in spec.parameters.items():
        args += ['-p', f'{key}:={_yaml_scalar(value)}']
    return args


def _yaml_scalar(value) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return repr(value)
    return str(value)
