"""`cvloop render` end to end (benchmarks.render), and its bad-input errors: one line, non-zero exit, no traceback."""

import json

import numpy as np
import pytest

from benchmarks.cli import main
from tests.osm_fixtures import write_small_town
from tests.worlds import SMALL


def test_render_writes_ground_tile_frame_and_map(tmp_path):
    out = tmp_path / "preview"
    assert main(["render", "--world", SMALL, "--route-m", "300", "--step", "40", "--map", "--out", str(out)]) == 0
    import cv2

    ground = cv2.imread(str(out / "ground.png"))
    tile = cv2.imread(str(out / "tile.png"))
    assert ground.shape == (128, 512, 3) and tile.shape == (512, 512, 3)
    assert ground.std() > 10 and tile.std() > 10  # textured, not flat colour
    meta = json.loads((out / "frame.json").read_text())
    assert meta["tile"]["m_per_px"] == pytest.approx(0.2) and meta["tile"]["width"] == 512
    assert np.allclose(meta["tile"]["center_xy_m"], [meta["vehicle_pose"]["x_m"], meta["vehicle_pose"]["y_m"]])
    assert len(meta["K"]) == 3 and meta["intrinsics"]["width"] == 512
    assert (out / "map.png").stat().st_size > 1000


def _cli(args, capsys):
    code = main(args)
    err = capsys.readouterr().err.strip()
    return code, err


@pytest.mark.parametrize("world,match", [
    ("volcano:seed=1", "unknown world kind"),
    (SMALL, "longest this network allows"),
])
def test_render_bad_input_is_one_line(world, match, tmp_path, capsys):
    code, err = _cli(["render", "--world", world, "--route-m", "90000", "--out", str(tmp_path / "o")], capsys)
    assert code != 0 and match in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_render_malformed_osm(tmp_path, capsys):
    bad = tmp_path / "broken.osm"
    bad.write_text("this is not xml")
    code, err = _cli(["render", "--world", f"osm:{bad}", "--out", str(tmp_path / "o")], capsys)
    assert code != 0 and "broken.osm" in err and len(err.splitlines()) == 1


def test_render_osm_without_roads(tmp_path, capsys):
    osm = write_small_town(tmp_path / "paths.osm", highway="footway")
    code, err = _cli(["render", "--world", f"osm:{osm}", "--out", str(tmp_path / "o")], capsys)
    assert code != 0 and "no drivable road" in err and len(err.splitlines()) == 1


def test_render_unwritable_output(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, err = _cli(["render", "--world", SMALL, "--out", str(blocker / "sub")], capsys)
    assert code != 0 and "cannot write to output folder" in err
