"""Console progress (soc_jax/metrics.py): it writes to the sys.stdout of the moment it writes."""

import io
import sys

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
