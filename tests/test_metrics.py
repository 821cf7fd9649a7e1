"""Console progress (soc_jax/metrics.py): it writes to the sys.stdout of the moment it writes."""

import io
import sys

import helpers
import numpy as np

from soc_jax import metrics


def test_progress_writes_to_the_stdout_current_at_each_write(monkeypatch):
    progress = metrics.Progress(total_steps=10)
    first = io.StringIO()
    monkeypatch.setattr(sys, "stdout", first)
    progress.message("first")
    first.close()  # as pytest's capture does to the stream a test saw
    second = io.StringIO()
    monkeypatch.setattr(sys, "stdout", second)
    progress.update(5, 100.0, None)
    progress.message("second")
    assert "5/10 steps" in second.getvalue() and "second" in second.getvalue()


def test_progress_keeps_an_explicit_stream(monkeypatch):
    stream = io.StringIO()
    progress = metrics.Progress(total_steps=10, stream=stream)
    monkeypatch.setattr(sys, "stdout", io.StringIO())
    progress.message("kept")
    assert stream.getvalue() == "kept\n"


def test_tensorboard_events_hold_the_scalars_the_config_and_a_resume_s_purge(tmp_path):
    logger = metrics.RunLogger(tmp_path, purge_step=400)
    logger.write_config({"env": "bandit"}, 400)
    logger.write(600, {"loss": 1.5, "alpha": np.array([0.25, 0.5]), "kind": "train"})
    logger.close()
    (path,) = (tmp_path / metrics.TB_DIR).iterdir()
    events = helpers.tensorboard_events(path)
    assert events[0].file_version == "brain.Event:2"
    assert events[1].step == 400 and events[1].session_log.status == 1  # START: purge after 400
    assert "| env | 'bandit' |" in events[2].summary.value[0].tensor.string_val[0].decode()
    scalars = {v.tag: (e.step, v.simple_value) for e in events[3:] for v in e.summary.value}
    assert scalars == {"loss": (600, 1.5), "alpha/seed0": (600, 0.25), "alpha/seed1": (600, 0.5)}
