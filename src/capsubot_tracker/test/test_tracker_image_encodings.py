"""sensor_msgs/Image encodings to grayscale, against OpenCV's own conversions."""
from __future__ import annotations

import array

import cv2
import numpy as np
import pytest

from capsubot_tracker.image_encodings import SUPPORTED_ENCODINGS, UnsupportedEncodingError, image_to_gray

WIDTH, HEIGHT, PADDING = 6, 4, 5  # bytes of padding at the end of every row


@pytest.fixture
def colour():
    return np.random.default_rng(0).integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8)


def message(pixels: np.ndarray) -> tuple[bytes, int]:
    """The image's bytes with padded rows, as a camera driver may publish them, and the step."""
    rows = pixels.reshape(HEIGHT, -1)
    padded = np.concatenate([rows, np.full((HEIGHT, PADDING), 0xEE, np.uint8)], axis=1)
    return padded.tobytes(), padded.shape[1]


def test_mono8_is_a_view_of_the_rows(colour):
    gray = colour[:, :, 0]
    data, step = message(gray)
    result = image_to_gray(bytearray(data), 'mono8', WIDTH, HEIGHT, step)
    np.testing.assert_array_equal(result, gray)
    np.testing.assert_array_equal(image_to_gray(array.array('B', data), '8UC1', WIDTH, HEIGHT, step), gray)


@pytest.mark.parametrize('encoding, code, channels', [
    ('bgr8', cv2.COLOR_BGR2GRAY, 3), ('rgb8', cv2.COLOR_RGB2GRAY, 3),
    ('bgra8', cv2.COLOR_BGRA2GRAY, 4), ('rgba8', cv2.COLOR_RGBA2GRAY, 4),
])
def test_colour_encodings_give_luma(colour, encoding, code, channels):
    pixels = colour if channels == 3 else np.dstack([colour, np.full((HEIGHT, WIDTH), 200, np.uint8)])
    data, step = message(pixels)
    np.testing.assert_array_equal(image_to_gray(data, encoding, WIDTH, HEIGHT, step), cv2.cvtColor(pixels, code))


@pytest.mark.parametrize('encoding, order', [('yuv422', 'UYVY'), ('uyvy', 'UYVY'),
                                             ('yuv422_yuy2', 'YUYV'), ('yuyv', 'YUYV')])
def test_yuv422_gives_its_luma_bytes(colour, encoding, order):
    luma = colour[:, :, 0]
    chroma = colour[:, :, 1]
    pairs = np.stack([chroma, luma], axis=2) if order == 'UYVY' else np.stack([luma, chroma], axis=2)
    data, step = message(pairs)
    result = image_to_gray(memoryview(data), encoding, WIDTH, HEIGHT, step)
    np.testing.assert_array_equal(result, luma)
    code = cv2.COLOR_YUV2GRAY_UYVY if order == 'UYVY' else cv2.COLOR_YUV2GRAY_YUY2
    np.testing.assert_array_equal(result, cv2.cvtColor(pairs, code))


@pytest.mark.parametrize('big_endian', [False, True])
def test_mono16_is_scaled_to_8_bits(big_endian):
    words = np.arange(WIDTH * HEIGHT, dtype=np.uint16).reshape(HEIGHT, WIDTH) * 2731
    raw = words.astype('>u2' if big_endian else '<u2').view(np.uint8)
    data, step = message(raw)
    result = image_to_gray(data, 'mono16', WIDTH, HEIGHT, step, is_bigendian=big_endian)
    np.testing.assert_array_equal(result, (words >> 8).astype(np.uint8))


def test_nv21_gives_its_luma_plane(colour):
    luma = colour[:, :, 0]
    plane = np.concatenate([luma, np.full((HEIGHT // 2, WIDTH), 128, np.uint8)])
    np.testing.assert_array_equal(image_to_gray(plane.tobytes(), 'nv21', WIDTH, HEIGHT, WIDTH), luma)


def test_an_unknown_encoding_names_it_and_the_supported_ones():
    with pytest.raises(UnsupportedEncodingError) as error:
        image_to_gray(bytes(64), 'bayer_rggb8', 4, 4, 4)
    text = str(error.value)
    assert "image encoding 'bayer_rggb8' is not supported; supported: mono8" in text
    assert all(encoding in text for encoding in SUPPORTED_ENCODINGS)


@pytest.mark.parametrize('data, width, step, message_part', [
    (bytes(10), 4, 4, 'needs 16 B, the data has 10'),
    (bytes(64), 4, 3, 'step 3 B is less than width 4 px x 1 B'),
    (bytes(64), 0, 4, 'image size must be positive'),
])
def test_a_short_or_inconsistent_image_is_refused(data, width, step, message_part):
    with pytest.raises(ValueError, match=message_part):
        image_to_gray(data, 'mono8', width, 4, step)
