"""The overfit check (``cvloop train --overfit N``, localizer.overfit): fixed pairs, periodic evaluations of
the paper's pipeline on those same pairs, the figures printed and written."""

import json
import math

from benchmarks.cli import main
from tests.localizer.test_train import _config


def test_the_overfit_check_trains_on_fixed_pairs_and_writes_its_evaluations(tmp_path, capsys):
    out = tmp_path / "of"
    assert main(["train", "--config", _config(tmp_path, 100), "--overfit", "4", "--minutes", "0.1",
                 "--overfit-shift-m", "0", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "overfit 4 pairs, step " in printed and "NOT reached (95 % on both)" in printed
    header, *rows = (out / "overfit.csv").read_text().splitlines()
    cols = header.split(",")
    assert cols[:3] == ["step", "wall_s", "loss"] and len(rows) >= 2
    first, last = (dict(zip(cols, r.split(","))) for r in (rows[0], rows[-1]))
    assert first["step"] == "0" and int(last["step"]) > 0 and math.isfinite(float(last["loss"]))
    assert first["prior_heading_within_1deg"] == last["prior_heading_within_1deg"]  # the same pairs each time
    doc = json.loads((out / "overfit.json").read_text())
    assert doc["n"] == 4 and doc["reached"] is False and doc["step"] == int(last["step"])
    assert json.loads((out / "config.json").read_text())["overfit"] == {"n": 4, "minutes": 0.1, "shift_m": 0.0,
                                                                         "rot_deg": 10.0}
    assert (out / "overfit_model.pt").stat().st_size > 10_000
