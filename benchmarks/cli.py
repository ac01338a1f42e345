"""``cvloop``: one console script with a subcommand per job.

User errors (:class:`errors.CvloopError`) print one line, ``cvloop: error: ...``, and exit 2;
no traceback. Each subcommand is also reachable as ``python -m benchmarks.cli SUBCOMMAND``.
"""

from __future__ import annotations

import argparse
import signal
import sys

from errors import CvloopError, Stopped


def _lazy(module: str, function: str):
    """A subcommand handler that imports its module only when it runs (fast ``--help``)."""

    def handler(args) -> int:
        import importlib

        return getattr(importlib.import_module(module), function)(args)

    return handler


_render = _lazy("benchmarks.render", "render_command")
_run = _lazy("benchmarks.run", "run_command")
_regress = _lazy("benchmarks.regress", "regress_command")
_bench = _lazy("benchmarks.bench", "bench_command")
_eval = _lazy("benchmarks.eval", "eval_command")
_train = _lazy("localizer.train", "train_command")
_sweep = _lazy("benchmarks.sweep", "sweep_command")
_drift = _lazy("benchmarks.drift", "drift_command")
_replay = _lazy("benchmarks.replay", "replay_command")
_compare = _lazy("benchmarks.compare", "compare_command")
_export = _lazy("benchmarks.export", "export_command")


def _number(kind, lo: float, what: str, strict: bool = False):
    """An argparse type: ``kind`` (int or float) at least ``lo`` (above it when ``strict``); anything else is
    argparse's one-line usage error (exit 2) naming the option."""

    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
        if v < lo or (strict and v == lo) or (kind is float and v != v):
            raise argparse.ArgumentTypeError(f"{text} is not {what}")
        return v

    parse.__name__ = what
    return parse


SEED = _number(int, 0, "a seed >= 0")
COUNT = _number(int, 1, "a count >= 1")
STEPS = _number(int, 0, "a step count >= 0")
METRES = _number(float, 0.0, "a length > 0 [m]", strict=True)
MINUTES = _number(float, 0.0, "a time > 0 [min]", strict=True)
WIDTH = _number(float, 0.0, "a width >= 0")


def _run_parser(sub) -> None:
    """``cvloop run``'s options."""
    r = sub.add_parser("run", help="the main job: one closed-loop episode per scenario route")
    r.add_argument("--scenario", default=None, help="scenario name or .toml path (default: default)")
    r.add_argument("--world", default=None, help="world spec overriding the scenario's")
    r.add_argument("--localizer", default=None,
                   help="odometry | oracle | classical | seed | seed-gp | seed-nounc | lm | a .pt checkpoint | "
                        "module.path:factory[?k=v&...] | an installed plugin (entry points crossview_loop.localizers), "
                        "or two joined by '+' (seed+classical: their maps multiplied) (default: the scenario's)")
    r.add_argument(
        "--fusion", default=None, choices=["replace", "filter"], help="estimate update (default: the scenario's)"
    )
    r.add_argument("--control", default=None, choices=["open", "closed"], help="who drives (default: the scenario's)")
    r.add_argument("--seed", type=SEED, default=None, help="episode seed (default: the scenario's)")
    r.add_argument("--route-m", type=METRES, default=None, help="route length [m] (default: the scenario's)")
    r.add_argument("--route", default=None, metavar="FILE",
                   help="drive a stored route: a run's summary.json, or a JSON list of edge ids")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument("--out", default="runs/run", help="output folder (default: runs/run)")
    r.add_argument(
        "--fusion-log",
        default=None,
        metavar="FILE.npz",
        help="also record the fusion's inputs (odometry, fixes with their maps, truth) for cvloop replay",
    )
    _device_arg(r)
    r.set_defaults(func=_run)


def _regress_parser(sub) -> None:
    """``cvloop regress``'s options."""
    g = sub.add_parser("regress", help="small fixed benchmark vs the committed baseline (exit 1 on a regression)")
    g.add_argument("--baseline", default=None, help="baseline JSON (default: benchmarks/baselines/regress.json)")
    g.add_argument("--update", action="store_true", help="rewrite the baseline's values from this run")
    g.add_argument("--workers", type=COUNT, default=1, help="worker processes for its episodes (one libsumo each)")
    g.add_argument("--quiet", action="store_true")
    g.set_defaults(func=_regress)


def _train_parser(sub) -> None:
    """``cvloop train``'s options."""
    t = sub.add_parser("train", help="train the seed model on simulator data (torchrun for DDP)")
    t.add_argument("--config", default="cpu", help="cpu | paper | a TOML file with [model] and [train]")
    t.add_argument("--out", required=True)
    t.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pt")
    t.add_argument("--until", type=COUNT, default=None, help="stop (with a checkpoint) after this step")
    t.add_argument(
        "--overfit",
        type=COUNT,
        default=None,
        metavar="N",
        help="the overfit check: train on N fixed pairs only and print how many the paper's pipeline "
        "localises (heading < 1 deg, lateral / longitudinal < 1 m); writes overfit.csv / .json",
    )
    t.add_argument("--minutes", type=MINUTES, default=30.0, help="with --overfit: the time limit (default 30)")
    t.add_argument("--overfit-shift-m", type=WIDTH, default=20.0, metavar="M",
                   help="with --overfit: the pairs' priors within +-M m (default 20, the paper's; 0: heading alone)")
    t.add_argument("--overfit-rot-deg", type=WIDTH, default=10.0, metavar="D",
                   help="with --overfit: the pairs' priors within +-D deg (default 10, the paper's)")
    _device_arg(t)
    t.add_argument("--quiet", action="store_true")
    t.set_defaults(func=_train)


def _device_arg(p) -> None:
    p.add_argument("--device", default=None, help="where the seed model runs: cpu (default), cuda, cuda:N "
                   "(also $CVLOOP_DEVICE, which worker processes inherit)")


def _eval_parser(sub) -> None:
    """``cvloop eval``'s options."""
    e = sub.add_parser("eval", help="the paper's single-query protocol on a stored split -> metrics.json")
    e.add_argument(
        "--localizer",
        default="classical",
        help="odometry | oracle | classical | seed | seed-gp | seed-nounc | lm | seed+classical (maps "
        "multiplied, localizer/combined.py) | a .pt checkpoint | module.path:factory[?k=v&...] | an "
        "installed plugin, or a comma-separated list "
        "(then one metrics.json per localizer and split under --out and a combined table.md)",
    )
    e.add_argument("--checkpoint", default=None, help="a trained seed model's checkpoint (overrides --localizer)")
    e.add_argument("--split", default="test2", help="test1 | test2 | path to a split file, or a comma-separated list")
    e.add_argument(
        "--world",
        default=None,
        help="only the split's queries on this world, or, for a world not in the "
        "split, queries drawn on it by the paper's protocol (see --query-seed)",
    )
    e.add_argument(
        "--n",
        type=COUNT,
        default=None,
        help="N queries, spread evenly over the split's worlds (default: all; 100 on a world of one's own)",
    )
    e.add_argument(
        "--query-seed",
        type=SEED,
        default=0,
        help="with --world W not among the split's worlds: the seed its queries are drawn from",
    )
    e.add_argument(
        "--truth-lateral-m",
        type=float,
        default=0.0,
        metavar="M",
        help="move every truth M m sideways (+ left) off its lane centre, the prior offset kept",
    )
    e.add_argument("--quiet", action="store_true")
    e.add_argument("--out", default="runs/eval")
    _device_arg(e)
    e.set_defaults(func=_eval)


def _sweep_parser(sub) -> None:
    """``cvloop sweep``'s options."""
    w = sub.add_parser("sweep", help="prior stress tests (the paper's rotation-noise and search-range tables)")
    w.add_argument("--kind", required=True, choices=["rotation", "range"])
    w.add_argument(
        "--localizers", default="classical", help="comma-separated localizer names or plugin specs (default: classical)"
    )
    w.add_argument("--splits", default="test1,test2", help="comma-separated splits (default: test1,test2)")
    w.add_argument("--values", default=None, help="comma-separated full widths [deg or m] (default: the paper's)")
    w.add_argument("--world", default=None, help="only the splits' queries on this world")
    w.add_argument("--n", type=COUNT, default=100, help="queries per split and value (default 100)")
    w.add_argument("--seed", type=SEED, default=0, help="seed of the redrawn priors")
    w.add_argument("--workers", type=COUNT, default=1, help="worker processes (one libsumo / model each)")
    w.add_argument("--ray", default=None, metavar="ADDRESS", help="run the tasks on Ray ('local': a local instance)")
    w.add_argument("--quiet", action="store_true")
    w.add_argument("--out", default="runs/sweep")
    w.set_defaults(func=_sweep)


def _drift_parser(sub) -> None:
    """``cvloop drift``'s options."""
    d = sub.add_parser("drift", help="drift benchmark: scenarios x odometry presets x localizers x fusion modes")
    d.add_argument("--scenarios", default="default,suburb,highway,osm", help="comma-separated scenario names")
    d.add_argument("--odometry", default="good,consumer,poor", help="comma-separated odometry presets")
    d.add_argument(
        "--localizers",
        default="odometry,classical",
        help="comma-separated localizer names or plugin specs (module.path:factory[?k=v&...])",
    )
    d.add_argument("--fusion", default="replace,filter", help="comma-separated fusion modes")
    d.add_argument("--route-m", type=METRES, default=None, help="route length [m] (default: each scenario's)")
    d.add_argument("--seed", type=SEED, default=0, help="first route seed")
    d.add_argument("--seeds", type=COUNT, default=1, help="routes per combination (seeds seed .. seed+K-1)")
    d.add_argument("--control", default="open", choices=["open", "closed"], help="who drives (default: open)")
    d.add_argument("--workers", type=COUNT, default=1, help="worker processes (one libsumo each)")
    d.add_argument("--ray", default=None, metavar="ADDRESS", help="run the episodes on Ray ('local': a local instance)")
    d.add_argument("--no-rrd", action="store_true", help="skip the rerun recordings (they are ~7 MB per km)")
    d.add_argument(
        "--fusion-logs",
        action="store_true",
        help="also record each episode's fusion inputs (its folder's fusion.npz, about 4 MB per km) for cvloop replay",
    )
    d.add_argument("--quiet", action="store_true")
    d.add_argument("--out", default="runs/drift")
    _device_arg(d)
    d.set_defaults(func=_drift)


def _replay_parser(sub) -> None:
    """``cvloop replay``'s options."""
    y = sub.add_parser("replay", help="replay recorded fusion logs (cvloop run --fusion-log) through filter variants")
    y.add_argument("logs", nargs="+", help="fusion logs (.npz)")
    y.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="FIELD=VALUE[,FIELD=VALUE]",
        help="changes to each log's own FilterParams, one variant per flag (the run's filter is always the first row)",
    )
    y.add_argument("--seeds", type=COUNT, default=5, help="filter seeds per log and variant (default: 5)")
    y.add_argument("--out", default=None, help="also write the rows as JSON here")
    y.set_defaults(func=_replay)


def _compare_parser(sub) -> None:
    """``cvloop compare``'s options."""
    c = sub.add_parser("compare", help="localizers against each other over run and drift folders (a leaderboard)")
    c.add_argument("dirs", nargs="+", metavar="DIR", help="cvloop run or cvloop drift output folders")
    c.add_argument("--out", default="runs/compare")
    c.set_defaults(func=_compare)


def _export_parser(sub) -> None:
    """``cvloop export``'s options."""
    x = sub.add_parser("export", help="a split's queries as an on-disk dataset (images + index.csv)")
    x.add_argument("--split", default="test2", help="test1 | test2 | a split file (default test2)")
    x.add_argument("--world", default=None, help="as cvloop eval --world (a world of one's own draws its queries)")
    x.add_argument("--n", type=COUNT, default=None, help="N queries spread over the split's worlds (default: all)")
    x.add_argument("--query-seed", type=SEED, default=0, help="the seed of queries drawn on a world of one's own")
    x.add_argument("--quiet", action="store_true")
    x.add_argument("--out", required=True)
    x.set_defaults(func=_export)


def _bench_parser(sub) -> None:
    """``cvloop bench``'s options."""
    b = sub.add_parser("bench", help="speed of renderer, env step and localizers -> speed.json")
    b.add_argument("--out", default="runs/bench")
    b.add_argument("--scenario", default="default")
    b.add_argument("--world", default=None)
    b.add_argument("--threads", type=COUNT, default=1, help="numba, OpenCV and torch threads (default 1: one core)")
    b.add_argument("--n", type=COUNT, default=100, help="repetitions per timing")
    b.add_argument("--config", default="cpu",
                   help="seed model configuration (model_query) and training recipe (train_samples_per_s): "
                   "cpu | paper | a TOML file")
    b.add_argument("--queries", type=COUNT, default=3, help="queries timed in model_query (after one warm-up)")
    b.add_argument("--model-only", action="store_true", help="measure model_query and train_samples_per_s alone")
    b.add_argument("--train-steps", type=COUNT, default=6, help="training steps timed in train_samples_per_s")
    b.add_argument("--train-procs", type=COUNT, default=1,
                   help="DDP processes (gloo) sharing the batch and --threads in train_samples_per_s (default 1)")
    b.set_defaults(func=_bench)


def _render_parser(sub) -> None:
    """``cvloop render``'s options."""
    r = sub.add_parser("render", help="one ground image and one satellite tile (or the whole map with --map)")
    r.add_argument("--scenario", default=None, help="scenario name or .toml path (default: default)")
    r.add_argument("--world", default=None, help="world spec overriding the scenario's, e.g. grid:seed=3")
    r.add_argument("--seed", type=SEED, default=None, help="seed of route and traffic (default: the scenario's)")
    r.add_argument("--step", type=STEPS, default=0, help="simulation steps (0.1 s each) driven before rendering")
    r.add_argument("--route-m", type=METRES, default=None, help="ego route length [m] (default: the scenario's)")
    r.add_argument("--tile-px", type=COUNT, default=512, help="tile size [px]")
    r.add_argument("--paper", action="store_true", help="paper resolution ground image (256x1024)")
    r.add_argument("--map", action="store_true", help="also write map.png: the whole world overhead, route drawn")
    r.add_argument("--out", required=True, help="output folder")
    r.set_defaults(func=_render)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cvloop", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    for add in (_run_parser, _regress_parser, _train_parser, _eval_parser, _sweep_parser, _drift_parser,
                _replay_parser, _compare_parser, _export_parser, _bench_parser, _render_parser):
        add(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    from benchmarks.machine import pin_allocator

    args = build_parser().parse_args(argv)
    if getattr(args, "device", None):
        import os

        os.environ["CVLOOP_DEVICE"] = args.device  # read where a seed model is built, worker processes included
    pin_allocator()
    previous = _stop_on_signals()
    try:
        return int(args.func(args) or 0)
    except CvloopError as exc:
        print(f"cvloop: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        signum = exc.signum if isinstance(exc, Stopped) else signal.SIGINT
        print(f"cvloop: stopped by {signal.Signals(signum).name}", file=sys.stderr)
        return 128 + int(signum)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _stop_on_signals() -> dict:
    """SIGTERM and SIGHUP (what ``timeout``, schedulers and ``kill`` send) end a command as SIGINT does: a
    :class:`errors.Stopped` raised where the command is, so that what it measured is written. Returns the
    handlers it replaced (none outside the main thread, where Python takes no signal handlers)."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        return {}

    def stop(signum, frame):
        raise Stopped(signum)

    return {sig: signal.signal(sig, stop) for sig in (signal.SIGTERM, signal.SIGHUP)}


if __name__ == "__main__":
    sys.exit(main())
