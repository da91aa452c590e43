"""Facts that every benchmark records beside its figures (shared by the scripts here): the
machine, and the physics that was stepped.

``physics_of(source)`` gives the fields every result names its physics by:

* ``physics``: ``"jax"`` (MJX's JAX physics, or a pure-JAX task such as the toy task),
  ``"warp"`` (MuJoCo Warp through MJX), ``"mujoco"`` (C MuJoCo: the native backend and
  ``gymnasium.make``), or None (nothing was stepped);
* ``solver_iterations`` and ``ls_iterations``: the constraint solver's Newton and line-search
  iterations as the stepped model had them (None for a task without a MuJoCo model);
* ``precision``: ``"float32"`` or ``"float64"`` (None where nothing was stepped).
"""

from __future__ import annotations

import platform
from pathlib import Path
from typing import Any

NO_PHYSICS: dict[str, Any] = {
    "physics": None,
    "solver_iterations": None,
    "ls_iterations": None,
    "precision": None,
}
"""The physics fields of a measurement that steps no environment (host-side work only)."""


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


def _mujoco_model(model: Any) -> dict[str, Any]:
    return {
        "physics": "mujoco",
        "solver_iterations": int(model.opt.iterations),
        "ls_iterations": int(model.opt.ls_iterations),
        "precision": "float64",
    }


def physics_of(source: Any) -> dict[str, Any]:
    """The physics a measurement stepped, read from what stepped it.

    Args:
        source: an evaluator (``backend`` ``"mjx"``: its env; ``"mujoco"``: its task and
            options), an MJX env (``envs.make``: its ``impl``, solver settings and
            precision), a pure-JAX env without a MuJoCo model (the toy task), a
            ``NativeBatchEnv``, a ``gymnasium.make`` env of a MuJoCo task, a
            ``mujoco.MjModel``, or None (nothing stepped).

    Returns:
        ``{"physics", "solver_iterations", "ls_iterations", "precision"}`` (module docstring).
    """
    if source is None:
        return dict(NO_PHYSICS)
    backend = getattr(source, "backend", None)
    if backend == "mujoco" and hasattr(source, "task_options"):  # the native evaluator
        from mbeann_jax.envs.native import NativeBatchEnv

        probe = NativeBatchEnv(source.task, 1, threads=1, **source.task_options)
        return _mujoco_model(probe.model)
    if backend == "mjx" and hasattr(source, "env"):  # the MJX evaluator
        return physics_of(source.env)
    if hasattr(source, "opt") and hasattr(source.opt, "ls_iterations"):  # an MjModel
        return _mujoco_model(source)
    model = getattr(getattr(source, "unwrapped", source), "model", None)
    if model is not None and hasattr(model, "opt"):  # NativeBatchEnv, gymnasium.make
        return _mujoco_model(model)
    iterations = getattr(source, "solver_iterations", None)
    ls = getattr(source, "ls_iterations", None)
    return {
        "physics": getattr(source, "impl", None) or "jax",
        "solver_iterations": None if iterations is None else int(iterations),
        "ls_iterations": None if ls is None else int(ls),
        "precision": getattr(source, "precision", None) or "float32",
    }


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
