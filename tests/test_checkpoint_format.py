"""Checkpoints by name: leaves stored under their key paths, format 1 (positional) migrated,
mismatched fields and newer formats refused in one line."""

from __future__ import annotations

import json
import pathlib
import shutil

import flax.struct
import helpers
import jax
import numpy as np
import pytest
import tolerances

from soc_jax import algorithm, checkpoint, config_format, train
from soc_jax import config as config_lib

# A two-seed SOC bandit run (the shipped option keys, with the one option-value estimator that
# remains) stopped at its checkpoint of step 16, saved by the positional layout before names
# existed (its versions.json names the commit).
FORMAT_1_RUN = pathlib.Path(__file__).resolve().parent / "data" / "format1_soc_bandit"


def _meta_file(run: pathlib.Path, step: int) -> pathlib.Path:
    return run / checkpoint.CHECKPOINT_DIR / str(step) / "meta" / "metadata"


def test_a_format_1_run_resumes_bitwise_like_an_uninterrupted_run(tmp_path):
    old, fresh = tmp_path / "old", tmp_path / "fresh"
    shutil.copytree(FORMAT_1_RUN, old)
    shutil.copytree(FORMAT_1_RUN, fresh)
    assert checkpoint.FORMAT_KEY not in json.loads(_meta_file(old, 16).read_text())
    # Without checkpoints, a resume trains the same config from step 0 in place.
    shutil.rmtree(fresh / checkpoint.CHECKPOINT_DIR)
    (fresh / "metrics.jsonl").unlink()
    assert train.main([f"resume={old}", "total_steps=32"]) == 0
    assert train.main([f"resume={fresh}", "total_steps=32"]) == 0
    state_old, meta_old, step_old = helpers.restore_run(old, 32)
    state_fresh, _, step_fresh = helpers.restore_run(fresh, 32)
    assert step_old == step_fresh == 32 and meta_old[checkpoint.FORMAT_KEY] == checkpoint.FORMAT
    assert jax.tree.structure(state_old) == jax.tree.structure(state_fresh)
    # The stored steps 0-16 ran on the machine that wrote the data, whose vector width may round
    # float32 sums differently from this one's: floats agree to rounding over the 16 steps (the
    # network's fan-in of hidden_size terms per layer, both ways), everything else (buffer
    # positions, keys, counters) exactly. Resume on one machine is bitwise (test_resume.py).
    hidden = json.loads((FORMAT_1_RUN / "config.json").read_text())["hidden_size"]
    close = tolerances.float32(16 * 2 * hidden, 1.0)
    for a, b in zip(
        helpers.state_arrays(state_old), helpers.state_arrays(state_fresh), strict=True
    ):
        if np.issubdtype(np.asarray(a).dtype, np.floating):
            np.testing.assert_allclose(a, b, **close)
        else:
            np.testing.assert_array_equal(a, b)  # keys, counters, buffer positions, options
    lines_old, lines_fresh = helpers.run_lines(old), helpers.run_lines(fresh)
    # The lines the data's commit wrote (steps 0-16) lack the metrics added since.
    added = {"counters/consecutive_nonfinite_assigner"}
    for i, line in enumerate(lines_fresh):
        if line["step"] <= 16 and line["kind"] == "train":
            assert set(line) - set(lines_old[i]) == added
            lines_fresh[i] = {k: v for k, v in line.items() if k not in added}
    assert [sorted(x) for x in lines_old] == [sorted(x) for x in lines_fresh]
    for x, y in zip(lines_old, lines_fresh, strict=True):
        for key, value in x.items():
            if isinstance(value, str) or value is None:
                assert value == y[key], key
            else:
                as_floats = (np.asarray(v, float) for v in (value, y[key]))  # None: nan
                np.testing.assert_allclose(*as_floats, **close)


def test_format_1_leaves_land_on_their_fields(tmp_path):
    shutil.copytree(FORMAT_1_RUN, tmp_path / "old")
    state, meta, step = helpers.restore_run(tmp_path / "old", 16)
    assert step == meta["env_steps"] == 16
    np.testing.assert_array_equal(state.counters.env_steps, [16, 16])
    assert checkpoint._is_key(state.key) and state.key.shape == (2,)
    assert state.buffer.data.obs.shape[:2] == (2, 64)  # two seeds of buffer_size transitions
    np.testing.assert_array_equal(state.buffer.size, [16, 16])
    np.testing.assert_array_equal(state.buffer.position, [16, 16])


def test_a_format_1_checkpoint_of_another_layout_is_refused_as_positional(tmp_path):
    run = tmp_path / "old"
    shutil.copytree(FORMAT_1_RUN, run)
    saved = config_format.from_dict(json.loads((run / "config.json").read_text()))
    cfg = config_lib.replace(saved, hidden_size=16)
    like = jax.eval_shape(algorithm.make_from_config(cfg).init, algorithm.seed_keys(cfg))
    ckpt = checkpoint.Checkpointer(run, None, create=False)
    with pytest.raises(checkpoint.CheckpointError) as refused:
        ckpt.restore(like, 16)
    ckpt.close()
    assert "(format 1: leaves matched by position)" in str(refused.value)
    assert "params.policy.params.MLP_0.Dense_0.bias has shape (2, 8) there, (2, 16)" in str(
        refused.value
    )


@flax.struct.dataclass
class _XY:
    x: np.ndarray
    y: np.ndarray


@flax.struct.dataclass
class _YX:  # the same fields in the other order: positions swap, names do not
    y: np.ndarray
    x: np.ndarray


@flax.struct.dataclass
class _XYZ:
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray


def _saved(tmp_path: pathlib.Path, state, step: int = 1) -> checkpoint.Checkpointer:
    saver = checkpoint.Checkpointer(tmp_path, None)
    saver.save(step, state, {})
    saver.close()
    return checkpoint.Checkpointer(tmp_path, None, create=False)


def test_leaves_are_stored_and_restored_by_field_name(tmp_path):
    state = _XY(x=np.arange(3, dtype=np.float32), y=np.full((2,), 7, np.int32))
    ckpt = _saved(tmp_path, {"s": state, "opt": (np.zeros(1, np.float32),)})
    like = {"s": _YX(y=np.zeros(2, np.int32), x=np.zeros(3, np.float32)), "opt": (np.ones(1),)}
    restored, meta, _ = ckpt.restore(like)
    np.testing.assert_array_equal(restored["s"].x, [0, 1, 2])
    np.testing.assert_array_equal(restored["s"].y, [7, 7])
    assert meta == {checkpoint.FORMAT_KEY: checkpoint.FORMAT}
    names = checkpoint.Checkpointer._stored_shapes(ckpt, tmp_path / "checkpoints" / "1")
    assert sorted(map(checkpoint.dotted, names)) == ["opt.0", "s.x", "s.y"]
    ckpt.close()


def test_a_field_added_after_a_format_restores_from_that_format_with_the_template_s_value(
    tmp_path, monkeypatch
):
    # Format 2 came before SOC's assigner skip count: its checkpoints lack the leaf.
    assert ("assigner", "consecutive_skips") in checkpoint.ADDED_AFTER[2]
    old = {"assigner": {"updates": np.array([7], np.int32)}, "w": np.arange(2, dtype=np.float32)}
    monkeypatch.setattr(checkpoint, "FORMAT", 2)
    _saved(tmp_path, old).close()
    monkeypatch.undo()
    like = {
        "assigner": {
            "consecutive_skips": np.array([5], np.int32),
            "updates": np.zeros(1, np.int32),
        },
        "w": np.zeros(2, np.float32),
    }
    ckpt = checkpoint.Checkpointer(tmp_path, None, create=False)
    restored, meta, _ = ckpt.restore(like)
    ckpt.close()
    assert meta[checkpoint.FORMAT_KEY] == 2
    np.testing.assert_array_equal(restored["assigner"]["updates"], [7])
    np.testing.assert_array_equal(restored["assigner"]["consecutive_skips"], [5])  # template's
    np.testing.assert_array_equal(restored["w"], [0.0, 1.0])
    # The current format stores it.
    fresh = _saved(tmp_path / "new", like)
    assert fresh.restore(jax.tree.map(np.zeros_like, like))[0]["assigner"]["consecutive_skips"] == 5
    fresh.close()


def test_a_field_the_checkpoint_lacks_or_holds_extra_is_named(tmp_path):
    xy = _XY(x=np.zeros(3, np.float32), y=np.zeros(2, np.int32))
    ckpt = _saved(tmp_path, {"s": xy})
    with pytest.raises(checkpoint.CheckpointError, match=r"it has no field s\.z$"):
        ckpt.restore({"s": _XYZ(x=xy.x, y=xy.y, z=np.zeros(1, np.float32))})
    with pytest.raises(checkpoint.CheckpointError, match=r"state lacks: s\.y$"):
        ckpt.restore({"s": {"x": xy.x}})
    with pytest.raises(checkpoint.CheckpointError, match=r"s\.x has shape \(3,\) there, \(4,\)"):
        ckpt.restore({"s": _XY(x=np.zeros(4, np.float32), y=xy.y)})
    ckpt.close()


def test_names_that_orbax_would_store_alike_are_refused(tmp_path):
    ckpt = checkpoint.Checkpointer(tmp_path, None)
    with pytest.raises(checkpoint.CheckpointError, match=r"would both be stored as a\.b"):
        ckpt.save(1, {"a.b": np.zeros(1), "a": {"b": np.ones(1)}}, {})
    assert ckpt.steps() == []
    ckpt.close()


def test_a_checkpoint_of_a_newer_format_is_refused_in_one_line(tmp_path):
    state = {"w": np.arange(2, dtype=np.float32)}
    saver = checkpoint.Checkpointer(tmp_path, None)
    saver.save(1, state, {})
    saver.save(2, state, {})
    saver.close()
    meta = _meta_file(tmp_path, 2)
    meta.write_text(json.dumps({checkpoint.FORMAT_KEY: checkpoint.FORMAT + 1}))
    ckpt = checkpoint.Checkpointer(tmp_path, None, create=False)
    with pytest.raises(checkpoint.CheckpointFormatError) as refused:
        ckpt.restore(state, 2)
    message = str(refused.value)
    assert "\n" not in message
    assert f"written in checkpoint format {checkpoint.FORMAT + 1} by a newer soc_jax" in message
    # Not damage: a resume stops there instead of falling back to step 1 and moving step 2 away.
    with pytest.raises(checkpoint.CheckpointFormatError):
        ckpt.restore_newest(state)
    meta.write_text(json.dumps({checkpoint.FORMAT_KEY: "two"}))
    with pytest.raises(checkpoint.CheckpointFormatError, match=r"format='two' .* one of 1, 2, 3$"):
        ckpt.restore(state, 2)
    ckpt.close()


def _flip_bit(path: pathlib.Path, bit: int) -> None:
    data = bytearray(path.read_bytes())
    data[bit // 8] ^= 1 << (bit % 8)
    path.write_bytes(bytes(data))


def test_a_flipped_bit_in_a_checkpoints_array_files_is_refused_never_restored_altered(tmp_path):
    rng = np.random.default_rng(0)
    state = {
        "w": rng.normal(size=(64, 32)).astype(np.float32),
        "k": rng.integers(0, 2**31 - 1, size=(100,), dtype=np.int32),
    }
    _saved(tmp_path / "saved", state).close()
    data = sorted(p for p in (tmp_path / "saved" / "checkpoints" / "1" / "state").rglob("*"))
    data = [p for p in data if p.is_file()]
    sizes = np.array([p.stat().st_size for p in data])
    refused = 0
    for flip in range(40):
        run = tmp_path / f"flip{flip}"
        shutil.copytree(tmp_path / "saved", run)
        # A bit drawn uniformly over every byte of the state's files, as a disk error would be.
        bit = int(rng.integers(0, 8 * sizes.sum()))
        index = int(np.searchsorted(np.cumsum(8 * sizes), bit, side="right"))
        _flip_bit(run / data[index].relative_to(tmp_path / "saved"), bit - 8 * sizes[:index].sum())
        ckpt = checkpoint.Checkpointer(run, None, create=False)
        try:
            restored, _, _ = ckpt.restore(state)
        except checkpoint.CheckpointError as err:
            assert "\n" not in str(err)
            refused += 1
        else:  # only a flip in bytes no restore reads may pass, and then nothing changed
            for name in state:
                np.testing.assert_array_equal(restored[name], state[name], err_msg=f"flip {flip}")
        finally:
            ckpt.close()
    assert refused >= 30  # most of the bytes are the arrays' own


def test_a_changed_meta_value_is_refused(tmp_path):
    state = {"w": np.arange(4, dtype=np.float32)}
    saver = checkpoint.Checkpointer(tmp_path, None)
    saver.save(1, state, {"env_steps": 1000})
    saver.close()
    meta = _meta_file(tmp_path, 1)
    meta.write_text(meta.read_text().replace("1000", "1008"))
    ckpt = checkpoint.Checkpointer(tmp_path, None, create=False)
    with pytest.raises(checkpoint.CheckpointError, match="is damaged: its meta differs"):
        ckpt.restore(state)
    ckpt.close()
