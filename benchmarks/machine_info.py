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


def warp_version() -> str | None:
    """warp-lang's version: its distribution's, else the module's own (an unpacked copy)."""
    from importlib import metadata

    try:
        return metadata.version("warp-lang")
    except metadata.PackageNotFoundError:
        pass
    try:
        import warp
    except ImportError:
        return None
    return str(warp.config.version)


def versions() -> dict[str, str | None]:
    """The versions of the libraries a physics measurement depends on."""
    from importlib import metadata

    import jax
    import mujoco

    out: dict[str, str | None] = {"jax": jax.__version__, "mujoco": mujoco.__version__}
    for name in ("mujoco-mjx", "gymnasium"):
        try:
            out[name.replace("-", "_")] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name.replace("-", "_")] = None
    out["warp"] = warp_version()
    return out


def device_slug() -> str:
    """JAX's default device kind as a file-name part (``"cpu"``, ``"nvidia_h100_80gb_hbm3"``)."""
    import re

    import jax

    device = jax.devices()[0]
    name = "cpu" if device.platform == "cpu" else str(device.device_kind)
    return re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_")
