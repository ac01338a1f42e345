"""``cvloop drift``: the drift benchmark — scenarios x odometry presets x localizers x fusion modes.

Each combination is one ``cvloop run`` episode (its own folder under ``--out``: summary, series,
plot, rerun recording). Episodes fan out over ``--workers`` processes (one libsumo each) or a Ray
cluster. Writes ``drift.json`` (one row per episode), ``table.md`` (position / longitudinal /
lateral / heading errors and drift reduction) and ``drift_<scenario>.png`` (position error against
distance travelled, one line per localizer and fusion, per odometry preset). The odometry-only
localizer is run once per preset (fusion does not apply to it). ``--seeds K`` runs K routes per
combination; ``--control closed`` drives them in closed control and adds a table of lane departures,
off-road endings and collisions.
"""

from __future__ import annotations

import csv
import signal
from pathlib import Path

import numpy as np

from benchmarks.fanout import fan_out
from benchmarks.render import out_dir
from sim.scenario import ControlMode

SLUG = str.maketrans({c: "_" for c in "/\\:?&=,"})


def slug(name: str) -> str:
    """A scenario or localizer name as one file-name component: a path (a scenario's .toml, a
    checkpoint) or a plugin spec (``pkg.mod:make?k=v``) with its separators turned into '_'."""
    return name.translate(SLUG)


def episode_dir(out: Path, t: dict) -> Path:
    """OUT/scenario/odometry-localizer-fusion/seedK, each name through :func:`slug` (one folder level,
    whatever the path)."""
    return out / slug(t["scenario"]) / f"{t['odometry']}-{slug(t['localizer'])}-{t['fusion']}" / f"seed{t['seed']}"


def run_task(t: dict) -> dict:
    """One episode (top level, for worker processes): its row of ``drift.json``."""
    from benchmarks.run import run_episode
    from scenarios import load_scenario

    sc = load_scenario(t["scenario"])
    ov = {"odometry": {"preset": t["odometry"]}, "localization": {"fusion": t["fusion"]},
          "control": {"mode": t.get("control", "open")}}
    if t.get("route_m"):
        ov["route"] = {"length_m": t["route_m"]}
    d = Path(t["dir"])
    d.mkdir(parents=True, exist_ok=True)
    try:
        s = run_episode(sc.replace(**ov), t["localizer"], seed=t["seed"], out=d, progress=False, record=t["record"],
                        fusion_log=d / FUSION_LOG if t.get("fusion_log") else None)
    except Exception as exc:  # recorded as an incomplete row; the folder holds what was written
        return failed_row(t, f"{type(exc).__name__}: {exc}")
    e = s["errors"]
    return {**_key(t), "complete": s["complete"], **({"error": s["error"]} if s.get("error") else {}),
            "distance_m": s["distance_m"],
            "position_median_m": e["position_m"]["median"], "position_p95_m": e["position_m"]["p95"],
            "position_final_m": e["position_m"]["final"], "longitudinal_median_m": e["longitudinal_m"]["median"],
            "longitudinal_p95_m": e["longitudinal_m"]["p95"], "lateral_median_m": e["lateral_m"]["median"],
            "lateral_p95_m": e["lateral_m"]["p95"], "heading_median_deg": e["heading_deg"]["median"],
            "odometry_position_final_m": s["baseline_odometry"]["position_m"]["final"],
            "drift_reduction": s["drift_reduction"], "fixes": s["fixes"],
            **{f"single_fix_lateral_p95_{where}_m": s[f"single_fix_{where}"]["lateral_m"]["p95"]
               for where in ("near_turns", "elsewhere") if f"single_fix_{where}" in s},
            "control": s.get("control"), "timing": s["timing"]}


def failed_row(t: dict, reason: str) -> dict:
    """The row of an episode that raised or whose worker died."""
    return {**_key(t), "complete": False, "error": reason}


def task_request(t: dict) -> dict:
    """What an episode's row depends on: its key, the route length and each checkpoint's hash."""
    from benchmarks.provenance import localizer_id

    return {**_key(t), "localizer": localizer_id(t["localizer"]), "route_m": t.get("route_m")}


ROW_FILE = "row.json"  # a finished episode's row beside its summary (a rerun reads it back)


def task_store():
    from benchmarks.fanout import TaskStore

    return TaskStore(lambda t: Path(t["dir"]) / ROW_FILE, task_request, keep=lambda r: bool(r.get("complete")))


def _key(t: dict) -> dict:
    return {**{k: t[k] for k in ("scenario", "odometry", "localizer", "fusion", "seed")},
            "control": t.get("control", "open")}


FUSION_LOG = "fusion.npz"  # an episode's fusion log (cvloop drift --fusion-logs), beside its series.csv


def tasks_for(scenarios, presets, localizers, fusions, seed, route_m, out: Path, record: bool, seeds: int = 1,
              control: str = "open", fusion_logs: bool = False) -> list[dict]:
    """One task per combination and route seed (``seed`` .. ``seed + seeds - 1``); ``fusion_logs``: each
    episode also records its fusion's inputs in its folder (``FUSION_LOG``) for ``cvloop replay``."""
    tasks = []
    for sc in scenarios:
        for odo in presets:
            for loc in localizers:
                for fu in (["replace"] if loc == "odometry" else fusions):
                    for k in range(seeds):
                        t = {"scenario": sc, "odometry": odo, "localizer": loc, "fusion": fu, "seed": seed + k,
                             "route_m": route_m, "record": record, "control": control, "fusion_log": fusion_logs}
                        t["dir"] = str(episode_dir(out, t))
                        tasks.append(t)
    return tasks


AFTER_JUNCTION_M = 30.0  # a departure that starts this close after a junction's exit counts as the turn's


def control_table(rows: list[dict]) -> str:
    """Closed control, per combination: routes without a lane departure, off-road endings, collisions, and
    where the departures began (after a junction or not; the estimate's error there)."""
    groups: dict = {}
    for r in rows:  # a row that failed holds only its mode's name, not the events
        if isinstance(r.get("control"), dict) or r.get("control") == ControlMode.CLOSED:
            groups.setdefault((r["scenario"], r["odometry"], r["localizer"], r["fusion"]), []).append(r)
    if not groups:
        return ""
    lines = ["| scenario | odometry | localizer | fusion | routes | no lane departure | lane departures (all routes) | "
             "steps departed | left the road | collisions | lane offset p95 (median over routes) | "
             "estimate lateral p95 (median over routes) | distance driven (mean) | departures within "
             f"{AFTER_JUNCTION_M:.0f} m after a junction | estimate's longitudinal / lateral error at a departure's "
             "start (median of abs) |", "|---|---|---|---|" + "---|" * 11]
    for (sc, odo, loc, fu), all_rs in groups.items():
        rs = [r for r in all_rs if isinstance(r.get("control"), dict)]
        failed = f" ({len(all_rs) - len(rs)} failed)" if len(rs) < len(all_rs) else ""
        if not rs:
            lines.append(f"| {sc} | {odo} | {loc} | {fu} | {len(all_rs)}{failed} |" + " |" * 10)
            continue
        clean = sum(r["control"]["lane_departures"] == 0 for r in rs)
        deps = sum(r["control"]["lane_departures"] for r in rs)
        steps = sum(r["control"]["departed_steps"] for r in rs)
        off = sum(bool(r["control"]["off_road"]) for r in rs)
        col = sum(r["control"]["collisions"] for r in rs)
        p95 = float(np.median([r["control"]["lane_offset_m"]["p95"] for r in rs]))
        lat = float(np.median([r["lateral_p95_m"] for r in rs]))
        ds = [d for r in rs for d in r["control"].get("departures", [])]
        near = sum(d["after_junction_m"] is not None and d["after_junction_m"] <= AFTER_JUNCTION_M for d in ds)
        err = (f"{np.median([abs(d['longitudinal_m']) for d in ds]):.2f} / "
               f"{np.median([abs(d['lateral_m']) for d in ds]):.2f} m") if ds else "-"
        lines.append(
            f"| {sc} | {odo} | {loc} | {fu} | {len(rs)}{failed} | {clean} ({100.0 * clean / len(rs):.0f} %) | {deps} | "
            f"{steps} | {off} | {col} | {p95:.2f} m | {lat:.2f} m | "
            f"{np.mean([r['distance_m'] for r in rs]):.0f} m | {near} of {len(ds)} | {err} |"
        )
    return "\n".join(lines)


def table_md(rows: list[dict]) -> str:
    lines = [
        "| scenario | odometry | localizer | fusion | pos median | pos p95 | pos final | lon median | lon p95 | "
        "lat median | head median | drift reduction | fixes acc/att |",
        "|---|---|---|---|" + "---|" * 9,
    ]
    for r in rows:
        if not r.get("distance_m"):
            lines.append(
                f"| {r['scenario']} | {r['odometry']} | {r['localizer']} | {r['fusion']} | failed: "
                f"{r.get('error', '')} |" + " |" * 8
            )
            continue
        f = r["fixes"]
        lines.append(
            f"| {r['scenario']} | {r['odometry']} | {r['localizer']} | {r['fusion']} | "
            f"{r['position_median_m']:.2f} | {r['position_p95_m']:.2f} | {r['position_final_m']:.2f} | "
            f"{r['longitudinal_median_m']:.2f} | {r['longitudinal_p95_m']:.2f} | {r['lateral_median_m']:.2f} | "
            f"{r['heading_median_deg']:.2f} | {r['drift_reduction']:.1f} | {f['accepted']}/{f['attempted']} |"
            + ("" if r["complete"] else " (incomplete)")
        )
    return "\n".join(lines)


def _read_series(d: Path):
    p = d / "series.csv"
    if not p.exists():
        return None
    with p.open() as fh:
        rows = list(csv.DictReader(fh))
    return (
        np.array([float(r["distance_m"]) for r in rows]),
        np.array([float(r["position_m"]) for r in rows]),
        np.hypot([float(r["odometry_longitudinal_m"]) for r in rows], [float(r["odometry_lateral_m"]) for r in rows]),
    )


def plot(out: Path, tasks: list[dict]) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for sc in sorted({t["scenario"] for t in tasks}):
        presets = sorted({t["odometry"] for t in tasks if t["scenario"] == sc})
        fig, axes = plt.subplots(1, len(presets), figsize=(5.5 * len(presets), 4), squeeze=False)
        colours: dict = {}
        for ax, odo in zip(axes[0], presets):
            for t in tasks:
                if t["scenario"] != sc or t["odometry"] != odo:
                    continue
                s = _read_series(Path(t["dir"]))
                if s is None:
                    continue
                d, pos, _odo = s
                label = "odometry only" if t["localizer"] == "odometry" else f"{t['localizer']} / {t['fusion']}"
                first = t["seed"] == min(x["seed"] for x in tasks)
                ax.plot(
                    d / 1000.0,
                    np.maximum(pos, 1e-2),
                    lw=1.0,
                    color=colours.setdefault(label, f"C{len(colours)}"),
                    label=label if first else None,
                    alpha=1.0 if first else 0.4,
                )
            ax.set_yscale("log")
            ax.set_title(f"{sc}: {odo} odometry")
            ax.set_xlabel("distance travelled [km]")
            ax.set_ylabel("position error [m]")
            ax.grid(alpha=0.3, which="both")
            ax.legend(fontsize=7)
        fig.tight_layout()
        p = out / f"drift_{slug(sc)}.png"
        fig.savefig(p, dpi=90)
        plt.close(fig)
        paths.append(p)
    return paths


def drift_command(args) -> int:
    from localizer.registry import check_localizer
    from scenarios import load_scenario

    out = out_dir(args.out)
    split = lambda s: [x.strip() for x in s.split(",") if x.strip()]  # noqa: E731
    scenarios, presets, localizers, fusions = (
        split(args.scenarios),
        split(args.odometry),
        split(args.localizers),
        split(args.fusion),
    )
    for s in scenarios:
        load_scenario(s)  # fail early
    for loc in localizers:
        check_localizer(loc)  # each episode builds its own, where it runs
    from sim.odometry import odometry_params

    for p in presets:
        odometry_params(p)
    tasks = tasks_for(
        scenarios,
        presets,
        localizers,
        fusions,
        args.seed,
        args.route_m,
        out,
        not args.no_rrd,
        args.seeds,
        args.control,
        args.fusion_logs,
    )
    from benchmarks.fanout import Interrupted

    stopped = None
    try:
        rows = fan_out(run_task, tasks, args.workers, args.ray, progress=not args.quiet, desc="drift",
                       failed=failed_row, store=task_store())
    except Interrupted as exc:  # what was done is written, marked incomplete; a rerun picks it up
        rows, stopped = [r for r in exc.results if r is not None], exc.cause
    meta = {"scenarios": scenarios, "odometry": presets, "fusion": fusions, "control": args.control,
            "route_m": args.route_m, "seeds": list(range(args.seed, args.seed + args.seeds))}
    failed = write_outputs(out, rows, tasks, localizers, meta, stopped)
    if stopped is not None:
        raise stopped
    return 0 if not failed else 1


def write_outputs(out: Path, rows: list[dict], tasks: list[dict], localizers: list[str], meta: dict,
                  stopped: KeyboardInterrupt | None = None) -> int:
    """``drift.json``, ``table.md`` and the plots of the rows there are; prints the table. ``complete`` is
    false when the benchmark was stopped before every task ran. Returns the number of failed episodes."""
    from benchmarks.provenance import SCHEMA_VERSION, provenance, write_json

    failed = sum(not r.get("complete") for r in rows)
    doc = {"schema_version": SCHEMA_VERSION, "complete": stopped is None, "tasks": len(tasks), "done": len(rows),
           "failed": failed, "rows": rows, "provenance": provenance(localizers, **meta)}
    if stopped is not None:
        doc["stopped"] = signal.Signals(getattr(stopped, "signum", signal.SIGINT)).name
    write_json(out / "drift.json", doc, indent=1)
    md = table_md(rows)
    ct = control_table(rows)
    if ct:
        md += "\n\nClosed control:\n\n" + ct
    note = []
    if failed:
        note.append(f"{failed} of {len(rows)} episodes failed (their reasons are in the table).")
    if stopped is not None:
        note.append(f"Stopped after {len(rows)} of {len(tasks)} episodes; the same command again runs the rest.")
    md += "".join("\n\n" + n for n in note)
    plots = plot(out, tasks)
    (out / "table.md").write_text(
        "# Drift benchmark\n\n" + md + "\n\n" + "\n".join(f"![{p.stem}]({p.name})" for p in plots) + "\n"
    )
    print(md)
    print(f"wrote {out / 'drift.json'}, {out / 'table.md'} and {len(plots)} plots")
    return failed
