"""Localizers from outside the package (``module.path:factory``, entry points) and the truth kept from them."""

import json
import sys
import textwrap

import numpy as np
import pytest

from benchmarks.cli import main
from errors import CvloopError
from localizer.registry import make_localizer, plugin_kwargs
from tests.localizer.test_query_splits import split_file  # noqa: F401  (the fixture)
from tests.worlds import SMALL

# A localizer that lives outside the package: it answers its prior moved ``offset_m`` east and, on every
# query, writes down every field name it was handed and every number in it (images aside), so that the
# test can look for the truth in what a plugin sees.
PLUGIN = textwrap.dedent('''
    import dataclasses
    import json
    import os

    import numpy as np

    from interfaces import Fix


    def _walk(obj, path, names, numbers):
        if dataclasses.is_dataclass(obj):
            for f in dataclasses.fields(obj):
                names.append(path + "." + f.name)
                _walk(getattr(obj, f.name), path + "." + f.name, names, numbers)
        elif isinstance(obj, dict):
            for k, v in obj.items():
                names.append(path + "." + str(k))
                _walk(v, path + "." + str(k), names, numbers)
        elif isinstance(obj, (tuple, list)):
            for v in obj:
                _walk(v, path, names, numbers)
        elif isinstance(obj, np.ndarray):
            if obj.dtype != np.uint8:  # not an image
                numbers.extend(float(x) for x in obj.ravel())
        elif isinstance(obj, (int, float)) and not isinstance(obj, bool):
            numbers.append(float(obj))


    class Snoop:
        def __init__(self, log, offset_m=0.0):
            self.name, self.log, self.offset_m, self.resets = "snoop", log, offset_m, 0

        def reset(self):
            self.resets += 1

        def localize(self, q):
            names, numbers = [], []
            _walk(q, "q", names, numbers)
            with open(self.log, "a") as fh:
                fh.write(json.dumps({"pid": os.getpid(), "time_s": q.time_s, "names": names, "numbers": numbers,
                                     "resets": self.resets, "attrs": sorted(vars(q))}) + "\\n")
            return Fix(np.asarray(q.prior_xy, float) + [self.offset_m, 0.0], q.prior_yaw_rad, 1.0)


    def make(log, offset_m=0.0):
        return Snoop(log, offset_m)


    def broken():
        raise RuntimeError("no weights here")


    class NanFix(Snoop):
        def localize(self, q):
            return Fix(np.array([np.nan, 0.0]), 0.0, 1.0)


    def nan_fix():
        return NanFix("/dev/null")


    class Batched(Snoop):
        def localize_batch(self, queries):
            with open(self.log, "a") as fh:
                fh.write(json.dumps({"batch": len(queries)}) + "\\n")
            return [Fix(np.asarray(q.prior_xy, float), q.prior_yaw_rad, 1.0) for q in queries]


    def batched(log):
        return Batched(log)


    class DiesOnce(Snoop):
        """Kills its own process (SIGKILL, as the kernel's out-of-memory killer does) on its third query,
        in the first episode to get there (the flag file says one did)."""

        asked = 0

        def localize(self, q):
            self.asked += 1
            if self.asked == 3:
                try:
                    os.close(os.open(self.log, os.O_CREAT | os.O_EXCL))
                except FileExistsError:
                    pass
                else:
                    os.kill(os.getpid(), 9)
            return Fix(np.asarray(q.prior_xy, float), q.prior_yaw_rad, 1.0)


    def dies_once(flag):
        return DiesOnce(flag)


    class StopsOnce(Snoop):
        """A SIGTERM-like stop (errors.Stopped) on its fourth query, the first time (the flag file says)."""

        asked = 0

        def localize(self, q):
            self.asked += 1
            if self.asked == 4 and not os.path.exists(self.flag):
                open(self.flag, "w").close()
                from errors import Stopped

                raise Stopped(15)
            return super().localize(q)


    def stops_once(log, flag):
        loc = StopsOnce(log)
        loc.flag = flag
        return loc


    class Raises(Snoop):
        def localize(self, q):
            raise RuntimeError("the model exploded")


    def raises():
        return Raises("/dev/null")


    def wrong_map():
        class WrongMap(Snoop):
            def localize(self, q):
                return Fix(np.asarray(q.prior_xy, float), q.prior_yaw_rad, 1.0, np.ones((3, 3)) / 9)
        return WrongMap("/dev/null")
''')


@pytest.fixture()
def plugin(tmp_path, monkeypatch):
    """The plugin module written outside the package and put on sys.path (worker processes inherit it)."""
    (tmp_path / "ext").mkdir()
    (tmp_path / "ext" / "snoop_loc.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path / "ext"))
    monkeypatch.setenv("PYTHONPATH", str(tmp_path / "ext"))
    yield tmp_path / "snoop.jsonl"
    sys.modules.pop("snoop_loc", None)


def _records(log):
    return [json.loads(line) for line in log.read_text().splitlines()]


def test_a_plugin_localizer_runs_and_never_sees_the_truth(plugin, tmp_path):
    spec = f"snoop_loc:make?log={plugin}&offset_m=0.5"
    out = tmp_path / "run"
    assert main(["run", "--world", SMALL, "--route-m", "150", "--localizer", spec, "--fusion", "replace", "--quiet",
                 "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["localizer"] == "snoop" and summary["complete"] and summary["privileged"] is False
    recs = _records(plugin)
    assert len(recs) == summary["fixes"]["attempted"] > 5
    assert all(r["resets"] == 1 for r in recs)  # reset() once, at the episode's start
    truth = np.loadtxt(out / "groundtruth.tum")  # time x y ... at every step
    for r in recs:
        assert r["attrs"] == sorted(["ground", "tile", "tile_geo", "prior_xy", "prior_yaw_rad", "intrinsics", "mount",
                                     "search_range_m", "rotation_range_deg", "time_s"])
        assert not [n for n in r["names"] if "truth" in n.lower() or "true" in n.lower()]
        x, y = truth[np.argmin(np.abs(truth[:, 0] - r["time_s"])), 1:3]  # the truth when it was asked
        nums = np.array(r["numbers"])
        assert not (np.any(np.abs(nums - x) < 1e-3) and np.any(np.abs(nums - y) < 1e-3)), "the truth is in the query"
    # The fix's 0.5 m east went into the estimate (replace): the plugin's answer was used.
    assert summary["fixes"]["accepted"] == summary["fixes"]["attempted"]


def test_a_plugin_in_eval_and_in_a_two_worker_drift(plugin, tmp_path, split_file, small_scenario):  # noqa: F811
    spec = f"snoop_loc:make?log={plugin}"
    assert main(["eval", "--localizer", spec, "--split", str(split_file), "--quiet", "--out", str(tmp_path / "e")]) == 0
    m = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert m["localizer"] == "snoop" and m["n"] == 8 and m["privileged"] is False
    assert len(_records(plugin)) == 8
    plugin.unlink()
    out = tmp_path / "drift"
    assert (
        main(
            [
                "drift",
                "--scenarios",
                small_scenario,
                "--odometry",
                "consumer",
                "--localizers",
                spec,
                "--fusion",
                "filter",
                "--route-m",
                "100",
                "--seeds",
                "2",
                "--workers",
                "2",
                "--no-rrd",
                "--quiet",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    rows = json.loads((out / "drift.json").read_text())["rows"]
    assert len(rows) == 2 and all(r["complete"] and r["localizer"] == spec for r in rows)
    import os

    asked = _records(plugin)
    assert len(asked) > 10 and os.getpid() not in {r["pid"] for r in asked}  # asked in the worker processes


def test_eval_hands_a_batched_localizer_its_queries_in_batches(plugin, tmp_path, split_file):  # noqa: F811
    assert main(["eval", "--localizer", f"snoop_loc:batched?log={plugin}", "--split", str(split_file), "--quiet",
                 "--out", str(tmp_path / "e")]) == 0
    batches = [r["batch"] for r in _records(plugin)]
    assert sum(batches) == 8 and max(batches) > 1  # 8 queries; a (world, time) of them per batch at most
    m = json.loads((tmp_path / "e" / "metrics.json").read_text())
    assert m["n"] == 8 and m["longitudinal_m"]["within"]["1"] < 100.0  # answered the priors: errors measured


def test_a_plugin_whose_argument_is_a_checkpoint_path_is_the_plugin(plugin, tmp_path, split_file):  # noqa: F811
    """``mod:make?ckpt=model.pt`` names the plugin, not a checkpoint file: it is built, checked and evaluated as one,
    its eval folder one level under --out although its argument holds a path."""
    from localizer.registry import check_localizer, checkpoint_files

    log = tmp_path / "asked" / "log.pt"
    log.parent.mkdir()
    spec = f"snoop_loc:make?log={log}"
    check_localizer(spec)
    assert make_localizer(spec).name == "snoop" and checkpoint_files(spec) == []
    assert main(["eval", "--localizer", f"{spec},odometry", "--split", str(split_file), "--quiet", "--out",
                 str(tmp_path / "e")]) == 0
    (found,) = [p for p in (tmp_path / "e").rglob("metrics.json") if "odometry" not in p.parts]
    assert found.parent.parent.parent == tmp_path / "e" and len(_records(log)) == 8  # out / localizer / split


def test_the_oracle_is_the_privileged_one(tmp_path):
    out = tmp_path / "run"
    assert (
        main(["run", "--world", SMALL, "--route-m", "100", "--localizer", "oracle", "--quiet", "--out", str(out)]) == 0
    )
    assert json.loads((out / "summary.json").read_text())["privileged"] is True
    assert make_localizer("oracle+classical").members[0].name == "oracle"


def test_plugin_arguments_and_bad_plugins(plugin):
    assert plugin_kwargs("x", "a=1&b=0.5&c=true&d=text") == {"a": 1, "b": 0.5, "c": True, "d": "text"}
    assert make_localizer(f"snoop_loc:make?log={plugin}&offset_m=2").offset_m == 2
    cases = {
        "nosuchmodule_xyz:make": "cannot import 'nosuchmodule_xyz'",
        "snoop_loc:nothing": "has no 'nothing'",
        "snoop_loc:broken": "the factory raised RuntimeError: no weights here",
        "snoop_loc:make?offset_m=1": "the factory raised TypeError",
        "no-such-localizer": "unknown localizer",
    }
    for spec, message in cases.items():
        with pytest.raises(CvloopError, match=message.replace("(", r"\(")):
            make_localizer(spec)


@pytest.mark.parametrize(
    "factory,message", [("nan_fix", "a fix position"), ("wrong_map", "a probability map of shape")]
)
def test_a_malformed_fix_ends_the_run_with_one_line_and_keeps_what_it_had(plugin, tmp_path, capsys, factory, message):
    out = tmp_path / "run"
    assert (
        main(
            [
                "run",
                "--world",
                SMALL,
                "--route-m",
                "100",
                "--localizer",
                f"snoop_loc:{factory}",
                "--fusion",
                "filter",
                "--quiet",
                "--out",
                str(out),
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and "Traceback" not in err[0]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is False and message in summary["error"]


def _drift(scenario: str, spec: str, out, *extra: str) -> int:
    return main(["drift", "--scenarios", scenario, "--odometry", "consumer", "--localizers", spec, "--fusion",
                 "filter", "--route-m", "100", "--no-rrd", "--quiet", "--out", str(out), *extra])


def test_a_worker_that_dies_fails_its_episode_alone_and_a_rerun_runs_only_what_is_missing(plugin, tmp_path, capsys,
                                                                                           small_scenario):
    flag = tmp_path / "died"
    spec = f"snoop_loc:dies_once?flag={flag}"
    out = tmp_path / "drift"
    assert _drift(small_scenario, spec, out, "--seeds", "3", "--workers", "2") == 1
    doc = json.loads((out / "drift.json").read_text())
    rows = doc["rows"]
    assert doc["complete"] and doc["tasks"] == doc["done"] == 3 and doc["failed"] == 1 and flag.exists()
    dead = [r for r in rows if not r["complete"]]
    assert len(dead) == 1 and "killed by SIGKILL" in dead[0]["error"]
    assert sum(r["complete"] for r in rows) == 2  # the other episodes completed, in the worker that replaced it
    table = (out / "table.md").read_text()
    assert "1 of 3 episodes failed" in table and "killed by SIGKILL" in table
    capsys.readouterr()
    # The same command again: the two finished episodes are read back, the failed one runs (and now passes).
    assert main(["drift", "--scenarios", small_scenario, "--odometry", "consumer", "--localizers", spec, "--fusion",
                 "filter", "--route-m", "100", "--no-rrd", "--out", str(out), "--seeds", "3", "--workers", "2"]) == 0
    assert "2 of 3 tasks read back from an earlier run" in capsys.readouterr().out
    again = json.loads((out / "drift.json").read_text())["rows"]
    assert all(r["complete"] for r in again)
    assert [r for r in again if r["seed"] != dead[0]["seed"]] == [r for r in rows if r["complete"]]


@pytest.mark.slow  # Ray; its fan-out alone: test_fanout.py
def test_a_plugin_localizer_in_a_drift_on_a_local_ray_instance(plugin, tmp_path, small_scenario):
    pytest.importorskip("ray")
    out = tmp_path / "drift"
    assert _drift(small_scenario, f"snoop_loc:make?log={plugin}", out, "--seeds", "2", "--ray", "local") == 0
    rows = json.loads((out / "drift.json").read_text())["rows"]
    assert len(rows) == 2 and all(r["complete"] for r in rows)
    import os

    assert os.getpid() not in {r["pid"] for r in _records(plugin)}  # asked in Ray's worker processes
