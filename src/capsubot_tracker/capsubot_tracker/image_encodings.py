"""sensor_msgs/Image bytes to the grayscale array the detector needs.

`image_to_gray(data, encoding, width, height, step)` takes a message's
fields as they are (data: bytes, bytearray, memoryview or array.array;
step: bytes per row, rows may be padded) and returns a 2-D uint8 array,
a view of the message's buffer where the encoding is already gray (rows
of the first width bytes), a new array otherwise.

Encodings (sensor_msgs/image_encodings.hpp): mono8 and 8UC1; mono16 and
16UC1 (scaled by 1/256 as cv_bridge does; is_bigendian honoured); bgr8,
rgb8, bgra8, rgba8 (ITU-R BT.601 luma); yuv422 = UYVY and its alias uyvy,
yuv422_yuy2 = YUYV and its alias yuyv (their luma bytes, as they are);
nv21 and nv24 (the luma plane).
"""
from __future__ import annotations

from typing import Any

import cv2
import numpy as np

#: encoding -> (bytes per pixel of the first plane, how to get luma).
_ENCODINGS: dict[str, tuple[int, str]] = {
    'mono8': (1, 'gray'), '8UC1': (1, 'gray'),
    'mono16': (2, 'gray16'), '16UC1': (2, 'gray16'),
    'bgr8': (3, 'bgr'), 'rgb8': (3, 'rgb'), 'bgra8': (4, 'bgra'), 'rgba8': (4, 'rgba'),
    'yuv422': (2, 'uyvy'), 'uyvy': (2, 'uyvy'), 'yuv422_yuy2': (2, 'yuyv'), 'yuyv': (2, 'yuyv'),
    'nv21': (1, 'gray'), 'nv24': (1, 'gray'),
}
SUPPORTED_ENCODINGS = tuple(_ENCODINGS)
_COLOUR_CODES = {'bgr': cv2.COLOR_BGR2GRAY, 'rgb': cv2.COLOR_RGB2GRAY,
                 'bgra': cv2.COLOR_BGRA2GRAY, 'rgba': cv2.COLOR_RGBA2GRAY,
                 'uyvy': cv2.COLOR_YUV2GRAY_UYVY, 'yuyv': cv2.COLOR_YUV2GRAY_YUY2}


class UnsupportedEncodingError(ValueError):
    """An image encoding the tracker cannot read; the message names it and the supported ones."""


def image_to_gray(data: Any, encoding: str, width: int, height: int, step: int,
                  is_bigendian: bool = False) -> np.ndarray:
    """The image's luma as a (height, width) uint8 array; see the module docstring."""
    if encoding not in _ENCODINGS:
        raise UnsupportedEncodingError(f'image encoding {encoding!r} is not supported; '
                                       f'supported: {", ".join(SUPPORTED_ENCODINGS)}')
    pixel_bytes, kind = _ENCODINGS[encoding]
    if width <= 0 or height <= 0:
        raise ValueError(f'image size must be positive, got {width}x{height} px')
    if step < width * pixel_bytes:
        raise ValueError(f'{encoding} image step {step} B is less than width {width} px x {pixel_bytes} B')
    buffer = np.frombuffer(data, dtype=np.uint8)
    if buffer.size < step * height:
        raise ValueError(f'{encoding} image of {height} rows x {step} B needs {step * height} B, '
                         f'the data has {buffer.size}')
    rows = buffer[:step * height].reshape(height, step)
    if kind == 'gray':
        return rows[:, :width]
    if kind == 'gray16':
        words = rows[:, :2 * width].view('>u2' if is_bigendian else '<u2')
        return (words >> 8).astype(np.uint8)
    pixels = rows[:, :pixel_bytes * width].reshape(height, width, pixel_bytes)
    return cv2.cvtColor(pixels, _COLOUR_CODES[kind])


#: Encodings gray_to_image writes (a simulated camera's choices).
WRITABLE_ENCODINGS = ('mono8', 'bgr8', 'rgb8', 'yuv422', 'yuyv')


def gray_to_image(gray: np.ndarray, encoding: str) -> tuple[bytes, int]:
    """A grayscale frame (2-D uint8) as a sensor_msgs/Image's data and step (bytes per row)
    in `encoding` (WRITABLE_ENCODINGS): the grey in every colour channel, or as the luma of
    YUV 4:2:2 with neutral chroma (128)."""
    if gray.ndim != 2 or gray.dtype != np.uint8:
        raise ValueError(f'gray_to_image needs a 2-D uint8 image, got {gray.ndim}-D {gray.dtype}')
    if encoding not in WRITABLE_ENCODINGS:
        raise UnsupportedEncodingError(f'cannot write image encoding {encoding!r}; '
                                       f'writable: {", ".join(WRITABLE_ENCODINGS)}')
    height, width = gray.shape
    if encoding == 'mono8':
        return np.ascontiguousarray(gray).tobytes(), width
    if encoding in ('bgr8', 'rgb8'):
        return np.repeat(gray[:, :, np.newaxis], 3, axis=2).tobytes(), 3 * width
    pairs = np.full((height, width, 2), 128, dtype=np.uint8)
    pairs[:, :, 1 if encoding == 'yuv422' else 0] = gray  # UYVY: luma second; YUYV: first
    return pairs.tobytes(), 2 * width
