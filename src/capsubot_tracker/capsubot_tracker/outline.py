"""A marker's outline from its edges: sub-pixel corners, centre and side without ArUco's bias.

ArUco's corners are L-corners, which sub-pixel refinement pulls about
0.1-0.2 px inwards (a 100 px marker measures 99.8 px: a 0.2 % scale error)
and locks towards pixel boundaries (centres up to 0.1 px off on sharp
frames). `edge_points` instead finds points on the outer edges of the
black border where the profile across an edge steps from black to white,
by integrating the normalised profile: exact for a step under any
symmetric blur, motion blur included. `outline_from_edges` fits a line to
each edge and intersects them. Both take one marker or a stack of them.
"""
from __future__ import annotations

import cv2
import numpy as np

#: Edge profiles per marker edge, and where along the edge they lie (fractions of its length).
EDGE_PROFILES = 12
EDGE_SPAN = (0.2, 0.8)
_EDGE_FRACTIONS = np.linspace(*EDGE_SPAN, EDGE_PROFILES)
#: Corner k's successor and predecessor around a quadrilateral.
_NEXT = [1, 2, 3, 0]
_PREVIOUS = [3, 0, 1, 2]
#: A profile reaches this far on each side of the edge (cells of the marker grid), in
#: PROFILE_SAMPLES samples; the black and white levels are the means of its first and last
#: PROFILE_END_SAMPLES.
PROFILE_HALF_LENGTH = 0.45
PROFILE_SAMPLES = 37
PROFILE_END_SAMPLES = 6
_PROFILE_OFFSETS = np.linspace(-PROFILE_HALF_LENGTH, PROFILE_HALF_LENGTH, PROFILE_SAMPLES)
_TRAPEZOID_WEIGHTS = np.concatenate(([0.5], np.ones(PROFILE_SAMPLES - 2), [0.5]))
#: Black and white levels must differ by this many grey levels for a usable profile.
MIN_EDGE_CONTRAST = 20.0


def quadrilateral_centre(corners: np.ndarray) -> np.ndarray:
    """Intersection of the diagonals 0-2 and 1-3 of a (4, 2) quadrilateral."""
    (x0, y0), (x1, y1), (x2, y2), (x3, y3) = corners.tolist()
    ax, ay, bx, by = x2 - x0, y2 - y0, x3 - x1, y3 - y1
    denominator = ax * by - ay * bx
    if abs(denominator) < 1e-12:
        return corners.mean(axis=0)
    along = ((x1 - x0) * by - (y1 - y0) * bx) / denominator
    return np.array([x0 + along * ax, y0 + along * ay])


def quadrilateral_side(corners: np.ndarray) -> float:
    """Mean edge length of a (4, 2) quadrilateral."""
    edges = corners[_NEXT] - corners
    return float(np.sqrt((edges * edges).sum(axis=1)).mean())


def edge_points(gray: np.ndarray, corners: np.ndarray, cells: int) -> np.ndarray:
    """Points (..., 4, EDGE_PROFILES, 2) on the outer edges of markers' black borders (px),
    for corners (..., 4, 2) of one marker or several.

    cells: cells across the marker (its bits + 2 border cells). Each profile
    crosses an edge at right angles, from half a border cell inside (black)
    to half a quiet-zone cell outside (white), sampled bilinearly; the edge
    lies where the normalised profile's integral puts the step. NaN where
    the black and white ends differ by less than MIN_EDGE_CONTRAST or the
    profile leaves the image.
    """
    quads = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)
    along = quads[:, _NEXT] - quads
    lengths = np.sqrt((along * along).sum(axis=2))
    cells_px = lengths.mean(axis=1) / cells
    normals = np.stack([along[..., 1], -along[..., 0]], axis=-1) / lengths[..., None]
    # Corners clockwise in the image (ArUco's order): (t_y, -t_x) points outwards; else flip.
    first, second = along[:, 0], quads[:, 2] - quads[:, 0]
    clockwise = first[:, 0] * second[:, 1] - first[:, 1] * second[:, 0] >= 0
    normals *= np.where(clockwise, 1.0, -1.0)[:, None, None]
    offsets = cells_px[:, None] * _PROFILE_OFFSETS  # (M, K): inside (-) to outside (+)
    bases = quads[:, :, None, :] + _EDGE_FRACTIONS[None, None, :, None] * along[:, :, None, :]  # (M, 4, P, 2)
    samples = bases[:, :, :, None, :] + offsets[:, None, None, :, None] * normals[:, :, None, None, :]
    reach = float(cells_px.max()) * PROFILE_HALF_LENGTH + 2.0
    height, width = gray.shape
    low = np.maximum(quads.reshape(-1, 2).min(axis=0) - reach, 0).astype(int)
    high = np.minimum(quads.reshape(-1, 2).max(axis=0) + reach, (width, height)).astype(int)
    patch = gray[low[1]:high[1], low[0]:high[0]].astype(np.float32)
    maps = (samples.reshape(-1, PROFILE_SAMPLES, 2) - low).astype(np.float32)
    profiles = cv2.remap(patch, maps, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    black = profiles[:, :PROFILE_END_SAMPLES].mean(axis=1)
    white = profiles[:, -PROFILE_END_SAMPLES:].mean(axis=1)
    contrast = white - black
    flat = samples.reshape(-1, PROFILE_SAMPLES, 2)
    inside = ((flat >= 0.0) & (flat <= (width - 1, height - 1))).all(axis=(1, 2))
    usable = (contrast >= MIN_EDGE_CONTRAST) & inside
    normalised = np.clip((profiles - black[:, None]) / np.where(usable, contrast, 1.0)[:, None], 0.0, 1.0)
    # The trapezoid integral of the normalised profile is the length of its white part.
    markers = len(quads)
    white_length = (normalised @ _TRAPEZOID_WEIGHTS).reshape(markers, -1) * (offsets[:, 1:2] - offsets[:, :1])
    step = np.where(usable.reshape(markers, -1), offsets[:, -1:] - white_length, np.nan)
    points = bases + step.reshape(markers, 4, EDGE_PROFILES, 1) * normals[:, :, None, :]
    return points.reshape(*np.shape(corners)[:-2], 4, EDGE_PROFILES, 2)


def outline_from_edges(points: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """The (..., 4, 2) corners where lines fitted to the points on each edge (..., 4, N, 2;
    NaN where unusable) meet, the edges ordered as `corners` (..., 4, 2) run; NaN for a
    marker with an edge of fewer than half its points. Each line is a least-squares fit of
    the points' offset from the corners' edge against their position along it."""
    quads = np.asarray(corners, dtype=np.float64).reshape(-1, 4, 2)
    edges = np.asarray(points, dtype=np.float64).reshape(len(quads), 4, -1, 2)
    usable = np.logical_and.reduce(np.isfinite(edges), axis=3)
    count = usable.sum(axis=2)
    along = quads[:, _NEXT] - quads
    tangents = along / np.sqrt((along * along).sum(axis=2))[..., None]
    normals = np.stack([tangents[..., 1], -tangents[..., 0]], axis=-1)
    relative = np.where(usable[..., None], edges - quads[:, :, None, :], 0.0)
    u = np.einsum('mkpi,mki->mkp', relative, tangents)
    o = np.einsum('mkpi,mki->mkp', relative, normals)
    su, so = u.sum(axis=2), o.sum(axis=2)
    suu, suo = (u * u).sum(axis=2), (u * o).sum(axis=2)
    enough = count >= edges.shape[2] / 2
    safe_count = np.where(enough, count, 1)
    slope = (safe_count * suo - su * so) / np.where(enough, safe_count * suu - su * su, 1.0)
    offset = (so - slope * su) / safe_count
    line_points = quads + offset[..., None] * normals        # line k through this point...
    directions = tangents + slope[..., None] * normals       # ... along this direction
    previous_points, previous_directions = line_points[:, _PREVIOUS], directions[:, _PREVIOUS]
    gap = line_points - previous_points
    # Corner k: where edge k-1 (ending there) meets edge k (starting there).
    along_previous = _cross(gap, directions) / _cross(previous_directions, directions)
    outline = previous_points + along_previous[..., None] * previous_directions
    outline[~enough.all(axis=1)] = np.nan
    return outline.reshape(np.shape(corners))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
