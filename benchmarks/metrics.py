"""Error statistics of runs and of single-query evaluations."""

from __future__ import annotations

import numpy as np


def stats(abs_errors) -> dict:
    """S = {mean, median, p95, max, final} of absolute errors (an empty series gives NaNs)."""
    a = np.abs(np.asarray(abs_errors, dtype=float))
    if a.size == 0:
        return {k: float("nan") for k in ("mean", "median", "p95", "max", "final")}
    return {"mean": float(a.mean()), "median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
            "max": float(a.max()), "final": float(a[-1])}


def error_block(lon, lat, head) -> dict:
    """The contract's error block from per-step longitudinal, lateral [m] and heading [deg] errors."""
    lon, lat = np.asarray(lon, float), np.asarray(lat, float)
    return {"lateral_m": stats(lat), "longitudinal_m": stats(lon), "heading_deg": stats(head),
            "position_m": stats(np.hypot(lon, lat))}


def drift_reduction(odometry_final_m: float, localizer_final_m: float) -> float:
    """Final position error of odometry alone over that with the localizer (> 1: the localizer helps)."""
    return float(odometry_final_m / max(localizer_final_m, 1e-3))
