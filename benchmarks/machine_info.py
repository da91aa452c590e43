"""Machine facts that every benchmark records beside its figures (shared by the scripts here)."""

from __future__ import annotations

import platform
from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name.

    Returns:
        The first ``model name`` of ``/proc/cpuinfo``, else ``platform.processor()``, else
        ``"unknown"``.
    """
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"
