"""Render a champion's episode with MuJoCo's renderer, headless included.

:func:`episode_frames` plays one episode in ``gymnasium.make(task, render_mode="rgb_array")``
with the float64 host network; :func:`headless_backend`, :func:`configure_headless_gl` and
:func:`check_gl` set up off-screen OpenGL (OSMesa or EGL); :func:`frames_to_strip`,
:func:`frames_to_animation` and :func:`save_gif` show frames. Headless set-up:
``docs/architecture.md`` ("Module notes").
"""

from __future__ import annotations

import ctypes.util
import os
import sys
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mbeann_jax.formats.champion import DEFAULT_OBS_CLIP, load_champion
from mbeann_jax.genomes.genome import Genome

GL_HELP = (
    "no OpenGL available for MuJoCo rendering (MUJOCO_GL={gl!r}): {err}. On a headless CPU "
    "machine install OSMesa (`apt-get install -y libosmesa6`) and set "
    "MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa, or use Mesa's EGL (`apt-get install -y "
    "libegl1 libegl-mesa0 libgl1-mesa-dri`, MUJOCO_GL=egl PYOPENGL_PLATFORM=egl); on a GPU "
    "machine set MUJOCO_GL=egl. MuJoCo reads "
    "MUJOCO_GL when it is first imported, so set it before importing mujoco (restart the "
    "kernel/process after changing it)."
)


def _gl_error(err: BaseException | str) -> RuntimeError:
    return RuntimeError(GL_HELP.format(gl=os.environ.get("MUJOCO_GL", ""), err=err))


def headless_backend() -> str:
    """The off-screen OpenGL this machine has libraries for: ``"osmesa"`` or ``"egl"``.

    OSMesa (``libOSMesa``) when it is installed, else EGL when ``libEGL`` is (Mesa's EGL
    renders on the CPU too, through llvmpipe, with no display and no GPU), else ``"osmesa"``,
    whose error then says what to install. Only looks for the libraries; :func:`check_gl`
    proves that a context can be made.

    Returns:
        The backend name, a value for ``MUJOCO_GL``.
    """
    if ctypes.util.find_library("OSMesa"):
        return "osmesa"
    if ctypes.util.find_library("EGL"):
        return "egl"
    return "osmesa"


def configure_headless_gl(backend: str = "auto") -> bool:
    """Select an off-screen OpenGL for MuJoCo when nothing is configured yet.

    Sets ``MUJOCO_GL`` and ``PYOPENGL_PLATFORM`` to ``backend`` if ``MUJOCO_GL`` is unset,
    there is no ``DISPLAY`` and MuJoCo's GL module has not been imported yet (after that the
    choice is fixed for the process).

    Args:
        backend: ``"osmesa"`` (CPU), ``"egl"`` (GPU, or Mesa's on a CPU) or ``"auto"``
            (default: :func:`headless_backend`, the one whose library is installed).

    Returns:
        True if the variables were set by this call.
    """
    if backend not in ("auto", "osmesa", "egl"):
        raise ValueError(f"backend must be 'auto', 'osmesa' or 'egl', got {backend!r}")
    if os.environ.get("MUJOCO_GL") or os.environ.get("DISPLAY"):
        return False
    if "mujoco" in sys.modules:
        return False
    if backend == "auto":
        backend = headless_backend()
    os.environ["MUJOCO_GL"] = backend
    os.environ["PYOPENGL_PLATFORM"] = backend
    return True


def check_gl() -> str:
    """Render one tiny frame to prove that MuJoCo can render here.

    Returns:
        The OpenGL backend in use (the value of ``MUJOCO_GL``, ``"glfw"`` if unset).

    Raises:
        RuntimeError: with install/set-up instructions when no OpenGL context can be made.
    """
    try:
        import mujoco  # read MUJOCO_GL when first imported: configure_headless_gl goes first
    except Exception as e:  # pragma: no cover - mujoco is a dependency
        raise _gl_error(e) from e
    model = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><light pos='0 0 1'/><geom type='sphere' size='0.1'/>"
        "</worldbody></mujoco>"
    )
    data = mujoco.MjData(model)
    renderer = None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            renderer = mujoco.Renderer(model, 8, 8)
            renderer.update_scene(data)
            img = renderer.render()
    except Exception as e:  # mujoco.FatalError, ImportError, GLFW errors ...
        raise _gl_error(f"{type(e).__name__}: {e}") from e
    finally:
        if renderer is not None:
            try:
                renderer.close()
            except Exception:  # pragma: no cover - best effort
                pass
    if img.shape != (8, 8, 3):  # pragma: no cover - defensive
        raise _gl_error(f"unexpected frame shape {img.shape}")
    return os.environ.get("MUJOCO_GL") or "glfw"


def _champion_parts(champion: Any, task: str | None) -> tuple[Any, dict[str, Any] | None, str]:
    """(genome, normalizer or None, task) of a champion path, dict or Genome."""
    if isinstance(champion, (str, os.PathLike)):
        champion = load_champion(Path(champion))
    if isinstance(champion, Genome):
        if task is None:
            raise ValueError("task is required when rendering a bare Genome")
        return champion, None, task
    if not isinstance(champion, Mapping) or "genome" not in champion:
        raise ValueError(
            "champion must be a champion file path, a champion dict (load_champion) or a Genome, "
            f"got {type(champion).__name__}"
        )
    genome = champion["genome"]
    if isinstance(genome, Mapping):
        genome = Genome.from_json(dict(genome))
    norm = champion.get("normalizer")
    if norm is not None:
        clip = champion.get("obs_clip") or DEFAULT_OBS_CLIP  # load_champion always sets it
        norm = {
            "mean": np.asarray(norm["mean"], np.float64),
            "std": np.asarray(norm["std"], np.float64),
            "clip": None if clip is None else float(clip),
        }
    task = task or champion.get("task")
    if not task:
        raise ValueError("the champion names no task; pass task=...")
    return genome, norm, str(task)


def episode_frames(
    champion: Any,
    task: str | None = None,
    steps: int = 1000,
    every: int = 1,
    width: int = 320,
    height: int = 240,
    seed: int = 0,
    normalizer: Mapping[str, Sequence[float]] | None = None,
    camera: str | None = "track",
    env_kwargs: Mapping[str, Any] | None = None,
) -> tuple[list[np.ndarray], dict[str, Any]]:
    """Play one episode of a champion in its Gymnasium task and render frames.

    Args:
        champion: a champion file path, a champion dict (``formats.champion.load_champion``, its
            ``genome`` a ``Genome`` or its JSON) or a bare ``Genome``.
        task: the Gymnasium task id (default: the champion's ``task``).
        steps: maximum number of environment steps (the episode may terminate earlier).
        every: keep one frame every ``every`` steps (the reset frame is always kept).
        width: frame width in pixels.
        height: frame height in pixels.
        seed: the reset seed of the environment.
        normalizer: ``{"mean", "std"}`` (and optionally ``"clip"``, default 5) overriding the
            champion's normalizer (whose clip is the champion's ``obs_clip``); with neither,
            the raw observation is fed (as for MBEANN without input normalization).
        camera: name of a model camera to render from; the default ``"track"`` is the
            side camera that follows the robot in the HalfCheetah, Hopper and Walker2d models
            (Gymnasium's default free camera stays put while the robot runs out of view). An
            unknown name or None uses Gymnasium's default camera.
        env_kwargs: extra keyword arguments for ``gymnasium.make``.

    Returns:
        ``(frames, info)``: a list of (height, width, 3) uint8 arrays, and
        ``{"return", "length", "terminated", "task"}`` of the episode.

    Raises:
        RuntimeError: when no OpenGL is available (see :func:`check_gl`).
        ValueError: on bad arguments, or a genome whose sizes do not fit the task.
    """
    if steps < 1 or every < 1:
        raise ValueError(f"steps and every must be >= 1, got steps={steps}, every={every}")
    genome, norm, task = _champion_parts(champion, task)
    if normalizer is not None:
        norm = {
            "mean": np.asarray(normalizer["mean"], np.float64),
            "std": np.asarray(normalizer["std"], np.float64),
            "clip": normalizer.get("clip", DEFAULT_OBS_CLIP),
        }
    env = _make_env(task, width, height, camera, env_kwargs)
    try:
        check_gl()
        frames, info = _play(env, genome, norm, task, steps, every, seed)
    finally:
        env.close()
    return frames, info


def _make_env(task: str, width: int, height: int, camera: str | None, env_kwargs: Any) -> Any:
    """``gymnasium.make(task, render_mode="rgb_array", ...)``, its errors said for rendering."""
    import gymnasium as gym  # optional and slow to import, as MuJoCo, matplotlib and Pillow here

    from mbeann_jax.envs.quiet import mujoco_warnings_to_log  # imports MuJoCo

    kwargs = dict(env_kwargs or {})
    if camera is not None:
        kwargs.setdefault("camera_name", camera)
    try:
        with mujoco_warnings_to_log(task):  # HalfCheetah's settotalmass warning
            return gym.make(task, render_mode="rgb_array", width=width, height=height, **kwargs)
    except gym.error.Error as e:
        raise ValueError(
            f"cannot make Gymnasium task {task!r} for rendering ({e}); only Gymnasium MuJoCo "
            "tasks (HalfCheetah-v5, Hopper-v5, Walker2d-v5) can be rendered"
        ) from e


def _play(
    env: Any, genome: Any, norm: Any, task: str, steps: int, every: int, seed: int
) -> tuple[list[np.ndarray], dict[str, Any]]:
    """One episode of ``genome`` in ``env`` with the float64 host network: its frames and
    ``{"return", "length", "terminated", "task"}``."""
    from mbeann_jax.bridge.phenotype import (  # imports JAX: only when an episode is played
        HostNetwork,
        network_inputs,
        outputs_to_actions,
        transform,
    )

    obs_dim = int(np.prod(env.observation_space.shape))
    act_dim = int(np.prod(env.action_space.shape))
    if (genome.n_inputs, genome.n_outputs) != (obs_dim, act_dim):
        raise ValueError(
            f"the genome has {genome.n_inputs} inputs and {genome.n_outputs} outputs, but "
            f"{task} has {obs_dim} observations and {act_dim} actions"
        )
    low, high = env.action_space.low, env.action_space.high
    net = HostNetwork(transform([genome]))
    values = net.initial_values()
    obs, _ = env.reset(seed=seed)
    frames = [_render(env)]
    total, length, terminated = 0.0, 0, False
    for t in range(steps):
        x = np.asarray(obs, np.float64)[None]
        if norm is not None:
            x = network_inputs(x, norm["mean"], norm["std"], norm.get("clip", DEFAULT_OBS_CLIP))
        values, y = net.step(values, x)
        action = np.clip(outputs_to_actions(y[0], low, high), low, high)
        obs, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        length += 1
        if (t + 1) % every == 0 or terminated or truncated:
            frames.append(_render(env))
        if terminated or truncated:
            break
    return frames, {"return": total, "length": length, "terminated": bool(terminated), "task": task}


def _render(env: Any) -> np.ndarray:
    try:
        frame = env.render()
    except Exception as e:
        raise _gl_error(f"{type(e).__name__}: {e}") from e
    return np.asarray(frame, dtype=np.uint8).copy()


def frames_to_strip(
    frames: Sequence[np.ndarray], n: int = 6, ncols: int | None = None, pad: int = 2
) -> np.ndarray:
    """Tile ``n`` evenly spaced frames into one image (a strip, or a grid with ``ncols``).

    Args:
        frames: (H, W, 3) uint8 frames, all of one size.
        n: number of frames to keep (all if there are fewer).
        ncols: frames per row (default: all in one row).
        pad: white pixels between frames.

    Returns:
        One (rows * (H + pad) - pad, ncols * (W + pad) - pad, 3) uint8 image.
    """
    if len(frames) == 0:
        raise ValueError("no frames to tile")
    shapes = {np.shape(f) for f in frames}
    if len(shapes) != 1:
        raise ValueError(f"frames must all have one shape, got {sorted(shapes)}")
    n = max(1, min(int(n), len(frames)))
    idx = np.unique(np.linspace(0, len(frames) - 1, n).round().astype(int))
    chosen = [np.asarray(frames[i], np.uint8) for i in idx]
    ncols = len(chosen) if ncols is None else max(1, min(int(ncols), len(chosen)))
    rows = -(-len(chosen) // ncols)
    h, w, c = chosen[0].shape
    out = np.full((rows * (h + pad) - pad, ncols * (w + pad) - pad, c), 255, np.uint8)
    for k, f in enumerate(chosen):
        r, q = divmod(k, ncols)
        out[r * (h + pad) : r * (h + pad) + h, q * (w + pad) : q * (w + pad) + w] = f
    return out


def frames_to_animation(frames: Sequence[np.ndarray], fps: int = 30, dpi: int = 80) -> Any:
    """A matplotlib animation of the frames (show it with ``anim.to_jshtml()``).

    Args:
        frames: (H, W, 3) uint8 frames.
        fps: frames per second.
        dpi: figure resolution (the figure is sized to the frames).

    Returns:
        A ``matplotlib.animation.FuncAnimation`` (its figure is closed, so it is not drawn
        twice in a notebook).
    """
    import matplotlib.pyplot as plt
    from matplotlib import animation

    if len(frames) == 0:
        raise ValueError("no frames to animate")
    h, w = np.shape(frames[0])[:2]
    fig = plt.figure(figsize=(w / dpi, h / dpi), dpi=dpi)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_axis_off()
    im = ax.imshow(frames[0])

    def update(i: int) -> list[Any]:
        im.set_data(frames[i])
        return [im]

    anim = animation.FuncAnimation(
        fig, update, frames=len(frames), interval=1000.0 / fps, blit=True
    )
    plt.close(fig)
    return anim


def save_gif(frames: Sequence[np.ndarray], path: str | os.PathLike[str], fps: int = 30) -> Path:
    """Write the frames as an animated GIF (Pillow).

    Args:
        frames: (H, W, 3) uint8 frames.
        path: the file to write.
        fps: frames per second.

    Returns:
        The path written.
    """
    from PIL import Image

    if len(frames) == 0:
        raise ValueError("no frames to save")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(np.asarray(f, np.uint8)) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path
