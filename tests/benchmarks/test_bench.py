"""`cvloop bench` (benchmarks.bench): the loop stepped in every fusion mode of the scenarios."""

import pytest


@pytest.mark.slow  # the bench over every scenario
def test_the_bench_steps_every_fusion_mode_of_the_scenarios():
    """`cvloop bench` drives the env with the scenario's own action space (the default scenario's
    filter takes a map beside the fix; a bare correction broke the bench once)."""
    from benchmarks.bench import env_steps_per_s, localizer_ms

    world = None  # each scenario's own (the default's route is 5 km long)
    for scenario in ("suburb", "default"):  # default last: the localizers' episode finds its scene kept
        assert env_steps_per_s(scenario, world, 3) > 0
    ms = localizer_ms("default", world, ["odometry", "oracle"], 2)
    assert set(ms) == {"odometry", "oracle"} and all(v >= 0 for v in ms.values())
