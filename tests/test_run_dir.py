"""One writer per run directory, no dead ends, and faults that end in one `error:` line.

Every run here is `algo=stub` (tests/stub_algorithm: no real agent to compile) on the bandit probe
env; a run that is changed is a copy of one finished run.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import logging
import os
import pathlib
import shutil
import signal
import subprocess
import sys

import helpers
import numpy as np
import pytest
import stub_algorithm

from soc_jax import checkpoint, evaluate, run_files, rundir, train

ROOT = pathlib.Path(__file__).resolve().parent.parent
BASE = stub_algorithm.BANDIT_RUN


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> pathlib.Path:
    """A run of 800 steps with checkpoints at 400 and 800."""
    run = tmp_path_factory.mktemp("finished") / "run"
    assert train.main([*BASE, "total_steps=800", f"run_dir={run}"]) == 0
    return run


@pytest.fixture
def copy(finished, tmp_path) -> pathlib.Path:
    run = tmp_path / "copy"
    shutil.copytree(finished, run)
    return run


def _error_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.strip()]


def _assert_same_checkpoint(run_a: pathlib.Path, run_b: pathlib.Path, step: int) -> None:
    state_a, _, _ = helpers.restore_run(run_a, step)
    state_b, _, _ = helpers.restore_run(run_b, step)
    for a, b in zip(helpers.state_arrays(state_a), helpers.state_arrays(state_b), strict=True):
        np.testing.assert_array_equal(a, b)


def _lines_up_to(run: pathlib.Path, step: int) -> list[dict]:
    return [line for line in helpers.run_lines(run) if line["step"] <= step]


# --- The lock. ---


def test_a_second_trainer_or_resume_on_a_held_run_dir_is_refused_naming_the_holder(
    copy, tmp_path, capsys
):
    before = helpers.snapshot(copy)
    holder = f"process {os.getpid()} (first trainer)"
    with rundir.RunLock(copy, "first trainer", hint=""):
        assert train.main([f"resume={copy}", "total_steps=1200"]) == train.EXIT_BAD_INPUT
        err = capsys.readouterr().err
        assert f"run_dir={copy} is in use by {holder}" in err and "wait for it" in err
        fresh = tmp_path / "fresh"
        with rundir.RunLock(fresh, "first trainer", hint="", create=True):
            assert train.main([*BASE, f"run_dir={fresh}"]) == train.EXIT_BAD_INPUT
            assert f"is in use by {holder}" in capsys.readouterr().err
        assert os.listdir(fresh) == [rundir.LOCK_FILE]  # no config.json: nothing was written
    assert helpers.snapshot(copy) == before


def _lock_holder(run: pathlib.Path, name: str) -> subprocess.Popen:
    """A child process that holds run's lock as `name` until killed (returns once it holds it)."""
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import pathlib, sys, time; from soc_jax import rundir; "
            f"lock = rundir.RunLock(pathlib.Path({str(run)!r}), {name!r}, '', create=True); "
            "lock.__enter__(); print('locked', flush=True); time.sleep(600)",
        ],
        cwd=ROOT,  # `-c` imports from the working directory: this checkout's soc_jax
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout.readline().strip() == "locked"
    return holder


def test_a_killed_holder_does_not_block_the_next_run(tmp_path):
    run = tmp_path / "killed"
    holder = _lock_holder(run, "doomed")
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    assert "doomed" in (run / rundir.LOCK_FILE).read_text()  # the dead holder's lock file stays
    with rundir.RunLock(run, "next", hint=""):  # but its lock died with it
        pass


def test_deleting_the_lock_file_by_hand_lets_no_second_writer_in(tmp_path):
    run = tmp_path / "held"
    holder = _lock_holder(run, "first")
    try:
        (run / rundir.LOCK_FILE).unlink()  # the lock is the directory's, not the file's
        with pytest.raises(rundir.RunDirError, match=r"is in use by another process; only one"):
            with rundir.RunLock(run, "second", hint=""):
                pass
        assert not (run / rundir.LOCK_FILE).exists()  # the refused writer wrote nothing
    finally:
        holder.kill()
        holder.wait()
    with rundir.RunLock(run, "next", hint=""):
        assert "next" in (run / rundir.LOCK_FILE).read_text()


def test_evaluate_into_a_held_run_is_refused_but_may_write_elsewhere(copy, tmp_path, capsys):
    with rundir.RunLock(copy, "soc_jax.train", hint=""):
        assert evaluate.main([f"run_dir={copy}", "episodes=2"]) == 2
        err = capsys.readouterr().err
        assert "is in use by process" in err and "pass out=DIR" in err
        assert not (copy / "eval").exists()
        out = tmp_path / "elsewhere"
        assert evaluate.main([f"run_dir={copy}", "episodes=2", f"out={out}"]) == 0
    assert (out / evaluate.TRACE_FILE).is_file()


def test_default_run_dirs_of_runs_started_in_the_same_second_differ(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    second = datetime.datetime(2026, 12, 24, 23, 45, 1)
    monkeypatch.setattr(run_files.datetime, "datetime", type("Frozen", (), {"now": lambda: second}))
    cfg = helpers.tiny_config()
    claimed = [run_files.default_run_dir(cfg) for _ in range(3)]
    stamp = pathlib.Path("runs") / cfg.env / "20261224-234501"
    assert claimed == [
        stamp,
        stamp.with_name(f"{stamp.name}-2"),
        stamp.with_name(f"{stamp.name}-3"),
    ]
    assert all(d.is_dir() for d in claimed)


# --- No dead end before the first checkpoint. ---


def _stopped_before_first_checkpoint(copy: pathlib.Path) -> pathlib.Path:
    """What a run killed before its first save leaves: config, metrics, an unfinished save."""
    shutil.rmtree(copy / "checkpoints")
    (copy / "checkpoints" / "400.orbax-checkpoint-tmp-1").mkdir(parents=True)
    return copy


def test_resume_of_a_run_without_a_checkpoint_starts_it_again_in_place(finished, copy, capsys):
    run = _stopped_before_first_checkpoint(copy)
    history = (run / "metrics.jsonl").read_bytes()
    assert train.main([f"resume={run}", "total_steps=400"]) == 0
    err = capsys.readouterr().err
    assert "stopped before its first checkpoint; starting it again from step 0" in err
    assert helpers.run_lines(run) == _lines_up_to(finished, 400)  # no line of the first try
    _assert_same_checkpoint(finished, run, 400)
    # The first try's history is moved aside, whole, and the message names where.
    assert (run / "metrics.jsonl.1").read_bytes() == history
    assert f"kept the earlier history as {run / 'metrics.jsonl.1'}" in err


def test_a_fresh_run_into_a_run_without_a_checkpoint_takes_its_place(finished, copy, capsys):
    run = _stopped_before_first_checkpoint(copy)
    (run / "metrics.jsonl.1").write_text("an older try\n")
    history = (run / "metrics.jsonl").read_bytes()
    assert train.main([*BASE, "total_steps=400", f"run_dir={run}"]) == 0
    assert "starting this run from step 0 in its place" in capsys.readouterr().err
    assert helpers.run_lines(run) == _lines_up_to(finished, 400)
    assert (run / "metrics.jsonl.1").read_text() == "an older try\n"  # nothing is overwritten
    assert (run / "metrics.jsonl.2").read_bytes() == history
    assert json.loads((run / "config.json").read_text())["total_steps"] == 400


def test_a_fresh_run_into_a_run_with_checkpoints_is_told_to_resume(copy, capsys):
    before = helpers.snapshot(copy)
    assert train.main([*BASE, f"run_dir={copy}"]) == train.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert "checkpoints up to step 800" in err and f"resume={copy}" in err
    assert helpers.snapshot(copy) == before


# --- Unrestorable checkpoints. ---


def _truncate_data(run: pathlib.Path, step: int) -> None:
    files = [f for f in (run / "checkpoints" / str(step) / "state").rglob("*") if f.is_file()]
    biggest = max(files, key=lambda f: f.stat().st_size)
    biggest.write_bytes(biggest.read_bytes()[: biggest.stat().st_size // 2])


def test_resume_falls_back_past_an_unrestorable_newest_checkpoint(finished, copy, capsys):
    _truncate_data(copy, 800)
    assert train.main([f"resume={copy}", "total_steps=800"]) == 0
    err = capsys.readouterr().err
    assert f"skipped: checkpoint {copy.resolve()}/checkpoints/800 cannot be restored" in err
    assert "resuming from checkpoint 400" in err
    assert (copy / checkpoint.UNRESTORABLE_DIR / "800").is_dir()  # set aside, not deleted
    _assert_same_checkpoint(finished, copy, 800)  # 800 trained again from 400, bitwise
    assert helpers.run_lines(copy) == helpers.run_lines(finished)


def test_evaluate_names_the_available_steps_and_skips_an_unrestorable_newest(copy, capsys):
    assert evaluate.main([f"run_dir={copy}", "step=999", "episodes=2"]) == 2
    (line,) = _error_lines(capsys.readouterr().err)
    assert "no checkpoint at step 999" in line and line.endswith("saved steps: 400, 800")
    # Evaluation reads only the acting parts, which may survive damage elsewhere in a
    # checkpoint: every file of the newest is damaged here, so that it cannot be read.
    for f in (copy / "checkpoints" / "800" / "state").rglob("*"):
        if f.is_file():
            f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    assert evaluate.main([f"run_dir={copy}", "episodes=2"]) == 0
    assert "checkpoints/800 cannot be restored" in capsys.readouterr().err
    trace = json.loads((copy / "eval" / evaluate.TRACE_FILE).read_text())
    assert trace["checkpoint_step"] == 400


# --- Quiet changes made loud. ---


def test_resume_below_the_steps_done_warns_and_changes_nothing(copy, capsys):
    before = helpers.snapshot(copy)
    assert train.main([f"resume={copy}", "total_steps=400"]) == 0
    err = capsys.readouterr().err
    assert "warning: total_steps=400 is below the 800 steps the run has trained" in err
    assert "config.json is left as it is" in err
    assert helpers.snapshot(copy) == before


def test_resume_without_metrics_warns_and_starts_a_new_file(copy, capsys):
    (copy / "metrics.jsonl").unlink()
    assert train.main([f"resume={copy}", "total_steps=1200"]) == 0
    assert "metrics of the first 800 steps are gone" in capsys.readouterr().err
    steps = [line["step"] for line in helpers.run_lines(copy) if line["kind"] == "train"]
    assert steps == [1000, 1200]


# --- Faults: one error line, a non-zero exit, nothing corrupted. ---


def test_a_full_disk_during_a_checkpoint_save_ends_with_one_error_line(
    finished, tmp_path, monkeypatch, capsys, caplog
):
    real_save = checkpoint.ocp.CheckpointManager.save

    def save_on_a_full_disk(self, step, *args, **kwargs):
        if step != 800:
            return real_save(self, step, *args, **kwargs)
        (pathlib.Path(str(self.directory)) / "800.orbax-checkpoint-tmp").mkdir()
        # What orbax does with tensorstore's ENOSPC: log the traceback, then raise.
        logging.getLogger("absl").error("_SignalingThread.run() raised an exception\nTraceback")
        raise ValueError(
            'RESOURCE_EXHAUSTED: Error writing "leaf_00000/0" in OCDBT database: Failed to '
            "write 6172672 bytes to file 14: No space left on device [os_error_code='28']"
        )

    monkeypatch.setattr(checkpoint.ocp.CheckpointManager, "save", save_on_a_full_disk)
    run = tmp_path / "full"
    assert train.main([*BASE, "total_steps=1200", f"run_dir={run}"]) == train.EXIT_WRITE_FAILED
    (line,) = _error_lines(capsys.readouterr().err)
    assert line.startswith("error: saving checkpoint 800 failed (No space left on device)")
    assert "checkpoints up to step 400 are intact" in line and f"resume={run}" in line
    assert not [r for r in caplog.records if r.name == "absl" and r.levelno >= logging.ERROR]
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["400"]
    monkeypatch.undo()
    assert train.main([f"resume={run}", "total_steps=800"]) == 0
    _assert_same_checkpoint(finished, run, 800)
    assert helpers.run_lines(run) == helpers.run_lines(finished)


@contextlib.contextmanager
def _read_only(path: pathlib.Path):
    """Make `path` read-only: a read-only bind mount as root (root ignores permission bits),
    else permission bits."""
    if os.geteuid() != 0:
        dirs = [path, *(p for p in path.rglob("*") if p.is_dir())]
        for d in dirs:
            d.chmod(0o555)
        try:
            yield
        finally:
            for d in dirs:
                d.chmod(0o755)
        return
    mounted = subprocess.run(["mount", "--bind", str(path), str(path)], capture_output=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot bind-mount as root here: {mounted.stderr.strip()}")
    try:
        subprocess.run(["mount", "-o", "remount,bind,ro", str(path)], check=True)
        yield
    finally:
        subprocess.run(["umount", str(path)], check=True)


def test_resume_of_a_read_only_run_dir_fails_with_one_line(copy, capsys):
    before = helpers.snapshot(copy)
    with _read_only(copy):
        assert train.main([f"resume={copy}", "total_steps=1200"]) == train.EXIT_BAD_INPUT
    (line,) = _error_lines(capsys.readouterr().err)
    assert line.startswith(f"error: run_dir={copy} cannot be written (")
    assert "copy the run" in line
    assert helpers.snapshot(copy) == before


def test_evaluate_of_a_read_only_run_dir_says_to_write_elsewhere(copy, tmp_path, capsys):
    with _read_only(copy):
        assert evaluate.main([f"run_dir={copy}", "episodes=2"]) == 2
        (line,) = _error_lines(capsys.readouterr().err)
        assert "cannot be written" in line and "pass out=DIR" in line
        out = tmp_path / "out"
        assert evaluate.main([f"run_dir={copy}", "episodes=2", f"out={out}"]) == 0
    assert (out / evaluate.TRACE_FILE).is_file()


def test_a_path_component_too_long_fails_with_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(train, "_train_locked", lambda *a: pytest.fail("reached training"))
    long_dir = tmp_path / ("x" * 300) / "run"
    assert train.main([*BASE, f"run_dir={long_dir}"]) == train.EXIT_BAD_INPUT
    (line,) = _error_lines(capsys.readouterr().err)
    assert "cannot be written (File name too long); choose another run_dir" in line
    assert train.main([f"resume={long_dir}"]) == train.EXIT_BAD_INPUT
    assert "cannot be read (File name too long)" in capsys.readouterr().err
    assert evaluate.main([f"run_dir={long_dir}"]) == 2
    assert "cannot be read (File name too long)" in capsys.readouterr().err


def test_a_corrupt_config_is_named_by_train_and_evaluate(copy, capsys):
    (copy / "config.json").write_text('{"env": "bandit", "num_env')
    before = helpers.snapshot(copy)
    assert evaluate.main([f"run_dir={copy}"]) == 2
    (line,) = _error_lines(capsys.readouterr().err)
    assert "unreadable config.json (JSONDecodeError" in line and "command.txt" in line
    assert train.main([f"resume={copy}"]) == train.EXIT_BAD_INPUT
    assert "unreadable config.json" in capsys.readouterr().err
    assert helpers.snapshot(copy) == before


def test_a_deleted_config_is_read_back_from_the_newest_checkpoint_and_rewritten(
    finished, copy, capsys
):
    saved = json.loads((copy / "config.json").read_text())
    (copy / "config.json").unlink()
    assert train.main([f"resume={copy}", "total_steps=1200"]) == 0
    err = capsys.readouterr().err
    assert "config.json is missing; using the copy saved in checkpoint 800" in err
    rewritten = json.loads((copy / "config.json").read_text())
    assert rewritten == {**saved, "total_steps": 1200, "run_dir": str(copy), "resume": str(copy)}
    assert helpers.run_lines(copy)[: len(helpers.run_lines(finished))] == helpers.run_lines(
        finished
    )


def test_a_deleted_config_without_a_saved_copy_names_the_way_out(copy, capsys):
    (copy / "config.json").unlink()
    shutil.rmtree(copy / "checkpoints")
    assert train.main([f"resume={copy}"]) == train.EXIT_BAD_INPUT
    (line,) = _error_lines(capsys.readouterr().err)
    assert "not a run directory (no config.json)" in line


def test_evaluate_reads_past_a_checkpoint_rotated_away_while_it_reads(copy, monkeypatch, capsys):
    real = checkpoint.Checkpointer.restore_subset
    reads = []

    def rotating(self, like, select, step=None):
        reads.append(step)
        if len(reads) == 1:  # as this read starts, a trainer saves 1200 and rotates 800 away
            shutil.copytree(self.directory / str(step), self.directory / "1200")
            shutil.rmtree(self.directory / str(step))
        return real(self, like, select, step)

    monkeypatch.setattr(checkpoint.Checkpointer, "restore_subset", rotating)
    assert evaluate.main([f"run_dir={copy}", "episodes=2", f"out={copy.parent / 'eval'}"]) == 0
    out, err = capsys.readouterr()
    assert reads == [800, 1200]
    assert "checkpoint of step 1,200 restored" in out
    assert "skipped" not in err and "cannot be restored" not in err


def test_a_full_disk_during_a_tensorboard_write_ends_with_one_error_line_naming_the_file(
    tmp_path, monkeypatch, capsys
):
    from tensorboardX import record_writer

    real_write, writes = record_writer.RecordWriter.write, []

    def write_on_a_full_disk(self, data):
        writes.append(data)
        if len(writes) > 40:  # some chunks in: the disk is full now
            raise OSError(28, "No space left on device")
        return real_write(self, data)

    monkeypatch.setattr(record_writer.RecordWriter, "write", write_on_a_full_disk)
    run = tmp_path / "full"
    assert train.main([*BASE, "total_steps=1200", f"run_dir={run}"]) == train.EXIT_WRITE_FAILED
    (line,) = _error_lines(capsys.readouterr().err)
    events = next((run / "tb").glob("events.out.tfevents.*"))
    assert line.startswith(f"error: writing {events} failed (No space left on device)")
    assert f"resume={run}" in line
