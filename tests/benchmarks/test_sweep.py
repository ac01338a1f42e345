"""Prior sweeps and the drift benchmark."""

import json
from pathlib import Path

import numpy as np
import pytest

from benchmarks.cli import main
from benchmarks.drift import control_table, tasks_for
from benchmarks.replay import load_log
from benchmarks.sweep import PAPER, prior_widths, redraw_priors
from localizer.query_splits import load_split
from tests.benchmarks.test_plugins import plugin  # noqa: F401  (the fixture)
from tests.localizer.test_query_splits import split_file  # noqa: F401  (the fixture)


def test_priors_are_redrawn_within_the_widths_and_deterministically():
    qs = load_split("test2")["queries"][:200]
    a = redraw_priors(qs, 5.0, 90.0, seed=3)
    b = redraw_priors(qs, 5.0, 90.0, seed=3)
    assert a == b and a != redraw_priors(qs, 5.0, 90.0, seed=4)
    lon = np.array([q.d_lon_m for q in a])
    yaw = np.array([q.d_yaw_deg for q in a])
    assert np.abs(lon).max() <= 5.0 and np.abs(lon).max() > 4.0
    assert np.abs(yaw).max() <= 90.0 and np.abs(yaw).max() > 70.0
    assert [(q.x_m, q.seed, q.time) for q in a] == [(q.x_m, q.seed, q.time) for q in qs]  # same places, same renders
    assert prior_widths("rotation", 80) == (20.0, 40.0)  # 40 m x 40 m search, +-40 deg
    assert prior_widths("range", 100) == (50.0, 10.0)


def test_paper_numbers_are_complete():
    doc = json.loads(PAPER.read_text())
    assert sorted(doc["rotation"]["seed"]) == sorted(str(v) for v in range(20, 181, 20))
    assert sorted(doc["range"]["seed"], key=float) == ["10", "20", "40", "60", "80", "100"]
    assert all(len(v) == 18 for kind in ("rotation", "range") for loc in doc[kind].values() for v in loc.values())
    # The two tables share their 20 deg / 40 m point.
    assert doc["rotation"]["lm"]["20"] == doc["range"]["lm"]["40"]


def test_sweep_writes_tables_and_plots_and_the_odometry_error_follows_the_prior(tmp_path):
    out = tmp_path / "sweep"
    # The split's queries on its highway world (one quick world build instead of the split's four).
    world = next(q.world for q in load_split("test2")["queries"] if q.world.startswith("highway:"))
    rc = main(["sweep", "--kind", "rotation", "--localizers", "odometry", "--splits", "test2", "--values", "20,180",
               "--world", world, "--n", "4", "--quiet", "--out", str(out)])
    assert rc == 0
    table = json.loads((out / "table.json").read_text())
    assert table["world"] == world
    rows = table["rows"]
    assert {r["n"] for r in rows} == {4}
    by = {r["value"]: r for r in rows}
    # The odometry localizer answers its prior: heading errors uniform within +-10 deg / +-90 deg.
    assert by[20.0]["heading_deg"]["mean"] <= 10.0
    assert by[180.0]["heading_deg"]["mean"] > by[20.0]["heading_deg"]["mean"]
    md = (out / "table.md").read_text()
    assert "| 20 | odometry | sim |" in md and "| 180 | odometry | sim |" in md
    assert (out / "recall_rotation.png").stat().st_size > 10_000


def test_a_sweep_on_a_split_the_paper_has_no_numbers_for_shows_dashes_beside_the_paper_rows(tmp_path):
    """The paper's rows stand beside test1 and test2 only: on val (or a junction split, or a file) their cells are
    dashes in the table (no paper row where no split has them) and no line in the plot."""
    from benchmarks.sweep import plot, table_md

    block = {"mean": 1.0, "median": 1.0, "within": {"1": 50.0, "3": 80.0, "5": 90.0}}
    rows = [{"value": 20.0, "localizer_arg": "seed", "split": s, "n": 4, "lateral_m": block, "longitudinal_m": block,
             "heading_deg": block} for s in ("val", "test2")]
    md = table_md("rotation", rows)
    paper_row = next(line for line in md.splitlines() if line.startswith("| 20 | seed | paper |"))
    cells = [c.strip() for c in paper_row.strip("|").split("|")][3:]
    assert "-" not in cells[:9] and cells[9:] == ["-"] * 9  # the splits in sorted order: test2, then val
    assert "| paper |" not in table_md("rotation", rows[:1])  # val alone: no paper row
    plot(tmp_path / "recall.png", "rotation", rows)
    assert (tmp_path / "recall.png").stat().st_size > 10_000


def test_sweep_rejects_bad_values(tmp_path, capsys):
    rc = main(["sweep", "--kind", "range", "--localizers", "odometry", "--values", "-5", "--out", str(tmp_path)])
    assert rc == 2
    assert "range values" in capsys.readouterr().err
    rc = main(["sweep", "--kind", "range", "--localizers", "odometry", "--splits", "test2", "--world", "grid:seed=999",
               "--out", str(tmp_path)])
    assert rc == 2
    assert "has no query on world" in capsys.readouterr().err


def test_drift_runs_every_combination_once(tmp_path, small_scenario):
    tasks = tasks_for(["default", "suburb"], ["good", "poor"], ["odometry", "oracle"], ["replace", "filter"], 0, 100.0,
                      tmp_path, False)
    assert len(tasks) == 2 * 2 * (1 + 2)  # odometry-only once per preset, the oracle with both fusions
    assert len({t["dir"] for t in tasks}) == len(tasks)
    ckpt = tasks_for(["default"], ["good"], ["runs/a/seed.pt", "runs/b/seed.pt"], ["filter"], 0, 100.0, tmp_path, False)
    # A checkpoint path names one folder level, distinct per path.
    assert [Path(t["dir"]).relative_to(tmp_path).parts[1] for t in ckpt] == \
        ["good-runs_a_seed.pt-filter", "good-runs_b_seed.pt-filter"]
    out = tmp_path / "drift"
    rc = main(["drift", "--scenarios", small_scenario, "--odometry", "consumer", "--localizers", "odometry,oracle",
               "--fusion", "replace,filter", "--route-m", "150", "--no-rrd", "--quiet", "--out", str(out)])
    assert rc == 0
    rows = json.loads((out / "drift.json").read_text())["rows"]
    assert len(rows) == 3 and all(r["complete"] for r in rows)
    odo = next(r for r in rows if r["localizer"] == "odometry")
    for r in rows:
        if r["localizer"] == "oracle":
            assert r["position_p95_m"] < odo["position_p95_m"]
    name = small_scenario.replace("/", "_").replace("\\", "_")
    assert (out / f"drift_{name}.png").stat().st_size > 10_000
    assert (out / name / "consumer-oracle-filter" / "seed0" / "series.csv").exists()


def test_drift_takes_a_scenario_file_and_names_its_outputs_in_one_level(tmp_path, small_scenario):
    toml = Path(small_scenario)
    rel = "scenarios/default.toml"
    assert Path(tasks_for([rel], ["good"], ["odometry"], ["replace"], 0, 100.0, tmp_path, False)[0]["dir"]) \
        .relative_to(tmp_path).parts[0] == "scenarios_default.toml"
    out = tmp_path / "drift"
    rc = main(["drift", "--scenarios", str(toml), "--odometry", "consumer", "--localizers", "odometry",
               "--route-m", "100", "--no-rrd", "--quiet", "--out", str(out)])
    assert rc == 0
    name = str(toml).replace("/", "_").replace("\\", "_")
    assert (out / f"drift_{name}.png").stat().st_size > 10_000  # the plot went beside drift.json, not under a path
    assert (out / name / "consumer-odometry-replace" / "seed0" / "series.csv").exists()


@pytest.mark.slow  # closed control over drift routes (one route: tests/sim/test_control.py)
def test_drift_in_closed_control_counts_departures_per_route(tmp_path, capsys):
    out = tmp_path / "closed"
    rc = main(["drift", "--scenarios", "default", "--odometry", "poor", "--localizers", "odometry,oracle",
               "--fusion", "filter", "--route-m", "300", "--seeds", "2", "--control", "closed", "--no-rrd", "--quiet",
               "--fusion-logs", "--out", str(out)])
    rows = json.loads((out / "drift.json").read_text())["rows"]
    assert rc == 0 and len(rows) == 4 and all(r["control"] is not None for r in rows)
    assert {r["seed"] for r in rows} == {0, 1}
    # --fusion-logs: each episode's fusion inputs beside its series, which cvloop replay tells apart by folder.
    logs = sorted(out.glob("default/poor-oracle-filter/seed*/fusion.npz"))
    assert len(logs) == 2 and len(sorted(out.glob("default/*/seed*/fusion.npz"))) == 4
    for lg in logs:
        series = np.loadtxt(lg.parent / "series.csv", delimiter=",", skiprows=1, usecols=(2, 3, 4))
        assert len(load_log(lg).truth) == len(series)
    capsys.readouterr()
    assert main(["replay", *map(str, logs), "--seeds", "1"]) == 0
    printed = capsys.readouterr().out
    assert "| seed0/fusion | default |" in printed and "| seed1/fusion | default |" in printed
    assert "| all | default |" in printed
    md = (out / "table.md").read_text()
    assert "Closed control:" in md and "| default | poor | oracle | filter | 2 |" in md
    # The odometry's row sums its routes' departures and departed steps.
    odo = [r for r in rows if r["localizer"] == "odometry"]
    line = next(ln for ln in md.splitlines() if ln.startswith("| default | poor | odometry | replace | 2 |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert int(cells[6]) == sum(r["control"]["lane_departures"] for r in odo)
    assert int(cells[7]) == sum(r["control"]["departed_steps"] for r in odo) > 0
    # ... and where they began: one record per departure, those within 30 m after a junction counted
    deps = [d for r in odo for d in r["control"]["departures"]]
    assert len(deps) == int(cells[6])
    near = sum(d["after_junction_m"] is not None and d["after_junction_m"] <= 30.0 for d in deps)
    assert cells[13] == f"{near} of {len(deps)}"
    assert cells[14].endswith(" m") and float(cells[14].split(" / ")[0]) == pytest.approx(
        np.median([abs(d["longitudinal_m"]) for d in deps]), abs=0.006)


def test_the_closed_control_table_counts_failed_routes_and_skips_failed_open_rows():
    key = {"scenario": "default", "odometry": "consumer", "localizer": "seed", "fusion": "filter", "seed": 0}
    ok = {**key, "lateral_p95_m": 0.4, "distance_m": 1000.0,
          "control": {"lane_departures": 2, "departed_steps": 7, "off_road": False, "collisions": 1,
                      "lane_offset_m": {"p95": 0.5}}}
    rows = [ok, {**key, "seed": 1, "control": "closed", "complete": False, "error": "boom"},
            {**key, "fusion": "replace", "control": "open", "complete": False, "error": "boom"}]
    lines = control_table(rows).splitlines()
    assert len(lines) == 3  # the header, its rule and the closed group; the open row is not a closed route
    cells = [c.strip() for c in lines[2].strip("|").split("|")]
    assert cells[4] == "1 (1 failed)" and cells[5] == "0 (0 %)" and cells[6] == "2" and cells[7] == "7"
    assert control_table(rows[2:]) == ""


def test_a_sweep_task_that_fails_is_reported_and_the_others_are_kept_for_a_rerun(
    plugin, split_file, tmp_path  # noqa: F811
):
    out = tmp_path / "sw"
    argv = ["sweep", "--kind", "range", "--values", "20,40", "--splits", str(split_file), "--n", "4", "--quiet",
            "--out", str(out), "--localizers"]
    assert main([*argv, "oracle,snoop_loc:raises"]) == 1
    doc = json.loads((out / "table.json").read_text())
    bad = [r for r in doc["rows"] if "error" in r]
    assert doc["complete"] and doc["failed"] == 1 and len(bad) == 2  # both values of the failing localizer
    assert all("RuntimeError: the model exploded" in r["error"] for r in bad)
    assert "Failed: snoop_loc:raises" in (out / "table.md").read_text()
    assert len([r for r in doc["rows"] if "error" not in r]) == 2 and list((out / "parts").iterdir())
