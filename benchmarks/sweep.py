"""``cvloop sweep``: the paper's prior stress tests on simulator data.

``--kind rotation``: rotation noise 20..180 deg (full width: 20 = +-10 deg) with a 40 m x 40 m search;
``--kind range``: search region 10..100 m (full width) with 20 deg rotation noise. For every value,
localizer and split, the split's queries (truth poses, capture times, rendering seeds) get priors
drawn afresh at that noise (deterministic in ``--seed``), and the single-query protocol of
``cvloop eval`` measures them. Writes ``table.json`` (every metrics block), ``table.md`` (the paper's
layout, with the paper's own numbers from ``benchmarks/data/paper_sweeps.json`` beside ours) and
``recall_<kind>.png`` (recall at 1 m / 1 deg against the noise, per localizer); ``--world W`` keeps
the splits' queries on one of their worlds (as ``cvloop eval --world``). A task is one
(localizer, split) with a share of the values and builds each world of its queries once for all of
them; tasks fan out over ``--workers`` processes or a Ray cluster (``--ray ADDRESS``, ``local`` for
a local instance).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from benchmarks.eval import PAPER_NUMBERS as PAPER
from benchmarks.eval import THRESHOLDS, evaluate_query_sets, paper_cells, queries_on
from benchmarks.fanout import fan_out
from benchmarks.render import out_dir
from errors import CvloopError
from localizer.query_splits import load_split

DEFAULT_VALUES = {"rotation": [20, 40, 60, 80, 100, 120, 140, 160, 180], "range": [10, 20, 40, 60, 80, 100]}
BASE = {"rotation": 40.0, "range": 20.0}  # the other prior's full width, held fixed (paper)
KEYS = ("lateral_m", "longitudinal_m", "heading_deg")
# The splits the paper's numbers stand beside (its same-area and cross-area tests, in that order); a sweep on any
# other split (val, test2-junction, a split file) has no paper row to show.
PAPER_SPLITS = ("test1", "test2")


def prior_widths(kind: str, value: float) -> tuple[float, float]:
    """(shift_m, rot_deg) half widths of the prior for a sweep point."""
    if kind == "rotation":
        return BASE["rotation"] / 2.0, value / 2.0
    return value / 2.0, BASE["range"] / 2.0


def redraw_priors(queries, shift_m: float, rot_deg: float, seed: int):
    """The queries with prior offsets drawn uniformly within +-shift_m (vehicle frame) and +-rot_deg."""
    rng = np.random.default_rng(seed)
    out = []
    for q in queries:
        d_lon, d_lat = rng.uniform(-shift_m, shift_m, 2)
        out.append(dataclasses.replace(q, d_lon_m=float(d_lon), d_lat_m=float(d_lat),
                                       d_yaw_deg=float(rng.uniform(-rot_deg, rot_deg))))
    return out


def run_task(task: dict) -> list[dict]:
    """One (kind, localizer, split) with some of the sweep's values, in one pass over the split's
    worlds (each built once for all of them); top level so that worker processes can import it."""
    doc = load_split(task["split"])
    queries = queries_on(doc, task["world"])
    queries = queries[::max(1, len(queries) // task["n"])][:task["n"]]  # spread over the split's (or one) worlds
    sets = []
    for value in task["values"]:
        shift_m, rot_deg = prior_widths(task["kind"], value)
        sets.append((redraw_priors(queries, shift_m, rot_deg, [task["seed"], int(value), task["kind"] == "range"]),
                     shift_m, rot_deg))
    rows = evaluate_query_sets(task["localizer"], doc, sets, progress=False)
    for m, value in zip(rows, task["values"]):
        m.update({"kind": task["kind"], "value": value, "localizer_arg": task["localizer"]})
    return rows


def failed_rows(task: dict, reason: str) -> list[dict]:
    """The rows of a task that raised or whose worker died: one per value, with the reason (and the split's
    own name, as its metrics would carry it)."""
    try:
        split = load_split(task["split"])["split"]
    except CvloopError:
        split = task["split"]
    return [{"kind": task["kind"], "value": v, "localizer_arg": task["localizer"], "split": split,
             "n": task["n"], "error": reason} for v in task["values"]]


def task_store(out: Path):
    """Each finished task's rows under ``out/parts/`` (a rerun of the same sweep reads them back)."""
    from benchmarks.drift import slug
    from benchmarks.fanout import TaskStore
    from benchmarks.provenance import localizer_id

    def path(t: dict) -> Path:
        values = "_".join(f"{v:g}" for v in t["values"])
        return out / "parts" / f"{t['kind']}-{slug(t['localizer'])}-{slug(t['split'])}-{values}.json"

    return TaskStore(path, lambda t: {**t, "localizer": localizer_id(t["localizer"])},
                     keep=lambda rows: not any("error" in r for r in rows))


def sweep(kind: str, localizers: list[str], splits: list[str], values: list[float], n: int, seed: int = 0,
          workers: int = 1, ray_address: str | None = None, progress: bool = True,
          world: str | None = None, out: Path | None = None) -> list[dict]:
    """Every (value, localizer, split) point's metrics (``world``: only the splits' queries on it). A
    task is one (localizer, split) with a share of the values: as many shares as keep ``workers`` busy
    (one value each on Ray), since a task builds each of its queries' worlds once, however many values
    it measures. A task that fails gives rows with its ``error``; with ``out``, finished tasks are kept
    under ``out/parts`` and read back by a rerun. Stopped by an interrupt:
    :class:`benchmarks.fanout.Interrupted` with the rows done."""
    if kind not in DEFAULT_VALUES:
        raise CvloopError(f"--kind {kind!r} is not one of {sorted(DEFAULT_VALUES)}")
    if kind == "rotation" and any(not 0 < v <= 360 for v in values):
        raise CvloopError("rotation noise values must lie in (0, 360] degrees")
    if kind == "range" and any(not 0 < v <= 200 for v in values):
        raise CvloopError("search range values must lie in (0, 200] metres")
    pairs = [(loc, s) for loc in localizers for s in splits]
    shares = len(values) if ray_address else min(len(values), -(-max(workers, 1) // len(pairs)))
    tasks = [{"kind": kind, "values": [float(v) for v in values[i::shares]], "localizer": loc, "split": s, "n": n,
              "seed": seed, "world": world} for loc, s in pairs for i in range(shares)]
    from benchmarks.fanout import Interrupted

    store = task_store(out) if out is not None else None
    try:
        done = fan_out(run_task, tasks, workers, ray_address, progress, desc=f"sweep {kind}", failed=failed_rows,
                       store=store)
    except Interrupted as exc:
        exc.results = [m for rows in exc.results if rows is not None for m in rows]
        raise
    return [m for rows in done for m in rows]


def _cells(m: dict | None) -> list[str]:
    if m is None:
        return ["-"] * 9
    if "error" in m:
        return ["failed"] * 9
    return [f"{m[k]['within'][str(t)]:.2f}" for k in KEYS for t in THRESHOLDS]


def table_md(kind: str, rows: list[dict]) -> str:
    paper = json.loads(PAPER.read_text())[kind]
    splits = sorted({r["split"] for r in rows})
    unit = "deg rotation noise" if kind == "rotation" else "m x m search region"
    short = {"lateral_m": "lat", "longitudinal_m": "lon", "heading_deg": "head"}
    head = ["| value | localizer | source |"] + [
        f" {s} {short[k]} {t} |" for s in splits for k in KEYS for t in THRESHOLDS
    ]
    lines = [
        f"# Prior sweep: {kind} ({unit}; {'search 40 m x 40 m' if kind == 'rotation' else 'rotation 20 deg'})",
        "",
        "Percent of queries within d = 1 / 3 / 5 m (lateral, longitudinal) and 1 / 3 / 5 deg (heading). "
        "`sim`: measured here; `paper`: the seed paper's KITTI numbers for the same setting (seed and lm).",
        "",
        "".join(head),
        "|---|---|---|" + "---|" * (9 * len(splits)),
    ]
    for v in sorted({r["value"] for r in rows}):
        for loc in sorted({r["localizer_arg"] for r in rows}):
            cells = []
            for s in splits:
                m = next((r for r in rows if r["value"] == v and r["localizer_arg"] == loc and r["split"] == s), None)
                cells += _cells(m)
            lines.append(f"| {v:g} | {loc} | sim | " + " | ".join(cells) + " |")
            ref = paper.get(loc, {}).get(str(int(v)))
            if ref is not None and set(splits) & set(PAPER_SPLITS):
                cells = [c for s in splits
                         for c in (paper_cells(ref, PAPER_SPLITS.index(s)) if s in PAPER_SPLITS else ["-"] * 9)]
                lines.append(f"| {v:g} | {loc} | paper | " + " | ".join(cells) + " |")
    n = sorted({r["n"] for r in rows})
    lines += ["", f"Queries per point: {', '.join(map(str, n))}."]
    return "\n".join(lines) + "\n"


def plot(path: Path, kind: str, rows: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paper = json.loads(PAPER.read_text())[kind]
    splits = sorted({r["split"] for r in rows})
    fig, axes = plt.subplots(len(splits), 3, figsize=(13, 3.6 * len(splits)), squeeze=False)
    col = {k: i for i, k in enumerate(KEYS)}
    for si, s in enumerate(splits):
        for k in KEYS:
            ax = axes[si, col[k]]
            for li, loc in enumerate(sorted({r["localizer_arg"] for r in rows})):
                pts = sorted(
                    (r["value"], r[k]["within"]["1"])
                    for r in rows
                    if r["localizer_arg"] == loc and r["split"] == s and "error" not in r
                )
                if not pts:
                    continue
                (line,) = ax.plot(*zip(*pts), "o-", label=f"{loc} (sim)")
                ref = paper.get(loc)
                if ref and s in PAPER_SPLITS:
                    idx = PAPER_SPLITS.index(s) * 9 + col[k] * 3
                    pv = sorted((float(v), vals[idx]) for v, vals in ref.items())
                    ax.plot(*zip(*pv), "--", color=line.get_color(), alpha=0.7, label=f"{loc} (paper, KITTI)")
            ax.set_title(f"{s}: {k.split('_')[0]} within 1 {'deg' if k == 'heading_deg' else 'm'}")
            ax.set_xlabel("rotation noise [deg]" if kind == "rotation" else "search region [m]")
            ax.set_ylabel("recall [%]")
            ax.set_ylim(0, 100)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def sweep_command(args) -> int:
    out = out_dir(args.out)
    values = [float(v) for v in args.values.split(",")] if args.values else DEFAULT_VALUES[args.kind]
    localizers = args.localizers.split(",")
    splits = args.splits.split(",")
    for s in splits:
        queries_on(load_split(s), args.world)  # fail early on an unknown split or a world not in it
    from localizer.registry import check_localizer

    for loc in localizers:
        check_localizer(loc)  # fail early on an unknown localizer or a missing checkpoint
    from benchmarks.fanout import Interrupted

    stopped = None
    try:
        rows = sweep(args.kind, localizers, splits, values, args.n, args.seed, args.workers, args.ray,
                     progress=not args.quiet, world=args.world, out=out)
    except Interrupted as exc:  # the finished tasks are written, marked incomplete; a rerun picks them up
        rows, stopped = exc.results, exc.cause
    failed = sorted({(r["localizer_arg"], r["split"], r["error"]) for r in rows if "error" in r})
    from benchmarks.provenance import write_json

    write_json(out / "table.json", {"kind": args.kind, "n": args.n, "seed": args.seed, "world": args.world or "all",
                                    "complete": stopped is None, "failed": len(failed), "rows": rows}, indent=1)
    md = table_md(args.kind, rows) if rows else "# Prior sweep\n\nNo task finished.\n"
    md += "".join(f"\nFailed: {loc} on {split}: {why}\n" for loc, split, why in failed)
    if stopped is not None:
        md += "\nStopped before every task ran; the same command again runs the rest.\n"
    (out / "table.md").write_text(md)
    if rows:
        plot(out / f"recall_{args.kind}.png", args.kind, rows)
    print(md)
    print(f"wrote {out / 'table.json'}, {out / 'table.md'}, {out / f'recall_{args.kind}.png'}")
    if stopped is not None:
        raise stopped
    return 1 if failed else 0
