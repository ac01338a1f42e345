"""OpenCV drawing in world coordinates, with OpenCV's polygon fill corrected to pixel-centre coverage.

cv2.fillPoly fills every pixel whose centre lies within half a pixel of the polygon (it rounds the
vertices and fills inclusively), so a polygon comes out about one pixel too large. Polygons are
inset by half a pixel before drawing, which makes the filled pixels those whose centres lie inside:
exactly for edges along the pixel axes, and to within about half a pixel of a slanted edge or a sharp
corner (the inset is perpendicular to an edge, OpenCV's half pixel along the scan line).
"""

from __future__ import annotations

import cv2
import numpy as np

from sim.geometry2d import offset_polygon

SHIFT = 4  # fixed-point bits for sub-pixel vertices


def px(A: np.ndarray, xy) -> np.ndarray:
    """World xy [N, 2] -> fixed-point pixel coordinates for OpenCV, given a 2x3 affine A (uv = A xy1)."""
    uv = np.asarray(xy, float) @ A[:, :2].T + A[:, 2]
    return np.round(uv * (1 << SHIFT)).astype(np.int32)


def _ccw(poly: np.ndarray) -> np.ndarray:
    area2 = np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    return poly if area2 >= 0 else poly[::-1]


def fill_polygon(img: np.ndarray, A: np.ndarray, poly, value, m_per_px: float, convex: bool = False,
                 line_type: int = cv2.LINE_8) -> None:
    """Fill a world polygon [N, 2] so that the pixels with centres inside it change (see the module doc)."""
    poly = _ccw(np.asarray(poly, float))
    inset = offset_polygon(poly, 0.5 * m_per_px)
    p = px(A, inset)
    if convex:
        cv2.fillConvexPoly(img, p, value, line_type, SHIFT)
    else:
        cv2.fillPoly(img, [p], value, line_type, SHIFT)
