"""The console script: a user error exits non-zero with one line and no traceback."""

import subprocess
import sys


def test_console_script_exits_non_zero_without_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "benchmarks.cli", "render", "--world", "nowhere",
                           "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("cvloop: error: unknown world kind") and "Traceback" not in proc.stderr
