"""A training run's curves: ``curves.png`` beside its logs, redrawn by ``cvloop train`` at each validation;
``python -m localizer.curves RUN [RUN ...] --out PNG`` overlays several runs (``RUN``: a ``cvloop train --out``
folder with ``train_log.csv`` and, where the run validates, ``val_log.csv``).

Three panels over the training step: the validation score (heading < 1° plus lateral < 1 m, in percent points;
the best step starred, as ``best.json`` keeps it), the validation shares heading < 1° and lateral < 1 m, and the
training losses (pose L1, correlation triplet and, where the recipe has it, the heading-basin term), each a mean
over ``window`` steps of fresh pairs. Dotted verticals mark the steps where the learning rate changes.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

from errors import CvloopError

LOSSES = (("pose_l1", "pose L1", "-"), ("triplet", "triplet", "--"), ("triplet_basin", "heading-basin term", ":"))


def read_log(path: Path) -> dict[str, np.ndarray]:
    """The numeric columns of the CSV log ``path`` by name (rows sorted by their first column, the step); empty
    when the file is missing or has no rows."""
    if not path.is_file():
        return {}
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return {}
    cols = {k: np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows]) for k in rows[0]}
    order = np.argsort(cols["step"], kind="stable")
    return {k: v[order] for k, v in cols.items()}


def windowed(step: np.ndarray, values: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Means of ``values`` over consecutive windows of ``window`` training steps (1 … window, …), each placed at
    its window's last step; windows without a row are left out."""
    ends = np.ceil(step / window).astype(int) * window
    keys = np.unique(ends)
    return keys, np.array([np.nanmean(values[ends == k]) for k in keys])


def rate_changes(train: dict[str, np.ndarray]) -> list[float]:
    """The logged steps at which the learning rate differs from the row before (the recipe's drops)."""
    if "lr" not in train or len(train["lr"]) < 2:
        return []
    lr = train["lr"]
    return [float(s) for s, a, b in zip(train["step"][1:], lr[:-1], lr[1:]) if not np.isclose(a, b, rtol=1e-3)]


def plot_runs(runs: list[Path], path: Path, labels: list[str] | None = None, window: int = 250) -> Path:
    """Draw the curves of the training runs ``runs`` (folders) into ``path`` (PNG) and return it; ``labels``
    name the runs in the legend (default each folder's name). An error if a run has no ``train_log.csv``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = labels or [Path(r).name for r in runs]
    if len(labels) != len(runs):
        raise CvloopError(f"{len(labels)} labels for {len(runs)} runs")
    fig, (ax_score, ax_share, ax_loss) = plt.subplots(3, 1, figsize=(10, 9), sharex=True)
    for k, (run, label) in enumerate(zip(runs, labels)):
        run = Path(run)
        train, val = read_log(run / "train_log.csv"), read_log(run / "val_log.csv")
        if not train:
            raise CvloopError(f"{run}: no train_log.csv with rows (not a `cvloop train --out` folder?)")
        color = f"C{k}"
        for s in rate_changes(train):
            for ax in (ax_score, ax_share, ax_loss):
                ax.axvline(s, color=color, ls=":", lw=0.8)
        if val:
            ax_score.plot(val["step"], val["score"], "o-", color=color, ms=3, lw=1.2, label=label)
            best = int(np.argmax(val["score"]))  # the first best, as training keeps it
            ax_score.plot(val["step"][best], val["score"][best], "*", color=color, ms=12)
            ax_share.plot(val["step"], val["heading_within_1deg"], "o-", color=color, ms=3, lw=1.2,
                          label=f"{label}: heading < 1°")
            ax_share.plot(val["step"], val["lateral_within_1m"], "s--", color=color, ms=3, lw=1.0,
                          label=f"{label}: lateral < 1 m")
        for key, name, ls in LOSSES:
            if key in train:
                ax_loss.plot(*windowed(train["step"], train[key], window), ls=ls, color=color, lw=1.2,
                             label=f"{label}: {name}")
    ax_score.set_ylabel("val score (heading + lateral)")
    ax_share.set_ylabel("val share [%]")
    ax_loss.set_ylabel(f"training loss ({window}-step means)")
    ax_loss.set_xlabel("training step")
    for ax in (ax_score, ax_share, ax_loss):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, ncol=2)
    fig.suptitle("training curves (dotted: the learning rate changes; star: the best validation step)")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m localizer.curves", description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path, help="cvloop train --out folders")
    ap.add_argument("--out", type=Path, required=True, help="the PNG to write")
    ap.add_argument("--labels", help="comma-separated legend names, one per run (default: the folders' names)")
    ap.add_argument("--window", type=int, default=250, help="steps a training-loss mean spans (default 250)")
    args = ap.parse_args(argv)
    if args.window < 1:
        ap.error(f"--window must be at least 1, not {args.window}")
    labels = args.labels.split(",") if args.labels else None
    try:
        print(f"wrote {plot_runs(args.runs, args.out, labels, args.window)}")
    except CvloopError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
