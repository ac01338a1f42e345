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


def test_the_model_query_profile_times_its_parts_in_a_fresh_process(tmp_path):
    """`cvloop bench --config C --model-only`: the seed model of C on one real query, its parts adding up to the
    whole query, the peak memory that of the process that ran it, and C's training throughput; a config that is
    not there says so."""
    import json

    from benchmarks.cli import main
    from errors import CvloopError

    cfg = tmp_path / "tiny.toml"
    cfg.write_text('[model]\nground_hw = [32, 128]\nsat_px = 128\nsat_m_per_px = 0.8\nwidth = 8\n'
                   'optimizer_dim = 16\nwindow = 4\nsearch_m = 16.0\n[train]\nbatch = 2\nheading_basin = 1\n')
    assert main(["bench", "--config", str(cfg), "--model-only", "--queries", "2", "--out", str(tmp_path / "b")]) == 0
    q = json.loads((tmp_path / "b" / "speed.json").read_text())["model_query"]
    parts = q["backbones_ms"] + q["pose_optimizer_ms"] + q["readout_ms"]
    assert q["queries"] == 2 and min(q["backbones_ms"], q["pose_optimizer_ms"], q["readout_ms"]) > 0
    assert 0.8 * q["query_ms"] <= parts <= 1.25 * q["query_ms"]  # medians of parts against the median whole
    assert 100 < q["peak_rss_mb"] < 4000  # torch and a tiny model
    assert json.loads((tmp_path / "b" / "speed.json").read_text())["train_samples_per_s"] > 0
    with pytest.raises(CvloopError, match="not found"):
        from benchmarks.bench import model_query_profile

        model_query_profile(str(tmp_path / "missing.toml"), 1)


@pytest.mark.slow  # DDP on two processes
def test_the_training_throughput_of_two_ddp_processes(tmp_path):
    """``--train-procs 2``: two gloo processes share the recipe's batch; a batch they cannot share says so."""
    from benchmarks.bench import train_samples_per_s
    from errors import CvloopError

    cfg = tmp_path / "tiny.toml"
    body = ('[model]\nground_hw = [32, 128]\nsat_px = 128\nsat_m_per_px = 0.8\nwidth = 8\n'
            'optimizer_dim = 16\nwindow = 4\nsearch_m = 16.0\n[train]\nheading_basin = 1\n')
    cfg.write_text(body + "batch = 2\n")
    assert train_samples_per_s(2, str(cfg), steps=2, procs=2) > 0
    cfg.write_text(body + "batch = 3\n")
    with pytest.raises(CvloopError, match="batch 3: not a multiple of the 2 DDP ranks"):
        train_samples_per_s(2, str(cfg), steps=2, procs=2)
