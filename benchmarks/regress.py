"""``cvloop regress``: a small fixed closed-loop benchmark compared with a committed baseline.

The baseline file (``benchmarks/baselines/regress.json``) holds the benchmark's configuration and,
per metric, the baseline value, the direction that is better and a tolerance
(``abs + rel * |baseline|``). A metric that is worse than its baseline by more than its tolerance
is a regression: the command prints a table of every metric and exits 1. ``--update`` rewrites the
baseline's values from the current run (tolerances and configuration are kept). ``--workers N`` runs
the rows' episodes over N worker processes (:func:`benchmarks.fanout.fan_out`); the values are the
serial run's.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from errors import CvloopError

DEFAULT_BASELINE = Path(__file__).resolve().parent / "baselines" / "regress.json"

# metric key -> summary path; direction "lower" or "higher" is better.
METRICS = {
    "position_median_m": (("errors", "position_m", "median"), "lower"),
    "position_p95_m": (("errors", "position_m", "p95"), "lower"),
    "lateral_median_m": (("errors", "lateral_m", "median"), "lower"),
    "longitudinal_median_m": (("errors", "longitudinal_m", "median"), "lower"),
    "heading_median_deg": (("errors", "heading_deg", "median"), "lower"),
    "accepted_fixes": (("fixes", "accepted"), "higher"),
}


def _get(d: dict, path):
    for k in path:
        d = d[k]
    return float(d)


def load_baseline(path: Path) -> dict:
    try:
        base = json.loads(Path(path).read_text())
        base["config"], base["metrics"]  # noqa: B018 - both required
    except FileNotFoundError:
        raise CvloopError(f"baseline file not found: {path}") from None
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise CvloopError(f"baseline file {path} is not a regress baseline ({exc})") from None
    return base


def split_name(name: str) -> tuple[str, str]:
    """A baseline row's name as (localizer, fusion): ``classical+filter`` is the classical matcher with the
    filter, ``seed+classical+filter`` the map product ``seed+classical`` with it, a bare name the
    scenario's fusion ("")."""
    from sim.fusion import FusionMode

    loc, _, fusion = name.rpartition("+")
    return (loc, fusion) if loc and fusion in set(FusionMode) else (name, "")


def _measure_one(task: dict) -> dict[str, float]:
    """One baseline row's episode (a fan-out task): its metrics keyed ``<name>.<metric>``."""
    from benchmarks.run import run_episode
    from scenarios import load_scenario

    config, name = task["config"], task["name"]
    loc, fusion = split_name(name)
    overrides = {"route": {"length_m": float(config["route_m"])}}
    if fusion:
        overrides["localization"] = {"fusion": fusion}
    sc = load_scenario(config["scenario"]).with_world(config["world"]).replace(**overrides)
    s = run_episode(sc, loc, seed=int(config["seed"]), out=None, progress=task["progress"])
    return {f"{name}.{key}": _get(s, path) for key, (path, _direction) in METRICS.items()}


def measure(config: dict, progress: bool = False, workers: int = 1) -> dict[str, float]:
    """Run the benchmark of ``config`` (its rows' episodes over ``workers`` processes); metrics keyed
    ``<localizer>.<metric>``."""
    from benchmarks.fanout import fan_out

    # The model rows first: the longest episodes start at once and the short ones fill the workers in after them
    # (the metrics are keyed by row, whatever order they come back in).
    names = sorted(config["localizers"], key=lambda n: ("seed" not in n and "lm" not in split_name(n)[0], n))
    tasks = [{"config": config, "name": name, "progress": progress and workers <= 1} for name in names]
    out: dict[str, float] = {}
    for row in fan_out(_measure_one, tasks, workers=workers, progress=progress and workers > 1, desc="regress"):
        out.update(row)
    return out


def compare(baseline: dict, current: dict[str, float]) -> tuple[list[str], list[dict]]:
    """(regressed metric names, rows for the table)."""
    rows, bad = [], []
    for key, spec in sorted(baseline["metrics"].items()):
        base, direction = float(spec["value"]), spec["better"]
        tol = float(spec.get("abs", 0.0)) + float(spec.get("rel", 0.0)) * abs(base)
        cur = current.get(key)
        if cur is None:
            bad.append(key)
            rows.append({"metric": key, "baseline": base, "current": None, "tolerance": tol, "verdict": "MISSING"})
            continue
        worse = (cur - base) if direction == "lower" else (base - cur)
        verdict = "REGRESSED" if worse > tol else ("better" if worse < -1e-9 else "ok")
        if verdict == "REGRESSED":
            bad.append(key)
        rows.append({"metric": key, "baseline": base, "current": cur, "tolerance": tol, "verdict": verdict,
                     "better": direction})
    return bad, rows


def format_table(rows: list[dict]) -> str:
    lines = [f"{'metric':38s} {'baseline':>10s} {'current':>10s} {'tolerance':>10s}  verdict",
             "-" * 82]
    for r in rows:
        cur = "-" if r["current"] is None else f"{r['current']:.3f}"
        lines.append(f"{r['metric']:38s} {r['baseline']:10.3f} {cur:>10s} {r['tolerance']:10.3f}  {r['verdict']}")
    return "\n".join(lines)


def regress_command(args) -> int:
    path = Path(args.baseline) if args.baseline else DEFAULT_BASELINE
    baseline = load_baseline(path)
    t0 = time.perf_counter()
    current = measure(baseline["config"], progress=not args.quiet, workers=args.workers)
    elapsed = time.perf_counter() - t0
    if args.update:
        for key in baseline["metrics"]:
            baseline["metrics"][key]["value"] = current[key]
        for key in current:
            if key not in baseline["metrics"]:
                direction = METRICS[key.split(".", 1)[1]][1]
                baseline["metrics"][key] = {"value": current[key], "better": direction, "abs": 0.0, "rel": 0.0}
        path.write_text(json.dumps(baseline, indent=2) + "\n")
        print(f"updated {path} ({elapsed:.0f} s)")
        return 0
    bad, rows = compare(baseline, current)
    print(format_table(rows))
    print(f"regress: {len(rows) - len(bad)} ok, {len(bad)} regressed ({elapsed:.0f} s, baseline {path.name})")
    return 1 if bad else 0
