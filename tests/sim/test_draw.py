"""Drawing in world coordinates (sim.draw): a filled polygon covers exactly the pixels whose centres lie inside."""

import cv2
import numpy as np

from sim.draw import fill_polygon, px


def _centres_inside(poly_px: np.ndarray, shape, near_px: float):
    """(pixels whose centres, at integer coordinates as OpenCV's, lie inside the polygon; those within
    ``near_px`` of its edge)."""
    h, w = shape
    contour = poly_px.astype(np.float32).reshape(-1, 1, 2)
    d = np.array([[cv2.pointPolygonTest(contour, (float(u), float(v)), True) for u in range(w)] for v in range(h)])
    return d > 0, np.abs(d) < near_px


def test_an_axis_aligned_rectangle_fills_the_pixels_whose_centres_are_inside():
    img = np.zeros((6, 8), np.uint8)
    A = np.array([[2.0, 0.0, 0.0], [0.0, 2.0, 0.0]])  # 0.5 m a pixel, u = 2 x, v = 2 y
    rect = [(0.6, 0.6), (1.9, 0.6), (1.9, 1.4), (0.6, 1.4)]
    fill_polygon(img, A, rect, 255, m_per_px=0.5)
    # u from 1.2 to 3.8 px, v from 1.2 to 2.8 px: the centres inside are u 2..3, v 2.
    expect = np.zeros_like(img)
    expect[2:3, 2:4] = 255
    assert np.array_equal(img, expect)
    plain = np.zeros_like(img)
    cv2.fillPoly(plain, [px(A, rect)], 255, cv2.LINE_8, 4)
    assert (plain > 0).sum() > 2  # OpenCV's own fill takes the centres within half a pixel outside too


def test_a_slanted_polygon_fills_its_inside_to_within_half_a_pixel_in_either_winding():
    rng = np.random.default_rng(3)
    A = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    for _ in range(5):
        c = rng.uniform(15, 25, 2)
        ang = np.sort(rng.uniform(0, 2 * np.pi, 6))
        poly = c + np.stack([np.cos(ang), np.sin(ang)], 1) * rng.uniform(6, 12, (6, 1))  # star-shaped, may be concave
        inside, near = _centres_inside(poly, (40, 40), 0.6)
        plain = np.zeros((40, 40), np.uint8)
        cv2.fillPoly(plain, [px(A, poly)], 1, cv2.LINE_8, 4)
        for winding in (poly, poly[::-1]):
            img = np.zeros((40, 40), np.uint8)
            fill_polygon(img, A, winding, 1, m_per_px=1.0)
            assert np.array_equal((img > 0)[~near], inside[~near])  # wrong only within 0.6 px of the edge
            # Nearer the polygon's own pixel count than OpenCV's plain fill.
            assert abs(int(img.sum()) - int(inside.sum())) < abs(int(plain.sum()) - int(inside.sum()))
