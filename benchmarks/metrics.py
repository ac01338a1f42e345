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


def drift_reduction(odometry_m: float, localizer_m: float) -> float:
    """An error of odometry alone over the same error with the localizer (> 1: the localizer helps); the
    denominator floored at 1 mm."""
    return float(odometry_m / max(localizer_m, 1e-3))


RPE_SEGMENT_M = 100.0


def ape(truth_xy, est_xy) -> dict:
    """Absolute position error over a route: the norms of estimate minus truth [m] per step (no alignment:
    both tracks start at the known start pose): {rmse, mean, median, max}."""
    e = np.linalg.norm(np.asarray(est_xy, float) - np.asarray(truth_xy, float), axis=-1)
    if e.size == 0:
        return {k: float("nan") for k in ("rmse", "mean", "median", "max")}
    return {"rmse": float(np.sqrt(np.mean(e ** 2))), "mean": float(e.mean()), "median": float(np.median(e)),
            "max": float(e.max())}


def segment_pairs(truth_xy, segment_m: float = RPE_SEGMENT_M) -> np.ndarray:
    """Consecutive index pairs [P, 2] (i, j) along the truth's path, each the first pose at which
    ``segment_m`` or more of path lies after the previous one (evo's RPE pairs by path, ``all_pairs`` off)."""
    xy = np.asarray(truth_xy, float)
    steps = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    ids, run = [0], 0.0
    for k, d in enumerate(steps, start=1):
        run += float(d)
        if run >= segment_m:
            ids.append(k)
            run = 0.0
    return np.array(list(zip(ids, ids[1:])), int).reshape(-1, 2)


def rpe(truth, est, segment_m: float = RPE_SEGMENT_M) -> dict:
    """Relative pose error over consecutive segments of about ``segment_m`` of the truth's path; ``truth``,
    ``est`` [N, 3] (x, y [m], yaw [rad]). Per pair (i, j): E = (T_gt,i^-1 T_gt,j)^-1 (T_est,i^-1 T_est,j);
    translation |t(E)| [m] and rotation |angle(E)| [deg]. Returns their RMSE and mean, the pair count and
    the KITTI-style drift rates: t_rel [%] (translation error over segment length) and r_rel [deg / 100 m]."""
    truth, est = np.asarray(truth, float), np.asarray(est, float)
    pairs = segment_pairs(truth[:, :2], segment_m)
    if len(pairs) == 0:
        nan = float("nan")
        return {"segment_m": segment_m, "pairs": 0, "translation_rmse_m": nan, "translation_mean_m": nan,
                "rotation_rmse_deg": nan, "rotation_mean_deg": nan, "t_rel_pct": nan, "r_rel_deg_per_100m": nan}
    i, j = pairs[:, 0], pairs[:, 1]

    def relative(T):  # (R(-yaw_i) (p_j - p_i), yaw_j - yaw_i)
        d = T[j, :2] - T[i, :2]
        c, s = np.cos(T[i, 2]), np.sin(T[i, 2])
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], 1), T[j, 2] - T[i, 2]

    (dg, ag), (de, ae) = relative(truth), relative(est)
    c, s = np.cos(ag), np.sin(ag)  # E = G^-1 H: translation R(-ag) (de - dg), rotation ae - ag
    diff = de - dg
    t_err = np.hypot(c * diff[:, 0] + s * diff[:, 1], -s * diff[:, 0] + c * diff[:, 1])
    r_err = np.abs(np.degrees(np.asarray([float(np.angle(np.exp(1j * a))) for a in ae - ag])))
    seg = np.array([np.linalg.norm(np.diff(truth[a:b + 1, :2], axis=0), axis=1).sum() for a, b in pairs])
    return {"segment_m": segment_m, "pairs": int(len(pairs)),
            "translation_rmse_m": float(np.sqrt(np.mean(t_err ** 2))), "translation_mean_m": float(t_err.mean()),
            "rotation_rmse_deg": float(np.sqrt(np.mean(r_err ** 2))), "rotation_mean_deg": float(r_err.mean()),
            "t_rel_pct": float(100.0 * np.mean(t_err / seg)), "r_rel_deg_per_100m": float(100.0 * np.mean(r_err / seg))}


def trajectory_block(truth, est) -> dict:
    """APE and RPE of one track against the truth (both [N, 3] x, y, yaw)."""
    truth, est = np.asarray(truth, float).reshape(-1, 3), np.asarray(est, float).reshape(-1, 3)
    return {"ape_m": ape(truth[:, :2], est[:, :2]), "rpe": rpe(truth, est)}
