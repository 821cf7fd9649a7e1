"""Signals: at once before the loop (a compile cannot run a Python handler), at the next chunk
boundary once the loop runs, and the caller's handlers back afterwards."""

from __future__ import annotations

import pathlib
import signal
import subprocess
import sys
import textwrap

ROOT = pathlib.Path(__file__).resolve().parent.parent

SCRIPT = textwrap.dedent(
    """
    import os, signal, sys, time
    from soc_jax import stopping

    # What the process started with: Python's handler, or SIG_IGN under a shell's background job.
    before = {{s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}}
    stop = stopping.StopFlag()
    stop.{mode}()
    os.kill(os.getpid(), signal.{sig})
    time.sleep(0.5)  # a pending Python handler runs here; the default action never returns
    print("requested", stop.requested, flush=True)
    stop.restore()
    print("restored", all(signal.getsignal(s) is h for s, h in before.items()), flush=True)
    """
)


def _run(mode: str, sig: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", SCRIPT.format(mode=mode, sig=sig)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_before_the_loop_a_signal_ends_the_process_at_once():
    for sig in ("SIGINT", "SIGTERM"):
        done = _run("install_immediate", sig)
        assert done.returncode == -getattr(signal, sig), done.stderr
        assert "requested" not in done.stdout


def test_in_the_loop_a_signal_asks_for_a_stop_and_restore_gives_the_handlers_back():
    # As the trainer does it: at once first, then the loop's handler; restore goes back to
    # the handlers from before either.
    for mode in ("install", "install_immediate(); stop.install"):
        done = _run(mode, "SIGTERM")
        assert done.returncode == 0, done.stderr
        assert "requested SIGTERM" in done.stdout and "restored True" in done.stdout
        assert "SIGTERM: finishing the current chunk" in done.stderr
