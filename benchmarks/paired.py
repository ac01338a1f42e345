"""Two evaluations of the same queries compared query by query: ``python -m benchmarks.paired A B``.

A and B are ``cvloop eval`` folders of one localizer and split (or their ``queries.csv`` files). For each of
lateral < 1 / 3 m, longitudinal < 1 / 3 m and heading < 1 / 3 deg: how many queries only A gets within it, how many
only B, and the exact two-sided sign test's p on those discordant queries (McNemar's exact test): whether a gap
between two shares is more than the queries' noise. Only the queries both logs hold are compared.

A and B may instead be ``cvloop drift`` folders (or their ``drift.json``) of closed-control routes, the same folder
twice with two of its localizers named (``--a-localizer``, ``--b-localizer``; needed where a folder holds several):
the routes driven without a lane departure by A only and by B only, with the same test, over the routes (scenario,
odometry, fusion, seed) both drove.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from benchmarks.eval import LOG_COLUMNS, LOG_COLUMNS_V1, QUERY_LOG
from errors import CvloopError
from localizer.query_splits import load_split

COLUMNS = {"lateral_m": "lateral", "longitudinal_m": "longitudinal", "heading_deg": "heading"}
LIMITS = (1.0, 3.0)


def read_errors(path: str | Path) -> tuple[dict, dict]:
    """(request, {(set, job): {column: |error|}}) of an eval folder's or file's query log."""
    path = Path(path)
    if path.is_dir():
        path = path / QUERY_LOG
    try:
        lines = path.read_text().splitlines()
    except OSError:
        raise CvloopError(f"no query log at {path} (an eval folder of one localizer and split, or its {QUERY_LOG})")
    if len(lines) < 2 or not lines[0].startswith("# request: ") or lines[1] not in (LOG_COLUMNS, LOG_COLUMNS_V1):
        raise CvloopError(f"{path} is not a cvloop eval query log")
    request = json.loads(lines[0][len("# request: "):])
    names = lines[1].split(",")  # either format: (set, job) keys the same query in both
    errs = {}
    for line in lines[2:]:
        parts = line.split(",")
        if len(parts) != len(names):
            continue  # a line cut short by a kill
        row = dict(zip(names, parts))
        errs[(int(row["set"]), int(row["job"]))] = {c: abs(float(row[c])) for c in COLUMNS}
    return request, errs


def sign_test_p(only_a: int, only_b: int) -> float:
    """Exact two-sided sign test on discordant pairs: the chance of a split at least this uneven if either side
    were equally likely (1.0 with none)."""
    n = only_a + only_b
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(only_a, only_b) + 1)) / 2.0 ** n
    return min(1.0, 2.0 * tail)


def selection(request: dict) -> dict:
    """The fields of an eval request that pick its queries. ``n`` at or above the size of a stored split (no
    ``world``) is that whole split, as without ``--n`` (``benchmarks.eval.spread``), and reads as None."""
    sel = {k: request.get(k) for k in ("split", "n", "world", "query_seed", "truth_lateral_m")}
    if sel["n"] is not None and sel["world"] is None:
        try:
            size = len(load_split(sel["split"])["queries"])
        except CvloopError:  # a split file not on this machine: n as written
            size = None
        if size is not None and sel["n"] >= size:
            sel["n"] = None
    return sel


def paired(a: str | Path, b: str | Path) -> dict:
    """The comparison of the module doc: {"n": common queries, "split": ..., "rows": [{"column", "limit", "a", "b",
    "only_a", "only_b", "p"}]} (``a`` / ``b``: shares within the limit [%])."""
    (ra, ea), (rb, eb) = read_errors(a), read_errors(b)
    sa, sb = selection(ra), selection(rb)
    if sa != sb:
        raise CvloopError(f"{a} and {b} evaluated other queries: {sa} against {sb}")
    keys = sorted(set(ea) & set(eb))
    if not keys:
        raise CvloopError(f"{a} and {b} hold no query in common")
    rows = []
    for col, label in COLUMNS.items():
        for lim in LIMITS:
            ina = [ea[k][col] < lim for k in keys]
            inb = [eb[k][col] < lim for k in keys]
            only_a = sum(x and not y for x, y in zip(ina, inb))
            only_b = sum(y and not x for x, y in zip(ina, inb))
            rows.append({"column": label, "limit": lim, "a": 100.0 * sum(ina) / len(keys),
                         "b": 100.0 * sum(inb) / len(keys), "only_a": only_a, "only_b": only_b,
                         "p": sign_test_p(only_a, only_b)})
    return {"n": len(keys), "split": ra.get("split"), "rows": rows}


def read_routes(path: str | Path, localizer: str | None = None) -> tuple[str, dict]:
    """(localizer, {(scenario, odometry, fusion, seed): lane departures}) of a drift folder's or file's closed-control
    routes of ``localizer`` (None: the folder's one localizer)."""
    path = Path(path)
    if path.is_dir():
        path = path / "drift.json"
    try:
        rows = json.loads(path.read_text())["rows"]
    except (OSError, ValueError, KeyError, TypeError):
        raise CvloopError(f"no cvloop drift results at {path}")
    rows = [r for r in rows if isinstance(r.get("control"), dict) and "lane_departures" in r["control"]]
    names = sorted({r["localizer"] for r in rows})
    if not rows:
        raise CvloopError(f"{path} holds no closed-control route (cvloop drift --control closed)")
    if localizer is None:
        if len(names) > 1:
            raise CvloopError(f"{path} holds {len(names)} localizers ({', '.join(names)}): name one "
                              "(--a-localizer / --b-localizer)")
        localizer = names[0]
    elif localizer not in names:
        raise CvloopError(f"{path} holds no route of {localizer!r} (it holds {', '.join(names)})")
    routes = {(r["scenario"], r["odometry"], r["fusion"], int(r["seed"])): int(r["control"]["lane_departures"])
              for r in rows if r["localizer"] == localizer}
    return localizer, routes


def paired_routes(a: str | Path, b: str | Path, a_localizer: str | None = None,
                  b_localizer: str | None = None) -> dict:
    """Closed-control routes compared route by route: {"n": common routes, "a", "b": the localizers, "rows": [one
    row as :func:`paired`'s, column "clean routes" (shares [%] without a lane departure)], "departures": (A's, B's)
    over the common routes}."""
    (na, ra), (nb, rb) = read_routes(a, a_localizer), read_routes(b, b_localizer)
    keys = sorted(set(ra) & set(rb))
    if not keys:
        raise CvloopError(f"{a} ({na}) and {b} ({nb}) drove no route in common")
    only_a = sum(ra[k] == 0 < rb[k] for k in keys)
    only_b = sum(rb[k] == 0 < ra[k] for k in keys)
    row = {"column": "clean routes", "limit": None, "a": 100.0 * sum(ra[k] == 0 for k in keys) / len(keys),
           "b": 100.0 * sum(rb[k] == 0 for k in keys) / len(keys), "only_a": only_a, "only_b": only_b,
           "p": sign_test_p(only_a, only_b)}
    return {"n": len(keys), "a": na, "b": nb, "rows": [row],
            "departures": (sum(ra[k] for k in keys), sum(rb[k] for k in keys))}


def routes_table(res: dict) -> str:
    """The route comparison as a markdown table."""
    r = res["rows"][0]
    return "\n".join([f"A = {res['a']}, B = {res['b']}; {res['n']} closed-control routes driven by both", "",
                      "| | A | B | only A | only B | sign test p |", "|---|---|---|---|---|---|",
                      f"| without a lane departure | {r['a']:.1f} % | {r['b']:.1f} % | {r['only_a']} | {r['only_b']} | "
                      f"{r['p']:.3f} |",
                      f"| lane departures | {res['departures'][0]} | {res['departures'][1]} | | | |"])


def _is_drift(path: str) -> bool:
    p = Path(path)
    return p.name == "drift.json" or (p / "drift.json").is_file()


def table(res: dict, a: str, b: str) -> str:
    """The comparison as a markdown table."""
    unit = {"lateral": "m", "longitudinal": "m", "heading": "deg"}
    lines = [f"A = {a}, B = {b}; {res['n']} queries of {res['split']} in both", "",
             "| within | A | B | only A | only B | sign test p |", "|---|---|---|---|---|---|"]
    for r in res["rows"]:
        lines.append(f"| {r['column']} < {r['limit']:g} {unit[r['column']]} | {r['a']:.1f} % | {r['b']:.1f} % | "
                     f"{r['only_a']} | {r['only_b']} | {r['p']:.3f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.paired", description=__doc__.split("\n\n")[0])
    ap.add_argument("a", help="an eval folder of one localizer and split, or its queries.csv; or a drift folder")
    ap.add_argument("b")
    ap.add_argument("--a-localizer", help="drift folders: A's localizer, where its folder holds several")
    ap.add_argument("--b-localizer", help="drift folders: B's localizer")
    args = ap.parse_args(argv)
    try:
        if _is_drift(args.a) or _is_drift(args.b):
            print(routes_table(paired_routes(args.a, args.b, args.a_localizer, args.b_localizer)))
        else:
            print(table(paired(args.a, args.b), args.a, args.b))
    except CvloopError as exc:
        print(f"python -m benchmarks.paired: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
