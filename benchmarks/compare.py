"""``cvloop compare DIR... --out OUT``: localizers against each other over the runs in run and drift folders.

Every ``summary.json`` under the given folders (a ``cvloop run`` folder, or a ``cvloop drift`` folder with one
per episode) is one episode. Episodes are grouped by (scenario, localizer, fusion, control); per group and
metric: the mean over its episodes (routes and seeds) and a 95 % interval of that mean (Student's t over the
episodes; none for a single episode). Metrics: APE RMSE and position p95 [m], lateral p95 [m], heading
median [deg], t_rel [%], the drift reduction (APE RMSE ratio); in closed control also the route completion
(distance driven over the route's length), lane departures and collisions per route, and a **driving score**
in the style of the closed-loop driving leaderboards: route completion x infraction penalty, the penalty a
product of ``PENALTY[kind] ** count`` (a collision 0.60, a lane departure 0.80, leaving the road 0.50).
Writes ``compare.json``, ``compare.md`` and ``compare.png`` (each group's mean and interval per metric).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from benchmarks.provenance import SCHEMA_VERSION, provenance, write_json
from benchmarks.render import out_dir
from errors import CvloopError
from sim.scenario import ControlMode

PENALTY = {"collisions": 0.60, "lane_departures": 0.80, "off_road": 0.50}

# metric -> (label, how to read it from a summary)
METRICS = {
    "ape_rmse_m": ("APE RMSE [m]", lambda s: s["trajectory"]["estimate"]["ape_m"]["rmse"]),
    "position_p95_m": ("position p95 [m]", lambda s: s["errors"]["position_m"]["p95"]),
    "lateral_p95_m": ("lateral p95 [m]", lambda s: s["errors"]["lateral_m"]["p95"]),
    "heading_median_deg": ("heading median [deg]", lambda s: s["errors"]["heading_deg"]["median"]),
    "t_rel_pct": ("t_rel [%]", lambda s: s["trajectory"]["estimate"]["rpe"]["t_rel_pct"]),
    "drift_reduction": ("drift reduction", lambda s: s["drift_reduction"]),
}
CLOSED = {
    "route_completion": ("route completion", lambda s: route_completion(s)),
    "lane_departures": ("lane departures / route", lambda s: s["control"]["lane_departures"]),
    "collisions": ("collisions / route", lambda s: s["control"]["collisions"]),
    "driving_score": ("driving score", lambda s: driving_score(s)),
}


def route_completion(s: dict) -> float:
    """Distance driven over the route's length (1 for a route driven to its end)."""
    route = ((s.get("provenance") or {}).get("route") or {}).get("length_m")
    if not route:
        raise CvloopError("a closed-control summary without its route's length (written before schema 2)")
    return float(min(1.0, s["distance_m"] / route))


def driving_score(s: dict) -> float:
    """Route completion x the infraction penalty (see the module doc)."""
    c = s["control"]
    penalty = PENALTY["collisions"] ** c["collisions"] * PENALTY["lane_departures"] ** c["lane_departures"]
    penalty *= PENALTY["off_road"] if c["off_road"] else 1.0
    return route_completion(s) * penalty


def find_summaries(dirs) -> list[tuple[Path, dict]]:
    """Every summary.json under ``dirs`` (a folder itself or anywhere below it), read; a folder without
    one, or a file that is not JSON, is an error naming it."""
    found = []
    for d in map(Path, dirs):
        if not d.is_dir():
            raise CvloopError(f"not a folder: {d}")
        paths = sorted(d.rglob("summary.json"))
        if not paths:
            raise CvloopError(f"no summary.json under {d} (a cvloop run or cvloop drift folder)")
        for p in paths:
            try:
                found.append((p, json.loads(p.read_text())))
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise CvloopError(f"{p} is not a readable summary ({exc})") from None
    return found


def interval(values: list[float]) -> tuple[float, float | None]:
    """(mean, half width of its 95 % interval: Student's t over the values; None for fewer than two)."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    if len(v) == 0:
        return float("nan"), None
    if len(v) < 2:
        return float(v.mean()), None
    half = float(t975(len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))
    return float(v.mean()), half


# Student's t, two-sided 95 %, for 1 .. 30 degrees of freedom (beyond: 1.96).
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
         2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)


def t975(df: int) -> float:
    """The 97.5 % quantile of Student's t with ``df`` degrees of freedom."""
    return _T975[df - 1] if df <= len(_T975) else 1.96


def compare(summaries: list[tuple[Path, dict]]) -> list[dict]:
    """One row per (scenario, localizer, fusion, control): episodes, and per metric {mean, ci95}."""
    groups: dict = {}
    for _, s in summaries:
        key = (s["scenario"], s["localizer"], s.get("fusion", "replace"), s.get("control_mode", "open"))
        groups.setdefault(key, []).append(s)
    rows = []
    for (sc, loc, fusion, control), ss in sorted(groups.items()):
        metrics = {**METRICS, **(CLOSED if control == ControlMode.CLOSED else {})}
        row = {"scenario": sc, "localizer": loc, "fusion": fusion, "control": control, "episodes": len(ss),
               "complete": sum(bool(s.get("complete")) for s in ss), "metrics": {}}
        for key, (_, read) in metrics.items():
            mean, half = interval([read(s) for s in ss])
            row["metrics"][key] = {"mean": mean, "ci95": half}
        rows.append(row)
    return rows


def table(rows: list[dict]) -> str:
    keys = list(METRICS) + ([k for k in CLOSED] if any(r["control"] == ControlMode.CLOSED for r in rows) else [])
    labels = {**METRICS, **CLOSED}
    lines = ["| scenario | localizer | fusion | control | episodes | " + " | ".join(labels[k][0] for k in keys) + " |",
             "|---|---|---|---|---|" + "---|" * len(keys)]
    for r in rows:
        cells = []
        for k in keys:
            m = r["metrics"].get(k)
            if m is None or not math.isfinite(m["mean"]):
                cells.append("-")
            else:
                cells.append(f"{m['mean']:.3g}" + (f" ± {m['ci95']:.2g}" if m["ci95"] is not None else ""))
        done = "" if r["complete"] == r["episodes"] else f" ({r['episodes'] - r['complete']} incomplete)"
        lines.append(f"| {r['scenario']} | {r['localizer']} | {r['fusion']} | {r['control']} | {r['episodes']}{done} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(path: Path, rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [k for k in list(METRICS) + list(CLOSED) if any(k in r["metrics"] for r in rows)]
    fig, axes = plt.subplots(1, len(keys), figsize=(3.2 * len(keys), 0.5 * len(rows) + 2.0), squeeze=False)
    names = [f"{r['localizer']} / {r['fusion']} ({r['scenario']}, {r['control']})" for r in rows]
    for ax, k in zip(axes[0], keys):
        for i, r in enumerate(rows):
            m = r["metrics"].get(k)
            if m is None or not math.isfinite(m["mean"]):
                continue
            ax.errorbar(m["mean"], i, xerr=m["ci95"] or 0.0, fmt="o", capsize=3)
        ax.set_title({**METRICS, **CLOSED}[k][0], fontsize=9)
        ax.set_yticks(range(len(rows)), names if ax is axes[0][0] else [""] * len(rows), fontsize=8)
        ax.grid(alpha=0.3)
        if k in ("ape_rmse_m", "position_p95_m", "drift_reduction") and all(
                r["metrics"].get(k, {"mean": 1.0})["mean"] > 0 for r in rows):
            ax.set_xscale("log")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def compare_command(args) -> int:
    summaries = find_summaries(args.dirs)
    rows = compare(summaries)
    out = out_dir(args.out)
    write_json(out / "compare.json", {"schema_version": SCHEMA_VERSION, "rows": rows, "penalty": PENALTY,
                                      "sources": [str(p) for p, _ in summaries],
                                      "provenance": provenance(sorted({r["localizer"] for r in rows}))})
    md = table(rows)
    (out / "compare.md").write_text(f"# cvloop compare ({len(summaries)} episodes)\n\nMean ± 95 % interval over "
                                    f"episodes (routes and seeds).\n\n{md}\n\n![compare](compare.png)\n")
    plot(out / "compare.png", rows)
    print(md)
    print(f"wrote {out / 'compare.json'}, {out / 'compare.md'}, {out / 'compare.png'}")
    return 0
