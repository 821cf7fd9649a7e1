"""experiments/timings.py's readers: the first progress line's time, a run's steady speed from its
learning chunks, pytest's closing line, and its Markdown table."""

from __future__ import annotations

import json
import os
import sys

import experiment_scripts

timings = experiment_scripts.load("timings")


def test_the_first_progress_line_is_timed(tmp_path):
    script = (
        "import time; print('compiling the training chunk ...', flush=True); time.sleep(0.3); "
        "print('    2,000/30,000 steps (  6.7%)     300 steps/s ETA --:--', flush=True)"
    )
    result = timings.run_timed([sys.executable, "-c", script], tmp_path, dict(os.environ))
    assert result["returncode"] == 0
    assert 0.3 <= result["first_progress_seconds"] <= result["seconds"]
    assert result["tail"][-1].strip().startswith("2,000/30,000 steps")


def test_no_progress_line_is_none(tmp_path):
    result = timings.run_timed([sys.executable, "-c", "print('hi')"], tmp_path, dict(os.environ))
    assert result["first_progress_seconds"] is None and result["tail"] == ["hi"]


def test_the_steady_rate_reads_only_learning_chunks(tmp_path):
    lines = [
        {"kind": "train", "step": 2000, "perf/env_steps_per_s": 5000.0},  # warm-up
        {"kind": "train", "step": 4000, "perf/env_steps_per_s": 5000.0},  # warm-up
        {"kind": "eval", "step": 4000},
        {"kind": "train", "step": 6000, "perf/env_steps_per_s": 200.0},
        {"kind": "train", "step": 8000, "perf/env_steps_per_s": 240.0},
        {"kind": "train", "step": 10000, "perf/env_steps_per_s": 220.0},
    ]
    path = tmp_path / "metrics.jsonl"
    path.write_text("".join(json.dumps(line) + "\n" for line in lines))
    assert timings.steady_rate(path, learning_starts=4000) == 220.0
    assert timings.steady_rate(path, learning_starts=20000) is None


def test_pytest_summary_and_table():
    tail = ["....", "======= 469 passed, 2 skipped in 1736.21s (0:28:56) ======="]
    assert timings.pytest_summary(tail) == "469 passed, 2 skipped in 1736.21s (0:28:56)"
    report = {
        "stages": {
            "install": {"seconds": 45.2, "returncode": 0},
            "train": {
                "seconds": 190.0,
                "first_progress_seconds": 75.4,
                "steady_env_steps_per_s": 187.6,
                "returncode": 0,
            },
            "test": {"seconds": 1800.0, "returncode": 1, "summary": None},
        }
    }
    rows = timings.table(report).splitlines()
    assert rows[2] == "| `make install` | 45 s |  |  |  |"
    assert rows[3] == "| `make train` | 3 min 10 s | 1 min 15 s | 188 |  |"
    assert rows[4].endswith("| failed |")
