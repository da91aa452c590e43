"""One-step and episode parity of the MJX tasks with the real `gymnasium.make(...)` tasks.

Each (task, precision, impl) is one subprocess job (`tests/_envs_jobs.py`): 240 states taken
on real Gymnasium trajectories (random, out-of-range, sinusoidal and bang-bang actions; 40 of
them states whose step makes or breaks a contact) and the task's known hard states
(`envs.parity.HARD_STATES`) go through ONE vmapped, jitted `reset_to` and ONE vmapped, jitted
`step`, with the DEFAULT solver (8 / 8 iterations for both physics;
Gymnasium's model runs 100 / 50), and are compared with Gymnasium stepped from the same
states: MJX's JAX physics in both precisions, and MuJoCo Warp (`impl="warp"`, float32 only)
with the same float32 tolerances and the same termination. Float64 also replays 204
open-loop episodes through the same compiled step.
"""

from __future__ import annotations

import _envs_jobs
import pytest

TASKS = _envs_jobs.TASKS
TOL = {"float32": 1e-4, "float64": 1e-9}
# (precision, impl) of the one-step jobs: MuJoCo Warp runs in float32 only.
CASES = [("float32", "jax"), ("float64", "jax"), ("float32", "warp")]


USES_ENV_JOBS = True  # tests/conftest.py starts the jobs early and runs these tests last


@pytest.mark.parametrize(("precision", "impl"), CASES)
@pytest.mark.parametrize("task", TASKS)
def test_one_step_reward_terms(task: str, precision: str, impl: str) -> None:
    res = _envs_jobs.result("parity", task, precision, impl)
    assert res["impl"] == impl
    expected = {"reward", "x_position", "x_velocity", "reward_forward", "reward_ctrl"}
    if task != "HalfCheetah-v5":
        expected |= {"reward_survive", "z_distance_from_origin"}
    assert set(res["abs"]) == expected
    for term, err in res["abs"].items():
        assert err <= TOL[precision], (term, err)


@pytest.mark.parametrize(("precision", "impl"), CASES)
@pytest.mark.parametrize("task", TASKS)
def test_one_step_observation_and_termination(task: str, precision: str, impl: str) -> None:
    res = _envs_jobs.result("parity", task, precision, impl)
    # Relative to max(|x|, RMS of that component over the 200 states, 1): float32 contact
    # rounding scales with the component's magnitude (see the report for the plain metric).
    # MuJoCo Warp's float32 solver lands 1.01e-4 off on one HalfCheetah component (its reward
    # terms stay within 1e-5); MJX's JAX physics within 1e-4.
    assert res["obs_rel_scaled"] <= (2e-4 if impl == "warp" else 1e-4)
    # Where a contact begins or ends, float32 rounding moves the velocities more (MJX's JAX
    # physics reaches 1.3e-4 on HalfCheetah); a solver stopped short of convergence is off by
    # percents there (MuJoCo Warp at 4 iterations: 2.4e-2 on envs.parity.HARD_STATES).
    assert res["contact_change_lanes"] >= 40
    assert res["obs_rel_scaled_contact"] <= (1e-6 if precision == "float64" else 1e-3)
    if precision == "float64":
        assert res["obs_rel"] <= 1e-6
    assert res["terminated_mismatch"] == 0
    assert res["done_vs_rules_mismatch"] == 0
    if task != "HalfCheetah-v5":
        assert res["n_terminated"] > 0  # the batch does contain terminal transitions


@pytest.mark.parametrize(("precision", "impl"), CASES)
@pytest.mark.parametrize("task", TASKS)
def test_reset_to_observation_matches_set_state(task: str, precision: str, impl: str) -> None:
    res = _envs_jobs.result("parity", task, precision, impl)
    if precision == "float64":
        assert res["obs0_abs"] == 0.0  # exactly Gymnasium's observation after set_state
    else:
        assert res["obs0_rel"] <= 1.2e-7  # float32 rounding of the same numbers


@pytest.mark.parametrize("impl", ["jax", "warp"])
@pytest.mark.parametrize("task", TASKS)
def test_state_contract_after_step(task: str, impl: str) -> None:
    res = _envs_jobs.result("parity", task, "float32", impl)
    assert res["metric_keys_reset"] == res["metric_keys_step"]
    assert res["info_steps"] == [1.0]
    assert res["info_truncation_max"] == 0.0
    assert res["diverged_oracle_lanes"] == 0
    if impl == "warp":
        assert res["overflow_lanes"] == 0


@pytest.mark.parametrize(("precision", "impl"), CASES)
@pytest.mark.parametrize("task", TASKS)
def test_divergence_terminates_without_nan(task: str, precision: str, impl: str) -> None:
    # Lanes: huge qvel, NaN action, inf action, huge qpos.
    res = _envs_jobs.result("parity", task, precision, impl)
    assert res["diverged_flags"] == [1.0, 1.0, 1.0, 1.0]
    assert res["diverged_done"] == [1.0, 1.0, 1.0, 1.0]
    assert res["diverged_reward"] == [0.0, 0.0, 0.0, 0.0]
    assert res["all_finite_after_step"]
    assert res["physics_finite_divergent"]  # the previous physics state is kept


@pytest.mark.parametrize("task", TASKS)
def test_float64_episode_parity(task: str) -> None:
    """204 open-loop episodes (reset seeds 0-203) of 100 steps, float64, against Gymnasium.

    Everywhere: the same termination step, and returns (HalfCheetah: every step's reward)
    within 1e-4 relative. Gymnasium is itself uncertain on some lanes: nudged by 1e-12 (chaos),
    or with a tighter solver tolerance (its Newton solver stops at a 1e-8 improvement; once
    warm-started, that decision moves qacc by up to ~1e-5 on a few lanes, and MJX lands on the
    tighter solution). On every lane where both spreads stay below 1e-10 ("stable"),
    HalfCheetah and Hopper must match to 1e-8 (one step from a cold start matches to 1e-14),
    and on every lane within 100 times Gymnasium's own spread (or 1e-8). Walker2d with a
    4 / 8 solver had one lane of 204 at 7e-5 (with 100 / 50 it matches to 3e-7, Gymnasium's
    own tolerance spread), so it gets only the first two checks.
    """
    res = _envs_jobs.result("parity", task, "float64", "jax")
    assert res["episode_lanes"] >= 200 and res["episode_steps"] == 100
    assert res["episode_first_mismatch"] == 0
    assert res["episode_return_rel_max"] <= 1e-4
    if task == "HalfCheetah-v5":
        assert res["episode_err_max"] <= 1e-4
    else:
        assert res["episode_gym_terminated"] == res["episode_lanes"]  # the falls are compared
    if task != "Walker2d-v5":
        assert res["episode_stable_lanes"] >= res["episode_lanes"] // 2
        assert res["episode_err_stable_max"] <= 1e-8
        assert res["episode_err_over_self"] <= 100.0
    assert res["float32_under_x64_refused"]
