"""An episode's outputs: ``summary.json`` (the contract's schema), ``series.csv`` (per-step errors), the
TUM trajectories (for evo), ``errors.png``, ``report.md`` and the table printed at the end of a run.

Every writer reads the episode's typed step records (:class:`sim.loop.StepInfo`) and the summary
:func:`summarise` builds from them; none of them runs the loop.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from benchmarks.metrics import drift_reduction, error_block, trajectory_block
from benchmarks.provenance import SCHEMA_VERSION, write_json
from sim.loop import StepInfo

FLUSH_EVERY_S = 30.0  # a running episode's summary and series are rewritten this often (wall-clock seconds)


def flush_partial(out: Path, summary: dict, rows: list[StepInfo]) -> None:
    """The summary (marked incomplete: the run is still going) and series of a running episode, so that a
    kill that leaves no time to write (SIGKILL, a power cut) loses at most the last ``FLUSH_EVERY_S``."""
    write_json(out / "summary.json", {**summary, "complete": False, "error": "running (a periodic flush)"})
    _series(out / "series.csv", rows)


def summarise(sc, localizer, seed, rows: list[StepInfo], counts, loc_ms, step_ms, status) -> dict:
    est = np.array([r.errors for r in rows], float).reshape(-1, 3)
    odo = np.array([r.odometry_errors for r in rows], float).reshape(-1, 3)
    errors = error_block(est[:, 0], est[:, 1], est[:, 2])
    fe = np.array([r.fix_error for r in rows if r.fix_error is not None], float).reshape(-1, 3)
    near = np.array([bool(r.fix_near_turn) for r in rows if r.fix_error is not None], bool)
    base = error_block(odo[:, 0], odo[:, 1], odo[:, 2])
    final_loc = errors["position_m"]["final"]
    final_odo = base["position_m"]["final"]
    track = lambda key: np.array([(*getattr(r, key).xy, getattr(r, key).yaw_rad) for r in rows], float)  # noqa: E731
    trajectory = {
        "estimate": trajectory_block(track("truth"), track("estimate")),
        "odometry": trajectory_block(track("truth"), track("odometry_only")),
    }
    return {
        "schema_version": SCHEMA_VERSION,
        "scenario": sc.name,
        "localizer": localizer,
        "seed": seed,
        "world": sc.world,
        "distance_m": float(rows[-1].distance_m) if rows else 0.0,
        "duration_s": float(rows[-1].time_s - rows[0].time_s) if rows else 0.0,
        "fixes": {"attempted": counts.attempted, "accepted": counts.accepted, "rejected": counts.rejected},
        "errors": errors,
        "baseline_odometry": base,
        # What the fixes alone were worth (each against the truth at its query; "final" = the last fix).
        **({"single_fix": error_block(fe[:, 0], fe[:, 1], fe[:, 2])} if len(fe) else {}),
        # The same split by where the truth lay: near a turn of the route (localization.turn_within_m of a
        # turning junction) or elsewhere, with how many fixes each has; a part without fixes is left out.
        **{key: {"fixes": int(sel.sum()), **error_block(fe[sel, 0], fe[sel, 1], fe[sel, 2])}
           for key, sel in (("single_fix_near_turns", near), ("single_fix_elsewhere", ~near)) if sel.any()},
        # Over the whole route: APE RMSE of odometry alone / APE RMSE with the localizer; the ratio of the two
        # final-sample errors beside it (it says where the last step happened to land).
        "drift_reduction": drift_reduction(
            trajectory["odometry"]["ape_m"]["rmse"], trajectory["estimate"]["ape_m"]["rmse"]
        )
        if rows
        else None,
        "drift_reduction_final": drift_reduction(final_odo, final_loc) if rows else None,
        "trajectory": trajectory,
        "timing": {
            "localizer_ms_median": float(np.median(loc_ms)) if loc_ms else None,
            "step_ms_median": float(np.median(step_ms)) if step_ms else None,
        },
        "odometry": sc.odometry.preset,
        "fix_every_m": sc.localization.every_m,
        "fusion": sc.localization.fusion,
        "complete": bool(status["complete"]),
        **({"error": status["error"]} if status["error"] else {}),
    }


def _tum(path: Path, rows: list[StepInfo], key: str) -> None:
    """The track ``key`` (truth, estimate or odometry_only) as a TUM trajectory (time x y z qx qy qz qw)."""
    lines = []
    for r in rows:
        pose = getattr(r, key)
        x, y, yaw = float(pose.xy[0]), float(pose.xy[1]), float(pose.yaw_rad)
        lines.append(f"{r.time_s:.3f} {x:.4f} {y:.4f} 0.0 0.0 0.0 {math.sin(yaw / 2):.8f} {math.cos(yaw / 2):.8f}")
    path.write_text("\n".join(lines) + ("\n" if lines else ""))


SERIES = (
    "time_s",
    "distance_m",
    "longitudinal_m",
    "lateral_m",
    "heading_deg",
    "position_m",
    "odometry_longitudinal_m",
    "odometry_lateral_m",
    "odometry_heading_deg",
)


def _series_values(r: StepInfo) -> tuple[float, ...]:
    """One step's values in the order of SERIES."""
    return (r.time_s, r.distance_m, *r.errors, r.position_error_m, *r.odometry_errors)


FIX_SERIES = ("fix_longitudinal_m", "fix_lateral_m", "fix_heading_deg")


def _series(path: Path, rows) -> None:
    """Per-step errors as CSV (signed; metres, degrees), plus the fix outcome, the single fix's own
    errors (on the steps that had a fix), the lane offset and whether the fix's truth lay near a turn (1 / 0)."""
    lines = [",".join(SERIES + ("fix_applied",) + FIX_SERIES + ("lane_offset_m", "fix_near_turn"))]
    for r in rows:
        fix = "" if r.fix_applied is None else str(int(r.fix_applied))
        fe = ",".join(f"{e:.4f}" for e in r.fix_error) if r.fix_error is not None else ",,"
        lane = f"{r.control['lane_offset_m']:.4f}" if r.control else ""
        near = "" if r.fix_error is None or r.fix_near_turn is None else str(int(bool(r.fix_near_turn)))
        lines.append(",".join(f"{v:.4f}" for v in _series_values(r)) + f",{fix},{fe},{lane},{near}")
    tmp = path.with_name(path.name + ".tmp")  # renamed into place: a kill mid-write leaves the last whole file
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)


def write_outputs(out: Path, summary: dict, rows: list[StepInfo], recorder) -> None:
    """summary.json first (small, always), then trajectories, plot, report and the recording."""
    write_json(out / "summary.json", summary)
    _series(out / "series.csv", rows)
    _tum(out / "groundtruth.tum", rows, "truth")
    _tum(out / "estimate.tum", rows, "estimate")
    _tum(out / "odometry.tum", rows, "odometry_only")
    plot_errors(out / "errors.png", rows, summary)
    (out / "report.md").write_text(report(summary))
    if recorder is not None:
        if rows:
            recorder.trajectories(
                np.array([r.truth.xy for r in rows]),
                np.array([r.odometry_only.xy for r in rows]),
                np.array([r.estimate.xy for r in rows]),
            )
        recorder.close()


ERROR_PANELS = (("lateral_m", "lateral [m]"), ("longitudinal_m", "longitudinal [m]"),
                ("heading_deg", "heading [deg]"), ("position_m", "position [m]"))
ERROR_COLUMN = {"longitudinal_m": 0, "lateral_m": 1, "heading_deg": 2, "position_m": 3}


def plot_errors(path: Path, rows: list[StepInfo], summary: dict) -> None:
    """``errors.png``: one panel per error kind over the distance travelled: odometry alone, the single
    fixes before fusion and the estimate, scaled to the localizer; closed control's lane departures shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = np.array([r.distance_m for r in rows]) / 1000.0
    est_all = np.array([(*r.errors, r.position_error_m) for r in rows], float).reshape(-1, 4)
    odo_all = np.array([(*r.odometry_errors, math.hypot(*r.odometry_errors[:2])) for r in rows], float).reshape(-1, 4)
    fixes = [(dd, r.fix_error) for dd, r in zip(d, rows) if r.fix_error is not None]
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    for ax, (key, label) in zip(axes, ERROR_PANELS):
        _error_panel(ax, key, d, odo_all[:, ERROR_COLUMN[key]], est_all[:, ERROR_COLUMN[key]], fixes, summary)
        ax.set_ylabel(label)
    axes[0].legend(loc="upper left", fontsize=8, ncol=3)
    axes[-1].set_xlabel("distance travelled [km]")
    fig.suptitle(
        f"{summary['scenario']} - {summary['localizer']} (seed {summary['seed']}, "
        f"{summary['odometry']} odometry, fix every {summary['fix_every_m']:g} m)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _error_panel(ax, key: str, d, odo, est, fixes, summary: dict) -> None:
    """One panel of :func:`plot_errors`: error ``key`` of odometry alone and of the estimate over the distance
    ``d`` [km], the single fixes' (distance, error) beside them."""
    ax.plot(d, odo, color="tab:orange", lw=1.0, label="odometry only")
    fe = np.zeros(0)
    if fixes:
        fe = np.array([math.hypot(e[0], e[1]) if key == "position_m" else e[ERROR_COLUMN[key]] for _, e in fixes])
        ax.plot([dd for dd, _ in fixes], fe, ".", ms=2, color="tab:gray", label="single fixes (before fusion)")
    ax.plot(d, est, color="tab:purple", lw=1.0, label=summary["localizer"])
    # Scaled to the localizer (the estimate and most single fixes); odometry alone runs off the scale.
    lim = max(float(np.abs(est).max()) if len(est) else 0.0,
              float(np.percentile(np.abs(fe), 98)) if len(fe) else 0.0, 0.5) * 1.15
    odo_max = float(np.nanmax(np.abs(odo))) if len(odo) else 0.0
    ax.set_ylim(-0.05 * lim if key == "position_m" else -lim, lim)
    if odo_max > lim:
        ax.text(0.99, 0.9, f"odometry only reaches {odo_max:.0f}", transform=ax.transAxes, ha="right", fontsize=7,
                color="tab:orange")
    for k, dep in enumerate((summary.get("control") or {}).get("departures", [])):  # closed control
        ax.axvspan(dep["distance_m"] / 1000.0, dep.get("until_m", dep["distance_m"]) / 1000.0 + 1e-3, color="tab:red",
                   alpha=0.2, lw=0, label="lane departure" if k == 0 else None)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.grid(alpha=0.3)


def table(summary: dict) -> str:
    """A Markdown table of the run: rows = error kinds x tracks (the estimate; the single fixes before fusion,
    when there were any; odometry only), columns = mean / median / p95 / max / final."""
    lines = ["| error | track | mean | median | p95 | max | final |", "|---|---|---|---|---|---|---|"]
    tracks = [(summary["localizer"], summary["errors"]), ("odometry only", summary["baseline_odometry"])]
    if "single_fix" in summary:
        tracks.insert(1, (f"{summary['localizer']}, single fixes", summary["single_fix"]))
        for key, where in (("single_fix_near_turns", "near turns"), ("single_fix_elsewhere", "elsewhere")):
            if key in summary:
                tracks.insert(len(tracks) - 1, (f"{summary['localizer']}, single fixes {where} "
                                                f"({summary[key]['fixes']})", summary[key]))
    for key in ("lateral_m", "longitudinal_m", "heading_deg", "position_m"):
        for track, block in tracks:
            s = block[key]
            lines.append(
                f"| {key} | {track} | {s['mean']:.2f} | {s['median']:.2f} | {s['p95']:.2f} | {s['max']:.2f} | "
                f"{s['final']:.2f} |"
            )
    return "\n".join(lines)


def fmt_number(v, fmt: str = ".2f") -> str:
    return "-" if v is None or not math.isfinite(v) else format(v, fmt)


def trajectory_table(summary: dict) -> str:
    """APE and RPE of the estimate and of odometry alone, one row each."""
    lines = [
        "| track | APE RMSE | mean | median | max | RPE trans. RMSE | RPE rot. RMSE | t_rel | r_rel |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, key in ((summary["localizer"], "estimate"), ("odometry only", "odometry")):
        a, r = summary["trajectory"][key]["ape_m"], summary["trajectory"][key]["rpe"]
        cells = [f"{fmt_number(a[k])} m" for k in ("rmse", "mean", "median", "max")] + [
            f"{fmt_number(r['translation_rmse_m'])} m", f"{fmt_number(r['rotation_rmse_deg'])} deg",
            f"{fmt_number(r['t_rel_pct'])} %", f"{fmt_number(r['r_rel_deg_per_100m'])} deg/100 m"]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _control_line(summary: dict) -> str:
    c = summary.get("control")
    if not c:
        return ""
    off = "left the road (episode ended)" if c["off_road"] else "stayed on the road"
    return (
        f"Closed control: {c['lane_departures']} lane departures ({c['departed_steps']} steps), "
        f"{c['collisions']} collisions, {off}; offset from the lane centre median "
        f"{c['lane_offset_m']['median']:.2f} m, p95 {c['lane_offset_m']['p95']:.2f} m, max "
        f"{c['lane_offset_m']['max']:.2f} m.\n\n" + _departures_md(c.get("departures", []))
    )


def _departures_md(deps: list[dict]) -> str:
    """One row per lane departure: where it began, the estimate's error there, the junction before it."""
    if not deps:
        return ""
    num = lambda v, f, unit: "-" if v is None else format(v, f) + unit  # noqa: E731
    lines = [
        "| began at (driven) | steps | worst offset | estimate lon / lat / heading error at its start | "
        "after a junction's exit | that junction's turn |",
        "|---|---|---|---|---|---|",
    ]
    for d in deps:
        lines.append(
            f"| {d['distance_m']:.1f} m | {d['steps']} | {d['max_offset_m']:+.2f} m | "
            f"{d['longitudinal_m']:+.2f} m / {d['lateral_m']:+.2f} m / {d['heading_deg']:+.2f} deg | "
            f"{num(d['after_junction_m'], '.1f', ' m')} | {num(d['junction_turn_deg'], '+.0f', ' deg')} |"
        )
    return "\n".join(lines) + "\n\n"


def report(summary: dict) -> str:
    f = summary["fixes"]
    t = summary["timing"]
    status = "complete" if summary["complete"] else f"INCOMPLETE ({summary.get('error')})"
    loc_ms = f"{t['localizer_ms_median']:.1f}" if t["localizer_ms_median"] is not None else "-"
    step_ms = f"{t['step_ms_median']:.2f}" if t["step_ms_median"] is not None else "-"
    return (
        f"# Run: {summary['scenario']} with `{summary['localizer']}`\n\n"
        f"World `{summary['world']}`, seed {summary['seed']}, {summary['odometry']} odometry, a fix every "
        f"{summary['fix_every_m']:g} m, fusion `{summary.get('fusion', 'replace')}`. Status: {status}.\n\n"
        f"Distance {summary['distance_m']:.0f} m in {summary['duration_s']:.0f} s of simulated time; fixes: "
        f"{f['attempted']} attempted, {f['accepted']} accepted, {f['rejected']} rejected.\n\n"
        f"**Drift reduction** (APE RMSE over the route, odometry only / with the localizer): "
        f"{fmt_number(summary['drift_reduction'])} "
        f"(final sample alone: {fmt_number(summary['drift_reduction_final'])})\n\n"
        f"Absolute errors (metres, degrees):\n\n{table(summary)}\n\n"
        f"Trajectory errors (APE: position error over the route; RPE over consecutive "
        f"{summary['trajectory']['estimate']['rpe']['segment_m']:g} m segments of the true path, evo's definitions; "
        f"t_rel / r_rel: KITTI-style, per segment length):\n\n{trajectory_table(summary)}\n\n"
        f"{_control_line(summary)}"
        f"Localizer {loc_ms} ms per fix (median); env step {step_ms} ms (median).\n\n"
        f"![errors over distance](errors.png)\n\nOpen the recording with `rerun run.rrd`.\n"
    )
