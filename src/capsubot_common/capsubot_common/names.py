"""The suite's ROS names and how they follow a namespace (no rclpy import).

Every node uses the *relative* names below, so `-r __ns:=/rail1` (or a
launch file's PushRosNamespace / `namespace:=`) moves the whole suite of
one robot under /rail1, and in the root namespace they resolve to the
names the suite always had (`/cmd_vel`, `/capsubot/pwm`, ...). The names
ROS itself keeps global stay absolute: /clock (one clock for the domain),
/diagnostics (diagnostic aggregators listen there; each status says whose
it is in `hardware_id`), /rosout, /parameter_events, and /lockstep/progress beside
/clock (capsubot_common.lockstep).

Programs that are not started with ROS arguments (`capsubot drive`,
`pwm`, `sweep`, `analyze`) take `--namespace NS`, checked here with the
rules of rmw_validate_namespace.
"""
from __future__ import annotations

import argparse
import re

CMD_VEL = 'cmd_vel'
PWM = 'capsubot/pwm'
SCHEDULE = 'capsubot/schedule'
SUPPLY_STATE = 'capsubot/supply_state'
STATE = 'capsubot/state'
TRACKING = 'capsubot/tracking'
CONTROLLER_STATUS = 'capsubot/controller_status'
# The simulator's capsubot/tracking, remapped here while a simulated camera and the tracker
# measure the robot instead (capsubot up --camera-sim).
SIM_TRACKING = 'capsubot/sim_tracking'
# A camera's frames and calibration, the names ROS camera drivers (usb_cam, v4l2_camera) use.
IMAGE_RAW = 'image_raw'
CAMERA_INFO = 'camera_info'
DRIVER_NODE = 'driver_node'

CLOCK = '/clock'
DIAGNOSTICS = '/diagnostics'
ROSOUT = '/rosout'
PARAMETER_EVENTS = '/parameter_events'
# Lockstep simulated time: one clock per domain, so one progress topic beside it.
LOCKSTEP_PROGRESS = '/lockstep/progress'
GLOBAL_TOPICS = (CLOCK, DIAGNOSTICS, ROSOUT, PARAMETER_EVENTS, LOCKSTEP_PROGRESS)

ROOT = '/'
NAMESPACE_MAX_LENGTH = 245  # rmw: 255 less room for the node name and a topic
_TOKEN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*\Z')


def check_namespace(namespace: str, field: str = '--namespace') -> str:
    """The namespace as ROS writes it ('/' for the root, '/a/b' otherwise); ValueError naming
    `field` and the rule when it is not a valid absolute ROS namespace."""
    text = str(namespace).strip()
    if text in ('', ROOT):
        return ROOT
    problem = ''
    if not text.startswith('/'):
        problem = f"it must be absolute (start with '/', e.g. '/{text}')"
    elif text.endswith('/'):
        problem = "it must not end with '/'"
    elif len(text) > NAMESPACE_MAX_LENGTH:
        problem = f'it is longer than {NAMESPACE_MAX_LENGTH} characters'
    else:
        for token in text[1:].split('/'):
            if not token:
                problem = "it must not contain '//'"
            elif not _TOKEN.match(token):
                problem = (f"its part {token!r} must be letters, digits and '_' and must not "
                           'start with a digit')
            if problem:
                break
    if problem:
        raise ValueError(f'{field} {namespace!r} is not a valid ROS namespace: {problem}')
    return text


def qualify(name: str, namespace: str = ROOT) -> str:
    """The fully qualified name of topic `name` for a node in `namespace` (absolute names
    stay as they are, relative ones go under the namespace)."""
    if name.startswith('/'):
        return name
    return (namespace.rstrip('/') + '/' + name) if namespace != ROOT else '/' + name


def namespace_of(fully_qualified: str) -> str:
    """The namespace part of a fully qualified node name ('/a/sim_node' -> '/a')."""
    head = fully_qualified.rstrip('/').rsplit('/', 1)[0]
    return head or ROOT


def is_relative_name(topic: str, relative: str) -> bool:
    """True when the absolute `topic` is `relative` resolved in some namespace
    ('/a/cmd_vel' and '/cmd_vel' are both 'cmd_vel')."""
    return topic == '/' + relative or topic.endswith('/' + relative)


def in_namespace(topic: str, namespace: str) -> bool:
    """True when the absolute `topic` lies under `namespace` (everything does under '/')."""
    return namespace == ROOT or topic.startswith(namespace.rstrip('/') + '/')


def add_namespace_option(parser: argparse.ArgumentParser, what: str) -> None:
    """`--namespace NS` of a `capsubot` subcommand, checked by check_namespace."""
    def namespace(text: str) -> str:
        try:
            return check_namespace(text, field='namespace')
        except ValueError as error:
            raise argparse.ArgumentTypeError(str(error)) from None
    parser.add_argument('--namespace', type=namespace, default=ROOT, metavar='NS',
                        help=f'ROS namespace of the suite, e.g. /rail1: {what} (default: /)')
