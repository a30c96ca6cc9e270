"""camera_sim_node's parameters: the spec table and the simulated camera they make (no rclpy)."""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from capsubot_common.parameters import DOUBLE, INTEGER, STRING, ParameterSpec, ParameterTable

from .camera_sim import CameraSimulation
from .detection import (
    DEFAULT_CORE_ID,
    DEFAULT_DICTIONARY,
    DEFAULT_HOUSING_ID,
    DEFAULT_MARKER_SIDE,
    MarkerLayout,
    dictionary_names,
)
from .image_encodings import WRITABLE_ENCODINGS
from .rendering import DEFAULT_BLUR_SAMPLES, MARKERS, CameraView, LightingStep, Occlusion

NODE_NAME = 'camera_sim_node'
#: The core marker's centre ahead of the housing marker's by default (m), so that the
#: two 20 mm markers with their margins never overlap over the core's stroke.
DEFAULT_CORE_MARKER_OFFSET = 0.035

PARAMETERS = ParameterTable(NODE_NAME, 'capsubot_tracker', (
    ParameterSpec('width', INTEGER, 640, 'px', 'frame width', range=(16, 8192), read_only=True),
    ParameterSpec('height', INTEGER, 240, 'px', 'frame height', range=(16, 8192), read_only=True),
    ParameterSpec('fps', DOUBLE, 240.0, 'Hz', 'frame rate in the time of capsubot/state (simulated '
                  'time with the simulator\'s clock): frame k is exposed around k / fps',
                  range=(1.0, 10000.0), read_only=True),
    ParameterSpec('exposure', DOUBLE, 0.001, 's', 'exposure time: the motion blur (at most 1 / fps)',
                  range=(0.0, 1.0), read_only=True),
    ParameterSpec('noise', DOUBLE, 0.0, '', 'sensor noise, standard deviation in grey levels',
                  range=(0.0, 100.0), read_only=True),
    ParameterSpec('metres_per_pixel', DOUBLE, 0.0002, 'm/px', 'image scale on the rail',
                  range=(1e-6, 0.01), read_only=True),
    ParameterSpec('rail_origin_x', DOUBLE, 100.0, 'px', 'image column of rail position 0',
                  range=(-1e5, 1e5), read_only=True),
    ParameterSpec('rail_origin_y', DOUBLE, 120.0, 'px', 'image row of the rail line (the markers\' '
                  'centres)', range=(-1e5, 1e5), read_only=True),
    ParameterSpec('rail_angle', DOUBLE, 0.0, 'rad', "direction of growing rail positions from the "
                  "image's +x towards +y", range=(-3.14159, 3.14159), read_only=True),
    ParameterSpec('encoding', STRING, 'mono8', '', 'image encoding of the frames',
                  choices=WRITABLE_ENCODINGS, read_only=True),
    ParameterSpec('dictionary', STRING, DEFAULT_DICTIONARY, '', 'ArUco dictionary of the drawn '
                  'markers', choices=dictionary_names(), read_only=True),
    ParameterSpec('housing_id', INTEGER, DEFAULT_HOUSING_ID, '', 'id of the housing marker',
                  range=(0, 1023), read_only=True),
    ParameterSpec('core_id', INTEGER, DEFAULT_CORE_ID, '', 'id of the core marker', range=(0, 1023),
                  read_only=True),
    ParameterSpec('housing_marker_side', DOUBLE, DEFAULT_MARKER_SIDE, 'm', "side of the housing "
                  "marker's black square", range=(0.001, 1.0), read_only=True),
    ParameterSpec('core_marker_side', DOUBLE, DEFAULT_MARKER_SIDE, 'm', "side of the core "
                  "marker's black square", range=(0.001, 1.0), read_only=True),
    ParameterSpec('housing_marker_offset', DOUBLE, 0.0, 'm', 'housing marker centre minus x',
                  range=(-100.0, 100.0), read_only=True),
    ParameterSpec('core_marker_offset', DOUBLE, DEFAULT_CORE_MARKER_OFFSET, 'm', 'core marker '
                  'centre minus (x + xi): keep the markers apart by more than a marker and its '
                  'margins', range=(-100.0, 100.0), read_only=True),
    ParameterSpec('lighting_time', DOUBLE, 0.0, 's', 'from this time on every grey level is '
                  'multiplied by lighting_gain (a lighting step)', range=(0.0, 1e9), read_only=True),
    ParameterSpec('lighting_gain', DOUBLE, 1.0, '', 'the lighting step\'s factor (1: no step)',
                  range=(0.0, 10.0), read_only=True),
    ParameterSpec('occluded_marker', STRING, '', '', 'the marker covered from occlusion_start '
                  "for occlusion_duration ('' = none)", choices=('', *MARKERS), read_only=True),
    ParameterSpec('occlusion_start', DOUBLE, 0.0, 's', 'when the occlusion begins',
                  range=(0.0, 1e9), read_only=True),
    ParameterSpec('occlusion_duration', DOUBLE, 0.0, 's', 'how long the marker stays covered',
                  range=(0.0, 1e9), read_only=True),
    ParameterSpec('blur_samples', INTEGER, DEFAULT_BLUR_SAMPLES, '', 'positions averaged over an '
                  'exposure for the motion blur', range=(1, 1024), read_only=True),
    ParameterSpec('seed', INTEGER, 0, '', "seed of the noise (frame k's noise from (seed, k))",
                  range=(0, 2**31 - 1), read_only=True),
    ParameterSpec('frame_id', STRING, 'camera', '', 'frame_id of the image headers',
                  read_only=True),
))


def camera_simulation(values: Mapping[str, Any]) -> CameraSimulation:
    """The CameraSimulation of these parameter values (ValueError naming what is wrong)."""
    if values['exposure'] > 1.0 / values['fps']:
        raise ValueError(f"parameter exposure = {values['exposure']!r}: must be at most 1 / fps = "
                         f"{1.0 / values['fps']:.6g} s")
    layout = MarkerLayout(values['dictionary'], values['housing_id'], values['core_id'],
                          values['housing_marker_side'], values['core_marker_side'])
    view = CameraView(width=values['width'], height=values['height'],
                      metres_per_pixel=values['metres_per_pixel'],
                      rail_origin=(values['rail_origin_x'], values['rail_origin_y']),
                      rail_angle=values['rail_angle'])
    lighting = ((LightingStep(values['lighting_time'], values['lighting_gain']),)
                if values['lighting_gain'] != 1.0 else ())
    occlusions: tuple[Occlusion, ...] = ()
    if values['occluded_marker'] and values['occlusion_duration'] > 0.0:
        start = values['occlusion_start']
        occlusions = (Occlusion(values['occluded_marker'], start, start + values['occlusion_duration']),)
    return CameraSimulation(layout, view, fps=values['fps'], exposure=values['exposure'],
                            noise=values['noise'], lighting=lighting, occlusions=occlusions,
                            seed=values['seed'], blur_samples=values['blur_samples'],
                            housing_offset=values['housing_marker_offset'],
                            core_offset=values['core_marker_offset'])
