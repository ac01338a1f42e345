"""The bad-input table: every case ends with its exit code, one line naming the culprit, and no traceback.

Each row is (case, argv, exit code, what the last line of stderr must contain). ``{T}`` in an argument is
the folder of the damaged files the fixture writes. Usage errors (a number out of its range) exit 2 from
argparse before anything starts; a bad file or name exits 2 with ``cvloop: error: ...``. A run that had
started (a localizer failing mid-route) keeps its outputs: ``tests/benchmarks/test_plugins.py`` and the
SIGTERM cases of ``tests/benchmarks/test_run.py`` / ``test_drift.py``.
"""

import gzip
import json

import pytest
import torch

from benchmarks.cli import main
from tests.osm_fixtures import write_small_town
from tests.worlds import SMALL

CKPT = "localizer/checkpoints/seed-cpu.pt"

CASES = [
    # numbers out of range (argparse, before anything starts)
    ("seed negative", ["run", "--seed", "-1"], 2, "argument --seed:"),
    ("route zero", ["run", "--route-m", "0"], 2, "argument --route-m:"),
    ("route nan", ["run", "--route-m", "nan"], 2, "argument --route-m:"),
    ("eval n zero", ["eval", "--n", "0"], 2, "argument --n:"),
    ("eval n negative", ["eval", "--n", "-3"], 2, "argument --n:"),
    ("query seed negative", ["eval", "--query-seed", "-2"], 2, "argument --query-seed:"),
    ("drift seeds zero", ["drift", "--seeds", "0"], 2, "argument --seeds:"),
    ("drift workers zero", ["drift", "--workers", "0"], 2, "argument --workers:"),
    ("sweep n zero", ["sweep", "--kind", "range", "--n", "0"], 2, "argument --n:"),
    ("overfit zero", ["train", "--overfit", "0"], 2, "argument --overfit:"),
    ("render step negative", ["render", "--step", "-5"], 2, "argument --step:"),
    ("sweep kind", ["sweep", "--kind", "spin"], 2, "argument --kind:"),
    # names
    ("world kind", ["render", "--world", "volcano:seed=1"], 2, "unknown world kind 'volcano'"),
    ("route too long", ["render", "--world", SMALL, "--route-m", "90000"], 2, "longest this network allows"),
    ("scenario unknown", ["run", "--scenario", "atlantis"], 2, "unknown scenario 'atlantis'"),
    ("localizer unknown", ["run", "--localizer", "nonesuch"], 2, "unknown localizer 'nonesuch'"),
    ("plugin module", ["run", "--localizer", "no_such_mod:make"], 2, "cannot import 'no_such_mod'"),
    ("odometry preset", ["drift", "--scenarios", "default", "--odometry", "wobbly", "--localizers", "odometry"], 2,
     "unknown odometry preset 'wobbly'"),
    ("sweep world", ["sweep", "--kind", "range", "--world", "grid:seed=999"], 2, "has no query on world"),
    # files: OSM in its formats
    ("osm not osm", ["render", "--world", "osm:{T}/garbage.pbf"], 2, "garbage.pbf"),
    ("osm truncated", ["render", "--world", "osm:{T}/trunc.osm"], 2, "trunc.osm"),
    ("osm.gz truncated", ["render", "--world", "osm:{T}/trunc.osm.gz"], 2, "cannot read {T}/trunc.osm.gz"),
    ("osm.pbf truncated", ["render", "--world", "osm:{T}/cut.osm.pbf"], 2, "cannot read {T}/cut.osm.pbf"),
    ("osm missing", ["render", "--world", "osm:{T}/nope.osm"], 2, "file not found: {T}/nope.osm"),
    ("osm no road", ["render", "--world", "osm:{T}/paths.osm"], 2, "no drivable road"),
    # TOML
    ("toml syntax", ["run", "--scenario", "{T}/syntax.toml"], 2, "{T}/syntax.toml: not valid TOML"),
    ("toml key", ["run", "--scenario", "{T}/key.toml"], 2, "unknown field 'route.lenght_m'"),
    ("toml range", ["run", "--scenario", "{T}/range.toml"], 2, "route.length_m=-300.0 is outside"),
    ("train config", ["train", "--config", "{T}/syntax.toml"], 2, "{T}/syntax.toml: not valid TOML"),
    ("train batch zero", ["train", "--config", "{T}/batch0.toml"], 2, "batch 0: an integer >= 1"),
    ("train lr nan", ["train", "--config", "{T}/lrnan.toml"], 2, "lr nan / lr_end"),
    ("model size", ["train", "--config", "{T}/size.toml"], 2, "ground_hw [30, 128] / sat_px 256: multiples of 8"),
    # checkpoints
    ("checkpoint garbage", ["eval", "--checkpoint", "{T}/garbage.pt", "--n", "2"], 2, "{T}/garbage.pt is not readable"),
    ("checkpoint truncated", ["eval", "--checkpoint", "{T}/trunc.pt", "--n", "2"], 2, "{T}/trunc.pt is not readable"),
    ("checkpoint foreign", ["eval", "--checkpoint", "{T}/foreign.pt", "--n", "2"], 2,
     "{T}/foreign.pt is not a crossview-loop seed checkpoint"),
    ("checkpoint missing", ["eval", "--checkpoint", "{T}/nope.pt", "--n", "2"], 2, "checkpoint not found: {T}/nope.pt"),
    ("resume without checkpoint", ["train", "--resume"], 2, "--resume: no checkpoint in"),
    # splits, logs, routes, folders
    ("split missing", ["eval", "--localizer", "oracle", "--split", "{T}/nope.json"], 2, "split file not found"),
    ("split malformed", ["eval", "--localizer", "oracle", "--split", "{T}/split.json"], 2,
     "{T}/split.json is not a split file"),
    ("split truncated", ["eval", "--localizer", "oracle", "--split", "{T}/cut.json"], 2,
     "{T}/cut.json is not a split file"),
    ("fusion log damaged", ["replay", "{T}/notlog.npz"], 2, "{T}/notlog.npz is not a fusion log"),
    ("fusion log missing", ["replay", "{T}/nolog.npz"], 2, "fusion log not found: {T}/nolog.npz"),
    ("route file empty", ["run", "--route", "{T}/route.json", "--route-m", "100"], 2, "route file {T}/route.json"),
    ("export split", ["export", "--split", "{T}/nope.json"], 2, "split file not found"),
    ("compare nothing", ["compare", "{T}/empty"], 2, "no summary.json under {T}/empty"),
    ("output unwritable", ["render", "--world", SMALL], 2, "cannot write to output folder"),
    ("export unwritable", ["export", "--split", "test2", "--n", "2"], 2, "cannot write to output folder"),
]


@pytest.fixture(scope="module")
def T(tmp_path_factory):
    t = tmp_path_factory.mktemp("bad")
    raw = write_small_town(t / "town.osm").read_bytes()
    write_small_town(t / "paths.osm", highway="footway")
    gz = gzip.compress(raw)
    (t / "trunc.osm.gz").write_bytes(gz[: len(gz) // 2])
    (t / "trunc.osm").write_bytes(raw[: len(raw) // 2])
    import osmium

    with osmium.SimpleWriter(str(t / "town.osm.pbf")) as writer:
        for obj in osmium.FileProcessor(str(t / "town.osm")):
            writer.add(obj)
    pbf = (t / "town.osm.pbf").read_bytes()
    (t / "cut.osm.pbf").write_bytes(pbf[: len(pbf) // 2])
    (t / "garbage.pbf").write_bytes(b"\x00\x01garbage" * 50)
    (t / "syntax.toml").write_text("[route\nlength_m = 3")
    (t / "key.toml").write_text("name = 'x'\nworld = 'grid:seed=1'\n[route]\nlenght_m = 300\n")
    (t / "range.toml").write_text("name = 'x'\nworld = 'grid:seed=1'\n[route]\nlength_m = -300\n")
    (t / "batch0.toml").write_text("[train]\nbatch = 0\n")
    (t / "lrnan.toml").write_text("[train]\nlr = nan\n")
    (t / "size.toml").write_text("[model]\nground_hw = [30, 128]\n")
    (t / "garbage.pt").write_bytes(b"not a checkpoint" * 10)
    torch.save({"foo": 1}, t / "foreign.pt")
    ck = open(CKPT, "rb").read()
    (t / "trunc.pt").write_bytes(ck[: len(ck) // 3])
    (t / "split.json").write_text("{not json")
    (t / "cut.json").write_text(json.dumps({"split": "test2", "queries": [{"world": "grid:seed=1"}] * 3})[:40])
    (t / "notlog.npz").write_bytes(b"PK\x03\x04 not a zip really")
    (t / "route.json").write_text("")
    (t / "empty").mkdir()
    (t / "blocker").write_text("a file where a folder should be")
    return t


@pytest.mark.parametrize("case, argv, code, culprit", CASES, ids=[c[0] for c in CASES])
def test_bad_input(case, argv, code, culprit, T, capsys):
    argv = [a.replace("{T}", str(T)) for a in argv]
    out = T / "blocker" / "sub" if case.endswith("unwritable") else T / "out" / case.replace(" ", "_")
    if argv[0] not in ("replay", "compare") or case == "compare nothing":
        argv += ["--out", str(out)]
    try:
        got = main(argv)
    except SystemExit as exc:  # argparse's usage error
        got = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert got == code
    assert err and culprit.replace("{T}", str(T)) in err[-1], err
    assert "Traceback" not in "\n".join(err)
    if argv[1:] and got == 2 and err[0].startswith("cvloop: error"):
        assert len(err) == 1  # one line

