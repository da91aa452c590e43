"""The README's Python example runs as written (at a smaller scale), and the settings paths the
README and the docs name (``cfg.search.mutation.p_node``, ...) are a config's attributes."""

from __future__ import annotations

import re
from pathlib import Path

from mbeann_jax import presets

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def _python_api_example() -> str:
    section = README.read_text().split("## Python API", 1)[1]
    return re.search(r"```python\n(.*?)```", section, flags=re.S).group(1)


def test_the_python_api_example_runs(tmp_path, monkeypatch, capsys):
    code = _python_api_example()
    scale = "population=20, generations=5, episode_steps=200"
    assert scale in code  # the example as the README shows it, made small here
    code = code.replace(scale, "population=6, generations=2, episode_steps=10")
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, object] = {}
    exec(compile(code, str(README), "exec"), namespace)
    best = capsys.readouterr().out.strip()
    assert best.startswith("[") and len(best.strip("[]").split()) == 2  # two generations
    assert namespace["champion"]["task"] == "HalfCheetah-v5"
    assert (tmp_path / "runs" / "quickstart-py" / "history.csv").is_file()


def test_the_settings_paths_the_text_names_are_attributes():
    cfg = presets.paper("HalfCheetah-v5", "split-mbeann")
    texts = [README, *sorted((ROOT / "docs").glob("*.md"))]
    paths = {p for t in texts for p in re.findall(r"\bcfg((?:\.[a-z_]+)+)", t.read_text())}
    assert ".search.mutation.p_node" in paths and ".p_node" in paths
    for path in sorted(paths):
        value = cfg
        for name in path.strip(".").split("."):
            assert hasattr(value, name), f"cfg{path}: {type(value).__name__} has no {name!r}"
            value = getattr(value, name)
    assert cfg.search.mutation.p_node == cfg.p_node == 0.03
