"""cvloop eval: a stopped evaluation keeps what it measured and the same command resumes it; each logged row names its
split query, and the metrics are kept per world."""

import json

import pytest

from benchmarks.cli import main
from benchmarks.eval import QUERY_LOG
from tests.benchmarks.test_plugins import _records, plugin  # noqa: F401  (the fixture)
from tests.localizer.test_query_splits import split_file  # noqa: F401  (the fixture)


def _errors(m: dict) -> dict:
    """The error statistics, to 1e-6 (the log holds 9 digits; the sums run in another order)."""
    return json.loads(json.dumps({k: m[k] for k in ("n", "lateral_m", "longitudinal_m", "heading_deg", "position_m")}),
                      parse_float=lambda x: round(float(x), 6))


def test_an_evaluation_cut_short_asks_only_the_queries_its_log_lacks(plugin, split_file, tmp_path):  # noqa: F811
    spec = f"snoop_loc:make?log={plugin}&offset_m=0.7"
    argv = ["eval", "--localizer", spec, "--split", str(split_file), "--quiet", "--out", str(tmp_path / "e")]
    assert main(argv) == 0
    full = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert full["complete"] and full["n"] == 8 and len(_records(plugin)) == 8
    log = tmp_path / "e" / QUERY_LOG
    lines = log.read_text().splitlines()
    assert len(lines) == 2 + 8 and lines[0].startswith("# request: ")
    # As a kill leaves it: five queries logged and the sixth cut off mid-line.
    log.write_text("\n".join(lines[:7]) + "\n" + lines[7][:5])
    plugin.unlink()
    assert main(argv) == 0
    assert len(_records(plugin)) == 3  # only the queries the log did not hold were asked again
    again = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert again["complete"] and _errors(again) == _errors(full)
    # Another request (another offset) does not reuse the log.
    plugin.unlink()
    assert main([*argv[:2], spec.replace("0.7", "0.2"), *argv[3:]]) == 0
    assert len(_records(plugin)) == 8


def test_a_stopped_eval_writes_what_it_measured_and_the_same_command_ends_it(
    plugin, split_file, tmp_path, capsys  # noqa: F811
):
    out = tmp_path / "e"
    spec = f"snoop_loc:stops_once?log={plugin}&flag={tmp_path / 'stopped'}"
    argv = ["eval", "--localizer", spec, "--split", str(split_file), "--quiet", "--out", str(out)]
    assert main(argv) == 128 + 15
    assert "stopped by SIGTERM" in capsys.readouterr().err
    part = json.loads((out / "metrics.json").read_text())
    assert part["complete"] is False and part["n"] == 3
    plugin.unlink()
    assert main(argv) == 0  # the same command: the 3 logged queries are kept, the other 5 asked
    done = json.loads((out / "metrics.json").read_text())
    assert done["complete"] and done["n"] == 8 and len(_records(plugin)) == 5


def test_a_checkpoint_of_an_ablation_brings_the_papers_row_of_that_ablation_into_the_table(split_file):  # noqa: F811
    from benchmarks.eval import ablation_of, evaluate, paper_table
    from localizer.registry import CHECKPOINT_DIR

    gp, nounc, full = (str(CHECKPOINT_DIR / f) for f in ("seed-gp-cpu.pt", "seed-nounc-cpu.pt", "seed-cpu.pt"))
    assert (ablation_of(gp), ablation_of(nounc), ablation_of(full), ablation_of("classical")) == (
        "seed-gp", "seed-nounc", None, None)
    m = evaluate("odometry", str(split_file), n=2, progress=False)
    plain = paper_table([m], ["checkpoint-cand"], paper=True)
    marked = paper_table([m], ["checkpoint-cand"], paper=True, ablations={"seed-gp"})
    assert "seed-gp (paper, KITTI)" not in plain and "seed (paper, KITTI)" in plain
    assert "seed-gp (paper, KITTI)" in marked and "seed-nounc (paper, KITTI)" not in marked


def test_each_logged_row_joins_its_split_query_and_the_worlds_are_kept_apart(tmp_path):
    """The queries are asked grouped by world (sorted), not in the split's order: the log's ``query`` column and
    ``by_world`` must still name each error's own query and world. The odometry localizer answers the prior, so
    each error is its query's stored prior offset."""
    import csv

    import numpy as np

    from localizer.query_splits import load_split, make_split, save_split
    from tests.worlds import SMALL

    other = "grid:seed=6,blocks=2,block_m=100"  # listed first, asked second (its spec sorts after SMALL's)
    queries = make_split("test2", 6, seed=3, worlds=[other, SMALL])
    path = save_split(tmp_path / "two.json", "test2", queries, "make_split(test2, 6, seed=3)", 3, 20.0, 10.0)
    out = tmp_path / "e"
    assert main(["eval", "--localizer", "odometry", "--split", str(path), "--quiet", "--out", str(out)]) == 0
    doc = load_split(str(path))
    rows = [r for r in csv.DictReader(line for line in (out / QUERY_LOG).read_text().splitlines()[1:])]
    assert sorted(int(r["query"]) for r in rows) == list(range(6))
    assert [int(r["query"]) for r in rows] != list(range(6))  # asked out of the split's order
    for r in rows:
        q = doc["queries"][int(r["query"])]
        assert float(r["longitudinal_m"]) == pytest.approx(q.d_lon_m, abs=1e-6)
        assert float(r["lateral_m"]) == pytest.approx(q.d_lat_m, abs=1e-6)
        assert abs(float(r["heading_deg"])) == pytest.approx(abs(q.d_yaw_deg), abs=1e-6)
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["by_world"]) == {q.world for q in doc["queries"]}
    for spec, b in m["by_world"].items():
        mine = [q for q in doc["queries"] if q.world == spec]
        assert b["n"] == len(mine)
        assert b["lateral_m"]["median"] == pytest.approx(np.median([abs(q.d_lat_m) for q in mine]), abs=1e-6)
        assert b["heading_deg"]["within"]["5"] == pytest.approx(100.0 * np.mean([abs(q.d_yaw_deg) < 5 for q in mine]))
    assert all(spec in (out / "table.md").read_text() for spec in m["by_world"])


def test_split_files_of_one_splits_name_keep_a_column_each(split_file, tmp_path):  # noqa: F811
    """Two probe files both of split test2: named by their files in the table, not merged into one column."""
    import shutil

    other = tmp_path / "other.json"
    shutil.copy(split_file, other)
    out = tmp_path / "e"
    argv = ["eval", "--localizer", "odometry", "--split", f"{split_file},{other}", "--n", "2", "--quiet", "--out",
            str(out)]
    assert main(argv) == 0
    head = next(line for line in (out / "table.md").read_text().splitlines() if line.startswith("| localizer"))
    assert f"{split_file.stem} lat 1" in head and "other lat 1" in head and "test2 lat 1" not in head
