"""A training run's curves (localizer.curves): the windowed loss means, the rate's drops and the drawn figure."""

import cv2
import numpy as np
import pytest

from errors import CvloopError
from localizer.curves import main, plot_runs, rate_changes, read_log, windowed


def _run(folder, steps=40, drop_at=30, val=True):
    """A run folder as `cvloop train` leaves it: a logged row every step, the rate dropped at ``drop_at``, a
    validation every 10 steps."""
    folder.mkdir(parents=True)
    rows = ["step,loss,pose_l1,triplet,lr"]
    rows += [f"{s},{10 - s / 10},{1 / s},{0.5 + 0.1 / s},{1e-4 if s < drop_at else 1e-5}" for s in range(1, steps + 1)]
    (folder / "train_log.csv").write_text("\n".join(rows) + "\n")
    if val:
        head = "step,score,heading_within_1deg,lateral_within_1m,longitudinal_within_1m,heading_median_deg," \
               "lateral_median_m,longitudinal_median_m"
        vals = [f"{s},{100 + s},{20 + s / 2},{80 + s / 2},5,2,0.3,8" for s in range(10, steps + 1, 10)]
        (folder / "val_log.csv").write_text("\n".join([head, *vals]) + "\n")
    return folder


def test_loss_means_span_windows_of_steps_and_the_rate_drop_is_found(tmp_path):
    steps, means = windowed(np.arange(1, 11, dtype=float), np.arange(1, 11, dtype=float), 5)
    assert steps.tolist() == [5, 10] and means.tolist() == [3.0, 8.0]
    train = read_log(_run(tmp_path / "a", drop_at=30) / "train_log.csv")
    assert train["step"].tolist() == list(range(1, 41)) and rate_changes(train) == [30.0]
    assert rate_changes({"step": np.array([1.0, 2.0]), "lr": np.array([1e-4, 1e-4])}) == []
    assert read_log(tmp_path / "missing.csv") == {}


def test_two_runs_are_drawn_into_one_figure_and_a_folder_without_a_log_is_an_error(tmp_path, capsys):
    a, b = _run(tmp_path / "a"), _run(tmp_path / "b", val=False)  # a run without validation has losses only
    png = plot_runs([a, b], tmp_path / "fig" / "curves.png", ["a", "b"], window=10)
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 500 and img.std() > 10  # a drawn figure, not a blank
    with pytest.raises(CvloopError, match="no train_log.csv"):
        plot_runs([tmp_path / "nothing"], tmp_path / "x.png")
    with pytest.raises(CvloopError, match="1 labels for 2 runs"):
        plot_runs([a, b], tmp_path / "x.png", ["a"])
    assert main([str(a), str(tmp_path / "nothing"), "--out", str(tmp_path / "y.png")]) == 2
    assert "no train_log.csv" in capsys.readouterr().err and not (tmp_path / "y.png").exists()
    assert main([str(a), "--out", str(tmp_path / "z.png")]) == 0 and (tmp_path / "z.png").is_file()
