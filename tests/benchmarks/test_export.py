"""A split exported as files (benchmarks.export): it reads back as the queries eval renders."""

import numpy as np
import pytest

from benchmarks.cli import main
from errors import CvloopError
from tests.localizer.test_query_splits import split_file  # noqa: F401  (the fixture)


def test_an_export_reads_back_as_the_queries_eval_renders(split_file, tmp_path, capsys):  # noqa: F811
    from benchmarks.eval import SplitSensors, render_query, select_queries
    from benchmarks.export import COLUMNS, read_export

    out = tmp_path / "ds"
    assert main(["export", "--split", str(split_file), "--n", "4", "--quiet", "--out", str(out)]) == 0
    import csv

    with (out / "index.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 and list(rows[0]) == list(COLUMNS)
    assert all((out / r["ground"]).is_file() and "/time" in r["ground"] for r in rows)  # world/time folders
    back = read_export(out)
    doc, queries, _ = select_queries(str(split_file), 4)
    sensors = SplitSensors(doc["times"])
    for (q, truth), spec in zip(back, queries):
        want, want_truth = render_query(sensors, spec, doc["shift_m"], doc["rot_deg"])
        assert np.array_equal(q.ground, want.ground) and np.array_equal(q.tile, want.tile)  # PNG is lossless
        assert np.allclose(q.prior_xy, want.prior_xy) and q.prior_yaw_rad == pytest.approx(want.prior_yaw_rad)
        assert np.allclose(truth.xy, want_truth.xy) and q.intrinsics == want.intrinsics and q.mount == want.mount
        assert q.tile_geo == want.tile_geo and q.search_range_m == want.search_range_m
    # An export into a folder that cannot be made: one line, exit 2.
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["export", "--split", str(split_file), "--n", "1", "--quiet", "--out", str(blocker / "ds")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot write to output folder" in err[0]
    with pytest.raises(CvloopError, match="not an exported dataset"):
        read_export(tmp_path)
