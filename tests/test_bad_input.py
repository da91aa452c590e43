"""Bad input and damaged files: one clear line naming the problem (exit status 2), never a
traceback, a silent overwrite or a silently empty result.

One small toy-task run (2 trials) is made once; each test damages its own copy.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import _gl
import numpy as np
import pytest

from mbeann_jax import cli
from mbeann_jax.formats.files import FileError, FileWarning, NoChampionError
from mbeann_jax.formats.history_io import load_champion, read_history

REPO = Path(__file__).resolve().parents[1]

TOY = ["--task", "PointReach-v0", "--algorithm", "split-mbeann", "--population", "6"]
TOY += ["--generations", "2", "--episode-steps", "10", "--chunk-steps", "10", "--no-progress"]


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("toy") / "run"
    assert cli.main(["run", *TOY, "--trials", "2", "--out", str(out)]) == 0
    return out


@pytest.fixture
def run_copy(toy_run, tmp_path) -> Path:
    dst = tmp_path / "run"
    shutil.copytree(toy_run, dst)
    return dst


def _error(argv, capsys) -> str:
    capsys.readouterr()
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("mbeann-jax: error: ") and err.count("\n") == 1, err
    return err


# ---------------------------------------------------------------- 1: rendering without GL


def _pytest(args: list[str], env: dict[str, str], cwd: Path) -> subprocess.CompletedProcess:
    env = {**env, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))}
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.parametrize("ci", [False, True])
def test_rendering_test_without_gl_skips_with_the_install_line_but_fails_under_ci(ci, tmp_path):
    env = dict(os.environ)
    env.pop("DISPLAY", None)
    env["MUJOCO_GL"] = "no-such-gl"  # a backend MuJoCo cannot make: no OpenGL here
    env.pop("PYOPENGL_PLATFORM", None)
    env.pop("CI", None)
    if ci:
        env["CI"] = "true"
    test = f"{REPO / 'tests' / 'test_render.py'}::test_episode_frames_headless"
    proc = _pytest([test], env, tmp_path)
    out = proc.stdout
    assert "apt-get install -y libosmesa6" in out and "no OpenGL for MuJoCo rendering" in out
    assert "no-such-gl" in out  # what was tried, and why it failed
    if ci:
        assert proc.returncode == 1 and "1 failed" in out and "CI must run" in out, out[-2000:]
    else:
        assert proc.returncode == 0 and "1 skipped" in out and "SKIPPED" in out, out[-2000:]


def test_no_gl_decision(monkeypatch):
    monkeypatch.setattr(_gl, "_find", lambda: (None, ("MUJOCO_GL=osmesa: library not found",)))
    monkeypatch.delenv("CI", raising=False)
    why = "libosmesa6.*Tried: MUJOCO_GL=osmesa: library not found"
    with pytest.raises(pytest.skip.Exception, match=why):
        _gl.gl_backend()
    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="CI must run the rendering tests"):
        _gl.gl_backend()
    monkeypatch.setattr(_gl, "_find", lambda: ("egl", ()))
    assert _gl.gl_backend() == "egl" and _gl.gl_env()["PYOPENGL_PLATFORM"] == "egl"


def test_headless_backend_picks_an_installed_library(monkeypatch):
    import ctypes.util

    from mbeann_jax.analysis import render

    found = {"OSMesa": None, "EGL": "libEGL.so.1"}
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: found.get(name))
    assert render.headless_backend() == "egl"
    found["OSMesa"] = "libOSMesa.so.8"
    assert render.headless_backend() == "osmesa"
    found.update(OSMesa=None, EGL=None)
    assert render.headless_backend() == "osmesa"  # whose error says what to install


# ---------------------------------------------------------------- 2: --out


def test_out_pointing_at_a_file_is_a_clear_error(tmp_path, capsys):
    target = tmp_path / "notes.txt"
    target.write_text("mine\n")
    err = _error(["run", *TOY, "--out", str(target)], capsys)
    assert f"{target} is a file, not a folder" in err
    assert target.read_text() == "mine\n"
    err = _error(["experiment", *TOY[:2], "--algorithms", "mbeann", "--out", str(target)], capsys)
    assert "is a file, not a folder" in err


def test_out_into_a_foreign_non_empty_folder_is_refused(tmp_path, capsys):
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "history.csv").write_text("my own data\n")
    err = _error(["run", *TOY, "--out", str(folder)], capsys)
    assert f"{folder} is a folder that holds other files (history.csv) but no run" in err
    assert "choose another --out" in err
    assert (folder / "history.csv").read_text() == "my own data\n"
    assert sorted(p.name for p in folder.iterdir()) == ["history.csv"]
    exp = ["experiment", *TOY[:2], "--algorithms", "mbeann", "--trials", "1"]
    err = _error([*exp, "--out", str(folder)], capsys)
    assert "but no experiment (experiment.json)" in err


def test_a_run_stopped_before_config_json_says_so_and_can_start_again(tmp_path, capsys):
    out = tmp_path / "early"
    (out / "champions").mkdir(parents=True)  # all a run writes before config.json
    err = _error(["resume", str(out), "--no-progress"], capsys)
    assert "stopped before it wrote its first file, so there is nothing to resume" in err
    assert "mbeann-jax run" in err
    assert cli.main(["run", *TOY, "--out", str(out)]) == 0  # the same folder is accepted
    assert (out / "config.json").is_file()
    err = _error(["resume", str(tmp_path / "absent")], capsys)
    assert "does not exist" in err


# ---------------------------------------------------------------- 3: damaged files


def test_corrupt_champion_names_the_file(run_copy, capsys):
    best = run_copy / "champions" / "trial01_best.json"
    best.write_text('{"task": "PointReach-v0", "genome": {')
    err = _error(["evaluate", str(run_copy), "--no-mjx"], capsys)
    assert f"{best} is not valid JSON (line 1 column" in err and "champion file" in err
    best.write_text("")
    assert "is empty" in _error(["evaluate", str(run_copy), "--no-mjx"], capsys)


def test_huge_integer_in_a_champion_is_a_clear_error(run_copy, capsys):
    best = run_copy / "champions" / "trial00_best.json"
    data = json.loads(best.read_text())
    data["genome"]["nodes"]["id"][0] = 10**40
    best.write_text(json.dumps(data))
    with pytest.raises(FileError, match="is a damaged champion file"):
        load_champion(best)
    err = _error(["evaluate", str(run_copy), "--trial", "0", "--no-mjx"], capsys)
    assert f"{best} is a damaged champion file" in err
    del data["genome"]["nodes"]
    best.write_text(json.dumps(data))
    assert "missing the key 'nodes'" in _error(["evaluate", str(run_copy), "--no-mjx"], capsys)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ('{"format": "mbeann_jax.run", "config": {', "is not valid JSON (line 1 column"),
        ("[1, 2]", "its top level is a JSON array, not a object"),
        (None, "PointReach-v0 has no option(s) bogus; its options are: "),
        ("", "is empty"),
    ],
)
def test_damaged_config_json_names_the_file(run_copy, content, message, capsys):
    path = run_copy / "config.json"
    if content is None:
        data = json.loads(path.read_text())
        data["config"]["env_options"] = {"bogus": 1}
        content = json.dumps(data)
    path.write_text(content)
    for argv in (["evaluate", str(run_copy), "--no-mjx"], ["resume", str(run_copy)]):
        err = _error(argv, capsys)
        assert str(path) in err and message in err, err
    if "bogus" not in content:  # report reads config.json too (it makes no environment)
        err = _error(["report", str(run_copy), "--out", str(run_copy.parent / "rep")], capsys)
        assert str(path) in err


def test_unknown_env_option_of_a_gymnasium_task_names_the_file(run_copy, capsys):
    path = run_copy / "config.json"
    data = json.loads(path.read_text())
    data["config"].update(task="HalfCheetah-v5", env_options={"bogus": 1})
    path.write_text(json.dumps(data))
    err = _error(["evaluate", str(run_copy), "--no-mjx"], capsys)
    assert f"{path} holds an invalid run configuration: HalfCheetah-v5 has no option(s) bogus" in (
        err
    )
    assert "ctrl_cost_weight" in err  # the options it does have


def _as_halfcheetah(run_dir: Path) -> None:
    """Relabel the toy run as a HalfCheetah run (the champions are never replayed here)."""
    for path in [run_dir / "config.json", *(run_dir / "champions").glob("*.json")]:
        data = json.loads(path.read_text())
        if "config" in data:
            data["config"]["task"] = "HalfCheetah-v5"
        else:
            data["task"] = "HalfCheetah-v5"
        path.write_text(json.dumps(data))


@pytest.mark.parametrize("option", ["--gymnasium-episodes", "--trial-episodes"])
def test_report_refuses_a_champion_it_cannot_read(run_copy, option, capsys):
    _as_halfcheetah(run_copy)
    best = run_copy / "champions" / "trial00_best.json"
    best.write_text("{not json")
    capsys.readouterr()
    assert cli.main(["report", str(run_copy), "--out", str(run_copy / "rep"), option, "1"]) == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]  # after the replay's progress bar
    assert last.startswith(f"mbeann-jax: error: {best} is not valid JSON"), last
    assert not (run_copy / "rep" / "report.md").exists()  # no report with a champion left out


def test_missing_champion_is_not_an_error_but_a_damaged_one_is(run_copy):
    from mbeann_jax.analysis.replay import load_best_champion

    for p in (run_copy / "champions").glob("trial01_*"):
        p.unlink()
    with pytest.raises(NoChampionError, match="no best-champion file"):
        load_best_champion(run_copy, trial=1)
    (run_copy / "champions" / "trial00_best.json").write_text("[]")
    with pytest.raises(FileError, match="trial00_best.json is not a champion file"):
        load_best_champion(run_copy)


# ---------------------------------------------------------------- 4: a cut-off history row


def test_truncated_last_history_row_is_dropped_with_a_message(run_copy, capsys):
    path = run_copy / "history.csv"
    full = path.read_bytes()
    whole = read_history(path)
    path.write_bytes(full[:-25])  # a kill in the middle of the last row
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        cut = read_history(path)
    assert len(seen) == 1 and issubclass(seen[0].category, FileWarning)
    assert f"{path}: its last row ends without a line end" in str(seen[0].message)
    assert "it is left out" in str(seen[0].message)
    assert cut["generation"].size == whole["generation"].size - 1
    for name, column in cut.items():
        np.testing.assert_array_equal(column, whole[name][:-1])
    capsys.readouterr()
    assert cli.main(["report", str(run_copy), "--out", str(run_copy / "rep")]) == 0
    err = capsys.readouterr().err
    assert f"mbeann-jax: warning: {path}: its last row ends without a line end" in err
    path.write_bytes(full)  # whole again: no message
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert read_history(path)["generation"].size == whole["generation"].size


# ---------------------------------------------------------------- 6: options and Ctrl-C


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--episodes", "-2"], "--episodes must be >= 1 (a positive number), got -2"),
        (["--episodes", "0"], "--episodes must be >= 1"),
        (["--max-steps", "0"], "--max-steps must be >= 1"),
        (["--seed", "-1"], "--seed must be >= 0 (zero or more), got -1"),
        (["--trial", "-1"], "--trial must be >= 0"),
        (["--trial", "7"], "--trial 7 is not a trial of every run: "),
        (["--trial", "2"], "has trials 0-1"),
    ],
)
def test_evaluate_options_out_of_range(toy_run, argv, message, capsys):
    err = _error(["evaluate", str(toy_run), "--no-mjx", *argv], capsys)
    assert message in err


def test_an_openai_es_record_without_its_settings_names_what_it_lacks(tmp_path, capsys):
    es = tmp_path / "openai-es"
    es.mkdir()
    record = {
        "format": "mbeann_jax.openai_es_run",
        "task": "PointReach-v0",
        "algorithm": "openai-es",
        "config": {"task": "PointReach-v0", "episodes_per_generation": 8},
        "trials": 1,
        "seed": 0,
    }
    (es / "config.json").write_text(json.dumps(record))
    for command in ("evaluate", "resume"):
        err = _error([command, str(es)], capsys)
        assert f"{es / 'config.json'} holds an invalid run configuration" in err
        assert "OpenAI-ES lacks the setting(s): pairs, generations" in err


@pytest.mark.parametrize("alpha", ["7", "0", "1", "-0.1", "nan"])
def test_report_alpha_must_be_a_level_in_0_1(toy_run, alpha, tmp_path, capsys):
    err = _error(["report", str(toy_run), "--out", str(tmp_path / "r"), "--alpha", alpha], capsys)
    assert "--alpha is a significance level in (0, 1)" in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["report", "X", "--gymnasium-episodes", "-1"], "--gymnasium-episodes must be >= 0"),
        (["report", "X", "--trial-episodes", "-3"], "--trial-episodes must be >= 0"),
        (["evaluate", "X", "--mjx-batch", "0"], "--mjx-batch must be >= 1"),
        # run and experiment settings: checked by the library, before anything is written
        (["run", *TOY, "--trials", "0"], "trials must be an integer >= 1, got 0"),
        (["run", *TOY, "--seed", "-4"], "seed must be an integer >= 0, got -4"),
        (["run", *TOY, "--keep-checkpoints", "0"], "keep_checkpoints must be an integer >= 1"),
        (["run", *TOY, "--obs-clip", "nan"], "obs_clip must be > 0"),
        (["run", *TOY, "--p-param", "1.5"], "p_param must be a probability in [0, 1]"),
        (["experiment", *TOY[:2], "--stop-after", "0"], "stop_after must be an integer >= 1"),
        (["experiment", *TOY[:2], "--time-limit", "-5"], "--time-limit must be a number of"),
        (["experiment", *TOY[:2], "--trials", "0"], "trials must be an integer >= 1"),
    ],
)
def test_other_numeric_options_out_of_range(argv, message, tmp_path, capsys):
    if argv[0] in ("run", "experiment"):
        argv = [*argv, "--out", str(tmp_path / "out")]
    assert message in _error(argv, capsys)
    assert not (tmp_path / "out").exists()


def test_an_event_loop_torn_down_after_ctrl_c_prints_nothing():
    """The shutdown noise a Ctrl-C during a checkpoint can leave (an orbax event loop whose
    self-pipe is already closed) is logged, not printed; other unraisable errors still are."""
    code = (
        "import asyncio, gc\n"
        "from mbeann_jax.cli_checks import quiet_event_loop_teardown\n"
        "quiet_event_loop_teardown()\n"
        "loop = asyncio.new_event_loop()\n"
        "loop._ssock.close()\n"
        "del loop\n"
        "gc.collect()\n"
        "class Other:\n"
        "    def __del__(self):\n"
        "        raise ValueError('still shown')\n"
        "Other()\n"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "BaseEventLoop" not in done.stderr and "Invalid file descriptor" not in done.stderr
    assert "still shown" in done.stderr


@pytest.mark.parametrize(
    ("sig", "status", "cause"), [(signal.SIGINT, 130, "Ctrl-C"), (signal.SIGTERM, 143, "SIGTERM")]
)
def test_ctrl_c_or_sigterm_saves_the_last_generation_and_ends_with_one_line(
    tmp_path, sig, status, cause
):
    out = tmp_path / "long"
    argv = [*TOY[:4], "--population", "6", "--generations", "100000", "--episode-steps", "10"]
    argv += ["--checkpoint-every", "2", "--out", str(out), "--no-progress"]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    # Python's own Ctrl-C handler, also where this process was started with SIGINT ignored
    # (a background job of a non-interactive shell), which a child would inherit.
    main = (
        "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
        "from mbeann_jax.cli import main; sys.exit(main(sys.argv[1:]))"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", main, "run", *argv],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 240
        ckpts = out / "checkpoints"
        while time.monotonic() < deadline and proc.poll() is None:
            if ckpts.is_dir() and len([p for p in ckpts.iterdir() if p.name.isdigit()]) >= 2:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == status, err[-3000:]
    assert "Traceback" not in err and err.count("\n") == 1, err[-3000:]
    # The last complete generation was saved (not only the last scheduled checkpoint), and
    # the line names it.
    from mbeann_jax.formats import checkpoint as ckpt

    step = ckpt.latest_step(out / "checkpoints")
    assert err == (
        f"mbeann-jax: interrupted ({cause}): {out} holds a checkpoint after generation "
        f"{step - 1}; continue with `mbeann-jax resume {out}`\n"
    )
    done = read_history(out / "history.csv")["generation"].size
    assert done - 1 <= step <= done  # a generation cut short by the signal is dropped
    # ... and the run resumes from it (one generation here: it is configured for 100000).
    from mbeann_jax.runs.evolution import run
    from mbeann_jax.runs.run_dir import read_run

    spec = read_run(out)
    config, trials, seed = spec.config, spec.trials, spec.seed
    history = run(config, trials, seed, out, resume=True, stop_after=1, progress=False)
    assert len(history.rows) == step + 1
    assert read_history(out / "history.csv")["generation"].size == len(history.rows)
