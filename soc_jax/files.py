"""Atomic file writes: a reader, or a run that crashed mid-write, sees the old file or the new one,
never half of one. Used for run directories and for the results files under experiments/."""

from __future__ import annotations

import json
import os
import pathlib
import tempfile
from typing import Any


def write_atomic(path: pathlib.Path, data: str | bytes) -> None:
    """Write `data` to a unique temp file beside `path`, fsync it, rename it over `path`, and
    fsync the directory so the rename itself survives a power cut."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    raw = data.encode("utf-8") if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes it private; results files are for everyone
        os.replace(tmp, path)
    except BaseException:
        pathlib.Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def write_json_atomic(path: pathlib.Path, payload: Any, indent: int = 1) -> None:
    """Strict JSON (NaN and inf refused: store them as null) written with `write_atomic`."""
    write_atomic(path, json.dumps(payload, indent=indent, allow_nan=False) + "\n")
