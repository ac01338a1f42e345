"""Provenance and strict JSON (benchmarks.provenance): what a stored result was computed with."""

import json
import math

from benchmarks.provenance import localizer_id, provenance, sha256, strict, write_json
from tests.worlds import small


def test_strict_json_has_no_nan_and_is_written_whole(tmp_path):
    doc = {"a": math.nan, "b": [1.0, math.inf, {"c": -math.inf}], "d": "x", "e": 2}
    assert strict(doc) == {"a": None, "b": [1.0, None, {"c": None}], "d": "x", "e": 2}
    path = tmp_path / "m.json"
    write_json(path, doc)
    assert json.loads(path.read_text()) == strict(doc) and not list(tmp_path.glob("*.tmp"))


def test_a_model_localizer_is_named_with_its_checkpoints_content_hash(tmp_path):
    assert localizer_id("classical") == "classical" and localizer_id("oracle+classical") == "oracle+classical"
    ckpt = tmp_path / "a.pt"
    ckpt.write_bytes(b"weights one")
    first = localizer_id(str(ckpt))
    assert first == f"{ckpt}@{sha256(ckpt)[:12]}"
    ckpt.write_bytes(b"weights two, another size")
    assert localizer_id(str(ckpt)) != first  # a retrained checkpoint is another localizer
    assert localizer_id(f"{ckpt}+classical") == f"{localizer_id(str(ckpt))}+classical"


def test_the_block_states_the_scenario_the_checkpoints_and_what_the_caller_adds(tmp_path):
    ckpt = tmp_path / "b.pt"
    ckpt.write_bytes(b"w")
    block = provenance([str(ckpt)], small(route={"length_m": 123.0}, localization={"fusion": "replace"}),
                       seeds={"episode": 4})
    assert block["scenario"]["route"]["length_m"] == 123.0 and block["seeds"] == {"episode": 4}
    assert block["checkpoints"] == {str(ckpt): sha256(ckpt)} and block["package"]["name"] == "crossview-loop"
    assert json.loads(json.dumps(block))["scenario"]["localization"]["fusion"] == "replace"  # enums as values


def test_the_provenance_of_a_baseline_imports_no_model_code():
    """A baseline's run records its checkpoints (none) without importing torch (seconds per worker process)."""
    import subprocess
    import sys

    code = ("import sys; from benchmarks.provenance import provenance; p = provenance(['classical', 'oracle']); "
            "print('torch' in sys.modules, p['checkpoints'])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "{}"]
