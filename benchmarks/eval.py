"""``cvloop eval``: the paper's single-query protocol -> ``metrics.json`` and a paper-layout table.

For each stored query of the split: render the ground image at the true pose (ground capture of the
query's time), cut the satellite tile (that time's capture, 512 px at 0.2 m/px) around the prior,
run the localizer with the split's search range and rotation range, and measure the lateral /
longitudinal error in the true vehicle frame and the heading error. Metrics: the percentage within
1 / 3 / 5 m (degrees), mean and median, and milliseconds per query. Several localizers and splits
(comma-separated) give the paper's table (Test1 | Test2) with the paper's own KITTI rows beside ours.

``--truth-lateral-m M`` moves every query's truth M metres sideways (+ left, in its vehicle frame) off
the lane centre the split put it near, the prior offset kept: a stress test of what the single-frame
protocol cannot see, a localizer that has learned that cars drive on lane centres. ``lateral_bias_m``
(the signed median of estimate minus truth, lateral, + left; always written) says how far it pulls.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

import frames
from benchmarks.fanout import Interrupted
from benchmarks.provenance import SCHEMA_VERSION, localizer_id, provenance, write_json
from benchmarks.render import out_dir
from errors import CvloopError
from localizer.base import Pose, Query, ask_batch, batch_size, is_privileged
from localizer.query_splits import QUERY_TILE_M_PER_PX, load_split, query_tile_px
from localizer.registry import check_localizer, is_checkpoint_path, is_seed_spec, make_localizer

PAPER_NUMBERS = Path(__file__).resolve().parent / "data" / "paper_sweeps.json"

THRESHOLDS = (1, 3, 5)


def _block(abs_err: np.ndarray) -> dict:
    a = np.abs(np.asarray(abs_err, float))
    return {"mean": float(a.mean()), "median": float(np.median(a)),
            "within": {str(t): float(100.0 * np.mean(a < t)) for t in THRESHOLDS}}


class SplitSensors:
    """The sensors of a split's (world, capture time); queries come grouped by them. They are the process's kept
    ones (:mod:`sim.scene`), so that consecutive evaluations on one split, as ``cvloop eval`` of several
    localizers makes, build them once."""

    def __init__(self, times) -> None:
        self.times = times

    def get(self, world: str, time_idx: int):
        from localizer.data import cameras

        return cameras(world, self.times[time_idx])


DRAWN_N = 100  # queries drawn on a world of one's own when --n does not say


def evaluate(localizer, split: str, n: int | None = None, world: str | None = None, progress: bool = True,
             truth_lateral_m: float = 0.0, query_seed: int = 0, log: Path | None = None) -> dict:
    """Metrics of ``localizer`` on the split's queries (on ``world`` only, if given; ``n`` of them spread over
    its worlds). A ``world`` that is not one of the split's gets ``n`` (default 100) queries of its own, drawn
    by the paper's protocol (the split's capture times and prior widths) from ``query_seed``: the same
    request draws the same queries. ``log``: each query's errors are appended there as they are measured,
    and a rerun of the same request skips the queries it holds (see :func:`evaluate_query_sets`). Stopped
    by an interrupt: :class:`benchmarks.fanout.Interrupted` whose ``results[0]`` are the metrics of the
    queries done (``complete`` false)."""
    doc, queries, drawn = select_queries(split, n, world, query_seed)
    name = localizer if isinstance(localizer, str) else localizer.name
    request = {"localizer": localizer_id(name) if isinstance(localizer, str) else name, "split": split, "n": n,
               "world": world, "query_seed": query_seed, "truth_lateral_m": truth_lateral_m}

    def finish(m: dict, complete: bool) -> dict:
        if not Path(split).suffix:  # a stored split by name: its name labels it (test2-junction is of split test2)
            m["split"] = split
        m["world"] = world or "all"
        m["complete"] = complete
        m["protocol"].update(
            {"split_command": doc["command"], "split_seed": doc["seed"]}
            if not drawn
            else {"drawn_on_world": True, "query_seed": query_seed, "times_of_split": doc["split"]}
        )
        m["schema_version"] = SCHEMA_VERSION
        m["provenance"] = provenance(
            [localizer] if isinstance(localizer, str) else [],
            split=split,
            world=world,
            n=len(queries),
            query_seed=query_seed if drawn else None,
        )
        return m

    try:
        m = evaluate_query_sets(localizer, doc, [(queries, doc["shift_m"], doc["rot_deg"])], progress,
                                truth_lateral_m, log=log, request=request)[0]
    except Interrupted as exc:
        exc.results = [finish(exc.results[0], False)]
        raise
    return finish(m, True)


def select_queries(split: str, n: int | None = None, world: str | None = None, query_seed: int = 0):
    """(split document, queries, drawn): the split's queries (on ``world`` only, if given; ``n`` of them
    spread over its worlds), or, for a ``world`` that is not one of the split's, ``n`` (default 100) queries
    drawn on it by the split's protocol from ``query_seed`` (``drawn`` True)."""
    doc = load_split(split)
    drawn = world is not None and not _has_world(doc, world)
    if drawn:
        from localizer.query_splits import make_split
        from sim.spec import parse_world_spec

        queries = make_split(doc["split"], n or DRAWN_N, seed=query_seed, shift_m=doc["shift_m"],
                             rot_deg=doc["rot_deg"], worlds=[str(parse_world_spec(world))])
    else:
        queries = spread(queries_on(doc, world), n)
    return doc, queries, drawn


def _has_world(doc: dict, world: str) -> bool:
    from sim.spec import parse_world_spec

    want = str(parse_world_spec(world))
    return any(q.world == want for q in doc["queries"])


def spread(queries: list, n: int | None) -> list:
    """``n`` of ``queries`` taken evenly from each world's (world by world, in the split's order: about n / W
    of each of its W worlds, the first ones of each), or all of them when ``n`` is None."""
    if n is None or n >= len(queries):
        return list(queries)
    by_world: dict = {}
    for q in queries:
        by_world.setdefault(q.world, []).append(q)
    groups = list(by_world.values())
    per = [n // len(groups) + (1 if i < n % len(groups) else 0) for i in range(len(groups))]
    while True:  # a world with fewer queries than its share hands the rest to the others
        short = sum(max(0, k - len(g)) for k, g in zip(per, groups))
        if not short:
            break
        per = [min(k, len(g)) for k, g in zip(per, groups)]
        room = [i for i, (k, g) in enumerate(zip(per, groups)) if k < len(g)]
        for j in range(short):
            per[room[j % len(room)]] += 1
    return [q for k, g in zip(per, groups) for q in g[:k]]


def queries_on(doc: dict, world: str | None) -> list:
    """The split's queries on ``world`` (a world spec, in any spelling that parses to one of the split's
    worlds), or all of them (None)."""
    if world is None:
        return doc["queries"]
    from sim.spec import parse_world_spec

    want = str(parse_world_spec(world))
    queries = [q for q in doc["queries"] if q.world == want]
    if not queries:
        raise CvloopError(f"split {doc['split']} has no query on world {want}")
    return queries


def moved_sideways(q, lateral_m: float):
    """The query with its truth ``lateral_m`` to the left (its vehicle frame), the prior offset kept."""
    if lateral_m == 0.0:
        return q
    xy = np.array([q.x_m, q.y_m]) + frames.rot2(q.yaw_rad) @ np.array([0.0, lateral_m])
    return dataclasses.replace(q, x_m=float(xy[0]), y_m=float(xy[1]))


def evaluate_queries(
    localizer, doc: dict, queries, shift_m: float, rot_deg: float, progress: bool = True, truth_lateral_m: float = 0.0
) -> dict:
    """Metrics of ``localizer`` on ``queries`` (QuerySpec) under a prior of +-shift_m, +-rot_deg, each
    truth moved ``truth_lateral_m`` sideways (see the module doc)."""
    return evaluate_query_sets(localizer, doc, [(queries, shift_m, rot_deg)], progress, truth_lateral_m)[0]


def render_query(sensors: "SplitSensors", q, shift_m: float, rot_deg: float) -> tuple[Query, Pose]:
    """The localizer query of split query ``q`` (a QuerySpec) under a prior of +-``shift_m``, +-``rot_deg``, and
    its truth: the ground image at the truth (the query's rendering seed), the tile around the prior."""
    cam, sat = sensors.get(q.world, q.time)
    (txy, tyaw), (pxy, pyaw) = q.truth, q.prior
    ground = cam.render(txy, tyaw, rng=np.random.default_rng(q.seed)).image
    tile, geo = sat.tile(pxy, query_tile_px(shift_m), QUERY_TILE_M_PER_PX)
    query = Query(ground, tile, geo, pxy, pyaw, cam.K, cam.mount, search_range_m=2 * shift_m,
                  rotation_range_deg=2 * rot_deg)
    return query, Pose(np.asarray(txy, float), float(tyaw))


def evaluate_query_sets(localizer, doc: dict, sets, progress: bool = True, truth_lateral_m: float = 0.0,
                        log: Path | None = None, request: dict | None = None) -> list[dict]:
    """:func:`evaluate_queries` for each ``(queries, shift_m, rot_deg)`` of ``sets`` (a prior sweep's
    points), in one pass over the split's worlds: each (world, capture time) is built once for all sets, so
    the queries are asked grouped by world and time, not in the split's order.

    ``log`` (a CSV file): each query's errors are appended as they are measured, under a first line that
    states ``request``; a log of the same request is read back first and its queries are not asked again,
    so that a stopped evaluation resumes where it was. A row's ``job`` is its place in the order asked,
    ``query`` the query's index in ``doc["queries"]`` (or, for queries not among them, such as ones drawn on
    a world of one's own, in its set): the key that joins a row to the split file. Stopped by an interrupt:
    :class:`benchmarks.fanout.Interrupted` with the metrics of the queries done per set."""
    if not -5.0 <= truth_lateral_m <= 5.0:
        raise CvloopError(f"truth lateral offset {truth_lateral_m} m: within +-5 m of the lane centre")
    in_doc = {id(q): i for i, q in enumerate(doc["queries"])}
    jobs = sorted(
        ((moved_sideways(q, truth_lateral_m), k, in_doc.get(id(q), i))
         for k, (queries, _, _) in enumerate(sets) for i, q in enumerate(queries)),
        key=lambda j: (j[0].world, j[0].time),
    )
    loc = make_localizer(localizer) if isinstance(localizer, str) else localizer
    sensors = SplitSensors(doc["times"])
    errs: list[list] = [[] for _ in sets]  # per set: (lon, lat, head, ms) per query
    worlds: list[list] = [[] for _ in sets]  # per set: the world of each of errs' queries
    done = read_query_log(log, request, len(jobs)) if log is not None else {}
    done = {j: (k, e) for j, (k, e) in done.items() if k == jobs[j][1]}  # a row of another set is asked again
    for j, (k, e) in done.items():
        errs[k].append(e)
        worlds[k].append(jobs[j][0].world)
    fh = open_query_log(log, request, bool(done)) if log is not None else None
    pending: list = []  # (query, truth, set index, job index) not yet asked: a batch for localize_batch

    def flush():
        t0 = time.perf_counter()
        fixes = ask_batch(loc, [p[0] for p in pending], [p[1] for p in pending])
        ms = (time.perf_counter() - t0) * 1000.0 / max(1, len(pending))  # a batch's time shared by its queries
        for (_, truth, k, j), fix in zip(pending, fixes):
            e = (*frames.pose_errors(fix.xy, fix.yaw_rad, truth.xy, truth.yaw_rad), ms)
            errs[k].append(e)
            worlds[k].append(jobs[j][0].world)
            if fh is not None:
                fh.write(f"{k},{j},{jobs[j][2]}," + ",".join(f"{float(x):.9g}" for x in e) + "\n")
        if fh is not None:
            fh.flush()
        pending.clear()

    size = batch_size(loc)
    try:
        bar = tqdm(total=len(jobs), initial=len(done), disable=not progress, desc=f"eval {loc.name} {doc['split']}",
                   unit="q")
        for j, (q, k, _) in enumerate(jobs):
            if j in done:
                continue
            _, shift_m, rot_deg = sets[k]
            pending.append((*render_query(sensors, q, shift_m, rot_deg), k, j))
            if len(pending) >= size:
                flush()
            bar.update()
        if pending:
            flush()
        bar.close()
    except KeyboardInterrupt as exc:
        pending.clear()  # asked, not answered
        raise Interrupted(_set_metrics(doc, loc, errs, worlds, sets, truth_lateral_m), exc) from None
    finally:
        if fh is not None:
            fh.close()
    return _set_metrics(doc, loc, errs, worlds, sets, truth_lateral_m)


def _set_metrics(doc: dict, loc, errs: list[list], worlds: list[list], sets, truth_lateral_m: float) -> list[dict]:
    """The metrics of each query set of :func:`evaluate_query_sets` from its errors so far (``worlds``: the
    world of each error), with ``by_world``."""
    out = []
    for e, w, (_, shift_m, rot_deg) in zip(errs, worlds, sets):
        e = np.array(e, float).reshape(-1, 4)
        m = _metrics(doc["split"], loc.name, e, shift_m, rot_deg, truth_lateral_m)
        w = np.array(w, object)
        keys = ("longitudinal_m", "lateral_m", "heading_deg")
        m["by_world"] = {
            spec: {"n": int((w == spec).sum()), **{key: _block(e[w == spec, c]) for c, key in enumerate(keys)}}
            for spec in dict.fromkeys(w.tolist())
        }
        out.append({**m, "privileged": is_privileged(loc)})
    return out


QUERY_LOG = "queries.csv"  # each query's errors as measured (see evaluate_query_sets)
LOG_COLUMNS = "set,job,query,longitudinal_m,lateral_m,heading_deg,ms"
LOG_COLUMNS_V1 = "set,job,longitudinal_m,lateral_m,heading_deg,ms"  # logs written before ``query`` was logged


def read_query_log(path: Path, request: dict | None, n_jobs: int) -> dict[int, tuple[int, tuple]]:
    """{job: (set, errors)} of a query log of ``request`` (jobs below ``n_jobs``); an absent log, one of
    another request or of the format before ``query`` holds none (its queries are asked again)."""
    try:
        lines = Path(path).read_text().splitlines()
    except OSError:
        return {}
    if len(lines) < 2 or lines[0] != "# request: " + json.dumps(request, sort_keys=True) or lines[1] != LOG_COLUMNS:
        return {}
    done: dict[int, tuple[int, tuple]] = {}
    width = len(LOG_COLUMNS.split(","))
    for line in lines[2:]:
        parts = line.split(",")
        if len(parts) != width:  # a line cut short by a kill: asked again
            continue
        try:
            k, j, _, *e = int(parts[0]), int(parts[1]), int(parts[2]), *map(float, parts[3:])
        except ValueError:
            continue
        if 0 <= j < n_jobs and j not in done:
            done[j] = (k, tuple(e))
    return done


def open_query_log(path: Path, request: dict | None, append: bool):
    """The query log open for appending (a new one, with its request and header lines, unless ``append``)."""
    if not append:
        Path(path).write_text("# request: " + json.dumps(request, sort_keys=True) + "\n" + LOG_COLUMNS + "\n")
    return Path(path).open("a")


def _metrics(split: str, name: str, e: np.ndarray, shift_m: float, rot_deg: float, truth_lateral_m: float) -> dict:
    lon, lat, head, ms = e.T
    return {
        "split": split,
        "localizer": name,
        "n": len(e),
        "lateral_m": _block(lat),
        "longitudinal_m": _block(lon),
        "heading_deg": _block(head),
        "position_m": _block(np.hypot(lon, lat)),
        "lateral_bias_m": float(np.median(lat)),
        "ms_per_query": {"median": float(np.median(ms)), "p95": float(np.percentile(ms, 95))},
        "protocol": {"shift_m": shift_m, "rot_deg": rot_deg, "truth_lateral_m": truth_lateral_m},
    }


def paper_cells(vals: list[float] | None, split_index: int) -> list[str]:
    """The 9 cells (lateral, longitudinal, heading at 1 / 3 / 5) of one split (0: test1, 1: test2) of a
    row of ``benchmarks/data/paper_sweeps.json``; dashes where the paper has no row."""
    if vals is None:
        return ["-"] * 9
    return [f"{v:.2f}" for v in vals[9 * split_index : 9 * split_index + 9]]


def paper_table(metrics: list[dict], labels: list[str] | None = None, paper: bool = False,
                ablations: set[str] = frozenset()) -> str:
    """Rows = localizers (``labels``, default each one's name); per split the lateral, longitudinal
    (d = 1/3/5 m) and heading (1/3/5 deg) percentages. ``paper``: add the seed paper's KITTI rows at
    +-10 deg, +-20 m (``benchmarks/data/paper_sweeps.json``) under ours: seed and lm always, its
    ablations seed-gp and seed-nounc when they are among ours (by label, or named in ``ablations``: the
    ablations that ours' checkpoints are, :func:`ablation_of`)."""
    labels = labels or [m["localizer"] for m in metrics]
    splits = sorted({m["split"] for m in metrics})
    head = (
        "| localizer | "
        + " | ".join(f"{s} {k} {t}" for s in splits for k in ("lat", "lon", "head") for t in THRESHOLDS)
        + " |"
    )
    lines = [head, "|---|" + "---|" * (9 * len(splits))]
    for name in dict.fromkeys(labels):
        cells = []
        for s in splits:
            m = next((x for x, lab in zip(metrics, labels) if lab == name and x["split"] == s), None)
            for key in ("lateral_m", "longitudinal_m", "heading_deg"):
                cells += [f"{m[key]['within'][str(t)]:.2f}" if m else "-" for t in THRESHOLDS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    if paper:
        doc = json.loads(PAPER_NUMBERS.read_text())
        ref = {"seed": doc["rotation"]["seed"]["20"], "lm": doc["rotation"]["lm"]["20"], **doc["ablation"]}
        if set(splits) <= {"test1", "test2"}:
            for name in [k for k in ref if k in ("seed", "lm") or k in labels or k in ablations]:
                cells = [c for s in splits for c in paper_cells(ref[name], ("test1", "test2").index(s))]
                lines.append(f"| {name} (paper, KITTI) | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def ablation_of(name: str) -> str | None:
    """The paper's ablation (``seed-gp``: no cross-view transformer, ``seed-nounc``: no uncertainty map) that
    the seed checkpoint ``name`` (a ``.pt`` path) is, from its stored model configuration; None for the full
    model or any other localizer."""
    if not is_checkpoint_path(name):
        return None
    from localizer.checkpoint import load_checkpoint

    model = load_checkpoint(name.partition("?")[0])["config"]["model"]
    if not model.get("use_transformer", True):
        return "seed-gp"
    return "seed-nounc" if not model.get("use_uncertainty", True) else None


def _folder(name: str) -> str:
    if "+" in name:
        return "+".join(_folder(part) for part in name.split("+"))
    # A plugin spec's arguments may hold paths: its folder is one level all the same; a checkpoint's serving fields
    # are in its folder's name.
    if is_seed_spec(name):
        from benchmarks.drift import slug

        base, _, args = name.partition("?")
        head = f"checkpoint-{Path(base).stem}" if is_checkpoint_path(name) else base
        return head + (f"-{slug(args)}" if args else "")
    return name.replace("/", "_")


def eval_many(
    names: list[str],
    splits: list[str],
    out: Path,
    n: int | None = None,
    world: str | None = None,
    progress: bool = True,
    truth_lateral_m: float = 0.0,
    query_seed: int = 0,
) -> list[dict]:
    """Every (localizer, split) pair into ``out/<localizer>/<split>/metrics.json`` and a combined
    ``out/table.md``. A pair whose ``metrics.json`` is there from the same request (localizer and its
    checkpoint's hash, split, n, world, truth offset) is read back, not recomputed: a run stopped
    half-way resumes."""
    results, labels = [], []
    for name in names:
        for split in splits:
            sub = out_dir(out / _folder(name) / Path(split).stem)
            request = {"localizer": localizer_id(name), "split": split, "n": n, "world": world,
                       "query_seed": query_seed}
            if truth_lateral_m:
                request["truth_lateral_m"] = truth_lateral_m
            path = sub / "metrics.json"
            m = _kept_metrics(path, request)
            if m is None:
                try:
                    m = evaluate(name, split, n, world, progress=progress, truth_lateral_m=truth_lateral_m,
                                 query_seed=query_seed, log=sub / QUERY_LOG)
                except Interrupted as exc:  # the pair's queries so far, marked incomplete; a rerun resumes
                    write_json(path, {**exc.results[0], "request": request})
                    raise exc.cause from None
                m["request"] = request
                write_json(path, m)
            elif progress:
                print(f"{name} on {split}: kept {path}")
            results.append(m)
            labels.append(_folder(name))
    protocol = {
        (m["protocol"]["shift_m"], m["protocol"]["rot_deg"], m["protocol"].get("truth_lateral_m", 0.0)) for m in results
    }
    ablations = {a for name in names for a in [ablation_of(name)] if a}
    # Columns are named by split; split files of one split's name (probes drawn with --split val) by their files.
    args = [split for _ in names for split in splits]
    named = {}
    for m, a in zip(results, args):
        named.setdefault(m["split"], set()).add(a)
    shown = [{**m, "split": Path(a).stem if len(named[m["split"]]) > 1 else m["split"]} for m, a in zip(results, args)]
    table = paper_table(shown, labels, paper=protocol == {(20.0, 10.0, 0.0)}, ablations=ablations)
    moved = (
        f" Every truth moved {truth_lateral_m:+g} m sideways off its lane centre (lateral bias, the signed "
        "median of estimate minus truth, + left: "
        + ", ".join(f"{lab} {m['split']} {m['lateral_bias_m']:+.2f} m" for m, lab in zip(results, labels))
        + ")."
        if truth_lateral_m
        else ""
    )
    ns = sorted({m["n"] for m in results})
    (out / "table.md").write_text(
        f"# cvloop eval: {', '.join(names)} on {', '.join(splits)}\n\n"
        "Percent of queries within 1 / 3 / 5 m (lateral, longitudinal) and 1 / 3 / 5 deg (heading), the paper's "
        f"protocol (+-{results[0]['protocol']['shift_m']:g} m, +-{results[0]['protocol']['rot_deg']:g} deg); "
        f"queries per split: {', '.join(map(str, ns))}.{moved}\n\n{table}\n\n{world_table(shown, labels)}\n"
    )
    return results


def world_table(metrics: list[dict], labels: list[str]) -> str:
    """A markdown table of each result's ``by_world``: per (world, localizer, split) the queries and the
    percentages within 1 m (lateral, longitudinal) and 1 deg (heading)."""
    lines = ["By world: queries and percent within 1 m / 1 deg.", "",
             "| world | localizer | split | n | lat 1 | lon 1 | head 1 |", "|---|---|---|---|---|---|---|"]
    for m, lab in zip(metrics, labels):
        for spec, b in m.get("by_world", {}).items():
            cells = [f"{b[k]['within']['1']:.2f}" for k in ("lateral_m", "longitudinal_m", "heading_deg")]
            lines.append(f"| {spec} | {lab} | {m['split']} | {b['n']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _kept_metrics(path: Path, request: dict) -> dict | None:
    """The complete ``metrics.json`` at ``path`` of the same ``request``, or None (absent, damaged, another
    request's, or marked incomplete)."""
    if not path.is_file():
        return None
    try:
        m = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return m if isinstance(m, dict) and m.get("request") == request and m.get("complete") is not False else None


def _names(arg: str) -> list[str]:
    names = [x.strip() for x in arg.split(",") if x.strip()]
    if not names:
        raise CvloopError(f"empty list: {arg!r}")
    return names


def eval_command(args) -> int:
    out = out_dir(args.out)
    names = [args.checkpoint] if args.checkpoint else _names(args.localizer)
    splits = _names(args.split)
    if len(names) * len(splits) > 1:  # fail before the first long evaluation, not after it
        for name in names:
            check_localizer(name)
        for split in splits:
            load_split(split)
    if len(names) == 1 and len(splits) == 1:
        try:
            m = evaluate(names[0], splits[0], args.n, args.world, progress=not args.quiet,
                         truth_lateral_m=args.truth_lateral_m, query_seed=args.query_seed, log=out / QUERY_LOG)
        except Interrupted as exc:  # what was measured, marked incomplete; the same command resumes
            write_json(out / "metrics.json", exc.results[0])
            print(f"stopped after {exc.results[0]['n']} queries: {out / 'metrics.json'} (incomplete); the same "
                  f"command again resumes from {out / QUERY_LOG}")
            raise exc.cause from None
        write_json(out / "metrics.json", m)
        moved = f"truth moved {args.truth_lateral_m:+g} m sideways; " if args.truth_lateral_m else ""
        (out / "table.md").write_text(
            f"# {m['localizer']} on {m['split']} (n = {m['n']})\n\n{moved}lateral bias "
            f"{m['lateral_bias_m']:+.2f} m\n\n{paper_table([m])}\n\n{world_table([m], [m['localizer']])}\n"
        )
        print(paper_table([m]))
        if len(m["by_world"]) > 1:
            print(world_table([m], [m["localizer"]]))
        print(
            f"{moved}lateral bias {m['lateral_bias_m']:+.2f} m; median {m['ms_per_query']['median']:.1f} ms per query; "
            f"wrote {out / 'metrics.json'}"
        )
        return 0
    eval_many(
        names,
        splits,
        out,
        args.n,
        args.world,
        progress=not args.quiet,
        truth_lateral_m=args.truth_lateral_m,
        query_seed=args.query_seed,
    )
    print((out / "table.md").read_text())
    print(f"wrote {out / 'table.md'} and one metrics.json per localizer and split under {out}")
    return 0
