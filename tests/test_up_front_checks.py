"""Runs refused before anything is evaluated: unknown env options, a batch that cannot fit."""

from __future__ import annotations

import re

import jax
import pytest

from mbeann_jax import cli, envs, presets, run
from mbeann_jax.envs.native import NativeBatchEnv
from mbeann_jax.envs.tasks import TaskRules
from mbeann_jax.evaluation.native import NativeEvaluator
from mbeann_jax.evaluation.spec import EvalSpec
from mbeann_jax.runs import memory

HOPPER_OPTIONS = "its options are: forward_reward_weight, ctrl_cost_weight, healthy_reward"


class _NeverEvaluate:
    """An evaluator that fails the test if a run gets as far as using it."""

    observation_size = action_size = 2
    n_compiles = 0

    def evaluate(self, *args, **kwargs):
        raise AssertionError("the run was not refused before its first evaluation")


# ---------------------------------------------------------------- unknown env options


def test_an_unknown_env_option_of_a_gymnasium_task_is_one_clear_error_up_front(tmp_path, capsys):
    out = tmp_path / "b"
    argv = ["run", "--task", "Hopper-v5", "--algorithm", "split-mbeann", "--trials", "1"]
    argv += ["--population", "10", "--generations", "2", "--episode-steps", "50"]
    argv += ["--env-options", '{"dtt": 2}', "--out", str(out)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert (
        err.startswith("mbeann-jax: error: Hopper-v5 has no option(s) dtt; ")
        and err.count("\n") == 1
    ), err
    assert HOPPER_OPTIONS in err and "Traceback" not in err
    assert not out.exists()  # refused with the settings, before any run directory or evaluator


@pytest.mark.parametrize("backend", ["auto", "mujoco", "mjx"])
def test_every_backend_refuses_it_when_the_settings_are_made(backend):
    message = re.escape("Hopper-v5 has no option(s) dtt, zzz; ") + HOPPER_OPTIONS
    bad = {"dtt": 2, "zzz": 1, "ctrl_cost_weight": 0.2}
    with pytest.raises(ValueError, match=message):
        presets.paper("Hopper-v5", "split-mbeann", backend=backend, env_options=bad)
    with pytest.raises(ValueError, match=message):
        EvalSpec("Hopper-v5", backend=backend, env_options=bad)
    good = {"ctrl_cost_weight": 0.2, "solver_iterations": 2, "precision": "float32"}
    config = presets.paper("Hopper-v5", "split-mbeann", backend=backend, env_options=good)
    assert config.eval_spec().env_options == good


def test_the_native_environment_and_the_task_rules_say_the_same():
    for make in (
        lambda: TaskRules("Hopper-v5", dtt=2),
        lambda: NativeBatchEnv("Hopper-v5", 1, threads=1, dtt=2),
        lambda: NativeEvaluator("Hopper-v5", threads=1, dtt=2),
    ):
        with pytest.raises(ValueError, match=re.escape("Hopper-v5 has no option(s) dtt; ")):
            make()  # a ValueError naming the task's options, not a TypeError


def test_check_options_of_the_registry_entry_names_the_options():
    factory = envs.load_entry_point(envs.entry_point("Hopper-v5"))
    with pytest.raises(ValueError, match=r"Hopper-v5 has no option\(s\) dtt; its options are: "):
        envs.check_options("Hopper-v5", factory, {"dtt": 2})
    envs.check_options("Hopper-v5", factory, {"ctrl_cost_weight": 0.2, "solver_iterations": 2})


# ---------------------------------------------------------------- a batch that cannot fit


def test_an_absurd_population_is_refused_before_evaluation_with_the_figures(tmp_path):
    config = presets.for_task("_nonfinite_problems:SOME_NAN", population=10**9, generations=2)
    out = tmp_path / "huge"
    figures = (
        r"population x trials = 1,000,000,000 x 3 = 3,000,000,000 genomes need about "
        r"[\d,]+\.\d GiB of host memory \(about [\d.]+ KiB each at generation 0, more as the "
        r"networks grow\); this machine has [\d,]+\.\d GiB"
    )
    with pytest.raises(ValueError, match=figures):
        run(config, trials=3, out=out, evaluator=_NeverEvaluate())
    assert not out.exists()


def test_the_command_line_refuses_it_too(tmp_path, capsys):
    argv = ["run", "--task", "Hopper-v5", "--algorithm", "mbeann", "--population", "1000000000"]
    argv += ["--generations", "1", "--backend", "mujoco", "--out", str(tmp_path / "r")]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "mbeann-jax: error: population x trials = 1,000,000,000 x 1 = " in err
    assert "GiB of host memory" in err and "this machine has" in err
    assert not (tmp_path / "r").exists()


def test_the_estimate_fits_a_paper_sized_run_and_scales_with_the_batch():
    config = presets.paper("Hopper-v5", "split-mbeann", backend="mujoco")  # population 500
    small = memory.check_batch_fits(config, 30)
    assert small.genomes == 15_000 and small.host_bytes < 2**30  # well under a GiB
    assert memory.estimate(config, 60).host_bytes == 2 * small.host_bytes
    with pytest.raises(ValueError, match="15,000 genomes need about 0.2 GiB of host memory"):
        memory.check_batch_fits(config, 30, host_bytes=2**27)
    assert memory.host_memory_bytes() is None or memory.host_memory_bytes() > 2**27


def test_on_an_accelerator_the_device_memory_is_checked_too(monkeypatch):
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")  # auto then picks MJX
    config = presets.paper("Hopper-v5", "split-mbeann", population=100_000)
    est = memory.estimate(config, 30)
    assert est.device_bytes > 0 and est.host_bytes > est.device_bytes
    with pytest.raises(ValueError, match=r"3,000,000 genomes need about [\d.]+ GiB of device "):
        memory.check_batch_fits(config, 30, host_bytes=2**50, device=("H100", 2**30))
    memory.check_batch_fits(config, 30, host_bytes=2**50, device=("H100", 2**40))
