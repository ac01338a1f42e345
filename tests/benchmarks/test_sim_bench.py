"""The simulator's speed benchmark (benchmarks.sim_bench): the world build part, as its child process runs it."""

import json

from benchmarks.sim_bench import _median_ms, main
from tests.worlds import SMALL


def test_the_build_part_reports_the_world_its_sensors_and_their_memory(capsys):
    assert main(["--part", "build", "--build-world", SMALL]) == 0
    r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert r["spec"] == SMALL and 0.05 < r["area_km2"] < 0.2  # about 320 m across
    assert r["world_build_s"] >= 0 and r["satellite_bake_s"] > 0 and r["ground_texture_bake_s"] > 0
    assert r["peak_rss_with_both_sensors_mb"] >= r["peak_rss_after_build_mb"] > 0
    assert r["buildings"] > 0 and r["trees"] > 0


def test_a_median_skips_the_warm_up_call():
    calls = []
    assert _median_ms(lambda: calls.append(1), 5) >= 0.0 and len(calls) == 6
