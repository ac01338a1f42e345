"""A description of the machine a benchmark ran on."""

from __future__ import annotations

import os
import platform


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict:
    return {"cpu": cpu_name(), "cores": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform()}


def pin_allocator(threshold_bytes: int = 1 << 30) -> bool:
    """On glibc, fix malloc's mmap and trim thresholds (``mallopt``) so that the seed model's large
    temporaries are reused from the heap instead of being mapped afresh (and page-faulted) per forward.

    glibc adapts its mmap threshold to what the process frees; after the renderer has run, the forward's
    temporaries otherwise go back to fresh mmaps, a slower seed query (docs/findings.md). The price is that
    freed heap memory is not returned to the system (the process keeps its peak). Returns False where
    there is no glibc (nothing changed)."""
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3
    return bool(mallopt(M_MMAP_THRESHOLD, threshold_bytes)) and bool(mallopt(M_TRIM_THRESHOLD, threshold_bytes))
