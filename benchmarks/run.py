"""``cvloop run``: one closed-loop episode per scenario route, recorded and summarised.

Writes into ``--out``: ``summary.json`` (the contract's schema, plus ``complete``), ``run.rrd``
(rerun), ``report.md`` and ``errors.png``, ``series.csv`` (per-step errors), ``groundtruth.tum`` /
``estimate.tum`` / ``odometry.tum`` (TUM trajectories for evo). The odometry-only baseline is the fix-free
track of the same odometry in the same run.
An interrupted or failed run still writes what it has, with ``"complete": false``.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from benchmarks.outputs import FLUSH_EVERY_S, flush_partial, fmt_number, summarise, table, write_outputs
from benchmarks.provenance import provenance
from benchmarks.render import out_dir
from errors import CvloopError, SimulationError, Stopped
from interfaces import Query
from localizer.base import ask, is_privileged
from localizer.base import reset as reset_localizer
from localizer.registry import make_localizer
from sim.loop import StepInfo
from sim.scenario import ControlMode, Scenario


def run_episode(scenario: Scenario, localizer="classical", seed: int | None = None, out: Path | None = None,
                progress: bool = True, record: bool = True, fusion_log: Path | None = None,
                route_edges=None) -> dict:
    """Run one episode of ``scenario`` (its changes made before: ``load_scenario(name).replace(...)``) and
    write its outputs into ``out`` (if given); returns the summary.

    ``localizer`` is a name (see :mod:`localizer.registry`) or an object with the Localizer protocol;
    ``record=False`` leaves out the rerun recording; ``fusion_log`` (a ``.npz`` path) records the fusion's
    inputs for :mod:`benchmarks.replay` (written even when the episode stops early); ``route_edges`` a stored
    route to drive instead of the one the seed plans (see :func:`read_route`). The loop core
    (:class:`sim.loop.LoopCore`) asks for a fix with a :class:`~interfaces.Query`; the truth stays here
    and reaches a privileged localizer (the oracle) only, through :func:`localizer.base.ask`.
    """
    ep = Episode(scenario, localizer, seed, out, fusion_log, route_edges)
    stop = None  # the interrupt that ended the run, raised again once its outputs are written
    try:
        ep.drive(progress, record)
        ep.status["complete"] = True
    except KeyboardInterrupt as exc:
        ep.status["error"] = "interrupted" if not isinstance(exc, Stopped) else f"stopped by signal {exc.signum}"
        stop = exc
    except SimulationError as exc:
        ep.status["error"] = str(exc)
    except CvloopError as exc:  # e.g. a route the network cannot provide: recorded, then raised as it is
        ep.status["error"] = str(exc)
        raise
    finally:
        summary = ep.finish()
    if stop is not None:
        raise stop
    if ep.status["error"]:
        raise SimulationError(f"{ep.status['error']} (partial results written, marked incomplete)")
    return summary


class Episode:
    """One episode being run: the loop core, the localizer, the step records and timings so far, and where
    they go (``out``, the rerun recording, the fusion log)."""

    def __init__(self, sc: Scenario, localizer, seed: int | None, out: Path | None, fusion_log: Path | None,
                 route_edges) -> None:
        from sim.loop import LoopCore

        self.sc, self.out, self.fusion_log = sc, out, fusion_log
        self.seed = sc.seed if seed is None else seed
        self.spec = localizer if isinstance(localizer, str) else localizer.name
        self.loc = make_localizer(localizer, seed=self.seed) if isinstance(localizer, str) else localizer
        self.fusion_rec = None
        if fusion_log is not None:
            from benchmarks.replay import FusionRecorder

            self.fusion_rec = FusionRecorder()
        self.core = LoopCore(sc, images="on_fix", observers=[self.fusion_rec] if self.fusion_rec else [],
                             route_edges=tuple(route_edges) if route_edges is not None else None)
        self.recorder = None
        self.bar = None
        self.steps: list[StepInfo] = []
        self.loc_ms: list[float] = []
        self.step_ms: list[float] = []
        self.status = {"complete": False, "error": None}

    def drive(self, progress: bool, record: bool) -> None:
        """The loop until the route ends: each due fix asked of the localizer and handed to the core; the
        summary and series flushed every ``FLUSH_EVERY_S``."""
        core, out = self.core, self.out
        obs, info = core.reset(np.random.default_rng(self.seed))
        reset_localizer(self.loc)
        self.steps.append(info)
        if out is not None and record:
            from benchmarks.rrlog import RunRecorder

            sat = core.satellite
            self.recorder = RunRecorder(out / "run.rrd", sat.map, sat.map_georef,
                                        closed=self.sc.control.mode is ControlMode.CLOSED)
        self.bar = tqdm(total=round(core.route.length_m), unit="m", disable=not progress,
                        desc=f"{self.sc.name}/{self.loc.name}")
        flushed = time.monotonic()
        i = 0
        while True:
            fix = q = None
            if obs.fix_due:
                q = core.query(obs)
                t0 = time.perf_counter()
                fix = ask(self.loc, q, info.truth)
                self.loc_ms.append((time.perf_counter() - t0) * 1000.0)
            truth_asked = info.truth
            t0 = time.perf_counter()
            obs, info, done = core.step(fix)
            self.step_ms.append((time.perf_counter() - t0) * 1000.0)
            i += 1
            self.steps.append(info)
            if self.recorder is not None:
                _record(self.recorder, core, i, info, q, fix, truth_asked)
            self.bar.update(max(0, round(info.distance_m) - self.bar.n))
            if done:
                return
            if out is not None and time.monotonic() - flushed > FLUSH_EVERY_S:
                flush_partial(out, self.summary(), self.steps)
                flushed = time.monotonic()

    def summary(self) -> dict:
        """The summary of the steps so far (``summary.json``'s content)."""
        sc, core = self.sc, self.core
        summary = summarise(sc, self.loc.name, self.seed, self.steps, core.counts, self.loc_ms, self.step_ms,
                            self.status)
        summary["control_mode"] = sc.control.mode
        summary["privileged"] = is_privileged(self.loc)
        summary["world_summary"] = core.world.summary()
        # Wall-clock figures live in "timing" only: the rest of the summary is a function of the command.
        summary["timing"]["world_build_s"] = summary["world_summary"].pop("build_s", None)
        summary["timing"]["peak_rss_mb"] = peak_rss_mb()
        route = {"edges": list(core.route.edges), "length_m": core.route.length_m} if core.route else None
        summary["provenance"] = provenance([self.spec], sc, localizer=self.spec, seeds={"episode": self.seed},
                                           route=route)
        if core.events is not None:
            summary["control"] = core.events.as_dict()
        return summary

    def finish(self) -> dict:
        """Close the progress bar and the core; write the outputs and the fusion log; the summary."""
        if self.bar is not None:
            self.bar.close()
        summary = self.summary()
        self.core.close()
        if self.out is not None:
            write_outputs(self.out, summary, self.steps, self.recorder)
        if self.fusion_rec is not None and self.steps:
            sc = self.sc
            meta = {"scenario": sc.name, "localizer": self.loc.name, "seed": self.seed,
                    "fusion": sc.localization.fusion, "control": sc.control.mode, "complete": self.status["complete"]}
            self.fusion_rec.save(Path(self.fusion_log), self.steps, self.core.odometry.params, meta)
        return summary


def peak_rss_mb() -> float | None:
    """This process's peak resident memory so far [MiB] (None where the platform does not say)."""
    try:
        import resource
    except ImportError:
        return None
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return round(kb / (1024.0 * 1024.0) if sys.platform == "darwin" else kb / 1024.0, 1)  # bytes on macOS


def _record(recorder, core, i: int, info: StepInfo, q: Query | None, fix, truth_asked) -> None:
    """One step into the rerun recording: the fix (its query's images and map, the truth when it was asked)
    where there was one, the errors and tracks, and the particles after a fix."""
    if fix is not None:
        recorder.fix(q.ground, q.tile, q.tile_geo, fix.prob, q.prior_xy, fix.xy, truth_asked.xy, bool(info.fix_applied))
    recorder.step(i, info.time_s, info.errors, info.odometry_errors, info.truth.xy, info.odometry_only.xy,
                  info.estimate.xy, info.control)
    if fix is not None and core.particles_xy() is not None:
        recorder.particles(core.particles_xy())


def read_route(path: str | Path) -> list[str]:
    """The edges of a stored route: a run's ``summary.json`` (its ``provenance.route.edges``), or a JSON file
    holding a list of edge ids or ``{"edges": [...]}``."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise CvloopError(f"route file not found: {path}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CvloopError(f"route file {path} is not JSON ({exc})") from None
    if isinstance(doc, dict) and "provenance" in doc:
        doc = (doc["provenance"] or {}).get("route") or {}
    edges = doc.get("edges") if isinstance(doc, dict) else doc
    if not isinstance(edges, list) or not edges or not all(isinstance(e, str) for e in edges):
        raise CvloopError(f"route file {path}: no list of edge ids (a summary.json, [ids] or {{\"edges\": [ids]}})")
    return edges


def run_command(args) -> int:
    from scenarios import load_scenario

    sc = load_scenario(args.scenario).with_world(args.world)
    out = out_dir(args.out)
    name = args.localizer or sc.localization.localizer
    seed = sc.seed if args.seed is None else args.seed
    loc = make_localizer(name, seed=seed)  # built once, before the world: a bad name fails at once
    overrides = {}
    if args.route_m:
        overrides["route"] = {"length_m": args.route_m}
    if args.fusion:
        overrides["localization"] = {"fusion": args.fusion}
    if args.control:
        overrides["control"] = {"mode": args.control}
    sc = sc.replace(**overrides)
    print(f"building world {sc.world} ...", flush=True)
    try:
        summary = run_episode(sc, loc, seed=seed, out=out, progress=not args.quiet,
                              fusion_log=Path(args.fusion_log) if args.fusion_log else None,
                              route_edges=read_route(args.route) if args.route else None)
    except KeyboardInterrupt:
        print(f"interrupted: partial results in {out} (summary.json marked incomplete)")
        raise
    print(table(summary))
    print(f"drift reduction {fmt_number(summary['drift_reduction'])} (APE RMSE ratio); fixes {summary['fixes']}; "
          f"outputs in {out}")
    if not summary["complete"]:
        raise CvloopError("the run did not complete")
    return 0
