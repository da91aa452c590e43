"""Quiet by default: importing the library and building tasks prints nothing, writes no file.

Run in a fresh interpreter in an empty folder, under the conditions that make the physics
libraries talk: mujoco-mjx imported without NVIDIA Warp (blocked here, as on a machine without
it; it then prints ``Failed to import warp``), Gymnasium's HalfCheetah XML loaded (MuJoCo's
``settotalmass`` deprecation warning) and a simulation that diverges (MuJoCo's ``Nan, Inf or
huge value`` warning). Nothing may reach stdout or stderr and no ``MUJOCO_LOG.TXT`` may appear;
the messages are on the ``mbeann_jax`` logger instead, at INFO level, which Python does not
show unless asked.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = """
import json, logging, sys
sys.modules["warp"] = None  # mujoco-mjx without Warp

records = []


class Keep(logging.Handler):
    def emit(self, record):
        records.append((record.levelno, record.getMessage()))


# Keep the library's records here (and only here) to check what they say.
library = logging.getLogger("mbeann_jax")
library.addHandler(Keep())
library.setLevel(logging.INFO)
library.propagate = False

import numpy as np

from mbeann_jax import envs
import mbeann_jax
from mbeann_jax.envs.native import NativeBatchEnv

cheetah = envs.make("HalfCheetah-v5")  # imports brax and mujoco-mjx, loads the XML
toy = envs.make("PointReach-v0")
native = NativeBatchEnv("HalfCheetah-v5", nsim=2, threads=1)
native.reset(np.array([0, 1]))
step = native.step(np.array([[np.nan] * 6, [0.0] * 6]))  # the first simulation diverges
library.setLevel(logging.NOTSET)  # Python's default: INFO records are not shown
shown = logging.getLogger("mbeann_jax.envs").isEnabledFor(logging.INFO)
with open("records.json", "w") as f:
    json.dump({"records": records, "diverged": step.diverged.tolist(), "shown": shown,
               "library": mbeann_jax.__file__, "envs": envs.__file__}, f)
"""


def test_import_and_first_use_print_nothing_and_write_no_log_file(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout == ""
    assert done.stderr == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["records.json"]  # no MUJOCO_LOG.TXT
    result = json.loads((tmp_path / "records.json").read_text())
    assert result["library"].startswith(str(ROOT)) and result["envs"].startswith(str(ROOT))
    assert result["diverged"] == [True, False]  # the physics' own divergence test still counts
    assert {level for level, _ in result["records"]} == {20}  # logging.INFO
    assert not result["shown"]
    text = "\n".join(message for _, message in result["records"])
    assert "Failed to import warp" in text
    assert "settotalmass" in text
    assert "MuJoCo reset 1 diverged HalfCheetah-v5 simulation(s)" in text


def test_concurrent_model_loads_route_every_warning_to_the_log(caplog) -> None:
    """MuJoCo has one warning handler per process: envs built in several threads at once (an
    evaluator's or a benchmark's compile threads) must each log their own warnings, none lost
    to the terminal or to a handler another thread has already put back."""
    import concurrent.futures
    import logging

    import mujoco

    from mbeann_jax.envs.quiet import mujoco_warnings_to_log
    from mbeann_jax.envs.tasks import TaskRules

    path = TaskRules("HalfCheetah-v5").spec.xml_path  # its XML warns about settotalmass

    def load(_: int) -> int:
        with mujoco_warnings_to_log(path):
            return mujoco.MjModel.from_xml_path(path).nq

    caplog.set_level(logging.INFO, logger="mbeann_jax.envs")
    loads = 96
    with concurrent.futures.ThreadPoolExecutor(8) as pool:
        assert set(pool.map(load, range(loads))) == {9}
    warned = [r for r in caplog.records if "settotalmass" in r.getMessage()]
    assert len(warned) == loads
