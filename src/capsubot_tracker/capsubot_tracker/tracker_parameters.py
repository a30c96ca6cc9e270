"""tracker_node's parameters: the spec table and the TrackerConfig they make (no rclpy).

The same table configures `capsubot track VIDEO` (its `--params FILE` takes a parameter
file with a tracker_node section, so one camera.yaml serves the live node and the videos);
all parameters are read when the node starts.
"""
from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

from capsubot_common.parameters import BOOL, DOUBLE, INTEGER, STRING, STRING_ARRAY, ParameterSpec, ParameterTable

from .calibration_files import CameraCalibration, load_camera_calibration, load_rail_calibration
from .detection import (
    DEFAULT_CORE_ID,
    DEFAULT_DICTIONARY,
    DEFAULT_HOUSING_ID,
    DEFAULT_MARKER_SIDE,
    DEFAULT_SEARCH_MARGIN,
    MarkerLayout,
    dictionary_names,
)
from .geometry import DEFAULT_AXIS_MIN_TRAVEL, DEFAULT_SCALE_WINDOW
from .health import DEFAULT_HEALTH_WINDOW, DEFAULT_SAMPLES_PER_PERIOD, DEFAULT_SHORTEST_PERIOD, RateRequirement
from .pipeline import TrackerConfig

NODE_NAME = 'tracker_node'
#: A device source: /dev/videoN or its number N.
DEVICE_SOURCE = re.compile(r'^(/dev/video\d+|\d+)$')

PARAMETERS = ParameterTable(NODE_NAME, 'capsubot_tracker', (
    ParameterSpec('source', STRING, '', '', "where the frames come from: '' = the image_raw "
                  'topic (a ROS camera driver, or camera_sim_node); /dev/videoN (or N) = that '
                  'camera, opened through OpenCV (V4L2) and stamped when each frame is grabbed; a '
                  'path = that video file, played at its frame rate once capsubot/tracking has '
                  'subscribers, stamped from the time it started plus each frame\'s time in the file',
                  read_only=True),
    ParameterSpec('play_after_subscribers', STRING_ARRAY, [], '', 'a video file plays once each '
                  'of these nodes (names in the node\'s namespace, or fully qualified) subscribes '
                  'to capsubot/tracking and every subscription on the graph is matched (capsubot up '
                  'names its recorder and controller); empty: once the number of subscribers held '
                  'for 1 s', read_only=True),
    ParameterSpec('fps', DOUBLE, 0.0, 'Hz', 'a video file: time its frames as index / fps '
                  "instead of the container's times; a device: the frame rate asked of it; 0: "
                  "the file's or the device's own", range=(0.0, 100000.0), read_only=True),
    ParameterSpec('use_camera_info', BOOL, False, '', 'take the lens distortion from the first '
                  'camera_info message (sensor_msgs/CameraInfo beside image_raw); frames wait for '
                  'it. A camera matrix of zeros (an uncalibrated camera) means no lens correction. '
                  'Not with camera_info_file', read_only=True),
    ParameterSpec('camera_info_file', STRING, '', '', 'camera calibration YAML in the camera_info '
                  'format that camera_calibration writes: lens distortion removed from the marker '
                  "points; '' = none (or use_camera_info)", read_only=True),
    ParameterSpec('rail_calibration', STRING, '', '', 'rail calibration YAML (two image points on '
                  "the rail and their distance): scale and axis; '' = the scale from the markers' "
                  'printed side and the axis from their motion', read_only=True),
    ParameterSpec('dictionary', STRING, DEFAULT_DICTIONARY, '', 'ArUco dictionary of the printed '
                  'markers', choices=dictionary_names(), read_only=True),
    ParameterSpec('housing_id', INTEGER, DEFAULT_HOUSING_ID, '', 'id of the marker on the housing '
                  "(coil); below the dictionary's size", range=(0, 1023), read_only=True),
    ParameterSpec('core_id', INTEGER, DEFAULT_CORE_ID, '', 'id of the marker on the core',
                  range=(0, 1023), read_only=True),
    ParameterSpec('housing_marker_side', DOUBLE, DEFAULT_MARKER_SIDE, 'm', 'printed side of the '
                  "housing marker's black square, measured (the marker scale's reference)",
                  range=(0.001, 1.0), read_only=True),
    ParameterSpec('core_marker_side', DOUBLE, DEFAULT_MARKER_SIDE, 'm', 'printed side of the core '
                  "marker's black square, measured", range=(0.001, 1.0), read_only=True),
    ParameterSpec('scale_window', INTEGER, DEFAULT_SCALE_WINDOW, '', 'marker sightings in the '
                  "running median of the marker scale (without a rail calibration)",
                  range=(1, 100000), read_only=True),
    ParameterSpec('axis_min_travel', DOUBLE, DEFAULT_AXIS_MIN_TRAVEL, 'm', 'travel of the markers '
                  'along a line before the rail axis from their motion is fixed (without a rail '
                  'calibration); frames before it give no position', range=(0.0001, 1.0),
                  read_only=True),
    ParameterSpec('axis_reversed', BOOL, False, '', "axis from the motion: positions grow towards "
                  "the image's left (up for a vertical rail) instead", read_only=True),
    ParameterSpec('search_margin', DOUBLE, DEFAULT_SEARCH_MARGIN, '', 'window searched first around '
                  "each marker's last position, in marker sides on each side; 0 = whole frames",
                  range=(0.0, 10.0), read_only=True),
    ParameterSpec('shortest_period', DOUBLE, DEFAULT_SHORTEST_PERIOD, 's', 'shortest PWM period '
                  'the controller drives: the diagnostics warn below samples_per_period positions '
                  'in it', range=(0.001, 10.0), read_only=True),
    ParameterSpec('samples_per_period', DOUBLE, DEFAULT_SAMPLES_PER_PERIOD, '', 'positions per '
                  "shortest period the controller's velocity estimate needs (4: under 0.3 % "
                  'aliasing error)', range=(2.0, 1000.0), read_only=True),
    ParameterSpec('health_window', DOUBLE, DEFAULT_HEALTH_WINDOW, 's', 'frame stamps the rates '
                  'and latencies on /diagnostics cover', range=(0.05, 3600.0), read_only=True),
    ParameterSpec('diagnostics_period', DOUBLE, 1.0, 's', 'between statuses on /diagnostics '
                  '(steady wall-clock time)', range=(0.1, 60.0), read_only=True),
    ParameterSpec('frame_id', STRING, 'rail', '', 'frame_id of the tracking header (positions '
                  'along the rail)', read_only=True),
))

#: The parameters only the node has (its frame source and its reports), not `capsubot track`.
NODE_ONLY = ('source', 'play_after_subscribers', 'fps', 'use_camera_info', 'diagnostics_period')


def source_kind(source: str) -> str:
    """'topic', 'device' or 'file' for a `source` value."""
    if not source:
        return 'topic'
    return 'device' if DEVICE_SOURCE.match(source) else 'file'


def tracker_config(values: Mapping[str, Any], camera: CameraCalibration | None = None) -> TrackerConfig:
    """The TrackerConfig of these parameter values (files loaded; CalibrationFileError or
    ValueError naming the parameter or file); `camera` is the lens from camera_info when
    use_camera_info found one."""
    if values['use_camera_info'] and values['camera_info_file']:
        raise ValueError('use_camera_info and camera_info_file both give the lens: choose one')
    if values['camera_info_file']:
        camera = load_camera_calibration(values['camera_info_file'])
    rail = load_rail_calibration(values['rail_calibration']) if values['rail_calibration'] else None
    layout = MarkerLayout(values['dictionary'], values['housing_id'], values['core_id'],
                          values['housing_marker_side'], values['core_marker_side'])
    return TrackerConfig(
        layout=layout, rail_calibration=rail, camera_calibration=camera,
        scale_window=values['scale_window'], axis_min_travel=values['axis_min_travel'],
        axis_reversed=values['axis_reversed'], search_margin=values['search_margin'],
        rate_requirement=RateRequirement(values['shortest_period'], values['samples_per_period']),
        health_window=values['health_window'])


def values_from_file(path: str | None, namespace: str = '/') -> dict[str, Any]:
    """The tracker's parameter values from the tracker_node section of a ROS parameter file
    (the file a live tracker reads), the defaults for the rest; ParameterError for a file
    without such a section, an unknown or misspelt name or a value out of range."""
    from capsubot_common import names, node_args

    values = PARAMETERS.defaults()
    if not path:
        return values
    node = names.qualify(NODE_NAME, namespace)
    given = node_args.given_parameters(['capsubot track', '--ros-args', '--params-file', str(path)], node)
    node_args.check_given_values(PARAMETERS, given)
    node_args.check_unknown_names(node, given, (*PARAMETERS.names, 'use_sim_time'))
    values.update({name: item.value for name, item in given.items() if name in PARAMETERS})
    return values
