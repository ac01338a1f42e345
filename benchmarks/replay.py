"""Record an episode's fusion inputs once; replay them through particle-filter variants in seconds.

``cvloop run --fusion-log FILE.npz`` (or ``cvloop drift --fusion-logs``: each episode's ``fusion.npz``)
wraps the episode's fusion in a :class:`FusionRecorder`: every
odometry increment, every fix (its position, heading, confidence and probability map, the map
stored peak-normalised as float16) and the truth after each step go into one ``.npz`` (no pickle).
``cvloop replay FILE.npz ... --variant joint=false --variant yaw_sigma_deg=3`` runs the recorded
increments and fixes through :class:`sim.fusion.ParticleFilter` with the recorded run's
:class:`sim.fusion.FilterParams` (the defaults for a log that has none) and with each variant (changes
to them), over several filter seeds, and prints the errors against the recorded truth.

Besides the errors over all steps, each row has the errors where closed control's lane departures begin
(:func:`turn_stats`): the longitudinal error at each turn's entry (a 90 deg turn entered that far off leaves
the car that far off its new lane's centre, and at 0.7 m a wheel is over the edge) and the largest lateral
error on the road after it. With several logs, each variant also gets a row ``all`` pooled over the logs.

A replay is not a run: the fixes were computed from the recorded run's priors (the tile is cut around
its estimate) and, in closed control, the trajectory followed its estimate. It ranks filter variants on
the same fixes; a variant that wins is then measured with ``cvloop run`` / ``cvloop drift``.
"""

from __future__ import annotations

import dataclasses
import json
import zipfile
from pathlib import Path

import numpy as np

import frames
from errors import CvloopError
from interfaces import Fix, Pose
from sim.fusion import FilterParams, ParticleFilter
from sim.loop import LoopObserver
from sim.odometry import OdometryParams, OdometryStep

FORMAT = "cvloop-fusion-log/1"


class FusionRecorder(LoopObserver):
    """A loop observer that keeps the fusion's inputs (see :meth:`save`): each odometry increment, each fix
    the fusion took, and a particle filter's state just after its reset."""

    def __init__(self) -> None:
        self.incs: list[tuple[float, float, float, float]] = []  # forward, left, yaw, dt
        self.fixes: list[tuple[int, Fix]] = []  # (number of increments before it, fix)
        self.start = None
        self.filter_params: FilterParams | None = None

    def on_reset(self, fusion) -> None:
        """Clear; keep a particle filter's parameters and state (replay(seed=None) starts from it)."""
        self.incs, self.fixes, self.start, self.filter_params = [], [], None, None
        if isinstance(fusion, ParticleFilter):
            self.filter_params = fusion.p
            self.start = {"particles": np.column_stack([fusion.xy, fusion.yaw, fusion.scale, fusion.bias, fusion.w]),
                          "rng": json.dumps(fusion.rng.bit_generator.state)}

    def on_predict(self, inc: OdometryStep, dt_s: float) -> None:
        self.incs.append((inc.forward_m, inc.left_m, inc.yaw_rad, dt_s))

    def on_update(self, fix: Fix) -> None:
        self.fixes.append((len(self.incs), fix))

    def save(self, path: Path, rows: list, odometry: OdometryParams, meta: dict) -> None:
        """Write the log; ``rows`` are the episode's :class:`sim.loop.StepInfo` (row 0 the reset, row k the
        truth after the k-th increment). A particle filter's parameters go into the meta data (``filter``)."""
        if self.filter_params is not None:
            meta = {**meta, "filter": dataclasses.asdict(self.filter_params)}
        n = len(self.incs)
        truth = np.array([(*r.truth.xy, r.truth.yaw_rad) for r in rows[:n + 1]], float).reshape(-1, 3)
        dist = np.array([r.distance_m for r in rows[:n + 1]], float)
        S = max([f.prob.shape[0] for _, f in self.fixes if f.prob is not None], default=1)
        probs = np.zeros((len(self.fixes), S, S), np.float16)
        has_map = np.zeros(len(self.fixes), bool)
        geo = np.zeros((len(self.fixes), 5))
        sigma = np.array([np.nan if f.map_sigma_m is None else f.map_sigma_m for _, f in self.fixes], float)
        for i, (_, f) in enumerate(self.fixes):
            if f.prob is not None and f.tile_geo is not None and f.prob.shape == (S, S) and np.any(f.prob > 0):
                m = np.asarray(f.prob, np.float32)
                probs[i] = m / float(m.max())
                has_map[i] = True
                g = f.tile_geo
                geo[i] = (*g.center_xy, g.m_per_px, g.width, g.rotation_rad)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            path,
            format=np.array(FORMAT),
            meta=np.array(json.dumps(meta)),
            odometry=np.array(dataclasses.astuple(odometry), float),
            inc=np.array(self.incs, float).reshape(-1, 4),
            truth=truth,
            distance_m=dist,
            fix_at=np.array([k for k, _ in self.fixes], int),
            fix_pose=np.array([(*f.xy, f.yaw_rad, f.confidence) for _, f in self.fixes], float).reshape(-1, 4),
            fix_prob=probs,
            fix_has_map=has_map,
            fix_geo=geo,
            fix_map_sigma=sigma,
            **(
                {"start_particles": self.start["particles"], "start_rng": np.array(self.start["rng"])}
                if self.start
                else {}
            ),
        )


@dataclasses.dataclass
class FusionLog:
    meta: dict
    odometry: OdometryParams
    inc: np.ndarray  # [N, 4] forward m, left m, yaw rad, dt s
    truth: np.ndarray  # [N + 1, 3] x, y, yaw (row 0: the start)
    distance_m: np.ndarray  # [N + 1]
    fix_at: np.ndarray  # [F] the number of increments before each fix
    fix_pose: np.ndarray  # [F, 4] x, y, yaw, confidence
    fix_prob: np.ndarray  # [F, S, S] float16, peak-normalised (zeros where fix_has_map is False)
    fix_has_map: np.ndarray
    fix_geo: np.ndarray  # [F, 5] centre x, y, m_per_px, size, rotation
    start_particles: np.ndarray | None = None  # [n, 6] x, y, yaw, scale, bias, weight of the run's filter at its start
    start_rng: str | None = None  # the run's filter generator state (JSON)
    params: FilterParams = FilterParams()  # the run's filter (the defaults where the log does not say)
    fix_map_sigma: np.ndarray | None = None  # [F] each fix's own map smoothing, NaN where it gave none

    def fix(self, i: int) -> Fix:
        x, y, yaw, c = self.fix_pose[i]
        if not self.fix_has_map[i]:
            return Fix(np.array([x, y]), float(yaw), float(c))
        cx, cy, mpp, size, rot = self.fix_geo[i]
        geo = frames.TileGeoref((float(cx), float(cy)), float(mpp), int(size), int(size), float(rot))
        s = None if self.fix_map_sigma is None or np.isnan(self.fix_map_sigma[i]) else float(self.fix_map_sigma[i])
        return Fix(
            np.array([x, y]), float(yaw), float(c), self.fix_prob[i].astype(np.float32), tile_geo=geo, map_sigma_m=s
        )


def load_log(path: str | Path) -> FusionLog:
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["format"]) != FORMAT:
                raise CvloopError(f"{path}: not a {FORMAT} file (format {str(z['format'])!r})")
            meta = json.loads(str(z["meta"]))
            params = FilterParams(
                **{k: v for k, v in meta.get("filter", {}).items() if k in FilterParams.__dataclass_fields__}
            )
            return FusionLog(
                meta,
                OdometryParams(*map(float, z["odometry"])),
                z["inc"],
                z["truth"],
                z["distance_m"],
                z["fix_at"],
                z["fix_pose"],
                z["fix_prob"],
                z["fix_has_map"],
                z["fix_geo"],
                z["start_particles"] if "start_particles" in z else None,
                str(z["start_rng"]) if "start_rng" in z else None,
                params,
                z["fix_map_sigma"] if "fix_map_sigma" in z else None,
            )
    except FileNotFoundError:
        raise CvloopError(f"fusion log not found: {path}") from None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:  # damaged, cut short, foreign
        raise CvloopError(f"{path} is not a fusion log ({type(exc).__name__}: {exc})") from None


def replay(log: FusionLog, params: FilterParams | None = None, seed: int | None = 0) -> np.ndarray:
    """The filter's errors after every increment: [N, 3] (longitudinal m, lateral m, heading deg).

    ``seed``: the filter starts at the recorded start pose with its own generator; None starts it
    from the recorded run's filter state instead (its particles and generator), which reproduces that
    run's estimate exactly when ``params`` are the run's (maps stored as float16 aside).
    """
    params = log.params if params is None else params
    pf = ParticleFilter(log.odometry, params)
    x0, y0, yaw0 = log.truth[0]
    if seed is not None or log.start_particles is None:
        pf.reset(Pose(np.array([x0, y0]), float(yaw0)), np.random.default_rng(0 if seed is None else seed))
    else:
        if len(log.start_particles) != params.n_particles:
            raise CvloopError(
                f"the log's filter had {len(log.start_particles)} particles, the variant "
                f"{params.n_particles}: replay it with a seed"
            )
        pf.reset(Pose(np.array([x0, y0]), float(yaw0)), np.random.default_rng(0))
        pf.xy, pf.yaw, pf.scale, pf.bias, pf.w = (
            np.array(c) for c in (log.start_particles[:, :2], *log.start_particles[:, 2:].T)
        )
        pf.rng.bit_generator.state = json.loads(log.start_rng)
    errs = np.zeros((len(log.inc), 3))
    j = 0
    for k, (fwd, left, yaw, dt) in enumerate(log.inc):
        while j < len(log.fix_at) and log.fix_at[j] == k:
            pf.update(log.fix(j))
            j += 1
        pf.predict(OdometryStep(fwd, left, yaw), dt)
        est = pf.pose
        t = log.truth[k + 1]
        errs[k] = frames.pose_errors(est.xy, est.yaw_rad, t[:2], t[2])
    return errs


# Turns as turn_entries finds them in the truth, and what turn_stats reads there.
TURN_DEG = 40.0  # a turn: the heading changes by more than this ...
TURN_WITHIN_M = 15.0  # ... within this distance ahead
TURN_START_DEG = 5.0  # its entry: the last pose whose heading is still within this of the approach's
TURN_SPACING_M = 45.0  # one turn per this distance (a junction's turn is not found twice)
AFTER_TURN_M = (
    15.0,
    40.0,
)  # "after the turn": this far past the entry (a 90 deg turn of 8-15 m radius is 13-24 m long)
ENTRY_EDGE_M = 0.6  # turn_stats counts the entries with a longitudinal error over this


def turn_entries(truth: np.ndarray) -> np.ndarray:
    """Indices into ``truth`` [N, 3] (x, y, yaw) where a turn begins: the last pose whose heading is within
    TURN_START_DEG of the approach's, for each place where the heading changes by more than TURN_DEG within
    TURN_WITHIN_M; the next turn is looked for TURN_SPACING_M after one."""
    truth = np.asarray(truth, float)
    n = len(truth)
    if n < 2:
        return np.zeros(0, int)
    s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(truth[:, :2], axis=0).T))]
    ahead = np.searchsorted(s, s + TURN_WITHIN_M).clip(0, n - 1)
    turning = np.abs(frames.wrap_pi(truth[ahead, 2] - truth[:, 2])) > np.radians(TURN_DEG)
    out, k = [], 0
    while k < n - 1:
        if not turning[k]:
            k += 1
            continue
        j = k
        while j < ahead[k] and abs(frames.wrap_pi(truth[j, 2] - truth[k, 2])) <= np.radians(TURN_START_DEG):
            j += 1
        out.append(max(j - 1, k))
        k = max(int(np.searchsorted(s, s[k] + TURN_SPACING_M)), k + 1)
    return np.array(out, int)


def turn_stats(errs: list[np.ndarray], entries: list[np.ndarray], distance: list[np.ndarray]) -> dict[str, float]:
    """Over one or more replays (``errs[i]`` as :func:`replay` returns, row k the error at truth row k + 1;
    ``entries[i]`` from :func:`turn_entries` on that log's truth, ``distance[i]`` its odometer per truth row):
    the number of turns, the p90 of |longitudinal error| at their entries, the share of entries over
    ENTRY_EDGE_M, and the p90 over turns of the largest |lateral error| AFTER_TURN_M past the entry.
    NaN where no log has a turn."""
    at, after = [], []
    for e, ks, d in zip(errs, entries, distance):
        for k in ks:
            at.append(abs(e[max(k - 1, 0), 0]))
            a, b = np.searchsorted(d, d[k] + np.array(AFTER_TURN_M))
            lat = np.abs(e[max(a - 1, 0) : max(b - 1, 0), 1])
            if len(lat):
                after.append(lat.max())
    nan = float("nan")
    return {
        "turns": len(at),
        "turn_entry_longitudinal_p90_m": float(np.percentile(at, 90)) if at else nan,
        "turn_entries_over_edge": float(np.mean(np.array(at) > ENTRY_EDGE_M)) if at else nan,
        "after_turn_lateral_p90_m": float(np.percentile(after, 90)) if after else nan,
    }


def error_stats(errs: np.ndarray) -> dict[str, float]:
    a = np.abs(errs)
    pos = np.hypot(errs[:, 0], errs[:, 1])
    return {
        "position_median_m": float(np.median(pos)),
        "position_p95_m": float(np.percentile(pos, 95)),
        "position_max_m": float(pos.max()),
        "longitudinal_median_m": float(np.median(a[:, 0])),
        "longitudinal_p95_m": float(np.percentile(a[:, 0], 95)),
        "lateral_median_m": float(np.median(a[:, 1])),
        "lateral_p95_m": float(np.percentile(a[:, 1], 95)),
        "heading_median_deg": float(np.median(a[:, 2])),
    }


def parse_variant(text: str) -> dict:
    """``field=value,field=value`` over :class:`FilterParams` (booleans true/false): the changes, typed."""
    defaults = dataclasses.asdict(FilterParams())
    kw = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        name, sep, value = item.partition("=")
        if not sep or name not in defaults:
            raise CvloopError(f"variant {text!r}: {item!r} is not FIELD=VALUE with FIELD one of {sorted(defaults)}")
        kind = type(defaults[name])
        try:
            if kind is bool:
                if value.lower() not in ("true", "false"):
                    raise ValueError(value)
                kw[name] = value.lower() == "true"
            else:
                kw[name] = kind(value)
        except ValueError:
            raise CvloopError(f"variant {text!r}: {value!r} is not a {kind.__name__} for {name}") from None
    return kw


def compare(logs: dict[str, FusionLog], variants: dict[str, dict], seeds: int) -> list[dict]:
    """One row per (log, variant): each statistic of :func:`error_stats` and :func:`turn_stats` as its
    median over the filter seeds, and the worst seed's position p95; with two or more logs, also one row
    per variant with log ``all``: the statistics over every log's steps and turns together (per seed; the
    median over seeds), where a turn statistic has many more turns to go on than one log's five or so.
    A variant is changes to each log's own filter parameters."""
    entries = {lname: turn_entries(log.truth) for lname, log in logs.items()}
    rows = []
    for name, changes in variants.items():
        runs = {
            lname: [replay(log, dataclasses.replace(log.params, **changes), s) for s in range(seeds)]
            for lname, log in logs.items()
        }
        groups = [(lname, [lname]) for lname in logs] + ([("all", list(logs))] if len(logs) > 1 else [])
        for label, names in groups:
            per_seed = []
            for s in range(seeds):
                errs = [runs[n][s] for n in names]
                stats = error_stats(np.concatenate(errs))
                stats.update(turn_stats(errs, [entries[n] for n in names], [logs[n].distance_m for n in names]))
                per_seed.append(stats)
            row = {"log": label, "variant": name}
            row.update({k: float(np.median([p[k] for p in per_seed])) for k in per_seed[0]})
            row["position_p95_m_worst_seed"] = max(p["position_p95_m"] for p in per_seed)
            rows.append(row)
    return rows


def table(rows: list[dict], seeds: int) -> str:
    head = (
        f"| log | variant | position median / p95 (worst of {seeds} seeds) | longitudinal median / p95 | "
        f"lateral median / p95 | heading median | turns: entry \\|lon\\| p90 / share > {ENTRY_EDGE_M} m | "
        "after a turn: max \\|lat\\| p90 |\n|---|---|---|---|---|---|---|---|"
    )
    lines = [head]
    for r in rows:
        if r["turns"] > 0:
            entry = (
                f"{r['turn_entry_longitudinal_p90_m']:.2f} / {100 * r['turn_entries_over_edge']:.1f} % "
                f"({r['turns']:.0f})"
            )
            after = f"{r['after_turn_lateral_p90_m']:.2f}"
        else:
            entry, after = "no turn", "-"
        lines.append(
            f"| {r['log']} | {r['variant']} | {r['position_median_m']:.2f} / {r['position_p95_m']:.2f} "
            f"({r['position_p95_m_worst_seed']:.2f}) | {r['longitudinal_median_m']:.2f} / "
            f"{r['longitudinal_p95_m']:.2f} | {r['lateral_median_m']:.2f} / {r['lateral_p95_m']:.2f} | "
            f"{r['heading_median_deg']:.2f} | {entry} | {after} |"
        )
    return "\n".join(lines)


def log_names(paths: list[str]) -> list[str]:
    """A row name per log: its file name without ``.npz``, with as many of its folders in front as it takes
    to tell the logs apart (a drift run's logs are all ``fusion.npz``: ``seed3/fusion``)."""
    parts = [Path(p).with_suffix("").parts for p in paths]
    if len(set(map(tuple, parts))) < len(parts):
        raise CvloopError("a fusion log is named twice")
    k = 1
    while len({"/".join(q[-k:]) for q in parts}) < len(parts):
        k += 1
    return ["/".join(q[-k:]) for q in parts]


def replay_command(args) -> int:
    logs = {name: load_log(p) for name, p in zip(log_names(args.logs), args.logs)}
    variants = {"default": {}}  # each log's own filter
    for v in args.variant:
        variants[v] = parse_variant(v)
    if args.seeds < 1:
        raise CvloopError("--seeds must be at least 1")
    rows = compare(logs, variants, args.seeds)
    print(table(rows, args.seeds))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({"seeds": args.seeds, "rows": rows}, indent=2))
    return 0
