"""Messages that tell the user what to do: the version, a bad ``history.csv`` cell, a task module
that cannot be imported where a run is resumed.
"""

from __future__ import annotations

import sys
from importlib import metadata
from pathlib import Path

import pytest
from test_problems import doc_module

import mbeann_jax
from mbeann_jax import cli, envs, presets
from mbeann_jax.formats.files import FileError
from mbeann_jax.formats.history_io import read_history, write_history


def test_version_is_the_packages(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out == f"mbeann-jax {cli.package_version()}\n"
    try:
        assert cli.package_version() == metadata.version("mbeann-jax") == mbeann_jax.__version__
    except metadata.PackageNotFoundError:  # a checkout that is not installed
        assert cli.package_version() == mbeann_jax.__version__


@pytest.mark.parametrize(
    ("column", "cell", "kind"), [("best", "abc", "a number"), ("trial", "1.5x", "an integer")]
)
def test_a_bad_history_cell_names_the_file_the_row_and_the_column(
    column, cell, kind, tmp_path, capsys
):
    run = tmp_path / "run"
    run.mkdir()
    path = run / "history.csv"
    write_history(path, {"generation": [0, 1, 2], "trial": [0, 0, 0], "best": [1.0, 2.0, 3.0]})
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    row = lines[2].split(",")  # the second row after the header
    row[header.index(column)] = cell
    lines[2] = ",".join(row)
    path.write_text("\n".join(lines) + "\n")
    message = f"{path} row 2 (after the header), column {column!r}: {cell!r} is not {kind}"
    with pytest.raises(FileError) as e:
        read_history(path)
    assert str(e.value) == message
    assert cli.main(["report", str(run), "--out", str(tmp_path / "report")]) == 2
    assert capsys.readouterr().err == f"mbeann-jax: error: {message}\n"


@pytest.fixture
def xor_run(tmp_path, monkeypatch):
    """An XOR run (the task of ``docs/problems.md``) made where its module is found; the test
    then runs in another folder, where it is not."""
    folder = tmp_path / "problems"
    folder.mkdir()
    (folder / "my_problems.py").write_text(doc_module())
    sys.modules.pop("my_problems", None)
    monkeypatch.syspath_prepend(str(folder))
    config = presets.for_task("my_problems:XOR", "in-mbeann", population=6, generations=1)
    mbeann_jax.run(config, out=folder / "xor", progress=False)
    sys.path.remove(str(folder))
    sys.modules.pop("my_problems", None)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    yield folder / "xor"
    sys.modules.pop("my_problems", None)


def test_resume_elsewhere_says_the_task_module_is_not_found_not_that_the_run_is_bad(
    xor_run, capsys
):
    for command in (["resume", str(xor_run), "--generations", "2"], ["evaluate", str(xor_run)]):
        assert cli.main(command) == 2
        err = capsys.readouterr().err
        assert "invalid" not in err and "config.json" not in err
        assert err.startswith(
            f"mbeann-jax: error: {xor_run} is a run of the task 'my_problems:XOR', which cannot "
            "be loaded here: its module 'my_problems' could not be imported (No module named "
            "'my_problems'; looked on sys.path and in the working directory "
            f"{Path.cwd()}): run the command from the folder that holds my_problems.py, or add "
            "that folder to PYTHONPATH\n"
        )
    with pytest.raises(ValueError, match="its module 'my_problems' could not be imported"):
        mbeann_jax.resume(xor_run, generations=2, progress=False)
    with pytest.raises(envs.TaskImportError) as e:
        envs.load_entry_point("my_problems:XOR")
    assert (e.value.task, e.value.module, e.value.missing) == (
        "my_problems:XOR",
        "my_problems",
        "my_problems",
    )


def test_a_task_module_that_imports_a_missing_module_names_that_one(tmp_path, monkeypatch):
    (tmp_path / "needs_more.py").write_text("import not_installed_here\nX = 1\n")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(envs.TaskImportError) as e:
        envs.load_entry_point("needs_more:X")
    assert str(e.value) == (
        "cannot import task 'needs_more:X': its module 'needs_more' imports "
        "'not_installed_here', which is missing (No module named 'not_installed_here')"
    )
    sys.modules.pop("needs_more", None)
