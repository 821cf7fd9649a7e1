"""Side-by-side timing in interleaved rounds, shared by the timing scripts (bench.py,
profile_update.py, env_speed.py).

A shared machine's speed changes over minutes, so rows timed one after another measure the
neighbours as much as the code. Here every program is compiled and warmed up first; then the
items are timed in rounds, A B C A B C ..., each round timing every item once, so that each round
gives one ratio per pair from items timed seconds apart. A ratio is the median over rounds, with
a 95 % interval: the bootstrap over rounds from `BOOTSTRAP_FROM` rounds on, the min-max below.

An A/A pair (the same program timed as two items) gauges the noise: the width of its ratio's
interval over its median is the resolution of every other ratio at that time. While it is wider
than `NOISE_LIMIT`, `interleave` adds rounds, up to a deadline, and `verdict` calls no goal met
or missed.

Items can live in other processes: `Worker` (the parent's end) and `Channel` (the worker's end)
exchange one JSON line per message over the worker's stdin and stdout. The worker compiles, says
it is ready, then times what each command names until told to stop.
"""

from __future__ import annotations

import json
import os
import random
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any, TextIO

MIN_ROUNDS = 5
BOOTSTRAP_FROM = 10  # under this many rounds a bootstrap's 2.5 % tails are a single round
NOISE_LIMIT = 0.10
RESAMPLES = 2000
MARK = "@rounds "  # starts every message line of a worker

# measure(item) -> (work done, seconds it took); the rate is work / seconds
Measure = Callable[[str], tuple[float, float]]


def interval(values: Sequence[float], confidence: float = 0.95) -> tuple[float, float]:
    """The `confidence` interval of the median of `values`: percentile bootstrap over them, or
    their min-max when there are fewer than `BOOTSTRAP_FROM`."""
    if len(values) < BOOTSTRAP_FROM:
        return min(values), max(values)
    rng = random.Random(0)  # a fixed seed: the same rounds give the same interval
    medians = sorted(
        statistics.median(rng.choices(values, k=len(values))) for _ in range(RESAMPLES)
    )
    tail = (1.0 - confidence) / 2.0
    return medians[int(tail * RESAMPLES)], medians[int((1.0 - tail) * RESAMPLES) - 1]


def summary(values: Sequence[float]) -> dict[str, float]:
    low, high = interval(values)
    return {"median": statistics.median(values), "low": low, "high": high}


def ratio(rates: Mapping[str, Sequence[float]], num: str, den: str) -> dict[str, float]:
    """The rate of `num` over the rate of `den`, round by round, summarised."""
    return summary([a / b for a, b in zip(rates[num], rates[den], strict=True)])


def spread(s: Mapping[str, float]) -> float:
    """An interval's width relative to its median."""
    return (s["high"] - s["low"]) / s["median"]


def verdict(
    s: Mapping[str, float], goal: float, gauge: Mapping[str, float] | None, limit=NOISE_LIMIT
) -> str:
    """'met' when the whole interval is at or above `goal`, 'missed' when it is below, 'open' when
    it holds the goal, and 'too noisy' when the A/A `gauge` is wider than `limit`."""
    if gauge is None or spread(gauge) > limit:
        return "too noisy"
    if s["low"] >= goal:
        return "met"
    return "missed" if s["high"] < goal else "open"


def describe(s: Mapping[str, float]) -> str:
    return f"{s['median']:.3f} [{s['low']:.3f}, {s['high']:.3f}]"


def gauge_line(gauge: Mapping[str, float] | None, count: int, limit: float = NOISE_LIMIT) -> str:
    """What the A/A `gauge` over `count` rounds says about every ratio beside it."""
    kind = "min-max" if count < BOOTSTRAP_FROM else "95 % bootstrap"
    if gauge is None:
        return f"intervals {kind}; no A/A gauge"
    noisy = spread(gauge) > limit
    word = f"wider than {limit:.0%}: too noisy to judge a goal" if noisy else f"within {limit:.0%}"
    return f"intervals {kind}; A/A {describe(gauge)}, spread {spread(gauge):.1%}, {word}"


def interleave(
    measure: Measure,
    items: Sequence[str],
    gauge: tuple[str, str] | None = None,
    min_rounds: int = MIN_ROUNDS,
    deadline: float | None = None,
    limit: float = NOISE_LIMIT,
    log: Callable[[str], None] | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> dict[str, dict[str, list[float]]]:
    """Times `items` in rounds; returns {"seconds": {item: [...]}, "rates": {item: [...]}}, one
    entry per round. After `min_rounds`, adds rounds while the A/A `gauge` (a pair of items) is
    wider than `limit` and the next round, as long as the last, ends before `deadline` (on
    `clock`)."""
    seconds: dict[str, list[float]] = {item: [] for item in items}
    rates: dict[str, list[float]] = {item: [] for item in items}
    rounds = 0
    while True:
        start = clock()
        for item in items:
            work, secs = measure(item)
            seconds[item].append(secs)
            rates[item].append(work / secs)
        rounds += 1
        took = clock() - start
        noise = spread(ratio(rates, *gauge)) if gauge else None
        if log:
            gauge_text = f", A/A spread {noise:.1%}" if noise is not None else ""
            log(f"round {rounds}: {took:.0f} s{gauge_text}")
        if rounds < min_rounds:
            continue
        if noise is None or noise <= limit:
            break
        if deadline is None or clock() + took > deadline:
            break
    return {"seconds": seconds, "rates": rates}


def add_arguments(parser: Any, max_minutes: float) -> None:
    """The options of every script that times in rounds: --rounds and --max-minutes."""
    parser.add_argument(
        "--rounds", type=int, default=MIN_ROUNDS, help=f"timing rounds at least (>= {MIN_ROUNDS})"
    )
    parser.add_argument(
        "--max-minutes",
        type=float,
        default=max_minutes,
        help="no round is added past this many minutes (the minimum rounds always run)",
    )


def check_arguments(parser: Any, args: Any) -> None:
    if args.rounds < MIN_ROUNDS:
        parser.error(f"--rounds must be >= {MIN_ROUNDS}, got {args.rounds}")


def side_by_side(
    runs: Mapping[str, Callable[[], float]],
    twin_of: str,
    min_rounds: int = MIN_ROUNDS,
    max_minutes: float | None = None,
    log: Callable[[str], None] | None = None,
) -> tuple[dict[str, dict[str, list[float]]], str]:
    """Times compiled, warmed-up `runs` of this process (each does its work and returns how much)
    in rounds, with an A/A twin of `twin_of` timed last, the farthest from it in a round; returns
    the timing and the twin's item."""
    twin = f"{twin_of} (A/A twin)"
    items = {**runs, twin: runs[twin_of]}
    deadline = None if max_minutes is None else time.monotonic() + 60.0 * max_minutes
    timing = interleave(
        lambda item: timed(items[item]), list(items), (twin, twin_of), min_rounds, deadline, log=log
    )
    return timing, twin


def timed(run: Callable[[], float]) -> tuple[float, float]:
    """(work, seconds) of `run()`, which does the work and returns how much it did."""
    start = time.perf_counter()
    work = run()
    return work, time.perf_counter() - start


# --------------------------------------------------------------------------------------------
# Items in worker processes


class Channel:
    """The worker's end: JSON lines in on `incoming`, out on `outgoing`."""

    def __init__(self, incoming: TextIO, outgoing: TextIO):
        self.incoming, self.outgoing = incoming, outgoing

    @classmethod
    def from_stdio(cls) -> Channel:
        """Owns the process's stdout and sends anything else printed there to stderr, so that a
        library's print cannot break a message."""
        outgoing = os.fdopen(os.dup(sys.stdout.fileno()), "w")
        sys.stdout.flush()
        os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
        return cls(sys.stdin, outgoing)

    def send(self, **message: Any) -> None:
        self.outgoing.write(MARK + json.dumps(message) + "\n")
        self.outgoing.flush()

    def commands(self) -> Iterator[tuple[str, int]]:
        """(measure, repeats) for each timing command, until the parent says stop."""
        for line in self.incoming:
            command = json.loads(line)
            if command.get("stop"):
                return
            yield command["measure"], command["repeats"]

    def serve(
        self,
        measures: Mapping[str, Callable[[int], tuple[float, float]]],
        ready: Mapping[str, Any],
        finish: Callable[[], Mapping[str, Any]],
    ) -> None:
        """Says `ready`, times `measures[name](repeats)` -> (work, seconds) on each command,
        then sends `finish()` as the worker's result."""
        self.send(ready=dict(ready))
        for name, repeats in self.commands():
            work, seconds = measures[name](repeats)
            self.send(work=work, seconds=seconds)
        self.send(result=dict(finish()))


class Worker:
    """The parent's end of one worker process started with `cmd`."""

    def __init__(self, cmd: Sequence[str], env: Mapping[str, str] | None = None, label: str = ""):
        self.label = label or " ".join(cmd)
        self._stderr = tempfile.TemporaryFile(mode="w+")  # a pipe nobody reads could fill up
        self._proc = subprocess.Popen(
            list(cmd),
            env=None if env is None else dict(env),
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._stderr,
            text=True,
        )

    def _receive(self) -> dict[str, Any]:
        for line in self._proc.stdout:
            if line.startswith(MARK):  # not what a library printed before `from_stdio`
                return json.loads(line.removeprefix(MARK))
        code = self._proc.wait()
        self._stderr.seek(0)
        tail = self._stderr.read()[-3000:]
        raise RuntimeError(f"worker {self.label} failed (exit {code}):\n{tail}")

    def _send(self, **command: Any) -> None:
        self._proc.stdin.write(json.dumps(command) + "\n")
        self._proc.stdin.flush()

    def ready(self) -> dict[str, Any]:
        """Waits for the worker to compile; returns what it said then."""
        return self._receive()["ready"]

    def time(self, measure: str, repeats: int) -> tuple[float, float]:
        self._send(measure=measure, repeats=repeats)
        reply = self._receive()
        return reply["work"], reply["seconds"]

    def stop(self) -> dict[str, Any]:
        """Ends the worker; returns its result."""
        self._send(stop=True)
        result = self._receive()["result"]
        self._proc.wait()
        self._stderr.close()
        return result

    def kill(self) -> None:
        if self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait()
        self._stderr.close()
