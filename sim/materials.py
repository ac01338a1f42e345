"""Ground materials, their colours per season, and procedural noise for high-frequency texture.

The world builder paints material ids into a raster; :func:`colorize` turns ids into RGB with
per-material low-frequency variation and fine grain, for one capture's palette and shading.
"""

from __future__ import annotations

import enum

import cv2
import numpy as np
from numba import njit, prange


class Mat(enum.IntEnum):
    SOIL = 0
    GRASS = 1
    ASPHALT = 2
    PATCH = 3  # repaired asphalt
    CRACK = 4
    SIDEWALK = 5
    KERB = 6
    WHITE = 7  # road paint
    YELLOW = 8
    PARKING = 9  # lot surface
    GRAVEL = 10
    FOUNDATION = 11  # under buildings (seen only where a roof is missing)
    DRY_GRASS = 12


N_MATS = len(Mat)
COARSE_STEP = 8  # coarse noise is stored at 1/8 of the material raster's resolution
VEGETATION = (Mat.GRASS, Mat.DRY_GRASS)

# sRGB base colours (0..255) and grain amplitudes (fine, coarse) per material.
_BASE = {
    Mat.SOIL: (120, 100, 78), Mat.GRASS: (86, 108, 60), Mat.ASPHALT: (72, 72, 74), Mat.PATCH: (52, 52, 55),
    Mat.CRACK: (30, 30, 32), Mat.SIDEWALK: (158, 154, 146), Mat.KERB: (186, 184, 178),
    Mat.WHITE: (225, 225, 220), Mat.YELLOW: (214, 176, 60), Mat.PARKING: (88, 87, 86),
    Mat.GRAVEL: (140, 130, 115), Mat.FOUNDATION: (110, 108, 104), Mat.DRY_GRASS: (130, 128, 70),
}
_GRAIN = {
    Mat.SOIL: (0.16, 0.25), Mat.GRASS: (0.22, 0.25), Mat.ASPHALT: (0.14, 0.12), Mat.PATCH: (0.10, 0.08),
    Mat.CRACK: (0.05, 0.05), Mat.SIDEWALK: (0.08, 0.10), Mat.KERB: (0.05, 0.05), Mat.WHITE: (0.06, 0.08),
    Mat.YELLOW: (0.06, 0.08), Mat.PARKING: (0.12, 0.10), Mat.GRAVEL: (0.25, 0.15), Mat.FOUNDATION: (0.05, 0.05),
    Mat.DRY_GRASS: (0.2, 0.25),
}
# Vegetation tint per season (multiplies the base colour).
SEASON_TINT = {
    "summer": (1.0, 1.0, 1.0), "spring": (1.02, 1.06, 0.96), "autumn": (1.35, 0.95, 0.75),
    "winter": (1.25, 1.0, 1.05),
}
CANOPY_COLOUR = {
    "summer": (58, 92, 44), "spring": (80, 124, 56), "autumn": (150, 104, 48), "winter": (104, 92, 78),
}
CAR_COLOURS = np.array([(200, 200, 204), (30, 30, 34), (150, 150, 156), (160, 30, 28), (40, 60, 120),
                        (235, 235, 235), (90, 90, 96), (30, 70, 50), (180, 150, 90)], dtype=np.float32)


def palette(season: str) -> np.ndarray:
    """[N_MATS, 3] float32 colours for a season."""
    pal = np.array([_BASE[Mat(i)] for i in range(N_MATS)], dtype=np.float32)
    tint = np.array(SEASON_TINT[season], dtype=np.float32)
    for m in VEGETATION:
        pal[m] = np.clip(pal[m] * tint, 0, 255)
    return pal


def grain_amplitudes() -> np.ndarray:
    return np.array([_GRAIN[Mat(i)] for i in range(N_MATS)], dtype=np.float32)


def periodic_noise(rng: np.random.Generator, size: int = 1024, octaves: int = 4) -> np.ndarray:
    """Zero-mean, unit-ish fractal noise tile [size, size] float32, periodic in both axes."""
    out = np.zeros((size, size), np.float32)
    amp, total = 1.0, 0.0
    cells = 8
    for _ in range(octaves):
        coarse = rng.standard_normal((cells, cells)).astype(np.float32)
        # Periodic upsampling: wrap a border, resize, crop.
        pad = np.pad(coarse, 2, mode="wrap")
        scale = size / cells
        up = cv2.resize(pad, (int((cells + 4) * scale), int((cells + 4) * scale)), interpolation=cv2.INTER_CUBIC)
        off = int(2 * scale)
        out += amp * up[off:off + size, off:off + size]
        total += amp * amp
        amp *= 0.6
        cells *= 4
        if cells > size:
            break
    white = rng.standard_normal((size, size)).astype(np.float32)
    out = out / np.sqrt(total) * 0.7 + white * 0.5
    return out


def smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cell_px: float) -> np.ndarray:
    """Non-periodic smooth noise [H, W] float32 with feature size ``cell_px``, roughly N(0, 1)."""
    h, w = shape
    ch, cw = max(2, int(h / cell_px) + 3), max(2, int(w / cell_px) + 3)
    coarse = rng.standard_normal((ch, cw)).astype(np.float32)
    up = cv2.resize(coarse, (int(cw * cell_px), int(ch * cell_px)), interpolation=cv2.INTER_CUBIC)
    return up[:h, :w] / 0.8


def upsample_rows(coarse: np.ndarray, step: int, r0: int, r1: int, w: int) -> np.ndarray:
    """Rows r0:r1 (width w) of ``coarse`` bilinearly upsampled by ``step``, without the full array: the rows of
    the whole upsampling (the coarse row above the first one is included, which its first rows interpolate from)."""
    cr0, cr1 = max(0, r0 // step - 1), min(coarse.shape[0], (r1 + step - 1) // step + 1)
    sub = cv2.resize(coarse[cr0:cr1], (coarse.shape[1] * step, (cr1 - cr0) * step), interpolation=cv2.INTER_LINEAR)
    return sub[r0 - cr0 * step:r1 - cr0 * step, :w]


@njit(cache=True, parallel=True)
def _colorize_rows(mats, r0, r1, pal, grain, fine, coarse, step, shade, use_shade, out):
    """out[0:r1-r0] = colour of material rows r0:r1 (see :func:`colorize`)."""
    th, tw = fine.shape
    ch, cw = coarse.shape
    w = mats.shape[1]
    inv = 1.0 / step
    for rr in prange(r1 - r0):
        r = r0 + rr
        fr = r % th
        cy = (r + 0.5) * inv - 0.5
        y0 = min(max(int(np.floor(cy)), 0), ch - 2)
        wy = min(max(cy - y0, 0.0), 1.0)
        for c in range(w):
            m = mats[r, c]
            cx = (c + 0.5) * inv - 0.5
            x0 = min(max(int(np.floor(cx)), 0), cw - 2)
            wx = min(max(cx - x0, 0.0), 1.0)
            co = (coarse[y0, x0] * (1 - wx) + coarse[y0, x0 + 1] * wx) * (1 - wy) + \
                 (coarse[y0 + 1, x0] * (1 - wx) + coarse[y0 + 1, x0 + 1] * wx) * wy
            f = 1.0 + grain[m, 0] * fine[fr, c % tw] * 0.5 + grain[m, 1] * co * 0.5
            if use_shade:
                f *= shade[r, c] * (1.0 / 255.0)
            for k in range(3):
                v = pal[m, k] * f
                out[rr, c, k] = 0 if v < 0 else (255 if v > 255 else np.uint8(v))


def colorize(mats: np.ndarray, pal: np.ndarray, grain: np.ndarray, fine: np.ndarray, coarse: np.ndarray,
             shade: np.ndarray | None = None, out_scale: float = 1.0, chunk: int = 1024) -> np.ndarray:
    """Material ids [H, W] -> RGB uint8, in row chunks (numba, parallel over rows).

    ``fine`` is a periodic tile of noise (fine grain); ``coarse`` a smooth noise field at
    1/COARSE_STEP of the raster's resolution (wear, patchiness; not periodic); ``shade`` an optional
    uint8 [H, W] factor (255 = lit) for cast shadows. ``out_scale`` < 1 downsamples each chunk
    (INTER_AREA; 0.5 halves exactly when H and W are even).
    """
    h, w = mats.shape
    oh, ow = int(round(h * out_scale)), int(round(w * out_scale))
    out = np.empty((oh, ow, 3), np.uint8)
    buf = np.empty((min(chunk, h), w, 3), np.uint8)
    dummy = np.zeros((1, 1), np.uint8)
    for r0 in range(0, h, chunk):
        r1 = min(h, r0 + chunk)
        _colorize_rows(mats, r0, r1, pal.astype(np.float32), grain.astype(np.float32), fine, coarse,
                       COARSE_STEP, shade if shade is not None else dummy, shade is not None, buf)
        rgb = buf[:r1 - r0]
        o0, o1 = int(round(r0 * out_scale)), int(round(r1 * out_scale))
        out[o0:o1] = rgb if out_scale == 1.0 else cv2.resize(rgb, (ow, o1 - o0), interpolation=cv2.INTER_AREA)
    return out
