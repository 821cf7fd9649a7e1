"""Run-directory logging: metrics.jsonl (one JSON object a line), TensorBoard events, console."""

from __future__ import annotations

import json
import math
import os
import pathlib
import socket
import sys
import time
from typing import Any

import numpy as np

from soc_jax import files

METRICS_FILE = "metrics.jsonl"
TB_DIR = "tb"


class MetricsFileError(ValueError):
    """A metrics.jsonl that cannot be read."""


def read_eval_curves(path: pathlib.Path, metric: str) -> tuple[list[int], list[list[float | None]]]:
    """A metrics.jsonl -> (eval steps [T], per-seed `metric` [seeds][T]); [] where it is absent."""
    steps, rows = [], []
    for number, line in enumerate(pathlib.Path(path).read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            raise MetricsFileError(f"{path}:{number}: not a JSON line") from None
        if record.get("kind") != "eval" or metric not in record:
            continue
        steps.append(int(record["step"]))
        rows.append([None if r is None else float(r) for r in record[metric]])
    return steps, [list(seed) for seed in zip(*rows, strict=True)]


def to_json_value(value: Any) -> Any:
    """Arrays -> (nested) lists of floats; NaN/inf -> None so every line is strict JSON."""
    array = np.asarray(value)
    if array.ndim == 0:
        scalar = array.item()
        if isinstance(scalar, float) and not math.isfinite(scalar):
            return None
        return scalar
    return [to_json_value(v) for v in array]


def count_lines(path: pathlib.Path) -> int:
    if not path.exists():
        return 0
    with path.open("rb") as f:
        return sum(1 for _ in f)


def truncate_lines(path: pathlib.Path, keep: int) -> None:
    """Keep the first `keep` lines (drops lines written after the checkpoint a run resumes from)."""
    if not path.exists():
        return
    with path.open("rb") as f:
        lines = f.readlines()[:keep]
    files.write_atomic(path, b"".join(lines))


class EventFile:
    """A TensorBoard event file, written and flushed in the caller's thread.

    tensorboardX's SummaryWriter writes from a thread of its own: on a full disk that thread dies
    with a traceback, and the next writes block forever on its queue. Here a failed write is an
    OSError that names the file, like any other write of the run. The records are tensorboardX's
    own (`RecordWriter`, `summary.scalar`); a `purge_step` marks the events after it as replaced,
    as SummaryWriter's does, for a resumed run.
    """

    def __init__(self, logdir: pathlib.Path, purge_step: int | None = None):
        from tensorboardX.proto.event_pb2 import Event, SessionLog
        from tensorboardX.record_writer import RecordWriter

        logdir.mkdir(parents=True, exist_ok=True)
        stem = f"events.out.tfevents.{int(time.time()):010d}.{socket.gethostname()}"
        self.path = logdir / stem
        n = 1
        while self.path.exists():  # a resume within the same second
            self.path, n = logdir / f"{stem}.{n}", n + 1
        try:
            self._records = RecordWriter(str(self.path))
        except OSError as err:
            raise named(err, self.path) from None
        self._event = Event
        self._write([Event(file_version="brain.Event:2")])
        if purge_step is not None:
            start = SessionLog(status=SessionLog.START)
            self._write([Event(step=purge_step, session_log=start)])

    def scalars(self, step: int, tagged: dict[str, float]) -> None:
        from tensorboardX import summary

        self._write(
            [self._event(step=step, summary=summary.scalar(t, v)) for t, v in tagged.items()]
        )

    def text(self, step: int, tag: str, text: str) -> None:
        from tensorboardX import summary

        self._write([self._event(step=step, summary=summary.text(tag, text))])

    def close(self) -> None:
        try:
            self._records.close()
        except OSError as err:
            raise named(err, self.path) from None

    def _write(self, events: list[Any]) -> None:
        try:
            for event in events:
                event.wall_time = time.time()
                self._records.write(event.SerializeToString())
            self._records.flush()
        except OSError as err:
            raise named(err, self.path) from None


def named(err: OSError, path: pathlib.Path) -> OSError:
    """`err` naming the file it happened to (a write's OSError names none)."""
    return OSError(err.errno, err.strerror, str(path))


class RunLogger:
    """Appends to `<run_dir>/metrics.jsonl` and TensorBoard; each line is flushed when written.

    A `mirror` (`log(step, {tag: value})`, `close()`) gets the same scalars as TensorBoard.
    """

    def __init__(self, run_dir: pathlib.Path, purge_step: int | None = None, mirror=None):
        self.path = run_dir / METRICS_FILE
        self._file = self.path.open("a", encoding="utf-8")
        self._tb = EventFile(run_dir / TB_DIR, purge_step=purge_step)
        self._mirror = mirror
        self.lines = count_lines(self.path)

    def write_config(self, config: dict[str, Any], step: int = 0) -> None:
        """The run's config in TensorBoard's text tab, as a table with one row per key."""
        rows = "\n".join(f"| {k} | {v!r} |" for k, v in config.items())
        self._tb.text(step, "config", "| key | value |\n| --- | --- |\n" + rows)

    def write(self, step: int, record: dict[str, Any]) -> None:
        line = {"step": int(step), **{k: to_json_value(v) for k, v in record.items()}}
        try:
            self._file.write(json.dumps(line) + "\n")
            self._file.flush()
            os.fsync(self._file.fileno())
        except OSError as err:
            raise named(err, self.path) from None
        self.lines += 1
        tagged = scalars(record)
        self._tb.scalars(int(step), tagged)
        if self._mirror is not None:
            self._mirror.log(int(step), tagged)

    def close(self) -> None:
        self._tb.close()
        self._file.close()
        if self._mirror is not None:
            self._mirror.close()


class NullLogger:
    """A RunLogger that writes nothing: what the processes of a run other than process 0 log."""

    lines = 0

    def write_config(self, config: dict[str, Any], step: int = 0) -> None:
        del config, step

    def write(self, step: int, record: dict[str, Any]) -> None:
        del step, record

    def close(self) -> None:
        pass


def scalars(record: dict[str, Any]) -> dict[str, float]:
    """A record's finite numbers, one tag each: `name`, `name/seed<i>` of a per-seed [S] value,
    `name/option<w>/seed<i>` of a per-seed, per-option [S, K] one."""
    out = {}
    for name, value in record.items():
        array = np.asarray(value, dtype=np.float64) if _numeric(value) else None
        if array is None or array.ndim > 2:
            continue
        if array.ndim == 0:
            array = array[None]
            tags = [name]
        elif array.ndim == 1:
            tags = [f"{name}/seed{seed}" for seed in range(array.shape[0])]
        else:
            tags = [
                f"{name}/option{w}/seed{seed}"
                for seed in range(array.shape[0])
                for w in range(array.shape[1])
            ]
            array = array.reshape(-1)
        for tag, v in zip(tags, array, strict=True):
            if math.isfinite(v):  # NaN marks "nothing happened yet" (e.g. warm-up losses)
                out[tag] = float(v)
    return out


def _numeric(value: Any) -> bool:
    try:
        np.asarray(value, dtype=np.float64)
        return True
    except (TypeError, ValueError):
        return False


class Progress:
    """One updating line on a terminal; plain lines (one per `every` calls) when piped."""

    def __init__(
        self, total_steps: int, start_steps: int = 0, stream=None, learning_starts: int = 0
    ):
        self.total, self._stream = total_steps, stream
        self._t0, self._s0 = time.time(), start_steps
        # Warm-up chunks (no updates) run many times faster than learning ones: a rate that
        # counted them would promise an end far too early. Timing starts after the last one.
        self._learning_starts = learning_starts
        self._timing = start_steps >= learning_starts

    @property
    def stream(self):
        # sys.stdout is looked up at each write, not bound once: a caller (pytest's capture, a
        # notebook) may swap it after this module is imported and close the old one.
        return self._stream if self._stream is not None else sys.stdout

    @property
    def tty(self) -> bool:
        return self.stream.isatty()

    def update(
        self,
        steps: int,
        steps_per_s: float,
        last_eval: list[float] | None,
        force_line: bool = False,
    ) -> None:
        now = time.time()
        if not self._timing:
            if steps >= self._learning_starts:
                self._t0, self._s0, self._timing = now, steps, True
            rate = 0.0
        else:
            elapsed = now - self._t0
            rate = (steps - self._s0) / elapsed if elapsed > 0 else 0.0
        eta = (self.total - steps) / rate if rate > 0 else float("nan")
        eta = 0.0 if steps >= self.total else eta  # a run of warm-up only ends all the same
        frac = steps / self.total
        evals = "" if last_eval is None else " eval " + "/".join(f"{r:.1f}" for r in last_eval)
        text = (
            f"{steps:>9,}/{self.total:,} steps ({100 * frac:5.1f}%) "
            f"{steps_per_s:8.0f} steps/s{evals} ETA {_clock(eta)}"
        )
        if self.tty:
            bar = "#" * int(20 * frac)
            self.stream.write(f"\r[{bar:<20}] {text}\033[K")
            if force_line:
                self.stream.write("\n")
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def exclude(self, seconds: float) -> None:
        """Leave `seconds` just spent (a compile) out of the rate and the ETA."""
        self._t0 += seconds

    def message(self, text: str) -> None:
        self.stream.write(("\n" if self.tty else "") + text + "\n")
        self.stream.flush()


def _clock(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "--:--"
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"
