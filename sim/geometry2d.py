"""Small planar helpers for the world builder: polyline offset and resampling, oriented rectangles."""

from __future__ import annotations

import numpy as np


def polyline_length(poly: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(poly, axis=0), axis=1)))


def offset_polyline(poly: np.ndarray, d: float) -> np.ndarray:
    """Offset a polyline [N, 2] by ``d`` metres to its left (negative = right), mitred joints."""
    seg = np.diff(poly, axis=0)
    seg_len = np.linalg.norm(seg, axis=1, keepdims=True)
    seg = seg / np.maximum(seg_len, 1e-9)
    nrm = np.column_stack([-seg[:, 1], seg[:, 0]])
    vn = np.vstack([nrm[:1], nrm[:-1] + nrm[1:], nrm[-1:]])
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-9)
    # Mitre length 1/cos(half angle), capped.
    cosang = np.ones(len(poly))
    cosang[1:-1] = np.clip(np.sum(vn[1:-1] * nrm[:-1], axis=1), 0.5, 1.0)
    return poly + vn * (d / cosang)[:, None]


def offset_polygon(poly: np.ndarray, d: float) -> np.ndarray:
    """Offset a closed counter-clockwise polygon [N, 2] by ``d`` metres inwards (negative = outwards)."""
    closed = np.vstack([poly[-1:], poly, poly[:1]])
    return offset_polyline(closed, d)[1:-1]


def resample(poly: np.ndarray, step: float, start: float = 0.0, end: float | None = None):
    """Points, unit tangents and arc lengths every ``step`` metres along a polyline."""
    seg = np.diff(poly, axis=0)
    lens = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(lens)])
    total = cum[-1]
    end = total if end is None else min(end, total)
    if end <= start or total <= 0:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
    s = np.arange(start, end + 1e-9, step)
    idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    t = (s - cum[idx]) / np.maximum(lens[idx], 1e-9)
    pts = poly[idx] + seg[idx] * t[:, None]
    tan = seg[idx] / np.maximum(lens[idx], 1e-9)[:, None]
    return pts, tan, s


def point_at(poly: np.ndarray, s: float):
    """Point and unit tangent at arc length ``s`` (clamped); the same point as ``resample`` gives at ``s``."""
    seg = np.diff(poly, axis=0)
    lens = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(lens)])
    s = min(max(s, 0.0), cum[-1])
    i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
    tan = seg[i] / max(lens[i], 1e-9)
    return poly[i] + seg[i] * ((s - cum[i]) / max(lens[i], 1e-9)), tan


def oriented_rect(centre, tangent, length: float, width: float) -> np.ndarray:
    """Corners [4, 2] counter-clockwise of a rectangle with its length along ``tangent``."""
    t = np.asarray(tangent, dtype=float)
    t = t / max(np.linalg.norm(t), 1e-9)
    n = np.array([-t[1], t[0]])
    c = np.asarray(centre, dtype=float)
    hl, hw = 0.5 * length, 0.5 * width
    return np.array([c - t * hl - n * hw, c + t * hl - n * hw, c + t * hl + n * hw, c - t * hl + n * hw])
