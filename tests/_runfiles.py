"""What a run directory holds, for comparing runs and checking that nothing changed.

``results(dir)`` is what must equal between a resumed and an uninterrupted run: every
non-timing column of every ``history.csv`` row and the bytes of every champion file, of a run
directory or of every run directory of an experiment. ``snapshot(dir)`` is every file's bytes
(what a refused command must leave as it was).
"""

from __future__ import annotations

import csv
from pathlib import Path

from mbeann_jax.runs.history import TIMING_COLUMNS


def _runs(root: Path) -> list[Path]:
    if (root / "config.json").exists():
        return [root]
    return sorted(p for p in root.iterdir() if (p / "config.json").exists())


def results(root: str | Path) -> dict[str, object]:
    """Per run directory: its history rows without the timing columns, and its champions."""
    out: dict[str, object] = {}
    root = Path(root)
    for run in _runs(root):
        with open(run / "history.csv", newline="") as f:
            rows = [
                {
                    k: v
                    for k, v in r.items()
                    if k not in TIMING_COLUMNS and not k.startswith("time_")
                }
                for r in csv.DictReader(f)
            ]
        champions = {p.name: p.read_bytes() for p in sorted((run / "champions").glob("*.json"))}
        out[str(run.relative_to(root))] = {"history": rows, "champions": champions}
    return out


def snapshot(root: str | Path) -> dict[str, bytes]:
    """Every file under ``root`` (relative path -> bytes)."""
    root = Path(root)
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }
