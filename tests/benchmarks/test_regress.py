"""`cvloop regress`: a metric that gets worse fails, worker processes measure the same, bad baselines, row names."""

import json

from benchmarks.cli import main
from tests.worlds import SMALL


def _baseline(tmp_path, value):
    b = {
        "config": {"scenario": "default", "world": SMALL, "route_m": 200.0, "seed": 0, "localizers": ["odometry"]},
        "metrics": {"odometry.position_median_m": {"value": value, "better": "lower", "abs": 0.01, "rel": 0.0}},
    }
    p = tmp_path / f"baseline-{value}.json"
    p.write_text(json.dumps(b))
    return p


def test_regress_fails_when_a_metric_gets_worse(tmp_path, capsys):
    assert main(["regress", "--quiet", "--baseline", str(_baseline(tmp_path, 0.0))]) == 1
    out = capsys.readouterr().out
    assert "odometry.position_median_m" in out and "REGRESSED" in out
    assert main(["regress", "--quiet", "--baseline", str(_baseline(tmp_path, 1e6))]) == 0
    assert "0 regressed" in capsys.readouterr().out


def test_regress_measures_the_same_over_worker_processes():
    from benchmarks.regress import measure

    config = {
        "scenario": "default",
        "world": SMALL,
        "route_m": 150.0,
        "seed": 0,
        "localizers": ["odometry+replace", "classical+filter"],
    }
    serial = measure(config)
    assert set(serial) == {
        f"{n}.{k}"
        for n in config["localizers"]
        for k in (
            "position_median_m",
            "position_p95_m",
            "lateral_median_m",
            "longitudinal_median_m",
            "heading_median_deg",
            "accepted_fixes",
        )
    }
    assert serial["classical+filter.accepted_fixes"] > 0
    assert measure(config, workers=2) == serial


def test_regress_bad_baseline(tmp_path, capsys):
    p = tmp_path / "b.json"
    p.write_text("{}")
    assert main(["regress", "--baseline", str(p)]) == 2
    assert "not a regress baseline" in capsys.readouterr().err


def test_regress_rows_name_a_localizer_and_a_fusion():
    from benchmarks.regress import split_name

    assert split_name("classical+filter") == ("classical", "filter")
    assert split_name("seed+classical+filter") == ("seed+classical", "filter")
    assert split_name("seed+classical") == ("seed+classical", "")
    assert split_name("odometry") == ("odometry", "")
