"""Reliability: exact resume, safe stops, crash-safe checkpoints, non-finite guards, bad input.

The host loop's behaviour is tested on `algo=stub` (tests/stub_algorithm), which compiles no real
agent; one SOC run resumed against a straight one keeps the real agent's checkpoints covered."""

from __future__ import annotations

import json
import os
import pathlib
import shlex
import shutil
import signal
import subprocess
import sys
import time

import helpers
import jax
import numpy as np
import pytest
import stub_algorithm
from stub_algorithm import algorithm as stub

from soc_jax import checkpoint, config, config_format, train
from soc_jax.algorithm import make_from_config, seed_keys
from soc_jax.config_checks import SECTION_FIELD

ROOT = pathlib.Path(__file__).resolve().parent.parent
BASE = stub_algorithm.BANDIT_RUN


@pytest.fixture(scope="module")
def straight_and_resumed(tmp_path_factory):
    root = tmp_path_factory.mktemp("resume")
    straight, split = root / "straight", root / "split"
    assert train.main([*BASE, "total_steps=800", f"run_dir={straight}"]) == 0
    assert train.main([*BASE, "total_steps=400", f"run_dir={split}"]) == 0
    assert train.main([f"resume={split}", "total_steps=800"]) == 0
    return straight, split


def _assert_same_state(run_a: pathlib.Path, run_b: pathlib.Path, step: int) -> None:
    state_a, _, step_a = helpers.restore_run(run_a)
    state_b, _, step_b = helpers.restore_run(run_b)
    assert step_a == step_b == step
    for a, b in zip(helpers.state_arrays(state_a), helpers.state_arrays(state_b), strict=True):
        np.testing.assert_array_equal(a, b)  # params, optimiser, keys, counters, env state, ...


def test_resumed_run_equals_the_straight_run_bitwise(straight_and_resumed):
    straight, split = straight_and_resumed
    _assert_same_state(straight, split, 800)
    # Not vacuous: every leaf that learns moved between the two checkpoints.
    before, _, _ = helpers.restore_run(straight, 400)
    after, _, _ = helpers.restore_run(straight, 800)
    for name in ("params", "opt", "stats", "history", "key", "counters"):
        old, new = (helpers.state_arrays(getattr(s, name)) for s in (before, after))
        assert any(not np.array_equal(a, b) for a, b in zip(old, new, strict=True)), name
    assert helpers.run_lines(straight) == helpers.run_lines(split)  # no duplicated or missing step
    assert [line["step"] for line in helpers.run_lines(split) if line["kind"] == "train"] == [
        200,
        400,
        600,
        800,
    ]
    assert json.loads((split / "config.json").read_text())["total_steps"] == 800


def test_a_resumed_soc_run_equals_the_straight_run_bitwise(soc_bandit_run, tmp_path):
    """The real agent's whole state (networks, optimisers, replay buffer, assigner, keys)
    round-trips through its checkpoints: conftest's 600-step SOC run is the straight one."""
    split = tmp_path / "split"
    assert train.main([*helpers.BANDIT_RUN, "total_steps=400", f"run_dir={split}"]) == 0
    assert train.main([f"resume={split}", "total_steps=600"]) == 0
    _assert_same_state(soc_bandit_run, split, 600)
    assert helpers.run_lines(soc_bandit_run) == helpers.run_lines(split)


def test_restoring_twice_gives_identical_pytrees(straight_and_resumed):
    straight, _ = straight_and_resumed
    first, _, _ = helpers.restore_run(straight)
    second, _, _ = helpers.restore_run(straight)
    assert jax.tree.structure(first) == jax.tree.structure(second)
    for a, b in zip(jax.tree.leaves(first), jax.tree.leaves(second), strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape
    for a, b in zip(helpers.state_arrays(first), helpers.state_arrays(second), strict=True):
        np.testing.assert_array_equal(a, b)


def _placement(tree):
    return [(type(x), x.committed, x.sharding) for x in jax.tree.leaves(tree)]


def _assert_placed_alike(restored, fresh) -> None:
    assert any(np.size(x) == 0 for x in jax.tree.leaves(restored))
    assert _placement(restored) == _placement(fresh)


def test_a_restored_state_is_placed_like_a_fresh_one(straight_and_resumed):
    # The chunk's compiled program is keyed on how its inputs are placed. A restored leaf that is
    # committed where a fresh one is not compiles the chunk once for the first call after a
    # resume and again for the next; on MJX envs that costs minutes. (The zero-size leaves of
    # MJX states, and the stub's, come from the template and are uncommitted, like a fresh
    # state's.)
    straight, _ = straight_and_resumed
    cfg = config_format.from_dict(json.loads((straight / "config.json").read_text()))
    fresh = make_from_config(cfg).init(seed_keys(cfg))
    restored, _, _ = helpers.restore_run(straight)
    _assert_placed_alike(restored, fresh)


def test_a_restored_mjx_state_is_placed_like_a_fresh_one(tmp_path):
    """A real MJX env state, many of its leaves zero-size, through a step-0 checkpoint: restored
    bitwise and placed as a fresh one. Only the init is compiled."""
    argv = [f"algo={stub_algorithm.NAME}", "env=inverted_pendulum", "backend=mjx", "num_envs=2"]
    cfg, _ = config.parse_overrides([*argv, "episode_length=10", "eval_episodes=2"])
    init = make_from_config(cfg).init
    fresh = init(seed_keys(cfg))
    saver = checkpoint.Checkpointer(tmp_path, cfg.keep_checkpoints)
    try:
        saver.save(0, fresh, {})
        restored, _, _ = saver.restore(init(seed_keys(cfg)))
    finally:
        saver.close()
    _assert_placed_alike(restored, fresh)
    for a, b in zip(helpers.state_arrays(restored), helpers.state_arrays(fresh), strict=True):
        np.testing.assert_array_equal(a, b)


def test_resume_refuses_overrides_other_than_total_steps(straight_and_resumed, capsys):
    _, split = straight_and_resumed
    before = helpers.snapshot(split)
    assert train.main([f"resume={split}", "num_options=3"]) == train.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "only total_steps, compile_cache, wandb, max_nonfinite, devices, shard" in err
    assert "num_options=3" in err
    assert helpers.snapshot(split) == before


def test_resume_of_missing_or_non_run_directory_fails_cleanly(tmp_path, capsys):
    assert train.main([f"resume={tmp_path / 'nope'}"]) == train.EXIT_BAD_INPUT
    assert "no such directory" in capsys.readouterr().err
    (tmp_path / "notes.txt").write_text("not a run")
    assert train.main([f"resume={tmp_path}"]) == train.EXIT_BAD_INPUT
    assert "not a run directory" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_when_no_checkpoint_restores_resume_fails_with_a_message_and_touches_nothing(
    straight_and_resumed, tmp_path, capsys
):
    run = tmp_path / "corrupt"
    shutil.copytree(straight_and_resumed[0], run)
    for step in ("400", "800"):
        for f in (run / "checkpoints" / step / "state").rglob("*"):
            if f.is_file() and f.stat().st_size > 0:
                f.write_bytes(b"\0garbage" * 4)
    before = helpers.snapshot(run)
    assert train.main([f"resume={run}", "total_steps=1200"]) == train.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "no checkpoint restores" in err and "checkpoints/800 cannot be restored" in err
    assert "checkpoints/400 cannot be restored" in err and "move checkpoints/ out" in err
    assert helpers.snapshot(run) == before


def test_checkpoint_of_an_incompatible_config_is_refused(straight_and_resumed, tmp_path, capsys):
    run = tmp_path / "incompatible"
    shutil.copytree(straight_and_resumed[0], run)
    saved = json.loads((run / "config.json").read_text())
    saved[SECTION_FIELD] = {**saved[SECTION_FIELD], "history": 8}  # a leaf of another shape
    (run / "config.json").write_text(json.dumps(saved))
    before = helpers.snapshot(run)
    assert train.main([f"resume={run}", "total_steps=1200"]) == train.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "does not match" in err or "cannot be restored" in err
    assert helpers.snapshot(run) == before


def _start(args: list[str], tmp_path: pathlib.Path) -> subprocess.Popen:
    # This checkout's soc_jax, whatever the child's working directory or installed copy, and
    # algo=stub.
    env = stub_algorithm.child_env(
        {
            **os.environ,
            "JAX_COMPILATION_CACHE_DIR": str(ROOT / ".jax_cache"),
            "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "1",
        }
    )
    return subprocess.Popen(
        [sys.executable, "-m", "soc_jax.train", *args],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def _wait_for(predicate, proc: subprocess.Popen, timeout: float = 240.0) -> None:
    deadline = time.time() + timeout
    while not predicate():
        if proc.poll() is not None:
            raise AssertionError(f"run exited early: {proc.communicate()}")
        if time.time() > deadline:
            proc.kill()
            raise AssertionError("timed out waiting for the run")
        time.sleep(0.05)


def _trained_steps(run_dir: pathlib.Path) -> int:
    path = run_dir / "metrics.jsonl"
    if not path.exists():
        return 0
    steps = [json.loads(line)["step"] for line in path.read_text().splitlines() if line]
    return max(steps, default=0)


def test_sigterm_finishes_the_chunk_checkpoints_and_resumes(tmp_path):
    run = tmp_path / "term"
    proc = _start([*BASE, "total_steps=400000", f"run_dir={run}"], tmp_path)
    _wait_for(lambda: _trained_steps(run) >= 400, proc)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    # Stopped, not finished: 128 + SIGTERM, after the checkpoint.
    assert proc.returncode == 128 + signal.SIGTERM == 143, err
    # The interpreter's own path: the command works without activating the virtualenv.
    assert f"Resume with: {shlex.join([sys.executable, '-m', 'soc_jax.train'])} resume=" in out
    stopped = checkpoint.Checkpointer(run, 3, create=False)
    last = stopped.steps()[-1]
    stopped.close()
    assert last == _trained_steps(run)  # the checkpoint is at the last logged chunk
    assert train.main([f"resume={run}", f"total_steps={last + 400}"]) == 0
    steps = [line["step"] for line in helpers.run_lines(run) if line["kind"] == "train"]
    assert steps == list(range(200, last + 401, 200))


def test_sigkill_during_saves_leaves_the_newest_complete_checkpoint(tmp_path):
    run = tmp_path / "kill"
    argv = helpers.override(BASE, "total_steps=400000", "checkpoint_every=200", f"run_dir={run}")
    proc = _start(argv, tmp_path)
    ckpts = run / "checkpoints"
    _wait_for(
        lambda: ckpts.is_dir() and len([p for p in ckpts.iterdir() if p.name.isdigit()]) >= 2, proc
    )
    # Kill as soon as a save is in flight (a temporary directory exists), or soon after.
    deadline = time.time() + 5
    while time.time() < deadline and not any("tmp" in p.name for p in ckpts.iterdir()):
        time.sleep(0.001)
    proc.kill()
    proc.wait()
    (ckpts / "999999.orbax-checkpoint-tmp-123").mkdir(exist_ok=True)  # a save that never finished
    state, meta, step = helpers.restore_run(run)
    assert step != 999999 and step == meta["env_steps"]
    assert not checkpoint.nonfinite_leaves(state)
    assert train.main([f"resume={run}", f"total_steps={step + 200}"]) == 0
    assert helpers.restore_run(run)[2] == step + 200


def test_nonfinite_updates_are_skipped_then_abort_without_a_bad_checkpoint(
    tmp_path, monkeypatch, capsys
):
    original = stub.policy_loss
    monkeypatch.setattr(stub, "policy_loss", lambda *args: original(*args) * np.nan)
    run = tmp_path / "nan"
    code = train.main(
        helpers.override(
            BASE, "total_steps=2000", "checkpoint_every=200", "max_nonfinite=60", f"run_dir={run}"
        )
    )
    assert code == train.EXIT_NONFINITE
    assert "failing losses: policy" in capsys.readouterr().err
    trains = [line for line in helpers.run_lines(run) if line["kind"] == "train"]
    # Two chunks of 50 updates, all skipped: 50 < 60 after the first, 100 after the second.
    assert trains[-1]["counters/nonfinite_updates"] == [100, 100]
    assert trains[-1]["nonfinite/policy"] == [50.0, 50.0]
    state, _, step = helpers.restore_run(run)
    assert step == 200  # the chunk that tripped the guard was never saved
    saved = config_format.from_dict(json.loads((run / "config.json").read_text()))
    init = make_from_config(saved).init(seed_keys(saved))
    # Every update was skipped: the params and the optimiser are the initial ones.
    for part in ("params", "opt"):
        trained, initial = getattr(state, part), getattr(init, part)
        for a, b in zip(jax.tree.leaves(trained), jax.tree.leaves(initial), strict=True):
            np.testing.assert_array_equal(a, b)
    assert not checkpoint.nonfinite_leaves(state)


def test_checkpointer_refuses_a_nonfinite_state(tmp_path):
    state = {"w": np.array([1.0, np.nan], np.float32)}
    ckpt = checkpoint.Checkpointer(tmp_path, 2)
    with pytest.raises(checkpoint.CheckpointError, match="non-finite"):
        ckpt.save(1, state, {})
    assert ckpt.steps() == []
    ckpt.close()


def test_a_resumed_run_asks_for_each_program_once(tmp_path, caplog):
    """With a state that has zero-size leaves (as MJX states do; the stub's has one), the resumed
    process requests the training chunk and the evaluation once each (plus the init that gives
    the restore its template): a restored state placed unlike a fresh one would request the
    chunk again at its first or second call. Requests are counted, not XLA compilations, so the
    persistent cache may serve them."""
    import logging

    run = tmp_path / "run"
    tiny = [
        f"algo={stub_algorithm.NAME}",
        "env=bandit",
        "num_envs=2",
        "chunk_steps=8",
        "eval_every=8",
        "eval_episodes=1",
        "checkpoint_every=8",
    ]
    assert train.main([*tiny, "total_steps=16", f"run_dir={run}"]) == 0
    previous = jax.config.jax_log_compiles
    jax.config.update("jax_log_compiles", True)
    try:
        with caplog.at_level(logging.WARNING, logger="jax._src.interpreters.pxla"):
            assert train.main([f"resume={run}", "total_steps=32"]) == 0
    finally:
        jax.config.update("jax_log_compiles", previous)
    requests = [r.getMessage() for r in caplog.records if r.getMessage().startswith("Compiling")]
    # Two chunks (16-24 and 24-32) and their evaluations ran on one chunk and one evaluation
    # program; the third request is the init.
    assert len(requests) == len(set(requests)) == 3, [m[:120] for m in requests]
    steps = [line["step"] for line in helpers.run_lines(run) if line["kind"] == "train"]
    assert steps == [8, 16, 24, 32]
