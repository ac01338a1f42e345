"""Runs' single fixes pooled over their episodes, near turns and elsewhere: ``python -m benchmarks.fixes DIR...``.

Every episode folder under each DIR (a ``cvloop run`` folder, or a ``cvloop drift`` folder's episodes: a
``series.csv`` beside its ``summary.json``) gives its fixes: each step with a fix, that fix's own errors against the
truth at its query and whether the truth lay near a turn of the route (``fix_near_turn``, the split of the summary's
``single_fix_near_turns``). Pooled per DIR and localizer, near turns and elsewhere: how many fixes, the share off by
more than 0.5 / 1 m across the road and its p95, more than 1 m along the road and its p95, more than 0.5 / 1 deg in
heading and its p95. Per-episode summaries weigh a short route like a long one; this counts every fix once.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

from errors import CvloopError

PARTS = {"1": "near turns", "0": "elsewhere"}


def read_fixes(episode: Path) -> tuple[str, dict]:
    """(localizer, {"near turns" | "elsewhere": [N, 3] |errors| (lateral m, longitudinal m, heading deg)}) of one
    episode folder."""
    localizer = json.loads((episode / "summary.json").read_text())["localizer"]
    with (episode / "series.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    if rows and "fix_near_turn" not in rows[0]:
        raise CvloopError(f"{episode / 'series.csv'} has no fix_near_turn column (written before it was recorded)")
    out: dict[str, list] = {p: [] for p in PARTS.values()}
    for r in rows:
        if r["fix_lateral_m"] and r["fix_near_turn"] in PARTS:
            out[PARTS[r["fix_near_turn"]]].append(
                [abs(float(r[k])) for k in ("fix_lateral_m", "fix_longitudinal_m", "fix_heading_deg")])
    return localizer, {p: np.array(v, float).reshape(-1, 3) for p, v in out.items()}


def pooled(folders) -> list[dict]:
    """One row per (folder, localizer, part) with fixes: {"folder", "localizer", "part", "fixes", "episodes",
    "lateral_over_0.5_pct", "lateral_over_1_pct", "lateral_p95_m", "longitudinal_over_1_pct", "longitudinal_p95_m",
    "heading_over_0.5_pct", "heading_over_1_pct", "heading_p95_deg"}."""
    rows = []
    for folder in folders:
        folder = Path(folder)
        episodes = sorted(p.parent for p in folder.rglob("series.csv") if (p.parent / "summary.json").is_file())
        if not episodes:
            raise CvloopError(f"no episode (series.csv beside summary.json) under {folder}")
        acc: dict[str, dict] = {}
        count: dict[str, int] = {}
        for ep in episodes:
            loc, parts = read_fixes(ep)
            count[loc] = count.get(loc, 0) + 1
            for part, e in parts.items():
                acc.setdefault(loc, {}).setdefault(part, []).append(e)
        pct = lambda x: float(100.0 * np.mean(x))  # noqa: E731
        for loc in sorted(acc):
            for part in PARTS.values():
                e = np.concatenate(acc[loc][part])  # every episode gives both parts, perhaps empty
                if not len(e):
                    continue
                rows.append({"folder": str(folder), "localizer": loc, "part": part, "fixes": len(e),
                             "episodes": count[loc],
                             "lateral_over_0.5_pct": pct(e[:, 0] > 0.5), "lateral_over_1_pct": pct(e[:, 0] > 1.0),
                             "lateral_p95_m": float(np.percentile(e[:, 0], 95)),
                             "longitudinal_over_1_pct": pct(e[:, 1] > 1.0),
                             "longitudinal_p95_m": float(np.percentile(e[:, 1], 95)),
                             "heading_over_0.5_pct": pct(e[:, 2] > 0.5), "heading_over_1_pct": pct(e[:, 2] > 1.0),
                             "heading_p95_deg": float(np.percentile(e[:, 2], 95))})
    return rows


def table(rows: list[dict]) -> str:
    """The pooled fixes as a markdown table."""
    lines = ["| folder | localizer | where | fixes (episodes) | lateral > 0.5 / 1 m | p95 | longitudinal > 1 m | p95 | "
             "heading > 0.5 / 1 deg | p95 |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['folder']} | {r['localizer']} | {r['part']} | {r['fixes']} ({r['episodes']}) | "
                     f"{r['lateral_over_0.5_pct']:.1f} / {r['lateral_over_1_pct']:.1f} % | "
                     f"{r['lateral_p95_m']:.2f} m | {r['longitudinal_over_1_pct']:.1f} % | "
                     f"{r['longitudinal_p95_m']:.2f} m | {r['heading_over_0.5_pct']:.1f} / "
                     f"{r['heading_over_1_pct']:.1f} % | {r['heading_p95_deg']:.2f} deg |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.fixes", description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+", help="cvloop run or drift folders")
    args = ap.parse_args(argv)
    try:
        print(table(pooled(args.folders)))
    except CvloopError as exc:
        print(f"python -m benchmarks.fixes: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
