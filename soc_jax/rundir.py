"""One writer per run directory, and reading the config a run directory holds.

A trainer, or an evaluator that writes inside a run, holds an OS lock (`flock`) on the run
directory itself from before its first write until it exits, and names itself in
`<run_dir>/.lock` for the next process's message. The kernel drops the lock when the process
ends, however it ends, so a killed run never blocks the next one. The lock is the directory's,
not the file's: a lock on `.lock` would let a second writer in once someone deleted the file
(it would lock a new file of the same name while the first still held the old one).
"""

from __future__ import annotations

import fcntl
import json
import os
import pathlib

from soc_jax import config_format, errors, hosts
from soc_jax.config import Config

LOCK_FILE = ".lock"
CONFIG_FILE = "config.json"
COMMAND_FILE = "command.txt"


class RunDirError(RuntimeError):
    """A run directory that cannot be used now; the message says why and what to do."""


class RunLock:
    """`with RunLock(run_dir, "soc_jax.train", hint=...):` this process alone writes run_dir.

    Entering creates run_dir if `create`, takes the lock without waiting and checks that files
    can be created there; each failure is a RunDirError, whose advice is `hint` when run_dir
    cannot be written and `busy_hint` when another process holds the lock.
    """

    def __init__(
        self,
        run_dir: pathlib.Path,
        holder: str,
        hint: str,
        create: bool = False,
        busy_hint: str = "wait for it to end (or stop it), then retry",
    ):
        self.run_dir, self.holder, self.create = pathlib.Path(run_dir), holder, create
        self.hint, self.busy_hint = hint, busy_hint
        self._fd: int | None = None

    def __enter__(self) -> RunLock:
        try:
            if self.create:
                self.run_dir.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.run_dir, os.O_RDONLY | os.O_DIRECTORY)
        except OSError as err:
            raise self._unwritable(err) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise RunDirError(
                f"run_dir={self.run_dir} is in use by {self._holder_named()}; only one trainer "
                f"or evaluator may write a run directory: {self.busy_hint}"
            ) from None
        except OSError as err:
            os.close(fd)
            raise RunDirError(
                f"run_dir={self.run_dir}: cannot lock it ({errors.reason(err)})"
            ) from None
        self._fd = fd
        try:
            (self.run_dir / LOCK_FILE).write_text(f"process {os.getpid()} ({self.holder})\n")
            probe = self.run_dir / f".write_test.{os.getpid()}"
            probe.write_text("ok")
            probe.unlink()
        except OSError as err:
            self.release()
            raise self._unwritable(err) from None
        return self

    def _holder_named(self) -> str:
        try:
            text = (self.run_dir / LOCK_FILE).read_text(encoding="utf-8", errors="replace")
        except OSError:  # deleted by hand: the directory's lock still holds
            text = ""
        return text.strip()[:200] or "another process"

    def __exit__(self, *_exc) -> None:
        self.release()

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the only descriptor drops the flock
            self._fd = None

    def _unwritable(self, err: OSError) -> RunDirError:
        reason = errors.reason(err)
        return RunDirError(f"run_dir={self.run_dir} cannot be written ({reason}); {self.hint}")


def read_config(run_dir: pathlib.Path, label: str) -> Config:
    """The saved config of a run; `label` ("resume=R", "run_dir=R") starts every message."""
    path = run_dir / CONFIG_FILE
    try:
        if not run_dir.is_dir():
            raise RunDirError(f"{label}: no such directory")
        if not path.is_file():
            return _config_from_checkpoint(run_dir, label)
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise RunDirError(f"{label}: cannot be read ({errors.reason(err)})") from None
    try:
        return config_format.from_dict(json.loads(text))
    except (ValueError, TypeError) as err:  # bad JSON, bad UTF-8 and ConfigError are ValueErrors
        raise RunDirError(
            f"{label}: unreadable {CONFIG_FILE} ({errors.reason(err)}); restore it from a copy "
            f"(the command that started the run is in {COMMAND_FILE})"
        ) from None


SAVED_CONFIG_KEY = "config"  # each checkpoint's meta holds the run's saved config too


def _config_from_checkpoint(run_dir: pathlib.Path, label: str) -> Config:
    """The config the newest checkpoint was saved with, where config.json is gone: otherwise a
    run with checkpoints could be neither resumed (no config) nor started again (it has
    checkpoints). A resume writes config.json again, as every resume does."""
    from soc_jax import checkpoint

    steps = checkpoint.complete_steps(run_dir)
    if not steps:
        raise RunDirError(f"{label}: not a run directory (no {CONFIG_FILE})")
    ckpt = checkpoint.Checkpointer(run_dir, keep=None, create=False, alone=True)
    try:
        meta = ckpt.read_meta(steps[-1])
    except checkpoint.CheckpointError as err:
        raise RunDirError(f"{label}: {CONFIG_FILE} is missing, and {err}") from None
    finally:
        ckpt.close()
    if SAVED_CONFIG_KEY not in meta:
        raise RunDirError(
            f"{label}: {CONFIG_FILE} is missing, and checkpoint {steps[-1]} was saved without a "
            f"copy of it: put {CONFIG_FILE} back from a copy (the command that started the run "
            f"is in {COMMAND_FILE})"
        )
    try:
        cfg = config_format.from_dict(meta[SAVED_CONFIG_KEY])
    except (ValueError, TypeError) as err:
        raise RunDirError(
            f"{label}: checkpoint {steps[-1]}'s config: {errors.reason(err)}"
        ) from None
    hosts.warn(f"{label}: {CONFIG_FILE} is missing; using the copy saved in checkpoint {steps[-1]}")
    return cfg
