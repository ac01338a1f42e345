"""Materials to colour (sim.materials): seasons tint vegetation only, noise is periodic where it says so,
the chunked colouring equals the whole and its downsampling, shadows darken."""

import cv2
import numpy as np

from sim.materials import (
    COARSE_STEP,
    N_MATS,
    VEGETATION,
    Mat,
    colorize,
    grain_amplitudes,
    palette,
    periodic_noise,
    smooth_noise,
    upsample_rows,
)


def test_a_season_tints_vegetation_and_nothing_else():
    summer, winter = palette("summer"), palette("winter")
    assert summer.shape == (N_MATS, 3) and summer.dtype == np.float32
    for m in range(N_MATS):
        assert (m in VEGETATION) == (not np.array_equal(summer[m], winter[m])), Mat(m).name


def test_periodic_noise_wraps_and_smooth_noise_has_the_shape_asked():
    n = periodic_noise(np.random.default_rng(0), size=256)
    assert n.shape == (256, 256) and abs(float(n.mean())) < 0.1 and 0.5 < float(n.std()) < 1.5
    # The low octaves continue across the edge: the step across it is no larger than one inside.
    low = cv2.GaussianBlur(np.pad(n, 16, mode="wrap"), (0, 0), 4.0)[16:-16, 16:-16]
    across = np.abs(low[:, 0] - low[:, -1]).mean()
    inside = np.abs(low[:, 128] - low[:, 127]).mean()
    assert across < 3 * inside
    s = smooth_noise(np.random.default_rng(1), (50, 70), 10.0)
    assert s.shape == (50, 70) and s.dtype == np.float32


def test_upsampled_rows_equal_the_rows_of_the_whole_upsampling():
    coarse = np.random.default_rng(2).standard_normal((12, 10)).astype(np.float32)
    whole = cv2.resize(coarse, (10 * COARSE_STEP, 12 * COARSE_STEP), interpolation=cv2.INTER_LINEAR)
    for r0, r1 in ((0, 5), (17, 40), (60, 96)):
        assert np.allclose(upsample_rows(coarse, COARSE_STEP, r0, r1, 70), whole[r0:r1, :70], atol=1e-5)


def test_colouring_in_chunks_equals_the_whole_and_shadows_darken():
    rng = np.random.default_rng(3)
    mats = rng.integers(0, N_MATS, (64, 48)).astype(np.uint8)
    pal, grain = palette("summer"), grain_amplitudes()
    fine = periodic_noise(rng, size=32)
    coarse = smooth_noise(rng, (64 // COARSE_STEP + 2, 48 // COARSE_STEP + 2), 2.0)
    whole = colorize(mats, pal, grain, fine, coarse)
    assert whole.shape == (64, 48, 3) and whole.dtype == np.uint8
    assert np.array_equal(colorize(mats, pal, grain, fine, coarse, chunk=10), whole)
    half = colorize(mats, pal, grain, fine, coarse, out_scale=0.5, chunk=16)
    assert half.shape == (32, 24, 3)
    assert np.array_equal(half, cv2.resize(whole, (24, 32), interpolation=cv2.INTER_AREA))
    shade = np.full((64, 48), 128, np.uint8)
    dark = colorize(mats, pal, grain, fine, coarse, shade=shade)
    assert np.all(dark <= whole) and dark.mean() < 0.6 * whole.mean()
    # No grain: a material's colour is its palette colour.
    flat = colorize(mats, pal, np.zeros_like(grain), fine, coarse)
    assert np.array_equal(flat, np.clip(pal[mats], 0, 255).astype(np.uint8))
