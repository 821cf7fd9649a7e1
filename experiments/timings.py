"""How long a newcomer waits, on a fresh clone: the install, the quickstart, the first progress
line of a training run, its steady env steps/s and `make test`; never imported by the package.

    python experiments/timings.py                  # clone this checkout's HEAD into a temp dir
    python experiments/timings.py --skip test      # everything but the test suite
    python experiments/timings.py --out runs/timings.json

Every stage runs in the clone, through the Makefile, as the README has a newcomer run it
(`make install`, `make quickstart`, `make train STEPS=...`, `make test`), with no virtualenv
activated. The report names the date, the commit, the machine (CPU model, cores, memory) and the
load average when it started, since a busy machine stretches every duration; it prints a
Markdown table for docs/timings.md and writes the same as JSON.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import pathlib
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Sequence
from typing import Any

STAGES = ("install", "quickstart", "train", "test")
PROGRESS = re.compile(r"\d[\d,]*/[\d,]+ steps \(")  # the train loop's progress line


def run_timed(argv: Sequence[str], cwd: pathlib.Path, env: dict[str, str]) -> dict[str, Any]:
    """Run `argv`; its wall seconds, the seconds to its first progress line (None if none), its
    exit code and the tail of its output."""
    start = time.monotonic()
    first_progress = None
    tail: list[str] = []
    with subprocess.Popen(
        argv, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    ) as proc:
        for line in proc.stdout:
            if first_progress is None and PROGRESS.search(line):
                first_progress = time.monotonic() - start
            tail = [*tail[-19:], line.rstrip("\n")]
    return {
        "seconds": round(time.monotonic() - start, 1),
        "first_progress_seconds": None if first_progress is None else round(first_progress, 1),
        "returncode": proc.returncode,
        "tail": tail,
    }


def steady_rate(metrics_path: pathlib.Path, learning_starts: int) -> float | None:
    """The median env steps/s of the learning chunks (those that start at or after the warm-up)
    of a run's metrics.jsonl; None without one."""
    rates, previous = [], 0
    for line in metrics_path.read_text(encoding="utf-8").splitlines():
        record = json.loads(line)
        if record.get("kind") != "train":
            continue
        if previous >= learning_starts and "perf/env_steps_per_s" in record:
            rates.append(float(record["perf/env_steps_per_s"]))
        previous = record["step"]
    if not rates:
        return None
    rates.sort()
    middle = len(rates) // 2
    return rates[middle] if len(rates) % 2 else (rates[middle - 1] + rates[middle]) / 2


def pytest_summary(lines: Iterable[str]) -> str | None:
    """pytest's closing line ("469 passed, 2 skipped in 1736.21s (0:28:56)"), if it printed one."""
    found = None
    for line in lines:
        if re.search(r"\d+ (passed|failed|error)", line) and " in " in line:
            found = line.strip("= ").strip()
    return found


def machine() -> dict[str, Any]:
    info = {"cores": os.cpu_count(), "load_average": [round(x, 2) for x in os.getloadavg()]}
    for path, key, name in (
        ("/proc/cpuinfo", "model name", "cpu"),
        ("/proc/meminfo", "MemTotal", "memory"),
    ):
        try:
            text = pathlib.Path(path).read_text(encoding="utf-8")
        except OSError:
            continue
        match = re.search(rf"^{key}\s*:\s*(.+)$", text, flags=re.M)
        if match:
            info[name] = match.group(1).strip()
    return info


def plain_env() -> dict[str, str]:
    """This environment without an activated virtualenv, as a newcomer's shell has it."""
    env = {k: v for k, v in os.environ.items() if k != "VIRTUAL_ENV"}
    venv_bin = pathlib.Path(sys.prefix) / "bin"
    env["PATH"] = os.pathsep.join(
        p for p in env.get("PATH", "").split(os.pathsep) if pathlib.Path(p) != venv_bin
    )
    return env


def measure(clone: pathlib.Path, skip: set[str], train_steps: int) -> dict[str, Any]:
    env = plain_env()
    stages: dict[str, Any] = {}
    if "install" not in skip:
        stages["install"] = run_timed(["make", "install"], clone, env)
    if "quickstart" not in skip:
        quick = "runs/quickstart/timings"
        stages["quickstart"] = run_timed(["make", "quickstart", f"QUICK_DIR={quick}"], clone, env)
        metrics = clone / quick / "metrics.jsonl"
        if metrics.is_file():
            stages["quickstart"]["steady_env_steps_per_s"] = steady_rate(metrics, 10_000)
    if "train" not in skip:
        run = "runs/timings/train"
        args = f"run_dir={run} eval_every={train_steps} checkpoint_every={train_steps}"
        stages["train"] = run_timed(
            ["make", "train", f"STEPS={train_steps}", f"ARGS={args}"], clone, env
        )
        metrics = clone / run / "metrics.jsonl"
        if metrics.is_file():
            stages["train"]["steady_env_steps_per_s"] = steady_rate(metrics, 10_000)
    if "test" not in skip:
        stages["test"] = run_timed(["make", "test"], clone, env)
        stages["test"]["summary"] = pytest_summary(stages["test"]["tail"])
    return stages


def table(report: dict[str, Any]) -> str:
    """The report as the Markdown rows docs/timings.md quotes."""
    rows = ["| stage | wall time | first progress line | steady env steps/s | note |"]
    rows.append("| --- | ---: | ---: | ---: | --- |")
    for name, stage in report["stages"].items():
        first = stage.get("first_progress_seconds")
        rate = stage.get("steady_env_steps_per_s")
        note = stage.get("summary") or ("" if stage["returncode"] == 0 else "failed")
        rows.append(
            f"| `make {name}` | {_clock(stage['seconds'])} | "
            f"{'' if first is None else _clock(first)} | "
            f"{'' if rate is None else f'{rate:.0f}'} | {note} |"
        )
    return "\n".join(rows)


def _clock(seconds: float) -> str:
    minutes, rest = divmod(int(round(seconds)), 60)
    return f"{minutes} min {rest:02d} s" if minutes else f"{rest} s"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    here = pathlib.Path(__file__).resolve().parent.parent
    parser.add_argument("--repo", default=str(here), help="what to clone (default: this checkout)")
    parser.add_argument("--workdir", help="where to clone (default: a new temporary folder)")
    parser.add_argument("--skip", nargs="*", default=[], choices=STAGES, help="stages to skip")
    parser.add_argument(
        "--train-steps", type=int, default=16_000, help="make train's STEPS (10k are warm-up)"
    )
    parser.add_argument("--out", default="", help="also write the report as JSON here")
    opts = parser.parse_args(argv)
    if opts.train_steps <= 10_000 and "train" not in opts.skip:
        parser.error(f"--train-steps={opts.train_steps}: expected more than the 10,000 of warm-up")
    workdir = pathlib.Path(opts.workdir or tempfile.mkdtemp(prefix="soc_jax-timings-"))
    clone = workdir / "soc_jax"
    started = datetime.datetime.now(datetime.UTC)
    subprocess.run(["git", "clone", "--quiet", opts.repo, str(clone)], check=True)
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=clone, capture_output=True, text=True
    ).stdout.strip()
    report = {
        "date": started.strftime("%Y-%m-%d %H:%M UTC"),
        "commit": commit,
        "machine": machine(),
        "clone": str(clone),
        "stages": measure(clone, set(opts.skip), opts.train_steps),
    }
    print(f"{report['date']}, commit {commit}, {json.dumps(report['machine'])}")
    print(table(report))
    if opts.out:
        pathlib.Path(opts.out).write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    return 0 if all(s["returncode"] == 0 for s in report["stages"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
