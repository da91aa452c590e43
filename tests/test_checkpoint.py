"""Checkpoints: genome packing, RNG state, integrity and configuration checks."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _runfiles import results as _results
from _runfiles import snapshot

from mbeann_jax import presets
from mbeann_jax.formats import checkpoint as ckpt
from mbeann_jax.runs.evolution import read_run, resume, run


def test_pack_unpack_round_trip_of_grown_genomes(genome_grower):
    genomes = genome_grower(6, 2, 9, rounds=6, seed=1)
    genomes[0].step_size = 0.0375
    packed = ckpt.pack_genomes(genomes)
    back = ckpt.unpack_genomes(packed)
    assert len(back) == len(genomes)
    assert all(a.equals(b) for a, b in zip(genomes, back, strict=True))
    packed["n_links"][0] += 1
    with pytest.raises(ckpt.CheckpointError, match="entries"):
        ckpt.unpack_genomes(packed)


def test_rng_state_round_trip_through_json():
    rng = np.random.default_rng(123)
    rng.random(7)
    state = json.loads(json.dumps(ckpt.rng_state_to_json(rng)))
    clone = ckpt.rng_from_json(state)
    np.testing.assert_array_equal(clone.random(5), rng.random(5))


def test_save_restore_and_damage_detection(tmp_path):
    d = tmp_path / "ck"
    arrays = {"a": {"x": np.arange(4.0) / 3, "empty": np.zeros(0, np.int32)}, "b": np.ones(3)}
    ckpt.save_checkpoint(d, 2, arrays, {"hello": "world"}, keep=2)
    ckpt.save_checkpoint(d, 4, arrays, {"hello": "again"}, keep=2)
    assert ckpt.latest_step(d) == 4
    restored, meta, step = ckpt.restore_checkpoint(d)
    assert step == 4 and meta["hello"] == "again"
    np.testing.assert_array_equal(restored["a"]["x"], arrays["a"]["x"])
    assert restored["a"]["x"].dtype == np.float64
    assert restored["a"]["empty"].shape == (0,) and restored["a"]["empty"].dtype == np.int32
    # Damage: overwrite every data file of step 4 with garbage.
    for f in (d / "4" / "arrays").rglob("*"):
        if f.is_file() and f.stat().st_size > 0 and "d" in f.parent.name:
            f.write_bytes(b"\0" * f.stat().st_size)
    with pytest.raises(ckpt.CheckpointError, match="damaged"):
        ckpt.restore_checkpoint(d, 4)
    # Damage: the metadata item is gone.
    for f in (d / "2" / "meta").iterdir():
        f.unlink()
    with pytest.raises(ckpt.CheckpointError):
        ckpt.restore_checkpoint(d, 2)
    with pytest.raises(ckpt.CheckpointError, match="no checkpoint directory"):
        ckpt.restore_checkpoint(tmp_path / "nothing")


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    cfg = presets.paper(
        "PointReach-v0",
        "in-mbeann",
        population=6,
        generations=2,
        episode_steps=20,
        chunk_steps=10,
        checkpoint_every=1,
    )
    out = tmp_path_factory.mktemp("ck") / "run"
    run(cfg, trials=1, seed=0, out=out, progress=False)
    return cfg, out


def test_resume_from_other_configuration_is_an_error(small_run, tmp_path):
    cfg, out = small_run
    other = cfg.replace(step_size=0.2)
    with pytest.raises(ckpt.CheckpointError, match="another run"):
        run(other, trials=1, seed=0, out=out, resume=True, progress=False)
    with pytest.raises(ckpt.CheckpointError, match="another run"):
        run(cfg, trials=2, seed=0, out=out, resume=True, progress=False)
    # config.json edited to match, but the checkpoint itself holds the old configuration.
    import shutil

    copy = tmp_path / "edited"
    shutil.copytree(out, copy)
    data = json.loads((copy / "config.json").read_text())
    data["config"]["step_size"] = 0.2
    (copy / "config.json").write_text(json.dumps(data))
    assert read_run(copy).config == other.resolved()
    with pytest.raises(ckpt.CheckpointError, match="another configuration.*step_size"):
        resume(copy, progress=False)


def _damage_arrays(step_dir):
    for f in (step_dir / "arrays").rglob("*"):
        if f.is_file() and "d" in f.parent.name:
            f.write_bytes(b"garbage")


def test_damaged_newest_checkpoint_falls_back_to_the_newest_intact_one(small_run, tmp_path):
    import shutil

    _, out = small_run
    copy = tmp_path / "damaged"
    shutil.copytree(out, copy)
    assert ckpt.all_steps(copy / "checkpoints") == [1, 2]
    _damage_arrays(copy / "checkpoints" / "2")
    with pytest.warns(ckpt.CheckpointWarning) as caught:
        history = resume(copy, progress=False)
    message = str(caught[0].message)
    assert "checkpoint 2" in message and "damaged" in message
    assert "resuming from checkpoint 1 instead" in message
    # The damaged step is set aside; generation 1 ran again and saved step 2 anew.
    assert (copy / "checkpoints.damaged" / "2").is_dir()
    assert ckpt.all_steps(copy / "checkpoints") == [1, 2]
    assert _results(copy) == _results(out)
    assert len(history.rows) == 2


def test_every_checkpoint_damaged_is_an_error_that_changes_nothing(small_run, tmp_path):
    import shutil

    _, out = small_run
    copy = tmp_path / "damaged"
    shutil.copytree(out, copy)
    for step in (1, 2):
        _damage_arrays(copy / "checkpoints" / str(step))
    before = snapshot(copy)
    with pytest.raises(ckpt.CheckpointError, match="holds no intact checkpoint") as e:
        resume(copy, progress=False)
    assert str(copy / "checkpoints") in str(e.value) and "--from-generation 0" in str(e.value)
    assert f"checkpoint 2 in {copy / 'checkpoints'} is damaged" in str(e.value)
    assert f"checkpoint 1 in {copy / 'checkpoints'} is damaged" in str(e.value)
    assert snapshot(copy) == before
    # Starting again from generation 0, as the message says, gives the same run.
    resume(copy, generation=0, progress=False)
    assert _results(copy) == _results(out)


def test_history_without_any_checkpoint_is_refused_not_restarted(small_run, tmp_path):
    import shutil

    _, out = small_run
    copy = tmp_path / "no_checkpoint"
    shutil.copytree(out, copy)
    shutil.rmtree(copy / "checkpoints")
    before = snapshot(copy)
    with pytest.raises(ckpt.CheckpointError, match="no complete checkpoint") as e:
        resume(copy, progress=False)
    assert f"mbeann-jax resume {copy} --from-generation 0" in str(e.value)
    assert "2 generations in history.csv" in str(e.value)
    assert snapshot(copy) == before
    resume(copy, generation=0, progress=False)
    assert _results(copy) == _results(out)


def test_resume_from_a_given_generation_drops_what_came_after(small_run, tmp_path):
    import shutil

    _, out = small_run
    copy = tmp_path / "from1"
    shutil.copytree(out, copy)
    history = resume(copy, generation=1, stop_after=0, progress=False)
    assert len(history.rows) == 1
    assert [r["generation"] for r in read_history_rows(copy)] == ["0"]
    assert ckpt.all_steps(copy / "checkpoints") == [1]
    assert not list((copy / "champions").glob("*_gen0001.json"))
    best = json.loads((copy / "champions" / "trial00_best.json").read_text())
    assert best["generation"] == 0
    resume(copy, progress=False)
    assert _results(copy) == _results(out)
    with pytest.raises(ckpt.CheckpointError, match="no checkpoint of generation 5.*: 1, 2"):
        resume(copy, generation=5, progress=False)


def test_tampered_metadata_is_caught_by_the_digest(small_run, tmp_path):
    import shutil

    _, out = small_run
    copy = tmp_path / "tampered"
    shutil.copytree(out, copy)
    meta_file = copy / "checkpoints" / "2" / "meta" / "metadata"
    meta = json.loads(meta_file.read_text())
    assert meta["version"] == ckpt.VERSION == 2
    meta["history"][0]["best"] = 1e9  # any entry of the metadata counts
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(ckpt.CheckpointDamaged, match="arrays and metadata do not match"):
        ckpt.restore_checkpoint(copy / "checkpoints", 2)
    meta["version"] = 3
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(ckpt.CheckpointDamaged, match="format version 3.*reads versions 1, 2"):
        ckpt.restore_checkpoint(copy / "checkpoints", 2)


def test_bit_generators_come_from_a_fixed_table():
    for name, cls in ckpt.BIT_GENERATORS.items():
        rng = np.random.Generator(cls(7))
        rng.random(3)
        clone = ckpt.rng_from_json(json.loads(json.dumps(ckpt.rng_state_to_json(rng))))
        np.testing.assert_array_equal(clone.random(4), rng.random(4), err_msg=name)
    state = ckpt.rng_state_to_json(np.random.default_rng(1))
    for bad in ("RandomState", "default_rng", "__class__", "Generator", "", None, 3):
        with pytest.raises(ckpt.CheckpointDamaged, match="unknown numpy bit generator"):
            ckpt.rng_from_json(dict(state, bit_generator=bad))
    with pytest.raises(ckpt.CheckpointDamaged, match="PCG64 generator state .* damaged"):
        ckpt.rng_from_json(dict(state, state={"nothing": 1}))


def test_tampered_generator_name_in_a_format1_checkpoint_is_a_clear_error(tmp_path):
    import shutil
    from pathlib import Path

    fixture = Path(__file__).parent / "data" / "format1_experiment" / "mbeann"
    copy = tmp_path / "mbeann"
    shutil.copytree(fixture, copy)
    meta_file = copy / "checkpoints" / "2" / "meta" / "metadata"
    meta = json.loads(meta_file.read_text())
    assert meta["version"] == 1  # format 1: the digest does not cover the metadata
    meta["trials"][0]["rng"]["bit_generator"] = "RandomState"
    meta_file.write_text(json.dumps(meta))
    before = snapshot(copy)
    with pytest.raises(ckpt.CheckpointError, match="holds no intact checkpoint") as e:
        resume(copy, progress=False)
    assert "checkpoint 2" in str(e.value) and "unknown numpy bit generator 'RandomState'" in str(
        e.value
    )
    assert snapshot(copy) == before


def read_history_rows(out):
    import csv

    with open(out / "history.csv", newline="") as f:
        return list(csv.DictReader(f))


NATIVE = dict(
    population=6,
    episode_steps=10,
    backend="mujoco",
    threads=1,
    p_node=0.5,
    checkpoint_every=2,
)


def test_resume_to_more_generations_equals_a_run_started_with_them(tmp_path):
    from mbeann_jax import cli

    short = presets.paper("Hopper-v5", "split-mbeann", generations=3, **NATIVE)
    long = short.replace(generations=7)
    run(long, trials=2, seed=4, out=tmp_path / "long", progress=False)
    run(short, trials=2, seed=4, out=tmp_path / "ext", progress=False)
    assert ckpt.all_steps(tmp_path / "ext" / "checkpoints") == [2, 3]
    # The API: the finished 3-generation run to 5 generations, ...
    history = resume(tmp_path / "ext", generations=5, progress=False)
    assert len(history.rows) == 2 * 5
    assert read_run(tmp_path / "ext").config == long.replace(generations=5).resolved()
    # ... the command line: to 7, which equals the run started with 7 generations.
    assert cli.main(["resume", str(tmp_path / "ext"), "--generations", "7", "--no-progress"]) == 0
    assert _results(tmp_path / "ext") == _results(tmp_path / "long")
    assert read_run(tmp_path / "ext") == read_run(tmp_path / "long")
    # Shorter than its newest checkpoint: refused, naming the way to do it.
    with pytest.raises(ValueError, match="resumes from generation 7, past the 4 generations"):
        resume(tmp_path / "ext", generations=4, progress=False)
    # From an earlier checkpoint to fewer generations: the run started with them.
    assert ckpt.all_steps(tmp_path / "ext" / "checkpoints") == [6, 7]  # keep_checkpoints 2
    run(long.replace(generations=6), trials=2, seed=4, out=tmp_path / "six", progress=False)
    resume(tmp_path / "ext", generation=6, generations=6, progress=False)
    assert _results(tmp_path / "ext") == _results(tmp_path / "six")
    with pytest.raises(ValueError, match="generations must be an integer >= 1"):
        resume(tmp_path / "ext", generations=0)
    with pytest.raises(ValueError, match="cannot resume from generation 6 a run of 5"):
        resume(tmp_path / "ext", generation=6, generations=5)


def test_an_experiment_cannot_change_its_generation_count(tmp_path):
    from mbeann_jax.runs.experiment import experiment

    args = dict(trials=1, out=tmp_path, generations=2, progress=False, **NATIVE)
    experiment("Hopper-v5", "mbeann", **args)
    before = snapshot(tmp_path)
    with pytest.raises(ValueError, match="generation count cannot change") as e:
        experiment("Hopper-v5", "mbeann", **{**args, "generations": 4})
    assert f"mbeann-jax resume {tmp_path / 'mbeann'} --generations 4" in str(e.value)
    assert snapshot(tmp_path) == before
