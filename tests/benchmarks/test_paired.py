"""Two evaluations compared query by query (benchmarks.paired): discordant counts and the exact sign test."""

import pytest

from benchmarks.eval import open_query_log
from benchmarks.paired import main, paired, sign_test_p
from errors import CvloopError

REQUEST = {"localizer": "x", "split": "val", "n": None, "world": None, "query_seed": 0, "truth_lateral_m": 0.0}


def _log(path, rows, request=REQUEST):
    """A query log as ``cvloop eval`` writes it: rows of (longitudinal, lateral, heading) errors, one job each."""
    with open_query_log(path, request, append=False) as fh:
        for j, (lon, lat, head) in enumerate(rows):
            fh.write(f"0,{j},{j},{lon},{lat},{head},10.0\n")
        fh.write("0,99,99,1.0")  # a line cut short by a kill is not a query
    return path


def test_the_sign_test_is_exact_and_two_sided():
    assert sign_test_p(8, 2) == pytest.approx(2 * (1 + 10 + 45) / 1024)
    assert sign_test_p(2, 8) == sign_test_p(8, 2)
    assert sign_test_p(0, 0) == 1.0 and sign_test_p(5, 5) == 1.0
    assert sign_test_p(10, 0) == pytest.approx(2 / 1024)


def test_queries_within_a_limit_in_one_evaluation_only_are_counted(tmp_path, capsys):
    # A: headings within 1 deg on queries 0-5, B on 4-9; laterals alike in both; signs do not matter.
    a = _log(tmp_path / "a.csv", [(5.0, -0.2, 0.5 if j < 6 else -2.0) for j in range(10)])
    b = _log(tmp_path / "b.csv", [(5.0, 0.2, -0.5 if j >= 4 else 2.0) for j in range(10)])
    res = paired(a, b)
    assert res["n"] == 10 and res["split"] == "val"
    rows = {(r["column"], r["limit"]): r for r in res["rows"]}
    head = rows[("heading", 1.0)]
    assert (head["a"], head["b"], head["only_a"], head["only_b"]) == (60.0, 60.0, 4, 4) and head["p"] == 1.0
    assert rows[("heading", 3.0)]["only_a"] == rows[("heading", 3.0)]["only_b"] == 0
    lat = rows[("lateral", 1.0)]
    assert (lat["a"], lat["only_a"], lat["only_b"]) == (100.0, 0, 0)
    assert rows[("longitudinal", 3.0)]["a"] == 0.0
    assert main([str(a), str(b)]) == 0
    assert "| heading < 1 deg | 60.0 % | 60.0 % | 4 | 4 | 1.000 |" in capsys.readouterr().out


def test_other_queries_or_no_log_are_clear_errors(tmp_path, capsys):
    a = _log(tmp_path / "a.csv", [(0.5, 0.5, 0.5)])
    other = _log(tmp_path / "o.csv", [(0.5, 0.5, 0.5)], {**REQUEST, "split": "test2"})
    with pytest.raises(CvloopError, match="other queries"):
        paired(a, other)
    with pytest.raises(CvloopError, match="other queries"):  # a subsample is not the whole split
        paired(a, _log(tmp_path / "s.csv", [(0.5, 0.5, 0.5)], {**REQUEST, "n": 299}))
    whole = _log(tmp_path / "w.csv", [(0.5, 0.5, 0.5)], {**REQUEST, "n": 300})  # val holds 300: --n 300 is all
    assert paired(a, whole)["n"] == 1
    (tmp_path / "empty").mkdir()
    assert main([str(a), str(tmp_path / "empty")]) == 2
    assert "no query log" in capsys.readouterr().err
    (tmp_path / "bad.csv").write_text("not,a,log\n")
    with pytest.raises(CvloopError, match="not a cvloop eval query log"):
        paired(a, tmp_path / "bad.csv")


def _drift(path, routes):
    """A drift.json as ``cvloop drift --control closed`` writes it: routes = {(localizer, seed): departures}, and
    one open-loop row that is not a route."""
    import json

    rows = [{"scenario": "default", "odometry": "consumer", "fusion": "filter", "localizer": loc, "seed": seed,
             "control": {"lane_departures": n, "departed_steps": 3 * n}} for (loc, seed), n in routes.items()]
    rows.append({"scenario": "default", "odometry": "consumer", "fusion": "filter", "localizer": "A", "seed": 99,
                 "control": None})
    path.mkdir()
    (path / "drift.json").write_text(json.dumps({"schema_version": 1, "rows": rows}))
    return path


def test_closed_control_routes_clean_in_one_run_only_are_counted(tmp_path, capsys):
    from benchmarks.paired import paired_routes

    # Seeds 0-9: A clean on 0-5, B clean on 4-9 and 2; seed 10 driven by A alone.
    both = _drift(tmp_path / "both", {**{("A", s): (0 if s < 6 else 2) for s in range(11)},
                                      **{("B", s): (0 if s >= 4 or s == 2 else 1) for s in range(10)}})
    res = paired_routes(both, both, "A", "B")
    r = res["rows"][0]
    assert res["n"] == 10 and (r["only_a"], r["only_b"]) == (3, 4) and r["a"] == 60.0 and r["b"] == 70.0
    assert res["departures"] == (8, 3) and r["p"] == pytest.approx(sign_test_p(3, 4))
    one = _drift(tmp_path / "one", {("B", s): 0 for s in range(6, 10)})
    assert paired_routes(both, one, "A")["rows"][0]["only_b"] == 4  # B's folder holds B alone: no name needed
    assert main([str(both), str(both / "drift.json"), "--a-localizer", "A", "--b-localizer", "B"]) == 0
    assert "| without a lane departure | 60.0 % | 70.0 % | 3 | 4 |" in capsys.readouterr().out
    with pytest.raises(CvloopError, match="holds 2 localizers"):
        paired_routes(both, one)
    with pytest.raises(CvloopError, match="no route of 'C'"):
        paired_routes(both, one, "C")
    assert main([str(one), str(tmp_path / "nothing" / "drift.json")]) == 2
    assert "no cvloop drift results" in capsys.readouterr().err


def test_a_log_written_before_the_query_column_still_compares(tmp_path):
    import json

    from benchmarks.eval import LOG_COLUMNS_V1

    a = _log(tmp_path / "a.csv", [(5.0, 0.2, 0.5) for _ in range(4)])
    old = tmp_path / "old.csv"
    old.write_text("# request: " + json.dumps(REQUEST, sort_keys=True) + "\n" + LOG_COLUMNS_V1 + "\n"
                   + "".join(f"0,{j},5.0,0.2,{2.0 if j else 0.5},10.0\n" for j in range(4)))
    res = paired(a, old)
    head = next(r for r in res["rows"] if r["column"] == "heading" and r["limit"] == 1.0)
    assert res["n"] == 4 and (head["only_a"], head["only_b"]) == (3, 0)
